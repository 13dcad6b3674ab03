//! The writer thread: encodes [`LogRecord`]s as protobuf (the `advice` schemas and Foxglove's),
//! chunks, flushes and rotates files.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::{Duration, Instant};

use advice_urdf::Chain;
use crossbeam_channel::Receiver;
use foxglove::messages::{FrameTransforms, SceneUpdate};
use serde_json::json;

use super::channel::{LogConfig, LogError, LogRecord, LogSender};
use super::live::Live;
use crate::proto::{self, Enc};

/// How a topic is encoded.
#[derive(Clone, Copy)]
enum Schema {
    /// An `advice` protobuf message ([`proto::MESSAGES`]).
    Advice(&'static str),
    /// One of Foxglove's protobuf messages.
    Foxglove(fn() -> (String, Vec<u8>)),
}

/// The topics of a control log and their schemas (`/robot_description` is JSON with a JSON
/// Schema as well: Foxglove's URDF layer reads the ROS `std_msgs/String` shape from a topic).
const TOPICS: [(&str, Schema); 10] = [
    (
        "/scene",
        Schema::Foxglove(proto::foxglove_schema::<foxglove::messages::SceneUpdate>),
    ),
    ("/robot/state", Schema::Advice("RobotState")),
    (
        "/tf",
        Schema::Foxglove(proto::foxglove_schema::<foxglove::messages::FrameTransforms>),
    ),
    ("/control/command", Schema::Advice("Command")),
    ("/control/transition", Schema::Advice("Transition")),
    ("/control/episode", Schema::Advice("EpisodeRecord")),
    ("/control/eval_episode", Schema::Advice("EpisodeRecord")),
    ("/control/policy", Schema::Advice("PolicyEvent")),
    ("/control/timing", Schema::Advice("LoopTiming")),
    ("/control/eval", Schema::Advice("Evaluation")),
];

/// `/robot_description`'s JSON Schema.
const DESCRIPTION_SCHEMA: &str =
    r#"{"type":"object","required":["data"],"properties":{"data":{"type":"string"}}}"#;

/// One channel of the log, as the file and the live view declare it.
#[derive(Debug, Clone)]
pub(crate) struct ChannelSpec {
    pub(crate) topic: &'static str,
    pub(crate) schema_name: String,
    pub(crate) schema_encoding: &'static str,
    pub(crate) message_encoding: &'static str,
    pub(crate) schema: Vec<u8>,
}

/// Every channel of a control log: [`TOPICS`] in protobuf, then `/robot_description` in JSON.
fn channel_specs() -> Vec<ChannelSpec> {
    let advice = proto::descriptor_set();
    let mut specs: Vec<ChannelSpec> = TOPICS
        .iter()
        .map(|(topic, schema)| {
            let (schema_name, schema) = match schema {
                Schema::Advice(name) => (format!("{}.{name}", proto::PACKAGE), advice.clone()),
                Schema::Foxglove(schema) => schema(),
            };
            ChannelSpec {
                topic,
                schema_name,
                schema_encoding: "protobuf",
                message_encoding: "protobuf",
                schema,
            }
        })
        .collect();
    specs.push(ChannelSpec {
        topic: "/robot_description",
        schema_name: "std_msgs/String".into(),
        schema_encoding: "jsonschema",
        message_encoding: "json",
        schema: DESCRIPTION_SCHEMA.as_bytes().to_vec(),
    });
    specs
}

/// What every file of a log is opened with: its header and its channels.
struct Head {
    header: FileHeader,
    specs: Vec<ChannelSpec>,
}

/// The `/robot_description` message of `urdf`.
fn description_message(urdf: &str) -> Vec<u8> {
    serde_json::to_vec(&json!({ "data": urdf })).expect("json")
}

/// The `/scene` message of `scene`, its entities stamped at `time`.
fn scene_message(scene: &SceneUpdate, time: f64) -> Vec<u8> {
    let mut scene = scene.clone();
    for e in &mut scene.entities {
        e.timestamp = Some(timestamp(time));
    }
    let mut buf = Vec::new();
    foxglove::Encode::encode(&scene, &mut buf).expect("a Vec grows");
    buf
}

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
    /// The scene's `foxglove.SceneUpdate` ([`scene_update`]); none without entities.
    pub scene: SceneUpdate,
    /// The side of the scene's free object (m), drawn at every `LogRecord::Object`.
    pub object_side: Option<f64>,
}

