//! Reading a log back, also one whose writer was killed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::channel::LogError;

/// What a log file holds, recovered or not.
#[derive(Debug, Clone, Default)]
pub struct LogInfo {
    /// Messages by topic.
    pub counts: BTreeMap<String, u64>,
    /// Encoded bytes by topic (the messages' own bytes, before the chunks' compression).
    pub bytes: BTreeMap<String, u64>,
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
    /// Messages that did not decode against their channel's schema (skipped, each logged).
    pub undecodable: u64,
    /// Each topic's schema name and message encoding (`advice.RobotState (protobuf)`).
    pub schemas: BTreeMap<String, String>,
}

impl LogInfo {
    /// The kept messages on `topic`, in order of log time, with their log times.
    pub fn on<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = (f64, &'a serde_json::Value)> {
        self.messages
            .iter()
            .filter(move |(t, _, _)| t == topic)
            .map(|(_, time, v)| (*time, v))
    }
}

/// Reads every complete chunk of `path`; a file whose writer was killed gives what was
/// flushed before it died.
pub fn read_log(path: &Path, keep_messages: bool) -> Result<LogInfo, LogError> {
    read_log_with(path, |_| keep_messages)
}

/// As [`read_log`], keeping the messages of the topics `keep` accepts.
pub fn read_log_with(path: &Path, keep: impl Fn(&str) -> bool) -> Result<LogInfo, LogError> {
    read(path, keep, false)
}

/// As [`read_log`], decoding every message against its schema (`advice log info`): the ones
/// that do not decode are counted in [`LogInfo::undecodable`] and named in the log.
pub fn check_log(path: &Path) -> Result<LogInfo, LogError> {
    read(path, |_| false, true)
}

