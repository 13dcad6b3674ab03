//! [`FciArm`]: a Franka Panda (FCI 5) or FR3 (FCI 10) behind [`ArmDriver`], over the robot's
//! own protocol: TCP 1337 for services, one UDP state and one UDP command per millisecond,
//! TCP 1338 for the gripper.
//!
//! The robot paces the loop: [`ArmDriver::read`] waits for the robot's next state once the
//! current one has been answered, and [`ArmDriver::command`] answers it (with that state's
//! `message_id`). Motions start on demand: a Cartesian velocity motion at `start`, and a
//! command of the other kind (joint velocity) ends the running motion and starts its own.
//! Every command is low-pass filtered and rate limited to the Panda's limits before it is
//! sent, as libfranka does. The per-cycle path reads and writes caller-owned buffers only.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

use advice_urdf::Chain;
use nalgebra::SVector;

use super::limits::{self, CartesianLimiter, JointLimiter, Limits};
use super::wire::{
    self, Command, ControllerMode, GRIPPER_HEADER, GripperHeader, GripperState, HEADER, Header,
    MotionMode, MoveRequest, MoveStatus, RobotMode, Version, WireCommand, WireState,
};
use crate::{ArmCommand, ArmDriver, DOF, DriverError, GripperCommand, RobotState};

/// How to reach the robot.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FciConfig {
    /// The robot's address (host or IP; the port is 1337 unless given as `host:port`).
    pub address: String,
    /// FCI version to speak: 10 (FR3), 5 (Panda), or 0 to try 10 and take the robot's answer.
    pub version: u16,
    /// Seconds without a state after which the robot counts as lost.
    pub lost_after: f64,
    /// Cutoff of the command low-pass filter (Hz; 1000 or more: off), libfranka's default 100.
    pub cutoff_frequency: f64,
    /// Rate-limit every command to the Panda's velocity, acceleration and jerk limits.
    pub rate_limit: bool,
    /// After a reflex, clear it (AutomaticErrorRecovery) before the next motion starts.
    pub automatic_recovery: bool,
    /// Connect the gripper service (port 1338, or `gripper_port`).
    pub gripper: bool,
    /// The gripper port (0: 1338).
    #[serde(default)]
    pub gripper_port: u16,
    /// Seconds to wait for a TCP connection or a service's response.
    pub timeout: f64,
}

impl Default for FciConfig {
    fn default() -> Self {
        Self {
            address: "127.0.0.1".into(),
            version: 0,
            lost_after: 0.08,
            cutoff_frequency: 100.0,
            rate_limit: true,
            automatic_recovery: false,
            gripper: true,
            gripper_port: 0,
            timeout: 2.0,
        }
    }
}

/// The running motion.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum MotionKind {
    Cartesian,
    Joint,
}

#[derive(Debug, Clone, Copy)]
struct Motion {
    kind: MotionKind,
    move_id: u32,
}

/// The gripper's connection.
struct Gripper {
    tcp: TcpStream,
    udp: UdpSocket,
    next_id: u32,
    width: f64,
}

/// A Franka arm over FCI.
pub struct FciArm {
    config: FciConfig,
    version: Version,
    tcp: TcpStream,
    udp: UdpSocket,
    /// Where the robot's states come from (commands go back there).
    robot: Option<SocketAddr>,
    next_id: u32,
    /// Responses read while waiting for another one.
    stash: Vec<(Header, Vec<u8>)>,
    wire: WireState,
    state: RobotState,
    first_id: u64,
    /// Whether a command has answered the newest state.
    answered: bool,
    started: bool,
    motion: Option<Motion>,
    cartesian: CartesianLimiter,
    joint: JointLimiter,
    chain: Chain,
    jac: nalgebra::Matrix6xX<f64>,
    gripper: Option<Gripper>,
    recv: Box<[u8; wire::MAX_DATAGRAM]>,
    spare: Box<[u8; wire::MAX_DATAGRAM]>,
    send: [u8; 371],
    /// Datagrams of the wrong size received.
    pub protocol_errors: u64,
    /// States skipped because a newer one was already waiting.
    pub skipped_states: u64,
}

