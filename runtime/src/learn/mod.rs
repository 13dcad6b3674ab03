//! `advice learn`: the learner process. It subscribes to the transitions of `advice control`
//! (iceoryx2), fills a replay buffer, runs TD3 updates after every episode, and publishes the
//! actor as a weight blob (a new version after every episode, so a lockstep control process
//! can go on). Metrics go to stdout as JSON lines, namespaced (`losses/critic`, ...).

use std::path::Path;
use std::time::{Duration, Instant};

use advice_policy::Rng;
use advice_policy::replay::{NStep, ReplayBuffer};
use advice_policy::td3::{Td3, Td3Config, UpdateStats};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

pub mod potential;

use crate::ipc::{EpisodeMsg, LearnerClient};
use crate::tasks::{Task, TaskConfig};

/// What the learner runs on: the task (its observation and action sizes), the `[learn]`
/// section, and the run whose streams it attaches to.
#[derive(Debug, Clone, Copy)]
pub struct LearnSetup<'a> {
    /// The task.
    pub task: &'a TaskConfig,
    /// The learner's section.
    pub learn: &'a LearnConfig,
    /// The run name (`control.run`).
    pub run: &'a str,
    /// The CPU the control loop is pinned to on this machine (`realtime.cpu`; -1: none). The
    /// learner keeps all its threads off it, so its update bursts never share the loop's core.
    pub loop_cpu: i32,
}

/// The actor id the demonstrations' transitions are folded under (`learn.demo_replay`): no
/// control process has it, so their n-step rows never join a live actor's.
const DEMO_ACTOR: u32 = u32::MAX;

/// The `[learn]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnConfig {
    /// TD3 hyperparameters.
    pub td3: Td3Config,
    /// The GAIL baseline's discriminator.
    pub gail: advice_policy::gail::GailConfig,
    /// Transitions in the buffer before updates start.
    pub warmup: usize,
    /// Updates after every episode (ref: 40 updates per 4 episodes).
    pub updates_per_episode: usize,
    /// Replay buffer capacity.
    pub replay_capacity: usize,
    /// Stop after this many episodes received (0: no limit).
    pub episodes: u64,
    /// Stop when no data arrived for this many seconds.
    pub idle_timeout: f64,
    /// A trained potential (`advice potential --out`): its `potential.safetensors` shapes the
    /// reward. Empty: no shaping (plain TD3).
    pub potential: String,
    /// A demonstration MCAP whose states join every actor batch. Empty: none.
    pub demos: String,
    /// Also put the demonstrations' transitions, with the task's rewards they were recorded
    /// with, into the replay buffer (kept for the whole run; the statistics the networks see
    /// through are not counted twice). Off-policy data, not a constraint: the critic learns
    /// the value of the demonstrated paths, and rewarded ones, from the first update.
    #[serde(default)]
    pub demo_replay: bool,
    /// Steps of each demonstration whose states join the actor batches (and its pretraining)
    /// kept after the episode's first success, as `potential.rest_steps` for the potential's
    /// pairs. The replayed transitions (`demo_replay`) are kept whole. -1: every step.
    #[serde(default = "potential::every_step")]
    pub demo_rest_steps: i64,
    /// The learner's own MCAP log of its metrics (`/learn/metrics`). Empty: none. An existing
    /// file is kept: a restarted learner writes `<stem>.1.mcap`, `<stem>.2.mcap`, ...
    pub log_file: String,
    /// TD3 checkpoint (safetensors) written every `checkpoint_every` episodes and at the end;
    /// `advice learn --resume` starts from it. Empty: none.
    pub checkpoint: String,
    /// Episodes between checkpoints.
    pub checkpoint_every: u64,
}

/// `path`, or the first `<stem>.<n>.<ext>` beside it that does not exist yet.
fn fresh_path(path: &Path) -> std::path::PathBuf {
    if !path.exists() {
        return path.to_path_buf();
    }
    let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("log");
    let ext = path.extension().and_then(|s| s.to_str()).unwrap_or("mcap");
    (1..)
        .map(|n| path.with_file_name(format!("{stem}.{n}.{ext}")))
        .find(|p| !p.exists())
        .expect("some free name")
}

