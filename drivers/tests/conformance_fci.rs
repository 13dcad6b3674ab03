//! The driver conformance suite, run against `FciArm` speaking to `SimRobot` (the sim arm
//! behind the FCI wire protocol) over loopback, as an FR3 (FCI 10) and as a Panda (FCI 5).

use advice_drivers::fci::RobotThread;
use advice_drivers::{
    ArmCommand, ArmDriver, DriverError, FciArm, FciConfig, GripperCommand, RobotState, Scene,
    SimArm, SimConfig, SimRobot, SimRobotConfig,
};
use advice_urdf::{PANDA_BASE, PANDA_TCP, PANDA_URDF, RobotModel};

/// An `FciArm` connected to a robot of its own; the robot stops when it is dropped.
pub struct Hil {
    arm: FciArm,
    _robot: RobotThread,
    /// One robot-and-client pair at a time: each is two 1 kHz wall-clock loops, and a dozen
    /// of them on two cores lose 20 commands in a row (the robot's reflex), as a real robot
    /// would. Dropped last.
    _serial: std::sync::MutexGuard<'static, ()>,
}

static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

pub fn hil(version: u16) -> Hil {
    let serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let sim = SimArm::panda(SimConfig::default(), Scene::Empty).unwrap();
    let config = SimRobotConfig {
        port: 0,
        gripper_port: 0,
        version,
        ..SimRobotConfig::default()
    };
    let robot =
        RobotThread::spawn(SimRobot::new(sim, config, PANDA_URDF.to_string()).unwrap()).unwrap();
    let chain = RobotModel::panda().chain(PANDA_BASE, PANDA_TCP).unwrap();
    let arm = FciArm::connect(
        FciConfig {
            address: robot.address.to_string(),
            gripper_port: robot.gripper.unwrap().port(),
            ..FciConfig::default()
        },
        chain,
    )
    .unwrap();
    Hil {
        arm,
        _robot: robot,
        _serial: serial,
    }
}

impl ArmDriver for Hil {
    fn start(&mut self) -> Result<(), DriverError> {
        self.arm.start()
    }
    fn stop(&mut self) -> Result<(), DriverError> {
        self.arm.stop()
    }
    fn read(&mut self) -> Result<RobotState, DriverError> {
        self.arm.read()
    }
    fn command(&mut self, c: &ArmCommand) -> Result<(), DriverError> {
        self.arm.command(c)
    }
    fn gripper(&mut self, c: &GripperCommand) -> Result<(), DriverError> {
        self.arm.gripper(c)
    }
    fn period(&self) -> f64 {
        self.arm.period()
    }
    fn joint_limits(&self) -> [(f64, f64); 7] {
        self.arm.joint_limits()
    }
    fn velocity_limits(&self) -> [f64; 7] {
        self.arm.velocity_limits()
    }
    fn robot_paced(&self) -> bool {
        true
    }
}

mod fr3_v10 {
    advice_drivers::conformance_tests!(super::hil(10));
}

mod panda_v5 {
    advice_drivers::conformance_tests!(super::hil(5));
}
