//! The writer thread: encodes [`LogRecord`]s as JSON with JSON Schema, chunks, flushes and
//! rotates files.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::{Duration, Instant};

use advice_urdf::Chain;
use crossbeam_channel::Receiver;
use serde_json::json;

use super::channel::{LogConfig, LogError, LogRecord, LogSender};

/// Schemas by topic: (topic, schema name, JSON Schema).
const TOPICS: [(&str, &str, &str); 11] = [
    (
        "/robot_description",
        "std_msgs/String",
        r#"{"type":"object","required":["data"],"properties":{"data":{"type":"string"}}}"#,
    ),
    (
        "/scene",
        "foxglove.SceneUpdate",
        r#"{"title":"foxglove.SceneUpdate","type":"object","required":["deletions","entities"],"properties":{"deletions":{"type":"array"},"entities":{"type":"array","items":{"type":"object","required":["timestamp","frame_id","id","lifetime","frame_locked","cubes"],"properties":{"timestamp":{"type":"object","required":["sec","nsec"],"properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0}}},"frame_id":{"type":"string"},"id":{"type":"string"},"lifetime":{"type":"object"},"frame_locked":{"type":"boolean"},"metadata":{"type":"array"},"arrows":{"type":"array"},"cubes":{"type":"array","items":{"type":"object","required":["pose","size","color"],"properties":{"pose":{"type":"object"},"size":{"type":"object"},"color":{"type":"object"}}}},"spheres":{"type":"array"},"cylinders":{"type":"array"},"lines":{"type":"array"},"triangles":{"type":"array"},"texts":{"type":"array"},"models":{"type":"array"}}}}}}"#,
    ),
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
        r#"{"type":"object","required":["seq","episode","return","success","length","policy_version"],"properties":{"seq":{"type":"integer"},"episode":{"type":"integer"},"return":{"type":"number"},"success":{"type":"boolean"},"length":{"type":"integer"},"first_success":{"type":["integer","null"]},"policy_version":{"type":"integer"},"start":{"type":"number"},"noise":{"type":"array","items":{"type":"array","items":{"type":"integer","minimum":0},"minItems":4,"maxItems":4},"minItems":2,"maxItems":2}}}"#,
    ),
    (
        "/control/eval_episode",
        "advice.EpisodeRecord",
        r#"{"type":"object","required":["seq","episode","return","success","length","policy_version"],"properties":{"seq":{"type":"integer"},"episode":{"type":"integer"},"return":{"type":"number"},"success":{"type":"boolean"},"length":{"type":"integer"},"first_success":{"type":["integer","null"]},"policy_version":{"type":"integer"},"start":{"type":"number"},"noise":{"type":"array","items":{"type":"array","items":{"type":"integer","minimum":0},"minItems":4,"maxItems":4},"minItems":2,"maxItems":2}}}"#,
    ),
    (
        "/control/policy",
        "advice.PolicyEvent",
        r#"{"type":"object","required":["version","accepted","reason"],"properties":{"version":{"type":"integer"},"accepted":{"type":"boolean"},"reason":{"type":"string"}}}"#,
    ),
    (
        "/control/timing",
        "advice.LoopTiming",
        r#"{"type":"object","required":["ticks","missed","jitter_p50_us","jitter_p99_us","jitter_max_us","compute_p50_us","compute_p99_us","worst_consecutive_missed","log_dropped","window"],"properties":{"ticks":{"type":"integer"},"missed":{"type":"integer"},"jitter_p50_us":{"type":"number"},"jitter_p99_us":{"type":"number"},"jitter_max_us":{"type":"number"},"compute_p50_us":{"type":"number"},"compute_p99_us":{"type":"number"},"worst_consecutive_missed":{"type":"integer"},"log_dropped":{"type":"integer"},"window":{"type":"object","required":["ticks","missed","jitter_p99_us","jitter_p999_us","jitter_max_us","compute_p99_us"],"properties":{"ticks":{"type":"integer"},"missed":{"type":"integer"},"jitter_p99_us":{"type":"number"},"jitter_p999_us":{"type":"number"},"jitter_max_us":{"type":"number"},"compute_p99_us":{"type":"number"}}}}}"#,
    ),
    (
        "/control/eval",
        "advice.Evaluation",
        r#"{"type":"object","required":["train_episodes","env_steps","policy_version","episodes","success_rate","return_mean","return_std","returns"],"properties":{"train_episodes":{"type":"integer"},"env_steps":{"type":"integer"},"policy_version":{"type":"integer"},"episodes":{"type":"integer"},"success_rate":{"type":"number"},"return_mean":{"type":"number"},"return_std":{"type":"number"},"returns":{"type":"array","items":{"type":"number"}}}}"#,
    ),
];

