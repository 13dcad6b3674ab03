//! The behaviour-cloning objectives: BC reproduces a demonstrator; lambda-TD3+BC with a tiny
//! lambda stays with it.

use advice_policy::Rng;
use advice_policy::replay::ReplayBuffer;
use advice_policy::td3::{Demos, Objective, Td3, Td3Config};

/// The demonstrator: a proportional controller towards the origin.
fn expert(p: &[f64]) -> Vec<f64> {
    p.iter().map(|x| (-3.0 * x).clamp(-1.0, 1.0)).collect()
}

fn setup(objective: Objective, q_filter: bool) -> (Td3, ReplayBuffer, Demos, Rng) {
    let config = Td3Config {
        hidden: vec![64, 64],
        batch_size: 64,
        demo_batch_size: 64,
        objective,
        bc_lambda: 1e-4,
        q_filter,
        policy_delay: 1,
        seed: 2,
        ..Default::default()
    };
    let mut td3 = Td3::new(config, 2, 2);
    let mut rng = Rng::new(3);
    let mut demos = Demos::default();
    let mut buffer = ReplayBuffer::new(2, 2, 10_000);
    for _ in 0..2000 {
        let p = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
        td3.norm.update(&p);
        let a = expert(&p);
        demos.obs.extend(p.iter().map(|&x| x as f32));
        demos.actions.extend(a.iter().map(|&x| x as f32));
        let next = [p[0] + 0.1 * a[0], p[1] + 0.1 * a[1]];
        buffer.push(&p, &a, -(next[0].hypot(next[1])), &next, false);
    }
    (td3, buffer, demos, rng)
}

/// [`setup`] after `updates` updates on its buffer and demonstrations.
fn updated(objective: Objective, updates: usize) -> (Td3, ReplayBuffer, Demos, Rng) {
    let (mut td3, buffer, demos, mut rng) = setup(objective, false);
    for _ in 0..updates {
        let batch = buffer.sample(64, &mut rng);
        td3.update(&batch, None, Some(&demos));
    }
    (td3, buffer, demos, rng)
}

fn imitation_error(td3: &Td3) -> f64 {
    let mut rng = Rng::new(77);
    (0..200)
        .map(|_| {
            let p = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            let (a, e) = (td3.act(&p), expert(&p));
            a.iter()
                .zip(&e)
                .map(|(x, y)| (*x as f64 - y).powi(2))
                .sum::<f64>()
        })
        .sum::<f64>()
        / 200.0
}

#[test]
fn behaviour_cloning_reproduces_the_demonstrator() {
    for (objective, q_filter) in [(Objective::Bc, false), (Objective::Td3Bc, false)] {
        let (mut td3, buffer, demos, mut rng) = setup(objective, q_filter);
        let before = imitation_error(&td3);
        for _ in 0..600 {
            let batch = buffer.sample(64, &mut rng);
            let stats = td3.update(&batch, None, Some(&demos));
            assert!(stats.actor_loss.is_some_and(f32::is_finite));
        }
        let after = imitation_error(&td3);
        eprintln!(
            "{objective:?} q_filter={q_filter}: squared action error {before:.3} -> {after:.4}"
        );
        assert!(
            after < 0.05 && after < before / 5.0,
            "{objective:?}: {before} -> {after}"
        );
    }
}

/// A potential peaked at the demonstrator's action: `-(a - expert(s))^2` per row.
struct Peaked;

impl advice_policy::td3::Potential for Peaked {
    fn phi(
        &self,
        obs: burn::tensor::Tensor<2>,
        action: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        let target = (obs.mul_scalar(-3.0)).clamp(-1.0, 1.0);
        (action - target).powi_scalar(2).sum_dim(1).neg()
    }
}

#[test]
fn pretraining_follows_the_potential_or_the_demonstrations() {
    // Ascent on a potential whose maximiser is the demonstrator, and BC: both reach it
    // before any transition is seen.
    for potential in [Some(Peaked), None] {
        let (td3, _, demos, _) = setup(Objective::Td3, false);
        let mut td3 = Td3::new(
            Td3Config {
                pretrain_steps: 400,
                ..td3.config.clone()
            },
            2,
            2,
        );
        for row in demos.obs.chunks(2) {
            td3.norm.update(&[row[0] as f64, row[1] as f64]);
        }
        let before = imitation_error(&td3);
        let loss = td3.pretrain(
            potential
                .as_ref()
                .map(|p| p as &dyn advice_policy::td3::Potential),
            &demos,
        );
        let after = imitation_error(&td3);
        eprintln!(
            "pretraining with potential={}: {before:.3} -> {after:.4} (last loss {loss:?})",
            potential.is_some()
        );
        assert!(after < 0.05 && after < before / 5.0, "{before} -> {after}");
    }
}

