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
//! | `/tf` | `foxglove.FrameTransforms` | link frames of the arm (Foxglove draws it in 3-D) |
//! | `/control/command` | `advice.Command` | desired and filtered twist, every policy step |
//! | `/control/transition` | `advice.Transition` | every transition published |
//! | `/control/episode` | `advice.EpisodeRecord` | one per episode |
//! | `/control/policy` | `advice.PolicyEvent` | weights accepted or refused |
//! | `/control/timing` | `advice.LoopTiming` | loop jitter, compute, misses, drops; once a second |
//! | `/control/eval` | `advice.Evaluation` | one per evaluation: success rate and returns |

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use advice_drivers::RobotState;
use advice_urdf::Chain;
use crossbeam_channel::{Receiver, Sender, TrySendError};
use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::ipc::{EpisodeMsg, TransitionMsg};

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
        /// Driver time.
        time: f64,
        /// The record as published.
        msg: EpisodeMsg,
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
        result: crate::control::EvalResult,
    },
    /// Loop timing summary.
    Timing {
        /// Driver time.
        time: f64,
        /// Timing figures (seconds and counts).
        figures: [f64; 9],
    },
}

/// The loop's end of the log channel.
#[derive(Clone)]
pub struct LogSender {
    tx: Option<Sender<LogRecord>>,
    dropped: Arc<AtomicU64>,
}

impl LogSender {
    /// A sender that logs nothing.
    pub fn disabled() -> Self {
        Self {
            tx: None,
            dropped: Arc::new(AtomicU64::new(0)),
        }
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

/// Schemas by topic: (topic, schema name, JSON Schema).
const TOPICS: [(&str, &str, &str); 8] = [
    (
        "/robot/state",
        "advice.RobotState",
        r#"{"type":"object","required":["tick","time","q","dq","tau","q_d","ee_position","ee_orientation","ee_velocity","gripper_width"],"properties":{"tick":{"type":"integer"},"time":{"type":"number"},"q":{"type":"array","items":{"type":"number"},"minItems":7,"maxItems":7},"dq":{"type":"array","items":{"type":"number"}},"tau":{"type":"array","items":{"type":"number"}},"q_d":{"type":"array","items":{"type":"number"}},"ee_position":{"type":"array","items":{"type":"number"},"minItems":3,"maxItems":3},"ee_orientation":{"type":"array","items":{"type":"number"},"minItems":4,"maxItems":4},"ee_velocity":{"type":"array","items":{"type":"number"}},"gripper_width":{"type":"number"}}}"#,
    ),
    (
        "/tf",
        "foxglove.FrameTransforms",
        r#"{"title":"foxglove.FrameTransforms","type":"object","required":["transforms"],"properties":{"transforms":{"type":"array","items":{"type":"object","required":["timestamp","parent_frame_id","child_frame_id","translation","rotation"],"properties":{"timestamp":{"type":"object","required":["sec","nsec"],"properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0}}},"parent_frame_id":{"type":"string"},"child_frame_id":{"type":"string"},"translation":{"type":"object","required":["x","y","z"],"properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"rotation":{"type":"object","required":["x","y","z","w"],"properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}}}}"#,
    ),
    (
        "/control/command",
        "advice.Command",
        r#"{"type":"object","required":["time","desired","filtered"],"properties":{"time":{"type":"number"},"desired":{"type":"array","items":{"type":["number","null"]}},"filtered":{"type":"array","items":{"type":"number"}}}}"#,
    ),
    (
        "/control/transition",
        "advice.Transition",
        r#"{"type":"object","required":["seq","episode","step","policy_version","obs","action","reward","next_obs","done","success"],"properties":{"seq":{"type":"integer"},"episode":{"type":"integer"},"step":{"type":"integer"},"policy_version":{"type":"integer"},"obs":{"type":"array","items":{"type":"number"}},"action":{"type":"array","items":{"type":"number"}},"reward":{"type":"number"},"next_obs":{"type":"array","items":{"type":"number"}},"done":{"type":"boolean"},"success":{"type":"boolean"}}}"#,
    ),
    (
        "/control/episode",
        "advice.EpisodeRecord",
        r#"{"type":"object","required":["seq","episode","return","success","length","policy_version"],"properties":{"seq":{"type":"integer"},"episode":{"type":"integer"},"return":{"type":"number"},"success":{"type":"boolean"},"length":{"type":"integer"},"first_success":{"type":["integer","null"]},"policy_version":{"type":"integer"}}}"#,
    ),
    (
        "/control/policy",
        "advice.PolicyEvent",
        r#"{"type":"object","required":["version","accepted","reason"],"properties":{"version":{"type":"integer"},"accepted":{"type":"boolean"},"reason":{"type":"string"}}}"#,
    ),
    (
        "/control/timing",
        "advice.LoopTiming",
        r#"{"type":"object","required":["ticks","missed","jitter_p50_us","jitter_p99_us","jitter_max_us","compute_p50_us","compute_p99_us","worst_consecutive_missed","log_dropped"],"properties":{"ticks":{"type":"integer"},"missed":{"type":"integer"},"jitter_p50_us":{"type":"number"},"jitter_p99_us":{"type":"number"},"jitter_max_us":{"type":"number"},"compute_p50_us":{"type":"number"},"compute_p99_us":{"type":"number"},"worst_consecutive_missed":{"type":"integer"},"log_dropped":{"type":"integer"}}}"#,
    ),
    (
        "/control/eval",
        "advice.Evaluation",
        r#"{"type":"object","required":["train_episodes","env_steps","policy_version","episodes","success_rate","return_mean","return_std","returns"],"properties":{"train_episodes":{"type":"integer"},"env_steps":{"type":"integer"},"policy_version":{"type":"integer"},"episodes":{"type":"integer"},"success_rate":{"type":"number"},"return_mean":{"type":"number"},"return_std":{"type":"number"},"returns":{"type":"array","items":{"type":"number"}}}}"#,
    ),
];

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

struct FileWriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
}

impl FileWriter {
    fn create(path: &Path, meta: &BTreeMap<String, String>) -> Result<Self, LogError> {
        let io = |e: &dyn std::fmt::Display| LogError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let file = File::create(path).map_err(|e| io(&e))?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(4 << 20))
            .library("advice")
            .create(BufWriter::new(file))
            .map_err(|e| io(&e))?;
        let mut channels = BTreeMap::new();
        for (topic, name, schema) in TOPICS {
            let id = writer
                .add_schema(name, "jsonschema", schema.as_bytes())
                .map_err(|e| io(&e))?;
            channels.insert(
                topic,
                writer
                    .add_channel(id, topic, "json", &BTreeMap::new())
                    .map_err(|e| io(&e))?,
            );
        }
        writer
            .write_metadata(&mcap::records::Metadata {
                name: "advice.run".into(),
                metadata: meta.clone(),
            })
            .map_err(|e| io(&e))?;
        writer.flush().map_err(|e| io(&e))?;
        Ok(Self {
            writer,
            path: path.to_path_buf(),
            channels,
            sequence: 0,
        })
    }

