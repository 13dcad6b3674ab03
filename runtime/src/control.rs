//! `advice control`: the real-time process. A fixed-rate loop runs the current policy on the
//! arm through the safety filter, streams state and transitions over iceoryx2, swaps in new
//! weights at tick boundaries, and logs to MCAP through the writer thread.
//!
//! One tick: read the state; take validated weights if any arrived; on a policy tick finish
//! the previous step (reward, transition) and choose the next action; filter; command; account
//! for timing. Nothing on this path allocates, locks, or waits for the learner (lockstep
//! waiting, sim clock only, happens between episodes).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use advice_drivers::{ArmCommand, ArmDriver, SimArm};
use advice_policy::{Actor, Policy, RandomPolicy, Rng};
use crossbeam_channel::{Receiver, Sender};
use serde::Serialize;

use crate::config::{ClockKind, Config, InitialPolicy};
use crate::expert::Expert;
use crate::ipc::{ControlLink, EpisodeMsg, MAX_ACT, MAX_OBS, PolicyInbox};
use crate::log::{LogRecord, LogSender, LogWriter};
use crate::rt::{Clock, LoopStats, Phase, SafetyFilter, SimClock, WallClock, apply_realtime};
use crate::task::{Scenario, Task};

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
    /// A driver error before the loop ran.
    #[error("driver")]
    Driver(#[from] advice_drivers::DriverError),
    /// The task does not fit the transition message.
    #[error(
        "task observation/action ({0}/{1}) exceeds the transition message ({MAX_OBS}/{MAX_ACT})"
    )]
    TooBig(usize, usize),
}

/// What a control run came to (printed at the end, as text and as one JSON line).
#[derive(Debug, Clone, Default, Serialize)]
pub struct ControlSummary {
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
    /// Why the loop ended.
    pub stop_reason: String,
    /// Log files written.
    pub log_files: Vec<PathBuf>,
    /// Driver time at the end (s).
    pub driver_time: f64,
    /// Evaluations run.
    pub evaluations: Vec<EvalResult>,
}

/// One evaluation: the actor with small noise (`control.eval_noise`, no random actions) on
/// `control.eval_episodes` held-out initial states, after `train_episodes` training episodes.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize, PartialEq)]
pub struct EvalResult {
    /// Training episodes before this evaluation.
    pub train_episodes: u64,
    /// Training environment steps (policy steps) before this evaluation.
    pub env_steps: u64,
    /// Policy version evaluated (0: the initial policy).
    pub policy_version: u64,
    /// Evaluation episodes.
    pub episodes: u64,
    /// Fraction of evaluation episodes successful at their end.
    pub success_rate: f64,
    /// Mean return.
    pub return_mean: f64,
    /// Standard deviation of the return.
    pub return_std: f64,
    /// Every episode's return, in order.
    pub returns: Vec<f64>,
}

impl EvalResult {
    /// Whether this evaluation is better than `other`: a higher success rate, or the same and
    /// a higher mean return. The best of a run is the first that no later one beats.
    pub fn beats(&self, other: &EvalResult) -> bool {
        (self.success_rate, self.return_mean) > (other.success_rate, other.return_mean)
    }
}

/// An evaluation in progress.
struct EvalBlock {
    result: EvalResult,
    successes: u64,
}

/// The policy acting now: an enum at the edge, no `dyn` on the control path.
enum ActivePolicy {
    Hold,
    Random(RandomPolicy),
    Expert(Box<Expert>),
    Actor(Box<Actor>),
}

impl ActivePolicy {
    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        match self {
            Self::Hold => action.fill(0.0),
            Self::Random(p) => p.act(obs, action),
            Self::Expert(p) => p.act(obs, action),
            Self::Actor(p) => p.act(obs, action),
        }
    }
}

