//! Exploration noise on the actor's actions: independent Gaussian per step, or correlated
//! in time (a first-order autoregressive process, the discrete Ornstein-Uhlenbeck noise of
//! DDPG) with the same standard deviation.

use crate::Rng;

/// Gaussian noise of standard deviation `std` from `rng` added to each component of
/// `action`, clamped to `[-1, 1]`: the independent noise of the control loop's training and
/// evaluation episodes, the demonstrators and `advice values`.
pub fn add_gaussian(rng: &mut Rng, std: f64, action: &mut [f64]) {
    for a in action.iter_mut() {
        *a = (*a + std * rng.normal()).clamp(-1.0, 1.0);
    }
}

/// Gaussian action noise of standard deviation `std` whose consecutive values in an
/// episode have correlation `rho`: `z_t = rho * z_(t-1) + sqrt(1 - rho^2) * e_t`, `e_t`
/// standard normal, `z` drawn anew at the first draw after [`ExplorationNoise::reset`] (an
/// episode's start), so every draw's `z` is standard normal and the noise is `std * z`.
/// `rho = 0` is independent noise, [`add_gaussian`] itself. The state lives in a buffer
/// sized once, so a step allocates nothing.
#[derive(Debug, Clone)]
pub struct ExplorationNoise {
    std: f64,
    rho: f64,
    state: Vec<f64>,
    fresh: bool,
}

impl ExplorationNoise {
    /// Noise for `dim` action components.
    pub fn new(dim: usize, std: f64, rho: f64) -> Self {
        Self {
            std,
            rho,
            state: vec![0.0; dim],
            fresh: true,
        }
    }

    /// The noise's standard deviation from the next draw on.
    pub fn set_std(&mut self, std: f64) {
        self.std = std;
    }

    /// A new episode: the next draw starts the process anew.
    pub fn reset(&mut self) {
        self.fresh = true;
    }

    /// Draws this step's noise for every component from `rng` and adds it to `action`,
    /// clamped to `[-1, 1]`.
    pub fn perturb(&mut self, rng: &mut Rng, action: &mut [f64]) {
        if self.rho == 0.0 {
            return add_gaussian(rng, self.std, action);
        }
        let keep = (1.0 - self.rho * self.rho).sqrt();
        let fresh = std::mem::replace(&mut self.fresh, false);
        for (a, z) in action.iter_mut().zip(self.state.iter_mut()) {
            let e = rng.normal();
            *z = if fresh { e } else { self.rho * *z + keep * e };
            *a = (*a + self.std * *z).clamp(-1.0, 1.0);
        }
    }
}