impl FileHeader {
    /// The header of a log of `task`'s runs on the arm `chain` (its URDF `urdf`): the run's
    /// name and config snapshot as metadata, the task's scene (with the pick-and-place goal)
    /// and the side of its free object.
    pub fn for_task(
        task: &crate::tasks::Task,
        run: &str,
        config: String,
        urdf: String,
        chain: &Chain,
    ) -> Self {
        let goal = (task.config.kind == crate::tasks::TaskKind::PickAndPlace)
            .then_some(task.config.pick.goal);
        let scene = task.scene();
        Self {
            meta: BTreeMap::from([
                ("task".to_string(), task.name().to_string()),
                ("run".to_string(), run.to_string()),
                ("config".to_string(), config),
            ]),
            urdf,
            scene: scene_update(&scene, goal, &chain.base, &chain.tip),
            object_side: match scene {
                advice_drivers::Scene::PickPlace(p) => Some(p.object_side),
                _ => None,
            },
        }
    }
}

impl FileWriter {
    fn create(path: &Path, head: &Head, time: f64) -> Result<Self, LogError> {
        let header = &head.header;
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
        for c in &head.specs {
            let id = writer
                .add_schema(&c.schema_name, c.schema_encoding, &c.schema)
                .map_err(|e| io(&e))?;
            channels.insert(
                c.topic,
                writer
                    .add_channel(id, c.topic, c.message_encoding, &BTreeMap::new())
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
            file.write(
                "/robot_description",
                time,
                &description_message(&header.urdf),
            )?;
        }
        if !header.scene.entities.is_empty() {
            file.write("/scene", time, &scene_message(&header.scene, time))?;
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
        let head = Head {
            header,
            specs: channel_specs(),
        };
        let first = FileWriter::create(base, &head, 0.0)?;
        let live = if config.live.is_empty() {
            None
        } else {
            let live = start_live(config, &head)?;
            crate::say!(
                "live view: Foxglove WebSocket server on ws://{}:{} (Foxglove: Open connection)",
                config.live.rsplit_once(':').map_or("", |(h, _)| h),
                live.port
            );
            Some(live)
        };
        let (tx, rx) = crossbeam_channel::bounded(config.channel_capacity);
        let config = config.clone();
        let base = base.to_path_buf();
        let failed = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = failed.clone();
        let thread = std::thread::Builder::new()
            .name("advice-log".into())
            .spawn(move || {
                crate::rt::helper_thread();
                writer_thread(first, rx, &base, &config, &head, &chain, &flag, live)
            })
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

/// Encodes `record` into `buf`; returns its topic and log time.
fn encode(record: &LogRecord, object_side: f64, buf: &mut Vec<u8>) -> (&'static str, f64) {
    let mut e = Enc(buf);
    match record {
        LogRecord::Object { time, position } => {
            let scene = SceneUpdate {
                deletions: Vec::new(),
                entities: vec![object_entity(*time, *position, object_side)],
            };
            foxglove::Encode::encode(&scene, e.0).expect("a Vec grows");
            ("/scene", *time)
        }
        LogRecord::State { tick, state: s } => {
            use proto::state::*;
            e.u64(TICK, *tick)
                .f64(TIME, s.time)
                .f32s(Q, &s.q)
                .f32s(DQ, &s.dq)
                .f32s(TAU, &s.tau)
                .f32s(Q_D, &s.q_d)
                .f32s(EE_POSITION, &s.ee_position)
                .f32s(EE_ORIENTATION, &s.ee_orientation)
                .f32s(EE_VELOCITY, &s.ee_velocity)
                .f32(GRIPPER_WIDTH, s.gripper_width);
            ("/robot/state", s.time)
        }
        LogRecord::Command {
            time,
            desired,
            filtered,
        } => {
            e.f64(1, *time).f64s(2, desired).f64s(3, filtered);
            ("/control/command", *time)
        }
        LogRecord::Transition { time, msg: m } => {
            e.u64(1, m.seq)
                .u64(2, m.episode)
                .u64(3, u64::from(m.step))
                .u64(4, m.policy_version)
                .f64s(5, m.obs())
                .f64s(6, m.action())
                .f64(7, m.reward)
                .f64s(8, m.next_obs())
                .bool(9, m.done == 1)
                .bool(10, m.success == 1)
                .u64(11, u64::from(m.actor));
            ("/control/transition", *time)
        }
        LogRecord::Episode {
            time,
            start,
            eval,
            msg: m,
            noise,
        } => {
            e.u64(1, m.seq)
                .u64(2, m.episode)
                .f64(3, m.ret)
                .bool(4, m.success == 1)
                .u64(5, u64::from(m.length))
                .u64(7, m.policy_version)
                .f64(8, *start)
                .u64s(9, noise.as_flattened())
                .u64(10, u64::from(m.actor));
            if m.first_success >= 0 {
                e.u64(6, m.first_success as u64);
            }
            let topic = if *eval {
                "/control/eval_episode"
            } else {
                "/control/episode"
            };
            (topic, *time)
        }
        LogRecord::Policy {
            time,
            version,
            accepted,
            reason,
        } => {
            e.u64(1, *version).bool(2, *accepted).str(3, reason);
            ("/control/policy", *time)
        }
        LogRecord::Eval { time, result: r } => {
            e.u64(1, r.train_episodes)
                .u64(2, r.env_steps)
                .u64(3, r.policy_version)
                .u64(4, r.episodes)
                .f64(5, r.success_rate)
                .f64(6, r.return_mean)
                .f64(7, r.return_std)
                .f64s(8, &r.returns);
            ("/control/eval", *time)
        }
        LogRecord::Timing {
            time,
            figures: f,
            window: w,
        } => {
            e.u64(1, f[0] as u64)
                .u64(2, f[1] as u64)
                .f64(3, f[2])
                .f64(4, f[3])
                .f64(5, f[4])
                .f64(6, f[5])
                .f64(7, f[6])
                .u64(8, f[7] as u64)
                .u64(9, f[8] as u64)
                .msg(10, |e| {
                    e.u64(1, w.ticks)
                        .u64(2, w.missed)
                        .f64(3, w.jitter_p99 * 1e6)
                        .f64(4, w.jitter_p999 * 1e6)
                        .f64(5, w.jitter_max * 1e6)
                        .f64(6, w.compute_p99 * 1e6);
                });
            ("/control/timing", *time)
        }
    }
}

/// A log time (s) as a Foxglove timestamp.
pub fn timestamp(time: f64) -> foxglove::messages::Timestamp {
    let t = time.max(0.0);
    foxglove::messages::Timestamp::new(t.floor() as u32, (t.fract() * 1e9) as u32)
}

/// The arm's link frames at joint positions `q`, as a `foxglove.FrameTransforms` message. The
/// rotations are rounded to f32, the precision of the `q` they come from in the log (the
/// translations between joint frames are the arm's constant offsets).
pub fn frame_transforms(chain: &Chain, time: f64, q: &[f64]) -> FrameTransforms {
    use foxglove::messages::{FrameTransform, Quaternion, Vector3};
    let stamp = timestamp(time);
    let mut parent = chain.base.clone();
    let mut previous = nalgebra::Isometry3::identity();
    let frames = chain.joint_frames(q);
    let mut transforms = Vec::new();
    let tip = chain.forward_kinematics(q);
    let f32 = |x: f64| f64::from(x as f32);
    for (i, frame) in frames.iter().chain(std::iter::once(&tip)).enumerate() {
        let child = if i < chain.joints.len() {
            format!("panda_link{}", i + 1)
        } else {
            chain.tip.clone()
        };
        let rel = previous.inverse() * frame;
        let (t, r) = (rel.translation.vector, rel.rotation);
        transforms.push(FrameTransform {
            timestamp: Some(stamp),
            parent_frame_id: parent,
            child_frame_id: child.clone(),
            translation: Some(Vector3 {
                x: t.x,
                y: t.y,
                z: t.z,
            }),
            rotation: Some(Quaternion {
                x: f32(r.i),
                y: f32(r.j),
                z: f32(r.k),
                w: f32(r.w),
            }),
        });
        parent = child;
        previous = *frame;
    }
    FrameTransforms { transforms }
}

/// Starts the live view on `config.live` with the log's channels.
fn start_live(config: &LogConfig, head: &Head) -> Result<Live, LogError> {
    let header = &head.header;
    let mut repeat = Vec::new();
    if !header.urdf.is_empty() {
        repeat.push(("/robot_description", 0, description_message(&header.urdf)));
    }
    if !header.scene.entities.is_empty() {
        repeat.push(("/scene", 0, scene_message(&header.scene, 0.0)));
    }
    Live::start(&config.live, config.live_hz, head.specs.clone(), repeat)
}

#[allow(clippy::too_many_arguments)]
fn writer_thread(
    first: FileWriter,
    rx: Receiver<LogRecord>,
    base: &Path,
    config: &LogConfig,
    head: &Head,
    chain: &Chain,
    failed: &std::sync::atomic::AtomicBool,
    mut live: Option<Live>,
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
        let step = write_record(
            f,
            record,
            config,
            chain,
            &mut buf,
            live.as_mut(),
            head.header.object_side.unwrap_or(0.05),
        )
        .and_then(|()| {
            if last_flush.elapsed() < flush_every {
                return Ok(());
            }
            last_flush = Instant::now();
            flush_and_rotate(&mut file, base, config, head, time, &mut written.files)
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
    // The live view stops here, before the file closes.
    drop(live);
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
        | LogRecord::Object { time, .. }
        | LogRecord::Transition { time, .. }
        | LogRecord::Episode { time, .. }
        | LogRecord::Policy { time, .. }
        | LogRecord::Eval { time, .. }
        | LogRecord::Timing { time, .. } => *time,
    }
}

/// Writes one record (a state also as `/tf` every `tf_every` ticks, and only every
/// `state_every`-th one), and offers it to the live view (the state and `/tf` at its rate).
fn write_record(
    file: &mut FileWriter,
    record: Option<LogRecord>,
    config: &LogConfig,
    chain: &Chain,
    buf: &mut Vec<u8>,
    mut live: Option<&mut Live>,
    object_side: f64,
) -> Result<(), LogError> {
    let Some(record) = record else {
        return Ok(());
    };
    let mut to_file = true;
    let mut to_live = live.is_some();
    if let LogRecord::State { tick, state } = &record {
        let tf = tick % config.tf_every == 0;
        to_live = live.as_mut().is_some_and(|l| l.state_due(state.time));
        if tf || to_live {
            buf.clear();
            foxglove::Encode::encode(&frame_transforms(chain, state.time, &state.q), &mut *buf)
                .expect("a Vec grows");
            if tf {
                file.write("/tf", state.time, buf)?;
            }
            if let (true, Some(l)) = (to_live, live.as_ref()) {
                l.offer("/tf", state.time, buf);
            }
        }
        to_file = tick % config.state_every == 0;
        if !(to_file || to_live) {
            return Ok(());
        }
    }
    buf.clear();
    let (topic, time) = encode(&record, object_side, buf);
    if to_file {
        file.write(topic, time, buf)?;
    }
    if let (true, Some(l)) = (to_live, live) {
        l.offer(topic, time, buf);
    }
    Ok(())
}

/// Closes the chunk (a killed process loses nothing before it) and starts the next file once
/// this one passed `rotate_bytes`.
fn flush_and_rotate(
    file: &mut Option<FileWriter>,
    base: &Path,
    config: &LogConfig,
    head: &Head,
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
        // The finished file's buffers and chunk index go before the next file's are made, so
        // the two never take memory at once (the loop's memory is locked where configured).
        drop(done);
        let next = rotated_path(base, files.len() as u32);
        *file = Some(FileWriter::create(&next, head, time)?);
        files.push(next);
    }
    Ok(())
}

/// The free object (pick and place) at `position`, a cube of `side` in the base frame.
fn object_entity(time: f64, position: [f64; 3], side: f64) -> foxglove::messages::SceneEntity {
    let mut e = scene_entity(
        "object",
        advice_urdf::PANDA_BASE,
        false,
        vec![cube(position, [side; 3], [0.2, 0.35, 0.85, 1.0])],
    );
    e.timestamp = Some(timestamp(time));
    e
}

fn cube(c: [f64; 3], size: [f64; 3], rgba: [f64; 4]) -> foxglove::messages::CubePrimitive {
    use foxglove::messages::{Color, CubePrimitive, Pose, Quaternion, Vector3};
    CubePrimitive {
        pose: Some(Pose {
            position: Some(Vector3 {
                x: c[0],
                y: c[1],
                z: c[2],
            }),
            orientation: Some(Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            }),
        }),
        size: Some(Vector3 {
            x: size[0],
            y: size[1],
            z: size[2],
        }),
        color: Some(Color {
            r: rgba[0],
            g: rgba[1],
            b: rgba[2],
            a: rgba[3],
        }),
    }
}

fn scene_entity(
    id: &str,
    frame: &str,
    locked: bool,
    cubes: Vec<foxglove::messages::CubePrimitive>,
) -> foxglove::messages::SceneEntity {
    foxglove::messages::SceneEntity {
        timestamp: Some(timestamp(0.0)),
        frame_id: frame.into(),
        id: id.into(),
        lifetime: Some(foxglove::messages::Duration::new(0, 0)),
        frame_locked: locked,
        cubes,
        ..Default::default()
    }
}

/// The task's objects as a `foxglove.SceneUpdate` in the arm's frames: the table, the peg
/// fixture (four walls and the floor of its hole) and the peg in the hand (locked to the TCP
/// frame of `/tf`), or the pick-and-place goal. The object to pick moves: it is drawn at every
/// policy step (`LogRecord::Object`).
pub fn scene_update(
    scene: &advice_drivers::Scene,
    goal: Option<[f64; 3]>,
    base: &str,
    tcp: &str,
) -> SceneUpdate {
    let entity = scene_entity;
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
    SceneUpdate {
        deletions: Vec::new(),
        entities,
    }
}
