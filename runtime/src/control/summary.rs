//! What a control run came to, and why it could not run.

use std::path::PathBuf;

use serde::Serialize;

use crate::ipc::{MAX_ACT, MAX_OBS};
use crate::tasks::EvalResult;

/// Why the control process could not run.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// Setting up the arm.
    #[error("building the simulated arm")]
    Sim(#[from] advice_drivers::SimError),
    /// Shared memory.
    #[error(transparent)]
    Ipc(#[from] crate::ipc::IpcError),
    /// The log.
    #[error(transparent)]
    Log(#[from] crate::log::LogError),
    /// A new run's log folder already holds a log (it is neither overwritten nor mixed in).
    #[error(
        "control.log_dir = {dir}: it already holds a log ({files}); a new run writes to a \
         folder of its own (set control.log_dir to another one), or goes on with that run \
         (--resume)"
    )]
    LogExists {
        /// The folder.
        dir: String,
        /// The log files found in it.
        files: String,
    },
    /// A driver error before the loop ran.
    #[error("driver")]
    Driver(#[from] advice_drivers::DriverError),
    /// The task does not fit the transition message.
    #[error(
        "task observation/action ({0}/{1}) exceeds the transition message ({MAX_OBS}/{MAX_ACT})"
    )]
    TooBig(usize, usize),
    /// `control.actor` cannot act on this task.
    #[error("control.actor = {path}: {reason}")]
    Actor {
        /// The file.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// What a control run came to (printed at the end, as text and as one JSON line).
#[derive(Debug, Clone, Default, Serialize)]
pub struct ControlSummary {
    /// This process's `control.actor_id`.
    pub actor_id: u32,
    /// Episodes completed.
    pub episodes: u64,
    /// Episodes successful at the end.
    pub successes: u64,
    /// Control ticks run.
    pub ticks: u64,
    /// Ticks that ended after the next deadline.
    pub missed_deadlines: u64,
    /// Longest run of consecutive misses.
    pub worst_consecutive_missed: u32,
    /// Tick-start jitter quantiles (us): p50, p99, p99.9, max.
    pub jitter_us: [f64; 4],
    /// Compute time per tick (us): p50, p99, max.
    pub compute_us: [f64; 3],
    /// Interval between tick starts (us): p50, p99, max.
    pub interval_us: [f64; 3],
    /// Transitions published.
    pub transitions_published: u64,
    /// Log records dropped (channel full).
    pub log_dropped: u64,
    /// iceoryx2 sends that failed.
    pub ipc_send_errors: u64,
    /// Policy version acting at the end (0: the initial policy).
    pub policy_version: u64,
    /// Weight blobs swapped in.
    pub policies_accepted: u64,
    /// Commands the safety filter found non-finite.
    pub safety_rejected: u64,
    /// Mean over the ticks in motion of the fraction of commands the robot received
    /// (FCI's `control_command_success_rate`; the sim arm: 1).
    pub command_success_rate: f64,
    /// Why the loop ended.
    pub stop_reason: String,
    /// Log files written.
    pub log_files: Vec<PathBuf>,
    /// Why and where the log stopped before the run ended ("" if it did not): the file, the
    /// log time of the first record lost, the error.
    pub log_error: String,
    /// Records lost after the log stopped.
    pub log_lost: u64,
    /// Driver time at the end (s).
    pub driver_time: f64,
    /// Evaluations run.
    pub evaluations: Vec<EvalResult>,
}