struct FileWriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
}

/// What every file of a log starts with: the run's metadata, the robot's URDF (an attachment
/// and a `/robot_description` message, so Foxglove's 3-D panel draws the arm from the file
/// alone) and the task's objects (`/scene`, a `foxglove.SceneUpdate`).
#[derive(Debug, Clone, Default)]
pub struct FileHeader {
    /// The `advice.run` metadata.
    pub meta: BTreeMap<String, String>,
    /// The robot's URDF text.
    pub urdf: String,
    /// The scene's `foxglove.SceneUpdate` ([`scene_update`]).
    pub scene: serde_json::Value,
}

impl FileWriter {
    fn create(path: &Path, header: &FileHeader, time: f64) -> Result<Self, LogError> {
        let meta = &header.meta;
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
        let t = (time.max(0.0) * 1e9) as u64;
        if !header.urdf.is_empty() {
            writer
                .attach(&mcap::Attachment {
                    log_time: t,
                    create_time: t,
                    name: "robot_description.urdf".into(),
                    media_type: "application/xml".into(),
                    data: std::borrow::Cow::Borrowed(header.urdf.as_bytes()),
                })
                .map_err(|e| io(&e))?;
        }
        let mut file = Self {
            writer,
            path: path.to_path_buf(),
            channels,
            sequence: 0,
        };
        if !header.urdf.is_empty() {
            let text = serde_json::to_vec(&json!({ "data": header.urdf })).expect("json");
            file.write("/robot_description", time, &text)?;
        }
        if !header.scene.is_null() {
            let mut scene = header.scene.clone();
            stamp(&mut scene, time);
            file.write("/scene", time, &serde_json::to_vec(&scene).expect("json"))?;
        }
        file.writer.flush().map_err(|e| io(&e))?;
        Ok(file)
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
                message: with_causes(&e),
            })
    }
}

/// An error and its causes, as one line ("I/O error ...: No space left on device (os error 28)").
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        let more = c.to_string();
        if !text.contains(&more) {
            text = format!("{text}: {more}");
        }
        cause = c.source();
    }
    text
}

/// The writer thread's handle.
pub struct LogWriter {
    thread: Option<std::thread::JoinHandle<Written>>,
}

/// What the writer thread wrote, and why it stopped writing early if it did.
#[derive(Debug, Clone, Default)]
pub struct Written {
    /// The files, in order.
    pub files: Vec<PathBuf>,
    /// Why the log stopped before the run ended: the file, the time (s, the log's clock) of
    /// the first record it could not write, and the error.
    pub failure: Option<LogFailure>,
    /// Records that came after the failure (not written).
    pub lost: u64,
}

/// The log could not be written.
#[derive(Debug, Clone)]
pub struct LogFailure {
    /// The file being written.
    pub path: PathBuf,
    /// Log time of the first record that was not written (s).
    pub time: f64,
    /// What failed.
    pub message: String,
}

