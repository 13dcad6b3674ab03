//! `advice-runtime`: tasks, scripted experts, the episode loop, MCAP logs and the `advice` CLI.
//!
//! ```no_run
//! use advice_drivers::SimArm;
//! use advice_policy::Rng;
//! use advice_runtime::{config::Config, episode::EpisodeRunner, expert::Expert, task::Task};
//! let config = Config::embedded("peg2d").unwrap();
//! let task = Task::new(config.task.clone());
//! let arm = SimArm::panda(config.sim.clone(), task.scene()).unwrap();
//! let mut runner = EpisodeRunner::new(arm, task.clone()).unwrap();
//! let mut expert = Expert::new(task, config.expert.clone(), 1);
//! let summary = runner.run(0, &mut expert, &mut Rng::new(1), |_| {}).unwrap();
//! assert!(summary.success);
//! ```

pub mod bench;
pub mod config;
pub mod control;
pub mod demo;
pub mod episode;
pub mod experiment;
pub mod expert;
pub mod ipc;
pub mod learn;
pub mod log;
pub mod plot;
pub mod potential;
pub mod probe;
pub mod rt;
pub mod task;
pub mod train;

/// Mean and population standard deviation of `v` (0 and 0 for no values).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}
