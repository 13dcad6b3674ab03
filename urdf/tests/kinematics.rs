//! Kinematics of the bundled Panda: FK against pinocchio, the Jacobian against finite
//! differences, and the differential IK tracking a twist.

use std::path::PathBuf;
use std::process::Command;

use advice_urdf::{DiffIk, PANDA_BASE, PANDA_READY, PANDA_TCP, RobotModel};
use nalgebra::{Matrix6xX, Vector6};

/// A small deterministic generator for test configurations.
struct Lcg(u64);
impl Lcg {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        lo + (hi - lo) * ((self.0 >> 11) as f64 / (1u64 << 53) as f64)
    }
}

fn workspace() -> PathBuf {
    // Cargo sets CARGO_MANIFEST_DIR for the test process too; prefer it to the compile-time
    // value, which is stale when a target directory is shared between two checkouts.
    std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn python() -> PathBuf {
    std::env::var_os("ADVICE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join(".venv/bin/python"))
}

fn random_configs(n: usize, seed: u64) -> Vec<Vec<f64>> {
    let arm = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let mut rng = Lcg(seed);
    (0..n)
        .map(|_| {
            arm.joints
                .iter()
                .map(|j| rng.uniform(j.lower, j.upper))
                .collect()
        })
        .collect()
}

#[test]
fn fk_agrees_with_pinocchio_over_100_random_configurations() {
    let arm = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let qs = random_configs(100, 7);
    let poses: Vec<[f64; 7]> = qs
        .iter()
        .map(|q| {
            let p = arm.forward_kinematics(q);
            let r = p.rotation;
            [
                p.translation.x,
                p.translation.y,
                p.translation.z,
                r.i,
                r.j,
                r.k,
                r.w,
            ]
        })
        .collect();
    let spec = format!(
        "{{\"urdf\": \"{}\", \"frame\": \"{PANDA_TCP}\", \"q\": {:?}, \"poses\": {:?}}}",
        workspace().join("urdf/robots/panda.urdf").display(),
        qs,
        poses
    );
    let file = std::env::temp_dir().join(format!("advice-fk-{}.json", std::process::id()));
    std::fs::write(&file, spec).unwrap();
    let out = Command::new(python())
        .arg(workspace().join("tests/python/fk_check.py"))
        .arg(&file)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {:?} ({e}); run .ci/test once to create .venv",
                python()
            )
        });
    assert!(
        out.status.success(),
        "pinocchio check failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["n"], 100);
    let (pos, rot) = (
        report["max_pos_err"].as_f64().unwrap(),
        report["max_rot_err"].as_f64().unwrap(),
    );
    assert!(pos < 1e-6, "position error {pos} m");
    assert!(rot < 1e-6, "rotation error {rot} rad");
}

#[test]
fn jacobian_matches_finite_differences() {
    let arm = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let mut jac = Matrix6xX::zeros(7);
    for q in random_configs(20, 3) {
        let pose = arm.jacobian(&q, &mut jac);
        for i in 0..7 {
            let h = 1e-6;
            let mut qp = q.clone();
            qp[i] += h;
            let moved = arm.forward_kinematics(&qp);
            let dp = (moved.translation.vector - pose.translation.vector) / h;
            let dr = (moved.rotation * pose.rotation.inverse()).scaled_axis() / h;
            for k in 0..3 {
                assert!((dp[k] - jac[(k, i)]).abs() < 1e-5, "linear J[{k},{i}]");
                assert!((dr[k] - jac[(k + 3, i)]).abs() < 1e-5, "angular J[{k},{i}]");
            }
        }
    }
}