/// The limits commands are shaped to on version `v`'s robot.
fn limits_of(v: Version) -> &'static Limits {
    match v {
        Version::V5 => &limits::PANDA,
        Version::V10 => &limits::FR3,
    }
}

fn io_lost(what: &str, e: impl std::fmt::Display) -> DriverError {
    DriverError::Lost(format!("{what}: {e}"))
}

impl FciArm {
    /// Connects to the robot at `config.address`, negotiates the version and waits for the
    /// first state. `chain` is the arm's kinematics (joint limits, the TCP and its twist).
    pub fn connect(config: FciConfig, chain: Chain) -> Result<Self, DriverError> {
        let versions: &[Version] = match config.version {
            0 | 10 => &[Version::V10, Version::V5],
            5 => &[Version::V5],
            n => {
                return Err(DriverError::Protocol(format!(
                    "driver.fci.version = {n}: FCI 5 (Panda) and 10 (FR3) are spoken"
                )));
            }
        };
        let mut last = None;
        for &v in versions {
            match Self::connect_as(&config, v, &chain) {
                Ok(arm) => return Ok(arm),
                Err(ConnectError::Incompatible(robot)) if config.version == 0 => {
                    last = Some(robot);
                    if let Some(rv) = Version::from_number(robot)
                        && rv != v
                    {
                        return Self::connect_as(&config, rv, &chain)
                            .map_err(ConnectError::into_driver);
                    }
                }
                Err(e) => return Err(e.into_driver()),
            }
        }
        Err(DriverError::Protocol(format!(
            "the robot at {} speaks FCI {}; this driver speaks 5 and 10",
            config.address,
            last.unwrap_or(0)
        )))
    }

    fn connect_as(config: &FciConfig, v: Version, chain: &Chain) -> Result<Self, ConnectError> {
        let addr = resolve(&config.address, wire::COMMAND_PORT)?;
        let timeout = Duration::from_secs_f64(config.timeout.max(0.01));
        let tcp = TcpStream::connect_timeout(&addr, timeout)
            .map_err(|e| ConnectError::Driver(io_lost(&format!("connecting to {addr}"), e)))?;
        let _ = tcp.set_nodelay(true);
        let _ = tcp.set_read_timeout(Some(timeout));
        let udp = UdpSocket::bind("0.0.0.0:0")
            .map_err(|e| ConnectError::Driver(io_lost("binding UDP", e)))?;
        let port = udp
            .local_addr()
            .map_err(|e| ConnectError::Driver(io_lost("UDP", e)))?
            .port();
        let lost = Duration::from_secs_f64(config.lost_after.max(0.002));
        let _ = udp.set_read_timeout(Some(lost));
        let mut arm = Self {
            config: config.clone(),
            version: v,
            tcp,
            udp,
            robot: None,
            next_id: 1,
            stash: Vec::new(),
            wire: WireState::default(),
            state: RobotState::default(),
            first_id: 0,
            answered: true,
            started: false,
            motion: None,
            cartesian: CartesianLimiter::new(
                limits_of(v),
                0.001,
                config.cutoff_frequency,
                config.rate_limit,
            ),
            joint: JointLimiter::new(
                limits_of(v),
                0.001,
                config.cutoff_frequency,
                config.rate_limit,
            ),
            chain: chain.clone(),
            jac: nalgebra::Matrix6xX::zeros(DOF),
            gripper: None,
            recv: Box::new([0u8; wire::MAX_DATAGRAM]),
            spare: Box::new([0u8; wire::MAX_DATAGRAM]),
            send: [0u8; 371],
            protocol_errors: 0,
            skipped_states: 0,
        };
        let mut req = [0u8; 4];
        req[0..2].copy_from_slice(&v.number().to_le_bytes());
        req[2..4].copy_from_slice(&port.to_le_bytes());
        let id = arm
            .request(Command::Connect, &req)
            .map_err(ConnectError::Driver)?;
        let body = arm.response(id, timeout).map_err(ConnectError::Driver)?;
        if body.len() < 3 {
            return Err(ConnectError::Driver(DriverError::Protocol(format!(
                "Connect: a response of {} bytes",
                body.len()
            ))));
        }
        let robot_version = u16::from_le_bytes([body[1], body[2]]);
        if body[0] != 0 {
            return Err(ConnectError::Incompatible(robot_version));
        }
        arm.next_state().map_err(ConnectError::Driver)?;
        arm.first_id = arm.wire.message_id;
        arm.update_state();
        if config.gripper {
            arm.gripper = Some(
                arm.connect_gripper(addr, timeout)
                    .map_err(ConnectError::Driver)?,
            );
        }
        Ok(arm)
    }

