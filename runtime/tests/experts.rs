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
fn the_experts_succeed_with_the_faster_physics_and_record_the_same_bytes_twice() {
    for task in ["peg_insertion", "pick_and_place", "peg_insertion_real"] {
        let mut config = advice_runtime::cli::config::load(Some(task), None, &[]).unwrap();
        let policy_dt = config.policy_dt();
        config.use_fast_physics();
        assert_eq!(config.sim.dt, 0.004);
        assert!(config.sim.merge_fixed_links, "{task}");
        assert!((config.policy_dt() - policy_dt).abs() < 1e-12, "{task}");
        config.validate().unwrap();
        let episodes = if task == "peg_insertion_real" {
            40
        } else {
            100
        };
        let r = demo::record(&config.demo_setup(), episodes, 11, None, |_| {}).unwrap();
        assert!(
            r.success_rate() >= 0.95,
            "{task}: success rate {}",
            r.success_rate()
        );
        let files = [1, 2].map(|k| {
            let path = std::env::temp_dir().join(format!(
                "advice-fast-demo-{}-{task}-{k}.mcap",
                std::process::id()
            ));
            demo::record(&config.demo_setup(), 3, 4, Some(&path), |_| {}).unwrap();
            let bytes = std::fs::read(&path).unwrap();
            std::fs::remove_file(&path).unwrap();
            bytes
        });
        assert!(files[0] == files[1], "{task}: same seed, different files");
    }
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

#[test]
fn a_fail_share_of_demonstrations_misses_the_hole_and_the_rest_still_succeed() {
    // All of them missing: none succeeds, on both peg tasks.
    for task in ["peg2d", "peg_insertion"] {
        let r = rate(task, &["expert.fail_share=1.0"], 10);
        assert_eq!(r.success_rate(), 0.0, "{task}: every demonstrator missed");
    }
    // About half: the share that succeeds is about the share that did not miss.
    let half = rate("peg2d", &["expert.fail_share=0.5"], 40);
    assert!(
        (0.25..=0.75).contains(&half.success_rate()),
        "success rate {} with half of them missing",
        half.success_rate()
    );
    // Without a fail share the demonstrations are the same as before the setting existed.
    let none = rate("peg2d", &["expert.fail_share=0.0"], 10);
    let default = rate("peg2d", &[], 10);
    assert_eq!(none.success_rate(), 1.0);
    assert_eq!(none.mean_return(), default.mean_return());
}

#[test]
fn a_harder_push_away_makes_the_suboptimal_demonstrator_longer() {
    let gentle = rate("peg2d", &["expert.noise=0.0", "expert.push_away=0.1"], 20);
    let hard = rate("peg2d", &["expert.noise=0.0", "expert.push_away=0.9"], 20);
    assert_eq!(gentle.success_rate(), 1.0);
    assert_eq!(hard.success_rate(), 1.0);
    assert!(
        hard.mean_return() < gentle.mean_return(),
        "push 0.9: return {}, push 0.1: {}",
        hard.mean_return(),
        gentle.mean_return()
    );
}

#[test]
fn a_wider_align_tolerance_hovers_less_above_the_hole_and_still_succeeds() {
    // The peg insertion study's 5 mm clearance; the default expert waits 12 mm above the
    // mouth until it is within 1 mm of the axis, one with 2.5 mm descends sooner.
    let sets = |tol: &str| {
        vec![
            "task.peg.clearance=0.005".to_string(),
            "expert.noise=0.0".to_string(),
            format!("expert.align_tolerance={tol}"),
        ]
    };
    let record = |tol: &str| {
        let config =
            advice_runtime::cli::config::load(Some("peg_insertion"), None, &sets(tol)).unwrap();
        demo::record(&config.demo_setup(), 20, 11, None, |_| {}).unwrap()
    };
    let (strict, wide) = (record("0.001"), record("0.0025"));
    assert_eq!(strict.success_rate(), 1.0);
    assert_eq!(wide.success_rate(), 1.0);
    let (s, w) = (
        strict.mean_steps_to_success().unwrap(),
        wide.mean_steps_to_success().unwrap(),
    );
    assert!(w < s, "steps to success: tolerance 2.5 mm {w}, 1 mm {s}");
    // The default is the 1 mm of every recorded demonstration before the setting existed.
    let default = rate(
        "peg_insertion",
        &["task.peg.clearance=0.005", "expert.noise=0.0"],
        20,
    );
    assert_eq!(default.mean_return(), strict.mean_return());
}

#[test]
fn the_suboptimal_pick_and_place_demonstrator_succeeds_by_a_clearly_longer_carry() {
    let start = [
        "task.start_low=[0.5, 0.0, 0.2]",
        "task.start_high=[0.5, 0.0, 0.2]",
    ];
    let with = |extra: &[&'static str]| [&start[..], extra].concat();
    let optimal = rate("pick_and_place", &with(&["expert.noise=0.0"]), 40);
    let suboptimal = rate(
        "pick_and_place",
        &with(&["expert.kind=\"suboptimal\"", "expert.noise=0.0"]),
        40,
    );
    assert!(optimal.success_rate() >= 0.95, "{}", optimal.success_rate());
    assert!(
        suboptimal.success_rate() >= 0.95,
        "{}",
        suboptimal.success_rate()
    );
    let (o, s) = (
        optimal.mean_steps_to_success().unwrap(),
        suboptimal.mean_steps_to_success().unwrap(),
    );
    assert!(s > o + 6.0, "suboptimal {s} steps vs optimal {o}");
    assert!(suboptimal.mean_return() < optimal.mean_return() - 6.0);
}

#[test]
fn the_fine_offset_appends_the_tips_offset_at_the_fits_scale_and_the_expert_still_succeeds() {
    let s = 0.005;
    for (task, plain, offsets) in [
        ("peg_insertion_real", 6, vec![0, 1, 2]),
        ("peg2d", 4, vec![0, 1]),
    ] {
        let set = format!("task.fine_offset={s}");
        let config =
            advice_runtime::cli::config::load(Some(task), None, std::slice::from_ref(&set))
                .unwrap();
        let task_ = advice_runtime::tasks::Task::new(config.task.clone());
        assert_eq!(task_.obs_dim(), plain + offsets.len(), "{task}");
        assert_eq!(task_.obs_names().len(), task_.obs_dim());
        let arm = advice_drivers::SimArm::from_config(config.sim.clone(), task_.scene()).unwrap();
        let mut runner = advice_runtime::tasks::EpisodeRunner::new(arm, task_.clone()).unwrap();
        let mut expert = advice_runtime::tasks::Expert::new(task_, config.expert.clone(), 1);
        let mut seen = Vec::new();
        runner
            .run(0, &mut expert, &mut advice_policy::Rng::new(3), |step| {
                seen.push(step.obs.to_vec())
            })
            .unwrap();
        let mut resolved = 0;
        for obs in &seen {
            assert_eq!(obs.len(), plain + offsets.len());
            for (k, &i) in offsets.iter().enumerate() {
                let fine = obs[plain + k];
                assert!(
                    (fine - (obs[i] / s).tanh()).abs() < 1e-12,
                    "{task}: component {} is {fine}, the offset {}",
                    plain + k,
                    obs[i]
                );
                // Within the fit the channel is far from saturated.
                resolved += usize::from(obs[i].abs() < s && fine.abs() < 0.8);
            }
        }
        assert!(
            resolved > 0,
            "{task}: the tip never came within {s} m of the hole"
        );
        // The expert reads the plain offsets, so it succeeds as without the channel.
        assert_eq!(
            rate(task, &[set.as_str()], 10).success_rate(),
            1.0,
            "{task}"
        );
    }
    let msg = advice_runtime::cli::config::load(
        Some("pick_and_place"),
        None,
        &["task.fine_offset=0.005".to_string()],
    )
    .unwrap_err()
    .to_string();
    assert!(msg.contains("task.fine_offset"), "{msg}");
    for bad in ["-0.001", "0.5", "nan"] {
        let msg = advice_runtime::cli::config::load(
            Some("peg2d"),
            None,
            &[format!("task.fine_offset={bad}")],
        )
        .unwrap_err()
        .to_string();
        assert!(msg.contains("task.fine_offset"), "{bad}: {msg}");
    }
}

#[test]
fn demonstrations_can_come_from_part_of_the_start_distribution() {
    // The cube's x at each episode's first step: the TCP's x plus the cube's offset from it.
    let cube_x = |sets: &[&str], tag: &str| -> Vec<f64> {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let config =
            advice_runtime::cli::config::load(Some("pick_and_place"), None, &sets).unwrap();
        let path =
            std::env::temp_dir().join(format!("advice-demo-box-{}-{tag}.mcap", std::process::id()));
        let report = demo::record(&config.demo_setup(), 12, 5, Some(&path), |_| {}).unwrap();
        assert!(
            report.success_rate() >= 0.9,
            "{tag}: {}",
            report.success_rate()
        );
        let demos = demo::read(&path).unwrap();
        std::fs::remove_file(&path).ok();
        demos
            .steps
            .iter()
            .filter(|s| s.step == 0)
            .map(|s| s.obs[0] + s.obs[7])
            .collect()
    };
    let whole = cube_x(&[], "whole");
    let half = cube_x(
        &[
            "expert.object_low=[0.5, -0.12]",
            "expert.object_high=[0.6, 0.12]",
        ],
        "half",
    );
    assert_eq!((whole.len(), half.len()), (12, 12));
    assert!(whole.iter().any(|&x| x < 0.49), "the task's box: {whole:?}");
    assert!(
        half.iter().all(|&x| x > 0.49),
        "the demonstrations' box: {half:?}"
    );

    // Bad boxes are refused, naming the key.
    for bad in [
        vec!["expert.object_low=[0.5, -0.12]"],
        vec!["expert.object_low=[0.5]", "expert.object_high=[0.6]"],
        vec![
            "expert.object_low=[0.55, -0.12]",
            "expert.object_high=[0.5, 0.12]",
        ],
        vec![
            "expert.object_low=[0.3, -0.12]",
            "expert.object_high=[0.6, 0.12]",
        ],
        vec![
            "expert.start_low=[0.4, -0.12]",
            "expert.start_high=[0.6, 0.12]",
        ],
    ] {
        let sets: Vec<String> = bad.iter().map(|s| s.to_string()).collect();
        let msg = advice_runtime::cli::config::load(Some("pick_and_place"), None, &sets)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("expert."), "{bad:?}: {msg}");
    }
    let msg = advice_runtime::cli::config::load(
        Some("peg_insertion"),
        None,
        &[
            "expert.object_low=[0.4, -0.12]".to_string(),
            "expert.object_high=[0.6, 0.12]".to_string(),
        ],
    )
    .unwrap_err()
    .to_string();
    assert!(msg.contains("expert.object_low"), "{msg}");
}
