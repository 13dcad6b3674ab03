"""Independent dynamics check: pinocchio against advice-urdf's inverse dynamics.

Reads a JSON file {"urdf": path, "q": [[7]], "qd": [[7]], "qdd": [[7]], "tau": [[7]],
"gravity": [[7]], "coriolis": [[7]], "mass": [[49]]} computed by advice-urdf on the arm's seven
joints (the fingers held at 0) and prints one JSON line with the largest absolute error of
each quantity against pinocchio's rnea, computeGeneralizedGravity, rnea(q, qd, 0) - g and crba.
"""
import json
import sys

import numpy as np
import pinocchio as pin


def main(path):
    spec = json.load(open(path))
    model = pin.buildModelFromUrdf(spec["urdf"])
    model.gravity = pin.Motion(np.array([0, 0, -9.81, 0, 0, 0]))
    data = model.createData()
    n = 7
    err = {"tau": 0.0, "gravity": 0.0, "coriolis": 0.0, "mass": 0.0}
    for k in range(len(spec["q"])):
        q = pin.neutral(model)
        v = np.zeros(model.nv)
        a = np.zeros(model.nv)
        q[:n], v[:n], a[:n] = spec["q"][k], spec["qd"][k], spec["qdd"][k]
        tau = pin.rnea(model, data, q, v, a)[:n]
        g = pin.computeGeneralizedGravity(model, data, q)[:n]
        c = pin.rnea(model, data, q, v, np.zeros(model.nv))[:n] - g
        m = pin.crba(model, data, q)
        m = np.triu(m) + np.triu(m, 1).T
        m = m[:n, :n]
        err["tau"] = max(err["tau"], float(np.max(np.abs(tau - spec["tau"][k]))))
        err["gravity"] = max(err["gravity"], float(np.max(np.abs(g - spec["gravity"][k]))))
        err["coriolis"] = max(err["coriolis"], float(np.max(np.abs(c - spec["coriolis"][k]))))
        ours = np.array(spec["mass"][k]).reshape(n, n)
        err["mass"] = max(err["mass"], float(np.max(np.abs(m - ours))))
    err["n"] = len(spec["q"])
    print(json.dumps(err))


if __name__ == "__main__":
    main(sys.argv[1])
