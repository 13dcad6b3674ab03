//! The run log: an MCAP writer thread fed by a bounded lock-free channel, and a reader that
//! recovers what a killed writer left.
//!
//! The control loop hands [`LogRecord`]s to [`LogSender::send`], which never blocks: when the
//! channel is full the record is dropped and counted. The writer thread encodes each record as
//! JSON with a JSON Schema (Foxglove and the Python `mcap` reader decode both), closes a chunk
//! at least every `flush_seconds` (a killed process loses at most that much), and starts a new
//! file when one passes `rotate_bytes`. Topics:
//!
//! | topic | schema | content |
//! |---|---|---|
//! | `/robot/state` | `advice.RobotState` | joint and TCP state, every `state_every` ticks |
//! | `/robot_description` | `std_msgs/String` | the robot's URDF (also an attachment), once per file |
//! | `/scene` | `foxglove.SceneUpdate` | the task's objects (table, fixture, peg, goal), once per file |
//! | `/tf` | `foxglove.FrameTransforms` | link frames of the arm (Foxglove draws it in 3-D) |
//! | `/control/command` | `advice.Command` | desired and filtered twist, every policy step |
//! | `/control/transition` | `advice.Transition` | every transition published |
//! | `/control/episode` | `advice.EpisodeRecord` | one per training episode |
//! | `/control/eval_episode` | `advice.EpisodeRecord` | one per evaluation episode |
//! | `/control/policy` | `advice.PolicyEvent` | weights accepted or refused |
//! | `/control/timing` | `advice.LoopTiming` | loop jitter, compute, misses, drops; once a second |
//! | `/control/eval` | `advice.Evaluation` | one per evaluation: success rate and returns |
//!
//! A resumed run (`advice train --resume`) adds one file per resumption beside the first
//! (`control.r1.mcap`, ...); [`read_resume`] reads where the run stands from all of them.

mod channel;
mod live;
mod reader;
mod resume;
mod writer;

pub use channel::{LogConfig, LogError, LogRecord, LogSender, OnLogError};
pub use live::parse_live_address;
pub use reader::{
    EpisodeRow, LogInfo, check_log, episode_row, episodes, is_episode_topic, log_files,
    log_segments, merge_info, print_episodes, print_info, read_log, read_log_with, resumed_base,
};
pub use resume::{LoggedEpisode, LoggedEval, ResumePoint, read_resume};
pub use writer::{
    FileHeader, LogFailure, LogWriter, Written, frame_transforms, rotated_path, scene_update,
    timestamp,
};
