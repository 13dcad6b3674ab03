"""An independent FCI client against `advice sim-robot`: Franka's own libfranka.

`pylibfranka` (libfranka 0.21.3, FCI 10) or `panda_py.libfranka` (libfranka 0.9.2, FCI 5)
connects to the robot at argv[2] (port 1337, as libfranka always uses), reads its state,
loads the model where the version serves one, runs a joint velocity motion and a zero-torque
control loop of at least 1 s each, and prints one JSON line of what it saw.
"""
import json
import math
import sys


def run_pylibfranka(ip):
    import pylibfranka as f

    robot = f.Robot(ip, f.RealtimeConfig.kIgnore)
    out = {"client": "pylibfranka " + f.__version__}
    s = robot.read_once()
    out["q"] = list(s.q)
    out["robot_mode_start"] = str(s.robot_mode)
    model = robot.load_model()
    out["gravity"] = list(model.gravity(s))
    # Two settings, as a program sets them before its first motion.
    robot.set_collision_behavior([20.0] * 7, [20.0] * 7, [10.0] * 6, [10.0] * 6)
    robot.set_joint_impedance([3000.0, 3000.0, 3000.0, 2500.0, 2500.0, 2000.0, 2000.0])
    out["velocity_cycles"] = motion(
        robot.start_joint_velocity_control(f.ControllerMode.JointImpedance),
        lambda t: f.JointVelocities([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2 * math.sin(math.pi * t)]),
    )
    out["torque_cycles"] = motion(
        robot.start_torque_control(), lambda t: f.Torques([0.0] * 7)
    )
    s = robot.read_once()
    out["robot_mode_end"] = str(s.robot_mode)
    out["q_end"] = list(s.q)
    return out


def motion(control, command, seconds=1.0):
    """Runs `command(t)` for `seconds` of robot time, then finishes the motion."""
    t, cycles = 0.0, 0
    while True:
        state, period = control.readOnce()
        t += period.to_sec()
        c = command(t)
        done = t >= seconds
        c.motion_finished = done
        control.writeOnce(c)
        cycles += 1
        if done:
            return cycles


def run_panda_py(ip):
    from panda_py import libfranka as f

    robot = f.Robot(ip, realtime_config=f.RealtimeConfig.kIgnore)
    out = {"client": "panda-python libfranka 0.9.2"}
    s = robot.read_once()
    out["q"] = list(s.q)
    out["robot_mode_start"] = str(s.robot_mode)
    try:
        robot.load_model()
        out["model"] = "loaded"
    except Exception as e:  # the robot refuses LoadModelLibrary
        out["model"] = "refused: " + str(e)

    # libfranka 0.9.2's callback interface: a joint velocity motion (joint 7, as above), then
    # the zero-torque loop, 1 s of robot time each.
    vel = {"t": 0.0, "cycles": 0}

    def velocity_loop(state, period):
        vel["t"] += period.to_sec()
        vel["cycles"] += 1
        v = f.JointVelocities([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2 * math.sin(math.pi * vel["t"])])
        return f.motion_finished(v) if vel["t"] >= 1.0 else v

    q7 = s.q[6]
    robot.control_joint_velocity(velocity_loop, f.ControllerMode.kJointImpedance)
    out["velocity_cycles"] = vel["cycles"]
    out["q7_moved"] = robot.read_once().q[6] - q7
    box = {"t": 0.0, "cycles": 0}

    def torque_loop(state, period):
        box["t"] += period.to_sec()
        box["cycles"] += 1
        tau = f.Torques([0.0] * 7)
        return f.motion_finished(tau) if box["t"] >= 1.0 else tau

    robot.control(torque_loop)
    out["torque_cycles"] = box["cycles"]
    s = robot.read_once()
    out["robot_mode_end"] = str(s.robot_mode)
    out["q_end"] = list(s.q)
    return out


if __name__ == "__main__":
    which, ip = sys.argv[1], sys.argv[2]
    try:
        result = run_pylibfranka(ip) if which == "pylibfranka" else run_panda_py(ip)
    except Exception as e:
        result = {"error": type(e).__name__ + ": " + str(e)}
    print(json.dumps(result))
