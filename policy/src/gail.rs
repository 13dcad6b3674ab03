//! GAIL (Ho and Ermon 2016) as a baseline, with TD3 as the policy learner: a discriminator
//! `D(s, a)` (logits) trained online to tell demonstrated pairs (label 1) from the policy's
//! replayed pairs (label 0), and the reward `r = -log(1 - sigmoid(D(s, a))) = softplus(D)`
//! in place of the task's reward. The demonstrations enter as a reward to imitate, not as
//! advice: with suboptimal demonstrations the best the agent can do is the demonstrator.

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Device;
use burn::tensor::activation::softplus;
use serde::{Deserialize, Serialize};

use crate::Rng;
use crate::nets::{Mlp, RunningNorm, tensor2, values};
use crate::td3::{Demos, sample_rows};

/// The `[learn.gail]` settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GailConfig {
    /// Replace the task reward by the discriminator's (the GAIL baseline).
    pub enabled: bool,
    /// Discriminator hidden widths.
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub lr: f64,
    /// Discriminator steps after every episode.
    pub steps_per_episode: usize,
    /// Rows of each class per discriminator step.
    pub batch_size: usize,
    /// Seed of the discriminator's initialisation and sampling.
    pub seed: u64,
}

impl Default for GailConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            hidden: vec![128, 128],
            lr: 3e-4,
            steps_per_episode: 10,
            batch_size: 128,
            seed: 1,
        }
    }
}

/// The discriminator and its optimizer.
pub struct Gail {
    config: GailConfig,
    disc: Mlp,
    opt: ModuleOptimizer,
    norm: RunningNorm,
    device: Device,
    obs_dim: usize,
    act_dim: usize,
    rng: Rng,
}

impl Gail {
    /// A fresh discriminator; observations are normalised by the demonstrations' statistics.
    pub fn new(config: GailConfig, demos: &Demos, obs_dim: usize, act_dim: usize) -> Self {
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(config.seed);
        let mut sizes = vec![obs_dim + act_dim];
        sizes.extend(&config.hidden);
        sizes.push(1);
        let disc = Mlp::new(&sizes, &device, &mut rng);
        let mut norm = RunningNorm::new(obs_dim);
        for row in demos.obs.chunks(obs_dim) {
            norm.update(&row.iter().map(|&v| v as f64).collect::<Vec<_>>());
        }
        Self {
            opt: AdamConfig::new().with_epsilon(1e-8).init(),
            config,
            disc,
            norm,
            device,
            obs_dim,
            act_dim,
            rng,
        }
    }

    fn logits(&self, obs: &[f32], actions: &[f32]) -> burn::tensor::Tensor<2> {
        let rows = obs.len() / self.obs_dim;
        let x: Vec<f32> = self
            .norm
            .normalize(obs)
            .chunks(self.obs_dim)
            .zip(actions.chunks(self.act_dim))
            .flat_map(|(o, a)| o.iter().chain(a).copied().collect::<Vec<_>>())
            .collect();
        self.disc
            .forward(tensor2(x, rows, self.obs_dim + self.act_dim, &self.device))
    }

    /// `steps_per_episode` steps of the logistic loss, demonstrations against the policy's
    /// pairs `(obs, actions)` (row-major, e.g. a replay batch). Returns the last loss.
    pub fn train(&mut self, demos: &Demos, obs: &[f32], actions: &[f32]) -> Option<f32> {
        let (n, m, b) = (self.obs_dim, self.act_dim, self.config.batch_size);
        let (demo_rows, policy_rows) = (demos.obs.len() / n, obs.len() / n);
        if demo_rows == 0 || policy_rows == 0 {
            return None;
        }
        let mut last = None;
        for _ in 0..self.config.steps_per_episode {
            let (eo, ea) = sample_rows(&demos.obs, &demos.actions, n, m, b, &mut self.rng);
            let (po, pa) = sample_rows(obs, actions, n, m, b, &mut self.rng);
            // -log sigmoid(D(expert)) - log(1 - sigmoid(D(policy))).
            let loss = softplus(self.logits(&eo, &ea).neg(), 1.0).mean()
                + softplus(self.logits(&po, &pa), 1.0).mean();
            let value = loss.clone().detach().into_scalar::<f32>();
            let grads = GradientsParams::from_grads(loss.backward(), &self.disc);
            let disc = self.disc.clone();
            let stepped = self.opt.step(self.config.lr, disc, grads);
            if value.is_finite() {
                self.disc = stepped;
            }
            last = Some(value);
        }
        last
    }

    /// The GAIL reward `softplus(D(s, a))` of each row.
    pub fn rewards(&self, obs: &[f32], actions: &[f32]) -> Vec<f32> {
        values(&softplus(self.logits(obs, actions), 1.0).detach())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_discriminator_rewards_demonstrated_actions_above_others() {
        let mut rng = Rng::new(5);
        let mut demos = Demos::default();
        let (mut po, mut pa) = (Vec::new(), Vec::new());
        for _ in 0..1000 {
            let s = rng.range(-1.0, 1.0) as f32;
            demos.obs.push(s);
            demos.actions.push(-s);
            po.push(s);
            pa.push(rng.range(-1.0, 1.0) as f32);
        }
        let config = GailConfig {
            steps_per_episode: 300,
            lr: 1e-3,
            ..GailConfig::default()
        };
        let mut gail = Gail::new(config, &demos, 1, 1);
        let loss = gail.train(&demos, &po, &pa).unwrap();
        assert!(loss < 1.2, "logistic loss {loss} (chance: 1.386)");
        let r_demo = gail.rewards(&[0.5], &[-0.5])[0];
        let r_other = gail.rewards(&[0.5], &[0.9])[0];
        assert!(r_demo > r_other + 0.5, "{r_demo} vs {r_other}");
    }
}
