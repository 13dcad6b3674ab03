//! The driver trait every arm backend implements.

use crate::state::{ArmCommand, GripperCommand, RobotState};

/// What a driver can fail at.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DriverError {
    /// A command arrived before `start` or after `stop`.
    #[error("the driver is not started: call start() before commanding")]
    NotStarted,
    /// A command held NaN or infinity; it was not applied.
    #[error("refused a non-finite {what} command")]
    NonFinite {
        /// "arm" or "gripper".
        what: &'static str,
    },
    /// A command was out of the driver's range; it was not applied.
    #[error("refused {what}: {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// The field.
        what: &'static str,
        /// The value given.
        value: f64,
        /// Allowed minimum.
        min: f64,
        /// Allowed maximum.
        max: f64,
    },
    /// The connection to the robot is gone (the real robot, or a robot server).
    #[error("lost the robot: {0}")]
    Lost(String),
    /// The robot stopped or refused a motion: a reflex, the user stop, an error (the message
    /// names the robot mode, the Move status and the error flags).
    #[error("{0}")]
    Reflex(String),
    /// The robot sent something this driver does not understand, or speaks another version.
    #[error("protocol: {0}")]
    Protocol(String),
}

/// A Franka-like arm: read its state, command it once per control period.
///
/// `read` and `command` are the real-time path: they must not allocate or block beyond the
/// driver's own I/O. `command` ends one control period: on the sim arm it advances the physics
/// by [`ArmDriver::period`], on a real robot it sends the packet of this cycle.
pub trait ArmDriver {
    /// Prepares the arm for commands. The default does nothing.
    fn start(&mut self) -> Result<(), DriverError> {
        Ok(())
    }

    /// Ends commanding; the arm holds its pose. The default does nothing.
    fn stop(&mut self) -> Result<(), DriverError> {
        Ok(())
    }

    /// The latest state. Real-time.
    fn read(&mut self) -> Result<RobotState, DriverError>;

    /// Applies `command` for one control period. Real-time.
    fn command(&mut self, command: &ArmCommand) -> Result<(), DriverError>;

    /// Sets the gripper target; it is pursued over the following periods.
    fn gripper(&mut self, command: &GripperCommand) -> Result<(), DriverError>;

    /// The control period (s): 1 ms for a Franka.
    fn period(&self) -> f64;

    /// Joint position limits `(lower, upper)` (rad).
    fn joint_limits(&self) -> [(f64, f64); crate::DOF];

    /// Joint velocity limits (rad/s).
    fn velocity_limits(&self) -> [f64; crate::DOF];
    /// Whether the arm sets the pace: `read` waits for the robot's next state (FCI), so the
    /// loop must not sleep on a clock of its own. The default (false): the loop's clock paces.
    fn robot_paced(&self) -> bool {
        false
    }
}
