//! The driver conformance suite, run against `FciArm` speaking to franka-sim (a MuJoCo FR3
//! robot server from PyPI, an FCI 10 implementation independent of this project) driving the
//! bundled Panda's arm, each test with its own server on a loopback address of its own. `.ci/test` installs franka-sim in a
//! venv of its own and sets `ADVICE_FRANKA_SIM_PYTHON`.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};

use advice_drivers::{
    ArmCommand, ArmDriver, DriverError, FciArm, FciConfig, GripperCommand, RobotState,
};
use advice_urdf::{PANDA_BASE, PANDA_TCP, RobotModel};

/// `FciArm` connected to a franka-sim of its own, stopped when dropped.
pub struct FrankaSim {
    arm: Option<FciArm>,
    server: Child,
}

impl Drop for FrankaSim {
    fn drop(&mut self) {
        drop(self.arm.take());
        let _ = self.server.kill();
        let _ = self.server.wait();
    }
}

fn python() -> PathBuf {
    std::env::var_os("ADVICE_FRANKA_SIM_PYTHON")
        .map(PathBuf::from)
        .expect("ADVICE_FRANKA_SIM_PYTHON: a Python with franka-sim (.ci/test sets it up)")
}

pub fn franka_sim(host: &str) -> FrankaSim {
    // Cargo sets CARGO_MANIFEST_DIR for the test process too; prefer it to the compile-time
    // value, which is stale when a target directory is shared between two checkouts.
    let root = std::env::var_os("CARGO_MANIFEST_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
        .join("..");
    // Its stderr goes to a file, named with its last lines if it does not start.
    let err_path = std::env::temp_dir().join(format!(
        "advice-franka-sim-{}-{host}.err",
        std::process::id()
    ));
    let mut server = Command::new(python())
        .arg(root.join("tests/python/franka_sim_server.py"))
        .arg(root.join("urdf/robots/panda.urdf"))
        .args([host, "10"])
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .expect("start franka-sim");
    let mut line = String::new();
    BufReader::new(server.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    if !line.contains("listening") {
        let _ = server.wait();
        let err = std::fs::read_to_string(&err_path).unwrap_or_default();
        let tail: Vec<&str> = err.lines().rev().take(12).collect();
        let tail: Vec<&str> = tail.into_iter().rev().collect();
        panic!(
            "franka-sim did not start: {line:?}; its stderr ends:\n{}",
            tail.join("\n")
        );
    }
    let _ = std::fs::remove_file(&err_path);
    let chain = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let config = FciConfig {
        address: host.to_string(),
        version: 10,
        ..FciConfig::default()
    };
    // The server binds a moment after it says so.
    let mut arm = None;
    for _ in 0..50 {
        match FciArm::connect(config.clone(), chain.clone()) {
            Ok(a) => {
                arm = Some(a);
                break;
            }
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(100)),
        }
    }
    FrankaSim {
        arm: Some(arm.expect("connect to franka-sim")),
        server,
    }
}

impl FrankaSim {
    fn arm(&mut self) -> &mut FciArm {
        self.arm.as_mut().expect("connected")
    }
}

impl ArmDriver for FrankaSim {
    fn start(&mut self) -> Result<(), DriverError> {
        self.arm().start()
    }
    fn stop(&mut self) -> Result<(), DriverError> {
        self.arm().stop()
    }
    fn read(&mut self) -> Result<RobotState, DriverError> {
        self.arm().read()
    }
    fn command(&mut self, c: &ArmCommand) -> Result<(), DriverError> {
        self.arm().command(c)
    }
    fn gripper(&mut self, c: &GripperCommand) -> Result<(), DriverError> {
        self.arm().gripper(c)
    }
    fn period(&self) -> f64 {
        0.001
    }
    fn joint_limits(&self) -> [(f64, f64); 7] {
        self.arm.as_ref().unwrap().joint_limits()
    }
    fn velocity_limits(&self) -> [f64; 7] {
        self.arm.as_ref().unwrap().velocity_limits()
    }
    fn robot_paced(&self) -> bool {
        true
    }
}

#[test]
fn conformance_lifecycle() {
    advice_drivers::conformance::lifecycle(franka_sim("127.0.0.41"))
}
#[test]
fn conformance_state_is_consistent() {
    advice_drivers::conformance::state_is_consistent(franka_sim("127.0.0.42"))
}
#[test]
fn conformance_hold_keeps_pose() {
    advice_drivers::conformance::hold_keeps_pose(franka_sim("127.0.0.43"))
}
#[test]
fn conformance_refuses_non_finite() {
    advice_drivers::conformance::refuses_non_finite(franka_sim("127.0.0.44"))
}
// `tracks_cartesian_velocity` is not run here: franka-sim's Cartesian velocity controller does
// not track a twist with the bundled Panda's arm (see docs/fci.md: the twist arrives intact and
// its own reported pose moves as ours does, but its resolved-rate servo drifts in the null space
// of joints 1 and 3, aligned at the ready pose). What the driver owes it is checked instead:
/// The twist `FciArm` streams is what franka-sim says it received and desires, and the pose it
/// reports for its end effector (link 7, its `O_T_EE` with the default `F_T_EE`) is the one the
/// driver's kinematics compute from the same joint positions.
#[test]
fn franka_sim_receives_the_twist_and_reports_the_pose_our_model_computes() {
    let mut arm = franka_sim("127.0.0.45");
    arm.start().unwrap();
    let twist = [0.0, 0.1, 0.05, 0.0, 0.0, 0.0];
    let link7 = RobotModel::panda()
        .chain(PANDA_BASE, "panda_link7")
        .unwrap();
    let mut worst_pose = 0.0f64;
    for _ in 0..500 {
        arm.command(&ArmCommand::CartesianVelocity(twist)).unwrap();
        arm.read().unwrap();
        let w = arm.arm.as_ref().unwrap().wire_state();
        let p = link7.forward_kinematics(&w.q).translation.vector;
        let reported = [w.o_t_ee[12], w.o_t_ee[13], w.o_t_ee[14]];
        worst_pose = worst_pose.max(
            (0..3)
                .map(|k| (p[k] - reported[k]).powi(2))
                .sum::<f64>()
                .sqrt(),
        );
    }
    let w = arm.arm.as_ref().unwrap().wire_state();
    // After the driver's acceleration ramp the twist goes out unchanged (franka-sim keeps
    // it in single precision).
    for k in 0..6 {
        assert!(
            (w.o_dp_ee_c[k] - twist[k]).abs() < 1e-7 && (w.o_dp_ee_d[k] - twist[k]).abs() < 1e-7,
            "received {:?}, desired {:?}, sent {twist:?}",
            w.o_dp_ee_c,
            w.o_dp_ee_d
        );
    }
    eprintln!("largest distance between franka-sim's O_T_EE and our link 7: {worst_pose:e} m");
    // franka-sim's pose is one physics step (1 ms) apart from its joint positions: 7e-5 m at
    // the 0.07 m/s this motion reaches; a wrong frame or joint order is centimetres off.
    assert!(worst_pose < 2e-4, "{worst_pose} m");
    arm.stop().unwrap();
}
#[test]
fn conformance_respects_joint_limits() {
    advice_drivers::conformance::respects_joint_limits(franka_sim("127.0.0.46"))
}
#[test]
fn conformance_gripper_moves() {
    advice_drivers::conformance::gripper_moves(franka_sim("127.0.0.47"))
}
