//! The robot's TCP command service: Connect, Move, StopMove, recovery, the model, Set*.

use std::net::SocketAddr;
use std::time::Instant;

use super::{Client, Motion, SimRobot};
use crate::fci::wire::{
    self, Command, ControllerMode, HEADER, Header, MotionMode, MoveRequest, MoveStatus, RobotMode,
    WireCommand,
};

impl SimRobot {
    /// Reads and answers what the client sent; false when the connection is over.
    pub(super) fn serve_tcp(&mut self, c: &mut Client) -> bool {
        if !c.receive() {
            return false;
        }
        while c.buf.len() >= HEADER {
            let h = Header::decode(&c.buf);
            if (h.size as usize) < HEADER || h.size > 1 << 20 {
                self.refuse(format!(
                    "garbage from {}: a message of {} bytes (command {}); closing the connection",
                    c.peer, h.size, h.command
                ));
                return false;
            }
            if c.buf.len() < h.size as usize {
                break;
            }
            let msg: Vec<u8> = c.buf.drain(..h.size as usize).collect();
            if !self.handle(c, h, &msg[HEADER..]) {
                return false;
            }
            self.flush_final(c);
        }
        true
    }

    /// Sends the final response of a motion that ended, under its Move's id.
    pub(super) fn flush_final(&mut self, c: &mut Client) {
        if let Some((id, status)) = self.pending_final.take() {
            let command = Command::Move.code(self.version).unwrap_or(1);
            let h = Header {
                command,
                command_id: id,
                size: 0,
            };
            self.respond(c, h, &[status.code(self.version)]);
        }
    }

    fn respond(&self, c: &mut Client, h: Header, body: &[u8]) {
        let mut msg = vec![0u8; HEADER + body.len()];
        let size = msg.len() as u32;
        Header { size, ..h }.encode(&mut msg);
        msg[HEADER..].copy_from_slice(body);
        c.send(&msg);
    }

    /// Answers one request; false closes the connection.
    fn handle(&mut self, c: &mut Client, h: Header, payload: &[u8]) -> bool {
        let v = self.version;
        if c.udp.is_none() && h.command != 0 {
            self.refuse(format!(
                "{}: command {} before Connect; closing the connection",
                c.peer, h.command
            ));
            return false;
        }
        let Some(command) = Command::from_code(h.command, v) else {
            self.refuse(format!(
                "{}: unknown command number {} for FCI {}; closing the connection",
                c.peer,
                h.command,
                v.number()
            ));
            return false;
        };
        if command != Command::Connect && payload.len() < command.request_size(v) {
            self.refuse(format!(
                "{}: {command:?} with {} payload bytes, expected {}",
                c.peer,
                payload.len(),
                command.request_size(v)
            ));
            self.respond(c, h, &[wire::INVALID_ARGUMENT]);
            return true;
        }
        match command {
            Command::Connect => return self.connect(c, h, payload),
            Command::Move => self.start_move(c, h, payload),
            Command::StopMove => {
                let status = if self.motion.is_some() {
                    self.finish(MoveStatus::Preempted);
                    0
                } else {
                    wire::NOT_POSSIBLE
                };
                self.respond(c, h, &[status]);
            }
            Command::AutomaticErrorRecovery => {
                let mode = RobotMode::from_code(self.state.robot_mode);
                let status = if matches!(mode, RobotMode::Reflex | RobotMode::Idle)
                    && self.motion.is_none()
                {
                    self.state.errors = [false; wire::ERRORS];
                    self.state.robot_mode = RobotMode::Idle as u8;
                    0
                } else {
                    wire::NOT_POSSIBLE
                };
                self.respond(c, h, &[status]);
            }
            Command::GetRobotModel => {
                let mut body = vec![0u8];
                body.extend_from_slice(self.urdf.as_bytes());
                self.respond(c, h, &body);
            }
            Command::LoadModelLibrary => {
                // This robot has no model library (a shared object built for the client).
                self.respond(c, h, &[1]);
            }
            Command::GetCartesianLimit => {
                let mut body = vec![0u8; 1 + 3 * 8 + 16 * 8 + 1];
                body[0] = 0;
                self.respond(c, h, &body);
            }
            _ => {
                let status = if payload_finite(command, payload) {
                    self.settings
                        .push((command, payload[..command.request_size(v)].to_vec()));
                    self.summary.settings.push(format!("{command:?}"));
                    0
                } else {
                    self.summary
                        .refused
                        .push(format!("{command:?}: a value is not finite"));
                    wire::INVALID_ARGUMENT
                };
                self.respond(c, h, &[status]);
            }
        }
        true
    }

    fn connect(&mut self, c: &mut Client, h: Header, payload: &[u8]) -> bool {
        if payload.len() < 4 {
            self.refuse(format!(
                "{}: a Connect of {} bytes; closing the connection",
                c.peer,
                payload.len()
            ));
            return false;
        }
        let asked = u16::from_le_bytes([payload[0], payload[1]]);
        let port = u16::from_le_bytes([payload[2], payload[3]]);
        let mine = self.version.number().to_le_bytes();
        if asked != self.version.number() {
            self.refuse(format!(
                "{}: client speaks FCI {asked}, this robot is a {}",
                c.peer,
                self.version.robot()
            ));
            self.respond(c, h, &[1, mine[0], mine[1]]);
            return false; // the client reconnects with the robot's version
        }
        c.udp = Some(SocketAddr::new(c.peer.ip(), port));
        self.respond(c, h, &[0, mine[0], mine[1]]);
        true
    }

    fn start_move(&mut self, c: &mut Client, h: Header, payload: &[u8]) {
        let v = self.version;
        let req = MoveRequest::decode(payload);
        let mode = MotionMode::from_code(req.motion_mode, v);
        let controller = ControllerMode::from_code(req.controller_mode);
        let status = match (mode, controller) {
            _ if self.motion.is_some()
                || RobotMode::from_code(self.state.robot_mode) != RobotMode::Idle =>
            {
                MoveStatus::CommandNotPossibleRejected
            }
            (Some(m @ (MotionMode::CartesianVelocity | MotionMode::JointVelocity)), Some(ctl))
                if ctl != ControllerMode::ExternalController || m == MotionMode::JointVelocity =>
            {
                MoveStatus::MotionStarted
            }
            (Some(MotionMode::None), Some(ControllerMode::ExternalController)) => {
                MoveStatus::MotionStarted
            }
            _ => MoveStatus::InvalidArgumentRejected,
        };
        if status != MoveStatus::MotionStarted {
            self.refuse(format!(
                "{}: Move (controller {}, motion {}) refused: {status:?}",
                c.peer, req.controller_mode, req.motion_mode
            ));
            self.respond(c, h, &[status.code(v)]);
            return;
        }
        let (Some(mode), Some(controller)) = (mode, controller) else {
            return;
        };
        self.motion = Some(Motion {
            mode,
            controller,
            move_id: h.command_id,
            last: WireCommand::default(),
            lost_streak: 0,
        });
        self.motion_clock.get_or_insert_with(Instant::now);
        self.state.robot_mode = RobotMode::Move as u8;
        self.history_len = 0;
        self.respond(c, h, &[status.code(v)]);
    }
}

/// Whether every f64 of a setter's payload is finite (SetGuidingMode carries bools).
fn payload_finite(command: Command, payload: &[u8]) -> bool {
    if command == Command::SetGuidingMode {
        return true;
    }
    payload
        .chunks_exact(8)
        .all(|b| f64::from_le_bytes(b.try_into().expect("8 bytes")).is_finite())
}
