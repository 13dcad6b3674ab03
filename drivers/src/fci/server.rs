//! `SimRobot`: the rapier [`SimArm`] served behind the FCI wire protocol, as a Panda (FCI 5)
//! or an FR3 (FCI 10), at 1 kHz wall clock: the hardware-in-the-loop robot.
//!
//! One thread does everything, once per millisecond: accept and serve the TCP command
//! service (one client at a time; a second is refused), take this cycle's command from UDP
//! (it counts only if it answers the state sent last cycle), step the arm, send the next
//! state. A running motion whose commands stop coming is extrapolated (the last twist or
//! joint velocity is kept), and 20 lost in a row end it with
//! `communication_constraints_violation`, as the robot does. Faults can be injected: random
//! command loss, a burst of loss, state delay and jitter, a user stop, a collision reflex.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use super::wire::{
    self, COMMUNICATION_CONSTRAINTS_VIOLATION, Command, ControllerMode, GRIPPER_HEADER,
    GRIPPER_STATE, GripperHeader, GripperState, HEADER, Header, MotionMode, MoveRequest,
    MoveStatus, RobotMode, Version, WireCommand, WireState,
};
use crate::{ArmCommand, ArmDriver, GripperCommand, SimArm};

/// Faults the robot injects.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Faults {
    /// Probability that a command that arrived is dropped (0: none).
    pub command_loss: f64,
    /// Probability that a state is not sent (0: none).
    pub state_loss: f64,
    /// Seconds after the first motion started at which a burst of loss begins (0: never).
    pub burst_at: f64,
    /// Commands lost in a row in the burst.
    pub burst_length: u32,
    /// Microseconds every state is held back before it is sent.
    pub state_delay_us: u64,
    /// Up to this many more microseconds, uniformly at random.
    pub state_jitter_us: u64,
    /// Seconds after the first motion started at which the user stop is pressed (0: never).
    pub user_stop_at: f64,
    /// Seconds after the first motion started at which a collision reflex fires (0: never).
    pub collision_at: f64,
    /// Seed of the random faults.
    pub seed: u64,
}

fn yes() -> bool {
    true
}

/// How the simulated robot is served (ports 0: any free port).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRobotConfig {
    /// Address the services listen on (loopback unless asked otherwise).
    pub address: String,
    /// The robot command port (1337 on a robot).
    pub port: u16,
    /// The gripper command port (1338 on a robot).
    pub gripper_port: u16,
    /// Serve the gripper (a Franka Hand).
    #[serde(default = "yes")]
    pub gripper: bool,
    /// 5 (Panda) or 10 (FR3).
    pub version: u16,
    /// Faults to inject.
    #[serde(default)]
    pub faults: Faults,
}

impl Default for SimRobotConfig {
    fn default() -> Self {
        Self {
            address: "127.0.0.1".into(),
            port: wire::COMMAND_PORT,
            gripper_port: wire::GRIPPER_PORT,
            gripper: true,
            version: 10,
            faults: Faults::default(),
        }
    }
}

/// Why the robot server could not run.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A socket could not be opened.
    #[error("sim-robot: cannot listen on {address}: {error}")]
    Bind {
        /// The address.
        address: String,
        /// The OS error.
        error: std::io::Error,
    },
    /// The version is not one this robot speaks.
    #[error("sim-robot: FCI version {0} is not served (5: Panda, 10: FR3)")]
    Version(u16),
    /// The robot description cannot be used for the model.
    #[error("sim-robot: the robot model: {0}")]
    Model(#[from] advice_urdf::UrdfError),
}

/// What a served session came to.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ServeSummary {
    /// States sent.
    pub states: u64,
    /// Commands received that answered their state.
    pub commands: u64,
    /// Clients that connected.
    pub clients: u64,
    /// Reflexes triggered, with their flag names.
    pub reflexes: Vec<String>,
    /// Messages refused, with the reason.
    pub refused: Vec<String>,
}

/// A motion in progress.
#[derive(Debug, Clone, Copy)]
struct Motion {
    mode: MotionMode,
    controller: ControllerMode,
    /// The Move request's id: its final response carries it.
    move_id: u32,
    last: WireCommand,
    lost_streak: u32,
}

/// The one client.
struct Client {
    stream: TcpStream,
    peer: SocketAddr,
    buf: Vec<u8>,
    udp: Option<SocketAddr>,
}

