//! The Franka Control Interface on the wire: one module for both ends (the [`FciArm`] client
//! and the `SimRobot` server), so they cannot disagree.
//!
//! Everything is packed little-endian with no padding, as libfranka's
//! `research_interface` headers (`#pragma pack(1)`) lay it out. Two versions are spoken:
//! FCI 5 (the Panda, libfranka 0.9; f64 state, 2373 bytes) and FCI 10 (the FR3, libfranka
//! 0.18-0.21; f32 state with accelerometers, 1377 bytes). Commands are f64 in both (370 and
//! 371 bytes). Encoding and decoding use caller buffers: nothing here allocates per cycle.
//!
//! [`FciArm`]: super::FciArm

/// TCP port of the robot's command service.
pub const COMMAND_PORT: u16 = 1337;
/// TCP port of the gripper's command service.
pub const GRIPPER_PORT: u16 = 1338;
/// Gripper protocol version (both robots).
pub const GRIPPER_VERSION: u16 = 3;
/// Size of a robot TCP header: `u32 command, u32 command_id, u32 size`.
pub const HEADER: usize = 12;
/// Size of a gripper TCP header: `u16 command, u32 command_id, u32 size`.
pub const GRIPPER_HEADER: usize = 10;
/// Size of a gripper state datagram.
pub const GRIPPER_STATE: usize = 23;
/// Number of error and reflex flags in a state.
pub const ERRORS: usize = 41;
/// The largest state or command datagram of any version.
pub const MAX_DATAGRAM: usize = 2373;

/// An FCI protocol version this crate speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Version {
    /// FCI 5: Franka Emika Panda (FER), libfranka 0.9.x.
    V5,
    /// FCI 10: Franka Research 3, libfranka 0.18-0.21.
    V10,
}

impl Version {
    /// The number on the wire.
    pub fn number(self) -> u16 {
        match self {
            Self::V5 => 5,
            Self::V10 => 10,
        }
    }

    /// The version with this number, if spoken here.
    pub fn from_number(n: u16) -> Option<Self> {
        match n {
            5 => Some(Self::V5),
            10 => Some(Self::V10),
            _ => None,
        }
    }

    /// Bytes of one robot state datagram.
    pub fn state_size(self) -> usize {
        match self {
            Self::V5 => 2373,
            Self::V10 => 1377,
        }
    }

    /// Bytes of one robot command datagram.
    pub fn command_size(self) -> usize {
        match self {
            Self::V5 => 370,
            Self::V10 => 371,
        }
    }

    /// Bytes of a Move request's payload.
    pub fn move_size(self) -> usize {
        match self {
            Self::V5 => 56,
            Self::V10 => 113,
        }
    }

    /// The robot it stands for, for messages.
    pub fn robot(self) -> &'static str {
        match self {
            Self::V5 => "Panda (FCI 5)",
            Self::V10 => "FR3 (FCI 10)",
        }
    }
}

/// The robot's TCP services. Their numbers differ between versions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Version handshake and the client's UDP port.
    Connect,
    /// Start a motion generator and/or controller.
    Move,
    /// Stop the running motion.
    StopMove,
    /// v5 only: a virtual wall's limits.
    GetCartesianLimit,
    /// Collision thresholds.
    SetCollisionBehavior,
    /// Joint impedance stiffness.
    SetJointImpedance,
    /// Cartesian impedance stiffness.
    SetCartesianImpedance,
    /// Guiding (hand-guiding) axes.
    SetGuidingMode,
    /// End effector to stiffness frame.
    SetEEToK,
    /// Nominal end effector to end effector.
    SetNEToEE,
    /// The load's mass, centre and inertia.
    SetLoad,
    /// v5 only: internal filter frequencies.
    SetFilters,
    /// Clear a reflex and go back to idle.
    AutomaticErrorRecovery,
    /// v10: the robot's URDF.
    GetRobotModel,
    /// v5: the robot's model library (a shared object).
    LoadModelLibrary,
}

const V5_COMMANDS: [Command; 14] = [
    Command::Connect,
    Command::Move,
    Command::StopMove,
    Command::GetCartesianLimit,
    Command::SetCollisionBehavior,
    Command::SetJointImpedance,
    Command::SetCartesianImpedance,
    Command::SetGuidingMode,
    Command::SetEEToK,
    Command::SetNEToEE,
    Command::SetLoad,
    Command::SetFilters,
    Command::AutomaticErrorRecovery,
    Command::LoadModelLibrary,
];

