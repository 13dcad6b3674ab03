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
        let channels = crate::proto::add_channels(
            &mut writer,
            &[(STEP_TOPIC, "DemoStep"), (EPISODE_TOPIC, "Episode")],
        )
        .map_err(mcap_err)?;
        let (step_channel, episode_channel) = (channels[STEP_TOPIC], channels[EPISODE_TOPIC]);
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
    let task = Task::new(config.expert.demo_task(config.task));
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
                let mut buf = Vec::with_capacity(64 + 16 * (s.obs.len() + s.action.len()));
                crate::proto::Enc(&mut buf)
                    .u64(1, s.episode)
                    .u64(2, s.step as u64)
                    .f64(3, s.time)
                    .f64s(4, s.obs)
                    .f64s(5, s.action)
                    .f64(6, s.reward)
                    .f64s(7, s.next_obs)
                    .bool(8, s.done)
                    .bool(9, s.success);
                if let Err(e) = w.write(w.step_channel, s.time, &buf) {
                    failed = Some(e);
                }
            }
        };
        let summary = runner.run(episode, &mut expert, &mut rng, &mut on_step)?;
        if let Some(e) = failed.take() {
            return Err(e);
        }
        if let Some(w) = writer.as_mut() {
            let mut buf = Vec::with_capacity(64);
            let mut e = crate::proto::Enc(&mut buf);
            e.u64(1, summary.episode)
                .f64(2, summary.ret)
                .bool(3, summary.success)
                .u64(4, summary.length as u64);
            if let Some(first) = summary.first_success {
                e.u64(5, first as u64);
            }
            let time = runner.driver.read().map(|s| s.time).unwrap_or_default();
            w.write(w.episode_channel, time, &buf)?;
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

impl Demos {
    /// The numbers of the episodes that reach the goal (at any step).
    fn successful_episodes(&self) -> std::collections::BTreeSet<u64> {
        self.episodes
            .iter()
            .filter(|e| e.success || e.first_success.is_some())
            .map(|e| e.episode)
            .collect()
    }

    /// The demonstrations of the episodes that reach the goal (at any step), with their
    /// episode records; the others are left out. What a potential learns from a demonstrator
    /// that fails most of its episodes is mostly how it fails.
    pub fn successful(&self) -> Demos {
        let kept = self.successful_episodes();
        Demos {
            meta: self.meta.clone(),
            steps: self
                .steps
                .iter()
                .filter(|s| kept.contains(&s.episode))
                .cloned()
                .collect(),
            episodes: self
                .episodes
                .iter()
                .filter(|e| kept.contains(&e.episode))
                .cloned()
                .collect(),
        }
    }

    /// The same demonstrations with the steps of the episodes that reach the goal (at any
    /// step) repeated a whole number of times, the least that makes them at least `share` of
    /// all steps, and that number. The copies follow the original steps, in order; the
    /// episode records are unchanged. Where they already make `share`, or none reaches the
    /// goal, nothing is repeated (1). A potential is a density of the pairs it is fitted to:
    /// this weights the demonstrators' successes in it without leaving the failed ones out.
    pub fn successful_weighted(&self, share: f64) -> (Demos, usize) {
        let kept = self.successful_episodes();
        let good = self
            .steps
            .iter()
            .filter(|s| kept.contains(&s.episode))
            .count();
        let other = self.steps.len() - good;
        let repeat = if good == 0 || good as f64 >= share * self.steps.len() as f64 {
            1
        } else {
            // The least k with k * good >= share * (k * good + other).
            (share * other as f64 / ((1.0 - share) * good as f64))
                .ceil()
                .max(1.0) as usize
        };
        let mut steps = self.steps.clone();
        for _ in 1..repeat {
            steps.extend(
                self.steps
                    .iter()
                    .filter(|s| kept.contains(&s.episode))
                    .cloned(),
            );
        }
        let weighted = Demos {
            meta: self.meta.clone(),
            steps,
            episodes: self.episodes.clone(),
        };
        (weighted, repeat)
    }

    /// The same demonstrations with at most `rest` steps of each episode kept after its first
    /// successful step (that step itself is kept): what an expert does once the task is done,
    /// at rest at the goal for the rest of its episode, is one state-action pair repeated, and
    /// where it is most of every episode it is most of what a potential learns. Episodes that
    /// never succeed are kept whole. The episode records are unchanged.
    pub fn rest_trimmed(&self, rest: usize) -> Demos {
        let first: BTreeMap<u64, usize> = self
            .episodes
            .iter()
            .filter_map(|e| e.first_success.map(|f| (e.episode, f)))
            .collect();
        let steps = self
            .steps
            .iter()
            .filter(|s| first.get(&s.episode).is_none_or(|&f| s.step <= f + rest))
            .cloned()
            .collect();
        Demos {
            meta: self.meta.clone(),
            steps,
            episodes: self.episodes.clone(),
        }
    }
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
    let mut decoders = crate::proto::Decoders::default();
    for message in mcap::MessageStream::new(&bytes).map_err(mcap_err)? {
        let message = message.map_err(mcap_err)?;
        let topic = message.channel.topic.as_str();
        if topic != STEP_TOPIC && topic != EPISODE_TOPIC {
            continue;
        }
        let at = |e: String| invalid(format!("message {} on {topic}: {e}", message.sequence));
        let decoder = decoders.of(&message.channel).map_err(at)?;
        // A file from before the protobuf encoding is JSON: the same fields.
        let value = decoder.decode(&message.data).map_err(at)?;
        let typed = |e: serde_json::Error| at(e.to_string());
        if topic == STEP_TOPIC {
            steps.push(serde_json::from_value::<DemoStep>(value).map_err(typed)?);
        } else {
            episodes.push(serde_json::from_value::<DemoEpisode>(value).map_err(typed)?);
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