    fn connect_gripper(
        &self,
        robot: SocketAddr,
        timeout: Duration,
    ) -> Result<Gripper, DriverError> {
        let port = if self.config.gripper_port == 0 {
            wire::GRIPPER_PORT
        } else {
            self.config.gripper_port
        };
        let addr = SocketAddr::new(robot.ip(), port);
        let mut tcp = TcpStream::connect_timeout(&addr, timeout)
            .map_err(|e| io_lost(&format!("the gripper at {addr}"), e))?;
        let _ = tcp.set_read_timeout(Some(timeout));
        let udp =
            UdpSocket::bind("0.0.0.0:0").map_err(|e| io_lost("binding the gripper's UDP", e))?;
        let uport = udp.local_addr().map_err(|e| io_lost("UDP", e))?.port();
        let _ = udp.set_nonblocking(true);
        let mut msg = [0u8; GRIPPER_HEADER + 4];
        GripperHeader {
            command: 0,
            command_id: 1,
            size: msg.len() as u32,
        }
        .encode(&mut msg);
        msg[10..12].copy_from_slice(&wire::GRIPPER_VERSION.to_le_bytes());
        msg[12..14].copy_from_slice(&uport.to_le_bytes());
        tcp.write_all(&msg)
            .map_err(|e| io_lost("gripper Connect", e))?;
        let mut resp = [0u8; GRIPPER_HEADER + 4];
        tcp.read_exact(&mut resp)
            .map_err(|e| io_lost("gripper Connect response", e))?;
        let status = u16::from_le_bytes([resp[10], resp[11]]);
        if status != 0 {
            let v = u16::from_le_bytes([resp[12], resp[13]]);
            return Err(DriverError::Protocol(format!(
                "the gripper speaks version {v}, this driver {}",
                wire::GRIPPER_VERSION
            )));
        }
        let _ = tcp.set_nonblocking(true);
        Ok(Gripper {
            tcp,
            udp,
            next_id: 2,
            width: 0.0,
        })
    }

    /// The FCI version in use.
    pub fn version(&self) -> Version {
        self.version
    }

    /// The last state as the robot sent it.
    pub fn wire_state(&self) -> &WireState {
        &self.wire
    }

    /// Sends a service request; returns its command id.
    fn request(&mut self, command: Command, payload: &[u8]) -> Result<u32, DriverError> {
        let code = command.code(self.version).ok_or_else(|| {
            DriverError::Protocol(format!(
                "{command:?} does not exist in FCI {}",
                self.version.number()
            ))
        })?;
        let id = self.next_id;
        self.next_id += 1;
        let mut msg = vec![0u8; HEADER + payload.len()];
        Header {
            command: code,
            command_id: id,
            size: msg.len() as u32,
        }
        .encode(&mut msg);
        msg[HEADER..].copy_from_slice(payload);
        let _ = self.tcp.set_nonblocking(false);
        self.tcp
            .write_all(&msg)
            .map_err(|e| io_lost(&format!("sending {command:?}"), e))?;
        Ok(id)
    }