const V10_COMMANDS: [Command; 12] = [
    Command::Connect,
    Command::Move,
    Command::StopMove,
    Command::SetCollisionBehavior,
    Command::SetJointImpedance,
    Command::SetCartesianImpedance,
    Command::SetGuidingMode,
    Command::SetEEToK,
    Command::SetNEToEE,
    Command::SetLoad,
    Command::AutomaticErrorRecovery,
    Command::GetRobotModel,
];

impl Command {
    fn table(v: Version) -> &'static [Command] {
        match v {
            Version::V5 => &V5_COMMANDS,
            Version::V10 => &V10_COMMANDS,
        }
    }

    /// Its number in version `v`, if `v` has it.
    pub fn code(self, v: Version) -> Option<u32> {
        Self::table(v)
            .iter()
            .position(|&c| c == self)
            .map(|i| i as u32)
    }

    /// The command with number `code` in version `v`.
    pub fn from_code(code: u32, v: Version) -> Option<Self> {
        Self::table(v).get(code as usize).copied()
    }

    /// Bytes of the request's payload (after the header) in version `v`; `None` for a
    /// payload of no fixed size.
    pub fn request_size(self, v: Version) -> usize {
        match self {
            Self::Connect => 4,
            Self::Move => v.move_size(),
            Self::StopMove | Self::AutomaticErrorRecovery | Self::GetRobotModel => 0,
            Self::GetCartesianLimit => 4,
            Self::SetCollisionBehavior => 4 * 7 * 8 + 4 * 6 * 8,
            Self::SetJointImpedance => 7 * 8,
            Self::SetCartesianImpedance => 6 * 8,
            Self::SetGuidingMode => 7,
            Self::SetEEToK | Self::SetNEToEE => 16 * 8,
            Self::SetLoad => 13 * 8,
            Self::SetFilters => 5 * 8,
            Self::LoadModelLibrary => 2,
        }
    }
}

/// A TCP message header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Header {
    /// The command's number.
    pub command: u32,
    /// Chosen by the client; the response echoes it.
    pub command_id: u32,
    /// Bytes of the whole message, header included.
    pub size: u32,
}

impl Header {
    /// Writes the header into `out[..12]`.
    pub fn encode(&self, out: &mut [u8]) {
        out[0..4].copy_from_slice(&self.command.to_le_bytes());
        out[4..8].copy_from_slice(&self.command_id.to_le_bytes());
        out[8..12].copy_from_slice(&self.size.to_le_bytes());
    }

    /// Reads a header from `b[..12]`.
    pub fn decode(b: &[u8]) -> Self {
        Self {
            command: u32_at(b, 0),
            command_id: u32_at(b, 4),
            size: u32_at(b, 8),
        }
    }
}

/// A gripper TCP message header (`u16 command`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GripperHeader {
    /// Connect 0, Homing 1, Grasp 2, Move 3, Stop 4.
    pub command: u16,
    /// Chosen by the client; the response echoes it.
    pub command_id: u32,
    /// Bytes of the whole message, header included.
    pub size: u32,
}

impl GripperHeader {
    /// Writes the header into `out[..10]`.
    pub fn encode(&self, out: &mut [u8]) {
        out[0..2].copy_from_slice(&self.command.to_le_bytes());
        out[2..6].copy_from_slice(&self.command_id.to_le_bytes());
        out[6..10].copy_from_slice(&self.size.to_le_bytes());
    }

    /// Reads a header from `b[..10]`.
    pub fn decode(b: &[u8]) -> Self {
        Self {
            command: u16::from_le_bytes([b[0], b[1]]),
            command_id: u32_at(b, 2),
            size: u32_at(b, 6),
        }
    }
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// Reads `n` f64 values from `b` at `at`.
pub fn f64s<const N: usize>(b: &[u8], at: usize) -> [f64; N] {
    std::array::from_fn(|i| {
        let s = at + 8 * i;
        f64::from_le_bytes(b[s..s + 8].try_into().expect("8 bytes"))
    })
}

/// Writes `v` as f64 values into `out` at `at`.
pub fn put_f64s(out: &mut [u8], at: usize, v: &[f64]) {
    for (i, x) in v.iter().enumerate() {
        out[at + 8 * i..at + 8 * i + 8].copy_from_slice(&x.to_le_bytes());
    }
}

/// Move's controller modes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerMode {
    /// The robot's joint impedance controller.
    JointImpedance = 0,
    /// The robot's Cartesian impedance controller.
    CartesianImpedance = 1,
    /// Torques from the client.
    ExternalController = 2,
}

