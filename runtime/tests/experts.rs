//! The scripted demonstrators over 100 random initial states per task (the rates `advice demo`
//! prints), and the suboptimal peg2d demonstrator's detour.

use advice_runtime::cli::config::Config;
use advice_runtime::tasks::demo::{self, DemoReport};

fn rate(task: &str, sets: &[&str], episodes: usize) -> DemoReport {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let config = advice_runtime::cli::config::load(Some(task), None, &sets).unwrap();
    demo::record(&config.demo_setup(), episodes, 11, None, |_| {}).unwrap()
}

#[test]
fn optimal_peg_insertion_expert_succeeds_in_95_percent() {
    let r = rate("peg_insertion", &[], 100);
    assert!(
        r.success_rate() >= 0.95,
        "success rate {}",
        r.success_rate()
    );
}

#[test]
fn optimal_pick_and_place_expert_succeeds_in_95_percent() {
    let r = rate("pick_and_place", &[], 100);
    assert!(
        r.success_rate() >= 0.95,
        "success rate {}",
        r.success_rate()
    );
}

#[test]
fn peg2d_experts_always_succeed_and_the_suboptimal_one_takes_clearly_longer() {
    let optimal = rate(
        "peg2d",
        &["expert.kind=\"optimal\"", "expert.noise=0.0"],
        100,
    );
    let suboptimal = rate(
        "peg2d",
        &["expert.kind=\"suboptimal\"", "expert.noise=0.0"],
        100,
    );
    assert_eq!(optimal.success_rate(), 1.0);
    assert_eq!(suboptimal.success_rate(), 1.0);
    let (o, s) = (
        optimal.mean_steps_to_success().unwrap(),
        suboptimal.mean_steps_to_success().unwrap(),
    );
    assert!(s > 1.3 * o, "suboptimal {s} steps vs optimal {o}");
    assert!(suboptimal.mean_return() < optimal.mean_return() - 5.0);
}

#[test]
fn real_reward_variant_pays_half_above_the_hole() {
    let config = Config::embedded("peg_insertion_real").unwrap();
    assert_eq!(config.task.episode_steps, 100);
    let mut rewards = Vec::new();
    let report = demo::record(&config.demo_setup(), 3, 5, None, |_| {}).unwrap();
    assert_eq!(report.success_rate(), 1.0);
    // Recording again with a recorder that sees the rewards: all three levels occur.
    let task = advice_runtime::tasks::Task::new(config.task.clone());
    let arm = advice_drivers::SimArm::from_config(config.sim.clone(), task.scene()).unwrap();
    let mut runner = advice_runtime::tasks::EpisodeRunner::new(arm, task.clone()).unwrap();
    let mut expert = advice_runtime::tasks::Expert::new(task, config.expert.clone(), 1);
    runner
        .run(0, &mut expert, &mut advice_policy::Rng::new(3), |s| {
            rewards.push(s.reward)
        })
        .unwrap();
    for level in [-1.0, -0.5, 0.0] {
        assert!(
            rewards.contains(&level),
            "reward {level} never given: {rewards:?}"
        );
    }
}