    /// Waits for the response to request `id`; responses to others are kept for later.
    fn response(&mut self, id: u32, timeout: Duration) -> Result<Vec<u8>, DriverError> {
        if let Some(i) = self.stash.iter().position(|(h, _)| h.command_id == id) {
            return Ok(self.stash.remove(i).1);
        }
        let _ = self.tcp.set_nonblocking(false);
        let _ = self.tcp.set_read_timeout(Some(timeout));
        let start = Instant::now();
        loop {
            let mut head = [0u8; HEADER];
            self.tcp
                .read_exact(&mut head)
                .map_err(|e| io_lost("waiting for a response", e))?;
            let h = Header::decode(&head);
            if (h.size as usize) < HEADER || h.size > 1 << 24 {
                return Err(DriverError::Protocol(format!(
                    "a response of {} bytes",
                    h.size
                )));
            }
            let mut body = vec![0u8; h.size as usize - HEADER];
            self.tcp
                .read_exact(&mut body)
                .map_err(|e| io_lost("reading a response", e))?;
            if h.command_id == id {
                return Ok(body);
            }
            self.stash.push((h, body));
            if start.elapsed() > timeout {
                return Err(DriverError::Lost(format!("no response to request {id}")));
            }
        }
    }

    /// Calls a service and returns its status byte and the rest.
    pub fn call(&mut self, command: Command, payload: &[u8]) -> Result<(u8, Vec<u8>), DriverError> {
        let id = self.request(command, payload)?;
        let timeout = Duration::from_secs_f64(self.config.timeout);
        let mut body = self.response(id, timeout)?;
        if body.is_empty() {
            return Err(DriverError::Protocol(format!(
                "{command:?}: an empty response"
            )));
        }
        let status = body.remove(0);
        Ok((status, body))
    }

    /// The robot's URDF (FCI 10's GetRobotModel). FCI 5 robots serve a model library
    /// instead, which this driver does not load.
    pub fn robot_model(&mut self) -> Result<String, DriverError> {
        if self.version == Version::V5 {
            return Err(DriverError::Protocol(
                "FCI 5 has no GetRobotModel (its LoadModelLibrary serves a shared object)".into(),
            ));
        }
        let (status, body) = self.call(Command::GetRobotModel, &[])?;
        if status != 0 {
            return Err(DriverError::Protocol(format!(
                "GetRobotModel: {}",
                wire::status_name(Command::GetRobotModel, status, self.version)
            )));
        }
        String::from_utf8(body)
            .map_err(|_| DriverError::Protocol("GetRobotModel: the model is not UTF-8".into()))
    }

    /// Clears a reflex: the robot goes back to idle.
    pub fn recover(&mut self) -> Result<(), DriverError> {
        let (status, _) = self.call(Command::AutomaticErrorRecovery, &[])?;
        if status != 0 {
            return Err(DriverError::Protocol(format!(
                "AutomaticErrorRecovery: {}",
                wire::status_name(Command::AutomaticErrorRecovery, status, self.version)
            )));
        }
        // The state shows idle within a few cycles.
        for _ in 0..100 {
            self.next_state()?;
            if RobotMode::from_code(self.wire.robot_mode) == RobotMode::Idle {
                break;
            }
        }
        Ok(())
    }

    /// Once the newest state has been answered, waits for the next one and checks it against
    /// the running motion: the robot's pace.
    fn await_state(&mut self) -> Result<(), DriverError> {
        if self.answered {
            self.next_state()?;
            self.check_motion()?;
        }
        Ok(())
    }

