//! Recording scripted demonstrations to MCAP, and reading them back.
//!
//! A demonstration file holds one JSON message per policy step on `/demo/step` and one per
//! episode on `/demo/episode` (schemas: JSON Schema, so Foxglove and the Python `mcap` reader
//! decode them), plus an `advice.demo` metadata record with the task, expert, seed and the full
//! config. Message log times are simulated time, so the same seed gives the same bytes. The
//! file is written under a temporary name and renamed when complete: a failed recording never
//! replaces an existing file.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use advice_drivers::SimArm;
use advice_policy::Rng;
use serde::{Deserialize, Serialize};

use advice_drivers::ArmDriver;

use super::episode::{EpisodeError, EpisodeRunner, EpisodeSummary, Step};
use super::expert::{Expert, ExpertConfig};
use super::task::{Task, TaskConfig};
use advice_drivers::SimConfig;

/// What demonstrations are recorded with: the task, the simulated arm, the demonstrator, and
/// the whole config as text (kept in the file's metadata).
#[derive(Debug, Clone)]
pub struct DemoSetup<'a> {
    /// The task.
    pub task: &'a TaskConfig,
    /// The simulated arm.
    pub sim: &'a SimConfig,
    /// The demonstrator.
    pub expert: &'a ExpertConfig,
    /// The resolved config as TOML, for the file's metadata.
    pub snapshot: String,
}

/// Topic of the per-step messages.
pub const STEP_TOPIC: &str = "/demo/step";
/// Topic of the per-episode messages.
pub const EPISODE_TOPIC: &str = "/demo/episode";
/// Name of the metadata record.
pub const META_NAME: &str = "advice.demo";

const STEP_SCHEMA: &str = r#"{"title":"advice.DemoStep","type":"object","required":["episode","step","time","obs","action","reward","next_obs","done","success"],"properties":{"episode":{"type":"integer","minimum":0},"step":{"type":"integer","minimum":0},"time":{"type":"number"},"obs":{"type":"array","items":{"type":"number"}},"action":{"type":"array","items":{"type":"number","minimum":-1,"maximum":1}},"reward":{"type":"number"},"next_obs":{"type":"array","items":{"type":"number"}},"done":{"type":"boolean"},"success":{"type":"boolean"}}}"#;
const EPISODE_SCHEMA: &str = r#"{"title":"advice.Episode","type":"object","required":["episode","return","success","length"],"properties":{"episode":{"type":"integer","minimum":0},"return":{"type":"number"},"success":{"type":"boolean"},"length":{"type":"integer","minimum":0},"first_success":{"type":["integer","null"]}}}"#;

/// What can go wrong recording or reading demonstrations.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The output's directory does not exist.
    #[error("output directory {0} does not exist")]
    NoOutputDir(PathBuf),
    /// File system error.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
    /// The MCAP library refused to write or read.
    #[error("{path}: MCAP: {message}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What mcap said.
        message: String,
    },
    /// The file is readable but is not a usable demonstration file.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The simulated arm could not be built (robot description, scene).
    #[error("building the simulated arm")]
    Sim(#[from] advice_drivers::SimError),
    /// Running an episode failed.
    #[error(transparent)]
    Episode(#[from] EpisodeError),
}

/// One recorded step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoStep {
    /// Episode index.
    pub episode: u64,
    /// Step within the episode.
    pub step: usize,
    /// Simulated time (s).
    pub time: f64,
    /// Observation.
    pub obs: Vec<f64>,
    /// Action in [-1, 1].
    pub action: Vec<f64>,
    /// Sparse reward.
    pub reward: f64,
    /// Next observation.
    pub next_obs: Vec<f64>,
    /// Last step of the episode.
    pub done: bool,
    /// Success after the step.
    pub success: bool,
}

/// One recorded episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DemoEpisode {
    /// Episode index.
    pub episode: u64,
    /// Sum of rewards.
    #[serde(rename = "return")]
    pub ret: f64,
    /// Success at the end.
    pub success: bool,
    /// Steps.
    pub length: usize,
    /// First successful step.
    pub first_success: Option<usize>,
}

impl From<&EpisodeSummary> for DemoEpisode {
    fn from(s: &EpisodeSummary) -> Self {
        Self {
            episode: s.episode,
            ret: s.ret,
            success: s.success,
            length: s.length,
            first_success: s.first_success,
        }
    }
}

/// What a recording came to.
#[derive(Debug, Clone)]
pub struct DemoReport {
    /// Every episode.
    pub episodes: Vec<EpisodeSummary>,
}

