//! The hand-written TD3 (`td3::Td3`) against the same update written with burn's autodiff
//! (`td3_burn::BurnTd3`): from the same seed, every objective, with and without a potential
//! and demonstrations, both report the same losses and end at the same weights.

use advice_policy::Rng;
use advice_policy::dense::Dense;
use advice_policy::gan::GanPotential;
use advice_policy::nets::Mlp;
use advice_policy::replay::ReplayBuffer;
use advice_policy::td3::{
    Autodiff, Demos, Objective, Potential, Td3, Td3Config, critic_weight, target_bounds,
};
use advice_policy::td3_burn::BurnTd3;

const N: usize = 6;
const M: usize = 3;

fn buffer(rng: &mut Rng) -> ReplayBuffer {
    buffer_of(rng, 2000)
}

/// A full buffer of `size` random transitions.
fn buffer_of(rng: &mut Rng, size: usize) -> ReplayBuffer {
    let mut buffer = ReplayBuffer::new(N, M, size);
    for i in 0..size {
        let o: Vec<f64> = (0..N).map(|_| rng.normal()).collect();
        let a: Vec<f64> = (0..M).map(|_| rng.range(-1.0, 1.0)).collect();
        let next: Vec<f64> = o.iter().map(|x| x + 0.1 * rng.normal()).collect();
        let r = -o[0].abs() - if i % 7 == 0 { 1.0 } else { 0.0 };
        buffer.push(&o, &a, r, &next, i % 50 == 49);
    }
    buffer
}

fn demos(rng: &mut Rng) -> Demos {
    Demos {
        obs: (0..300 * N).map(|_| rng.normal() as f32).collect(),
        actions: (0..300 * M).map(|_| rng.range(-0.9, 0.9) as f32).collect(),
    }
}

/// Largest absolute difference, and the share of entries differing by more than `tol`.
fn compare(a: &Dense, b: &Mlp, tol: f32) -> (f32, f64) {
    let b = b.to_dense();
    assert_eq!(a.sizes, b.sizes);
    let diffs: Vec<f32> = a
        .params
        .iter()
        .zip(&b.params)
        .map(|(x, y)| (x - y).abs())
        .collect();
    let max = diffs.iter().copied().fold(0.0, f32::max);
    let off = diffs.iter().filter(|&&d| d > tol).count() as f64 / diffs.len() as f64;
    (max, off)
}

fn close(a: f32, b: f32, what: &str) {
    assert!(
        (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs())),
        "{what}: hand-written {a}, burn {b}"
    );
}

fn run(config: Td3Config, potential: Option<&dyn Potential>, with_demos: bool) {
    let mut rng = Rng::new(11);
    let buffer = buffer(&mut rng);
    let demos = demos(&mut rng);
    let d = with_demos.then_some(&demos);
    let mut fast = Td3::new(config.clone(), N, M);
    let mut reference = BurnTd3::new(config.clone(), N, M);
    // Both start from the same draws.
    assert_eq!(compare(&fast.actor, &reference.actor, 0.0).0, 0.0);
    for k in 0..N {
        fast.norm.update(
            &buffer
                .sample(1, &mut Rng::new(k as u64))
                .obs
                .iter()
                .map(|&v| v as f64)
                .collect::<Vec<_>>(),
        );
    }
    reference.norm = fast.norm.clone();
    if config.pretrain_steps > 0 {
        let (a, b) = (
            fast.pretrain(potential, &demos),
            reference.pretrain(potential, &demos),
        );
        close(a.unwrap(), b.unwrap(), "pretrain loss");
    }
    let mut sampler = Rng::new(5);
    let mut clipped = 0.0f32;
    for update in 0..6 {
        let batch = buffer.sample(config.batch_size, &mut sampler);
        let (a, b) = (
            fast.update(&batch, potential, d),
            reference.update(&batch, potential, d),
        );
        let at = format!("update {update}");
        close(a.critic_loss, b.critic_loss, &format!("{at}: critic loss"));
        close(a.q_mean, b.q_mean, &format!("{at}: Q mean"));
        close(a.phi_mean, b.phi_mean, &format!("{at}: Phi mean"));
        close(
            a.shaping_mean,
            b.shaping_mean,
            &format!("{at}: shaping mean"),
        );
        close(
            a.clipped_share,
            b.clipped_share,
            &format!("{at}: share of targets clipped"),
        );
        clipped = clipped.max(a.clipped_share);
        assert_eq!(a.actor_loss.is_some(), b.actor_loss.is_some(), "{at}");
        if let (Some(x), Some(y)) = (a.actor_loss, b.actor_loss) {
            close(x, y, &format!("{at}: actor loss"));
        }
    }
    // Adam's first steps are about lr * sign(gradient): a gradient within rounding of 0 may
    // step either way, so a few weights may differ by up to 2 lr; all others agree closely.
    let lr = config.actor_lr.max(config.critic_lr) as f32;
    for (name, a, b) in [
        ("actor", &fast.actor, &reference.actor),
        ("critic 1", &fast.critics[0], &reference.critics.q1),
        ("critic 2", &fast.critics[1], &reference.critics.q2),
    ] {
        let (max, off) = compare(a, b, 1e-5);
        assert!(max <= 6.0 * lr, "{name}: largest difference {max}");
        assert!(
            off < 2e-3,
            "{name}: {:.3} % of weights differ by more than 1e-5",
            off * 100.0
        );
    }
    assert_eq!(fast.updates, reference.updates);
    assert_eq!(fast.skipped, reference.skipped);
    assert_eq!(
        clipped > 0.0,
        config.clip_targets,
        "targets clipped (largest share {clipped}) with clip_targets {}",
        config.clip_targets
    );
}

