//! The bridge's frames: one iceoryx2 message per Zenoh sample, little-endian, every field
//! written out (no struct padding on the wire), so both ends agree byte for byte whatever
//! their compilers.
//!
//! | bytes | field |
//! |---|---|
//! | 4 | magic `ADVZ` |
//! | 1 | format version (1) |
//! | 1 | kind: 1 state, 2 transition, 3 episode, 4 heartbeat |
//! | 2 | zero |
//! | 8 | source: the sending bridge (random per process) |
//! | .. | the message's fields in declaration order; a transition carries only its used
//! `obs`, `action`, `next_obs` entries; a heartbeat, a count and that many actor ids (u32) |
//!
//! Weight blobs travel as they are (they carry their own checksum, checked by the control
//! process that loads them).

use crate::ipc::{EpisodeMsg, MAX_ACT, MAX_ACTORS, MAX_OBS, StateMsg, TransitionMsg};

const MAGIC: &[u8; 4] = b"ADVZ";
const VERSION: u8 = 1;
const HEADER: usize = 16;

/// One decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Frame {
    /// A robot state sample.
    State(Box<StateMsg>),
    /// A transition.
    Transition(Box<TransitionMsg>),
    /// An episode record.
    Episode(EpisodeMsg),
    /// The actors a bridge is carrying (sent every half second, so an idle actor stays its).
    Heartbeat(Vec<u32>),
}

/// Why bytes are not a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// Fewer bytes than a header.
    #[error("{0} bytes is shorter than a frame header ({HEADER})")]
    Short(usize),
    /// Not this format.
    #[error("bad magic {0:02x?} (expected \"ADVZ\")")]
    Magic([u8; 4]),
    /// Another format version.
    #[error("format version {0} (this build reads {VERSION})")]
    Version(u8),
    /// An unknown kind.
    #[error("unknown frame kind {0}")]
    Kind(u8),
    /// The length does not fit the kind.
    #[error("a {kind} frame of {len} bytes (expected {expected})")]
    Length {
        /// The kind.
        kind: &'static str,
        /// Bytes received.
        len: usize,
        /// Bytes the header implies.
        expected: usize,
    },
    /// A size field beyond what the streams carry.
    #[error("{field} = {value} exceeds {max}")]
    Size {
        /// The field.
        field: &'static str,
        /// Its value.
        value: usize,
        /// The largest allowed.
        max: usize,
    },
}

struct Out(Vec<u8>);

impl Out {
    fn new(kind: u8, source: u64, capacity: usize) -> Self {
        let mut v = Vec::with_capacity(HEADER + capacity);
        v.extend_from_slice(MAGIC);
        v.extend_from_slice(&[VERSION, kind, 0, 0]);
        v.extend_from_slice(&source.to_le_bytes());
        Self(v)
    }
    fn u8(&mut self, x: u8) {
        self.0.push(x);
    }
    fn u32(&mut self, x: u32) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn i32(&mut self, x: i32) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn u64(&mut self, x: u64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    fn f64s(&mut self, xs: &[f64]) {
        for x in xs {
            self.0.extend_from_slice(&x.to_le_bytes());
        }
    }
}

struct In<'a>(&'a [u8]);

impl In<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let (head, rest) = self.0.split_at(N);
        self.0 = rest;
        head.try_into().expect("length checked before reading")
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn f64s(&mut self, out: &mut [f64]) {
        for x in out {
            *x = self.f64();
        }
    }
}

const STATE_LEN: usize = 8 + 4 + 8 + 8 + 8 * (7 * 3 + 3 + 4 + 6 + 1);
const TRANSITION_FIXED: usize = 8 + 4 + 8 + 8 + 8 + 4 + 4 + 4 + 1 + 1 + 8;
const EPISODE_LEN: usize = 8 + 4 + 8 + 8 + 8 + 4 + 4 + 1;

/// A state frame.
pub fn state(source: u64, m: &StateMsg) -> Vec<u8> {
    let mut o = Out::new(1, source, STATE_LEN);
    o.u64(m.seq);
    o.u32(m.actor);
    o.u64(m.tick);
    o.f64s(&[m.time]);
    o.f64s(&m.q);
    o.f64s(&m.dq);
    o.f64s(&m.tau);
    o.f64s(&m.ee_position);
    o.f64s(&m.ee_orientation);
    o.f64s(&m.ee_velocity);
    o.f64s(&[m.gripper_width]);
    o.0
}