    fn write(&mut self, topic: &str, time: f64, data: &[u8]) -> Result<(), LogError> {
        self.sequence += 1;
        let t = (time.max(0.0) * 1e9) as u64;
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[topic],
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| LogError::Io {
                path: self.path.clone(),
                message: e.to_string(),
            })
    }
}

/// The writer thread's handle.
pub struct LogWriter {
    thread: Option<std::thread::JoinHandle<Result<Vec<PathBuf>, LogError>>>,
}

/// The `index`-th file of a log whose first file is `base` (`run.mcap`, `run.1.mcap`, ...).
pub fn rotated_path(base: &Path, index: u32) -> PathBuf {
    if index == 0 {
        return base.to_path_buf();
    }
    let stem = base.file_stem().unwrap_or_default().to_string_lossy();
    base.with_file_name(format!("{stem}.{index}.mcap"))
}

impl LogWriter {
    /// Starts the writer thread on `base` (created now, so a bad path fails here).
    pub fn start(
        base: &Path,
        config: &LogConfig,
        meta: BTreeMap<String, String>,
        chain: Chain,
    ) -> Result<(LogSender, Self), LogError> {
        let first = FileWriter::create(base, &meta)?;
        let (tx, rx) = crossbeam_channel::bounded(config.channel_capacity);
        let config = config.clone();
        let base = base.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("advice-log".into())
            .spawn(move || writer_thread(first, rx, &base, &config, &meta, &chain))
            .map_err(|e| LogError::Io {
                path: PathBuf::from("<thread>"),
                message: e.to_string(),
            })?;
        Ok((
            LogSender {
                tx: Some(tx),
                dropped: Arc::new(AtomicU64::new(0)),
            },
            Self {
                thread: Some(thread),
            },
        ))
    }

    /// Waits for the writer to drain the channel and close its file (all senders must be
    /// dropped first). Returns the files written.
    pub fn finish(mut self) -> Result<Vec<PathBuf>, LogError> {
        self.thread
            .take()
            .expect("joined once")
            .join()
            .unwrap_or_else(|_| {
                Err(LogError::Io {
                    path: PathBuf::from("<thread>"),
                    message: "log writer panicked".into(),
                })
            })
    }
}

