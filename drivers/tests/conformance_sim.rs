//! The driver conformance suite, run against the simulated arm in each scene, with the default
//! physics and with the faster one of docs/sim.md (4 ms steps of four substeps; rigid fingers in
//! the peg scene).

use advice_drivers::{PegInHole, PickPlace, Scene, SimArm, SimConfig};

mod empty {
    use super::*;
    advice_drivers::conformance_tests!(SimArm::panda(SimConfig::default(), Scene::Empty).unwrap());
}

mod peg_scene {
    use super::*;
    advice_drivers::conformance_tests!(
        SimArm::panda(SimConfig::default(), Scene::PegInHole(PegInHole::default())).unwrap()
    );
}

mod pick_scene {
    use super::*;
    advice_drivers::conformance_tests!(
        SimArm::panda(SimConfig::default(), Scene::PickPlace(PickPlace::default())).unwrap()
    );
}

/// The faster physics: 4 ms steps of four 1 ms substeps.
fn fast(rigid_fingers: bool) -> SimConfig {
    SimConfig {
        dt: 0.004,
        solver_iterations: 4,
        rigid_fingers,
        ..SimConfig::default()
    }
}

mod peg_scene_fast {
    use super::*;
    advice_drivers::conformance_tests!(
        SimArm::panda(fast(true), Scene::PegInHole(PegInHole::default())).unwrap()
    );
}

mod pick_scene_fast {
    use super::*;
    advice_drivers::conformance_tests!(
        SimArm::panda(fast(false), Scene::PickPlace(PickPlace::default())).unwrap()
    );
}

#[test]
fn rigid_fingers_are_refused_where_the_task_grasps_and_hold_their_width_elsewhere() {
    use advice_drivers::{ArmDriver, GripperCommand};
    let refused = SimArm::panda(fast(true), Scene::PickPlace(PickPlace::default()));
    let message = refused.err().expect("refused").to_string();
    assert!(message.contains("sim.rigid_fingers"), "{message}");
    let peg = PegInHole::default();
    let mut arm = SimArm::panda(fast(true), Scene::PegInHole(peg.clone())).unwrap();
    arm.start().unwrap();
    assert_eq!(arm.read().unwrap().gripper_width, peg.peg_side);
    let open = GripperCommand {
        width: 0.08,
        speed: 0.1,
        force: 20.0,
    };
    assert!(arm.gripper(&open).is_err(), "rigid fingers accepted 0.08");
    // The merged fingers' frames are still reported, beside the hand's.
    let names: Vec<String> = arm.link_poses().map(|(n, _)| n.to_string()).collect();
    for name in ["panda_hand", "panda_leftfinger", "panda_rightfinger"] {
        assert!(
            names.iter().any(|n| n == name),
            "{name} missing from {names:?}"
        );
    }
}
