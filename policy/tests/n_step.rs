//! n-step rows in the TD3 update: a row spanning `k` steps is discounted by `gamma^k`, and with
//! `n_step > 1` the shaping is kept at an episode's time limit (one bootstraps through it).

use advice_policy::Rng;
use advice_policy::gan::GanPotential;
use advice_policy::replay::Batch;
use advice_policy::td3::{Potential, Td3, Td3Config};

const N: usize = 4;
const M: usize = 2;
const ROWS: usize = 64;

fn batch(steps: f32, done: f32) -> Batch {
    let mut rng = Rng::new(5);
    let mut v = |len: usize| -> Vec<f32> { (0..len).map(|_| rng.normal() as f32).collect() };
    let obs = v(ROWS * N);
    let next_obs = v(ROWS * N);
    let action = v(ROWS * M).iter().map(|a| a.clamp(-1.0, 1.0)).collect();
    let reward = v(ROWS).iter().map(|r| -r.abs()).collect();
    Batch {
        size: ROWS,
        obs,
        action,
        reward,
        next_obs,
        done: vec![done; ROWS],
        steps: vec![steps; ROWS],
    }
}

fn config(gamma: f64, n_step: usize) -> Td3Config {
    Td3Config {
        hidden: vec![32, 32],
        batch_size: ROWS,
        gamma,
        n_step,
        seed: 3,
        ..Td3Config::default()
    }
}

/// Critic losses of five updates on the same batch.
fn losses(config: Td3Config, batch: &Batch, potential: Option<&dyn Potential>) -> Vec<f32> {
    let mut td3 = Td3::new(config, N, M);
    (0..5)
        .map(|_| td3.update(batch, potential, None).critic_loss)
        .collect()
}

#[test]
fn a_row_of_k_steps_is_discounted_by_gamma_to_the_k() {
    let two_steps = losses(config(0.9, 3), &batch(2.0, 0.0), None);
    let as_one_step = losses(config(0.81, 1), &batch(1.0, 0.0), None);
    let one_step = losses(config(0.9, 1), &batch(1.0, 0.0), None);
    for (a, b) in two_steps.iter().zip(&as_one_step) {
        assert!(
            (a - b).abs() <= 1e-5 * a.abs().max(1.0),
            "{two_steps:?} vs {as_one_step:?}"
        );
    }
    assert!(
        two_steps
            .iter()
            .zip(&one_step)
            .any(|(a, b)| (a - b).abs() > 1e-4 * a.abs().max(1.0)),
        "the step count changed nothing: {two_steps:?} vs {one_step:?}"
    );
}

#[test]
fn n_step_rows_keep_the_shaping_at_the_time_limit_and_one_step_rows_cut_it() {
    let phi = GanPotential::untrained(N, M, &[16], 3.0, 9);
    let shaping = |n_step: usize, done: f32| {
        let mut td3 = Td3::new(config(0.9, n_step), N, M);
        td3.update(&batch(1.0, done), Some(&phi), None).shaping_mean
    };
    assert_eq!(
        shaping(1, 1.0),
        0.0,
        "one-step rows: no shaping at an episode's end"
    );
    let kept = shaping(3, 1.0);
    assert!(kept != 0.0);
    assert_eq!(
        kept,
        shaping(3, 0.0),
        "n-step rows: the same shaping at the end as elsewhere"
    );
    assert_eq!(
        shaping(1, 0.0),
        kept,
        "and the same as a one-step row's inside an episode"
    );
}
