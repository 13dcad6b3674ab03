//! The per-cycle datagrams: the robot's state (v5: f64, v10: f32 with accelerometers), the
//! client's command, the gripper's state.

use super::{ERRORS, GRIPPER_STATE, RobotMode, Version, f64s, put_f64s, u32_at};

macro_rules! state_fields {
    ($($name:ident: $n:literal),* $(,)?) => {
        /// A robot state, in f64 whatever the version (v10 sends f32). Field names are
        /// libfranka's, in snake case.
        #[derive(Debug, Clone, Copy, PartialEq)]
        #[allow(missing_docs)]
        pub struct WireState {
            /// The robot's cycle counter: one per millisecond.
            pub message_id: u64,
            $(pub $name: [f64; $n],)*
            /// v10 only: accelerometer readings of six joints (top), x y z each.
            pub accelerometer_top: [f64; 18],
            /// v10 only: accelerometer readings of six joints (bottom), x y z each.
            pub accelerometer_bottom: [f64; 18],
            /// `motion_generator_mode` (idle 0, joint position 1, joint velocity 2,
            /// Cartesian position 3, Cartesian velocity 4, none 5).
            pub motion_generator_mode: u8,
            /// `controller_mode` (joint impedance 0, Cartesian impedance 1, external 2, other 3).
            pub controller_mode: u8,
            /// Errors active now.
            pub errors: [bool; ERRORS],
            /// What caused the last reflex.
            pub reflex_reason: [bool; ERRORS],
            /// `robot_mode` (see [`RobotMode`]).
            pub robot_mode: u8,
            /// Fraction of the last 100 commands received (0 without a motion).
            pub control_command_success_rate: f64,
        }

        impl Default for WireState {
            fn default() -> Self {
                Self {
                    message_id: 0,
                    $($name: [0.0; $n],)*
                    accelerometer_top: [0.0; 18],
                    accelerometer_bottom: [0.0; 18],
                    motion_generator_mode: 0,
                    controller_mode: 0,
                    errors: [false; ERRORS],
                    reflex_reason: [false; ERRORS],
                    robot_mode: RobotMode::Idle as u8,
                    control_command_success_rate: 0.0,
                }
            }
        }

        impl WireState {
            /// Writes the state as version `v` into `out[..v.state_size()]`.
            pub fn encode(&self, v: Version, out: &mut [u8]) {
                let mut w = Cursor { at: 8, wide: v == Version::V5 };
                out[0..8].copy_from_slice(&self.message_id.to_le_bytes());
                $(w.put(out, &self.$name);)*
                if v == Version::V10 {
                    w.put(out, &self.accelerometer_top);
                    w.put(out, &self.accelerometer_bottom);
                }
                self.put_tail(out, w.at, v);
            }

            /// Reads a state of version `v` from `b`, which must be `v.state_size()` bytes.
            pub fn decode(b: &[u8], v: Version) -> Result<Self, WireError> {
                if b.len() != v.state_size() {
                    return Err(WireError::Size { what: "robot state", expected: v.state_size(), got: b.len() });
                }
                let mut s = Self::default();
                let mut r = Cursor { at: 8, wide: v == Version::V5 };
                s.message_id = u64::from_le_bytes(b[0..8].try_into().expect("8 bytes"));
                $(r.get(b, &mut s.$name);)*
                if v == Version::V10 {
                    r.get(b, &mut s.accelerometer_top);
                    r.get(b, &mut s.accelerometer_bottom);
                }
                s.get_tail(b, r.at, v);
                Ok(s)
            }
        }
    };
}

state_fields! {
    o_t_ee: 16, o_t_ee_d: 16, f_t_ee: 16, ee_t_k: 16, f_t_ne: 16, ne_t_ee: 16,
    m_ee: 1, i_ee: 9, f_x_cee: 3, m_load: 1, i_load: 9, f_x_cload: 3,
    elbow: 2, elbow_d: 2,
    tau_j: 7, tau_j_d: 7, dtau_j: 7, q: 7, q_d: 7, dq: 7, dq_d: 7, ddq_d: 7,
    joint_contact: 7, cartesian_contact: 6, joint_collision: 7, cartesian_collision: 6,
    tau_ext_hat_filtered: 7, o_f_ext_hat_k: 6, k_f_ext_hat_k: 6,
    o_dp_ee_d: 6, o_ddp_o: 3, elbow_c: 2, delbow_c: 2, ddelbow_c: 2,
    o_t_ee_c: 16, o_dp_ee_c: 6, o_ddp_ee_c: 6, theta: 7, dtheta: 7,
}

impl WireState {
    fn put_tail(&self, out: &mut [u8], at: usize, v: Version) {
        out[at] = self.motion_generator_mode;
        out[at + 1] = self.controller_mode;
        for i in 0..ERRORS {
            out[at + 2 + i] = u8::from(self.errors[i]);
            out[at + 2 + ERRORS + i] = u8::from(self.reflex_reason[i]);
        }
        let at = at + 2 + 2 * ERRORS;
        out[at] = self.robot_mode;
        match v {
            Version::V5 => out[at + 1..at + 9]
                .copy_from_slice(&self.control_command_success_rate.to_le_bytes()),
            Version::V10 => out[at + 1..at + 5]
                .copy_from_slice(&(self.control_command_success_rate as f32).to_le_bytes()),
        }
    }