/// The simulated robot.
pub struct SimRobot {
    arm: SimArm,
    config: SimRobotConfig,
    version: Version,
    urdf: String,
    state: WireState,
    motion: Option<Motion>,
    /// Received (1) or lost (0) of the last 100 motion cycles, as a ring.
    history: [u8; 100],
    history_len: usize,
    history_at: usize,
    /// Seconds since the first motion started.
    motion_clock: Option<Instant>,
    burst_left: u32,
    burst_done: bool,
    user_stop_done: bool,
    collision_done: bool,
    rng: u64,
    settings: Vec<(Command, Vec<u8>)>,
    summary: ServeSummary,
    gripper: GripperSide,
    /// The final response of a motion that ended: (its Move's id, status), to send.
    pending_final: Option<(u32, MoveStatus)>,
    /// The arm's rigid-body dynamics: `tau_J` is their inverse dynamics.
    dynamics: advice_urdf::Dynamics,
    /// Last cycle's joint velocities (for the accelerations).
    last_dq: Option<[f64; 7]>,
}

/// The gripper service's state.
#[derive(Default)]
struct GripperSide {
    listener: Option<TcpListener>,
    client: Option<Client>,
    /// A Move or Grasp waiting to finish: (command, id, target width, deadline).
    pending: Option<(u16, u32, f64, Instant, f64, f64)>,
    message_id: u32,
}

impl SimRobot {
    /// A robot serving `arm` (its scene included) with `config`. `urdf` is the arm's
    /// description: GetRobotModel serves it as an FR3 would ([`with_fci_limits`]), and the
    /// measured torques `tau_J` are its inverse dynamics.
    pub fn new(mut arm: SimArm, config: SimRobotConfig, urdf: String) -> Result<Self, ServeError> {
        let version =
            Version::from_number(config.version).ok_or(ServeError::Version(config.version))?;
        let dynamics = advice_urdf::RobotModel::from_str(&urdf, "<served model>")?
            .dynamics(advice_urdf::PANDA_BASE, advice_urdf::PANDA_TCP)?;
        let urdf = with_fci_limits(&urdf);
        let _ = arm.start();
        let rng = config.faults.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        Ok(Self {
            arm,
            config,
            version,
            urdf,
            state: WireState::default(),
            motion: None,
            history: [0; 100],
            history_len: 0,
            history_at: 0,
            motion_clock: None,
            burst_left: 0,
            burst_done: false,
            user_stop_done: false,
            collision_done: false,
            rng,
            settings: Vec::new(),
            summary: ServeSummary::default(),
            gripper: GripperSide::default(),
            pending_final: None,
            dynamics,
            last_dq: None,
        })
    }

    /// The settings clients stored (Set* commands), in order, as their raw payloads.
    pub fn settings(&self) -> &[(Command, Vec<u8>)] {
        &self.settings
    }

    /// Serves until `stop` is set; `ready` is called with the command and gripper
    /// addresses once the sockets listen.
    pub fn serve(
        &mut self,
        stop: &AtomicBool,
        ready: impl FnOnce(SocketAddr, Option<SocketAddr>),
    ) -> Result<ServeSummary, ServeError> {
        let bind = |port: u16| {
            let address = format!("{}:{port}", self.config.address);
            TcpListener::bind(&address).map_err(|error| ServeError::Bind { address, error })
        };
        let listener = bind(self.config.port)?;
        let _ = listener.set_nonblocking(true);
        if self.config.gripper {
            let g = bind(self.config.gripper_port)?;
            let _ = g.set_nonblocking(true);
            self.gripper.listener = Some(g);
        }
        let address = format!("{}:0", self.config.address);
        let udp = UdpSocket::bind(&address).map_err(|error| ServeError::Bind { address, error })?;
        let _ = udp.set_nonblocking(true);
        let gripper = self
            .gripper
            .listener
            .as_ref()
            .and_then(|g| g.local_addr().ok());
        ready(
            listener.local_addr().map_err(|error| ServeError::Bind {
                address: self.config.address.clone(),
                error,
            })?,
            gripper,
        );
        let mut client: Option<Client> = None;
        let period = Duration::from_millis(1);
        let mut next = Instant::now() + period;
        let mut out = [0u8; wire::MAX_DATAGRAM];
        let mut cmd_buf = [0u8; 512];
        while !stop.load(Ordering::Relaxed) {
            self.accept(&listener, &mut client);
            if let Some(c) = client.as_mut()
                && !self.serve_tcp(c)
            {
                self.end_motion_on_disconnect();
                client = None;
            }
            let command = self.take_command(&udp, &mut cmd_buf);
            self.step(command);
            if let Some(c) = client.as_mut() {
                self.flush_final(c);
            }
            self.serve_gripper(&udp);
            self.state.message_id += 1;
            self.fill_state();
            let state_lost = self.config.faults.state_loss > 0.0
                && self.uniform() < self.config.faults.state_loss;
            if let Some(to) = client.as_ref().and_then(|c| c.udp).filter(|_| !state_lost) {
                self.delay_state();
                let n = self.version.state_size();
                self.state.encode(self.version, &mut out[..n]);
                if udp.send_to(&out[..n], to).is_ok() {
                    self.summary.states += 1;
                }
            }
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
            next += period;
            if Instant::now() > next + period * 50 {
                next = Instant::now() + period; // a long stall: do not catch up in a burst
            }
        }
        Ok(self.summary.clone())
    }