/// Validates blobs off the control path; the loop only receives ready actors.
fn spawn_policy_intake(
    run: String,
    obs_dim: usize,
    act_dim: usize,
    log: LogSender,
    stop: Arc<AtomicBool>,
    driver_time: Arc<AtomicU64>,
) -> Result<(Receiver<Box<Actor>>, Sender<ActivePolicy>), ControlError> {
    let inbox = PolicyInbox::create(&run)?;
    drop(inbox); // the service exists now; the thread opens its own ports
    let (ready_tx, ready_rx) = crossbeam_channel::bounded::<Box<Actor>>(4);
    let (dispose_tx, dispose_rx) = crossbeam_channel::bounded::<ActivePolicy>(16);
    std::thread::Builder::new()
        .name("advice-policy-intake".into())
        .spawn(move || {
            let Ok(inbox) = PolicyInbox::create(&run) else { return };
            let mut newest = 0u64;
            while !stop.load(Ordering::Relaxed) {
                while dispose_rx.try_recv().is_ok() {}
                match inbox.latest() {
                    Ok(Some(blob)) => {
                        let result = Actor::from_blob(&blob).and_then(|a| a.check_dims(obs_dim, act_dim).map(|_| a));
                        let (version, accepted, reason) = match result {
                            Ok(actor) if actor.version() > newest => {
                                newest = actor.version();
                                let v = actor.version();
                                let _ = ready_tx.try_send(Box::new(actor));
                                (v, true, String::new())
                            }
                            Ok(actor) => (actor.version(), false, format!("version {} is not newer than {newest}", actor.version())),
                            Err(e) => (0, false, e.to_string()),
                        };
                        if !accepted {
                            eprintln!("advice control: refused weights: {reason}; the current policy keeps acting");
                        }
                        let time = f64::from_bits(driver_time.load(Ordering::Relaxed));
                        log.send(LogRecord::Policy { time, version, accepted, reason });
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(1)),
                    Err(e) => {
                        eprintln!("advice control: policy intake: {e}");
                        std::thread::sleep(Duration::from_millis(100));
                    }
                }
            }
        })
        .expect("spawn policy intake");
    Ok((ready_rx, dispose_tx))
}

/// Flag set by SIGINT and SIGTERM.
static TERMINATE: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    TERMINATE.store(true, Ordering::Relaxed);
}

/// Whether SIGINT or SIGTERM arrived.
pub fn terminate_requested() -> bool {
    TERMINATE.load(Ordering::Relaxed)
}