fn config() -> Td3Config {
    Td3Config {
        hidden: vec![32, 24],
        batch_size: 64,
        demo_batch_size: 16,
        seed: 3,
        ..Default::default()
    }
}

#[test]
fn plain_td3_matches_burn() {
    run(config(), None, false);
    run(
        Td3Config {
            bootstrap_on_timeout: false,
            action_l2: 0.3,
            ..config()
        },
        None,
        false,
    );
}

#[test]
fn shaped_td3_with_demonstrations_matches_burn() {
    let mut gan = GanPotential::untrained(N, M, &[16, 16], 2.0, 4);
    gan.d_mean = 0.1;
    gan.d_std = 0.5;
    run(config(), Some(&gan), true);
    gan.floor = 1.5;
    run(
        Td3Config {
            pretrain_steps: 5,
            ..config()
        },
        Some(&gan),
        true,
    );
    run(
        Td3Config {
            pretrain_steps: 5,
            critic_warmup: 3,
            ..config()
        },
        Some(&gan),
        true,
    );
    run(
        Td3Config {
            critic_fade: 5,
            ..config()
        },
        Some(&gan),
        true,
    );
}

#[test]
fn the_critic_weight_is_zero_through_the_warmup_then_rises_to_one_over_the_fade() {
    assert_eq!(
        critic_weight(1, 0, 0),
        1.0,
        "no fade: the method's objective"
    );
    assert_eq!(critic_weight(4, 6, 10), 0.0, "inside the warm-up");
    assert_eq!(critic_weight(6, 6, 10), 0.0, "at the warm-up's last update");
    assert!((critic_weight(11, 6, 10) - 0.5).abs() < 1e-6);
    assert_eq!(critic_weight(16, 6, 10), 1.0);
    assert_eq!(critic_weight(1_000, 6, 10), 1.0, "it stays at 1");
}

#[test]
fn a_faded_critic_changes_the_shaped_actor_step_and_not_the_unshaped_one() {
    let mut rng = Rng::new(13);
    let buffer = buffer(&mut rng);
    let demos = demos(&mut rng);
    let gan = GanPotential::untrained(N, M, &[16, 16], 2.0, 4);
    let actor_after = |fade: usize, potential: Option<&GanPotential>| {
        let mut td3 = Td3::new(
            Td3Config {
                critic_fade: fade,
                ..config()
            },
            N,
            M,
        );
        let mut sampler = Rng::new(5);
        for _ in 0..4 {
            let batch = buffer.sample(64, &mut sampler);
            td3.update(&batch, potential.map(|p| p as &dyn Potential), Some(&demos));
        }
        td3.actor.params
    };
    assert_ne!(
        actor_after(1_000, Some(&gan)),
        actor_after(0, Some(&gan)),
        "with a potential, a critic weighted near 0 left the actor's steps as they were"
    );
    assert_eq!(
        actor_after(1_000, None),
        actor_after(0, None),
        "without a potential the fade changed plain TD3"
    );
}

#[test]
fn the_actor_stays_still_through_the_critic_warmup_and_the_targets_do_not() {
    let mut rng = Rng::new(11);
    let buffer = buffer(&mut rng);
    let demos = demos(&mut rng);
    let gan = GanPotential::untrained(N, M, &[16, 16], 2.0, 4);
    let mut td3 = Td3::new(
        Td3Config {
            critic_warmup: 4,
            ..config()
        },
        N,
        M,
    );
    let actor = td3.actor.params.clone();
    let critic_target = td3.targets()[1].params.clone();
    let mut sampler = Rng::new(5);
    let mut step = |td3: &mut Td3| {
        let batch = buffer.sample(64, &mut sampler);
        td3.update(&batch, Some(&gan), Some(&demos))
    };
    for update in 1..=4 {
        let stats = step(&mut td3);
        assert!(
            stats.actor_loss.is_none(),
            "update {update}: the actor moved"
        );
        assert_eq!(td3.actor.params, actor, "update {update}");
    }
    assert_ne!(
        td3.targets()[1].params,
        critic_target,
        "the critics' targets did not follow the critics during the warm-up"
    );
    assert!(
        step(&mut td3).actor_loss.is_none(),
        "update 5 is not a policy step"
    );
    assert!(
        step(&mut td3).actor_loss.is_some(),
        "update 6: no actor step"
    );
    assert_ne!(td3.actor.params, actor, "update 6 left the actor as it was");
}