/// A transition frame (only the used entries of its arrays).
pub fn transition(source: u64, m: &TransitionMsg) -> Vec<u8> {
    let (n, a) = (m.obs_dim as usize, m.act_dim as usize);
    let mut o = Out::new(2, source, TRANSITION_FIXED + 8 * (2 * n + a));
    o.u64(m.seq);
    o.u32(m.actor);
    o.u64(m.episode);
    o.u64(m.policy_version);
    o.f64s(&[m.time]);
    o.u32(m.step);
    o.u32(m.obs_dim);
    o.u32(m.act_dim);
    o.u8(m.done);
    o.u8(m.success);
    o.f64s(&[m.reward]);
    o.f64s(m.obs());
    o.f64s(m.action());
    o.f64s(m.next_obs());
    o.0
}

/// An episode frame.
pub fn episode(source: u64, m: &EpisodeMsg) -> Vec<u8> {
    let mut o = Out::new(3, source, EPISODE_LEN);
    o.u64(m.seq);
    o.u32(m.actor);
    o.u64(m.episode);
    o.u64(m.policy_version);
    o.f64s(&[m.ret]);
    o.u32(m.length);
    o.i32(m.first_success);
    o.u8(m.success);
    o.0
}

/// A heartbeat frame naming the actors the bridge carries.
pub fn heartbeat(source: u64, actors: &[u32]) -> Vec<u8> {
    let mut o = Out::new(4, source, 4 + 4 * actors.len());
    o.u32(actors.len() as u32);
    for &a in actors {
        o.u32(a);
    }
    o.0
}

fn exact(kind: &'static str, len: usize, expected: usize) -> Result<(), FrameError> {
    if len == HEADER + expected {
        Ok(())
    } else {
        Err(FrameError::Length {
            kind,
            len,
            expected: HEADER + expected,
        })
    }
}

fn at_most(field: &'static str, value: usize, max: usize) -> Result<(), FrameError> {
    if value <= max {
        Ok(())
    } else {
        Err(FrameError::Size { field, value, max })
    }
}