#[test]
fn diff_ik_tracks_a_cartesian_velocity_and_respects_limits() {
    let arm = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let ik = DiffIk::default();
    let mut q = PANDA_READY.to_vec();
    let start = arm.forward_kinematics(&q);
    let mut jac = Matrix6xX::zeros(7);
    let mut qdot = vec![0.0; 7];
    let dt = 1e-3;
    let twist = Vector6::new(0.1, -0.05, 0.08, 0.0, 0.0, 0.0);
    for _ in 0..1000 {
        arm.jacobian(&q, &mut jac);
        ik.solve(&arm, &jac, &q, &PANDA_READY, &twist, dt, &mut qdot);
        for (qi, vi) in q.iter_mut().zip(&qdot) {
            *qi += vi * dt;
        }
    }
    let end = arm.forward_kinematics(&q);
    let moved = end.translation.vector - start.translation.vector;
    let wanted = twist.fixed_rows::<3>(0).into_owned();
    assert!(
        (moved - wanted).norm() < 0.03 * wanted.norm(),
        "moved {moved:?}, wanted {wanted:?}"
    );
    assert!(end.rotation.angle_to(&start.rotation) < 1e-2);

    // Driving far along +x runs into the reach of the arm: every joint must stay in its limits.
    let push = Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for _ in 0..5000 {
        arm.jacobian(&q, &mut jac);
        ik.solve(&arm, &jac, &q, &PANDA_READY, &push, dt, &mut qdot);
        for ((qi, vi), joint) in q.iter_mut().zip(&qdot).zip(&arm.joints) {
            assert!(
                vi.abs() <= joint.velocity + 1e-9,
                "{} velocity {vi}",
                joint.name
            );
            *qi += vi * dt;
            assert!(joint.within_limits(*qi), "{} at {qi}", joint.name);
        }
    }
}

#[test]
fn solve_pose_reaches_targets_in_the_workspace() {
    let arm = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let ready = arm.forward_kinematics(&PANDA_READY);
    let ik = DiffIk {
        damping: 0.01,
        limit_margin: 0.05,
        posture_gain: 1.0,
    };
    for target in [
        [0.35, 0.0, 0.22],
        [0.65, 0.15, 0.32],
        [0.4, -0.12, 0.12],
        [0.5, 0.0, 0.11],
    ] {
        let goal = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(target[0], target[1], target[2]),
            ready.rotation,
        );
        let q = ik
            .solve_pose(&arm, &goal, &PANDA_READY, 500, 1e-6)
            .unwrap_or_else(|| panic!("no solution for {target:?}"));
        let reached = arm.forward_kinematics(&q);
        assert!((reached.translation.vector - goal.translation.vector).norm() < 1e-5);
        assert!(
            arm.joints
                .iter()
                .zip(&q)
                .all(|(j, qi)| j.within_limits(*qi))
        );
    }
}

#[test]
fn dynamics_match_pinocchio() {
    let model = RobotModel::panda();
    let dynamics = model.dynamics(PANDA_BASE, PANDA_TCP).unwrap();
    let qs = random_configs(100, 7);
    let speeds = random_configs(100, 8);
    let accels = random_configs(100, 9);
    let (mut tau, mut grav, mut cor, mut mass) = (vec![], vec![], vec![], vec![]);
    for k in 0..100 {
        let (q, qd, qdd) = (&qs[k], &speeds[k], &accels[k]);
        let mut t = [0.0; 7];
        dynamics.inverse_dynamics(q, qd, qdd, advice_urdf::GRAVITY, &mut t);
        tau.push(t.to_vec());
        dynamics.gravity(q, &mut t);
        grav.push(t.to_vec());
        dynamics.coriolis(q, qd, &mut t);
        cor.push(t.to_vec());
        let m = dynamics.mass_matrix(q);
        assert!((m.clone() - m.transpose()).abs().max() < 1e-12, "symmetric");
        mass.push(m.transpose().iter().copied().collect::<Vec<f64>>());
    }
    let spec = serde_json::json!({
        "urdf": workspace().join("urdf/robots/panda.urdf"),
        "q": qs, "qd": speeds, "qdd": accels,
        "tau": tau, "gravity": grav, "coriolis": cor, "mass": mass,
    });
    let file = std::env::temp_dir().join(format!("advice-dyn-{}.json", std::process::id()));
    std::fs::write(&file, spec.to_string()).unwrap();
    let out = Command::new(python())
        .arg(workspace().join("tests/python/dynamics_check.py"))
        .arg(&file)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "pinocchio: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["n"], 100);
    eprintln!("largest errors against pinocchio: {report}");
    for what in ["tau", "gravity", "coriolis", "mass"] {
        let e = report[what].as_f64().unwrap();
        assert!(
            e < 1e-6,
            "{what}: largest error {e} against pinocchio ({report})"
        );
    }
    // And not trivially: gravity at the ready pose is far from zero.
    let mut g = [0.0; 7];
    dynamics.gravity(&advice_urdf::PANDA_READY, &mut g);
    assert!(g.iter().map(|x| x.abs()).sum::<f64>() > 10.0, "{g:?}");
}
