//! The loop core: [`Loop::tick`] is one control period. Read the state; swap in new weights
//! if the schedule allows; on a policy tick end the step and choose the next action (at an
//! episode boundary the [`Schedule`] says what comes next); filter; command; publish; time.
//!
//! Real-time rules: no allocation, no lock, no I/O on the tick (records go to the log thread
//! through a bounded channel, evaluation files to their own thread). The only wait is the
//! lockstep wait for weights at an episode boundary, which the config allows with the
//! simulated clock only.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use advice_drivers::{ArmCommand, ArmDriver, RobotState};
use advice_policy::noise::add_gaussian;
use advice_policy::{Actor, RandomPolicy, Rng};
use crossbeam_channel::{Receiver, Sender};

use super::explore::Exploration;
use super::intake::ActivePolicy;
use super::report::EvalReporter;
use super::schedule::{Next, Schedule, ScheduleConfig};

/// Mixed into `control.seed` for the evaluation episodes' initial states (held out from
/// training; `advice log replay` draws them the same way).
pub const EVAL_STARTS_STREAM: u64 = 0x00e7_a100_0000_0000;
/// Mixed into `control.seed` for the evaluation action noise.
const EVAL_NOISE_STREAM: u64 = 0x00e7_a200_0000_0000;
use super::setup::{ControlConfig, ControlSetup, InitialPolicy};
use super::summary::{ControlError, ControlSummary};
use crate::ipc::{ControlLink, EpisodeMsg, TransitionMsg};
use crate::log::{LogRecord, LogSender, OnLogError};
use crate::rt::{Clock, LoopStats, Phase, SafetyConfig, SafetyFilter};
use crate::tasks::{EvalResult, Expert, Scenario, Task};

/// The episode being run: step index, return so far, first successful step.
#[derive(Debug, Clone, Copy)]
struct Episode {
    step: usize,
    ret: f64,
    first_success: i32,
}

impl Episode {
    const START: Self = Self {
        step: 0,
        ret: 0.0,
        first_success: -1,
    };
}

/// The control loop over a driver `D` and a clock `C`.
pub struct Loop<D, C> {
    config: ControlConfig,
    safety_config: SafetyConfig,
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
    schedule: Schedule,
    stats: LoopStats,
    summary: ControlSummary,
    episode: Episode,
    /// Ticks run, the next deadline and the last tick's start (clock seconds).
    tick: u64,
    deadline: f64,
    last_start: Option<f64>,
    rng: Rng,
    explore: Rng,
    /// The training episodes' random actions and action noise, drawn from `explore`.
    exploration: Exploration,
    obs: Vec<f64>,
    next_obs: Vec<f64>,
    action: Vec<f64>,
    desired: [f64; 6],
    /// Where the loop publishes its driver time for the intake thread.
    pub(super) shared_time: Option<Arc<AtomicU64>>,
    /// Initial states of evaluation episodes (the same held-out ones in every evaluation).
    eval_rng: Rng,
    /// Action noise during evaluation.
    eval_explore: Rng,
    reporter: EvalReporter,
    /// The driver's state stream paces the loop (FCI).
    robot_paced: bool,
    /// Sum and count of the robot's command success rate over ticks in motion.
    rate_sum: (f64, u64),
    /// Driver time at the first step of the episode running.
    episode_start: f64,
    /// Evaluation episodes logged.
    eval_logged: u64,
    /// Ticks between timing records.
    timing_every: u64,
    /// What a log that cannot be written does to the run.
    log_policy: OnLogError,
}

