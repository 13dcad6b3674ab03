//! The loop's end of the log: the records it hands over, the sender that never blocks, the
//! `[log]` section and the log's error.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use advice_drivers::RobotState;
use crossbeam_channel::{Sender, TrySendError};
use serde::{Deserialize, Serialize};

use crate::ipc::{EpisodeMsg, TransitionMsg};
use crate::tasks::EvalResult;

/// The `[log]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LogConfig {
    /// Write a log at all.
    pub enabled: bool,
    /// Records the channel holds before it drops.
    pub channel_capacity: usize,
    /// Longest time (s) between chunk flushes.
    pub flush_seconds: f64,
    /// Start a new file after this many bytes.
    pub rotate_bytes: u64,
    /// Log the robot state every this many ticks.
    pub state_every: u64,
    /// Log the arm's frames (`/tf`) every this many ticks.
    pub tf_every: u64,
    /// Log the loop's timing (`/control/timing`: the run so far and the window since the last
    /// record) every this many ticks.
    pub timing_every: u64,
    /// When the log cannot be written (a full disk, a folder gone read-only): "stop" ramps the
    /// arm to rest and ends the run (its data would be lost), "continue" runs on without a log.
    pub on_error: OnLogError,
    /// `host:port` of a Foxglove WebSocket server streaming the log's channels while the run
    /// goes on (a live view); empty: none. Loopback unless a person sets another address.
    pub live: String,
    /// The rate (Hz) the live view sends the robot state and `/tf` at (other topics go whole).
    pub live_hz: f64,
}

/// What the run does when its log cannot be written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnLogError {
    /// Ramp the arm to rest and end the run.
    Stop,
    /// Go on without a log.
    Continue,
}

/// A record for the log.
// Records are passed by value: boxing the large transition variant would allocate on the
// control path.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum LogRecord {
    /// A state sample.
    State {
        /// Control tick.
        tick: u64,
        /// The state.
        state: RobotState,
    },
    /// A policy-step command.
    Command {
        /// Driver time.
        time: f64,
        /// What the policy asked.
        desired: [f64; 6],
        /// What the safety filter passed.
        filtered: [f64; 6],
    },
    /// A transition.
    Transition {
        /// Driver time.
        time: f64,
        /// The message as published.
        msg: TransitionMsg,
    },
    /// An episode.
    Episode {
        /// Driver time at its end.
        time: f64,
        /// Driver time at its start.
        start: f64,
        /// An evaluation episode (logged only, never published to the learner).
        eval: bool,
        /// The record as published (an evaluation's: `episode` is its index in the
        /// evaluation, `seq` counts evaluation episodes).
        msg: EpisodeMsg,
        /// The states of the loop's two noise streams at the episode's end (training, then
        /// evaluation): a resumed run continues them from here.
        noise: [[u64; 4]; 2],
    },
    /// Where the scene's free object is (pick and place), every policy step.
    Object {
        /// Driver time.
        time: f64,
        /// Its centre in the base frame (m).
        position: [f64; 3],
    },
    /// New weights accepted or refused.
    Policy {
        /// Driver time.
        time: f64,
        /// Version in the blob (0 if unreadable).
        version: u64,
        /// Whether it was swapped in.
        accepted: bool,
        /// Why it was refused.
        reason: String,
    },
    /// An evaluation's result.
    Eval {
        /// Driver time.
        time: f64,
        /// The result.
        result: EvalResult,
    },
    /// Loop timing summary.
    Timing {
        /// Driver time.
        time: f64,
        /// Timing figures of the run so far (seconds and counts).
        figures: [f64; 9],
        /// The same since the previous timing record.
        window: crate::rt::WindowFigures,
    },
}

/// The loop's end of the log channel.
#[derive(Clone)]
pub struct LogSender {
    pub(crate) tx: Option<Sender<LogRecord>>,
    pub(crate) dropped: Arc<AtomicU64>,
    /// Set by the writer when it could not write and stopped.
    pub(crate) failed: Arc<std::sync::atomic::AtomicBool>,
}

impl LogSender {
    /// A sender that logs nothing.
    pub fn disabled() -> Self {
        Self {
            tx: None,
            dropped: Arc::new(AtomicU64::new(0)),
            failed: Arc::default(),
        }
    }

    /// Whether the writer has stopped because the log could not be written (an atomic load:
    /// the loop asks every tick).
    pub fn failed(&self) -> bool {
        self.failed.load(Ordering::Relaxed)
    }

    /// Hands `record` to the writer; never blocks, counts a drop when the channel is full.
    pub fn send(&self, record: LogRecord) {
        if let Some(tx) = &self.tx
            && let Err(TrySendError::Full(_)) = tx.try_send(record)
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Records dropped because the channel was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

/// Why the log could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// File system.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
    },
}
