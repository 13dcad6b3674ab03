//! The conformance suite every [`ArmDriver`] runs.
//!
//! Each check takes a fresh driver at rest and panics with a message on a violation. A driver's
//! test file instantiates all of them with [`conformance_tests!`](crate::conformance_tests):
//!
//! ```ignore
//! advice_drivers::conformance_tests!(advice_drivers::SimArm::panda(Default::default(), advice_drivers::Scene::Empty).unwrap());
//! ```

use crate::{ArmCommand, ArmDriver, DOF, DriverError, GripperCommand};

fn run<D: ArmDriver>(arm: &mut D, command: ArmCommand, periods: usize) {
    for _ in 0..periods {
        arm.command(&command).expect("command accepted");
    }
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// State can be read before `start`; commands are refused before `start` and after `stop`.
pub fn lifecycle<D: ArmDriver>(mut arm: D) {
    let state = arm.read().expect("read before start");
    assert!(state.q.iter().all(|q| q.is_finite()));
    assert_eq!(arm.command(&ArmCommand::Hold), Err(DriverError::NotStarted));
    arm.start().expect("start");
    arm.command(&ArmCommand::Hold).expect("command after start");
    arm.stop().expect("stop");
    assert_eq!(arm.command(&ArmCommand::Hold), Err(DriverError::NotStarted));
}

/// Reported state is consistent: finite, unit quaternion, joints inside their limits, time
/// advancing by one period per command (a robot-paced arm: by whole periods, at least one
/// per command, since a late client misses cycles).
pub fn state_is_consistent<D: ArmDriver>(mut arm: D) {
    arm.start().unwrap();
    let limits = arm.joint_limits();
    let t0 = arm.read().unwrap().time;
    run(&mut arm, ArmCommand::Hold, 10);
    let s = arm.read().unwrap();
    let periods = (s.time - t0) / arm.period();
    if arm.robot_paced() {
        assert!(
            periods >= 10.0 - 1e-6 && (periods - periods.round()).abs() < 1e-6,
            "time advanced {periods} periods"
        );
    } else {
        assert!(
            (periods - 10.0).abs() < 1e-6,
            "time advanced {periods} periods"
        );
    }
    let norm: f64 = s.ee_orientation.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-9, "orientation norm {norm}");
    for i in 0..DOF {
        assert!(
            s.q[i] >= limits[i].0 && s.q[i] <= limits[i].1,
            "joint {i} at {} outside {:?}",
            s.q[i],
            limits[i]
        );
        assert!(s.dq[i].is_finite() && s.tau[i].is_finite());
    }
    assert!(
        (0.0..=0.0801).contains(&s.gripper_width),
        "gripper width {}",
        s.gripper_width
    );
}

/// `Hold` keeps the end effector in place.
pub fn hold_keeps_pose<D: ArmDriver>(mut arm: D) {
    arm.start().unwrap();
    let p0 = arm.read().unwrap().ee_position;
    run(&mut arm, ArmCommand::Hold, 1000);
    let drift = distance(p0, arm.read().unwrap().ee_position);
    assert!(drift < 5e-4, "drifted {drift} m in 1000 periods");
}

/// A non-finite command is refused and changes nothing.
pub fn refuses_non_finite<D: ArmDriver>(mut arm: D) {
    arm.start().unwrap();
    let before = arm.read().unwrap();
    for bad in [
        ArmCommand::CartesianVelocity([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]),
        ArmCommand::JointVelocity([0.0, f64::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0]),
    ] {
        assert!(matches!(
            arm.command(&bad),
            Err(DriverError::NonFinite { .. })
        ));
    }
    let nan_grip = GripperCommand {
        width: f64::NAN,
        speed: 0.1,
        force: 10.0,
    };
    assert!(matches!(
        arm.gripper(&nan_grip),
        Err(DriverError::NonFinite { .. })
    ));
    let wide = GripperCommand {
        width: 0.5,
        speed: 0.1,
        force: 10.0,
    };
    assert!(matches!(
        arm.gripper(&wide),
        Err(DriverError::OutOfRange { .. })
    ));
    assert_eq!(arm.read().unwrap().q, before.q);
}

