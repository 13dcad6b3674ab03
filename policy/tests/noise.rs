//! The exploration noise: independent noise is the per-step Gaussian it replaces, and
//! correlated noise keeps its standard deviation with the asked correlation between steps.

use advice_policy::Rng;
use advice_policy::noise::ExplorationNoise;

/// `steps` steps of `episodes` episodes of the noise alone (actions at 0, far from the clamp
/// at `std` 0.1), one component.
fn samples(rho: f64, episodes: usize, steps: usize) -> Vec<Vec<f64>> {
    let mut rng = Rng::new(3);
    let mut noise = ExplorationNoise::new(1, 0.1, rho);
    (0..episodes)
        .map(|_| {
            (0..steps)
                .map(|t| {
                    if t == 0 {
                        noise.reset();
                    }
                    let mut a = [0.0];
                    noise.perturb(&mut rng, &mut a);
                    a[0]
                })
                .collect()
        })
        .collect()
}

fn lag_correlation(episodes: &[Vec<f64>], lag: usize) -> f64 {
    let (mut xy, mut xx) = (0.0, 0.0);
    for e in episodes {
        for t in lag..e.len() {
            xy += e[t] * e[t - lag];
            xx += e[t] * e[t];
        }
    }
    xy / xx
}

fn std_at(episodes: &[Vec<f64>], t: usize) -> f64 {
    let n = episodes.len() as f64;
    (episodes.iter().map(|e| e[t] * e[t]).sum::<f64>() / n).sqrt()
}

#[test]
fn independent_noise_is_the_per_step_gaussian() {
    let mut rng = Rng::new(8);
    let mut reference = Rng::new(8);
    let mut noise = ExplorationNoise::new(3, 0.2, 0.0);
    for t in 0..50 {
        if t % 10 == 0 {
            noise.reset();
        }
        let mut a = [0.5, -0.95, 0.0];
        noise.perturb(&mut rng, &mut a);
        let want = [0.5f64, -0.95, 0.0].map(|v| (v + 0.2 * reference.normal()).clamp(-1.0, 1.0));
        assert_eq!(a, want, "step {t}");
    }
}

#[test]
fn correlated_noise_keeps_its_std_and_has_the_asked_correlation() {
    for rho in [0.0, 0.5, 0.9] {
        let episodes = samples(rho, 2000, 40);
        for lag in [1, 3] {
            let c = lag_correlation(&episodes, lag);
            let want = rho.powi(lag as i32);
            assert!(
                (c - want).abs() < 0.03,
                "rho {rho}, lag {lag}: {c}, want {want}"
            );
        }
        // Every step, the first of an episode included, has the noise's std.
        for t in [0, 1, 20, 39] {
            let s = std_at(&episodes, t);
            assert!((s - 0.1).abs() < 0.006, "rho {rho}, step {t}: std {s}");
        }
    }
    // A new episode starts the process anew: no correlation across the boundary.
    let episodes = samples(0.9, 2000, 2);
    let across: f64 = episodes.windows(2).map(|w| w[0][1] * w[1][0]).sum::<f64>()
        / episodes.iter().map(|e| e[0] * e[0]).sum::<f64>();
    assert!(across.abs() < 0.05, "correlation across episodes {across}");
}

#[test]
fn add_gaussian_is_the_clamped_per_component_draw() {
    let (mut rng, mut reference) = (Rng::new(21), Rng::new(21));
    let mut a = [0.99, -0.2, 0.0, -0.999];
    advice_policy::noise::add_gaussian(&mut rng, 0.3, &mut a);
    let want =
        [0.99f64, -0.2, 0.0, -0.999].map(|v| (v + 0.3 * reference.normal()).clamp(-1.0, 1.0));
    assert_eq!(a, want);
    assert!(a.iter().all(|v| (-1.0..=1.0).contains(v)));
}
