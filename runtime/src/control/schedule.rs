//! What the control loop does between policy steps: the episode, evaluation, lockstep and
//! stopping schedule, as a plain state machine. No clock, driver, process or I/O: the loop
//! tells it what happened (an episode ended, a wait for weights came out one way or the
//! other, a signal, a deadline overrun) and does what it answers.
//!
//! The rules:
//! - after every `eval_every`-th training episode, and after the last one, an evaluation of
//!   `eval_episodes` episodes runs (no training, no new weights taken during it);
//! - in lockstep (simulated time) the loop waits for newer weights after every
//!   `lockstep_episodes`-th training episode and before every evaluation, and stops if none
//!   come in time;
//! - the run stops once the episode count is reached and no evaluation is running, or on a
//!   signal, the duration, or too many missed deadlines; the first reason is the one kept,
//!   and the arm ramps to rest before the loop ends.

use crate::tasks::EvalResult;

/// The settings the schedule follows (from `[control]` and `[task]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduleConfig {
    /// Training episodes before the run stops (0: no limit).
    pub episodes: u64,
    /// Driver time (s) after which the run stops (0: no limit).
    pub duration: f64,
    /// Evaluate after every this many training episodes and after the last (0: never).
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: u64,
    /// Wait for newer weights after every this many training episodes (0: never; wall
    /// clocks never wait).
    pub lockstep_episodes: u64,
    /// Policy steps per training episode (for the environment-step count of an evaluation).
    pub episode_steps: u64,
}

/// What the loop does at an episode boundary.
#[derive(Debug, Clone, PartialEq)]
pub enum Next {
    /// Start training episode `episode` (its initial state: the run's seed forked by it).
    Train {
        /// Index of the training episode (the count finished before it).
        episode: u64,
    },
    /// Start evaluation episode `index` of the running evaluation (held-out initial states).
    Eval {
        /// Index within the evaluation.
        index: u64,
    },
    /// Wait (simulated time only) for weights newer than `since`, then report with
    /// [`Schedule::waited`].
    WaitForWeights {
        /// The newest version seen at the last wait.
        since: u64,
    },
    /// Stop: ramp the arm to rest (the reason is [`Schedule::stop_reason`]).
    Stop,
}

/// An evaluation in progress.
#[derive(Debug, Clone)]
struct Evaluation {
    result: EvalResult,
    successes: u64,
}

/// The schedule's state.
#[derive(Debug, Clone)]
pub struct Schedule {
    config: ScheduleConfig,
    /// Training episodes finished.
    trained: u64,
    eval: Option<Evaluation>,
    /// Whether an evaluation starts after the pending lockstep wait.
    eval_after_wait: bool,
    /// The version seen at the last lockstep wait.
    lockstep_since: u64,
    stopping: Option<String>,
    /// Ticks spent at rest after the stop ramp.
    settle: u32,
    /// A resumed run: whether it owes the evaluation after its last episode (taken by
    /// [`Schedule::first`]).
    resume_eval: Option<bool>,
}

impl Schedule {
    /// A schedule at the start of a run.
    pub fn new(config: ScheduleConfig) -> Self {
        Self {
            config,
            trained: 0,
            eval: None,
            eval_after_wait: false,
            lockstep_since: 0,
            stopping: None,
            settle: 0,
            resume_eval: None,
        }
    }

    /// A schedule that goes on after `trained` training episodes of an interrupted run;
    /// `evaluated` if the evaluation due after them (if one is) has finished too.
    pub fn resumed(config: ScheduleConfig, trained: u64, evaluated: bool) -> Self {
        let mut s = Self::new(config);
        s.trained = trained;
        // A run whose log kept no finished episode (killed before its first flush) starts
        // over as a new one: there is nothing the learner could answer a wait with.
        s.resume_eval = (trained > 0).then(|| !evaluated && s.eval_due());
        s
    }

    /// What the run starts with: training episode 0; or for a resumed run, in lockstep the
    /// wait for the learner's weights, then the evaluation it still owes or its next episode.
    pub fn first(&mut self, version: u64) -> Next {
        let Some(eval_due) = self.resume_eval.take() else {
            return Next::Train { episode: 0 };
        };
        if !eval_due && self.training_done() {
            self.request_stop("episode count reached");
            return Next::Stop;
        }
        if self.config.lockstep_episodes > 0 {
            self.eval_after_wait = eval_due;
            return Next::WaitForWeights {
                since: self.lockstep_since,
            };
        }
        self.after_training_episode(eval_due, version)
    }