/// The learner's metrics log: one `advice.LearnMetrics` message per episode on
/// `/learn/metrics`, written unchunked and flushed at once, so a killed learner loses nothing it
/// printed. (A chunk closed after each message would do the same, but the writer keeps an index
/// entry per chunk for the file's summary: about 0.7 kB of memory per episode, the learner's
/// only growth.)
struct MetricsLog {
    writer: mcap::Writer<std::io::BufWriter<std::fs::File>>,
    channel: u16,
    sequence: u32,
    buf: Vec<u8>,
}

impl MetricsLog {
    fn create(path: &Path) -> Result<Self> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let file =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = mcap::WriteOptions::new()
            .use_chunks(false)
            .library("advice")
            .create(std::io::BufWriter::new(file))?;
        let channels =
            crate::proto::add_channels(&mut writer, &[("/learn/metrics", "LearnMetrics")])?;
        Ok(Self {
            writer,
            channel: channels["/learn/metrics"],
            sequence: 0,
            buf: Vec::with_capacity(512),
        })
    }

    /// Writes the metrics line `m` (the JSON the learner prints) as an `advice.LearnMetrics`.
    fn write(&mut self, time: f64, m: &serde_json::Value) -> Result<()> {
        self.sequence += 1;
        let t = (time.max(0.0) * 1e9) as u64;
        let header = mcap::records::MessageHeader {
            channel_id: self.channel,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        let n = |k: &str| m[k].as_f64().unwrap_or(f64::NAN);
        let u = |k: &str| m[k].as_u64().unwrap_or(0);
        self.buf.clear();
        crate::proto::Enc(&mut self.buf)
            .u64(1, u("episode"))
            .msg(2, |c| {
                c.f64(1, n("charts/return"))
                    .bool(2, m["charts/success"].as_bool().unwrap_or(false))
                    .f64(3, n("charts/q_mean"))
                    .f64(4, n("charts/phi_mean"))
                    .f64(5, n("charts/shaping_mean"))
                    .u64(6, u("charts/updates"))
                    .u64(7, u("charts/updates_skipped"))
                    .f64(9, n("charts/updates_per_s"))
                    .u64(10, u("charts/replay"))
                    .u64(11, u("charts/policy_version"))
                    .u64(12, u("charts/transitions_missed"))
                    .u64(13, u("charts/actor"))
                    .u64(14, u("charts/actors"))
                    .u64(16, u("charts/transitions_refused"));
                if let Some(g) = m["charts/gail_reward_mean"].as_f64() {
                    c.f64(8, g);
                }
                let missed = &m["charts/transitions_missed_by_actor"];
                if let Some(by_actor) = m["charts/transitions_by_actor"].as_object() {
                    for (actor, received) in by_actor {
                        c.msg(15, |a| {
                            a.u64(1, actor.parse().unwrap_or(0))
                                .u64(2, received.as_u64().unwrap_or(0))
                                .u64(3, missed[actor].as_u64().unwrap_or(0));
                        });
                    }
                }
            })
            .msg(3, |l| {
                l.f64(1, n("losses/critic")).f64(2, n("losses/actor"));
                if let Some(d) = m["losses/discriminator"].as_f64() {
                    l.f64(3, d);
                }
            });
        self.writer.write_to_known_channel(&header, &self.buf)?;
        self.writer.flush()?;
        Ok(())
    }
}

/// How the learner starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start<'a> {
    /// From nothing (a new run).
    Fresh,
    /// A learner that died: the networks from `learn.checkpoint` (if `checkpoint`), the replay
    /// buffer from the control log in the folder.
    Restart {
        /// The control log's folder.
        logs: &'a Path,
        /// Whether to take the networks from the checkpoint.
        checkpoint: bool,
    },
    /// An interrupted lockstep run: every finished episode in the control log replayed through
    /// the same updates in the same order from the same seeds, so the learner ends exactly
    /// where the one that died would have been.
    Replay {
        /// The control log's folder.
        logs: &'a Path,
    },
}