impl<D: ArmDriver + Scenario, C: Clock> Loop<D, C> {
    /// A loop over `driver` and `clock`, started (the driver's `start`), not yet run; `first`
    /// is the policy that acts first and its version ([`initial_policy`]).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        setup: &ControlSetup<'_>,
        task: Task,
        mut driver: D,
        clock: C,
        link: Option<ControlLink>,
        log: LogSender,
        intake: Option<(Receiver<Box<Actor>>, Sender<ActivePolicy>)>,
        (policy, version): (ActivePolicy, u64),
    ) -> Result<Self, ControlError> {
        driver.start()?;
        let c = setup.control;
        let (ready, dispose) = intake.map_or((None, None), |(r, d)| (Some(r), Some(d)));
        let (n, m) = (task.obs_dim(), task.act_dim());
        let robot_paced = driver.robot_paced();
        let schedule_config = ScheduleConfig {
            episodes: c.episodes,
            duration: c.duration,
            eval_every: c.eval_every,
            eval_episodes: c.eval_episodes,
            lockstep_episodes: if clock.is_wall() {
                0
            } else {
                c.lockstep_episodes
            },
            episode_steps: c.episode_steps(task.config.episode_steps, false) as u64,
        };
        let mut summary = ControlSummary::default();
        // A resumed run whose log holds a successful training episode explores as after it.
        let found = setup.resume.as_ref().is_some_and(|p| p.successes > 0);
        let mut explore = Rng::new(c.seed.wrapping_add(1));
        let mut eval_explore = Rng::new(c.seed ^ EVAL_NOISE_STREAM);
        let schedule = match &setup.resume {
            None => Schedule::new(schedule_config),
            Some(point) => {
                // The noise goes on as it would have; evaluations so far judge the next best.
                if let Some([train, eval]) = point.noise {
                    explore = Rng::from_state(train);
                    eval_explore = Rng::from_state(eval);
                }
                summary.evaluations = point.evaluations.iter().map(|e| e.result.clone()).collect();
                Schedule::resumed(schedule_config, point.trained, point.evaluated_at_end())
            }
        };
        Ok(Self {
            config: c.clone(),
            safety_config: setup.safety.clone(),
            safety: SafetyFilter::new(setup.safety.clone(), driver.period()),
            schedule,
            task,
            driver,
            clock,
            link,
            log,
            ready,
            dispose,
            policy,
            version,
            stats: LoopStats::default(),
            summary,
            episode: Episode::START,
            tick: 0,
            deadline: 0.0,
            last_start: None,
            rng: Rng::new(c.seed),
            explore,
            exploration: Exploration::new(
                m,
                c.exploration_noise,
                c.noise_correlation,
                c.random_action_probability,
                c.exploration_after_success,
                found,
            ),
            obs: vec![0.0; n],
            next_obs: vec![0.0; n],
            action: vec![0.0; m],
            desired: [0.0; 6],
            shared_time: None,
            eval_rng: Rng::new(c.seed ^ EVAL_STARTS_STREAM),
            eval_explore,
            reporter: EvalReporter::new(&c.eval_file, &c.eval_best_file),
            robot_paced,
            rate_sum: (0.0, 0),
            episode_start: 0.0,
            eval_logged: 0,
            timing_every: setup.log.timing_every.max(1),
            log_policy: setup.log.on_error,
        })
    }

    /// Runs ticks until the schedule ends the run or the driver fails, then stops the driver.
    pub(super) fn run(&mut self) -> ControlSummary {
        let mut next = self.schedule.first(self.version);
        if let Next::WaitForWeights { since } = next {
            // A resumed lockstep run: the learner's weights first, as after any episode.
            let arrived = self.wait_for_weights(since);
            next = self.schedule.waited(arrived, self.version);
        }
        let mut rng = match next {
            Next::Train { episode } => self.rng.fork(episode),
            Next::Eval { index } => self.eval_rng.fork(index),
            Next::WaitForWeights { .. } | Next::Stop => {
                self.summary.stop_reason = self.schedule.stop_reason().unwrap_or_default().into();
                let _ = self.driver.stop();
                return self.finish();
            }
        };
        if let Err(e) = self.task.reset(&mut self.driver, &mut rng) {
            self.summary.stop_reason = format!("reset failed: {e}");
            return self.finish();
        }
        self.deadline = self.clock.now();
        while let ControlFlow::Continue(()) = self.tick() {}
        self.summary.driver_time = self.driver.read().map(|s| s.time).unwrap_or_default();
        let _ = self.driver.stop();
        self.log_timing(self.summary.driver_time);
        self.finish()
    }

    /// One control period. `Break` ends the run (its reason is in the summary).
    pub fn tick(&mut self) -> ControlFlow<()> {
        self.clock.sleep_until(self.deadline);
        let mut start = self.clock.now();
        let mut work = Instant::now();
        let state = match self.driver.read() {
            Ok(s) => s,
            Err(e) => return self.end(format!("lost the driver: {e}")),
        };
        if self.robot_paced {
            // read() waited for the robot's state: that opened this cycle.
            start = self.clock.now();
            self.deadline = start;
            work = Instant::now();
        }
        if self.schedule.accepts_weights() {
            self.take_weights();
        }
        if self
            .schedule
            .check(crate::rt::terminate_requested(), state.time)
        {
            self.safety.stop();
        }
        if self.log_policy == OnLogError::Stop
            && self.log.failed()
            && self
                .schedule
                .request_stop("the log could not be written (log.on_error = \"stop\")")
        {
            self.safety.stop();
        }
        let policy_tick = self
            .tick
            .is_multiple_of(self.task.config.policy_period as u64);
        if policy_tick && !self.schedule.stopping() {
            match self.policy_step(&state) {
                // Waiting for the learner, or a robot's motion to the next start, is not tick
                // work; a robot's cycle starts anew after it.
                Ok(true) => {
                    work = Instant::now();
                    if self.robot_paced {
                        (start, self.deadline) = (self.clock.now(), self.clock.now());
                    }
                }
                Ok(false) => {}
                Err(reason) => return self.end(reason),
            }
        }
        let (twist, _) = self.safety.filter(&self.desired, &state.ee_position);
        if let Err(e) = self.driver.command(&ArmCommand::CartesianVelocity(twist)) {
            return self.end(format!("lost the driver: {e}"));
        }
        self.publish(&state);
        self.account(start, work, state.time);
        let speed = state.ee_velocity.iter().map(|v| v * v).sum::<f64>().sqrt();
        let ramp_done = self.safety.phase() == Phase::Stopped;
        if self
            .schedule
            .at_rest(ramp_done, speed, self.driver.period())
        {
            let reason = self.schedule.stop_reason().unwrap_or_default().to_string();
            return self.end(reason);
        }
        ControlFlow::Continue(())
    }

    fn end(&mut self, reason: String) -> ControlFlow<()> {
        self.summary.stop_reason = reason;
        ControlFlow::Break(())
    }

    /// A policy tick: ends the step that ran (and the episode, if it was its last), then
    /// chooses the next action. Returns whether it waited for the learner; `Err` ends the run.
    fn policy_step(&mut self, state: &RobotState) -> Result<bool, String> {
        let mut waited = false;
        let ended = if self.tick > 0 {
            self.finish_step(state)
        } else {
            None
        };
        if self.tick > 0 && ended.is_none() {
            self.episode.step += 1;
        }
        if let Some(success) = ended {
            let Episode { ret, .. } = std::mem::replace(&mut self.episode, Episode::START);
            let (finished, mut next) = self.schedule.episode_ended(success, ret, self.version);
            if let Some(r) = finished {
                self.report_eval(state.time, r);
            }
            if let Next::WaitForWeights { since } = next {
                let arrived = self.wait_for_weights(since);
                next = self.schedule.waited(arrived, self.version);
                waited = true;
            }
            let mut rng = match next {
                Next::Train { episode } => self.rng.fork(episode),
                Next::Eval { index } => self.eval_rng.fork(index),
                Next::WaitForWeights { .. } | Next::Stop => {
                    self.safety.stop();
                    return Ok(waited);
                }
            };
            if let Err(e) = self.task.reset(&mut self.driver, &mut rng) {
                return Err(format!("reset failed: {e}"));
            }
            self.safety = SafetyFilter::new(self.safety_config.clone(), self.driver.period());
            // A robot moved to the start over many of its cycles.
            waited |= self.robot_paced;
        }
        let state = if ended.is_some() {
            self.driver.read().unwrap_or(*state)
        } else {
            *state
        };
        if self.tick == 0 || ended.is_some() {
            self.episode_start = state.time;
            self.exploration.reset();
        }
        self.choose_action(&state);
        self.log.send(LogRecord::Command {
            time: state.time,
            desired: self.desired,
            filtered: self.safety.velocity(),
        });
        if let Some((position, _)) = self.driver.object() {
            self.log.send(LogRecord::Object {
                time: state.time,
                position,
            });
        }
        Ok(waited)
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

    /// Whether the training episode running is a quiet one (`control.quiet_every`): the
    /// actor acts as in an evaluation, and its transitions train.
    fn quiet_episode(&self) -> bool {
        let every = self.config.quiet_every;
        every > 0 && (self.schedule.trained() + 1).is_multiple_of(every)
    }

    /// The policy's action on the current observation, with exploration (training) or
    /// evaluation noise, mapped to the arm's twist and the gripper.
    fn choose_action(&mut self, state: &RobotState) {
        self.task.observe(state, &self.driver, &mut self.obs);
        self.policy.act(&self.obs, &mut self.action);
        let c = &self.config;
        let evaluating = self.schedule.evaluating();
        if matches!(self.policy, ActivePolicy::Actor(_)) && (evaluating || self.quiet_episode()) {
            // The evaluation's noise: from its own stream in an evaluation, from the training
            // stream in a quiet training episode.
            let rng = if evaluating {
                &mut self.eval_explore
            } else {
                &mut self.explore
            };
            add_gaussian(rng, c.eval_noise, &mut self.action);
        } else if matches!(self.policy, ActivePolicy::Actor(_)) {
            self.exploration
                .perturb(&mut self.explore, &mut self.action);
        }
        let (arm, gripper) = self.task.command(&self.action, state);
        if let ArmCommand::CartesianVelocity(t) = arm {
            self.desired = t;
        }
        if let Some(g) = gripper {
            let _ = self.driver.gripper(&g);
        }
    }

    /// Ends a policy step: reward, and (training only) the transition and, at the episode's
    /// last step, the episode record. Returns the episode's success if this step ended it.
    fn finish_step(&mut self, state: &RobotState) -> Option<bool> {
        self.task.observe(state, &self.driver, &mut self.next_obs);
        let outcome = self.task.outcome(state, &self.driver);
        let e = &mut self.episode;
        let steps = self
            .config
            .episode_steps(self.task.config.episode_steps, self.schedule.evaluating());
        let done = e.step + 1 == steps;
        e.ret += outcome.reward;
        if outcome.success && e.first_success < 0 {
            e.first_success = e.step as i32 + 1;
        }
        // Evaluation trains nothing: no transition, no episode to the learner; the log keeps
        // the episode.
        if !self.schedule.evaluating() {
            self.publish_transition(state.time, done, outcome.reward, outcome.success);
        }
        if done {
            self.end_episode(state.time, outcome.success);
        }
        done.then_some(outcome.success)
    }

    /// The step that just ended as a transition: to the learner (iceoryx2) and the log.
    fn publish_transition(&mut self, time: f64, done: bool, reward: f64, success: bool) {
        let step = self.episode.step;
        let fill = |m: &mut TransitionMsg| {
            m.episode = self.schedule.trained();
            m.policy_version = self.version;
            m.time = time;
            m.step = step as u32;
            m.obs_dim = self.obs.len() as u32;
            m.act_dim = self.action.len() as u32;
            m.done = u8::from(done);
            m.success = u8::from(success);
            m.reward = reward;
            m.obs[..self.obs.len()].copy_from_slice(&self.obs);
            m.action[..self.action.len()].copy_from_slice(&self.action);
            m.next_obs[..self.next_obs.len()].copy_from_slice(&self.next_obs);
        };
        let mut msg = TransitionMsg::default();
        fill(&mut msg);
        msg.seq = match &mut self.link {
            Some(link) => link.publish_transition(fill),
            None => self.summary.transitions_published + 1,
        };
        self.summary.transitions_published += 1;
        self.log.send(LogRecord::Transition { time, msg });
    }

    /// The episode that just ended as a record: a training episode to the learner, the log
    /// and the summary; an evaluation episode to the log only.
    fn end_episode(&mut self, time: f64, success: bool) {
        let e = self.episode;
        let eval = self.schedule.evaluating();
        let record = EpisodeMsg {
            seq: 0,
            actor: self.config.actor_id,
            episode: if eval {
                self.schedule.eval_index()
            } else {
                self.schedule.trained()
            },
            policy_version: self.version,
            ret: e.ret,
            length: (e.step + 1) as u32,
            first_success: e.first_success,
            success: u8::from(success),
        };
        let seq = if eval {
            self.eval_logged += 1;
            self.eval_logged
        } else {
            if let Some(link) = &mut self.link {
                link.publish_episode(record);
            }
            self.summary.episodes += 1;
            self.summary.successes += u64::from(success);
            self.exploration.episode_ended(success);
            self.summary.episodes
        };
        let msg = EpisodeMsg { seq, ..record };
        let start = self.episode_start;
        self.log.send(LogRecord::Episode {
            time,
            start,
            eval,
            msg,
            noise: [self.explore.state(), self.eval_explore.state()],
        });
    }

    /// Reports a finished evaluation: stdout, files, the log, the summary.
    fn report_eval(&mut self, time: f64, result: EvalResult) {
        let actor = match &self.policy {
            ActivePolicy::Actor(a) => Some(a.as_ref()),
            _ => None,
        };
        self.reporter
            .report(&result, actor, &self.summary.evaluations);
        self.log.send(LogRecord::Eval {
            time,
            result: result.clone(),
        });
        self.summary.evaluations.push(result);
    }

    /// Lockstep: waits (sim clock only) until weights newer than `since` arrive.
    fn wait_for_weights(&mut self, since: u64) -> bool {
        let timeout = Duration::from_secs_f64(self.config.lockstep_timeout);
        let start = Instant::now();
        while self.version <= since {
            if start.elapsed() > timeout || crate::rt::terminate_requested() {
                return false;
            }
            std::thread::sleep(Duration::from_micros(200));
            self.take_weights();
        }
        true
    }

    /// Streams the state (iceoryx2, log) and shares the driver time with the intake thread.
    fn publish(&mut self, state: &RobotState) {
        if state.robot_mode == 2 {
            self.rate_sum.0 += state.command_success_rate;
            self.rate_sum.1 += 1;
        }
        if let Some(link) = &mut self.link {
            link.publish_state(self.tick, state);
        }
        self.log.send(LogRecord::State {
            tick: self.tick,
            state: *state,
        });
        if let Some(t) = &self.shared_time {
            t.store(state.time.to_bits(), Ordering::Relaxed);
        }
    }

    /// Timing of the tick that started at `start` (clock) with work since `work`; moves the
    /// deadline on and stops the arm after too many consecutive misses.
    fn account(&mut self, start: f64, work: Instant, time: f64) {
        let period = self.driver.period();
        let end = self.clock.now();
        self.deadline += period;
        self.stats.tick(
            start - (self.deadline - period),
            work.elapsed().as_secs_f64(),
            self.last_start.map(|l| start - l),
            end - self.deadline,
        );
        self.last_start = Some(start);
        self.tick += 1;
        if self.tick.is_multiple_of(self.timing_every) {
            self.log_timing(time);
        }
        let misses = self.stats.consecutive_missed;
        if misses >= self.config.max_consecutive_misses
            && self
                .schedule
                .request_stop(format!("{misses} consecutive missed deadlines"))
        {
            self.safety.stop();
        }
    }

    fn log_timing(&mut self, time: f64) {
        let window = self.stats.take_window();
        let s = &self.stats;
        let us = |x: f64| x * 1e6;
        self.log.send(LogRecord::Timing {
            window,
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

    fn finish(&mut self) -> ControlSummary {
        self.reporter.finish();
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
        self.summary.actor_id = self.config.actor_id;
        self.summary.safety_rejected = self.safety.rejected;
        self.summary.command_success_rate = self.rate_sum.0 / self.rate_sum.1.max(1) as f64;
        self.summary.clone()
    }
}

/// The policy that acts first: `control.actor` if set (its version), else the initial policy
/// (version 0).
pub(super) fn initial_policy(
    setup: &ControlSetup<'_>,
    task: &Task,
) -> Result<(ActivePolicy, u64), ControlError> {
    let c = setup.control;
    if !c.actor.is_empty() {
        let bad = |reason: String| ControlError::Actor {
            path: c.actor.clone(),
            reason,
        };
        let blob = std::fs::read(&c.actor).map_err(|e| bad(e.to_string()))?;
        let actor = Actor::from_blob(&blob).map_err(|e| bad(e.to_string()))?;
        actor
            .check_dims(task.obs_dim(), task.act_dim())
            .map_err(|e| bad(e.to_string()))?;
        let version = actor.version();
        return Ok((ActivePolicy::Actor(Box::new(actor)), version));
    }
    let policy = match c.initial_policy {
        InitialPolicy::Hold => ActivePolicy::Hold,
        InitialPolicy::Random => ActivePolicy::Random(RandomPolicy::new(c.seed ^ 0x5eed)),
        InitialPolicy::Expert => ActivePolicy::Expert(Box::new(Expert::new(
            task.clone(),
            setup.expert.clone(),
            c.seed,
        ))),
    };
    Ok((policy, 0))
}
