//! `advice-drivers`: the [`ArmDriver`] trait, its conformance suite, [`SimArm`] (the Franka
//! Panda simulated in rapier3d), and [`FciArm`] (a real Panda or FR3 over the Franka Control
//! Interface) with [`SimRobot`] (the sim arm served behind that protocol).
//!
//! ```
//! use advice_drivers::{ArmCommand, ArmDriver, Scene, SimArm, SimConfig};
//! let mut arm = SimArm::panda(SimConfig::default(), Scene::Empty).unwrap();
//! arm.start().unwrap();
//! let z0 = arm.read().unwrap().ee_position[2];
//! for _ in 0..200 {
//!     arm.command(&ArmCommand::CartesianVelocity([0.0, 0.0, 0.1, 0.0, 0.0, 0.0])).unwrap();
//! }
//! let z1 = arm.read().unwrap().ee_position[2];
//! assert!((z1 - z0 - 0.02).abs() < 2e-3, "rose {}", z1 - z0);
//! ```

pub mod conformance;
mod driver;
pub mod fci;
pub mod sim;
mod state;

pub use driver::{ArmDriver, DriverError};
pub use fci::{FciArm, FciConfig, SimRobot, SimRobotConfig};
pub use sim::{PegInHole, PickPlace, Scene, SimArm, SimConfig, SimError};
pub use state::{ArmCommand, DOF, GripperCommand, RobotState};
