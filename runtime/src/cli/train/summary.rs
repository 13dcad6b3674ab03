//! A run's result: `summary.json`, its evaluation curve, and `curve.png`.

use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::tasks::EvalResult;

/// What a run came to: `summary.json`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Summary {
    /// Task name.
    pub task: String,
    /// Method.
    pub method: String,
    /// `control.seed` (initial states and exploration; the learner's seed is `learn.td3.seed`).
    pub seed: u64,
    /// Training episodes run.
    pub episodes: u64,
    /// Training environment (policy) steps.
    pub env_steps: u64,
    /// TD3 updates.
    pub updates: u64,
    /// Successful training episodes (with exploration noise).
    pub train_successes: u64,
    /// The last evaluation's success rate.
    pub success_rate: f64,
    /// The last evaluation's mean return.
    pub return_mean: f64,
    /// Training episodes at the first evaluation with success rate >= 0.9 (null: never).
    pub episodes_to_90: Option<u64>,
    /// Training episodes at the best evaluation (highest success rate, then highest return;
    /// the first of equals): the actor in `actor_best.advw` (null: no evaluation).
    #[serde(default)]
    pub best_eval_episodes: Option<u64>,
    /// The evaluation curve.
    pub eval: EvalCurve,
    /// Learners restarted after dying.
    pub learner_restarts: u32,
    /// Why the control process stopped.
    pub stop_reason: String,
    /// Whether the run went through all its episodes and the last evaluation (false after a
    /// Ctrl-C or a lost learner: the summary of what ran; `advice experiment` reruns it).
    #[serde(default)]
    pub complete: bool,
    /// Why and where the control log stopped before the run ended ("" if it did not).
    #[serde(default)]
    pub log_error: String,
    /// Training episodes finished before each `advice train --resume` of this run (empty: it
    /// ran unbroken).
    #[serde(default)]
    pub resumed: Vec<u64>,
    /// How the resumptions went on: "" (none), "exact" (lockstep: every finished episode
    /// replayed through the learner, the noise streams continued; the summary equals an
    /// unbroken run's), or "checkpoint" (wall clock: the learner from its last checkpoint;
    /// the run differs from an unbroken one).
    #[serde(default)]
    pub resumed_how: String,
    /// Control processes that fed the learner (`train.actors`); with more than one, the
    /// evaluations' episode counts are the learner's (over all actors) when it published the
    /// evaluated policy.
    #[serde(default = "one")]
    pub actors: u32,
    /// The first control loop's timing and, over FCI, the robot's command success rate, for a
    /// run on the wall clock or the robot's (absent on the simulated clock, where the loop does
    /// not wait for time; a resumed run's covers its last part only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timing: Option<LoopTiming>,
    /// Wall time of the whole run, s (the only field that differs between identical runs;
    /// a resumed run's counts the time of its last part only).
    pub wall_seconds: f64,
}

/// A wall-clock run's loop, from the control process's summary line.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct LoopTiming {
    /// Ticks run.
    pub ticks: u64,
    /// Deadlines missed.
    pub missed_deadlines: u64,
    /// The longest run of missed deadlines.
    pub worst_consecutive_missed: u64,
    /// Tick-start jitter p50, p99, p99.9 and largest (us); 0 over FCI, where the robot's
    /// states pace the loop.
    pub jitter_us: Vec<f64>,
    /// Interval between tick starts p50, p99 and largest (us): over FCI, the robot's states
    /// as the loop got them.
    #[serde(default)]
    pub interval_us: Vec<f64>,
    /// Commands the robot reported as arrived in time, over all sent (FCI's
    /// `control_command_success_rate`; 1 for the simulated arm).
    pub command_success_rate: f64,
}

impl LoopTiming {
    /// From the control process's `summary:` JSON; None if it has no ticks.
    pub fn from_control_summary(v: &serde_json::Value) -> Option<Self> {
        let ticks = v["ticks"].as_u64()?;
        let numbers = |key: &str| {
            v[key]
                .as_array()
                .map(|a| a.iter().filter_map(|x| x.as_f64()).collect())
                .unwrap_or_default()
        };
        Some(Self {
            ticks,
            missed_deadlines: v["missed_deadlines"].as_u64().unwrap_or(0),
            worst_consecutive_missed: v["worst_consecutive_missed"].as_u64().unwrap_or(0),
            jitter_us: numbers("jitter_us"),
            interval_us: numbers("interval_us"),
            command_success_rate: v["command_success_rate"].as_f64().unwrap_or(1.0),
        })
    }
}

fn one() -> u32 {
    1
}

impl Summary {
    /// Whether the run went through all its episodes and the last evaluation: `complete`, or,
    /// in a summary written before that field existed, the control process's stop reason and
    /// an evaluation at the last episode.
    pub fn finished(&self) -> bool {
        self.complete
            || (self.stop_reason == "episode count reached"
                && self.eval.episodes.last() == Some(&self.episodes))
    }
}

/// Evaluations as arrays.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct EvalCurve {
    /// Training episodes before each evaluation.
    pub episodes: Vec<u64>,
    /// Training environment steps before each evaluation.
    pub env_steps: Vec<u64>,
    /// Success rate.
    pub success_rate: Vec<f64>,
    /// Mean return.
    pub return_mean: Vec<f64>,
    /// Standard deviation of the return.
    pub return_std: Vec<f64>,
}

impl EvalCurve {
    pub fn from_results(results: &[EvalResult]) -> Self {
        Self {
            episodes: results.iter().map(|r| r.train_episodes).collect(),
            env_steps: results.iter().map(|r| r.env_steps).collect(),
            success_rate: results.iter().map(|r| r.success_rate).collect(),
            return_mean: results.iter().map(|r| r.return_mean).collect(),
            return_std: results.iter().map(|r| r.return_std).collect(),
        }
    }
}

/// Reads `eval.jsonl`.
pub fn read_evals(path: &Path) -> Result<Vec<EvalResult>> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{}:{}: not an evaluation", path.display(), i + 1))
        })
        .collect()
}

/// Draws `curve.png`: evaluation success rate and return against training episodes (and, in
/// the panel titles' axis labels, environment steps per episode).
pub fn draw_curve(summary: &Summary, steps_per_episode: u64, path: &Path) -> Result<()> {
    use crate::cli::plot::{Panel, Series};
    let x: Vec<f64> = summary.eval.episodes.iter().map(|&e| e as f64).collect();
    let label = format!("training episodes (x {steps_per_episode} env steps)");
    let name = format!("{} seed {}", summary.method, summary.seed);
    crate::cli::plot::save_png(
        path,
        &[
            Panel {
                title: format!("{}: eval success", summary.task),
                x_label: label.clone(),
                y_label: "success rate".into(),
                series: vec![Series {
                    label: name.clone(),
                    x: x.clone(),
                    y: summary.eval.success_rate.clone(),
                    spread: None,
                }],
                y_range: Some((-0.02, 1.02)),
            },
            Panel {
                title: format!("{}: eval return", summary.task),
                x_label: label,
                y_label: "return (mean, +-1 std over episodes)".into(),
                series: vec![Series {
                    label: name,
                    x,
                    y: summary.eval.return_mean.clone(),
                    spread: Some(summary.eval.return_std.clone()),
                }],
                y_range: None,
            },
        ],
    )
}