#[test]
fn behaviour_cloning_and_td3_bc_match_burn() {
    run(
        Td3Config {
            objective: Objective::Bc,
            pretrain_steps: 3,
            ..config()
        },
        None,
        true,
    );
    run(
        Td3Config {
            objective: Objective::Td3Bc,
            q_filter: true,
            bc_lambda: 0.5,
            ..config()
        },
        None,
        true,
    );
}

/// A potential that only has the default (burn autodiff) gradient: the path a flow takes.
struct Quadratic;

impl Potential for Quadratic {
    fn phi(
        &self,
        obs: burn::tensor::Tensor<2>,
        action: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        let rows = obs.dims()[0];
        let target = obs.slice([0..rows, 0..M]).tanh();
        (action - target).powi_scalar(2).sum_dim(1).neg()
    }
}

#[test]
fn a_potential_through_burns_autodiff_matches_burn() {
    run(config(), Some(&Quadratic), true);
}

#[test]
fn the_gan_potentials_hand_written_gradient_is_burns() {
    let mut rng = Rng::new(9);
    let mut gan = GanPotential::untrained(N, M, &[16, 16], 3.0, 2);
    gan.d_mean = -0.2;
    gan.d_std = 0.7;
    let rows = 40;
    let obs: Vec<f32> = (0..rows * N).map(|_| rng.normal() as f32).collect();
    let act: Vec<f32> = (0..rows * M).map(|_| rng.range(-1.0, 1.0) as f32).collect();
    for floor in [0.0, 1.0] {
        gan.floor = floor;
        for ascent in [false, true] {
            let (v, g) = gan.phi_and_grad(&obs, &act, N, M, ascent);
            // The trait's default: burn's autodiff through `phi`/`ascent`.
            let (rv, rg) = Autodiff(&gan).phi_and_grad(&obs, &act, N, M, ascent);
            for (a, b) in v.iter().zip(&rv).chain(g.iter().zip(&rg)) {
                assert!(
                    (a - b).abs() < 1e-4 * (1.0 + b.abs()),
                    "floor {floor}, ascent {ascent}: {a} vs {b}"
                );
            }
            assert!(
                g.iter().any(|x| x.abs() > 1e-3),
                "a gradient that is not zero"
            );
        }
    }
}

#[test]
fn clipped_targets_match_burn() {
    let gan = GanPotential::untrained(N, M, &[16, 16], 2.0, 4);
    // The buffer's rewards run from about -4 to 0: bounds of [-0.05, 0] clip from both sides.
    let clipped = Td3Config {
        clip_targets: true,
        reward_range: [-0.05, 0.0],
        ..config()
    };
    run(clipped.clone(), None, false);
    run(clipped.clone(), Some(&gan), true);
    run(
        Td3Config {
            bootstrap_on_timeout: false,
            ..clipped
        },
        Some(&gan),
        true,
    );
}

/// A long trajectory's exact shaped values: `Q~_t = sum_i gamma^i r~_{t+i}` with
/// `r~_t = r_t + gamma * Phi_{t+1} - Phi_t`, the value the critic's target estimates.
fn shaped_values(rewards: &[f32], phi: &[f32], gamma: f32) -> Vec<f32> {
    let mut q = vec![0.0f32; rewards.len() + 1];
    for t in (0..rewards.len()).rev() {
        q[t] = rewards[t] + gamma * phi[t + 1] - phi[t] + gamma * q[t + 1];
    }
    q
}