    /// Waits for the next state (keeping the newest if several are queued) and updates
    /// [`RobotState`] from it.
    fn next_state(&mut self) -> Result<(), DriverError> {
        let n = self.version.state_size();
        loop {
            let (len, from) = match self.udp.recv_from(&mut self.recv[..]) {
                Ok(x) => x,
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Err(DriverError::Lost(format!(
                        "no state from the robot for {:.0} ms",
                        self.config.lost_after * 1e3
                    )));
                }
                Err(e) => return Err(io_lost("receiving a state", e)),
            };
            if len != n {
                self.protocol_errors += 1;
                continue;
            }
            self.robot = Some(from);
            // Newer states already waiting: take the newest (libfranka does the same).
            loop {
                // SAFETY: recv(2) into our own buffer of its full length; MSG_DONTWAIT never
                // blocks.
                let more = unsafe {
                    libc::recv(
                        self.udp.as_raw_fd(),
                        self.spare.as_mut_ptr().cast(),
                        wire::MAX_DATAGRAM,
                        libc::MSG_DONTWAIT,
                    )
                };
                if more < 0 {
                    break;
                }
                if more as usize == n {
                    std::mem::swap(&mut self.recv, &mut self.spare);
                    self.skipped_states += 1;
                } else {
                    self.protocol_errors += 1;
                }
            }
            let Ok(s) = WireState::decode(&self.recv[..n], self.version) else {
                continue;
            };
            if s.message_id <= self.wire.message_id && self.wire.message_id != 0 {
                continue; // an old state arriving late
            }
            self.wire = s;
            self.answered = false;
            self.read_gripper();
            self.update_state();
            return Ok(());
        }
    }

    fn read_gripper(&mut self) {
        let Some(g) = self.gripper.as_mut() else {
            return;
        };
        let mut b = [0u8; 64];
        while let Ok(n) = g.udp.recv(&mut b) {
            if let Ok(s) = GripperState::decode(&b[..n]) {
                g.width = s.width;
            }
        }
        // Responses to gripper moves are not waited for; drop them.
        let mut sink = [0u8; 256];
        while let Ok(n) = g.tcp.read(&mut sink) {
            if n == 0 {
                break;
            }
        }
    }

    fn update_state(&mut self) {
        let w = &self.wire;
        let q = w.q;
        let pose = self.chain.jacobian(&q, &mut self.jac);
        let twist = &self.jac * SVector::<f64, DOF>::from_column_slice(&w.dq);
        let r = pose.rotation;
        self.state = RobotState {
            time: (w.message_id.saturating_sub(self.first_id)) as f64 * 1e-3,
            q,
            dq: w.dq,
            tau: w.tau_j,
            q_d: w.q_d,
            ee_position: pose.translation.vector.into(),
            ee_orientation: [r.i, r.j, r.k, r.w],
            ee_velocity: twist.into(),
            gripper_width: self.gripper.as_ref().map_or(0.0, |g| g.width),
            command_success_rate: w.control_command_success_rate,
            errors: wire::flags_mask(&w.errors),
            reflex_reason: wire::flags_mask(&w.reflex_reason),
            robot_mode: w.robot_mode,
        };
    }

    /// Checks the state against the running motion: a robot that left Move mode ended it.
    fn check_motion(&mut self) -> Result<(), DriverError> {
        let Some(m) = self.motion else { return Ok(()) };
        let mode = RobotMode::from_code(self.wire.robot_mode);
        if mode == RobotMode::Move {
            return Ok(());
        }
        self.motion = None;
        let status = self
            .response(m.move_id, Duration::from_millis(200))
            .ok()
            .and_then(|b| b.first().copied())
            .and_then(|s| MoveStatus::from_code(s, self.version));
        let reasons = wire::flag_names(wire::flags_mask(&self.wire.reflex_reason));
        let errors = wire::flag_names(wire::flags_mask(&self.wire.errors));
        Err(DriverError::Reflex(format!(
            "the robot ended the motion: robot mode {}, Move {}, reflex reason {reasons}, errors {errors}",
            mode.name(),
            status.map_or("without a response".to_string(), |s| format!("{s:?}")),
        )))
    }

    /// Starts a motion of `kind` and waits until the robot runs it.
    fn begin(&mut self, kind: MotionKind) -> Result<(), DriverError> {
        if self.config.automatic_recovery
            && RobotMode::from_code(self.wire.robot_mode) == RobotMode::Reflex
        {
            self.recover()?;
        }
        let (controller, mode) = match kind {
            MotionKind::Cartesian => (
                ControllerMode::CartesianImpedance,
                MotionMode::CartesianVelocity,
            ),
            MotionKind::Joint => (ControllerMode::JointImpedance, MotionMode::JointVelocity),
        };
        let req = MoveRequest {
            controller_mode: controller as u32,
            motion_mode: mode as u32,
            path_deviation: [10.0, 3.12, 2.0 * std::f64::consts::PI],
            goal_deviation: [10.0, 3.12, 2.0 * std::f64::consts::PI],
        };
        let mut payload = vec![0u8; self.version.move_size()];
        req.encode(self.version, &mut payload);
        let id = self.request(Command::Move, &payload)?;
        let timeout = Duration::from_secs_f64(self.config.timeout);
        let body = self.response(id, timeout)?;
        let status = body
            .first()
            .and_then(|&s| MoveStatus::from_code(s, self.version));
        if status != Some(MoveStatus::MotionStarted) {
            return Err(DriverError::Reflex(format!(
                "the robot refused the motion: {}; robot mode {}, errors {}",
                status.map_or("no status".to_string(), |s| format!("{s:?}")),
                RobotMode::from_code(self.wire.robot_mode).name(),
                wire::flag_names(wire::flags_mask(&self.wire.errors))
            )));
        }
        // Until the state shows the motion, the client only reads.
        let start = Instant::now();
        loop {
            self.next_state()?;
            if RobotMode::from_code(self.wire.robot_mode) == RobotMode::Move
                && self.wire.motion_generator_mode == mode.state_code()
            {
                break;
            }
            if start.elapsed() > timeout {
                return Err(DriverError::Lost("the motion did not start".into()));
            }
        }
        self.cartesian.reset();
        self.joint.reset(&self.wire.dq);
        self.motion = Some(Motion { kind, move_id: id });
        Ok(())
    }

    /// Ends the running motion: `motion_generation_finished` until the robot is idle.
    fn end(&mut self) -> Result<(), DriverError> {
        let Some(m) = self.motion else { return Ok(()) };
        let start = Instant::now();
        while RobotMode::from_code(self.wire.robot_mode) == RobotMode::Move {
            let mut c = WireCommand {
                message_id: self.wire.message_id,
                motion_generation_finished: true,
                ..WireCommand::default()
            };
            c.o_t_ee_c = self.wire.o_t_ee;
            c.q_c = self.wire.q;
            self.send_command(&c)?;
            self.next_state()?;
            if start.elapsed() > Duration::from_secs(1) {
                break;
            }
        }
        self.motion = None;
        let _ = self.response(m.move_id, Duration::from_millis(500));
        Ok(())
    }

    fn send_command(&mut self, c: &WireCommand) -> Result<(), DriverError> {
        let n = self.version.command_size();
        c.encode(self.version, &mut self.send[..n]);
        let to = self
            .robot
            .ok_or_else(|| DriverError::Lost("no state received yet".into()))?;
        self.udp
            .send_to(&self.send[..n], to)
            .map_err(|e| io_lost("sending a command", e))?;
        self.answered = true;
        Ok(())
    }

    /// Moves the TCP to `target` (m) with a Cartesian velocity motion at up to `speed` m/s,
    /// within `timeout` seconds.
    pub fn move_tcp_to(
        &mut self,
        target: [f64; 3],
        speed: f64,
        timeout: f64,
    ) -> Result<(), DriverError> {
        let left = self.approach(target, speed, timeout)?;
        if left < 2e-3 {
            return Ok(());
        }
        // A robot's impedance may hold it a little off the target under gravity.
        if left < 1e-2 {
            tracing::warn!("the TCP stopped {left:.4} m from {target:?}");
            return Ok(());
        }
        Err(DriverError::Reflex(format!(
            "the TCP did not reach {target:?} in {timeout} s ({left:.4} m left)"
        )))
    }

    /// Drives the TCP towards `target` at up to `speed` m/s until it is there and at rest, or
    /// `duration` s have passed; the distance left.
    fn approach(
        &mut self,
        target: [f64; 3],
        speed: f64,
        duration: f64,
    ) -> Result<f64, DriverError> {
        let start = self.state.time;
        loop {
            let s = self.read()?;
            let err: [f64; 3] = std::array::from_fn(|i| target[i] - s.ee_position[i]);
            let dist = err.iter().map(|e| e * e).sum::<f64>().sqrt();
            let speed_now = s.ee_velocity[..3].iter().map(|v| v * v).sum::<f64>().sqrt();
            if (dist < 2e-3 && speed_now < 5e-3) || s.time - start > duration {
                return Ok(dist);
            }
            let gain = 4.0;
            let scale = (gain * dist).min(speed) / dist.max(1e-9);
            let twist = [
                err[0] * scale,
                err[1] * scale,
                err[2] * scale,
                0.0,
                0.0,
                0.0,
            ];
            self.command(&ArmCommand::CartesianVelocity(twist))?;
        }
    }

    /// Moves the joints to `goal` (rad) with a joint velocity motion, within `timeout` s. Every
    /// joint's velocity is `2/s * (goal - q)`, scaled together so that none exceeds `speed`
    /// rad/s: the path is a straight line in joint space, as libfranka's example motion
    /// generator moves to a joint configuration.
    pub fn move_joints_to(
        &mut self,
        goal: &[f64; DOF],
        speed: f64,
        timeout: f64,
    ) -> Result<(), DriverError> {
        let start = self.state.time;
        loop {
            let s = self.read()?;
            let err: [f64; DOF] = std::array::from_fn(|i| goal[i] - s.q[i]);
            let worst = err.iter().fold(0.0f64, |m, e| m.max(e.abs()));
            let moving = s.dq.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if worst < 1e-3 && moving < 1e-2 {
                return Ok(());
            }
            if s.time - start > timeout {
                return Err(DriverError::Reflex(format!(
                    "the joints did not reach {goal:.3?} in {timeout} s (largest error {worst:.4} rad)"
                )));
            }
            let gain = 2.0;
            let scale = (gain * worst).min(speed) / worst.max(1e-9);
            let dq: [f64; DOF] = std::array::from_fn(|i| err[i] * scale);
            self.command(&ArmCommand::JointVelocity(dq))?;
        }
    }

    /// Moves the arm to an episode's start: the TCP at `tcp` with the hand pointing down, in the
    /// joint configuration the simulated arm starts from ([`crate::sim::ik_down`]), whatever
    /// posture the last episode left. Cartesian velocity motions leave the arm's redundant
    /// joint where they found it, so episode after episode of them let the elbow wander off
    /// towards its limits, from where a straight Cartesian return may be out of reach.
    /// First a lift straight up to the start's height (a peg pressed into the table or the
    /// hole's block comes off it first; a lift the posture does not allow ends after 3 s),
    /// then a joint motion to the start configuration at up to 0.5 rad/s, then the last
    /// millimetres in Cartesian space.
    pub fn move_to_start(&mut self, tcp: [f64; 3], speed: f64) -> Result<(), DriverError> {
        let goal = crate::sim::ik_down(&self.chain, tcp).ok_or_else(|| {
            DriverError::Reflex(format!(
                "the episode's start {tcp:?} is out of the arm's reach"
            ))
        })?;
        let here = self.read()?.ee_position;
        if here[2] < tcp[2] - 1e-2 {
            self.approach([here[0], here[1], tcp[2]], speed, 3.0)?;
        }
        self.move_joints_to(&goal, 0.5, 30.0)?;
        self.move_tcp_to(tcp, speed, 10.0)
    }
}