/// Move's motion generator modes (`None`: v10 only, torque control alone).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MotionMode {
    /// Joint positions from the client.
    JointPosition = 0,
    /// Joint velocities from the client.
    JointVelocity = 1,
    /// An end-effector pose from the client.
    CartesianPosition = 2,
    /// An end-effector twist from the client.
    CartesianVelocity = 3,
    /// No motion generator (v10).
    None = 4,
}

impl MotionMode {
    /// The mode with number `n` in version `v`.
    pub fn from_code(n: u32, v: Version) -> Option<Self> {
        match (n, v) {
            (0, _) => Some(Self::JointPosition),
            (1, _) => Some(Self::JointVelocity),
            (2, _) => Some(Self::CartesianPosition),
            (3, _) => Some(Self::CartesianVelocity),
            (4, Version::V10) => Some(Self::None),
            _ => None,
        }
    }

    /// The mode the state reports while this one runs (`motion_generator_mode`).
    pub fn state_code(self) -> u8 {
        match self {
            Self::JointPosition => 1,
            Self::JointVelocity => 2,
            Self::CartesianPosition => 3,
            Self::CartesianVelocity => 4,
            Self::None => 5,
        }
    }
}

impl ControllerMode {
    /// The mode with number `n`.
    pub fn from_code(n: u32) -> Option<Self> {
        match n {
            0 => Some(Self::JointImpedance),
            1 => Some(Self::CartesianImpedance),
            2 => Some(Self::ExternalController),
            _ => None,
        }
    }
}

/// A Move request (deviations and maximum velocities are carried, not used).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveRequest {
    /// Raw controller mode.
    pub controller_mode: u32,
    /// Raw motion generator mode.
    pub motion_mode: u32,
    /// Path deviation: translation, rotation, elbow.
    pub path_deviation: [f64; 3],
    /// Goal pose deviation: translation, rotation, elbow.
    pub goal_deviation: [f64; 3],
}

impl MoveRequest {
    /// Writes the payload for version `v` into `out` (`v.move_size()` bytes).
    pub fn encode(&self, v: Version, out: &mut [u8]) {
        out[..v.move_size()].fill(0);
        out[0..4].copy_from_slice(&self.controller_mode.to_le_bytes());
        out[4..8].copy_from_slice(&self.motion_mode.to_le_bytes());
        put_f64s(out, 8, &self.path_deviation);
        put_f64s(out, 32, &self.goal_deviation);
    }

    /// Reads the payload.
    pub fn decode(b: &[u8]) -> Self {
        Self {
            controller_mode: u32_at(b, 0),
            motion_mode: u32_at(b, 4),
            path_deviation: f64s(b, 8),
            goal_deviation: f64s(b, 32),
        }
    }
}

/// A Move response's status, by name (its number depends on the version).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MoveStatus {
    /// The motion finished.
    Success,
    /// The motion runs; commands are expected every cycle.
    MotionStarted,
    /// Another Move or a StopMove ended it.
    Preempted,
    /// v10: ended by a safety function.
    PreemptedDueToActivatedSafetyFunctions,
    /// v10: refused while a safety function is active.
    CommandRejectedDueToActivatedSafetyFunctions,
    /// Refused: the robot cannot move now (not idle, in a reflex, ...).
    CommandNotPossibleRejected,
    /// Refused: the start pose is singular.
    StartAtSingularPoseRejected,
    /// Refused: a mode or argument is not valid.
    InvalidArgumentRejected,
    /// Ended by a reflex (`reflex_reason` says which).
    ReflexAborted,
    /// Ended by the emergency stop.
    EmergencyAborted,
    /// Ended by the user stop (external activation device).
    InputErrorAborted,
    /// Ended for another reason.
    Aborted,
}

const MOVE_V5: [MoveStatus; 10] = [
    MoveStatus::Success,
    MoveStatus::MotionStarted,
    MoveStatus::Preempted,
    MoveStatus::CommandNotPossibleRejected,
    MoveStatus::StartAtSingularPoseRejected,
    MoveStatus::InvalidArgumentRejected,
    MoveStatus::ReflexAborted,
    MoveStatus::EmergencyAborted,
    MoveStatus::InputErrorAborted,
    MoveStatus::Aborted,
];

const MOVE_V10: [MoveStatus; 12] = [
    MoveStatus::Success,
    MoveStatus::MotionStarted,
    MoveStatus::Preempted,
    MoveStatus::PreemptedDueToActivatedSafetyFunctions,
    MoveStatus::CommandRejectedDueToActivatedSafetyFunctions,
    MoveStatus::CommandNotPossibleRejected,
    MoveStatus::StartAtSingularPoseRejected,
    MoveStatus::InvalidArgumentRejected,
    MoveStatus::ReflexAborted,
    MoveStatus::EmergencyAborted,
    MoveStatus::InputErrorAborted,
    MoveStatus::Aborted,
];

