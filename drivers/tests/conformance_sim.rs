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

/// The faster physics: 4 ms steps of four 1 ms substeps, the fixed links merged.
fn fast(rigid_fingers: bool) -> SimConfig {
    SimConfig {
        dt: 0.004,
        solver_iterations: 4,
        rigid_fingers,
        merge_fixed_links: true,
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

#[test]
fn the_hand_merged_into_link7_moves_as_the_jointed_hand_and_is_still_reported() {
    use advice_drivers::{ArmCommand, ArmDriver, GripperCommand};
    // The same commands to the pick scene's arm as built from the URDF and with its fixed
    // links merged (the hand into link7): a Cartesian sweep down and sideways, the fingers
    // closing on the way.
    let build = |merge: bool| {
        let config = SimConfig {
            merge_fixed_links: merge,
            ..SimConfig::default()
        };
        let mut arm = SimArm::panda(config, Scene::PickPlace(PickPlace::default())).unwrap();
        arm.start().unwrap();
        arm
    };
    let (mut jointed, mut merged) = (build(false), build(true));
    let start = jointed.hand_pose().translation.vector;
    let close = GripperCommand {
        width: 0.03,
        speed: 0.1,
        force: 20.0,
    };
    let (mut worst_q, mut worst_hand, mut worst_width) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..2000 {
        let t = k as f64 * jointed.period();
        let twist = [0.1 * (3.0 * t).sin(), 0.08, -0.05, 0.0, 0.0, 0.2];
        if k == 500 {
            jointed.gripper(&close).unwrap();
            merged.gripper(&close).unwrap();
        }
        for arm in [&mut jointed, &mut merged] {
            arm.command(&ArmCommand::CartesianVelocity(twist)).unwrap();
        }
        let (a, b) = (jointed.read().unwrap(), merged.read().unwrap());
        for i in 0..a.q.len() {
            worst_q = worst_q.max((a.q[i] - b.q[i]).abs());
        }
        worst_width = worst_width.max((a.gripper_width - b.gripper_width).abs());
        let gap = jointed.hand_pose().translation.vector - merged.hand_pose().translation.vector;
        worst_hand = worst_hand.max(gap.norm());
    }
    // The motion is the same up to rounding, and the arm did move.
    assert!(worst_q < 1e-3, "joints apart by {worst_q} rad");
    assert!(worst_hand < 1e-3, "hands apart by {worst_hand} m");
    assert!(worst_width < 1e-3, "openings apart by {worst_width} m");
    let moved = (jointed.hand_pose().translation.vector - start).norm();
    assert!(moved > 0.1, "the hand moved {moved} m");
    // The merged hand is reported where the jointed one is, and with the same links.
    let names = |arm: &SimArm| {
        let mut n: Vec<String> = arm.link_poses().map(|(n, _)| n.to_string()).collect();
        n.sort();
        n
    };
    assert_eq!(names(&jointed), names(&merged));
    let hand = |arm: &SimArm| {
        arm.link_poses()
            .find(|(n, _)| *n == "panda_hand")
            .map(|(_, p)| p)
            .unwrap()
    };
    let gap = hand(&jointed).translation.vector - hand(&merged).translation.vector;
    assert!(gap.norm() < 1e-3, "{gap}");
    assert!(
        hand(&merged)
            .rotation
            .angle_to(&merged.hand_pose().rotation)
            < 1e-9
    );
}
