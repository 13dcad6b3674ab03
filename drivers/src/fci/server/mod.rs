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
//!
//! Here the robot's cycle; the TCP command service in `services`, the gripper in `gripper`,
//! the model it serves in `model`.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use super::wire::{
    self, COMMUNICATION_CONSTRAINTS_VIOLATION, Command, ControllerMode, MotionMode, MoveStatus,
    RobotMode, Version, WireCommand, WireState,
};
use crate::{ArmCommand, ArmDriver, SimArm};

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
    /// The simulated arm is not the robot FCI serves: another period than 1 ms, or rigid
    /// fingers where the Franka Hand must move.
    #[error("sim-robot: {0}")]
    Arm(String),
}

/// What a served session came to.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ServeSummary {
    /// States sent.
    pub states: u64,
    /// States a client was owed and not sent: withheld by the `state_loss` fault.
    pub states_withheld: u64,
    /// Commands received that answered their state.
    pub commands: u64,
    /// Of those, the commands the `command_loss` or burst fault dropped as if never received.
    pub commands_dropped: u64,
    /// Clients that connected.
    pub clients: u64,
    /// Reflexes triggered, with their flag names.
    pub reflexes: Vec<String>,
    /// Messages refused, with the reason.
    pub refused: Vec<String>,
    /// Set* commands taken (stored: [`SimRobot::settings`]), in order.
    pub settings: Vec<String>,
    /// Times the simulator itself fell more than two cycles behind the wall clock (the host
    /// took its CPU, or a step ran long) and skipped ahead.
    pub stalls: u64,
    /// Cycles skipped in those stalls (no state sent, no command expected, no physics run).
    pub cycles_skipped: u64,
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

impl Client {
    /// A client on `stream`, read without blocking.
    fn new(stream: TcpStream, peer: SocketAddr) -> Self {
        let _ = stream.set_nonblocking(true);
        let _ = stream.set_nodelay(true);
        Self {
            stream,
            peer,
            buf: Vec::new(),
            udp: None,
        }
    }

    /// Appends what arrived to `buf` without blocking; false once the connection is closed.
    fn receive(&mut self) -> bool {
        let mut chunk = [0u8; 4096];
        loop {
            match self.stream.read(&mut chunk) {
                Ok(0) => return false,
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == ErrorKind::WouldBlock => return true,
                Err(_) => return false,
            }
        }
    }

    /// Writes a whole message (blocking for it; the stream is read without blocking).
    fn send(&mut self, msg: &[u8]) {
        let _ = self.stream.set_nonblocking(false);
        let _ = self.stream.write_all(msg);
        let _ = self.stream.set_nonblocking(true);
    }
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
    /// Called with every cycle's state (its cycle number, the arm's state with the torques
    /// served): a log or a live view of the robot side. Must not block.
    observer: Option<Observer>,
}

/// What [`SimRobot::observe`] calls every cycle.
type Observer = Box<dyn FnMut(u64, &crate::RobotState) + Send>;

mod gripper;
mod model;
mod services;

use gripper::GripperSide;
pub use model::with_fci_limits;

impl SimRobot {
    /// A robot serving `arm` (its scene included) with `config`. `urdf` is the arm's
    /// description: GetRobotModel serves it as an FR3 would ([`with_fci_limits`]), and the
    /// measured torques `tau_J` are its inverse dynamics.
    pub fn new(mut arm: SimArm, config: SimRobotConfig, urdf: String) -> Result<Self, ServeError> {
        let version =
            Version::from_number(config.version).ok_or(ServeError::Version(config.version))?;
        if (arm.config().dt - 0.001).abs() > 1e-12 {
            return Err(ServeError::Arm(format!(
                "sim.dt is {} s; a robot serves FCI's 1 kHz cycles: set sim.dt = 0.001",
                arm.config().dt
            )));
        }
        if arm.config().rigid_fingers {
            return Err(ServeError::Arm(
                "sim.rigid_fingers: the served robot's Franka Hand moves its fingers; set it false"
                    .into(),
            ));
        }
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
            observer: None,
        })
    }

    /// Calls `observer` with every cycle's state (its cycle number and the arm's state, with
    /// the measured torques served); it runs in the 1 kHz loop and must not block.
    pub fn observe(&mut self, observer: impl FnMut(u64, &crate::RobotState) + Send + 'static) {
        self.observer = Some(Box::new(observer));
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
            let to = client.as_ref().and_then(|c| c.udp);
            if state_lost && to.is_some() {
                self.summary.states_withheld += 1;
            }
            if let Some(to) = to.filter(|_| !state_lost) {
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
            // Behind by more than two cycles, the simulator itself stalled (the host took its
            // CPU, or a step ran long). Running the missed cycles back to back would leave the
            // client no time to answer them: each would count as a lost command, and a stall of
            // 20 ms would end the motion with a communication reflex that the real robot, which
            // does not stall, would not raise. So the missed cycles are skipped and counted.
            let now = Instant::now();
            if now > next + period * 2 {
                self.summary.stalls += 1;
                self.summary.cycles_skipped += ((now - next).as_micros() / 1000) as u64;
                next = now + period;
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
            self.summary.clients += 1;
            *client = Some(Client::new(stream, peer));
        }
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
            if self.drop_by_fault() {
                self.summary.commands_dropped += 1;
                return None;
            }
        }
        got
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
        // A twist above the robot's translational limit (or not a number) is a reflex.
        let max_speed = match self.version {
            Version::V5 => super::limits::PANDA.cartesian[0][0],
            Version::V10 => super::limits::FR3.cartesian[0][0],
        };
        let too_fast = matches!(arm_command, ArmCommand::CartesianVelocity(t)
            if (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt() > max_speed);
        if too_fast || !arm_command.is_finite() {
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
        if let Some(observe) = self.observer.as_mut() {
            let mut served = s;
            served.tau = tau;
            observe(self.state.message_id, &served);
        }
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
}

fn identity() -> [f64; 16] {
    let mut m = [0.0; 16];
    m[0] = 1.0;
    m[5] = 1.0;
    m[10] = 1.0;
    m[15] = 1.0;
    m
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
