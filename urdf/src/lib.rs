//! `advice-urdf`: robot descriptions and kinematics.
//!
//! Owns the bundled Franka Panda (`robots/panda.urdf`), URDF loading with errors that name the
//! element and the line, serial chains between two links, forward kinematics, the geometric
//! Jacobian, damped-least-squares differential IK, and rigid-body dynamics (inverse dynamics,
//! gravity, Coriolis, mass matrix, as libfranka's `Model`), all on nalgebra in f64. It knows nothing
//! of physics, tasks or learning.
//!
//! ```
//! use advice_urdf::{RobotModel, PANDA_BASE, PANDA_TCP};
//! let panda = RobotModel::panda();
//! let arm = panda.chain(PANDA_BASE, PANDA_TCP).unwrap();
//! assert_eq!(arm.dof(), 7);
//! let tcp = arm.forward_kinematics(&advice_urdf::PANDA_READY);
//! assert!((tcp.translation.z - 0.4869).abs() < 1e-3);
//! ```

mod chain;
mod dynamics;
mod error;
mod ik;
mod model;

pub use chain::{Chain, ChainJoint, JointKind, origin_to_isometry};
pub use dynamics::{Body, Dynamics, GRAVITY};
pub use error::UrdfError;
pub use ik::{DiffIk, MAX_DOF};
pub use model::{PANDA_SOURCE, PANDA_URDF, RobotModel};
/// The urdf-rs version rapier3d-urdf is built on.
pub use rapier3d_urdf::urdf_rs;

/// Base link of the bundled Panda.
pub const PANDA_BASE: &str = "panda_link0";
/// Tool centre point of the bundled Panda (between the fingertips).
pub const PANDA_TCP: &str = "panda_hand_tcp";
/// The hand link of the bundled Panda (parent of the fingers).
pub const PANDA_HAND: &str = "panda_hand";
/// The two finger joints (the second mimics the first).
pub const PANDA_FINGERS: [&str; 2] = ["panda_finger_joint1", "panda_finger_joint2"];
/// Franka's "ready" pose: hand pointing down in front of the robot.
pub const PANDA_READY: [f64; 7] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];