/// The learner's state: networks, replay buffer, the sampling stream, the GAIL discriminator.
struct Learner<'a> {
    config: &'a LearnConfig,
    td3: Td3,
    buffer: ReplayBuffer,
    /// Each actor's stream folded into `learn.td3.n_step`-step rows before the buffer.
    folds: std::collections::BTreeMap<u32, NStep>,
    rng: Rng,
    gail: Option<advice_policy::gail::Gail>,
    potential: Option<potential::LoadedPotential>,
    demos: Option<advice_policy::td3::Demos>,
}

/// What one episode's training did.
#[derive(Debug, Default)]
struct EpisodeTraining {
    last: UpdateStats,
    updates: usize,
    disc_loss: Option<f32>,
    gail_reward: Option<f32>,
}

impl Learner<'_> {
    fn push(
        &mut self,
        actor: u32,
        obs: &[f64],
        action: &[f64],
        reward: f64,
        next_obs: &[f64],
        done: bool,
    ) {
        self.td3.norm.update(obs);
        self.td3.note_reward(reward);
        self.td3.note_step(actor, obs, action, reward, done);
        self.fold(actor, obs, action, reward, next_obs, done);
    }

    /// A transition into `actor`'s n-step fold and so into the replay buffer, without
    /// counting it in the observation statistics.
    fn fold(
        &mut self,
        actor: u32,
        obs: &[f64],
        action: &[f64],
        reward: f64,
        next_obs: &[f64],
        done: bool,
    ) {
        let td3 = &self.config.td3;
        self.folds
            .entry(actor)
            .or_insert_with(|| NStep::new(td3.n_step, td3.gamma))
            .push(obs, action, reward, next_obs, done, &mut self.buffer);
    }

    /// [`Learner::push`] of a transition received from a control process.
    fn push_msg(&mut self, t: &crate::ipc::TransitionMsg) {
        self.push(
            t.actor,
            t.obs(),
            t.action(),
            t.reward,
            t.next_obs(),
            t.done == 1,
        );
    }

    /// The training after an episode: the discriminator (GAIL), then the TD3 updates.
    fn train_episode(&mut self) -> EpisodeTraining {
        let l = self.config;
        let mut out = EpisodeTraining::default();
        if self.buffer.len() < l.warmup.max(1) {
            return out;
        }
        if let (Some(g), Some(d)) = (self.gail.as_mut(), self.demos.as_ref()) {
            let policy = self.buffer.sample(
                l.gail.batch_size * l.gail.steps_per_episode.max(1),
                &mut self.rng,
            );
            out.disc_loss = g.train(d, &policy.obs, &policy.action);
        }
        for _ in 0..l.updates_per_episode {
            let mut batch = self.buffer.sample(l.td3.batch_size, &mut self.rng);
            if let Some(g) = self.gail.as_ref() {
                // GAIL: the discriminator's reward instead of the task's.
                batch.reward = g.rewards(&batch.obs, &batch.action);
                out.gail_reward = Some(batch.reward.iter().sum::<f32>() / batch.size.max(1) as f32);
            }
            out.last = self.td3.update(
                &batch,
                self.potential
                    .as_ref()
                    .map(|p| p as &dyn advice_policy::td3::Potential),
                self.demos.as_ref(),
            );
            out.updates += 1;
        }
        out
    }
}

/// Checks incoming transitions against the task: a stream of another task or run (other
/// observation or action widths) is refused, counted per actor and named once on stdout,
/// while the other actors' transitions are taken as usual.
struct Intake {
    obs_dim: usize,
    act_dim: usize,
    /// Refused transitions per actor id.
    refused: std::collections::BTreeMap<u32, u64>,
}

impl Intake {
    fn accepts(&mut self, t: &crate::ipc::TransitionMsg) -> bool {
        if t.obs_dim as usize == self.obs_dim && t.act_dim as usize == self.act_dim {
            return true;
        }
        let count = self.refused.entry(t.actor).or_default();
        if *count == 0 {
            crate::say!(
                "{}",
                serde_json::json!({"refused": format!(
                    "transitions of actor {} have {} observations and {} actions, this task {} and {}: not taken (a control process of another task or run on this run's services?)",
                    t.actor, t.obs_dim, t.act_dim, self.obs_dim, self.act_dim
                )})
            );
        }
        *count += 1;
        false
    }
}