impl std::fmt::Display for LogFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "logging stopped at {:.3} s: {}: {}",
            self.time,
            self.path.display(),
            self.message
        )
    }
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
        header: FileHeader,
        chain: Chain,
    ) -> Result<(LogSender, Self), LogError> {
        let first = FileWriter::create(base, &header, 0.0)?;
        let (tx, rx) = crossbeam_channel::bounded(config.channel_capacity);
        let config = config.clone();
        let base = base.to_path_buf();
        let failed = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = failed.clone();
        let thread = std::thread::Builder::new()
            .name("advice-log".into())
            .spawn(move || writer_thread(first, rx, &base, &config, &header, &chain, &flag))
            .map_err(|e| LogError::Io {
                path: PathBuf::from("<thread>"),
                message: e.to_string(),
            })?;
        Ok((
            LogSender {
                tx: Some(tx),
                dropped: Arc::new(AtomicU64::new(0)),
                failed,
            },
            Self {
                thread: Some(thread),
            },
        ))
    }

    /// Waits for the writer to drain the channel and close its file (all senders must be
    /// dropped first). Returns what it wrote, and why it stopped early if it did.
    pub fn finish(mut self) -> Written {
        self.thread
            .take()
            .expect("joined once")
            .join()
            .unwrap_or_else(|_| Written {
                failure: Some(LogFailure {
                    path: PathBuf::from("<thread>"),
                    time: 0.0,
                    message: "log writer panicked".into(),
                }),
                ..Written::default()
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
        LogRecord::Episode {
            time,
            start,
            eval,
            msg: m,
            noise,
        } => (
            if *eval {
                "/control/eval_episode"
            } else {
                "/control/episode"
            },
            *time,
            json!({"seq": m.seq, "episode": m.episode, "return": m.ret, "success": m.success == 1, "length": m.length, "first_success": (m.first_success >= 0).then_some(m.first_success), "policy_version": m.policy_version, "start": start, "noise": noise}),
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
        LogRecord::Timing {
            time,
            figures: f,
            window: w,
        } => (
            "/control/timing",
            *time,
            json!({"ticks": f[0] as u64, "missed": f[1] as u64, "jitter_p50_us": f[2], "jitter_p99_us": f[3], "jitter_max_us": f[4], "compute_p50_us": f[5], "compute_p99_us": f[6], "worst_consecutive_missed": f[7] as u64, "log_dropped": f[8] as u64,
                "window": {"ticks": w.ticks, "missed": w.missed, "jitter_p99_us": w.jitter_p99 * 1e6, "jitter_p999_us": w.jitter_p999 * 1e6, "jitter_max_us": w.jitter_max * 1e6, "compute_p99_us": w.compute_p99 * 1e6}}),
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
    first: FileWriter,
    rx: Receiver<LogRecord>,
    base: &Path,
    config: &LogConfig,
    header: &FileHeader,
    chain: &Chain,
    failed: &std::sync::atomic::AtomicBool,
) -> Written {
    let mut written = Written {
        files: vec![first.path.clone()],
        ..Written::default()
    };
    let mut file = Some(first);
    let flush_every = Duration::from_secs_f64(config.flush_seconds);
    let mut last_flush = Instant::now();
    let mut buf = Vec::with_capacity(4096);
    let mut last_time = 0.0;
    loop {
        let record = match rx.recv_timeout(flush_every.saturating_sub(last_flush.elapsed())) {
            Ok(r) => Some(r),
            Err(crossbeam_channel::RecvTimeoutError::Timeout) => None,
            Err(crossbeam_channel::RecvTimeoutError::Disconnected) => break,
        };
        let Some(f) = file.as_mut() else {
            // The log failed: what still comes is counted, not written.
            written.lost += u64::from(record.is_some());
            continue;
        };
        // A failed flush loses what came since the last one: name the newest record's time.
        if let Some(r) = &record {
            last_time = record_time(r);
        }
        let time = last_time;
        let step = write_record(f, record, config, chain, &mut buf).and_then(|()| {
            if last_flush.elapsed() < flush_every {
                return Ok(());
            }
            last_flush = Instant::now();
            flush_and_rotate(&mut file, base, config, header, time, &mut written.files)
        });
        if let Err(e) = step {
            let (path, message) = match &e {
                LogError::Io { path, message } => (path.clone(), message.clone()),
            };
            let failure = LogFailure {
                path,
                time,
                message,
            };
            tracing::error!("{failure}; the chunks written before it are complete");
            // Close what can be closed; on a full disk the summary may not fit either, and a
            // reader recovers every complete chunk without it.
            if let Some(mut f) = file.take() {
                let _ = f.writer.finish();
            }
            written.failure = Some(failure);
            written.lost += 1;
            failed.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    }
    if let Some(mut f) = file.take()
        && let Err(e) = f.writer.finish()
    {
        written.failure = Some(LogFailure {
            path: f.path.clone(),
            time: f64::NAN,
            message: format!("closing the file: {e}"),
        });
        failed.store(true, std::sync::atomic::Ordering::Relaxed);
    }
    written
}

/// The log time of `record` (s).
fn record_time(record: &LogRecord) -> f64 {
    match record {
        LogRecord::State { state, .. } => state.time,
        LogRecord::Command { time, .. }
        | LogRecord::Transition { time, .. }
        | LogRecord::Episode { time, .. }
        | LogRecord::Policy { time, .. }
        | LogRecord::Eval { time, .. }
        | LogRecord::Timing { time, .. } => *time,
    }
}

/// Writes one record (a state also as `/tf` every `tf_every` ticks, and only every
/// `state_every`-th one).
fn write_record(
    file: &mut FileWriter,
    record: Option<LogRecord>,
    config: &LogConfig,
    chain: &Chain,
    buf: &mut Vec<u8>,
) -> Result<(), LogError> {
    let Some(record) = record else {
        return Ok(());
    };
    if let LogRecord::State { tick, state } = &record {
        if tick % config.tf_every == 0 {
            buf.clear();
            serde_json::to_writer(&mut *buf, &frame_transforms(chain, state.time, &state.q))
                .expect("json");
            file.write("/tf", state.time, buf)?;
        }
        if tick % config.state_every != 0 {
            return Ok(());
        }
    }
    let (topic, time, value) = encode(&record);
    buf.clear();
    serde_json::to_writer(&mut *buf, &value).expect("json");
    file.write(topic, time, buf)
}

/// Closes the chunk (a killed process loses nothing before it) and starts the next file once
/// this one passed `rotate_bytes`.
fn flush_and_rotate(
    file: &mut Option<FileWriter>,
    base: &Path,
    config: &LogConfig,
    header: &FileHeader,
    time: f64,
    files: &mut Vec<PathBuf>,
) -> Result<(), LogError> {
    let Some(f) = file.as_mut() else {
        return Ok(());
    };
    let io = |path: &Path, e: &dyn std::error::Error| LogError::Io {
        path: path.to_path_buf(),
        message: with_causes(e),
    };
    f.writer.flush().map_err(|e| io(&f.path, &e))?;
    let size = std::fs::metadata(&f.path).map(|m| m.len()).unwrap_or(0);
    if size >= config.rotate_bytes {
        let mut done = file.take().expect("checked above");
        done.writer.finish().map_err(|e| io(&done.path, &e))?;
        let next = rotated_path(base, files.len() as u32);
        *file = Some(FileWriter::create(&next, header, time)?);
        files.push(next);
    }
    Ok(())
}

/// Sets every entity's timestamp of a `foxglove.SceneUpdate` to `time`.
fn stamp(scene: &mut serde_json::Value, time: f64) {
    let t =
        json!({"sec": time.max(0.0).floor() as u64, "nsec": (time.max(0.0).fract() * 1e9) as u64});
    if let Some(entities) = scene["entities"].as_array_mut() {
        for e in entities {
            e["timestamp"] = t.clone();
        }
    }
}

/// The task's objects as a `foxglove.SceneUpdate` in the arm's frames: the table, the peg
/// fixture (four walls and the floor of its hole) and the peg in the hand (locked to the TCP
/// frame of `/tf`), or the pick-and-place goal. The object to pick moves and is not drawn.
pub fn scene_update(
    scene: &advice_drivers::Scene,
    goal: Option<[f64; 3]>,
    base: &str,
    tcp: &str,
) -> serde_json::Value {
    let cube = |c: [f64; 3], size: [f64; 3], rgba: [f64; 4]| {
        json!({"pose": {"position": {"x": c[0], "y": c[1], "z": c[2]}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
               "size": {"x": size[0], "y": size[1], "z": size[2]},
               "color": {"r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3]}})
    };
    let entity = |id: &str, frame: &str, locked: bool, cubes: Vec<serde_json::Value>| {
        json!({"timestamp": {"sec": 0, "nsec": 0}, "frame_id": frame, "id": id,
               "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": locked, "metadata": [],
               "arrows": [], "cubes": cubes, "spheres": [], "cylinders": [], "lines": [],
               "triangles": [], "texts": [], "models": []})
    };
    let grey = [0.55, 0.55, 0.6, 1.0];
    let mut entities = vec![entity(
        "table",
        base,
        false,
        vec![cube(
            [0.5, 0.0, -0.01],
            [1.2, 1.2, 0.02],
            [0.8, 0.78, 0.72, 1.0],
        )],
    )];
    match scene {
        advice_drivers::Scene::Empty => {}
        advice_drivers::Scene::PegInHole(p) => {
            let [x, y, top] = p.hole_top;
            let (h, f) = (p.hole_half(), p.fixture_side / 2.0);
            let wall = f - h;
            let (bottom, floor) = (0.0_f64.min(top), top - p.hole_depth);
            let height = top - bottom;
            let mid = (top + bottom) / 2.0;
            entities.push(entity(
                "fixture",
                base,
                false,
                vec![
                    cube([x + h + wall / 2.0, y, mid], [wall, 2.0 * f, height], grey),
                    cube([x - h - wall / 2.0, y, mid], [wall, 2.0 * f, height], grey),
                    cube([x, y + h + wall / 2.0, mid], [2.0 * h, wall, height], grey),
                    cube([x, y - h - wall / 2.0, mid], [2.0 * h, wall, height], grey),
                    cube(
                        [x, y, (floor + bottom) / 2.0],
                        [2.0 * h, 2.0 * h, (floor - bottom).max(1e-3)],
                        grey,
                    ),
                ],
            ));
            // The TCP frame's z points out of the hand; the peg sticks out `protrusion` past it.
            entities.push(entity(
                "peg",
                tcp,
                true,
                vec![cube(
                    [0.0, 0.0, p.peg_protrusion - p.peg_length / 2.0],
                    [p.peg_side, p.peg_side, p.peg_length],
                    [0.85, 0.45, 0.15, 1.0],
                )],
            ));
        }
        advice_drivers::Scene::PickPlace(p) => {
            if let Some(g) = goal {
                entities.push(entity(
                    "goal",
                    base,
                    false,
                    vec![cube(g, [p.object_side; 3], [0.2, 0.7, 0.3, 0.4])],
                ));
            }
        }
    }
    json!({ "deletions": [], "entities": entities })
}
