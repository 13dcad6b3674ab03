//! `advice-runtime`: the two processes of a run and the tools around them.
//!
//! | folder | what it is |
//! |---|---|
//! | [`control`] | `advice control`, the real-time process: the loop core (one tick), its episode and evaluation schedule, policy intake |
//! | [`learn`] | `advice learn`, the learner process (TD3 on the shaped reward), and the shaping potentials it loads |
//! | [`bridge`] | `advice bridge`, a run's streams between hosts over Zenoh (one process on each side) |
//! | [`ipc`] | the iceoryx2 services between the two processes, both ends |
//! | [`tasks`] | the paper's tasks, scripted demonstrators, the episode runner, demonstration files |
//! | [`log`] | the run log: MCAP writer thread, live view and reader |
//! | [`proto`] | the logs' encoding: the `advice` protobuf schemas, the encoder, a schema-driven decoder |
//! | [`rt`] | real-time plumbing: clocks, loop timing, the safety filter, the stop signal |
//! | [`cli`] | the resolved config and the tools built on the processes: train, experiment, bench, probe, plots |
//!
//! Dependencies point down this list's layers: `cli` -> {`control`, `learn`, `bridge`} -> {`ipc`,
//! `tasks`, `log`, `rt`, `proto`} (and `log` -> `proto`); nothing below `cli` sees the whole config.
//!
//! ```no_run
//! use advice_drivers::SimArm;
//! use advice_policy::Rng;
//! use advice_runtime::cli::config::Config;
//! use advice_runtime::tasks::{EpisodeRunner, Expert, Task};
//! let config = Config::embedded("peg2d").unwrap();
//! let task = Task::new(config.task.clone());
//! let arm = SimArm::panda(config.sim.clone(), task.scene()).unwrap();
//! let mut runner = EpisodeRunner::new(arm, task.clone()).unwrap();
//! let mut expert = Expert::new(task, config.expert.clone(), 1);
//! let summary = runner.run(0, &mut expert, &mut Rng::new(1), |_| {}).unwrap();
//! assert!(summary.success);
//! ```

/// `println!` for the child processes' output: a stdout that closed (the supervisor reading
/// it died) is not an error, so the process still stops the arm and closes its files.
#[macro_export]
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

pub mod bridge;
pub mod cli;
pub mod control;
pub mod ipc;
pub mod learn;
pub mod log;
pub mod proto;
pub mod rt;
pub mod tasks;

/// Mean and population standard deviation of `v` (0 and 0 for no values).
pub fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n).sqrt(),
    )
}
