//! TD3 without shaping learns a small dense task: drive a point in the plane to the origin.
//! Budget: 4000 environment steps with one update each (64x64 networks). Threshold: the greedy
//! policy's mean return over 50 evaluation episodes beats -3.0 (random actions: about -11).

use advice_policy::Rng;
use advice_policy::replay::ReplayBuffer;
use advice_policy::td3::{Td3, Td3Config};

const STEPS: usize = 20;

fn step(p: [f64; 2], a: &[f32]) -> ([f64; 2], f64) {
    let next = [
        (p[0] + 0.1 * a[0] as f64).clamp(-1.0, 1.0),
        (p[1] + 0.1 * a[1] as f64).clamp(-1.0, 1.0),
    ];
    (next, -(next[0] * next[0] + next[1] * next[1]).sqrt())
}

fn evaluate(td3: &Td3, rng: &mut Rng, noise: Option<&mut Rng>) -> f64 {
    let _ = noise;
    let mut total = 0.0;
    for _ in 0..50 {
        let mut p = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
        for _ in 0..STEPS {
            let a = td3.act(&p);
            let (n, r) = step(p, &a);
            total += r;
            p = n;
        }
    }
    total / 50.0
}

#[test]
fn td3_learns_a_dense_point_reaching_task() {
    let config = Td3Config {
        hidden: vec![64, 64],
        batch_size: 128,
        demo_batch_size: 0,
        gamma: 0.95,
        seed: 3,
        ..Default::default()
    };
    let mut td3 = Td3::new(config, 2, 2);
    let mut buffer = ReplayBuffer::new(2, 2, 100_000);
    let mut rng = Rng::new(4);
    let before = evaluate(&td3, &mut Rng::new(99), None);
    let mut p = [0.0; 2];
    for t in 0..4000 {
        if t % STEPS == 0 {
            p = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
        }
        td3.norm.update(&p);
        let a: Vec<f32> = if t < 500 || rng.uniform() < 0.2 {
            vec![rng.range(-1.0, 1.0) as f32, rng.range(-1.0, 1.0) as f32]
        } else {
            td3.act(&p)
                .iter()
                .map(|&x| (x as f64 + 0.2 * rng.normal()).clamp(-1.0, 1.0) as f32)
                .collect()
        };
        let (next, r) = step(p, &a);
        let a64: Vec<f64> = a.iter().map(|&x| x as f64).collect();
        buffer.push(&p, &a64, r, &next, (t + 1) % STEPS == 0);
        p = next;
        if buffer.len() >= 256 {
            let batch = buffer.sample(128, &mut rng);
            let stats = td3.update(&batch, None, None);
            assert!(stats.critic_loss.is_finite());
        }
    }
    let after = evaluate(&td3, &mut Rng::new(99), None);
    eprintln!("mean return before {before:.2}, after {after:.2}");
    assert!(
        after > -3.0,
        "greedy return {after:.2} after 4000 steps (before: {before:.2})"
    );
}
