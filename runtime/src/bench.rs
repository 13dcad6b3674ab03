//! `advice bench sim`: physics steps per second in free motion and in peg contact, and
//! whole-episode time.

use std::time::Instant;

use advice_drivers::{ArmCommand, ArmDriver, Scene, SimArm};
use advice_policy::Rng;

use crate::config::Config;
use crate::episode::EpisodeRunner;
use crate::expert::Expert;
use crate::task::{Scenario, Task};

/// Timings of one benchmark run.
#[derive(Debug, Clone)]
pub struct SimBench {
    /// Microseconds per physics step, arm moving in free space.
    pub free_us: Vec<f64>,
    /// Microseconds per physics step, peg pressed into the hole (in contact).
    pub contact_us: Vec<f64>,
    /// Seconds per whole expert episode of the configured task.
    pub episode_s: Vec<f64>,
}

fn percentile(v: &[f64], p: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

/// Median and 99th percentile of `v`.
pub fn median_p99(v: &[f64]) -> (f64, f64) {
    (percentile(v, 0.5), percentile(v, 0.99))
}

fn time_steps(arm: &mut SimArm, steps: usize, command: impl Fn(usize) -> ArmCommand) -> Vec<f64> {
    (0..steps)
        .map(|i| {
            let c = command(i);
            let t = Instant::now();
            arm.command(&c).expect("sim command");
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect()
}

/// Runs the benchmark with `config` (its `sim` settings and task), `steps` steps per phase.
pub fn run(config: &Config, steps: usize, episodes: usize) -> SimBench {
    let peg = Config::embedded("peg_insertion").expect("embedded config");
    let task = Task::new(peg.task.clone());
    let mut arm = SimArm::from_config(config.sim.clone(), Scene::Empty).expect("sim arm");
    arm.start().expect("start");
    let free_us = time_steps(&mut arm, steps, |i| {
        let s = (i as f64 * 0.002).sin();
        ArmCommand::CartesianVelocity([0.1 * s, 0.1 * s, 0.05 * s, 0.0, 0.0, 0.0])
    });
    // Peg in the hole, pressed down and wiggled sideways against the walls.
    let mut arm = SimArm::from_config(config.sim.clone(), task.scene()).expect("sim arm");
    let hole = peg.task.peg.hole_top;
    arm.reset_tcp(
        [
            hole[0],
            hole[1],
            hole[2] - 0.03 + peg.task.peg.peg_protrusion,
        ],
        0.02,
    )
    .expect("reset into the hole");
    arm.start().expect("start");
    let contact_us = time_steps(&mut arm, steps, |i| {
        let s = (i as f64 * 0.01).sin();
        ArmCommand::CartesianVelocity([0.02 * s, 0.02 * s, -0.05, 0.0, 0.0, 0.0])
    });
    let task = Task::new(config.task.clone());
    let arm = SimArm::from_config(config.sim.clone(), task.scene()).expect("sim arm");
    let mut runner = EpisodeRunner::new(arm, task.clone()).expect("runner");
    let mut expert = Expert::new(task, config.expert.clone(), 0);
    let episode_s = (0..episodes as u64)
        .map(|e| {
            let t = Instant::now();
            runner
                .run(e, &mut expert, &mut Rng::new(e), |_| {})
                .expect("episode");
            t.elapsed().as_secs_f64()
        })
        .collect();
    SimBench {
        free_us,
        contact_us,
        episode_s,
    }
}