/// Makes SIGINT and SIGTERM request a clean stop.
pub fn install_signal_handlers() {
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

/// Runs `advice control` with `config` until its episode or time limit, or a signal.
pub fn run(config: &Config) -> Result<ControlSummary, ControlError> {
    match config.control.clock {
        ClockKind::Wall => run_with(config, WallClock::start()),
        ClockKind::Sim => run_with(config, SimClock::default()),
    }
}

fn run_with<C: Clock>(config: &Config, clock: C) -> Result<ControlSummary, ControlError> {
    let task = Task::new(config.task.clone());
    let (obs_dim, act_dim) = (task.obs_dim(), task.act_dim());
    if obs_dim > MAX_OBS || act_dim > MAX_ACT {
        return Err(ControlError::TooBig(obs_dim, act_dim));
    }
    let arm = SimArm::from_config(config.sim.clone(), task.scene())?;
    let chain = arm.chain().clone();
    let (log, writer) = if config.log.enabled {
        std::fs::create_dir_all(&config.control.log_dir).map_err(|e| crate::log::LogError::Io {
            path: PathBuf::from(&config.control.log_dir),
            message: e.to_string(),
        })?;
        let meta = BTreeMap::from([
            ("task".to_string(), task.name().to_string()),
            ("run".to_string(), config.control.run.clone()),
            ("config".to_string(), config.to_toml()),
        ]);
        let (tx, w) = LogWriter::start(
            &Path::new(&config.control.log_dir).join("control.mcap"),
            &config.log,
            meta,
            chain,
        )?;
        (tx, Some(w))
    } else {
        (LogSender::disabled(), None)
    };
    for warning in apply_realtime(&config.realtime) {
        eprintln!("advice control: warning: {warning}");
    }
    let stop_intake = Arc::new(AtomicBool::new(false));
    // The loop publishes its driver time here so the intake thread can time-stamp its records.
    let driver_time = Arc::new(AtomicU64::new(0.0f64.to_bits()));
    let (link, intake) = if config.control.ipc {
        (
            Some(ControlLink::create(&config.control.run)?),
            Some(spawn_policy_intake(
                config.control.run.clone(),
                obs_dim,
                act_dim,
                log.clone(),
                stop_intake.clone(),
                driver_time.clone(),
            )?),
        )
    } else {
        (None, None)
    };
    let mut control = Loop::new(config, task, arm, clock, link, log.clone(), intake)?;
    control.shared_time = Some(driver_time);
    let mut summary = control.run();
    stop_intake.store(true, Ordering::Relaxed);
    drop(control);
    summary.log_dropped = log.dropped();
    drop(log);
    if let Some(w) = writer {
        summary.log_files = w.finish()?;
    }
    Ok(summary)
}

struct Loop<'a, D, C> {
    config: &'a Config,
    task: Task,
    driver: D,
    clock: C,
    link: Option<ControlLink>,
    log: LogSender,
    ready: Option<Receiver<Box<Actor>>>,
    dispose: Option<Sender<ActivePolicy>>,
    policy: ActivePolicy,
    version: u64,
    safety: SafetyFilter,
    stats: LoopStats,
    summary: ControlSummary,
    rng: Rng,
    explore: Rng,
    obs: Vec<f64>,
    next_obs: Vec<f64>,
    action: Vec<f64>,
    desired: [f64; 6],
    /// Where the loop publishes its driver time for the intake thread.
    shared_time: Option<Arc<AtomicU64>>,
    /// The evaluation running now, if any.
    eval: Option<EvalBlock>,
    /// Initial states of evaluation episodes (the same held-out ones in every evaluation).
    eval_rng: Rng,
    /// Action noise during evaluation.
    eval_explore: Rng,
    /// The thread that writes the evaluation files, and its channel (closed by `finish`).
    files: Option<(Sender<FileJob>, std::thread::JoinHandle<()>)>,
}

/// A write to an evaluation file, done off the control thread.
enum FileJob {
    /// Append one line.
    Append { path: String, line: String },
    /// Replace the file's content: written beside it, then renamed over it.
    Replace { path: String, bytes: Vec<u8> },
}

/// Starts the thread that performs [`FileJob`]s in order, warning on stderr when one fails.
fn spawn_file_writer() -> (Sender<FileJob>, std::thread::JoinHandle<()>) {
    let (tx, rx) = crossbeam_channel::unbounded::<FileJob>();
    let thread = std::thread::Builder::new()
        .name("advice-eval-files".into())
        .spawn(move || {
            use std::io::Write;
            for job in rx {
                let (path, result) = match job {
                    FileJob::Append { path, line } => {
                        let r = std::fs::OpenOptions::new()
                            .create(true)
                            .append(true)
                            .open(&path)
                            .and_then(|mut f| writeln!(f, "{line}"));
                        (path, r)
                    }
                    FileJob::Replace { path, bytes } => {
                        let tmp = format!("{path}.part");
                        let r =
                            std::fs::write(&tmp, bytes).and_then(|()| std::fs::rename(&tmp, &path));
                        (path, r)
                    }
                };
                if let Err(e) = result {
                    eprintln!("advice control: warning: cannot write {path}: {e}");
                }
            }
        })
        .expect("spawn the evaluation file writer");
    (tx, thread)
}