/// Connecting failed, or the robot speaks another version.
enum ConnectError {
    Incompatible(u16),
    Driver(DriverError),
}

impl ConnectError {
    fn into_driver(self) -> DriverError {
        match self {
            Self::Incompatible(v) => DriverError::Protocol(format!("the robot speaks FCI {v}")),
            Self::Driver(e) => e,
        }
    }
}

fn resolve(address: &str, port: u16) -> Result<SocketAddr, ConnectError> {
    let with_port = if address.contains(':') {
        address.to_string()
    } else {
        format!("{address}:{port}")
    };
    with_port
        .to_socket_addrs()
        .ok()
        .and_then(|mut a| a.next())
        .ok_or_else(|| {
            ConnectError::Driver(DriverError::Protocol(format!(
                "driver.fci.address = {address:?}: not an address"
            )))
        })
}

impl ArmDriver for FciArm {
    fn start(&mut self) -> Result<(), DriverError> {
        self.started = true;
        if self.motion.is_none() {
            self.begin(MotionKind::Cartesian)?;
        }
        Ok(())
    }

    fn stop(&mut self) -> Result<(), DriverError> {
        self.started = false;
        self.end()
    }

    fn read(&mut self) -> Result<RobotState, DriverError> {
        self.await_state()?;
        Ok(self.state)
    }

