//! Behaviour of the simulated arm: holding, tracking, agreement with the kinematic model.

use advice_drivers::{ArmCommand, ArmDriver, Scene, SimArm, SimConfig};

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

#[test]
fn holds_its_pose_under_gravity() {
    let mut arm = SimArm::panda(SimConfig::default(), Scene::Empty).unwrap();
    arm.start().unwrap();
    let s0 = arm.read().unwrap();
    for _ in 0..3000 {
        arm.command(&ArmCommand::Hold).unwrap();
    }
    let s1 = arm.read().unwrap();
    let sag = dist(s0.ee_position, s1.ee_position);
    eprintln!("sag over 3 s: {sag:e} m; tau {:?}", s1.tau);
    assert!(sag < 1e-4, "sagged {sag} m");
    let hand_z = arm.hand_pose().translation.z;
    assert!(
        (hand_z - (s1.ee_position[2] + 0.1034)).abs() < 1e-3,
        "rapier hand {hand_z} vs model"
    );
}

#[test]
fn tracks_cartesian_velocity() {
    let mut arm = SimArm::panda(SimConfig::default(), Scene::Empty).unwrap();
    arm.start().unwrap();
    let s0 = arm.read().unwrap();
    let v = [0.1, -0.05, -0.1];
    for _ in 0..1000 {
        arm.command(&ArmCommand::CartesianVelocity([
            v[0], v[1], v[2], 0.0, 0.0, 0.0,
        ]))
        .unwrap();
    }
    for _ in 0..200 {
        arm.command(&ArmCommand::Hold).unwrap();
    }
    let s1 = arm.read().unwrap();
    let want = [
        s0.ee_position[0] + v[0],
        s0.ee_position[1] + v[1],
        s0.ee_position[2] + v[2],
    ];
    let err = dist(s1.ee_position, want);
    eprintln!("tracking error after 1 s: {err:e} m");
    assert!(err < 2e-3, "ended {err} m from the integrated target");
    let q0 =
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(s0.ee_orientation));
    let q1 =
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(s1.ee_orientation));
    assert!(q0.angle_to(&q1) < 1e-2);
}

#[test]
fn same_commands_give_a_bit_identical_trajectory() {
    let run = || {
        let mut arm =
            SimArm::panda(SimConfig::default(), Scene::PickPlace(Default::default())).unwrap();
        arm.start().unwrap();
        let mut trace = Vec::new();
        for i in 0..600 {
            let s = (i as f64 * 0.01).sin();
            arm.command(&ArmCommand::CartesianVelocity([
                0.1 * s,
                0.05,
                -0.05 * s,
                0.0,
                0.0,
                0.2 * s,
            ]))
            .unwrap();
            let st = arm.read().unwrap();
            trace.extend(st.q.iter().chain(&st.dq).map(|x| x.to_bits()));
            trace.extend(arm.object().unwrap().0.iter().map(|x| x.to_bits()));
        }
        trace
    };
    assert!(run() == run(), "two runs with the same commands diverged");
}