impl<'a, D: ArmDriver + Scenario, C: Clock> Loop<'a, D, C> {
    fn new(
        config: &'a Config,
        task: Task,
        mut driver: D,
        clock: C,
        link: Option<ControlLink>,
        log: LogSender,
        intake: Option<(Receiver<Box<Actor>>, Sender<ActivePolicy>)>,
    ) -> Result<Self, ControlError> {
        driver.start()?;
        let policy = match config.control.initial_policy {
            InitialPolicy::Hold => ActivePolicy::Hold,
            InitialPolicy::Random => {
                ActivePolicy::Random(RandomPolicy::new(config.control.seed ^ 0x5eed))
            }
            InitialPolicy::Expert => ActivePolicy::Expert(Box::new(Expert::new(
                task.clone(),
                config.expert.clone(),
                config.control.seed,
            ))),
        };
        let (ready, dispose) = intake.map_or((None, None), |(r, d)| (Some(r), Some(d)));
        let (n, m) = (task.obs_dim(), task.act_dim());
        Ok(Self {
            config,
            safety: SafetyFilter::new(config.safety.clone(), driver.period()),
            task,
            driver,
            clock,
            link,
            log,
            ready,
            dispose,
            policy,
            version: 0,
            stats: LoopStats::default(),
            summary: ControlSummary::default(),
            rng: Rng::new(config.control.seed),
            explore: Rng::new(config.control.seed.wrapping_add(1)),
            obs: vec![0.0; n],
            next_obs: vec![0.0; n],
            action: vec![0.0; m],
            desired: [0.0; 6],
            shared_time: None,
            eval: None,
            eval_rng: Rng::new(config.control.seed ^ 0x00e7_a100_0000_0000),
            eval_explore: Rng::new(config.control.seed ^ 0x00e7_a200_0000_0000),
            files: None,
        })
    }

    /// Swaps in the newest validated actor, if one arrived. Tick boundary only.
    fn take_weights(&mut self) {
        let Some(ready) = &self.ready else { return };
        while let Ok(actor) = ready.try_recv() {
            self.version = actor.version();
            let old = std::mem::replace(&mut self.policy, ActivePolicy::Actor(actor));
            if let Some(d) = &self.dispose {
                let _ = d.try_send(old);
            }
            self.summary.policies_accepted += 1;
            self.log.send(LogRecord::Policy {
                time: self.clock.now(),
                version: self.version,
                accepted: true,
                reason: String::new(),
            });
        }
    }

    fn choose_action(&mut self, state: &advice_drivers::RobotState) {
        self.task.observe(state, &self.driver, &mut self.obs);
        self.policy.act(&self.obs, &mut self.action);
        if matches!(self.policy, ActivePolicy::Actor(_)) && self.eval.is_some() {
            let noise = self.config.control.eval_noise;
            self.action
                .iter_mut()
                .for_each(|a| *a = (*a + noise * self.eval_explore.normal()).clamp(-1.0, 1.0));
        } else if matches!(self.policy, ActivePolicy::Actor(_)) {
            let c = &self.config.control;
            if self.explore.uniform() < c.random_action_probability {
                self.action
                    .iter_mut()
                    .for_each(|a| *a = self.explore.range(-1.0, 1.0));
            } else {
                self.action.iter_mut().for_each(|a| {
                    *a = (*a + c.exploration_noise * self.explore.normal()).clamp(-1.0, 1.0)
                });
            }
        }
        let (arm, gripper) = self.task.command(&self.action, state);
        if let ArmCommand::CartesianVelocity(t) = arm {
            self.desired = t;
        }
        if let Some(g) = gripper {
            let _ = self.driver.gripper(&g);
        }
    }

