//! The episode loop: reset, then every `policy_period` control ticks observe, act, reward.
//!
//! This is the loop the real-time runtime runs, here in simulated time (each driver command
//! advances the physics by one period, as fast as the CPU allows). One tick: read the state;
//! on a policy tick, run the policy and the task; command the driver.

use advice_drivers::{ArmCommand, ArmDriver, DriverError, GripperCommand, SimError};
use advice_policy::{Policy, Rng};

use serde::{Deserialize, Serialize};

use super::task::{Scenario, Task};

/// Why an episode could not run.
#[derive(Debug, thiserror::Error)]
pub enum EpisodeError {
    /// The driver refused a command or lost the robot.
    #[error("driver")]
    Driver(#[from] DriverError),
    /// The initial state could not be set up.
    #[error("reset")]
    Reset(#[from] SimError),
}

/// One policy step, as handed to a recorder.
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// Episode index.
    pub episode: u64,
    /// Step index within the episode.
    pub step: usize,
    /// Driver time (s) at the observation.
    pub time: f64,
    /// Observation the action was chosen on.
    pub obs: &'a [f64],
    /// The action, in [-1, 1].
    pub action: &'a [f64],
    /// Reward after the action.
    pub reward: f64,
    /// Observation after the action.
    pub next_obs: &'a [f64],
    /// Last step of the episode (time limit; there is no early termination).
    pub done: bool,
    /// Success test after the action.
    pub success: bool,
}

/// What an episode came to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    /// Episode index.
    pub episode: u64,
    /// Sum of rewards.
    pub ret: f64,
    /// Success at the last step.
    pub success: bool,
    /// Steps run.
    pub length: usize,
    /// First step after which the success test held, if any.
    pub first_success: Option<usize>,
}

/// Runs episodes of a task on a driver.
pub struct EpisodeRunner<D> {
    /// The arm.
    pub driver: D,
    /// The task.
    pub task: Task,
    obs: Vec<f64>,
    next_obs: Vec<f64>,
    action: Vec<f64>,
}

impl<D: ArmDriver + Scenario> EpisodeRunner<D> {
    /// A runner for `task` on `driver` (started here).
    pub fn new(mut driver: D, task: Task) -> Result<Self, EpisodeError> {
        driver.start()?;
        let (n, m) = (task.obs_dim(), task.act_dim());
        Ok(Self {
            driver,
            task,
            obs: vec![0.0; n],
            next_obs: vec![0.0; n],
            action: vec![0.0; m],
        })
    }

    /// Runs one episode from an initial state drawn with `rng`, calling `record` after every
    /// policy step.
    pub fn run<P: Policy>(
        &mut self,
        episode: u64,
        policy: &mut P,
        rng: &mut Rng,
        mut record: impl FnMut(&Step),
    ) -> Result<EpisodeSummary, EpisodeError> {
        self.task.reset(&mut self.driver, rng)?;
        policy.reset();
        let steps = self.task.config.episode_steps;
        let period = self.task.config.policy_period;
        let mut summary = EpisodeSummary {
            episode,
            ret: 0.0,
            success: false,
            length: 0,
            first_success: None,
        };
        let mut state = self.driver.read()?;
        self.task.observe(&state, &self.driver, &mut self.obs);
        for step in 0..steps {
            let time = state.time;
            policy.act(&self.obs, &mut self.action);
            let (arm, gripper): (ArmCommand, Option<GripperCommand>) =
                self.task.command(&self.action, &state);
            if let Some(g) = gripper {
                self.driver.gripper(&g)?;
            }
            for _ in 0..period {
                self.driver.command(&arm)?;
            }
            state = self.driver.read()?;
            self.task.observe(&state, &self.driver, &mut self.next_obs);
            let outcome = self.task.outcome(&state, &self.driver);
            let done = step + 1 == steps;
            summary.ret += outcome.reward;
            summary.length = step + 1;
            summary.success = outcome.success;
            if outcome.success && summary.first_success.is_none() {
                summary.first_success = Some(step + 1);
            }
            record(&Step {
                episode,
                step,
                time,
                obs: &self.obs,
                action: &self.action,
                reward: outcome.reward,
                next_obs: &self.next_obs,
                done,
                success: outcome.success,
            });
            std::mem::swap(&mut self.obs, &mut self.next_obs);
        }
        Ok(summary)
    }
}

/// One evaluation: the actor with small noise (`control.eval_noise`, no random actions) on
/// `control.eval_episodes` held-out initial states, after `train_episodes` training episodes.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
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