/// A potential that is NaN everywhere: a broken model file, say.
struct Broken;

impl advice_policy::td3::Potential for Broken {
    fn phi(
        &self,
        obs: burn::tensor::Tensor<2>,
        action: burn::tensor::Tensor<2>,
    ) -> burn::tensor::Tensor<2> {
        (obs.sum_dim(1) + action.sum_dim(1)).mul_scalar(f32::NAN)
    }
}

#[test]
fn a_non_finite_step_is_undone_and_counted() {
    let (mut td3, buffer, demos, mut rng) = setup(Objective::Td3, false);
    let probe = [0.3, -0.2];
    let before = td3.act(&probe);
    for _ in 0..4 {
        let batch = buffer.sample(64, &mut rng);
        td3.update(&batch, Some(&Broken), Some(&demos));
    }
    assert_eq!(td3.updates, 4);
    // Every critic and actor step was non-finite: all undone, the networks as they were.
    assert_eq!(td3.skipped, 8, "critic and actor steps undone");
    assert_eq!(td3.act(&probe), before);
    assert!(before.iter().all(|a| a.is_finite()));
}

#[test]
fn a_td3_checkpoint_round_trips_and_another_architecture_is_refused() {
    let (mut td3, buffer, demos, mut rng) = updated(Objective::Td3Bc, 20);
    let dir = std::env::temp_dir().join(format!("advice-td3-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("learn.safetensors");
    td3.save(&path, &[("policy_version", "7".into())]).unwrap();
    let config = td3.config.clone();
    let mut restored = Td3::new(
        Td3Config {
            seed: 99,
            ..config.clone()
        },
        2,
        2,
    );
    let probe = [0.4, 0.1];
    assert_ne!(restored.act(&probe), td3.act(&probe));
    restored.restore(&path).unwrap();
    assert_eq!(restored.act(&probe), td3.act(&probe));
    assert_eq!(restored.updates, 20);
    assert_eq!(restored.norm.mean(), td3.norm.mean());
    // Training goes on from the restored state.
    let batch = buffer.sample(64, &mut rng);
    let stats = restored.update(&batch, None, Some(&demos));
    assert!(stats.critic_loss.is_finite());
    // Another width: refused, and the learner keeps what it had.
    let mut other = Td3::new(
        Td3Config {
            hidden: vec![32, 32],
            ..config.clone()
        },
        2,
        2,
    );
    let kept = other.act(&probe);
    let err = other.restore(&path).unwrap_err().to_string();
    assert!(err.contains("learn.safetensors"), "{err}");
    assert_eq!(other.act(&probe), kept);
    // Another task (observation width): refused.
    let mut wider = Td3::new(config, 3, 2);
    assert!(wider.restore(&path).is_err());
    // A truncated file: refused, naming it.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = td3.restore(&path).unwrap_err().to_string();
    assert!(err.contains("learn.safetensors"), "{err}");
}

/// The actions of the published actor blob at 20 fixed states.
fn published(td3: &Td3) -> Vec<f64> {
    use advice_policy::Policy;
    let mut actor = advice_policy::actor::Actor::from_blob(&td3.actor_blob(1)).unwrap();
    let mut rng = Rng::new(11);
    (0..20)
        .flat_map(|_| {
            let obs = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            let mut action = [0.0; 2];
            actor.act(&obs, &mut action);
            action
        })
        .collect()
}

fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[test]
fn acting_with_the_target_actor_publishes_its_polyak_average() {
    let (mut online, buffer, demos, mut rng) = setup(Objective::Bc, false);
    let (mut target, _, _, _) = setup(Objective::Bc, false);
    target.config.act_with_target = true;
    // Before any update the two actors are one.
    assert_eq!(published(&online), published(&target));
    let (start_online, start_target) = (published(&online), published(&target));
    for _ in 0..50 {
        let b = buffer.sample(64, &mut rng);
        online.update(&b, None, Some(&demos));
        target.update(&b, None, Some(&demos));
    }
    // The same updates on both; what is published differs.
    let (moved_online, moved_target) = (
        distance(&start_online, &published(&online)),
        distance(&start_target, &published(&target)),
    );
    assert_ne!(published(&online), published(&target));
    // The average of 50 steps at tau 0.005 moves its actions far less than the actor's.
    assert!(
        moved_target > 0.0 && moved_target < 0.5 * moved_online,
        "target moved {moved_target}, online {moved_online}"
    );
}

#[test]
fn updates_at_the_papers_sizes_repeat_bit_for_bit_with_threaded_matmuls() {
    // 3 x 256 with batch 256 is past burn's threshold for multi-threaded matmuls, so this
    // runs the threaded path: the same seed must still give the same networks.
    let run = || {
        let config = Td3Config {
            hidden: vec![256, 256, 256],
            batch_size: 256,
            seed: 5,
            ..Default::default()
        };
        let mut td3 = Td3::new(config, 2, 2);
        let mut rng = Rng::new(6);
        let mut buffer = ReplayBuffer::new(2, 2, 1000);
        for _ in 0..1000 {
            let p = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
            let a = expert(&p);
            buffer.push(
                &p,
                &a,
                -p[0].hypot(p[1]),
                &[p[0] + 0.1 * a[0], p[1] + 0.1 * a[1]],
                false,
            );
        }
        for _ in 0..6 {
            let b = buffer.sample(256, &mut rng);
            td3.update(&b, None, None);
        }
        td3.actor_blob(1)
    };
    let first = run();
    for _ in 0..3 {
        assert_eq!(run(), first);
    }
}

#[test]
fn the_critics_value_and_action_gradient_agree_with_finite_differences_and_its_checkpoint() {
    let (td3, ..) = updated(Objective::Td3, 30);
    let obs = [0.4, -0.2, -0.7, 0.5, 0.1, 0.9];
    let actions = [0.3f32, -0.6, -0.1, 0.2, 0.8, 0.05];
    let (q, grad) = td3.q1_and_grad(&obs, &actions);
    assert_eq!((q.len(), grad.len()), (3, 6));
    // Row by row as all at once (to the rounding of another summation order).
    let near = |a: f32, b: f32| (a - b).abs() <= 1e-5 * a.abs().max(1.0);
    for r in 0..3 {
        let (qr, gr) = td3.q1_and_grad(&obs[2 * r..2 * r + 2], &actions[2 * r..2 * r + 2]);
        assert!(near(qr[0], q[r]), "row {r}: {} against {}", qr[0], q[r]);
        for k in 0..2 {
            assert!(
                near(gr[k], grad[2 * r + k]),
                "row {r}: {gr:?} against {grad:?}"
            );
        }
    }
    // The gradient is the slope of the value in each action component (a step small enough
    // to stay on one side of the ReLUs' kinks, large enough for f32's rounding).
    let eps = 1e-4f32;
    for k in 0..6 {
        let (mut up, mut down) = (actions, actions);
        up[k] += eps;
        down[k] -= eps;
        let r = k / 2;
        let slope =
            (td3.q1_and_grad(&obs, &up).0[r] - td3.q1_and_grad(&obs, &down).0[r]) / (2.0 * eps);
        assert!(
            (slope - grad[k]).abs() <= 0.01 * grad[k].abs().max(0.1),
            "component {k}: finite difference {slope}, gradient {}",
            grad[k]
        );
    }
    assert!(
        grad.iter().any(|g| g.abs() > 1e-4),
        "a flat critic: {grad:?}"
    );
    // A restored checkpoint values the pairs the same.
    let path =
        std::env::temp_dir().join(format!("advice-td3-q1-{}.safetensors", std::process::id()));
    td3.save(&path, &[]).unwrap();
    let mut restored = Td3::new(
        Td3Config {
            seed: 5,
            ..td3.config.clone()
        },
        2,
        2,
    );
    assert_ne!(restored.q1_and_grad(&obs, &actions).0, q);
    restored.restore(&path).unwrap();
    std::fs::remove_file(&path).unwrap();
    assert_eq!(restored.q1_and_grad(&obs, &actions), (q, grad));
}
