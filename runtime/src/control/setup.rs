//! The `[control]` section and what the control process runs on.

use advice_drivers::{FciConfig, SimConfig};
use serde::{Deserialize, Serialize};

use crate::log::LogConfig;
use crate::rt::{RealtimeConfig, SafetyConfig};
use crate::tasks::{ExpertConfig, TaskConfig};

/// Which clock drives the control loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClockKind {
    /// Real time at a fixed rate (robot, hardware in the loop).
    Wall,
    /// Simulated time, as fast as the CPU allows.
    Sim,
}

/// The policy that acts until a learner sends weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitialPolicy {
    /// Uniformly random actions.
    Random,
    /// The configured scripted expert.
    Expert,
    /// Zero actions: the arm holds still.
    Hold,
}

/// The `[control]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// "wall" (fixed rate, 1 / sim.dt) or "sim" (simulated time).
    pub clock: ClockKind,
    /// Run name: the iceoryx2 services live under `advice/<run>/`.
    pub run: String,
    /// Publish on iceoryx2 and accept weights.
    pub ipc: bool,
    /// Stop after this many episodes (0: no limit).
    pub episodes: u64,
    /// Stop after this much driver time in seconds (0: no limit).
    pub duration: f64,
    /// Policy until weights arrive.
    pub initial_policy: InitialPolicy,
    /// Std of Gaussian exploration noise added to the actor's actions.
    pub exploration_noise: f64,
    /// Correlation between consecutive steps' exploration noise in an episode (0:
    /// independent; `rho` of [`advice_policy::noise::ExplorationNoise`], the noise's std
    /// stays `exploration_noise`).
    #[serde(default)]
    pub noise_correlation: f64,
    /// Probability of a uniformly random action instead of the actor's.
    pub random_action_probability: f64,
    /// Factor on `exploration_noise` and `random_action_probability` from the first training
    /// episode of the run that ends successful on (a resumed run counts its log's): full
    /// exploration until the goal is found, then nearer the evaluated policy. 1: unchanged.
    #[serde(default = "unchanged")]
    pub exploration_after_success: f64,
    /// Sim clock only: after every this many episodes wait for newer weights (0: never).
    pub lockstep_episodes: u64,
    /// Longest wait (wall seconds) for weights in lockstep before stopping.
    pub lockstep_timeout: f64,
    /// Consecutive missed deadlines that stop the arm (Franka: 20).
    pub max_consecutive_misses: u32,
    /// Folder of the run log (`control.mcap`).
    pub log_dir: String,
    /// Seed of initial states and exploration.
    pub seed: u64,
    /// Evaluate the actor after every this many training episodes, and after the last one
    /// (0: never). Evaluation episodes train nothing: their transitions are not published.
    pub eval_every: u64,
    /// Episodes per evaluation, from initial states of their own seed (held out).
    pub eval_episodes: u64,
    /// Std of the Gaussian noise on the actor's actions during evaluation (no random actions).
    pub eval_noise: f64,
    /// Every this many training episodes, one runs as an evaluation acts (`eval_noise`, no
    /// random actions) and trains as any other: its transitions go to the learner, so the
    /// replay buffer holds the states the evaluated policy itself reaches (0: never).
    #[serde(default)]
    pub quiet_every: u64,
    /// Policy steps of a training episode (0: the task's `episode_steps`). Evaluations and
    /// demonstrations keep the task's: a longer horizon gives exploration time to reach a
    /// goal that advice leads to slowly, while success is still judged on the task's.
    #[serde(default)]
    pub train_episode_steps: usize,
    /// Evaluation results, one JSON line per evaluation, appended. Empty: stdout only.
    pub eval_file: String,
    /// The actor of the best evaluation so far (highest success rate, then highest return)
    /// as a weight blob, replaced (atomically) after each better evaluation. Empty: none.
    #[serde(default)]
    pub eval_best_file: String,
    /// A weight blob (`actor.advw`, `actor_best.advw`) that acts from the start instead of
    /// `initial_policy`; a learner's newer versions still replace it. Empty: none.
    #[serde(default)]
    pub actor: String,
    /// This control process's id among those feeding one learner (0-7; every message it
    /// sends carries it, and two live processes of a run cannot share one).
    #[serde(default)]
    pub actor_id: u32,
}

impl ControlConfig {
    /// Policy steps of an evaluation (`evaluation`) or a training episode, given the task's
    /// (`episode_steps`): evaluations keep the task's, training episodes run
    /// `train_episode_steps` when it is set.
    pub fn episode_steps(&self, task_steps: usize, evaluation: bool) -> usize {
        if evaluation || self.train_episode_steps == 0 {
            task_steps
        } else {
            self.train_episode_steps
        }
    }
}

/// What the control process runs on: its sections of the config, and the whole config as
/// text for the log's metadata.
#[derive(Debug, Clone)]
pub struct ControlSetup<'a> {
    /// The task.
    pub task: &'a TaskConfig,
    /// The simulated arm.
    pub sim: &'a SimConfig,
    /// Which arm, and how to reach a robot.
    pub driver: &'a DriverConfig,
    /// The scripted demonstrator (the `expert` initial policy).
    pub expert: &'a ExpertConfig,
    /// The control process's own section.
    pub control: &'a ControlConfig,
    /// The safety filter.
    pub safety: &'a SafetyConfig,
    /// Real-time scheduling.
    pub realtime: &'a RealtimeConfig,
    /// The run log.
    pub log: &'a LogConfig,
    /// The resolved config as TOML.
    pub snapshot: String,
    /// Go on with an interrupted run from where its log in `control.log_dir` stands (read
    /// with [`crate::log::read_resume`]); `None`: a new run.
    pub resume: Option<crate::log::ResumePoint>,
}

/// Which arm the control process drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DriverKind {
    /// The rapier arm, in-process.
    Sim,
    /// A Franka over FCI: a real Panda or FR3, or `advice sim-robot`.
    Fci,
}

/// The `[driver]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverConfig {
    /// "sim" or "fci".
    pub kind: DriverKind,
    /// How to reach the robot (kind = "fci").
    pub fci: FciConfig,
}

/// `exploration_after_success` that changes nothing.
fn unchanged() -> f64 {
    1.0
}