impl DemoReport {
    /// Fraction of successful episodes.
    pub fn success_rate(&self) -> f64 {
        self.episodes.iter().filter(|e| e.success).count() as f64
            / self.episodes.len().max(1) as f64
    }

    /// Mean return.
    pub fn mean_return(&self) -> f64 {
        self.episodes.iter().map(|e| e.ret).sum::<f64>() / self.episodes.len().max(1) as f64
    }

    /// Mean number of steps to the first success, over successful episodes.
    pub fn mean_steps_to_success(&self) -> Option<f64> {
        let s: Vec<f64> = self
            .episodes
            .iter()
            .filter_map(|e| e.first_success)
            .map(|n| n as f64)
            .collect();
        (!s.is_empty()).then(|| s.iter().sum::<f64>() / s.len() as f64)
    }
}

struct DemoWriter {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    step_channel: u16,
    episode_channel: u16,
    sequence: u32,
}

impl DemoWriter {
    fn create(path: &Path, meta: BTreeMap<String, String>) -> Result<Self, DemoError> {
        let mcap_err = |e: mcap::McapError| DemoError::Mcap {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let file = File::create(path).map_err(|error| DemoError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        let mut writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library("advice")
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        let step_schema = writer
            .add_schema("advice.DemoStep", "jsonschema", STEP_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let episode_schema = writer
            .add_schema("advice.Episode", "jsonschema", EPISODE_SCHEMA.as_bytes())
            .map_err(mcap_err)?;
        let step_channel = writer
            .add_channel(step_schema, STEP_TOPIC, "json", &BTreeMap::new())
            .map_err(mcap_err)?;
        let episode_channel = writer
            .add_channel(episode_schema, EPISODE_TOPIC, "json", &BTreeMap::new())
            .map_err(mcap_err)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: META_NAME.into(),
                metadata: meta,
            })
            .map_err(mcap_err)?;
        Ok(Self {
            writer,
            path: path.to_path_buf(),
            step_channel,
            episode_channel,
            sequence: 0,
        })
    }

    fn write(&mut self, channel: u16, time: f64, json: &[u8]) -> Result<(), DemoError> {
        self.sequence += 1;
        let t = (time * 1e9).round() as u64;
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.writer
            .write_to_known_channel(&header, json)
            .map_err(|e| DemoError::Mcap {
                path: self.path.clone(),
                message: e.to_string(),
            })
    }

    fn finish(mut self) -> Result<(), DemoError> {
        self.writer.finish().map_err(|e| DemoError::Mcap {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        Ok(())
    }
}

/// Runs `episodes` episodes of the configured expert from initial states drawn from `seed`,
/// writing them to `out` if given, and calls `progress` after each episode.
pub fn record(
    config: &DemoSetup<'_>,
    episodes: usize,
    seed: u64,
    out: Option<&Path>,
    mut progress: impl FnMut(&EpisodeSummary),
) -> Result<DemoReport, DemoError> {
    let task = Task::new(config.task.clone());
    let partial = match out {
        Some(path) => {
            let dir = path
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            if !dir.is_dir() {
                return Err(DemoError::NoOutputDir(dir.to_path_buf()));
            }
            let mut name = path.file_name().unwrap_or_default().to_os_string();
            name.push(".partial");
            Some(path.with_file_name(name))
        }
        None => None,
    };
    let meta = BTreeMap::from([
        ("task".to_string(), task.name().to_string()),
        (
            "expert".to_string(),
            format!("{:?}", config.expert.kind).to_lowercase(),
        ),
        ("noise".to_string(), config.expert.noise.to_string()),
        ("seed".to_string(), seed.to_string()),
        ("episodes".to_string(), episodes.to_string()),
        ("obs_dim".to_string(), task.obs_dim().to_string()),
        ("act_dim".to_string(), task.act_dim().to_string()),
        ("obs_names".to_string(), task.obs_names().join(",")),
        ("config".to_string(), config.snapshot.clone()),
    ]);
    let mut writer = partial
        .as_deref()
        .map(|p| DemoWriter::create(p, meta))
        .transpose()?;
    let arm = SimArm::from_config(config.sim.clone(), task.scene())?;
    let mut runner = EpisodeRunner::new(arm, task.clone())?;
    let mut expert = Expert::new(task, config.expert.clone(), seed);
    let root = Rng::new(seed);
    let mut summaries = Vec::with_capacity(episodes);
    let mut failed: Option<DemoError> = None;
    for episode in 0..episodes as u64 {
        let mut rng = root.fork(episode);
        let mut on_step = |s: &Step| {
            if let (Some(w), None) = (writer.as_mut(), failed.as_ref()) {
                let json = serde_json::to_vec(&DemoStepRef::from(s)).expect("step serializes");
                if let Err(e) = w.write(w.step_channel, s.time, &json) {
                    failed = Some(e);
                }
            }
        };
        let summary = runner.run(episode, &mut expert, &mut rng, &mut on_step)?;
        if let Some(e) = failed.take() {
            return Err(e);
        }
        if let Some(w) = writer.as_mut() {
            let json =
                serde_json::to_vec(&DemoEpisode::from(&summary)).expect("episode serializes");
            let time = runner.driver.read().map(|s| s.time).unwrap_or_default();
            w.write(w.episode_channel, time, &json)?;
        }
        progress(&summary);
        summaries.push(summary);
    }
    if let (Some(w), Some(partial), Some(out)) = (writer, partial, out) {
        w.finish()?;
        std::fs::rename(&partial, out).map_err(|error| DemoError::Io {
            path: out.to_path_buf(),
            error,
        })?;
    }
    Ok(DemoReport {
        episodes: summaries,
    })
}

/// Borrowing twin of [`DemoStep`] for writing without copies.
#[derive(Serialize)]
struct DemoStepRef<'a> {
    episode: u64,
    step: usize,
    time: f64,
    obs: &'a [f64],
    action: &'a [f64],
    reward: f64,
    next_obs: &'a [f64],
    done: bool,
    success: bool,
}

impl<'a> From<&Step<'a>> for DemoStepRef<'a> {
    fn from(s: &Step<'a>) -> Self {
        Self {
            episode: s.episode,
            step: s.step,
            time: s.time,
            obs: s.obs,
            action: s.action,
            reward: s.reward,
            next_obs: s.next_obs,
            done: s.done,
            success: s.success,
        }
    }
}

/// A demonstration file read back.
#[derive(Debug, Clone)]
pub struct Demos {
    /// The `advice.demo` metadata.
    pub meta: BTreeMap<String, String>,
    /// Every step, in order.
    pub steps: Vec<DemoStep>,
    /// Every episode record.
    pub episodes: Vec<DemoEpisode>,
}

/// Reads and checks a demonstration file: it must have steps, consistent dimensions and only
/// finite numbers.
pub fn read(path: &Path) -> Result<Demos, DemoError> {
    let invalid = |message: String| DemoError::Invalid {
        path: path.to_path_buf(),
        message,
    };
    let bytes = std::fs::read(path).map_err(|error| DemoError::Io {
        path: path.to_path_buf(),
        error,
    })?;
    let mcap_err = |e: mcap::McapError| DemoError::Mcap {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let summary = mcap::Summary::read(&bytes)
        .map_err(mcap_err)?
        .ok_or_else(|| {
            invalid("no summary section: the file is truncated (its writer did not finish)".into())
        })?;
    let mut meta = BTreeMap::new();
    for index in &summary.metadata_indexes {
        let m = mcap::read::metadata(&bytes, index).map_err(mcap_err)?;
        if m.name == META_NAME {
            meta = m.metadata;
        }
    }
    if meta.is_empty() {
        return Err(invalid(format!(
            "no `{META_NAME}` metadata: not a demonstration file"
        )));
    }
    let (mut steps, mut episodes) = (Vec::new(), Vec::new());
    for message in mcap::MessageStream::new(&bytes).map_err(mcap_err)? {
        let message = message.map_err(mcap_err)?;
        let topic = message.channel.topic.as_str();
        let at =
            |e: serde_json::Error| invalid(format!("message {} on {topic}: {e}", message.sequence));
        match topic {
            STEP_TOPIC => {
                steps.push(serde_json::from_slice::<DemoStep>(&message.data).map_err(at)?)
            }
            EPISODE_TOPIC => {
                episodes.push(serde_json::from_slice::<DemoEpisode>(&message.data).map_err(at)?)
            }
            _ => {}
        }
    }
    if steps.is_empty() {
        return Err(invalid("holds no demonstration steps".into()));
    }
    let (n, m) = (steps[0].obs.len(), steps[0].action.len());
    for s in &steps {
        if s.obs.len() != n || s.next_obs.len() != n || s.action.len() != m {
            return Err(invalid(format!(
                "episode {} step {}: dimensions differ from the first step ({n} obs, {m} actions)",
                s.episode, s.step
            )));
        }
        let finite = s
            .obs
            .iter()
            .chain(&s.next_obs)
            .chain(&s.action)
            .all(|x| x.is_finite())
            && s.reward.is_finite();
        if !finite {
            return Err(invalid(format!(
                "episode {} step {}: non-finite value",
                s.episode, s.step
            )));
        }
    }
    Ok(Demos {
        meta,
        steps,
        episodes,
    })
}
