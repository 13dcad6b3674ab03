//! The gripper's service (TCP 1338, UDP state): Connect, Homing, Grasp, Move, Stop, on the
//! sim arm's fingers.

use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::time::{Duration, Instant};

use super::{Client, SimRobot};
use crate::ArmDriver;
use crate::GripperCommand;
use crate::fci::wire::{self, GRIPPER_HEADER, GRIPPER_STATE, GripperHeader, GripperState};

/// The gripper service's state.
#[derive(Default)]
pub(super) struct GripperSide {
    pub(super) listener: Option<TcpListener>,
    client: Option<Client>,
    /// A Move, Grasp or Homing waiting to finish.
    pending: Option<PendingMove>,
    message_id: u32,
}

/// A finger motion whose response is due when it ends.
#[derive(Debug, Clone, Copy)]
struct PendingMove {
    /// Its request's header (command and id are answered).
    header: GripperHeader,
    /// The width it goes to (m).
    target: f64,
    /// When it counts as failed.
    deadline: Instant,
    /// The width seen last cycle (NaN before the first).
    last_width: f64,
    /// Cycles the fingers have not moved.
    still: u32,
}

impl SimRobot {
    pub(super) fn serve_gripper(&mut self, udp: &UdpSocket) {
        let Some(listener) = &self.gripper.listener else {
            return;
        };
        while let Ok((stream, peer)) = listener.accept() {
            if self.gripper.client.is_some() {
                tracing::warn!("sim-robot: refused a second gripper client from {peer}");
                continue;
            }
            self.gripper.client = Some(Client::new(stream, peer));
        }
        let Some(mut c) = self.gripper.client.take() else {
            return;
        };
        let mut open = c.receive();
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
        let size = msg.len() as u32;
        GripperHeader { size, ..h }.encode(&mut msg);
        msg[GRIPPER_HEADER..].copy_from_slice(body);
        c.send(&msg);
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
            1 => self.gripper_target(c, h, 0.08, 0.1, 20.0),
            2 if p.len() >= 40 => {
                let [width, inner, outer, speed, force] = wire::f64s(p, 0);
                let _ = (inner, outer);
                self.gripper_target(c, h, width, speed, force);
            }
            3 if p.len() >= 16 => {
                let [width, speed] = wire::f64s(p, 0);
                self.gripper_target(c, h, width, speed, 20.0);
            }
            4 => {
                if let Ok(s) = self.arm.read() {
                    let _ = self.arm.gripper(&GripperCommand {
                        width: s.gripper_width,
                        speed: 0.1,
                        force: 20.0,
                    });
                }
                if let Some(m) = self.gripper.pending.take() {
                    Self::gripper_reply(c, m.header, &status(3));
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

    /// Starts the fingers towards `width`; a command the hand cannot do is answered at once
    /// with Fail.
    fn gripper_target(
        &mut self,
        c: &mut Client,
        h: GripperHeader,
        width: f64,
        speed: f64,
        force: f64,
    ) {
        let cmd = GripperCommand {
            width,
            speed: speed.clamp(0.0, 0.2),
            force: force.clamp(0.0, 140.0),
        };
        if self.arm.gripper(&cmd).is_ok() {
            self.gripper.pending = Some(PendingMove {
                header: h,
                target: width,
                deadline: Instant::now() + Duration::from_secs(5),
                last_width: f64::NAN,
                still: 0,
            });
        } else {
            Self::gripper_reply(c, h, &1u16.to_le_bytes());
        }
    }

    /// Answers a Move or Grasp once the fingers reached their target or stopped moving.
    fn gripper_progress(&mut self, c: &mut Client) {
        let Some(mut m) = self.gripper.pending else {
            return;
        };
        let Ok(s) = self.arm.read() else { return };
        let w = s.gripper_width;
        let moving = !m.last_width.is_finite() || (w - m.last_width).abs() > 1e-6;
        m.still = if moving { 0 } else { m.still + 1 };
        m.last_width = w;
        let reached = (w - m.target).abs() < 1e-3;
        let grasped = m.header.command == 2 && m.still > 50;
        if reached || grasped {
            Self::gripper_reply(c, m.header, &0u16.to_le_bytes());
            self.gripper.pending = None;
        } else if Instant::now() > m.deadline || m.still > 200 {
            Self::gripper_reply(c, m.header, &2u16.to_le_bytes());
            self.gripper.pending = None;
        } else {
            self.gripper.pending = Some(m);
        }
    }
}