    fn refuse(&mut self, why: String) {
        tracing::warn!("sim-robot: {why}");
        self.summary.refused.push(why);
    }

    fn accept(&mut self, listener: &TcpListener, client: &mut Option<Client>) {
        while let Ok((stream, peer)) = listener.accept() {
            if let Some(c) = client.as_ref() {
                self.refuse(format!(
                    "refused a second client from {peer}: {} is connected",
                    c.peer
                ));
                drop(stream);
                continue;
            }
            let _ = stream.set_nonblocking(true);
            let _ = stream.set_nodelay(true);
            self.summary.clients += 1;
            *client = Some(Client {
                stream,
                peer,
                buf: Vec::new(),
                udp: None,
            });
        }
    }

    /// Reads and answers what the client sent; false when the connection is over.
    fn serve_tcp(&mut self, c: &mut Client) -> bool {
        let mut chunk = [0u8; 4096];
        loop {
            match c.stream.read(&mut chunk) {
                Ok(0) => return false,
                Ok(n) => c.buf.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(_) => return false,
            }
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
    fn flush_final(&mut self, c: &mut Client) {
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
        Header {
            command: h.command,
            command_id: h.command_id,
            size: msg.len() as u32,
        }
        .encode(&mut msg);
        msg[HEADER..].copy_from_slice(body);
        let _ = c.stream.set_nonblocking(false);
        let _ = c.stream.write_all(&msg);
        let _ = c.stream.set_nonblocking(true);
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
                    0
                } else {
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

    /// The command answering the state sent last cycle, if it came (and no fault ate it).
    fn take_command(&mut self, udp: &UdpSocket, buf: &mut [u8]) -> Option<WireCommand> {
        let mut got = None;
        while let Ok((n, _)) = udp.recv_from(buf) {
            match WireCommand::decode(&buf[..n], self.version) {
                Ok(c) if c.message_id == self.state.message_id => got = Some(c),
                Ok(_) => {} // a late answer to an older state: the robot ignores it
                Err(e) => {
                    if self.summary.refused.len() < 100 {
                        self.refuse(format!("a command datagram refused: {e}"));
                    }
                }
            }
        }
        if got.is_some() {
            self.summary.commands += 1;
        }
        got.filter(|_| !self.drop_by_fault())
    }

    fn drop_by_fault(&mut self) -> bool {
        let f = self.config.faults.clone();
        let t = self.motion_clock.map_or(0.0, |c| c.elapsed().as_secs_f64());
        if f.burst_at > 0.0 && !self.burst_done && t >= f.burst_at && self.motion.is_some() {
            self.burst_done = true;
            self.burst_left = f.burst_length;
        }
        if self.burst_left > 0 {
            self.burst_left -= 1;
            return true;
        }
        let loss = f.command_loss;
        loss > 0.0 && self.uniform() < loss
    }

    fn uniform(&mut self) -> f64 {
        // xorshift64*: the fault stream only.
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        (self.rng.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }

    /// One robot cycle: the motion's command (or its extrapolation), reflexes, physics.
    fn step(&mut self, command: Option<WireCommand>) {
        let f = self.config.faults.clone();
        let t = self.motion_clock.map_or(0.0, |c| c.elapsed().as_secs_f64());
        if self.motion.is_some() {
            if f.user_stop_at > 0.0 && !self.user_stop_done && t >= f.user_stop_at {
                self.user_stop_done = true;
                self.abort(MoveStatus::InputErrorAborted, None, RobotMode::UserStopped);
            } else if f.collision_at > 0.0 && !self.collision_done && t >= f.collision_at {
                self.collision_done = true;
                self.abort(
                    MoveStatus::ReflexAborted,
                    Some(wire::CARTESIAN_REFLEX),
                    RobotMode::Reflex,
                );
            }
        }
        let Some(mut m) = self.motion else {
            let _ = self.arm.command(&ArmCommand::Hold);
            return;
        };
        let received = command.is_some();
        self.record(received);
        if let Some(c) = command {
            m.last = c;
            m.lost_streak = 0;
        } else {
            m.lost_streak += 1;
        }
        self.motion = Some(m);
        if m.lost_streak >= 20 {
            self.abort(
                MoveStatus::ReflexAborted,
                Some(COMMUNICATION_CONSTRAINTS_VIOLATION),
                RobotMode::Reflex,
            );
            let _ = self.arm.command(&ArmCommand::Hold);
            return;
        }
        let arm_command = match m.mode {
            MotionMode::CartesianVelocity => ArmCommand::CartesianVelocity(m.last.o_dp_ee_c),
            MotionMode::JointVelocity if m.controller != ControllerMode::ExternalController => {
                ArmCommand::JointVelocity(m.last.dq_c)
            }
            _ => ArmCommand::Hold, // torques are not simulated: the arm holds, gravity-compensated
        };
        if let ArmCommand::CartesianVelocity(t) = arm_command
            && (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt() > 1.7
        {
            self.abort(
                MoveStatus::ReflexAborted,
                Some(wire::CARTESIAN_VELOCITY_VIOLATION),
                RobotMode::Reflex,
            );
            let _ = self.arm.command(&ArmCommand::Hold);
            return;
        }
        if !arm_command.is_finite() {
            self.abort(
                MoveStatus::ReflexAborted,
                Some(wire::CARTESIAN_VELOCITY_VIOLATION),
                RobotMode::Reflex,
            );
            let _ = self.arm.command(&ArmCommand::Hold);
            return;
        }
        let _ = self.arm.command(&arm_command);
        let finished = (m.last.motion_generation_finished && m.mode != MotionMode::None)
            || (m.last.torque_command_finished
                && m.controller == ControllerMode::ExternalController);
        if received && finished {
            self.finish(MoveStatus::Success);
        }
    }

    fn record(&mut self, received: bool) {
        self.history[self.history_at] = u8::from(received);
        self.history_at = (self.history_at + 1) % self.history.len();
        self.history_len = (self.history_len + 1).min(self.history.len());
    }

    /// Ends the motion for a reflex (`flag`) or a stop, answering its Move with `status`.
    fn abort(&mut self, status: MoveStatus, flag: Option<usize>, mode: RobotMode) {
        if let Some(i) = flag {
            self.state.errors[i] = true;
            self.state.reflex_reason = [false; wire::ERRORS];
            self.state.reflex_reason[i] = true;
            self.summary.reflexes.push(wire::ERROR_NAMES[i].to_string());
            tracing::warn!("sim-robot: reflex: {}", wire::ERROR_NAMES[i]);
        }
        self.finish(status);
        self.state.robot_mode = mode as u8;
    }

    fn finish(&mut self, status: MoveStatus) {
        if let Some(m) = self.motion.take() {
            self.pending_final = Some((m.move_id, status));
        }
        self.state.robot_mode = RobotMode::Idle as u8;
    }

    fn end_motion_on_disconnect(&mut self) {
        if self.motion.take().is_some() {
            tracing::warn!("sim-robot: the client went away mid-motion: the arm stops");
        }
        self.state.robot_mode = match RobotMode::from_code(self.state.robot_mode) {
            RobotMode::Move => RobotMode::Idle as u8,
            _ => self.state.robot_mode,
        };
        self.pending_final = None;
    }

    fn delay_state(&mut self) {
        let (delay, jitter) = (
            self.config.faults.state_delay_us,
            self.config.faults.state_jitter_us,
        );
        let mut us = delay;
        if jitter > 0 {
            let j = jitter;
            us += (self.uniform() * j as f64) as u64;
        }
        if us > 0 {
            std::thread::sleep(Duration::from_micros(us.min(5_000)));
        }
    }

    /// The state of this cycle from the arm.
    fn fill_state(&mut self) {
        let Ok(s) = self.arm.read() else { return };
        // Measured torques: the inverse dynamics of the model at the measured motion
        // (accelerations by finite differences over one cycle), gravity included.
        let ddq: [f64; 7] = match self.last_dq {
            Some(last) => std::array::from_fn(|i| (s.dq[i] - last[i]) / 0.001),
            None => [0.0; 7],
        };
        self.last_dq = Some(s.dq);
        let (mut tau, mut gravity) = ([0.0; 7], [0.0; 7]);
        self.dynamics
            .inverse_dynamics(&s.q, &s.dq, &ddq, advice_urdf::GRAVITY, &mut tau);
        self.dynamics.gravity(&s.q, &mut gravity);
        let st = &mut self.state;
        st.dtau_j = std::array::from_fn(|i| (tau[i] - st.tau_j[i]) / 0.001);
        st.tau_j = tau;
        st.tau_j_d = gravity;
        st.q = s.q;
        st.dq = s.dq;
        st.q_d = s.q_d;
        st.theta = s.q;
        st.dtheta = s.dq;
        let r = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            s.ee_orientation[3],
            s.ee_orientation[0],
            s.ee_orientation[1],
            s.ee_orientation[2],
        ));
        let m: Matrix3<f64> = *Rotation3::from(r).matrix();
        for col in 0..3 {
            for row in 0..3 {
                st.o_t_ee[col * 4 + row] = m[(row, col)];
            }
        }
        st.o_t_ee[12..15].copy_from_slice(&s.ee_position);
        st.o_t_ee[15] = 1.0;
        st.o_t_ee_d = st.o_t_ee;
        st.o_t_ee_c = st.o_t_ee;
        st.f_t_ee = identity();
        st.ee_t_k = identity();
        st.ne_t_ee = identity();
        st.f_t_ne = identity();
        st.o_ddp_o = [0.0, 0.0, -9.81];
        match &self.motion {
            Some(m) => {
                st.motion_generator_mode = m.mode.state_code();
                st.controller_mode = m.controller as u8;
                st.o_dp_ee_c = m.last.o_dp_ee_c;
                st.o_dp_ee_d = m.last.o_dp_ee_c;
                st.dq_d = m.last.dq_c;
                let received: u32 = self
                    .history
                    .iter()
                    .take(self.history_len)
                    .map(|&x| u32::from(x))
                    .sum();
                st.control_command_success_rate = f64::from(received) / self.history.len() as f64;
            }
            None => {
                st.motion_generator_mode = 0;
                st.controller_mode = 0;
                st.o_dp_ee_c = [0.0; 6];
                st.o_dp_ee_d = [0.0; 6];
                st.dq_d = [0.0; 7];
                st.control_command_success_rate = 0.0;
            }
        }
    }

    fn serve_gripper(&mut self, udp: &UdpSocket) {
        let Some(listener) = &self.gripper.listener else {
            return;
        };
        while let Ok((stream, peer)) = listener.accept() {
            if self.gripper.client.is_some() {
                tracing::warn!("sim-robot: refused a second gripper client from {peer}");
                continue;
            }
            let _ = stream.set_nonblocking(true);
            self.gripper.client = Some(Client {
                stream,
                peer,
                buf: Vec::new(),
                udp: None,
            });
        }
        let Some(mut c) = self.gripper.client.take() else {
            return;
        };
        let mut chunk = [0u8; 1024];
        let mut open = true;
        loop {
            match c.stream.read(&mut chunk) {
                Ok(0) => {
                    open = false;
                    break;
                }
                Ok(n) => c.buf.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(_) => {
                    open = false;
                    break;
                }
            }
        }
        while open && c.buf.len() >= GRIPPER_HEADER {
            let h = GripperHeader::decode(&c.buf);
            if (h.size as usize) < GRIPPER_HEADER || h.size > 4096 || h.command > 4 {
                tracing::warn!(
                    "sim-robot: gripper: garbage from {} (command {}, {} bytes); closing",
                    c.peer,
                    h.command,
                    h.size
                );
                open = false;
                break;
            }
            if c.buf.len() < h.size as usize {
                break;
            }
            let msg: Vec<u8> = c.buf.drain(..h.size as usize).collect();
            self.gripper_request(&mut c, h, &msg[GRIPPER_HEADER..]);
        }
        self.gripper_progress(&mut c);
        self.gripper.message_id += 1;
        if let Some(to) = c.udp
            && self.gripper.message_id.is_multiple_of(10)
            && let Ok(s) = self.arm.read()
        {
            let mut b = [0u8; GRIPPER_STATE];
            GripperState {
                message_id: self.gripper.message_id,
                width: s.gripper_width,
                max_width: 0.08,
                is_grasped: self.gripper.pending.is_none()
                    && s.gripper_width < 0.079
                    && s.gripper_width > 0.001,
                temperature: 30,
            }
            .encode(&mut b);
            let _ = udp.send_to(&b, to);
        }
        if open {
            self.gripper.client = Some(c);
        }
    }

    fn gripper_reply(c: &mut Client, h: GripperHeader, body: &[u8]) {
        let mut msg = vec![0u8; GRIPPER_HEADER + body.len()];
        GripperHeader {
            command: h.command,
            command_id: h.command_id,
            size: msg.len() as u32,
        }
        .encode(&mut msg);
        msg[GRIPPER_HEADER..].copy_from_slice(body);
        let _ = c.stream.set_nonblocking(false);
        let _ = c.stream.write_all(&msg);
        let _ = c.stream.set_nonblocking(true);
    }

    fn gripper_request(&mut self, c: &mut Client, h: GripperHeader, p: &[u8]) {
        let status = |s: u16| s.to_le_bytes();
        match h.command {
            0 if p.len() >= 4 => {
                let version = u16::from_le_bytes([p[0], p[1]]);
                let port = u16::from_le_bytes([p[2], p[3]]);
                let ok = version == wire::GRIPPER_VERSION;
                if ok {
                    c.udp = Some(SocketAddr::new(c.peer.ip(), port));
                }
                let v = wire::GRIPPER_VERSION.to_le_bytes();
                let s = status(u16::from(!ok));
                Self::gripper_reply(c, h, &[s[0], s[1], v[0], v[1]]);
            }
            1 => self.gripper_target(h, 0.08, 0.1, 20.0),
            2 if p.len() >= 40 => {
                let [width, inner, outer, speed, force] = wire::f64s(p, 0);
                let _ = (inner, outer);
                self.gripper_target(h, width, speed, force);
            }
            3 if p.len() >= 16 => {
                let [width, speed] = wire::f64s(p, 0);
                self.gripper_target(h, width, speed, 20.0);
            }
            4 => {
                if let Ok(s) = self.arm.read() {
                    let _ = self.arm.gripper(&GripperCommand {
                        width: s.gripper_width,
                        speed: 0.1,
                        force: 20.0,
                    });
                }
                if let Some((cmd, id, ..)) = self.gripper.pending.take() {
                    Self::gripper_reply(
                        c,
                        GripperHeader {
                            command: cmd,
                            command_id: id,
                            size: 0,
                        },
                        &status(3),
                    );
                }
                Self::gripper_reply(c, h, &status(0));
            }
            _ => {
                tracing::warn!(
                    "sim-robot: gripper: command {} with {} payload bytes refused",
                    h.command,
                    p.len()
                );
                Self::gripper_reply(c, h, &status(1));
            }
        }
    }

    fn gripper_target(&mut self, h: GripperHeader, width: f64, speed: f64, force: f64) {
        let cmd = GripperCommand {
            width,
            speed: speed.clamp(0.0, 0.2),
            force: force.clamp(0.0, 140.0),
        };
        if self.arm.gripper(&cmd).is_ok() {
            let deadline = Instant::now() + Duration::from_secs(5);
            self.gripper.pending = Some((h.command, h.command_id, width, deadline, f64::NAN, 0.0));
        } else if let Some(c) = self.gripper.client.as_mut() {
            Self::gripper_reply(c, h, &1u16.to_le_bytes());
        }
    }

    /// Answers a Move or Grasp once the fingers reached their target or stopped moving.
    fn gripper_progress(&mut self, c: &mut Client) {
        let Some((cmd, id, target, deadline, last, still)) = self.gripper.pending else {
            return;
        };
        let Ok(s) = self.arm.read() else { return };
        let w = s.gripper_width;
        let moving = !last.is_finite() || (w - last).abs() > 1e-6;
        let still = if moving { 0.0 } else { still + 1.0 };
        let reached = (w - target).abs() < 1e-3;
        let h = GripperHeader {
            command: cmd,
            command_id: id,
            size: 0,
        };
        if reached || (cmd == 2 && still > 50.0) {
            Self::gripper_reply(c, h, &0u16.to_le_bytes());
            self.gripper.pending = None;
        } else if Instant::now() > deadline || still > 200.0 {
            Self::gripper_reply(c, h, &2u16.to_le_bytes());
            self.gripper.pending = None;
        } else {
            self.gripper.pending = Some((cmd, id, target, deadline, w, still));
        }
    }
}

fn identity() -> [f64; 16] {
    let mut m = [0.0; 16];
    m[0] = 1.0;
    m[5] = 1.0;
    m[10] = 1.0;
    m[15] = 1.0;
    m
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

/// A [`SimRobot`] serving on a thread of its own (tests, `advice control` rehearsals).
pub struct RobotThread {
    /// The command service's address.
    pub address: SocketAddr,
    /// The gripper service's address, if served.
    pub gripper: Option<SocketAddr>,
    stop: std::sync::Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<Result<ServeSummary, ServeError>>>,
}

impl RobotThread {
    /// Starts serving `robot`; returns once it listens.
    pub fn spawn(mut robot: SimRobot) -> Result<Self, ServeError> {
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::channel();
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("advice-sim-robot".into())
            .spawn(move || {
                robot.serve(&flag, |a, g| {
                    let _ = tx.send((a, g));
                })
            })
            .map_err(|error| ServeError::Bind {
                address: "<thread>".into(),
                error,
            })?;
        match rx.recv() {
            Ok((address, gripper)) => Ok(Self {
                address,
                gripper,
                stop,
                thread: Some(thread),
            }),
            Err(_) => Err(thread
                .join()
                .ok()
                .and_then(Result::err)
                .unwrap_or(ServeError::Version(0))),
        }
    }

    /// Stops the robot (as if it were switched off) and returns what it served.
    pub fn stop(mut self) -> Option<ServeSummary> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take()?.join().ok()?.ok()
    }
}

impl Drop for RobotThread {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// `urdf` as an FR3 serves its model (GetRobotModel): the seven arm joints carry Franka's
/// `<position_based_velocity_limits>` (libfranka 0.18+ reads them), and the fingers (links
/// and joints) are left out: libfranka builds its dynamics model for exactly seven joints and
/// finds them by the suffix `joint1`..`joint7`, which `panda_finger_joint1` would also match.
/// The limits' offset is 0 and the deceleration the Panda's joint acceleration limit, so the
/// envelope libfranka computes, `min(v_max, sqrt(2 a (q_max - q)))`, is the one this robot
/// brakes by.
pub fn with_fci_limits(urdf: &str) -> String {
    let mut out = String::with_capacity(urdf.len() + 1024);
    let mut rest = urdf;
    loop {
        let next = ["<joint ", "<link "]
            .iter()
            .filter_map(|tag| rest.find(tag).map(|at| (at, *tag)))
            .min();
        let Some((at, tag)) = next else { break };
        let close = if tag == "<joint " {
            "</joint>"
        } else {
            "</link>"
        };
        let (before, from) = rest.split_at(at);
        out.push_str(before);
        let head_end = from.find('>').map_or(from.len(), |i| i + 1);
        let self_closing = from[..head_end].ends_with("/>");
        let end = if self_closing {
            head_end
        } else {
            from.find(close).map_or(from.len(), |i| i + close.len())
        };
        let element = &from[..end];
        rest = &from[end..];
        let head = &from[..head_end];
        if head.contains("finger") {
            continue; // the fingers are not part of the robot's model
        }
        let index = (1..=7).find(|i| head.contains(&format!("joint{i}\"")));
        match index {
            Some(i) if tag == "<joint " && !element.contains("position_based_velocity_limits") => {
                let a = crate::sim::PANDA_JOINT_ACCELERATION[i - 1];
                let body = &element[..element.len() - close.len()];
                out.push_str(body);
                out.push_str(&format!(
                    "  <position_based_velocity_limits velocity_offset=\"0.0\" deceleration_limit=\"{a}\"/>\n  "
                ));
                out.push_str(close);
            }
            _ => out.push_str(element),
        }
    }
    out.push_str(rest);
    out
}
