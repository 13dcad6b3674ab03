//! `advice-policy`: the learning side of `advice`.
//!
//! This crate owns everything that decides actions: seeded randomness ([`Rng`]) and the
//! [`Policy`] interface the episode loop calls. It does no IPC and no I/O.

pub mod actor;
pub mod checkpoint;
pub mod dense;
pub mod flow;
pub mod gail;
pub mod gan;
pub mod nets;
pub mod noise;
pub mod replay;
mod rng;
pub mod sil;
pub mod td3;
pub mod td3_burn;

pub use actor::{Actor, ActorWeights, BlobError};
pub use rng::Rng;

/// Something that maps an observation to an action in `[-1, 1]^n`, once per policy step.
pub trait Policy {
    /// Writes the action for `obs` into `action`. Called on the control path: must not block.
    fn act(&mut self, obs: &[f64], action: &mut [f64]);

    /// Called at the start of every episode. The default does nothing.
    fn reset(&mut self) {}
}

/// Uniformly random actions in `[-1, 1]`.
pub struct RandomPolicy {
    rng: Rng,
}

impl RandomPolicy {
    /// A random policy whose actions follow from `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: Rng::new(seed),
        }
    }
}

impl Policy for RandomPolicy {
    fn act(&mut self, _obs: &[f64], action: &mut [f64]) {
        action
            .iter_mut()
            .for_each(|a| *a = self.rng.range(-1.0, 1.0));
    }
}