fn encode(record: &LogRecord) -> (&'static str, f64, serde_json::Value) {
    match record {
        LogRecord::State { tick, state: s } => (
            "/robot/state",
            s.time,
            json!({"tick": tick, "time": s.time, "q": s.q, "dq": s.dq, "tau": s.tau, "q_d": s.q_d, "ee_position": s.ee_position, "ee_orientation": s.ee_orientation, "ee_velocity": s.ee_velocity, "gripper_width": s.gripper_width}),
        ),
        LogRecord::Command {
            time,
            desired,
            filtered,
        } => (
            "/control/command",
            *time,
            json!({"time": time, "desired": desired.map(|x| if x.is_finite() { Some(x) } else { None }), "filtered": filtered}),
        ),
        LogRecord::Transition { time, msg: m } => (
            "/control/transition",
            *time,
            json!({"seq": m.seq, "episode": m.episode, "step": m.step, "policy_version": m.policy_version, "obs": m.obs(), "action": m.action(), "reward": m.reward, "next_obs": m.next_obs(), "done": m.done == 1, "success": m.success == 1}),
        ),
        LogRecord::Episode { time, msg: m } => (
            "/control/episode",
            *time,
            json!({"seq": m.seq, "episode": m.episode, "return": m.ret, "success": m.success == 1, "length": m.length, "first_success": (m.first_success >= 0).then_some(m.first_success), "policy_version": m.policy_version}),
        ),
        LogRecord::Policy {
            time,
            version,
            accepted,
            reason,
        } => (
            "/control/policy",
            *time,
            json!({"version": version, "accepted": accepted, "reason": reason}),
        ),
        LogRecord::Eval { time, result } => (
            "/control/eval",
            *time,
            serde_json::to_value(result).unwrap_or_default(),
        ),
        LogRecord::Timing { time, figures: f } => (
            "/control/timing",
            *time,
            json!({"ticks": f[0] as u64, "missed": f[1] as u64, "jitter_p50_us": f[2], "jitter_p99_us": f[3], "jitter_max_us": f[4], "compute_p50_us": f[5], "compute_p99_us": f[6], "worst_consecutive_missed": f[7] as u64, "log_dropped": f[8] as u64}),
        ),
    }
}

/// The arm's link frames at joint positions `q`, as a `foxglove.FrameTransforms` message.
pub fn frame_transforms(chain: &Chain, time: f64, q: &[f64]) -> serde_json::Value {
    let stamp = json!({"sec": time.max(0.0).floor() as u64, "nsec": ((time.max(0.0).fract()) * 1e9) as u64});
    let mut parent = chain.base.clone();
    let mut previous = nalgebra::Isometry3::identity();
    let frames = chain.joint_frames(q);
    let mut transforms = Vec::new();
    let tip = chain.forward_kinematics(q);
    for (i, frame) in frames.iter().chain(std::iter::once(&tip)).enumerate() {
        let child = if i < chain.joints.len() {
            format!("panda_link{}", i + 1)
        } else {
            chain.tip.clone()
        };
        let rel = previous.inverse() * frame;
        let (t, r) = (rel.translation.vector, rel.rotation);
        transforms.push(json!({"timestamp": stamp, "parent_frame_id": parent, "child_frame_id": child, "translation": {"x": t.x, "y": t.y, "z": t.z}, "rotation": {"x": r.i, "y": r.j, "z": r.k, "w": r.w}}));
        parent = child;
        previous = *frame;
    }
    json!({ "transforms": transforms })
}

fn writer_thread(
    mut file: FileWriter,
    rx: Receiver<LogRecord>,
    base: &Path,
    config: &LogConfig,
    meta: &BTreeMap<String, String>,
    chain: &Chain,
) -> Result<Vec<PathBuf>, LogError> {
    let mut written = vec![file.path.clone()];
    let flush_every = Duration::from_secs_f64(config.flush_seconds);
    let mut last_flush = Instant::now();
    let mut buf = Vec::with_capacity(4096);
    let io = |path: &Path, e: &dyn std::fmt::Display| LogError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    loop {
        let record = match rx.recv_timeout(flush_every.saturating_sub(last_flush.elapsed())) {
            Ok(r) => Some(r),
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => None,
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
        };
        if let Some(record) = record {
            if let LogRecord::State { tick, state } = &record {
                if tick % config.tf_every == 0 {
                    buf.clear();
                    serde_json::to_writer(&mut buf, &frame_transforms(chain, state.time, &state.q))
                        .expect("json");
                    file.write("/tf", state.time, &buf)?;
                }
                if tick % config.state_every != 0 {
                    continue;
                }
            }
            let (topic, time, value) = encode(&record);
            buf.clear();
            serde_json::to_writer(&mut buf, &value).expect("json");
            file.write(topic, time, &buf)?;
        }
        if last_flush.elapsed() >= flush_every {
            file.writer.flush().map_err(|e| io(&file.path, &e))?;
            last_flush = Instant::now();
            let size = std::fs::metadata(&file.path).map(|m| m.len()).unwrap_or(0);
            if size >= config.rotate_bytes {
                file.writer.finish().map_err(|e| io(&file.path, &e))?;
                let next = rotated_path(base, written.len() as u32);
                file = FileWriter::create(&next, meta)?;
                written.push(next);
            }
        }
    }
    file.writer.finish().map_err(|e| io(&file.path, &e))?;
    Ok(written)
}