/// Decodes a frame: its source and message. Refuses anything but an exact frame of this
/// format (a short, long or foreign sample is an error naming what is wrong).
pub fn decode(bytes: &[u8]) -> Result<(u64, Frame), FrameError> {
    if bytes.len() < HEADER {
        return Err(FrameError::Short(bytes.len()));
    }
    let mut i = In(bytes);
    let magic = i.take::<4>();
    if &magic != MAGIC {
        return Err(FrameError::Magic(magic));
    }
    let [version, kind, _, _] = i.take::<4>();
    if version != VERSION {
        return Err(FrameError::Version(version));
    }
    let source = i.u64();
    let body = bytes.len() - HEADER;
    let frame = match kind {
        1 => {
            exact("state", bytes.len(), STATE_LEN)?;
            let mut m = StateMsg {
                seq: i.u64(),
                actor: i.u32(),
                tick: i.u64(),
                time: i.f64(),
                ..StateMsg::default()
            };
            i.f64s(&mut m.q);
            i.f64s(&mut m.dq);
            i.f64s(&mut m.tau);
            i.f64s(&mut m.ee_position);
            i.f64s(&mut m.ee_orientation);
            i.f64s(&mut m.ee_velocity);
            m.gripper_width = i.f64();
            Frame::State(Box::new(m))
        }
        2 => {
            if body < TRANSITION_FIXED {
                exact("transition", bytes.len(), TRANSITION_FIXED)?;
            }
            let mut m = Box::new(TransitionMsg {
                seq: i.u64(),
                actor: i.u32(),
                episode: i.u64(),
                policy_version: i.u64(),
                time: i.f64(),
                step: i.u32(),
                obs_dim: i.u32(),
                act_dim: i.u32(),
                done: i.u8(),
                success: i.u8(),
                reward: i.f64(),
                ..TransitionMsg::default()
            });
            let (n, a) = (m.obs_dim as usize, m.act_dim as usize);
            at_most("obs_dim", n, MAX_OBS)?;
            at_most("act_dim", a, MAX_ACT)?;
            exact(
                "transition",
                bytes.len(),
                TRANSITION_FIXED + 8 * (2 * n + a),
            )?;
            i.f64s(&mut m.obs[..n]);
            i.f64s(&mut m.action[..a]);
            i.f64s(&mut m.next_obs[..n]);
            Frame::Transition(m)
        }
        3 => {
            exact("episode", bytes.len(), EPISODE_LEN)?;
            Frame::Episode(EpisodeMsg {
                seq: i.u64(),
                actor: i.u32(),
                episode: i.u64(),
                policy_version: i.u64(),
                ret: i.f64(),
                length: i.u32(),
                first_success: i.i32(),
                success: i.u8(),
            })
        }
        4 => {
            if body < 4 {
                exact("heartbeat", bytes.len(), 4)?;
            }
            let n = i.u32() as usize;
            at_most("actors", n, MAX_ACTORS)?;
            exact("heartbeat", bytes.len(), 4 + 4 * n)?;
            Frame::Heartbeat((0..n).map(|_| i.u32()).collect())
        }
        other => return Err(FrameError::Kind(other)),
    };
    Ok((source, frame))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn transition_msg() -> TransitionMsg {
        let mut m = TransitionMsg {
            seq: 41,
            actor: 3,
            episode: 7,
            policy_version: 12,
            time: 1.25,
            step: 9,
            obs_dim: 6,
            act_dim: 3,
            done: 1,
            success: 0,
            reward: -0.5,
            ..TransitionMsg::default()
        };
        for k in 0..6 {
            m.obs[k] = k as f64 * 0.1 - 0.2;
            m.next_obs[k] = -(k as f64) * 1e-9;
        }
        m.action[..3].copy_from_slice(&[1.0, -1.0, f64::MIN_POSITIVE]);
        m
    }

    #[test]
    fn every_kind_decodes_to_what_was_encoded() {
        let t = transition_msg();
        assert_eq!(
            decode(&transition(5, &t)).unwrap(),
            (5, Frame::Transition(Box::new(t)))
        );
        let mut s = StateMsg {
            seq: 2,
            actor: 1,
            tick: 1000,
            time: 1.0,
            gripper_width: 0.08,
            ..StateMsg::default()
        };
        s.q[6] = 0.785;
        s.ee_orientation = [1.0, 0.0, 0.0, 0.0];
        assert_eq!(
            decode(&state(6, &s)).unwrap(),
            (6, Frame::State(Box::new(s)))
        );
        let e = EpisodeMsg {
            seq: 3,
            actor: 2,
            episode: 4,
            policy_version: 5,
            ret: -17.5,
            length: 40,
            first_success: -1,
            success: 1,
        };
        assert_eq!(decode(&episode(7, &e)).unwrap(), (7, Frame::Episode(e)));
        assert_eq!(
            decode(&heartbeat(u64::MAX, &[0, 3])).unwrap(),
            (u64::MAX, Frame::Heartbeat(vec![0, 3]))
        );
    }

    #[test]
    fn a_transition_carries_only_its_used_entries() {
        // 6 + 6 observations and 3 actions: 15 numbers, not 72.
        assert_eq!(
            transition(0, &transition_msg()).len(),
            HEADER + TRANSITION_FIXED + 15 * 8
        );
    }

    #[test]
    fn damaged_frames_are_refused_naming_what_is_wrong() {
        let good = transition(1, &transition_msg());
        assert_eq!(decode(&good[..10]), Err(FrameError::Short(10)));
        let mut bad = good.clone();
        bad[0] = b'X';
        assert!(matches!(decode(&bad), Err(FrameError::Magic(_))));
        let mut bad = good.clone();
        bad[4] = 2;
        assert_eq!(decode(&bad), Err(FrameError::Version(2)));
        let mut bad = good.clone();
        bad[5] = 9;
        assert_eq!(decode(&bad), Err(FrameError::Kind(9)));
        // One byte short, one too many.
        for len in [good.len() - 1, good.len() + 1] {
            let mut bad = good.clone();
            bad.resize(len, 0);
            assert!(
                matches!(
                    decode(&bad),
                    Err(FrameError::Length {
                        kind: "transition",
                        ..
                    })
                ),
                "{len}"
            );
        }
        // obs_dim beyond the stream's arrays.
        let mut bad = good.clone();
        let at = HEADER + 8 + 4 + 8 + 8 + 8 + 4;
        bad[at..at + 4].copy_from_slice(&1000u32.to_le_bytes());
        assert_eq!(
            decode(&bad),
            Err(FrameError::Size {
                field: "obs_dim",
                value: 1000,
                max: MAX_OBS
            })
        );
        let mut bad = heartbeat(1, &[0]);
        bad[HEADER..HEADER + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(matches!(
            decode(&bad),
            Err(FrameError::Size {
                field: "actors",
                ..
            })
        ));
    }
}