impl MoveStatus {
    fn table(v: Version) -> &'static [MoveStatus] {
        match v {
            Version::V5 => &MOVE_V5,
            Version::V10 => &MOVE_V10,
        }
    }

    /// The number in version `v` (v10-only statuses map to `Aborted` in v5).
    pub fn code(self, v: Version) -> u8 {
        let t = Self::table(v);
        t.iter()
            .position(|&s| s == self)
            .or_else(|| t.iter().position(|&s| s == MoveStatus::Aborted))
            .unwrap_or(0) as u8
    }

    /// The status with number `n` in version `v`.
    pub fn from_code(n: u8, v: Version) -> Option<Self> {
        Self::table(v).get(n as usize).copied()
    }
}

/// The status of the other services: 0 is success in every version and service; the other
/// numbers differ per service and version, so they travel as numbers with a name for
/// messages.
pub fn status_name(command: Command, code: u8, v: Version) -> &'static str {
    const SETTER_V5: [&str; 3] = ["success", "command not possible", "invalid argument"];
    const SETTER_V10: [&str; 4] = [
        "success",
        "command not possible",
        "invalid argument",
        "rejected: a safety function is active",
    ];
    const STOP_V5: [&str; 5] = [
        "success",
        "command not possible",
        "emergency aborted",
        "reflex aborted",
        "aborted",
    ];
    const STOP_V10: [&str; 6] = [
        "success",
        "command not possible",
        "rejected: a safety function is active",
        "emergency aborted",
        "reflex aborted",
        "aborted",
    ];
    const RECOVERY_V5: [&str; 6] = [
        "success",
        "command not possible",
        "manual error recovery required",
        "reflex aborted",
        "emergency aborted",
        "aborted",
    ];
    const RECOVERY_V10: [&str; 7] = [
        "success",
        "command not possible",
        "rejected: a safety function is active",
        "manual error recovery required",
        "reflex aborted",
        "emergency aborted",
        "aborted",
    ];
    let table: &[&str] = match (command, v) {
        (Command::StopMove, Version::V5) => &STOP_V5,
        (Command::StopMove, Version::V10) => &STOP_V10,
        (Command::AutomaticErrorRecovery, Version::V5) => &RECOVERY_V5,
        (Command::AutomaticErrorRecovery, Version::V10) => &RECOVERY_V10,
        (Command::Connect, _) => &["success", "incompatible library version"],
        (Command::LoadModelLibrary, _) => &["success", "error"],
        (_, Version::V5) => &SETTER_V5,
        (_, Version::V10) => &SETTER_V10,
    };
    table
        .get(code as usize)
        .copied()
        .unwrap_or("unknown status")
}

/// The `StopMove` status "command not possible" (1 in both versions).
pub const NOT_POSSIBLE: u8 = 1;
/// Setter status "invalid argument" (2 in both versions).
pub const INVALID_ARGUMENT: u8 = 2;

mod flags;
mod state;