    /// Ends a policy step: reward, transition, and the episode if it was the last step.
    fn finish_step(
        &mut self,
        state: &advice_drivers::RobotState,
        episode: u64,
        step: usize,
        ret: &mut f64,
        first_success: &mut i32,
    ) -> bool {
        self.task.observe(state, &self.driver, &mut self.next_obs);
        let outcome = self.task.outcome(state, &self.driver);
        let done = step + 1 == self.task.config.episode_steps;
        *ret += outcome.reward;
        if outcome.success && *first_success < 0 {
            *first_success = step as i32 + 1;
        }
        if let Some(block) = &mut self.eval {
            // Evaluation trains nothing: no transition, no episode to the learner.
            if done {
                block.result.returns.push(*ret);
                block.successes += u64::from(outcome.success);
            }
            return done;
        }
        let fill = |m: &mut crate::ipc::TransitionMsg| {
            m.episode = episode;
            m.policy_version = self.version;
            m.time = state.time;
            m.step = step as u32;
            m.obs_dim = self.obs.len() as u32;
            m.act_dim = self.action.len() as u32;
            m.done = u8::from(done);
            m.success = u8::from(outcome.success);
            m.reward = outcome.reward;
            m.obs[..self.obs.len()].copy_from_slice(&self.obs);
            m.action[..self.action.len()].copy_from_slice(&self.action);
            m.next_obs[..self.next_obs.len()].copy_from_slice(&self.next_obs);
        };
        let mut msg = crate::ipc::TransitionMsg::default();
        fill(&mut msg);
        msg.seq = match &mut self.link {
            Some(link) => link.publish_transition(fill),
            None => self.summary.transitions_published + 1,
        };
        self.summary.transitions_published += 1;
        self.log.send(LogRecord::Transition {
            time: state.time,
            msg,
        });
        if done {
            let record = EpisodeMsg {
                seq: 0,
                episode,
                policy_version: self.version,
                ret: *ret,
                length: (step + 1) as u32,
                first_success: *first_success,
                success: u8::from(outcome.success),
            };
            if let Some(link) = &mut self.link {
                link.publish_episode(record);
            }
            self.log.send(LogRecord::Episode {
                time: state.time,
                msg: EpisodeMsg {
                    seq: self.summary.episodes + 1,
                    ..record
                },
            });
            self.summary.episodes += 1;
            self.summary.successes += u64::from(outcome.success);
        }
        done
    }

    fn eval_finished(&self) -> bool {
        self.eval
            .as_ref()
            .is_some_and(|b| b.result.returns.len() as u64 >= self.config.control.eval_episodes)
    }

    /// Ends the evaluation: to stdout (one JSON line), the log, and `control.eval_file`.
    fn report_eval(&mut self, time: f64) {
        let Some(block) = self.eval.take() else {
            return;
        };
        let mut r = block.result;
        let n = r.returns.len().max(1) as f64;
        r.episodes = r.returns.len() as u64;
        r.success_rate = block.successes as f64 / n;
        (r.return_mean, r.return_std) = crate::mean_std(&r.returns);
        if let Ok(line) = serde_json::to_string(&serde_json::json!({ "eval": &r })) {
            println!("{line}");
        }
        let file = &self.config.control.eval_file;
        if !file.is_empty() {
            self.write_file(FileJob::Append {
                path: file.clone(),
                line: serde_json::to_string(&r).unwrap_or_default(),
            });
        }
        self.keep_if_best(&r);
        self.log.send(LogRecord::Eval {
            time,
            result: r.clone(),
        });
        self.summary.evaluations.push(r);
    }

    /// Hands `job` to the file writer thread (started on first use).
    fn write_file(&mut self, job: FileJob) {
        let (tx, _) = self.files.get_or_insert_with(spawn_file_writer);
        let _ = tx.send(job);
    }

    /// Writes the acting actor to `control.eval_best_file` if `r` beats every evaluation
    /// before it (success rate, then return): written beside it and renamed over it, so the
    /// file always holds a whole blob.
    fn keep_if_best(&mut self, r: &EvalResult) {
        let file = &self.config.control.eval_best_file;
        let ActivePolicy::Actor(actor) = &self.policy else {
            return;
        };
        if file.is_empty() || !self.summary.evaluations.iter().all(|e| r.beats(e)) {
            return;
        }
        let job = FileJob::Replace {
            path: file.clone(),
            bytes: actor.weights().to_blob(),
        };
        self.write_file(job);
    }

    /// Lockstep: waits (sim clock only) until weights newer than `since` arrive.
    fn wait_for_weights(&mut self, since: u64) -> bool {
        let timeout = Duration::from_secs_f64(self.config.control.lockstep_timeout);
        let start = Instant::now();
        while self.version <= since {
            if start.elapsed() > timeout || TERMINATE.load(Ordering::Relaxed) {
                return false;
            }
            std::thread::sleep(Duration::from_micros(200));
            self.take_weights();
        }
        true
    }

