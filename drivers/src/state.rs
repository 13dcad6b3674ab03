//! What a driver reports and what it accepts.

/// Joints of a Franka arm.
pub const DOF: usize = 7;

/// One sample of the arm's state, in the base frame. Plain old data: copied by value through
/// the real-time loop and into shared memory.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C)]
pub struct RobotState {
    /// Driver time in seconds since `start` (simulated time for the sim arm).
    pub time: f64,
    /// Joint positions (rad).
    pub q: [f64; DOF],
    /// Joint velocities (rad/s).
    pub dq: [f64; DOF],
    /// Measured joint torques (N m). The sim arm estimates them (see `SimArm`).
    pub tau: [f64; DOF],
    /// Commanded joint positions the joint controller tracks (rad).
    pub q_d: [f64; DOF],
    /// End-effector (TCP) position (m).
    pub ee_position: [f64; 3],
    /// End-effector orientation as a unit quaternion `[x, y, z, w]`.
    pub ee_orientation: [f64; 4],
    /// End-effector twist: linear (m/s) then angular (rad/s).
    pub ee_velocity: [f64; 6],
    /// Distance between the fingers (m).
    pub gripper_width: f64,
    /// Fraction of the last 100 commands the robot received (FCI's
    /// `control_command_success_rate`; the sim arm: 1 while started, else 0).
    pub command_success_rate: f64,
    /// Active errors: bit i is FCI error flag i (`fci::wire::ERROR_NAMES`); 0 on the sim arm.
    pub errors: u64,
    /// What caused the last reflex, as the same bit mask.
    pub reflex_reason: u64,
    /// FCI `robot_mode`: 0 other, 1 idle, 2 move, 3 guiding, 4 reflex, 5 user stopped,
    /// 6 automatic error recovery (the sim arm: 2 while started, else 1).
    pub robot_mode: u8,
}

/// A motion command for one control period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArmCommand {
    /// Hold the current commanded pose.
    Hold,
    /// Joint velocities (rad/s).
    JointVelocity([f64; DOF]),
    /// End-effector twist in the base frame: linear (m/s), then angular (rad/s).
    CartesianVelocity([f64; 6]),
}

/// A gripper command: move the fingers to `width`, pressing with at most `force` when blocked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperCommand {
    /// Target distance between the fingers (m).
    pub width: f64,
    /// Finger speed (m/s).
    pub speed: f64,
    /// Maximum grasp force (N).
    pub force: f64,
}

impl GripperCommand {
    /// Checks the command against a Franka Hand's ranges: finite, width in [0, 0.08] m,
    /// speed in [0, 0.2] m/s, force in [0, 140] N.
    pub fn validate(&self) -> Result<(), crate::DriverError> {
        if !(self.width.is_finite() && self.speed.is_finite() && self.force.is_finite()) {
            return Err(crate::DriverError::NonFinite { what: "gripper" });
        }
        for (what, value, min, max) in [
            ("gripper width", self.width, 0.0, 0.08),
            ("gripper speed", self.speed, 0.0, 0.2),
            ("gripper force", self.force, 0.0, 140.0),
        ] {
            if !(min..=max).contains(&value) {
                return Err(crate::DriverError::OutOfRange {
                    what,
                    value,
                    min,
                    max,
                });
            }
        }
        Ok(())
    }
}

impl ArmCommand {
    /// Whether every number in the command is finite.
    pub fn is_finite(&self) -> bool {
        match self {
            Self::Hold => true,
            Self::JointVelocity(v) => v.iter().all(|x| x.is_finite()),
            Self::CartesianVelocity(v) => v.iter().all(|x| x.is_finite()),
        }
    }
}