pub use flags::*;
pub use state::*;

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> WireState {
        let mut s = WireState {
            message_id: 123_456_789,
            robot_mode: RobotMode::Move as u8,
            motion_generator_mode: 4,
            controller_mode: 1,
            control_command_success_rate: 0.5,
            ..WireState::default()
        };
        s.q = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
        s.o_t_ee[12..15].copy_from_slice(&[0.3, -0.25, 0.5]);
        s.theta[6] = 1.25;
        s.dtheta[0] = -0.5;
        s.accelerometer_bottom[17] = 9.75;
        s.errors[COMMUNICATION_CONSTRAINTS_VIOLATION] = true;
        s.reflex_reason[CARTESIAN_REFLEX] = true;
        s
    }

    #[test]
    fn states_have_the_sizes_and_offsets_of_libfranka() {
        let s = sample();
        for v in [Version::V5, Version::V10] {
            let mut buf = vec![0u8; v.state_size()];
            s.encode(v, &mut buf);
            let back = WireState::decode(&buf, v).unwrap();
            assert_eq!(
                back.q,
                s.q.map(|x| if v == Version::V10 {
                    f64::from(x as f32)
                } else {
                    x
                })
            );
            assert_eq!(back.robot_mode, 2);
            assert_eq!(back.errors, s.errors);
            assert_eq!(back.reflex_reason, s.reflex_reason);
            assert_eq!(back.control_command_success_rate, 0.5);
            assert!(WireState::decode(&buf[1..], v).is_err());
        }
        // The v10 offsets of fci.md.
        let mut b = vec![0u8; 1377];
        s.encode(Version::V10, &mut b);
        let f32_at = |at: usize| f32::from_le_bytes(b[at..at + 4].try_into().unwrap());
        assert_eq!(f32_at(8 + 4 * 12), 0.3); // O_T_EE translation x, column-major
        assert_eq!(f32_at(596 + 4 * 3), -2.356); // q[3]
        assert_eq!(f32_at(1088 + 4 * 6), 1.25); // theta[6]
        assert_eq!(f32_at(1116), -0.5); // dtheta[0]
        assert_eq!(f32_at(1216 + 4 * 17), 9.75); // accelerometer_bottom, last
        assert_eq!(b[1288], 4); // motion_generator_mode
        assert_eq!(b[1289], 1); // controller_mode
        assert_eq!(b[1290 + COMMUNICATION_CONSTRAINTS_VIOLATION], 1);
        assert_eq!(b[1331 + CARTESIAN_REFLEX], 1);
        assert_eq!(b[1372], 2); // robot_mode
        assert_eq!(f32_at(1373), 0.5);
        // v5: f64 everywhere, success rate in the last 8 bytes.
        let mut b = vec![0u8; 2373];
        s.encode(Version::V5, &mut b);
        assert_eq!(f64s::<1>(&b, 8 + 8 * 12), [0.3]);
        assert_eq!(b[2364], 2); // robot_mode
        assert_eq!(f64s::<1>(&b, 2365), [0.5]);
    }

    #[test]
    fn commands_round_trip_and_refuse_wrong_sizes() {
        let c = WireCommand {
            message_id: 42,
            o_dp_ee_c: [0.1, -0.2, 0.3, 0.0, 0.0, 0.05],
            dq_c: [0.5; 7],
            motion_generation_finished: true,
            torque_command_finished: true,
            ..WireCommand::default()
        };
        let mut b = [0u8; 371];
        c.encode(Version::V10, &mut b);
        assert_eq!(WireCommand::decode(&b, Version::V10).unwrap(), c);
        assert_eq!(f64s::<1>(&b, 248), [0.1]);
        assert_eq!(b[313], 1);
        let v5 = WireCommand::decode(&b[..370], Version::V5).unwrap();
        assert!(!v5.torque_command_finished && v5.motion_generation_finished);
        let e = WireCommand::decode(&b[..300], Version::V10).unwrap_err();
        assert!(e.to_string().contains("300 bytes, expected 371"), "{e}");
    }

    #[test]
    fn command_numbers_and_statuses_follow_the_version() {
        assert_eq!(Command::GetRobotModel.code(Version::V10), Some(11));
        assert_eq!(Command::GetRobotModel.code(Version::V5), None);
        assert_eq!(Command::AutomaticErrorRecovery.code(Version::V5), Some(12));
        assert_eq!(Command::AutomaticErrorRecovery.code(Version::V10), Some(10));
        assert_eq!(
            Command::from_code(13, Version::V5),
            Some(Command::LoadModelLibrary)
        );
        assert_eq!(Command::from_code(12, Version::V10), None);
        assert_eq!(MoveStatus::ReflexAborted.code(Version::V5), 6);
        assert_eq!(MoveStatus::ReflexAborted.code(Version::V10), 8);
        assert_eq!(
            MoveStatus::from_code(5, Version::V10),
            Some(MoveStatus::CommandNotPossibleRejected)
        );
        assert_eq!(MotionMode::from_code(4, Version::V5), None);
        assert_eq!(
            flag_names(1 << COMMUNICATION_CONSTRAINTS_VIOLATION | 1 << CARTESIAN_REFLEX),
            "cartesian_reflex, communication_constraints_violation"
        );
        let mut flags = [false; ERRORS];
        flags[40] = true;
        assert_eq!(flags_mask(&flags), 1 << 40);
    }

    #[test]
    fn gripper_state_is_23_bytes() {
        let g = GripperState {
            message_id: 7,
            width: 0.04,
            max_width: 0.08,
            is_grasped: true,
            temperature: 31,
        };
        let mut b = [0u8; GRIPPER_STATE];
        g.encode(&mut b);
        assert_eq!(GripperState::decode(&b).unwrap(), g);
        assert!(GripperState::decode(&b[..22]).is_err());
    }
}
