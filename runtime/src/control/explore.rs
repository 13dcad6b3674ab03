//! The training episodes' exploration: with `control.random_action_probability` a uniform
//! random action in place of the actor's, else Gaussian noise of `control.exploration_noise`
//! on it (correlated in time by `control.noise_correlation`). Once a training episode of the
//! run has ended successful, both are scaled by `control.exploration_after_success`: a run
//! explores fully until it has found the task's goal, and after that nearer the policy it
//! evaluates, so that the critic learns that policy's value from episodes that mostly do what
//! it does (docs/learning.md, "Half the exploration").

use advice_policy::Rng;
use advice_policy::noise::ExplorationNoise;

/// The exploration of one control process's training episodes.
#[derive(Debug, Clone)]
pub struct Exploration {
    noise: ExplorationNoise,
    std: f64,
    random_probability: f64,
    after_success: f64,
    found: bool,
}

impl Exploration {
    /// Exploration of `dim` action components with noise `std` (correlation `rho`), random
    /// actions with probability `random_probability`, and both scaled by `after_success`
    /// once [`Self::episode_ended`] has seen a success; `found` for a resumed run whose log
    /// already holds one.
    pub fn new(
        dim: usize,
        std: f64,
        rho: f64,
        random_probability: f64,
        after_success: f64,
        found: bool,
    ) -> Self {
        let mut exploration = Self {
            noise: ExplorationNoise::new(dim, std, rho),
            std,
            random_probability,
            after_success,
            found,
        };
        exploration.noise.set_std(std * exploration.scale());
        exploration
    }

    /// The factor on the exploration now: `after_success` once a training episode has
    /// succeeded, 1 before.
    fn scale(&self) -> f64 {
        if self.found { self.after_success } else { 1.0 }
    }

    /// Whether a training episode of the run has ended successful.
    #[cfg(test)]
    pub fn found(&self) -> bool {
        self.found
    }

    /// The probability of a random action now.
    pub fn random_probability(&self) -> f64 {
        self.random_probability * self.scale()
    }

    /// A new episode: correlated noise starts anew.
    pub fn reset(&mut self) {
        self.noise.reset();
    }

    /// A training episode ended; the first successful one scales the exploration.
    pub fn episode_ended(&mut self, success: bool) {
        if success && !self.found {
            self.found = true;
            self.noise.set_std(self.std * self.scale());
        }
    }

    /// Explores around `action` with draws from `rng`: a uniform random action, or noise.
    pub fn perturb(&mut self, rng: &mut Rng, action: &mut [f64]) {
        if rng.uniform() < self.random_probability() {
            action.iter_mut().for_each(|a| *a = rng.range(-1.0, 1.0));
        } else {
            self.noise.perturb(rng, action);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Over `n` draws around the action [0.25, -0.25] from a fresh stream: the share of
    /// draws that changed it (with no noise, the random ones) and the spread of the change.
    fn draws(e: &mut Exploration, n: usize) -> (f64, f64) {
        let mut rng = Rng::new(7);
        let (mut changed, mut sum2) = (0usize, 0.0);
        for _ in 0..n {
            let mut a = [0.25, -0.25];
            e.reset();
            e.perturb(&mut rng, &mut a);
            changed += usize::from(a != [0.25, -0.25]);
            sum2 += (a[0] - 0.25).powi(2) + (a[1] + 0.25).powi(2);
        }
        (changed as f64 / n as f64, (sum2 / (2 * n) as f64).sqrt())
    }

    #[test]
    fn exploration_is_the_plain_scheme_until_a_success_and_scaled_after_it() {
        // The plain scheme, draw for draw, until a success.
        let mut e = Exploration::new(2, 0.1, 0.0, 0.4, 0.5, false);
        let (mut a, mut b) = (Rng::new(3), Rng::new(3));
        for _ in 0..200 {
            let (mut x, mut y) = ([0.2, -0.3], [0.2, -0.3]);
            e.perturb(&mut a, &mut x);
            if b.uniform() < 0.4 {
                y.iter_mut().for_each(|v| *v = b.range(-1.0, 1.0));
            } else {
                advice_policy::noise::add_gaussian(&mut b, 0.1, &mut y);
            }
            assert_eq!(x, y);
        }
        // Random actions alone (no noise): a failed episode changes nothing, the first
        // success halves their share, a later one does not halve it again.
        let mut random = Exploration::new(2, 0.0, 0.0, 0.4, 0.5, false);
        random.episode_ended(false);
        assert!(!random.found());
        let (share, _) = draws(&mut random, 20_000);
        assert!((share - 0.4).abs() < 0.015, "random share {share}");
        random.episode_ended(true);
        random.episode_ended(true);
        assert!(random.found());
        assert_eq!(random.random_probability(), 0.2);
        let (share, _) = draws(&mut random, 20_000);
        assert!((share - 0.2).abs() < 0.015, "random share {share}");
        // Noise alone (no random actions): its spread halves with the first success.
        let mut noise = Exploration::new(2, 0.1, 0.0, 0.0, 0.5, false);
        let (_, spread) = draws(&mut noise, 20_000);
        assert!((spread - 0.1).abs() < 0.003, "noise std {spread}");
        noise.episode_ended(true);
        let (_, spread) = draws(&mut noise, 20_000);
        assert!((spread - 0.05).abs() < 0.0015, "noise std {spread}");
        // A resumed run whose log holds a success starts scaled.
        let mut resumed = Exploration::new(2, 0.1, 0.0, 0.4, 0.5, true);
        e.episode_ended(true);
        assert_eq!(draws(&mut resumed, 2_000), draws(&mut e, 2_000));
    }

    #[test]
    fn a_factor_of_one_draws_the_same_actions_after_a_success_as_before() {
        let mut once = Exploration::new(3, 0.2, 0.9, 0.2, 1.0, false);
        let mut never = Exploration::new(3, 0.2, 0.9, 0.2, 1.0, false);
        once.episode_ended(true);
        let (mut a, mut b) = (Rng::new(11), Rng::new(11));
        for step in 0..500 {
            if step % 40 == 0 {
                once.reset();
                never.reset();
            }
            let (mut x, mut y) = ([0.1; 3], [0.1; 3]);
            once.perturb(&mut a, &mut x);
            never.perturb(&mut b, &mut y);
            assert_eq!(x, y);
        }
    }
}