#[test]
fn a_target_lies_in_its_bounds_and_meets_them_when_every_reward_is_at_one() {
    let (gamma, steps) = (0.975f32, 3000);
    let mut rng = Rng::new(21);
    let phi: Vec<f32> = (0..=steps).map(|_| 4.0 * rng.normal() as f32).collect();
    for (lo, hi) in [(-1.0f32, 0.0f32), (-1.0, -0.5), (0.5, 2.0)] {
        let bounds = [lo as f64, hi as f64];
        let draws: Vec<f32> = (0..steps).map(|_| rng.range(0.0, 1.0) as f32).collect();
        for (kind, rewards) in [
            ("random", draws.iter().map(|u| lo + (hi - lo) * u).collect()),
            ("all lo", vec![lo; steps]),
            ("all hi", vec![hi; steps]),
        ] {
            let rewards: Vec<f32> = rewards;
            let q = shaped_values(&rewards, &phi, gamma);
            for t in [0, 10, 500] {
                // A one-step row, its shaping kept; one whose shaping is cut at a time limit it
                // bootstraps through; one at a terminal state; a 3-step row.
                let discount3 = gamma.powi(3);
                let reward3 = rewards[t] + gamma * rewards[t + 1] + gamma * gamma * rewards[t + 2];
                let rows = [
                    (
                        "one step",
                        rewards[t] + gamma * phi[t + 1] - phi[t] + gamma * q[t + 1],
                        gamma,
                        1.0,
                        0.0,
                        phi[t + 1],
                    ),
                    (
                        "cut, bootstrapped",
                        rewards[t] + gamma * q[t + 1],
                        gamma,
                        1.0,
                        1.0,
                        phi[t + 1],
                    ),
                    ("terminal", rewards[t], gamma, 0.0, 1.0, phi[t + 1]),
                    (
                        "three steps",
                        reward3 + discount3 * phi[t + 3] - phi[t] + discount3 * q[t + 3],
                        discount3,
                        1.0,
                        0.0,
                        phi[t + 3],
                    ),
                ];
                for (row, y, discount, continuing, cut, phi_next) in rows {
                    let (low, high) =
                        target_bounds(bounds, gamma, discount, continuing, cut, phi[t], phi_next);
                    let at = format!(
                        "{row} at step {t}, rewards {kind} in [{lo}, {hi}]: y {y}, bounds [{low}, {high}]"
                    );
                    let tol = 1e-3 * (1.0 + y.abs());
                    assert!(low <= high, "{at}");
                    assert!(y >= low - tol && y <= high + tol, "{at}");
                    match kind {
                        "all lo" => assert!((y - low).abs() <= tol, "{at}"),
                        "all hi" => assert!((y - high).abs() <= tol, "{at}"),
                        _ => {}
                    }
                }
            }
        }
    }
}

#[test]
fn an_unshaped_critic_learns_the_tasks_reward_and_the_advice_fades_out_of_the_actor() {
    let mut rng = Rng::new(17);
    let buffer = buffer(&mut rng);
    let demos = demos(&mut rng);
    let gan = GanPotential::untrained(N, M, &[16, 16], 2.0, 4);
    // The weights after `updates` updates: actor, then both critics.
    let after =
        |updates: usize, shaped_critic: bool, fade: usize, potential: Option<&GanPotential>| {
            let mut td3 = Td3::new(
                Td3Config {
                    shaped_critic,
                    critic_fade: fade,
                    ..config()
                },
                N,
                M,
            );
            let mut sampler = Rng::new(5);
            for _ in 0..updates {
                let batch = buffer.sample(64, &mut sampler);
                td3.update(&batch, potential.map(|p| p as &dyn Potential), Some(&demos));
            }
            [
                td3.actor.params,
                td3.critics[0].params.clone(),
                td3.critics[1].params.clone(),
            ]
        };
    let plain = after(1, true, 1_000, None);
    let unshaped = after(1, false, 1_000, Some(&gan));
    let shaped = after(1, true, 1_000, Some(&gan));
    assert_eq!(
        unshaped[1..],
        plain[1..],
        "an unshaped critic's step saw the potential"
    );
    assert_ne!(
        shaped[1..],
        plain[1..],
        "a shaped critic's step did not see the potential"
    );
    // While the fade runs, the advice moves the actor.
    assert_ne!(
        after(2, false, 1_000, Some(&gan))[0],
        after(2, false, 1_000, None)[0],
        "the potential left the actor's first step as it was"
    );
    // Once the fade is over (w = 1 from the first actor step at update 2), the run is plain
    // TD3: the potential is out of the actor's objective and was never in the critics'.
    assert_eq!(
        after(6, false, 2, Some(&gan)),
        after(6, false, 2, None),
        "after the fade the potential still changed the update"
    );
}

/// The fade tests' world: a replay buffer, demonstrations and an untrained GAN potential.
struct FadeBench {
    buffer: ReplayBuffer,
    demos: Demos,
    gan: GanPotential,
}

impl FadeBench {
    fn new(seed: u64) -> Self {
        let mut rng = Rng::new(seed);
        let buffer = buffer(&mut rng);
        let demos = demos(&mut rng);
        let gan = GanPotential::untrained(N, M, &[16, 16], 2.0, 4);
        Self { buffer, demos, gan }
    }

    /// A learner with the unshaped critic and a fade of `critic_fade` updates; `keys` sets
    /// the fade's other keys.
    fn learner(critic_fade: usize, keys: impl FnOnce(&mut Td3Config)) -> Td3 {
        let mut config = Td3Config {
            shaped_critic: false,
            critic_fade,
            ..config()
        };
        keys(&mut config);
        Td3::new(config, N, M)
    }

    /// `updates` updates with the potential and the demonstrations, batches drawn by `sampler`.
    fn step(&self, td3: &mut Td3, sampler: &mut Rng, updates: usize) {
        for _ in 0..updates {
            let batch = self.buffer.sample(64, sampler);
            td3.update(&batch, Some(&self.gan as &dyn Potential), Some(&self.demos));
        }
    }
}