/// Rebuilds the replay buffer from the transitions in the MCAP logs under `dir`; returns the
/// transitions loaded and the newest policy version the control process accepted, so a
/// restarted learner publishes versions the control process takes.
fn load_logs(dir: &Path, learner: &mut Learner<'_>) -> Result<(usize, u64, u64)> {
    let (point, episodes) = crate::log::read_resume(dir, true)?;
    let mut n = 0;
    for e in &episodes {
        for (obs, action, reward, next_obs, done) in &e.transitions {
            if obs
                .iter()
                .chain(action)
                .chain(next_obs)
                .all(|x| x.is_finite())
                && reward.is_finite()
            {
                learner.push(0, obs, action, *reward, next_obs, *done);
                n += 1;
            }
        }
    }
    Ok((n, point.newest_version, point.trained))
}

/// Keeps the process's heap in one glibc arena. The learner's updates run on a thread pool,
/// and with an arena per thread the buffers its threads allocate and free grow the resident
/// memory by a few kB per episode without bound (measured: about 4 kB per peg2d episode, flat
/// with one arena); with one, what is freed is reused. Called before any thread starts.
fn one_malloc_arena() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets an allocator parameter; no memory is touched.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
    }
}

/// Runs the learner for `config` until its episode count, an idle timeout or a signal, from
/// `start`.
pub fn run(config: &LearnSetup<'_>, start: Start<'_>) -> Result<()> {
    one_malloc_arena();
    // Before the thread pool starts: its threads inherit this mask, and its size follows the
    // CPUs left (one on a 2-core machine whose other core runs the loop).
    crate::rt::reserve_loop_cpu(config.loop_cpu);
    crate::rt::keep_off_loop_cpu();
    let l = config.learn;
    let task = Task::new(config.task.clone());
    let (n, m) = (task.obs_dim(), task.act_dim());
    let mut td3 = Td3::new(l.td3.clone(), n, m);
    let resume = matches!(
        start,
        Start::Restart {
            checkpoint: true,
            ..
        }
    );
    if resume {
        anyhow::ensure!(
            !l.checkpoint.is_empty(),
            "--resume needs `learn.checkpoint` (the file to resume from)"
        );
        td3.restore(Path::new(&l.checkpoint))
            .with_context(|| format!("resuming from {}", l.checkpoint))?;
    }
    // Subscribe before the slow part (loading, pretraining), so nothing sent meanwhile is missed.
    let mut client = LearnerClient::attach(config.run)?;
    let potential = if l.potential.is_empty() {
        None
    } else {
        Some(
            potential::LoadedPotential::load(Path::new(&l.potential), n, m)
                .with_context(|| format!("loading the potential in {}", l.potential))?,
        )
    };
    let file = if l.demos.is_empty() {
        None
    } else {
        Some(crate::tasks::demo::read(Path::new(&l.demos))?)
    };
    let demos = file.as_ref().map(|f| {
        let (obs, actions, _, _) = potential::kept_arrays(f, l.demo_rest_steps);
        advice_policy::td3::Demos { obs, actions }
    });
    if l.demo_replay && file.is_none() {
        bail!("`learn.demo_replay = true` needs demonstrations (`learn.demos`)");
    }
    let mut learner = Learner {
        config: l,
        td3,
        buffer: ReplayBuffer::new(n, m, l.replay_capacity),
        folds: Default::default(),
        rng: Rng::new(l.td3.seed.wrapping_add(17)),
        gail: None,
        potential,
        demos,
    };
    if let Some(steps) = file.filter(|_| l.demo_replay).map(|f| f.steps) {
        let dims = (n, m);
        if let Some(s) = steps.iter().find(|s| (s.obs.len(), s.action.len()) != dims) {
            bail!(
                "{}: a demonstration step is {} -> {}, the task's transitions {} -> {}",
                l.demos,
                s.obs.len(),
                s.action.len(),
                dims.0,
                dims.1
            );
        }
        for s in &steps {
            learner.fold(DEMO_ACTOR, &s.obs, &s.action, s.reward, &s.next_obs, s.done);
        }
        crate::say!(
            "{}",
            serde_json::json!({"charts/demo_transitions": steps.len(), "charts/replay": learner.buffer.len()})
        );
    }
    let mut version = 0u64;
    let mut received = 0u64;
    if let Start::Restart { logs, .. } = start {
        let saved_norm = learner.td3.norm.clone();
        let saved_rewarded = learner.td3.rewarded;
        let (loaded, newest, logged_episodes) = load_logs(logs, &mut learner)?;
        received = logged_episodes;
        if resume {
            // The checkpoint's statistics are what its networks were trained through, and its
            // count of rewarded transitions already holds the logged ones it saw.
            learner.td3.norm = saved_norm;
            learner.td3.rewarded = saved_rewarded;
        }
        version = newest;
        learner.rng = Rng::new(l.td3.seed.wrapping_add(17 + received));
        crate::say!(
            "{}",
            serde_json::json!({"charts/replay_loaded": loaded, "charts/episodes_loaded": received, "charts/policy_version": version, "charts/updates": learner.td3.updates})
        );
    }
    if let Some(d) = learner.demos.as_ref().filter(|_| !resume) {
        // The demonstrations are observations of the same task: they seed the statistics the
        // networks see through (so a pretrained actor normalises as it will act).
        // (Unless a log already gave them: a restarted learner.)
        if learner.td3.norm.count() == 0.0 {
            for row in d.obs.chunks(n) {
                learner
                    .td3
                    .norm
                    .update(&row.iter().map(|&v| v as f64).collect::<Vec<_>>());
            }
        }
        if l.td3.pretrain_steps > 0 {
            let start = Instant::now();
            let loss = learner.td3.pretrain(
                learner
                    .potential
                    .as_ref()
                    .map(|p| p as &dyn advice_policy::td3::Potential),
                d,
            );
            crate::say!(
                "{}",
                serde_json::json!({"pretrain/steps": l.td3.pretrain_steps, "pretrain/loss": loss, "pretrain/seconds": start.elapsed().as_secs_f64()})
            );
        }
    }
    if l.gail.enabled {
        let d = learner
            .demos
            .as_ref()
            .context("`learn.gail.enabled` needs demonstrations (`learn.demos`)")?;
        learner.gail = Some(advice_policy::gail::Gail::new(l.gail.clone(), d, n, m));
    }
    // Episodes that came from the log, not from a control process.
    let mut replayed = 0;
    if let Start::Replay { logs } = start {
        let started = Instant::now();
        let (point, episodes) = crate::log::read_resume(logs, true)?;
        for e in &episodes {
            for (obs, action, reward, next_obs, done) in &e.transitions {
                learner.push(0, obs, action, *reward, next_obs, *done);
            }
            learner.train_episode();
            received += 1;
            version += 1;
        }
        replayed = received;
        // Versions the control process already took are not taken twice.
        version = version.max(point.newest_version);
        crate::say!(
            "{}",
            serde_json::json!({"charts/episodes_replayed": received, "charts/replay": learner.buffer.len(), "charts/policy_version": version, "charts/updates": learner.td3.updates, "charts/replay_seconds": started.elapsed().as_secs_f64()})
        );
    }
    let mut metrics_log = if l.log_file.is_empty() {
        None
    } else {
        Some(MetricsLog::create(&fresh_path(Path::new(&l.log_file)))?)
    };
    let started = Instant::now();
    if start != Start::Fresh {
        // A control process may be waiting (lockstep) for the episode this learner's
        // predecessor took but never answered: announce the actor at once.
        if matches!(start, Start::Restart { .. }) {
            version += 1;
        }
        client.publish_blob(&learner.td3.actor_blob(version))?;
    }
    let (mut transitions, mut episodes) = (Vec::new(), Vec::<EpisodeMsg>::new());
    let mut intake = Intake {
        obs_dim: n,
        act_dim: m,
        refused: Default::default(),
    };
    let mut last_data = Instant::now();
    while !crate::rt::terminate_requested() {
        client.wait(Duration::from_millis(50))?;
        transitions.clear();
        episodes.clear();
        if client.recv_transitions(&mut transitions)? + client.recv_episodes(&mut episodes)? > 0 {
            last_data = Instant::now();
        } else if last_data.elapsed().as_secs_f64() > l.idle_timeout {
            crate::say!("{{\"stop\": \"no data for {} s\"}}", l.idle_timeout);
            break;
        }
        for t in &transitions {
            if intake.accepts(t) {
                learner.push_msg(t);
            }
        }
        for e in &episodes {
            // Transitions of this episode may still be in flight: take them first.
            transitions.clear();
            client.recv_transitions(&mut transitions)?;
            for t in &transitions {
                if intake.accepts(t) {
                    learner.push_msg(t);
                }
            }
            if intake.refused.contains_key(&e.actor) {
                // An episode of a stream whose transitions were refused trains nothing.
                continue;
            }
            received += 1;
            let start = Instant::now();
            let done = learner.train_episode();
            version += 1;
            client.publish_blob(&learner.td3.actor_blob(version))?;
            let secs = start.elapsed().as_secs_f64();
            let last = &done.last;
            let metrics = serde_json::json!({
                "episode": e.episode,
                "charts/return": e.ret,
                "charts/success": e.success,
                "losses/critic": last.critic_loss,
                "losses/actor": last.actor_loss,
                "charts/q_mean": last.q_mean,
                "charts/phi_mean": last.phi_mean,
                "charts/shaping_mean": last.shaping_mean,
                "charts/targets_clipped": last.clipped_share,
                "charts/self_imitation_steps": learner.td3.own_successes.len(),
                "charts/self_imitation_episodes": learner.td3.own_successes.episodes(),
                "charts/self_imitation_kept": learner.td3.self_imitation_kept,
                "charts/updates": learner.td3.updates,
                "charts/updates_skipped": learner.td3.skipped,
                "charts/critic_weight": learner.td3.critic_weight(learner.potential.is_some()),
                "losses/discriminator": done.disc_loss,
                "charts/gail_reward_mean": learner.gail.as_ref().map(|_| done.gail_reward.unwrap_or(0.0)),
                "charts/updates_per_s": done.updates as f64 / secs.max(1e-9),
                "charts/replay": learner.buffer.len(),
                "charts/policy_version": version,
                "charts/transitions_missed": client.transition_seq.missed,
                "charts/actor": e.actor,
                "charts/actors": client.actors.len(),
                "charts/transitions_by_actor": client.actors.iter().map(|(a, [t, _])| (a.to_string(), serde_json::Value::from(t.received))).collect::<serde_json::Map<_, _>>(),
                "charts/transitions_missed_by_actor": client.actors.iter().map(|(a, [t, _])| (a.to_string(), serde_json::Value::from(t.missed))).collect::<serde_json::Map<_, _>>(),
                "charts/transitions_refused": intake.refused.values().sum::<u64>(),
            });
            crate::say!("{metrics}");
            if let Some(log) = metrics_log.as_mut() {
                log.write(started.elapsed().as_secs_f64(), &metrics)?;
            }
            if !l.checkpoint.is_empty() && received.is_multiple_of(l.checkpoint_every.max(1)) {
                save_checkpoint(&learner.td3, &l.checkpoint, version)?;
            }
        }
        // (A replay that reached the count still owes the control process its actor: it stays
        // until stopped, so the resumed control process can take it for the last evaluation.)
        if l.episodes > 0 && received >= l.episodes && received > replayed {
            break;
        }
    }
    if !l.checkpoint.is_empty() && received > 0 {
        save_checkpoint(&learner.td3, &l.checkpoint, version)?;
    }
    if let Some(mut log) = metrics_log {
        log.writer.finish()?;
    }
    Ok(())
}

fn save_checkpoint(td3: &Td3, path: &str, version: u64) -> Result<()> {
    let path = Path::new(path);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    td3.save(path, &[("policy_version", version.to_string())])
        .with_context(|| format!("writing the checkpoint {}", path.display()))
}