    fn command(&mut self, command: &ArmCommand) -> Result<(), DriverError> {
        if !self.started {
            return Err(DriverError::NotStarted);
        }
        if !command.is_finite() {
            return Err(DriverError::NonFinite { what: "arm" });
        }
        let kind = match command {
            ArmCommand::JointVelocity(_) => MotionKind::Joint,
            ArmCommand::CartesianVelocity(_) => MotionKind::Cartesian,
            ArmCommand::Hold => self.motion.map_or(MotionKind::Cartesian, |m| m.kind),
        };
        if self.motion.is_some_and(|m| m.kind != kind) {
            self.end()?;
        }
        if self.motion.is_none() {
            self.begin(kind)?;
        }
        self.await_state()?;
        let mut c = WireCommand {
            message_id: self.wire.message_id,
            ..WireCommand::default()
        };
        match (kind, command) {
            (MotionKind::Cartesian, ArmCommand::CartesianVelocity(t)) => {
                c.o_dp_ee_c = self.cartesian.next(t)
            }
            (MotionKind::Cartesian, _) => c.o_dp_ee_c = self.cartesian.next(&[0.0; 6]),
            (MotionKind::Joint, ArmCommand::JointVelocity(v)) => {
                c.dq_c = self.joint.next(v, &self.wire.q, &self.chain)
            }
            (MotionKind::Joint, _) => {
                c.dq_c = self.joint.next(&[0.0; DOF], &self.wire.q, &self.chain)
            }
        }
        self.send_command(&c)
    }