#[test]
fn with_fade_evidence_the_weight_waits_for_rewards_and_the_count_is_checkpointed() {
    let bench = FadeBench::new(23);
    let fresh = |fade_evidence: u64| {
        FadeBench::learner(8, |c| {
            c.fade_on_reward = true;
            c.fade_evidence = fade_evidence;
        })
    };
    // One reward: the uncapped fade runs on its clock, the capped one stays at 1 / 4.
    let (mut capped, mut clocked) = (fresh(4), fresh(0));
    let (mut s1, mut s2) = (Rng::new(7), Rng::new(7));
    for td3 in [&mut capped, &mut clocked] {
        td3.note_reward(-1.0);
        td3.note_reward(0.0);
    }
    assert_eq!(capped.rewarded, 1, "a floor reward was counted");
    bench.step(&mut capped, &mut s1, 6);
    bench.step(&mut clocked, &mut s2, 6);
    assert!((clocked.critic_weight(true) - 0.75).abs() < 1e-6);
    assert!(
        (capped.critic_weight(true) - 0.25).abs() < 1e-6,
        "w {} with one reward of four",
        capped.critic_weight(true)
    );
    assert_ne!(
        capped.actor.params, clocked.actor.params,
        "the cap left the actor's steps as the clock's"
    );
    // More rewards lift the cap: w is the clock's again, and stays under 1 until both allow.
    for _ in 0..3 {
        capped.note_reward(-0.5);
    }
    assert_eq!(capped.rewarded, 4);
    assert!((capped.critic_weight(true) - 0.75).abs() < 1e-6);
    bench.step(&mut capped, &mut s1, 4);
    assert_eq!(capped.critic_weight(true), 1.0);
    assert_eq!(
        capped.critic_weight(false),
        1.0,
        "without a potential w is 1"
    );
    // Where the count stays ahead of the clock, the bits are the uncapped fade's.
    let (mut ahead, mut plain) = (fresh(1), fresh(0));
    let (mut s3, mut s4) = (Rng::new(9), Rng::new(9));
    ahead.note_reward(0.0);
    plain.note_reward(0.0);
    bench.step(&mut ahead, &mut s3, 10);
    bench.step(&mut plain, &mut s4, 10);
    assert_eq!(ahead.actor.params, plain.actor.params);
    // The count survives a checkpoint.
    let dir = std::env::temp_dir().join(format!("advice-fade-evidence-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("td3.safetensors");
    capped.save(&path, &[]).unwrap();
    let mut restored = fresh(4);
    restored.restore(&path).unwrap();
    assert_eq!(restored.rewarded, 4);
    assert_eq!(restored.critic_weight(true), capped.critic_weight(true));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn with_fade_deadline_the_fade_starts_by_the_deadline_without_a_reward() {
    let bench = FadeBench::new(29);
    let fresh = |fade_deadline: u64| {
        FadeBench::learner(4, |c| {
            c.fade_on_reward = true;
            c.fade_deadline = fade_deadline;
        })
    };
    // No reward: without a deadline the advice holds; with one at update 2 the fade starts
    // there, and a reward after it does not move the start.
    let (mut due, mut waiting) = (fresh(2), fresh(0));
    let (mut s1, mut s2) = (Rng::new(3), Rng::new(3));
    bench.step(&mut due, &mut s1, 1);
    assert_eq!(
        due.critic_weight(true),
        0.0,
        "the fade started before its deadline"
    );
    bench.step(&mut due, &mut s1, 2);
    bench.step(&mut waiting, &mut s2, 3);
    assert_eq!(waiting.critic_weight(true), 0.0);
    assert!((due.critic_weight(true) - 0.25).abs() < 1e-6);
    due.note_reward(0.0);
    bench.step(&mut due, &mut s1, 1);
    assert!((due.critic_weight(true) - 0.5).abs() < 1e-6);
    assert_ne!(due.actor.params, waiting.actor.params);
    // A reward before the deadline starts the fade as without one, bit for bit.
    let (mut early, mut plain) = (fresh(5), fresh(0));
    let (mut s3, mut s4) = (Rng::new(4), Rng::new(4));
    bench.step(&mut early, &mut s3, 1);
    bench.step(&mut plain, &mut s4, 1);
    early.note_reward(0.0);
    plain.note_reward(0.0);
    bench.step(&mut early, &mut s3, 8);
    bench.step(&mut plain, &mut s4, 8);
    assert_eq!(early.critic_weight(true), 1.0);
    assert_eq!(early.actor.params, plain.actor.params);
}

#[test]
fn with_fade_on_reward_the_advice_holds_until_a_reward_is_noted_and_the_mark_is_checkpointed() {
    let bench = FadeBench::new(19);
    let fresh = |fade_on_reward: bool| FadeBench::learner(4, |c| c.fade_on_reward = fade_on_reward);
    let (mut gated, mut timed) = (fresh(true), fresh(false));
    let (mut s1, mut s2) = (Rng::new(5), Rng::new(5));
    // Rewards at the floor (-1) are not the task's reward.
    gated.note_reward(-1.0);
    timed.note_reward(-1.0);
    bench.step(&mut gated, &mut s1, 6);
    bench.step(&mut timed, &mut s2, 6);
    assert_eq!(gated.rewarded_at, None, "a floor reward started the fade");
    assert_eq!(
        gated.critic_weight(true),
        0.0,
        "the fade ran before any reward"
    );
    assert_eq!(
        timed.critic_weight(true),
        1.0,
        "the timed fade of 4 updates is not over at 6"
    );
    assert_eq!(
        gated.critic_weight(false),
        1.0,
        "without a potential w is 1"
    );
    assert_ne!(
        gated.actor.params, timed.actor.params,
        "holding the advice left the actor's steps as the timed fade's"
    );
    // The first reward above the floor starts the fade at the present update.
    gated.note_reward(-0.5);
    gated.note_reward(0.0);
    assert_eq!(gated.rewarded_at, Some(6));
    bench.step(&mut gated, &mut s1, 2);
    assert!(
        (gated.critic_weight(true) - 0.5).abs() < 1e-6,
        "w two updates into a fade of 4"
    );
    // The mark survives a checkpoint, and a learner restored from one written before any
    // reward has none.
    let dir = std::env::temp_dir().join(format!("advice-fade-on-reward-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("td3.safetensors");
    gated.save(&path, &[]).unwrap();
    let mut restored = fresh(true);
    restored.restore(&path).unwrap();
    assert_eq!(restored.rewarded_at, Some(6));
    assert_eq!(restored.critic_weight(true), gated.critic_weight(true));
    fresh(true).save(&path, &[]).unwrap();
    restored.restore(&path).unwrap();
    assert_eq!(
        restored.rewarded_at, None,
        "a checkpoint without the mark restored one"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn shaped_updates_give_the_same_bits_on_one_thread_and_on_two() {
    // Odd row counts, so that the halves differ in size.
    let config = Td3Config {
        batch_size: 63,
        demo_batch_size: 17,
        ..config()
    };
    let mut gan = GanPotential::untrained(N, M, &[16, 16], 2.0, 4);
    gan.floor = 1.5;
    let on = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut rng = Rng::new(11);
            let buffer = buffer(&mut rng);
            let demos = demos(&mut rng);
            let mut td3 = Td3::new(config.clone(), N, M);
            let mut losses = Vec::new();
            for _ in 0..8 {
                let s = td3.update(
                    &buffer.sample(config.batch_size, &mut rng),
                    Some(&gan),
                    Some(&demos),
                );
                losses.push((s.critic_loss.to_bits(), s.actor_loss.map(f32::to_bits)));
            }
            let mut params = td3.actor.params.clone();
            for net in td3.critics.iter().chain(td3.targets()) {
                params.extend_from_slice(&net.params);
            }
            (
                losses,
                params.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            )
        })
    };
    let (one, two) = (on(1), on(2));
    assert!(one.0.iter().any(|(_, a)| a.is_some()), "no actor step ran");
    assert_eq!(one.0, two.0, "losses differ between one thread and two");
    assert!(one.1 == two.1, "weights differ between one thread and two");
}

const TARGET: [f32; M] = [0.6, -0.4, 0.2];

/// `TARGET` once per row of `action`.
fn target_rows(action: &burn::tensor::Tensor<2>) -> burn::tensor::Tensor<2> {
    burn::tensor::Tensor::<1>::from_floats(TARGET, &action.device())
        .reshape([1, M])
        .repeat_dim(0, action.dims()[0])
}

/// The mean distance of the actor's actions from `TARGET` over 200 of the buffer's states.
fn distance_to_target(td3: &Td3, buffer: &ReplayBuffer) -> f32 {
    let states = buffer.sample(200, &mut Rng::new(4)).obs;
    states
        .chunks(N)
        .map(|s| {
            let s: Vec<f64> = s.iter().map(|&v| f64::from(v)).collect();
            let a = td3.act(&s);
            a.iter()
                .zip(TARGET)
                .map(|(a, t)| (a - t).powi(2))
                .sum::<f32>()
                .sqrt()
        })
        .sum::<f32>()
        / 200.0
}

/// A potential whose floored `Phi` is flat everywhere (a state-action pair far from every
/// demonstration) and whose ascent form still points at the action `target`.
struct Plateau;

impl Potential for Plateau {
    fn phi(
        &self,
        _obs: burn::tensor::Tensor<2>,
        action: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        action.sum_dim(1).mul_scalar(0.0)
    }

    fn ascent(
        &self,
        _obs: burn::tensor::Tensor<2>,
        action: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        let target = target_rows(&action);
        (action - target).powi_scalar(2).sum_dim(1).neg()
    }
}

#[test]
fn an_actor_off_a_flat_potential_climbs_its_ascent_form_only_when_asked() {
    let mut rng = Rng::new(23);
    let buffer = buffer(&mut rng);
    let demos = demos(&mut rng);
    // The actor after `updates` updates with the advice in the actor only, and its mean
    // distance to the target action over the buffer's first states.
    let after = |updates: usize, actor_ascent: bool, potential: Option<&dyn Potential>| {
        let mut td3 = Td3::new(
            Td3Config {
                shaped_critic: false,
                critic_fade: 10_000,
                actor_ascent,
                ..config()
            },
            N,
            M,
        );
        let mut sampler = Rng::new(9);
        for _ in 0..updates {
            let batch = buffer.sample(64, &mut sampler);
            td3.update(&batch, potential, Some(&demos));
        }
        let distance = distance_to_target(&td3, &buffer);
        (td3.actor.params.clone(), distance)
    };
    // The floored potential is flat, so its gradient leaves the actor to the critic; its
    // ascent form brings the actor's actions to the target.
    let (flat, flat_distance) = after(60, false, Some(&Plateau));
    let (climbed, climbed_distance) = after(60, true, Some(&Plateau));
    assert!(climbed != flat, "the ascent form left the actor as it was");
    assert!(
        climbed_distance < 0.5 * flat_distance,
        "the ascent form's actor is {climbed_distance} from the target, the floored one's {flat_distance}"
    );
    // With a shaped critic the setting is ignored: the critic's value carries `-Phi`.
    let shaped = |actor_ascent| {
        let mut td3 = Td3::new(
            Td3Config {
                actor_ascent,
                ..config()
            },
            N,
            M,
        );
        let mut sampler = Rng::new(9);
        for _ in 0..6 {
            td3.update(
                &buffer.sample(64, &mut sampler),
                Some(&Plateau),
                Some(&demos),
            );
        }
        td3.actor.params
    };
    assert_eq!(
        shaped(true),
        shaped(false),
        "a shaped critic's actor climbed the ascent form"
    );
}

/// A potential with a narrow peak of squared width `.0` at the action `TARGET` and almost no
/// slope elsewhere: the gradient of `Phi` does not find it from most actions, a search over
/// actions does.
struct Needle(f32);

impl Potential for Needle {
    fn phi(
        &self,
        _obs: burn::tensor::Tensor<2>,
        action: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        let target = target_rows(&action);
        (action - target)
            .powi_scalar(2)
            .sum_dim(1)
            .mul_scalar(-1.0 / self.0)
            .exp()
    }
}

#[test]
fn the_greedy_pull_brings_the_actor_to_a_peak_its_gradient_misses_and_ends_with_the_fade() {
    let mut rng = Rng::new(29);
    let buffer = buffer(&mut rng);
    let demos = demos(&mut rng);
    let run = |updates: usize, greedy_candidates: usize, fade: usize| {
        let mut td3 = Td3::new(
            Td3Config {
                shaped_critic: false,
                critic_fade: fade,
                greedy_candidates,
                ..config()
            },
            N,
            M,
        );
        let mut sampler = Rng::new(9);
        for _ in 0..updates {
            let batch = buffer.sample(64, &mut sampler);
            td3.update(&batch, Some(&Needle(0.02)), Some(&demos));
        }
        let distance = distance_to_target(&td3, &buffer);
        (td3.actor.params.clone(), distance)
    };
    let (_, gradient_only) = run(80, 0, 10_000);
    let (_, pulled) = run(80, 32, 10_000);
    assert!(
        pulled < 0.5 * gradient_only,
        "with the pull the actor is {pulled} from the peak, with the gradient alone {gradient_only}"
    );
    // Once the fade is over (w = 1 from the first actor step), the pull weighs nothing and
    // the candidates are not even drawn: the run is the one without it.
    assert_eq!(
        run(6, 32, 2).0,
        run(6, 0, 2).0,
        "the pull outlived the fade"
    );
}

/// The actor's mean distance to `TARGET` after `updates` updates with the advice in the
/// actor only and the pull to the best of 8 candidates, on 64 states (each sampled at nearly
/// every update of a batch of 64).
fn pulled_distance(
    potential: &dyn Potential,
    updates: usize,
    greedy_memory: bool,
    greedy_gate: bool,
) -> f32 {
    let buffer = buffer_of(&mut Rng::new(31), 64);
    let mut td3 = Td3::new(
        Td3Config {
            shaped_critic: false,
            critic_fade: 10_000,
            greedy_candidates: 8,
            greedy_memory,
            greedy_gate,
            ..config()
        },
        N,
        M,
    );
    let mut sampler = Rng::new(9);
    for _ in 0..updates {
        td3.update(&buffer.sample(64, &mut sampler), Some(potential), None);
    }
    distance_to_target(&td3, &buffer)
}

#[test]
fn the_remembered_best_action_finds_a_peak_too_narrow_for_fresh_candidates() {
    let fresh = pulled_distance(&Needle(0.001), 300, false, false);
    let remembered = pulled_distance(&Needle(0.001), 300, true, false);
    assert!(
        remembered < 0.5 * fresh,
        "with the memory the actor is {remembered} from the peak, with fresh candidates only {fresh}"
    );
}

/// A narrow peak of 10 at `TARGET` beside a broad hill of 6 at `-TARGET`: the hill's slope
/// reaches the actions the actor starts from and is steeper than the pull.
struct PeakBesideHill;

impl Potential for PeakBesideHill {
    fn phi(
        &self,
        obs: burn::tensor::Tensor<2>,
        action: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        let hill = (action.clone() + target_rows(&action))
            .powi_scalar(2)
            .sum_dim(1)
            .mul_scalar(-1.0 / 0.3)
            .exp()
            .mul_scalar(0.6);
        (Needle(0.02).phi(obs, action) + hill).mul_scalar(10.0)
    }
}

#[test]
fn where_the_search_beats_the_actor_the_gate_leaves_the_pull_alone() {
    let ungated = pulled_distance(&PeakBesideHill, 1000, true, false);
    let gated = pulled_distance(&PeakBesideHill, 1000, true, true);
    assert!(
        gated < 0.5 * ungated,
        "with the gate the actor is {gated} from the higher peak, without it {ungated}"
    );
}

/// The mean distance of the actor's action from `action` over `states`.
fn distance_to(td3: &Td3, states: &[Vec<f64>], action: &[f32]) -> f32 {
    states
        .iter()
        .map(|s| {
            td3.act(s)
                .iter()
                .zip(action)
                .map(|(a, t)| (a - t).powi(2))
                .sum::<f32>()
                .sqrt()
        })
        .sum::<f32>()
        / states.len() as f32
}

#[test]
fn self_imitation_pulls_the_actor_to_its_own_rewarded_actions_where_their_return_beats_the_critic()
{
    let mut rng = Rng::new(31);
    let buffer = buffer(&mut rng);
    let states: Vec<Vec<f64>> = (0..20)
        .map(|_| (0..N).map(|_| rng.normal()).collect())
        .collect();
    let action = [0.7f32, -0.5, 0.3];
    let action64: Vec<f64> = action.iter().map(|&a| f64::from(a)).collect();
    // A learner of 300 updates that notes one 20-step episode of `rewards` (its last at the
    // goal, 0) from one of its actors, and a miss of another actor's between its steps.
    let train = |weight: f64, rewards: &dyn Fn(usize) -> f64| {
        let mut td3 = Td3::new(
            Td3Config {
                self_imitation: weight,
                self_imitation_batch: 32,
                ..config()
            },
            N,
            M,
        );
        for (t, s) in states.iter().enumerate() {
            td3.norm.update(s);
            let last = t + 1 == states.len();
            td3.note_step(7, s, &action64, rewards(t), last);
            td3.note_step(8, s, &[0.0; M], -1.0, last);
        }
        let mut sampler = Rng::new(5);
        let mut kept = Vec::new();
        for _ in 0..300 {
            td3.update(&buffer.sample(64, &mut sampler), None, None);
            kept.push(td3.self_imitation_kept);
        }
        let kept = kept.iter().sum::<f32>() / kept.len() as f32;
        (distance_to(&td3, &states, &action), kept, td3)
    };
    let paid = |t: usize| if t == 19 { 0.0 } else { -0.1 };
    let (off, _, plain) = train(0.0, &paid);
    assert!(
        plain.own_successes.is_empty(),
        "without self-imitation nothing is kept"
    );
    let (on, kept, td3) = train(2.0, &paid);
    assert_eq!(
        (td3.own_successes.len(), td3.own_successes.episodes()),
        (20, 1),
        "the goal-reaching episode is kept whole and the miss is not"
    );
    println!("distance to the rewarded action: {off:.3} without, {on:.3} with (kept {kept:.2})");
    assert!(
        kept > 0.5,
        "returns near 0 beat the critic's values: kept {kept}"
    );
    assert!(
        on < 0.5 * off,
        "the pull did not bring the actor to its rewarded action: {on} against {off}"
    );
    // The same episode with returns far below anything the critic believes: the filter
    // drops nearly every step, and the actor ends near where it would without the term.
    let dear = |t: usize| if t == 19 { 0.0 } else { -1000.0 };
    let (filtered, kept, _) = train(2.0, &dear);
    println!("with returns of -1000 a step: {filtered:.3} (kept {kept:.2})");
    assert!(
        kept < 0.1,
        "steps the critic values above their return still pulled: kept {kept}"
    );
    assert!(
        filtered > 0.8 * off,
        "the filtered term still pulled: {filtered} against {off} without"
    );
}
