//! What a state says about the robot: its mode, and the 41 error and reflex flags by name.

use super::ERRORS;

/// `robot_mode` of a state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotMode {
    /// Any other mode.
    Other = 0,
    /// Idle: ready for a Move.
    Idle = 1,
    /// A motion runs.
    Move = 2,
    /// Hand guiding.
    Guiding = 3,
    /// A reflex stopped the robot; recover with AutomaticErrorRecovery.
    Reflex = 4,
    /// The user stop is pressed.
    UserStopped = 5,
    /// Error recovery runs.
    AutomaticErrorRecovery = 6,
}

impl RobotMode {
    /// The mode with number `n` (unknown numbers: `Other`).
    pub fn from_code(n: u8) -> Self {
        match n {
            1 => Self::Idle,
            2 => Self::Move,
            3 => Self::Guiding,
            4 => Self::Reflex,
            5 => Self::UserStopped,
            6 => Self::AutomaticErrorRecovery,
            _ => Self::Other,
        }
    }

    /// Its name, as libfranka prints it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Other => "other",
            Self::Idle => "idle",
            Self::Move => "move",
            Self::Guiding => "guiding",
            Self::Reflex => "reflex",
            Self::UserStopped => "user stopped",
            Self::AutomaticErrorRecovery => "automatic error recovery",
        }
    }
}

/// The names of the 41 error (and reflex reason) flags, in order (the same in v5 and v10).
pub const ERROR_NAMES: [&str; ERRORS] = [
    "joint_position_limits_violation",
    "cartesian_position_limits_violation",
    "self_collision_avoidance_violation",
    "joint_velocity_violation",
    "cartesian_velocity_violation",
    "force_control_safety_violation",
    "joint_reflex",
    "cartesian_reflex",
    "max_goal_pose_deviation_violation",
    "max_path_pose_deviation_violation",
    "cartesian_velocity_profile_safety_violation",
    "joint_position_motion_generator_start_pose_invalid",
    "joint_motion_generator_position_limits_violation",
    "joint_motion_generator_velocity_limits_violation",
    "joint_motion_generator_velocity_discontinuity",
    "joint_motion_generator_acceleration_discontinuity",
    "cartesian_position_motion_generator_start_pose_invalid",
    "cartesian_motion_generator_elbow_limit_violation",
    "cartesian_motion_generator_velocity_limits_violation",
    "cartesian_motion_generator_velocity_discontinuity",
    "cartesian_motion_generator_acceleration_discontinuity",
    "cartesian_motion_generator_elbow_sign_inconsistent",
    "cartesian_motion_generator_start_elbow_invalid",
    "force_controller_desired_force_tolerance_violation",
    "start_elbow_sign_inconsistent",
    "communication_constraints_violation",
    "power_limit_violation",
    "cartesian_motion_generator_joint_position_limits_violation",
    "cartesian_motion_generator_joint_velocity_limits_violation",
    "cartesian_motion_generator_joint_velocity_discontinuity",
    "cartesian_motion_generator_joint_acceleration_discontinuity",
    "cartesian_position_motion_generator_invalid_frame",
    "controller_torque_discontinuity",
    "joint_p2p_insufficient_torque_for_planning",
    "tau_j_range_violation",
    "instability_detected",
    "joint_move_in_wrong_direction",
    "cartesian_spline_motion_generator_violation",
    "joint_via_motion_generator_planning_joint_limit_violation",
    "base_acceleration_initialization_timeout",
    "base_acceleration_invalid_reading",
];

/// Index of `communication_constraints_violation` (20 lost commands in a row).
pub const COMMUNICATION_CONSTRAINTS_VIOLATION: usize = 25;
/// Index of `cartesian_velocity_violation`.
pub const CARTESIAN_VELOCITY_VIOLATION: usize = 4;
/// Index of `joint_velocity_violation`.
pub const JOINT_VELOCITY_VIOLATION: usize = 3;
/// Index of `joint_position_limits_violation`.
pub const JOINT_POSITION_LIMITS_VIOLATION: usize = 0;
/// Index of `cartesian_reflex` (a collision detected at the end effector).
pub const CARTESIAN_REFLEX: usize = 7;

/// A set of the 41 flags as a bit mask (bit i: flag i).
pub fn flags_mask(flags: &[bool; ERRORS]) -> u64 {
    flags
        .iter()
        .enumerate()
        .fold(0, |m, (i, &f)| m | (u64::from(f) << i))
}

/// The names of the flags set in `mask`, comma separated (cold path: allocates).
pub fn flag_names(mask: u64) -> String {
    let names: Vec<&str> = (0..ERRORS)
        .filter(|i| mask & (1 << i) != 0)
        .map(|i| ERROR_NAMES[i])
        .collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}