    /// Training episodes finished.
    pub fn trained(&self) -> u64 {
        self.trained
    }

    /// Index of the evaluation episode running (0 when none runs).
    pub fn eval_index(&self) -> u64 {
        self.eval
            .as_ref()
            .map_or(0, |e| e.result.returns.len() as u64)
    }

    /// Whether an evaluation is running (its transitions train nothing).
    pub fn evaluating(&self) -> bool {
        self.eval.is_some()
    }

    /// Whether the run is stopping (the arm ramps to rest; no more policy steps).
    pub fn stopping(&self) -> bool {
        self.stopping.is_some()
    }

    /// Whether the loop may swap in new weights now: not while stopping (the arm ramps to rest
    /// on no policy) and not during an evaluation (it judges one policy).
    pub fn accepts_weights(&self) -> bool {
        self.stopping.is_none() && self.eval.is_none()
    }

    /// Why the run is stopping, if it is.
    pub fn stop_reason(&self) -> Option<&str> {
        self.stopping.as_deref()
    }

    /// Asks to stop for `reason`; true if this starts the stop (the loop ramps the arm down),
    /// false if the run was already stopping (the first reason stays).
    pub fn request_stop(&mut self, reason: impl Into<String>) -> bool {
        if self.stopping.is_some() {
            return false;
        }
        self.stopping = Some(reason.into());
        true
    }

    /// The checks at the start of every tick: a signal, the duration. True if the run starts
    /// stopping now.
    pub fn check(&mut self, signal: bool, time: f64) -> bool {
        if signal {
            self.request_stop("signal")
        } else if self.config.duration > 0.0 && time >= self.config.duration {
            self.request_stop("duration reached")
        } else {
            false
        }
    }

    /// An episode ended with `success` and return `ret` while policy `version` acted. Returns
    /// the evaluation this episode completed, if any, and what to do next.
    pub fn episode_ended(
        &mut self,
        success: bool,
        ret: f64,
        version: u64,
    ) -> (Option<EvalResult>, Next) {
        if let Some(eval) = &mut self.eval {
            eval.result.returns.push(ret);
            eval.successes += u64::from(success);
            let finished = if eval.result.returns.len() as u64 >= self.config.eval_episodes {
                self.eval.take().map(Evaluation::finish)
            } else {
                None
            };
            return (finished, self.next_episode());
        }
        self.trained += 1;
        let c = &self.config;
        let eval_due = self.eval_due();
        // After the last episode only an evaluation waits for the last policy.
        let wait = c.lockstep_episodes > 0
            && ((self.trained.is_multiple_of(c.lockstep_episodes) && !self.training_done())
                || eval_due);
        if wait {
            self.eval_after_wait = eval_due;
            return (
                None,
                Next::WaitForWeights {
                    since: self.lockstep_since,
                },
            );
        }
        (None, self.after_training_episode(eval_due, version))
    }

    /// The lockstep wait asked by [`Next::WaitForWeights`] ended: `arrived` if newer weights
    /// came in time, `version` the one acting now.
    pub fn waited(&mut self, arrived: bool, version: u64) -> Next {
        self.lockstep_since = version;
        if !arrived {
            self.request_stop("lockstep: no newer weights in time");
            return Next::Stop;
        }
        let eval_due = std::mem::take(&mut self.eval_after_wait);
        self.after_training_episode(eval_due, version)
    }

    /// After the stop ramp: true once the arm has come to rest (`speed` below 1 mm/s) or has
    /// been held for 0.5 s (`period` seconds a tick), when the loop ends.
    pub fn at_rest(&mut self, ramp_done: bool, speed: f64, period: f64) -> bool {
        if self.stopping.is_none() || !ramp_done {
            return false;
        }
        self.settle += 1;
        speed < 1e-3 || self.settle as f64 * period > 0.5
    }

    /// Whether an evaluation is due after the training episodes finished so far.
    fn eval_due(&self) -> bool {
        let c = &self.config;
        c.eval_every > 0 && (self.trained.is_multiple_of(c.eval_every) || self.training_done())
    }

    fn training_done(&self) -> bool {
        self.config.episodes > 0 && self.trained >= self.config.episodes
    }

    fn after_training_episode(&mut self, eval_due: bool, version: u64) -> Next {
        if eval_due {
            self.eval = Some(Evaluation {
                result: EvalResult {
                    train_episodes: self.trained,
                    env_steps: self.trained * self.config.episode_steps,
                    policy_version: version,
                    ..EvalResult::default()
                },
                successes: 0,
            });
        }
        self.next_episode()
    }