    fn log_timing(&self, time: f64) {
        let s = &self.stats;
        let us = |x: f64| x * 1e6;
        self.log.send(LogRecord::Timing {
            time,
            figures: [
                s.ticks as f64,
                s.missed as f64,
                us(s.jitter.quantile(0.5)),
                us(s.jitter.quantile(0.99)),
                us(s.jitter.max()),
                us(s.compute.quantile(0.5)),
                us(s.compute.quantile(0.99)),
                s.worst_consecutive as f64,
                self.log.dropped() as f64,
            ],
        });
    }

    fn run(&mut self) -> ControlSummary {
        let c = &self.config.control;
        let period = self.driver.period();
        let steps_per_policy = self.task.config.policy_period as u64;
        let mut episode = 0u64;
        let mut step = 0usize;
        let mut ret = 0.0;
        let mut first_success = -1;
        let mut tick = 0u64;
        let mut stopping: Option<String> = None;
        let mut lockstep_since = 0u64;
        let mut settle = 0u32;
        if let Err(e) = self.task.reset(&mut self.driver, &mut self.rng.fork(0)) {
            self.summary.stop_reason = format!("reset failed: {e}");
            return self.finish();
        }
        let mut deadline = self.clock.now();
        let mut last_start: Option<f64> = None;
        loop {
            self.clock.sleep_until(deadline);
            let start = self.clock.now();
            let mut work = Instant::now();
            let state = match self.driver.read() {
                Ok(s) => s,
                Err(e) => {
                    self.summary.stop_reason = format!("lost the driver: {e}");
                    break;
                }
            };
            if stopping.is_none() && self.eval.is_none() {
                // Stopping: the arm ramps to rest on no policy, so no new one is taken; an
                // evaluation judges one policy, so the newest waits until it ends.
                self.take_weights();
            }
            if stopping.is_none() {
                if TERMINATE.load(Ordering::Relaxed) {
                    stopping = Some("signal".into());
                } else if c.duration > 0.0 && state.time >= c.duration {
                    stopping = Some("duration reached".into());
                }
                if stopping.is_some() {
                    self.safety.stop();
                }
            }
            if stopping.is_none() && tick.is_multiple_of(steps_per_policy) {
                let mut new_episode = false;
                let mut trained = false;
                if tick > 0 && self.finish_step(&state, episode, step, &mut ret, &mut first_success)
                {
                    trained = self.eval.is_none();
                    if trained {
                        episode += 1;
                    }
                    (step, ret, first_success) = (0, 0.0, -1);
                    new_episode = true;
                } else if tick > 0 {
                    step += 1;
                }
                let training_done = c.episodes > 0 && episode >= c.episodes;
                let eval_due = trained
                    && c.eval_every > 0
                    && (episode.is_multiple_of(c.eval_every) || training_done);
                if new_episode && !trained && self.eval_finished() {
                    self.report_eval(state.time);
                }
                if new_episode && trained {
                    // After the last episode only an evaluation waits for the last policy.
                    if c.lockstep_episodes > 0
                        && !self.clock.is_wall()
                        && ((episode.is_multiple_of(c.lockstep_episodes) && !training_done)
                            || eval_due)
                    {
                        if !self.wait_for_weights(lockstep_since) {
                            stopping = Some("lockstep: no newer weights in time".into());
                            self.safety.stop();
                        }
                        // Waiting for the learner is not the tick's work.
                        work = Instant::now();
                        lockstep_since = self.version;
                    }
                    if eval_due && stopping.is_none() {
                        self.eval = Some(EvalBlock {
                            result: EvalResult {
                                train_episodes: episode,
                                env_steps: episode * self.task.config.episode_steps as u64,
                                policy_version: self.version,
                                ..EvalResult::default()
                            },
                            successes: 0,
                        });
                    }
                }
                if new_episode && stopping.is_none() && self.eval.is_none() && training_done {
                    stopping = Some("episode count reached".into());
                    self.safety.stop();
                } else if new_episode && stopping.is_none() {
                    let mut rng = match &self.eval {
                        Some(b) => self.eval_rng.fork(b.result.returns.len() as u64),
                        None => self.rng.fork(episode),
                    };
                    if let Err(e) = self.task.reset(&mut self.driver, &mut rng) {
                        self.summary.stop_reason = format!("reset failed: {e}");
                        break;
                    }
                    self.safety = SafetyFilter::new(self.config.safety.clone(), period);
                }
                if stopping.is_none() {
                    let state = if new_episode {
                        self.driver.read().unwrap_or(state)
                    } else {
                        state
                    };
                    self.choose_action(&state);
                    self.log.send(LogRecord::Command {
                        time: state.time,
                        desired: self.desired,
                        filtered: self.safety.velocity(),
                    });
                }
            }
            let (twist, _) = self.safety.filter(&self.desired, &state.ee_position);
            if let Err(e) = self.driver.command(&ArmCommand::CartesianVelocity(twist)) {
                self.summary.stop_reason = format!("lost the driver: {e}");
                break;
            }
            if let Some(link) = &mut self.link {
                link.publish_state(tick, &state);
            }
            self.log.send(LogRecord::State { tick, state });
            if let Some(t) = &self.shared_time {
                t.store(state.time.to_bits(), Ordering::Relaxed);
            }
            let end = self.clock.now();
            deadline += period;
            self.stats.tick(
                start - (deadline - period),
                work.elapsed().as_secs_f64(),
                last_start.map(|l| start - l),
                end - deadline,
            );
            last_start = Some(start);
            tick += 1;
            if tick.is_multiple_of(1000) {
                self.log_timing(state.time);
            }
            if self.stats.consecutive_missed >= c.max_consecutive_misses && stopping.is_none() {
                stopping = Some(format!(
                    "{} consecutive missed deadlines",
                    self.stats.consecutive_missed
                ));
                self.safety.stop();
            }
            // After the ramp, hold zero until the arm has come to rest (at most 0.5 s).
            if stopping.is_some() && self.safety.phase() == Phase::Stopped {
                settle += 1;
                let speed = state.ee_velocity.iter().map(|v| v * v).sum::<f64>().sqrt();
                if speed < 1e-3 || settle as f64 * period > 0.5 {
                    self.summary.stop_reason = stopping.take().unwrap_or_default();
                    break;
                }
            }
        }
        self.summary.driver_time = self.driver.read().map(|s| s.time).unwrap_or_default();
        let _ = self.driver.stop();
        self.log_timing(self.summary.driver_time);
        self.finish()
    }

    fn finish(&mut self) -> ControlSummary {
        if let Some((tx, thread)) = self.files.take() {
            drop(tx);
            let _ = thread.join();
        }
        let s = &self.stats;
        let us = |x: f64| (x * 1e7).round() / 10.0;
        self.summary.ticks = s.ticks;
        self.summary.missed_deadlines = s.missed;
        self.summary.worst_consecutive_missed = s.worst_consecutive;
        self.summary.jitter_us = [
            us(s.jitter.quantile(0.5)),
            us(s.jitter.quantile(0.99)),
            us(s.jitter.quantile(0.999)),
            us(s.jitter.max()),
        ];
        self.summary.compute_us = [
            us(s.compute.quantile(0.5)),
            us(s.compute.quantile(0.99)),
            us(s.compute.max()),
        ];
        self.summary.interval_us = [
            us(s.interval.quantile(0.5)),
            us(s.interval.quantile(0.99)),
            us(s.interval.max()),
        ];
        self.summary.ipc_send_errors = self.link.as_ref().map_or(0, |l| l.send_errors);
        self.summary.policy_version = self.version;
        self.summary.safety_rejected = self.safety.rejected;
        self.summary.clone()
    }
}