/// What a log file holds, recovered or not.
#[derive(Debug, Clone, Default)]
pub struct LogInfo {
    /// Messages by topic.
    pub counts: BTreeMap<String, u64>,
    /// First and last log time (s).
    pub span: Option<(f64, f64)>,
    /// Whether the file ended cleanly (summary and end magic present).
    pub complete: bool,
    /// Episodes: (return, success, length).
    pub episodes: Vec<(f64, bool, u64)>,
    /// The `advice.run` metadata.
    pub meta: BTreeMap<String, String>,
    /// Why reading stopped early, for a recovered file.
    pub stopped_at: Option<String>,
    /// Messages decoded, per topic, in order of log time: the JSON values (only if asked).
    pub messages: Vec<(String, f64, serde_json::Value)>,
}

/// Reads every complete chunk of `path`; a file whose writer was killed gives what was
/// flushed before it died.
pub fn read_log(path: &Path, keep_messages: bool) -> Result<LogInfo, LogError> {
    let bytes = std::fs::read(path).map_err(|e| LogError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    if bytes.len() < 8 || &bytes[..8] != mcap::MAGIC {
        return Err(LogError::Io {
            path: path.to_path_buf(),
            message: "not an MCAP file (no MCAP magic at its start)".into(),
        });
    }
    let mut info = LogInfo {
        complete: matches!(mcap::Summary::read(&bytes), Ok(Some(_))),
        ..Default::default()
    };
    let stream = mcap::MessageStream::new_with_options(
        &bytes,
        enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic),
    )
    .map_err(|e| LogError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    for message in stream {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                info.stopped_at = Some(e.to_string());
                break;
            }
        };
        let t = message.log_time as f64 * 1e-9;
        info.span = Some(info.span.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
        let topic = message.channel.topic.clone();
        *info.counts.entry(topic.clone()).or_default() += 1;
        if topic == "/control/episode"
            && let Ok(v) = serde_json::from_slice::<serde_json::Value>(&message.data)
        {
            info.episodes.push((
                v["return"].as_f64().unwrap_or(f64::NAN),
                v["success"].as_bool().unwrap_or(false),
                v["length"].as_u64().unwrap_or(0),
            ));
        }
        if keep_messages {
            let value = serde_json::from_slice(&message.data).unwrap_or(serde_json::Value::Null);
            info.messages.push((topic, t, value));
        }
    }
    if let Ok(end) = mcap::read::LinearReader::new_with_options(
        &bytes,
        enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic),
    ) {
        for record in end.map_while(Result::ok) {
            if let mcap::records::Record::Metadata(m) = record
                && m.name == "advice.run"
            {
                info.meta = m.metadata;
            }
        }
    }
    Ok(info)
}

/// Prints `info` for a person.
pub fn print_info(path: &Path, info: &LogInfo) {
    println!(
        "{}: {}",
        path.display(),
        if info.complete {
            "complete"
        } else {
            "recovered (the writer did not finish; every complete chunk read)"
        }
    );
    if let Some(reason) = &info.stopped_at {
        println!("  reading stopped at: {reason}");
    }
    if let Some((a, b)) = info.span {
        println!("  time span: {a:.3} s .. {b:.3} s ({:.3} s)", b - a);
    }
    if let Some(task) = info.meta.get("task") {
        println!(
            "  task: {task}, run: {}",
            info.meta.get("run").map_or("?", |s| s.as_str())
        );
    }
    println!("  channels:");
    for (topic, n) in &info.counts {
        println!("    {topic:<22} {n:>9} messages");
    }
    let n = info.episodes.len();
    if n > 0 {
        let successes = info.episodes.iter().filter(|e| e.1).count();
        let mean = info.episodes.iter().map(|e| e.0).sum::<f64>() / n as f64;
        println!(
            "  episodes: {n}, success rate {:.1}%, mean return {mean:.2}",
            100.0 * successes as f64 / n as f64
        );
    } else {
        println!("  episodes: 0");
    }
}
