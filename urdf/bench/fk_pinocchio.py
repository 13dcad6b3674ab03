#!/usr/bin/env python3
"""FK and geometric Jacobian of a URDF frame with pinocchio, timed per call from Python.

The reference for `advice bench compare`'s kinematics row: one call is
`computeFrameJacobian` (the joints' forward kinematics and the frame's Jacobian,
LOCAL_WORLD_ALIGNED: linear velocity of the frame origin and angular velocity in the base
frame, as `advice_urdf::Chain::jacobian` computes them) plus `updateFramePlacement` (the
frame's pose), at random configurations within the joint limits.

    PYTHON urdf/bench/fk_pinocchio.py urdf/robots/panda.urdf panda_hand_tcp 100000
"""

import sys
import time

import numpy as np
import pinocchio as pin


def main(urdf, frame_name, calls):
    model = pin.buildModelFromUrdf(urdf)
    data = model.createData()
    frame = model.getFrameId(frame_name)
    rng = np.random.default_rng(1)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    qs = [lo + (hi - lo) * rng.random(model.nq) for _ in range(1000)]
    ref = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    for q in qs[:100]:
        pin.computeFrameJacobian(model, data, q, frame, ref)
        pin.updateFramePlacement(model, data, frame)
    start = time.perf_counter()
    for i in range(calls):
        q = qs[i % 1000]
        pin.computeFrameJacobian(model, data, q, frame, ref)
        pin.updateFramePlacement(model, data, frame)
    per_call = (time.perf_counter() - start) / calls
    print(f"pinocchio {pin.__version__}: {per_call * 1e6:.3f} us per FK + Jacobian call")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
