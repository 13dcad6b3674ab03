"""Independent FK check: pinocchio against poses computed by advice-urdf.

Reads a JSON file {"urdf": path, "frame": name, "q": [[...]], "poses": [[x, y, z, qx, qy, qz, qw]]}
and prints one JSON line {"max_pos_err": m, "max_rot_err": rad, "n": count}.
"""
import json
import sys

import numpy as np
import pinocchio as pin


def main(path):
    spec = json.load(open(path))
    model = pin.buildModelFromUrdf(spec["urdf"])
    data = model.createData()
    frame = model.getFrameId(spec["frame"])
    max_pos, max_rot = 0.0, 0.0
    for q_arm, pose in zip(spec["q"], spec["poses"]):
        q = pin.neutral(model)
        q[: len(q_arm)] = q_arm
        pin.framesForwardKinematics(model, data, q)
        ref = data.oMf[frame]
        ours = pin.XYZQUATToSE3(np.array(pose))
        max_pos = max(max_pos, float(np.linalg.norm(ref.translation - ours.translation)))
        max_rot = max(max_rot, float(np.linalg.norm(pin.log3(ref.rotation.T @ ours.rotation))))
    print(json.dumps({"max_pos_err": max_pos, "max_rot_err": max_rot, "n": len(spec["q"])}))


if __name__ == "__main__":
    main(sys.argv[1])
