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
