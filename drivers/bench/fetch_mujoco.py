#!/usr/bin/env python3
"""MuJoCo's FetchPickAndPlace-v4 (gymnasium-robotics): simulated seconds per wall second.

The reference for `advice bench compare`'s simulator rows, on one core: the gymnasium
environment stepped with random actions (each step 20 MuJoCo substeps of 2 ms, plus the
environment's own work: mocap control, observation, reward), resetting every 50 steps as the
task's time limit does; and the raw `mj_step` loop of the same model and data.

    PYTHON drivers/bench/fetch_mujoco.py 2000
"""

import sys
import time

import gymnasium as gym
import gymnasium_robotics
import mujoco
import numpy as np


def main(steps):
    gym.register_envs(gymnasium_robotics)
    env = gym.make("FetchPickAndPlace-v4")
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    dt = env.unwrapped.dt
    for i in range(100):
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
    start = time.perf_counter()
    for i in range(steps):
        if i % 50 == 0:
            env.reset()
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
    wall = time.perf_counter() - start
    print(
        f"MuJoCo {mujoco.__version__} FetchPickAndPlace-v4 env: {steps * dt / wall:.1f}x real time "
        f"({dt * 1e3:.0f} ms per step, {wall / steps * 1e6:.0f} us per step)"
    )
    model, data = env.unwrapped.model, env.unwrapped.data
    raw = steps * 20
    start = time.perf_counter()
    for _ in range(raw):
        mujoco.mj_step(model, data)
    wall = time.perf_counter() - start
    print(
        f"MuJoCo {mujoco.__version__} raw mj_step: {raw * model.opt.timestep / wall:.1f}x real time "
        f"({raw / wall:.0f} steps/s of {model.opt.timestep * 1e3:.0f} ms)"
    )


if __name__ == "__main__":
    main(int(sys.argv[1]))