    fn get_tail(&mut self, b: &[u8], at: usize, v: Version) {
        self.motion_generator_mode = b[at];
        self.controller_mode = b[at + 1];
        for i in 0..ERRORS {
            self.errors[i] = b[at + 2 + i] != 0;
            self.reflex_reason[i] = b[at + 2 + ERRORS + i] != 0;
        }
        let at = at + 2 + 2 * ERRORS;
        self.robot_mode = b[at];
        self.control_command_success_rate = match v {
            Version::V5 => f64::from_le_bytes(b[at + 1..at + 9].try_into().expect("8 bytes")),
            Version::V10 => f64::from(f32::from_le_bytes(
                b[at + 1..at + 5].try_into().expect("4 bytes"),
            )),
        };
    }
}

/// Walks a state's float arrays: 8 bytes (v5) or 4 (v10) each.
struct Cursor {
    at: usize,
    wide: bool,
}

impl Cursor {
    fn put(&mut self, out: &mut [u8], v: &[f64]) {
        for &x in v {
            if self.wide {
                out[self.at..self.at + 8].copy_from_slice(&x.to_le_bytes());
                self.at += 8;
            } else {
                out[self.at..self.at + 4].copy_from_slice(&(x as f32).to_le_bytes());
                self.at += 4;
            }
        }
    }

    fn get(&mut self, b: &[u8], v: &mut [f64]) {
        for x in v {
            if self.wide {
                *x = f64::from_le_bytes(b[self.at..self.at + 8].try_into().expect("8 bytes"));
                self.at += 8;
            } else {
                *x = f64::from(f32::from_le_bytes(
                    b[self.at..self.at + 4].try_into().expect("4 bytes"),
                ));
                self.at += 4;
            }
        }
    }
}

/// One cycle's command: motion generator and controller parts (f64 in every version).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WireCommand {
    /// The `message_id` of the state this answers.
    pub message_id: u64,
    /// Joint positions.
    pub q_c: [f64; 7],
    /// Joint velocities.
    pub dq_c: [f64; 7],
    /// End-effector pose (column-major 4x4).
    pub o_t_ee_c: [f64; 16],
    /// End-effector twist: linear, then angular.
    pub o_dp_ee_c: [f64; 6],
    /// Elbow.
    pub elbow_c: [f64; 2],
    /// Whether `elbow_c` is set.
    pub valid_elbow: bool,
    /// The motion generator's last command.
    pub motion_generation_finished: bool,
    /// Joint torques of an external controller.
    pub tau_j_d: [f64; 7],
    /// v7+: the controller's last command.
    pub torque_command_finished: bool,
}

impl WireCommand {
    /// Writes the command as version `v` into `out[..v.command_size()]`.
    pub fn encode(&self, v: Version, out: &mut [u8]) {
        out[0..8].copy_from_slice(&self.message_id.to_le_bytes());
        put_f64s(out, 8, &self.q_c);
        put_f64s(out, 64, &self.dq_c);
        put_f64s(out, 120, &self.o_t_ee_c);
        put_f64s(out, 248, &self.o_dp_ee_c);
        put_f64s(out, 296, &self.elbow_c);
        out[312] = u8::from(self.valid_elbow);
        out[313] = u8::from(self.motion_generation_finished);
        put_f64s(out, 314, &self.tau_j_d);
        if v == Version::V10 {
            out[370] = u8::from(self.torque_command_finished);
        }
    }

    /// Reads a command of version `v` from `b`, which must be `v.command_size()` bytes.
    pub fn decode(b: &[u8], v: Version) -> Result<Self, WireError> {
        if b.len() != v.command_size() {
            return Err(WireError::Size {
                what: "robot command",
                expected: v.command_size(),
                got: b.len(),
            });
        }
        Ok(Self {
            message_id: u64::from_le_bytes(b[0..8].try_into().expect("8 bytes")),
            q_c: f64s(b, 8),
            dq_c: f64s(b, 64),
            o_t_ee_c: f64s(b, 120),
            o_dp_ee_c: f64s(b, 248),
            elbow_c: f64s(b, 296),
            valid_elbow: b[312] != 0,
            motion_generation_finished: b[313] != 0,
            tau_j_d: f64s(b, 314),
            torque_command_finished: v == Version::V10 && b[370] != 0,
        })
    }
}

/// The gripper's state datagram.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GripperState {
    /// Cycle counter.
    pub message_id: u32,
    /// Finger distance (m).
    pub width: f64,
    /// Finger distance when open (m).
    pub max_width: f64,
    /// Whether an object is held.
    pub is_grasped: bool,
    /// Temperature (deg C).
    pub temperature: u16,
}

impl GripperState {
    /// Writes the 23-byte datagram.
    pub fn encode(&self, out: &mut [u8]) {
        out[0..4].copy_from_slice(&self.message_id.to_le_bytes());
        put_f64s(out, 4, &[self.width, self.max_width]);
        out[20] = u8::from(self.is_grasped);
        out[21..23].copy_from_slice(&self.temperature.to_le_bytes());
    }

    /// Reads a 23-byte datagram.
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        if b.len() != GRIPPER_STATE {
            return Err(WireError::Size {
                what: "gripper state",
                expected: GRIPPER_STATE,
                got: b.len(),
            });
        }
        let [width, max_width] = f64s(b, 4);
        Ok(Self {
            message_id: u32_at(b, 0),
            width,
            max_width,
            is_grasped: b[20] != 0,
            temperature: u16::from_le_bytes([b[21], b[22]]),
        })
    }
}

/// A message that does not fit the protocol.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// A datagram or payload of the wrong size.
    #[error("{what}: {got} bytes, expected {expected} (incorrect object size)")]
    Size {
        /// What was being read.
        what: &'static str,
        /// Bytes the version defines.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
}