    fn gripper(&mut self, command: &GripperCommand) -> Result<(), DriverError> {
        if !self.started {
            return Err(DriverError::NotStarted);
        }
        command.validate()?;
        let g = self.gripper.as_mut().ok_or_else(|| {
            DriverError::Lost("no gripper connected (driver.fci.gripper = false)".into())
        })?;
        // A Move (width, speed): the fingers go there; Grasp would need the object's width.
        let mut msg = [0u8; GRIPPER_HEADER + 16];
        GripperHeader {
            command: 3,
            command_id: g.next_id,
            size: msg.len() as u32,
        }
        .encode(&mut msg);
        g.next_id += 1;
        wire::put_f64s(
            &mut msg,
            GRIPPER_HEADER,
            &[command.width, command.speed.max(0.01)],
        );
        let _ = g.tcp.set_nonblocking(false);
        let r = g.tcp.write_all(&msg);
        let _ = g.tcp.set_nonblocking(true);
        r.map_err(|e| io_lost("gripper Move", e))
    }

    fn period(&self) -> f64 {
        0.001
    }

    fn joint_limits(&self) -> [(f64, f64); DOF] {
        std::array::from_fn(|i| (self.chain.joints[i].lower, self.chain.joints[i].upper))
    }

    fn velocity_limits(&self) -> [f64; DOF] {
        std::array::from_fn(|i| self.chain.joints[i].velocity)
    }

    fn robot_paced(&self) -> bool {
        true
    }
}

impl Drop for FciArm {
    fn drop(&mut self) {
        if self.motion.is_some() {
            let _ = self.end();
        }
    }
}