    fn next_episode(&mut self) -> Next {
        match &self.eval {
            Some(e) => Next::Eval {
                index: e.result.returns.len() as u64,
            },
            None if self.training_done() => {
                self.request_stop("episode count reached");
                Next::Stop
            }
            None => Next::Train {
                episode: self.trained,
            },
        }
    }
}

impl Evaluation {
    fn finish(self) -> EvalResult {
        let mut r = self.result;
        r.episodes = r.returns.len() as u64;
        r.success_rate = self.successes as f64 / r.returns.len().max(1) as f64;
        (r.return_mean, r.return_std) = crate::mean_std(&r.returns);
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(episodes: u64, eval_every: u64, lockstep: u64) -> ScheduleConfig {
        ScheduleConfig {
            episodes,
            duration: 0.0,
            eval_every,
            eval_episodes: 2,
            lockstep_episodes: lockstep,
            episode_steps: 10,
        }
    }

    #[test]
    fn a_resumed_run_owes_its_evaluation_and_goes_on_where_it_stopped() {
        // Lockstep: wait for the learner first, then the evaluation after episode 4.
        let mut s = Schedule::resumed(config(6, 2, 1), 4, false);
        assert_eq!(s.first(0), Next::WaitForWeights { since: 0 });
        assert_eq!(s.waited(true, 9), Next::Eval { index: 0 });
        s.episode_ended(true, -1.0, 9);
        let (done, next) = s.episode_ended(true, -1.0, 9);
        let r = done.expect("two evaluation episodes");
        assert_eq!((r.train_episodes, r.policy_version), (4, 9));
        assert_eq!(next, Next::Train { episode: 4 });
        // Its evaluation finished before the stop: training goes on.
        assert_eq!(
            Schedule::resumed(config(6, 2, 0), 4, true).first(1),
            Next::Train { episode: 4 }
        );
        // The last evaluation is owed: wait for the learner, evaluate, stop.
        let mut last = Schedule::resumed(config(6, 2, 1), 6, false);
        assert_eq!(last.first(0), Next::WaitForWeights { since: 0 });
        assert_eq!(last.waited(true, 6), Next::Eval { index: 0 });
        // No evaluation due after episode 3.
        assert_eq!(
            Schedule::resumed(config(6, 2, 0), 3, false).first(1),
            Next::Train { episode: 3 }
        );
        // Everything done: nothing to run, not even a wait for the learner.
        let mut done = Schedule::resumed(config(6, 2, 1), 6, true);
        assert_eq!(done.first(1), Next::Stop);
        assert_eq!(done.stop_reason(), Some("episode count reached"));
        // A fresh run starts with episode 0.
        assert_eq!(
            Schedule::new(config(6, 2, 1)).first(0),
            Next::Train { episode: 0 }
        );
        // So does a resumed one whose log held no finished episode, without a wait in
        // lockstep (the learner has nothing newer to send).
        assert_eq!(
            Schedule::resumed(config(6, 2, 1), 0, false).first(0),
            Next::Train { episode: 0 }
        );
    }

    #[test]
    fn trains_then_evaluates_then_trains_on() {
        let mut s = Schedule::new(config(0, 2, 0));
        assert_eq!(
            s.episode_ended(false, -10.0, 1).1,
            Next::Train { episode: 1 }
        );
        assert_eq!(s.episode_ended(false, -10.0, 1).1, Next::Eval { index: 0 });
        assert!(s.evaluating() && !s.accepts_weights());
        assert_eq!(
            s.episode_ended(true, -3.0, 1),
            (None, Next::Eval { index: 1 })
        );
        let (done, next) = s.episode_ended(false, -5.0, 1);
        assert_eq!(next, Next::Train { episode: 2 });
        let r = done.expect("the second evaluation episode completes it");
        assert_eq!((r.train_episodes, r.env_steps, r.episodes), (2, 20, 2));
        assert_eq!(
            (r.success_rate, r.return_mean, r.return_std),
            (0.5, -4.0, 1.0)
        );
        assert!(s.accepts_weights());
    }

    #[test]
    fn an_episode_count_reached_mid_evaluation_stops_after_it() {
        // 3 episodes, evaluate every 2: the 3rd is the last, so an evaluation follows it.
        let mut s = Schedule::new(config(3, 2, 0));
        s.episode_ended(false, -1.0, 0);
        s.episode_ended(false, -1.0, 0); // evaluation after episode 2
        s.episode_ended(false, -1.0, 0);
        assert_eq!(
            s.episode_ended(false, -1.0, 0).1,
            Next::Train { episode: 2 }
        );
        assert_eq!(s.episode_ended(false, -1.0, 4).1, Next::Eval { index: 0 });
        assert!(
            !s.stopping(),
            "the count is reached, the evaluation runs first"
        );
        s.episode_ended(true, 0.0, 4);
        let (done, next) = s.episode_ended(true, 0.0, 4);
        assert_eq!(next, Next::Stop);
        assert_eq!(
            done.map(|r| (r.train_episodes, r.policy_version)),
            Some((3, 4))
        );
        assert_eq!(s.stop_reason(), Some("episode count reached"));
    }

    #[test]
    fn an_evaluation_is_due_on_the_last_episode_even_off_the_period() {
        let mut s = Schedule::new(config(3, 10, 0));
        s.episode_ended(false, -1.0, 0);
        s.episode_ended(false, -1.0, 0);
        assert_eq!(s.episode_ended(false, -1.0, 0).1, Next::Eval { index: 0 });
        // Without evaluations the last episode stops the run at once.
        let mut s = Schedule::new(config(1, 0, 0));
        assert_eq!(s.episode_ended(false, -1.0, 0).1, Next::Stop);
    }

    #[test]
    fn lockstep_waits_after_its_period_and_before_every_evaluation() {
        let mut s = Schedule::new(config(4, 4, 2));
        assert_eq!(
            s.episode_ended(false, -1.0, 0).1,
            Next::Train { episode: 1 }
        );
        assert_eq!(
            s.episode_ended(false, -1.0, 0).1,
            Next::WaitForWeights { since: 0 }
        );
        assert_eq!(s.waited(true, 2), Next::Train { episode: 2 });
        s.episode_ended(false, -1.0, 2);
        // The last episode: no wait for its own sake, but the evaluation waits.
        assert_eq!(
            s.episode_ended(false, -1.0, 2).1,
            Next::WaitForWeights { since: 2 }
        );
        assert_eq!(s.waited(true, 4), Next::Eval { index: 0 });
        s.episode_ended(true, 0.0, 4);
        let (done, next) = s.episode_ended(true, 0.0, 4);
        assert_eq!(done.map(|r| r.policy_version), Some(4));
        assert_eq!(next, Next::Stop);
    }

    #[test]
    fn a_lockstep_wait_that_times_out_stops_without_evaluating() {
        let mut s = Schedule::new(config(2, 1, 1));
        assert_eq!(
            s.episode_ended(false, -1.0, 0).1,
            Next::WaitForWeights { since: 0 }
        );
        assert_eq!(s.waited(false, 0), Next::Stop);
        assert!(!s.evaluating());
        assert_eq!(s.stop_reason(), Some("lockstep: no newer weights in time"));
    }

    #[test]
    fn a_signal_during_an_evaluation_stops_it_unreported() {
        let mut s = Schedule::new(config(0, 1, 0));
        assert_eq!(s.episode_ended(false, -1.0, 0).1, Next::Eval { index: 0 });
        assert!(s.check(true, 1.0));
        assert!(s.stopping() && !s.accepts_weights());
        assert_eq!(s.stop_reason(), Some("signal"));
        // A second request (the duration, misses) keeps the first reason.
        assert!(!s.check(false, 1e9));
        assert!(!s.request_stop("20 consecutive missed deadlines"));
        assert_eq!(s.stop_reason(), Some("signal"));
    }

    #[test]
    fn a_stop_while_the_arm_ramps_ends_only_at_rest() {
        let mut s = Schedule::new(ScheduleConfig {
            duration: 2.0,
            ..config(0, 0, 0)
        });
        assert!(!s.check(false, 1.999));
        assert!(!s.at_rest(true, 0.0, 0.001), "not stopping: never at rest");
        assert!(s.check(false, 2.0));
        assert_eq!(s.stop_reason(), Some("duration reached"));
        assert!(!s.at_rest(false, 0.0, 0.001), "the ramp is not done");
        assert!(!s.at_rest(true, 0.1, 0.001), "still moving");
        // Held at zero for 0.5 s ends it even if the arm still drifts.
        let held = (0..600)
            .take_while(|_| !s.at_rest(true, 0.1, 0.001))
            .count();
        assert_eq!(held, 499);
        let mut s = Schedule::new(config(0, 0, 0));
        s.request_stop("signal");
        assert!(s.at_rest(true, 5e-4, 0.001));
    }
}