fn read(path: &Path, keep: impl Fn(&str) -> bool, decode_all: bool) -> Result<LogInfo, LogError> {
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
    let mut decoders = crate::proto::Decoders::default();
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
        *info.bytes.entry(topic.clone()).or_default() += message.data.len() as u64;
        if !info.schemas.contains_key(&topic) {
            let name = message
                .channel
                .schema
                .as_ref()
                .map_or("", |s| s.name.as_str());
            let encoding = &message.channel.message_encoding;
            info.schemas
                .insert(topic.clone(), format!("{name} ({encoding})"));
        }
        let episode = topic == "/control/episode";
        if !(episode || decode_all || keep(&topic)) {
            continue;
        }
        let decoder = decoders
            .of(&message.channel)
            .map_err(|message| LogError::Io {
                path: path.to_path_buf(),
                message,
            })?;
        let value = match decoder.decode(&message.data) {
            Ok(v) => v,
            Err(e) => {
                // A message that does not decode against its own schema: the rest of the file
                // is still read, and the log says which.
                tracing::warn!(
                    "{}: message {} on {topic}: {e}; skipped",
                    path.display(),
                    message.sequence
                );
                info.undecodable += 1;
                continue;
            }
        };
        if episode {
            info.episodes.push((
                value["return"].as_f64().unwrap_or(f64::NAN),
                value["success"].as_bool().unwrap_or(false),
                value["length"].as_u64().unwrap_or(0),
            ));
        }
        if keep(&topic) {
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
    if info.undecodable > 0 {
        println!(
            "  messages that did not decode against their schema: {} (skipped)",
            info.undecodable
        );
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
    println!("  channels (messages, their mean encoded size before compression, schema):");
    for (topic, n) in &info.counts {
        let schema = info.schemas.get(topic).map_or("", String::as_str);
        let mean = info.bytes.get(topic).copied().unwrap_or(0) as f64 / (*n).max(1) as f64;
        println!("    {topic:<22} {n:>9} messages {mean:>8.0} B  {schema}");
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

/// The files of the log at `path`, in order: a file and the rotations written after it
/// (`control.mcap`, `control.1.mcap`, ...), or for a folder every log in it so (a run folder's
/// `log/` holds one, and a resumed run one more per resumption: `control.r1.mcap`, ...).
pub fn log_files(path: &Path) -> Result<Vec<PathBuf>, LogError> {
    Ok(log_segments(path)?.into_iter().flatten().collect())
}

/// As [`log_files`], one list per process that wrote the log (a base file and its rotations),
/// in the order they ran: `control.mcap`, then `control.r1.mcap`, `control.r2.mcap`, ...
pub fn log_segments(path: &Path) -> Result<Vec<Vec<PathBuf>>, LogError> {
    let io = |e: std::io::Error| LogError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let rotations = |base: &Path| -> Vec<PathBuf> {
        (0..)
            .map(|i| super::rotated_path(base, i))
            .take_while(|p| p.exists())
            .collect()
    };
    if !path.is_dir() {
        if !path.exists() {
            return Err(io(std::io::Error::from(std::io::ErrorKind::NotFound)));
        }
        return Ok(vec![rotations(path)]);
    }
    let mut bases: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .filter(|p| {
            // `name.N.mcap` is a rotation of `name.mcap`.
            let stem = p.file_stem().and_then(|s| s.to_str()).unwrap_or("");
            !stem
                .rsplit_once('.')
                .is_some_and(|(_, n)| n.chars().all(|c| c.is_ascii_digit()))
        })
        .collect();
    bases.sort_by_key(|b| resumption_key(b));
    if bases.is_empty() {
        return Err(LogError::Io {
            path: path.to_path_buf(),
            message: "no MCAP log in this folder".into(),
        });
    }
    Ok(bases.iter().map(|b| rotations(b)).collect())
}

/// `control.r12.mcap` sorts as ("control", 12), `control.mcap` as ("control", 0).
fn resumption_key(base: &Path) -> (String, u64) {
    let stem = base.file_stem().and_then(|s| s.to_str()).unwrap_or("");
    match stem.rsplit_once(".r") {
        Some((name, n)) if !n.is_empty() && n.chars().all(|c| c.is_ascii_digit()) => {
            (name.to_string(), n.parse().unwrap_or(u64::MAX))
        }
        _ => (stem.to_string(), 0),
    }
}

/// The base file the `k`-th resumption of the log `base` writes (`control.r1.mcap`, ...).
pub fn resumed_base(base: &Path, k: usize) -> PathBuf {
    let stem = base.file_stem().unwrap_or_default().to_string_lossy();
    base.with_file_name(format!("{stem}.r{k}.mcap"))
}

/// What a set of files holds together (a rotated log is one log).
pub fn merge_info(infos: Vec<LogInfo>) -> LogInfo {
    let mut all = LogInfo {
        complete: true,
        ..LogInfo::default()
    };
    for (k, info) in infos.into_iter().enumerate() {
        for (topic, n) in info.counts {
            *all.counts.entry(topic).or_default() += n;
        }
        for (topic, n) in info.bytes {
            *all.bytes.entry(topic).or_default() += n;
        }
        all.span = match (all.span, info.span) {
            (Some((a, b)), Some((c, d))) => Some((a.min(c), b.max(d))),
            (x, y) => x.or(y),
        };
        all.complete &= info.complete;
        all.undecodable += info.undecodable;
        for (topic, schema) in info.schemas {
            all.schemas.entry(topic).or_insert(schema);
        }
        all.episodes.extend(info.episodes);
        if k == 0 {
            all.meta = info.meta;
        }
        if info.stopped_at.is_some() {
            all.stopped_at = info.stopped_at;
        }
        all.messages.extend(info.messages);
    }
    all
}

/// One episode of a log, training or evaluation.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EpisodeRow {
    /// "train" or "eval".
    pub kind: &'static str,
    /// The training episode's index, or the evaluation episode's index in its evaluation.
    pub episode: u64,
    /// The policy version that acted.
    pub policy_version: u64,
    /// Its return.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Successful at its end.
    pub success: bool,
    /// Policy steps.
    pub steps: u64,
    /// The first successful step (1-based), if any.
    pub first_success: Option<u64>,
    /// Driver time at its first step (s).
    pub start: f64,
    /// Driver time at its end (s).
    pub end: f64,
    /// Pick and place: where the free object lay at the episode's first step (m, the base
    /// frame), from the log's `/scene`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub object_start: Option<[f64; 3]>,
}

/// Whether `topic` holds episode records (training or evaluation).
pub fn is_episode_topic(topic: &str) -> bool {
    topic == "/control/episode" || topic == "/control/eval_episode"
}

/// The episode a message of an episode topic records (`None` for other topics).
pub fn episode_row(topic: &str, time: f64, v: &serde_json::Value) -> Option<EpisodeRow> {
    is_episode_topic(topic).then(|| EpisodeRow {
        kind: if topic == "/control/eval_episode" {
            "eval"
        } else {
            "train"
        },
        episode: v["episode"].as_u64().unwrap_or(0),
        policy_version: v["policy_version"].as_u64().unwrap_or(0),
        ret: v["return"].as_f64().unwrap_or(f64::NAN),
        success: v["success"].as_bool().unwrap_or(false),
        steps: v["length"].as_u64().unwrap_or(0),
        first_success: v["first_success"].as_u64(),
        start: v["start"].as_f64().unwrap_or(f64::NAN),
        end: time,
        object_start: None,
    })
}

/// Where a `/scene` message puts the free object (`None`: it does not hold the object).
fn object_position(v: &serde_json::Value) -> Option<[f64; 3]> {
    let entity = v["entities"]
        .as_array()?
        .iter()
        .find(|e| e["id"] == "object")?;
    let p = &entity["cubes"][0]["pose"]["position"];
    Some([p["x"].as_f64()?, p["y"].as_f64()?, p["z"].as_f64()?])
}

/// Every episode of the log in `files` (in order, as [`log_files`] gives them), in the order they ran.
pub fn episodes(files: &[PathBuf]) -> Result<Vec<EpisodeRow>, LogError> {
    let mut rows = Vec::new();
    // The object's logged positions in time order, over the files of one clock (an episode
    // may begin files before the one that records its end; a resumed run's files start
    // their clock anew, and its positions start a new list). Each episode takes the first
    // at or after its start: the tick that reset it logs the new one.
    let mut objects: Vec<(f64, [f64; 3])> = Vec::new();
    for file in files {
        let info = read_log_with(file, |t| is_episode_topic(t) || t == "/scene")?;
        let mut here: Vec<(f64, [f64; 3])> = info
            .on("/scene")
            .filter_map(|(time, v)| Some((time, object_position(v)?)))
            .collect();
        here.sort_by(|a, b| a.0.total_cmp(&b.0));
        let restarted = match (objects.last(), here.first()) {
            (Some(last), Some(first)) => first.0 < last.0,
            _ => false,
        };
        if restarted {
            objects.clear();
        }
        objects.extend(here);
        rows.extend(info.messages.iter().filter_map(|(t, time, v)| {
            let mut row = episode_row(t, *time, v)?;
            let first = objects.partition_point(|(at, _)| *at < row.start - 1e-9);
            row.object_start = objects
                .get(first)
                .filter(|(at, _)| *at <= row.end)
                .map(|(_, p)| *p);
            Some(row)
        }));
    }
    // In write order: a resumed run's files start their clocks anew.
    Ok(rows)
}

/// Prints `rows` as a table for a person.
pub fn print_episodes(rows: &[EpisodeRow]) {
    let objects = rows.iter().any(|r| r.object_start.is_some());
    println!(
        "{:<5} {:>7} {:>7} {:>9} {:>7} {:>5} {:>7} {:>10}{}",
        "kind",
        "episode",
        "policy",
        "return",
        "success",
        "steps",
        "first",
        "start (s)",
        if objects { "  object x, y (m)" } else { "" }
    );
    for r in rows {
        let object = match (objects, r.object_start) {
            (false, _) => String::new(),
            (true, None) => format!("  {:>15}", "-"),
            (true, Some([x, y, _])) => format!("  {x:>7.3} {y:>7.3}"),
        };
        println!(
            "{:<5} {:>7} {:>7} {:>9.2} {:>7} {:>5} {:>7} {:>10.3}{object}",
            r.kind,
            r.episode,
            r.policy_version,
            r.ret,
            if r.success { "yes" } else { "no" },
            r.steps,
            r.first_success.map_or("-".to_string(), |s| s.to_string()),
            r.start
        );
    }
}