/// A Cartesian velocity command moves the end effector by velocity x time. A robot-paced arm
/// may run cycles its client did not answer in time (the robot then keeps the last command,
/// or slows); the bound grows by the distance the command covers in those cycles, no more.
pub fn tracks_cartesian_velocity<D: ArmDriver>(mut arm: D) {
    arm.start().unwrap();
    let first = arm.read().unwrap();
    let (p0, t0) = (first.ee_position, first.time);
    let periods = (0.5 / arm.period()).round() as usize;
    let speed = 0.1f64.hypot(0.05);
    run(
        &mut arm,
        ArmCommand::CartesianVelocity([0.0, 0.1, 0.05, 0.0, 0.0, 0.0]),
        periods,
    );
    run(&mut arm, ArmCommand::Hold, periods / 5);
    let last = arm.read().unwrap();
    let cycles = ((last.time - t0) / arm.period()).round() as usize;
    let unanswered = cycles.saturating_sub(periods + periods / 5);
    let bound = 2e-3 + speed * unanswered as f64 * arm.period();
    let want = [p0[0], p0[1] + 0.05, p0[2] + 0.025];
    let err = distance(last.ee_position, want);
    assert!(
        err < bound,
        "ended {err} m from where the command leads (bound {bound} m: {unanswered} cycles not answered in time)"
    );
}

/// Joint velocity commands respect the velocity limits and the position limits.
pub fn respects_joint_limits<D: ArmDriver>(mut arm: D) {
    arm.start().unwrap();
    let (limits, vmax) = (arm.joint_limits(), arm.velocity_limits());
    let mut v = [0.0; DOF];
    v[3] = 10.0; // towards joint 4's upper limit, far beyond its velocity limit
    v[5] = -10.0; // towards joint 6's lower limit
    for _ in 0..(3.0 / arm.period()) as usize {
        arm.command(&ArmCommand::JointVelocity(v)).unwrap();
        let s = arm.read().unwrap();
        for i in 0..DOF {
            assert!(
                s.dq[i].abs() <= vmax[i] * 1.1,
                "joint {i} at {} rad/s, limit {}",
                s.dq[i],
                vmax[i]
            );
            assert!(
                s.q[i] >= limits[i].0 - 1e-3 && s.q[i] <= limits[i].1 + 1e-3,
                "joint {i} at {}",
                s.q[i]
            );
        }
    }
    let s = arm.read().unwrap();
    assert!(
        s.q[3] > limits[3].1 - 0.05,
        "joint 4 did not reach its upper limit: {}",
        s.q[3]
    );
}

/// The gripper moves to the commanded width.
pub fn gripper_moves<D: ArmDriver>(mut arm: D) {
    arm.start().unwrap();
    arm.gripper(&GripperCommand {
        width: 0.02,
        speed: 0.1,
        force: 20.0,
    })
    .unwrap();
    let periods = (1.0 / arm.period()) as usize;
    run(&mut arm, ArmCommand::Hold, periods);
    let w = arm.read().unwrap().gripper_width;
    assert!((w - 0.02).abs() < 2e-3, "gripper at {w} m, commanded 0.02");
}

/// Instantiates every conformance check as a `#[test]` for the driver built by `$make`.
#[macro_export]
macro_rules! conformance_tests {
    ($make:expr) => {
        #[test]
        fn conformance_lifecycle() {
            $crate::conformance::lifecycle($make)
        }
        #[test]
        fn conformance_state_is_consistent() {
            $crate::conformance::state_is_consistent($make)
        }
        #[test]
        fn conformance_hold_keeps_pose() {
            $crate::conformance::hold_keeps_pose($make)
        }
        #[test]
        fn conformance_refuses_non_finite() {
            $crate::conformance::refuses_non_finite($make)
        }
        #[test]
        fn conformance_tracks_cartesian_velocity() {
            $crate::conformance::tracks_cartesian_velocity($make)
        }
        #[test]
        fn conformance_respects_joint_limits() {
            $crate::conformance::respects_joint_limits($make)
        }
        #[test]
        fn conformance_gripper_moves() {
            $crate::conformance::gripper_moves($make)
        }
    };
}
