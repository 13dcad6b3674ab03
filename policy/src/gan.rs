//! The GAN potential: a WGAN-GP critic `D` trained on demonstration pairs `x = (s, a)`;
//! `Phi(s, a) = eta * D(normalise(s), a)`.
//!
//! Critic loss `E[D(fake)] - E[D(real)] + lambda_gp * E[(||grad_xhat D(xhat)|| - 1)^2]` with
//! `xhat = e * real + (1 - e) * fake`. burn differentiates only once, so the input gradient of
//! the ReLU critic is written out as tensor operations over the same weights:
//! `grad_x D = (((1 * W_L^T) . m_{L-1}) W_{L-1}^T . ... . m_1) W_1^T`, where `m_l` are the
//! 0/1 masks of the hidden pre-activations (constant almost everywhere). Backpropagating the
//! penalty through that expression gives its exact parameter gradient.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::Rng;
use crate::nets::{Mlp, RunningNorm, soft_floor, tensor2, values};
use crate::td3::Potential;

/// WGAN-GP settings (reference values in the docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GanConfig {
    /// Hidden widths of critic and generator (ref 3 x 256).
    pub hidden: Vec<usize>,
    /// Latent dimension of the generator (uniform noise, ref 6).
    pub latent: usize,
    /// Gradient penalty weight (ref 0.1).
    pub lambda_gp: f64,
    /// Critic steps per generator step (ref 5).
    pub critic_steps: usize,
    /// Adam learning rate (ref 1e-4).
    pub lr: f64,
    /// Batch size.
    pub batch_size: usize,
    /// Generator steps.
    pub steps: usize,
    /// Scale of the potential: `Phi = eta * D`, or with `standardize`
    /// `Phi = eta * (D - mean_demo D) / std_demo D`.
    pub eta: f64,
    /// Standardise the critic's output by its mean and spread on the demonstrations, so that
    /// `eta` means the same whatever scale the WGAN critic drifts to.
    pub standardize: bool,
    /// Fraction of each critic step's fake batch that is demonstrated states paired with
    /// uniformly random actions instead of generator samples (0: the plain WGAN-GP). These
    /// action negatives make `D(s, .)` peak at the demonstrated action, so that the advice
    /// `argmax_a Phi(s, a)` imitates the demonstrator instead of pointing vaguely towards it.
    pub action_negatives: f64,
    /// Soft floor of the potential, in standard deviations of `D` below its mean on the
    /// demonstrations: `Phi = eta * (logaddexp(z, -floor) + floor)` with `z` the standardised
    /// critic, so `Phi` keeps the slope `eta` near the demonstrations and flattens to 0 far from
    /// them instead of falling without bound (0: unbounded, `Phi = eta * z`). The flow's
    /// bounded form does the same to `log p`. Pretraining still climbs the unbounded `eta * z`.
    pub floor: f64,
    /// Seed.
    pub seed: u64,
}

impl Default for GanConfig {
    fn default() -> Self {
        Self {
            hidden: vec![256, 256, 256],
            latent: 6,
            lambda_gp: 0.1,
            critic_steps: 5,
            lr: 1e-4,
            batch_size: 128,
            steps: 2000,
            eta: 3.0,
            standardize: true,
            action_negatives: 0.0,
            floor: 0.0,
            seed: 1,
        }
    }
}

/// The input gradient `grad_x D(x)` of a ReLU MLP critic `D` at a batch `x` (`[B, in]`), as a
/// differentiable expression of the critic's weights.
pub fn input_gradient(critic: &Mlp, x: Tensor<2>) -> Tensor<2> {
    // Forward, keeping the masks of the hidden pre-activations.
    let mut masks = Vec::new();
    let mut h = x;
    let last = critic.layers.len() - 1;
    for (i, layer) in critic.layers.iter().enumerate() {
        h = layer.forward(h);
        if i < last {
            masks.push(h.clone().detach().greater_elem(0.0).float());
            h = relu(h);
        }
    }
    // Backward: start from dD/dout = 1 for every row.
    let rows = h.dims()[0];
    let mut g = Tensor::<2>::ones([rows, 1], &h.device());
    for (i, layer) in critic.layers.iter().enumerate().rev() {
        g = g.matmul(layer.weight.val().transpose());
        if i > 0 {
            g = g * masks[i - 1].clone();
        }
    }
    g
}

/// The WGAN-GP gradient penalty `mean((||grad_x D(x)|| - 1)^2)`.
pub fn gradient_penalty(critic: &Mlp, x: Tensor<2>) -> Tensor<1> {
    let g = input_gradient(critic, x);
    let norm = (g.powi_scalar(2).sum_dim(1) + 1e-12).sqrt();
    (norm - 1.0).powi_scalar(2).mean()
}

/// A trained GAN potential.
pub struct GanPotential {
    /// The critic `D` on `(normalise(s), a)`.
    pub critic: Mlp,
    /// Observation statistics of the demonstrations.
    pub norm: RunningNorm,
    /// `Phi = eta * (D - d_mean) / d_std`.
    pub eta: f64,
    /// Offset of the critic's output (its mean on the demonstrations, or 0).
    pub d_mean: f64,
    /// Spread of the critic's output (its std on the demonstrations, or 1).
    pub d_std: f64,
    /// Soft floor in units of `d_std` below `d_mean` (0: none); see [`GanConfig::floor`].
    pub floor: f64,
    obs_dim: usize,
    /// The critic as a hand-written network, built on first use (the learner's fast path).
    dense: std::sync::OnceLock<crate::dense::Dense>,
    /// Tapes the learner's calls reuse (one per thread in flight), so that an update
    /// allocates no activation buffers.
    tapes: crate::dense::Pool<crate::dense::Tape>,
}

/// Loss curves of training.
#[derive(Debug, Clone, Default)]
pub struct GanHistory {
    /// Critic loss per generator step.
    pub critic_loss: Vec<f32>,
    /// Generator loss per generator step.
    pub generator_loss: Vec<f32>,
    /// Gradient penalty per generator step.
    pub penalty: Vec<f32>,
}

impl GanPotential {
    /// Trains a potential on demonstration observations and actions (row-major, raw).
    pub fn train(
        config: &GanConfig,
        obs: &[f32],
        actions: &[f32],
        obs_dim: usize,
        act_dim: usize,
        mut progress: impl FnMut(usize, f32),
    ) -> (Self, GanHistory) {
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(config.seed);
        let rows = obs.len() / obs_dim;
        let mut norm = RunningNorm::new(obs_dim);
        for r in 0..rows {
            let o: Vec<f64> = obs[r * obs_dim..(r + 1) * obs_dim]
                .iter()
                .map(|&x| x as f64)
                .collect();
            norm.update(&o);
        }
        let normalized = norm.normalize(obs);
        let dim = obs_dim + act_dim;
        let data: Vec<f32> = (0..rows)
            .flat_map(|r| {
                normalized[r * obs_dim..(r + 1) * obs_dim]
                    .iter()
                    .chain(&actions[r * act_dim..(r + 1) * act_dim])
                    .copied()
                    .collect::<Vec<_>>()
            })
            .collect();
        let sizes = |i: usize, o: usize| {
            let mut s = vec![i];
            s.extend(&config.hidden);
            s.push(o);
            s
        };
        let mut critic = Mlp::new(&sizes(dim, 1), &device, &mut rng);
        let mut generator = Mlp::new(&sizes(config.latent, dim), &device, &mut rng);
        let adam = AdamConfig::new()
            .with_beta_1(0.5)
            .with_beta_2(0.9)
            .with_epsilon(1e-8);
        let (mut d_opt, mut g_opt): (ModuleOptimizer, ModuleOptimizer) = (adam.init(), adam.init());
        let b = config.batch_size;
        let mut history = GanHistory::default();
        let real_batch = |rng: &mut Rng| {
            let mut v = Vec::with_capacity(b * dim);
            for _ in 0..b {
                let r = (rng.uniform() * rows as f64) as usize % rows;
                v.extend_from_slice(&data[r * dim..(r + 1) * dim]);
            }
            tensor2(v, b, dim, &device)
        };
        let latent = |rng: &mut Rng| {
            tensor2(
                (0..b * config.latent)
                    .map(|_| rng.range(-1.0, 1.0) as f32)
                    .collect(),
                b,
                config.latent,
                &device,
            )
        };
        for step in 0..config.steps {
            let (mut d_loss_value, mut gp_value) = (0.0, 0.0);
            for _ in 0..config.critic_steps {
                let real = real_batch(&mut rng);
                let mut fake = generator.forward(latent(&mut rng)).detach();
                let k = ((config.action_negatives * b as f64).round() as usize).min(b);
                if k > 0 {
                    // The first k real rows' states with uniformly random actions; the
                    // interpolates below then run along the action axis of the same state.
                    let mut v = values(&real.clone().slice([0..k, 0..dim]));
                    for row in v.chunks_mut(dim) {
                        for a in &mut row[dim - act_dim..] {
                            *a = rng.range(-1.0, 1.0) as f32;
                        }
                    }
                    let negatives = tensor2(v, k, dim, &device);
                    fake = if k < b {
                        Tensor::cat(vec![negatives, fake.slice([k..b, 0..dim])], 0)
                    } else {
                        negatives
                    };
                }
                let e = tensor2(
                    (0..b).map(|_| rng.uniform() as f32).collect(),
                    b,
                    1,
                    &device,
                );
                let xhat = (real.clone() * e.clone() + fake.clone() * (e.neg() + 1.0)).detach();
                let gp = gradient_penalty(&critic, xhat);
                let loss = critic.forward(fake).mean() - critic.forward(real).mean()
                    + gp.clone().mul_scalar(config.lambda_gp);
                d_loss_value = loss.clone().detach().into_scalar::<f32>();
                gp_value = gp.detach().into_scalar::<f32>();
                let grads = GradientsParams::from_grads(loss.backward(), &critic);
                critic = d_opt.step(config.lr, critic, grads);
            }
            let g_loss = critic
                .forward(generator.forward(latent(&mut rng)))
                .mean()
                .neg();
            let g_value = g_loss.clone().detach().into_scalar::<f32>();
            let grads = GradientsParams::from_grads(g_loss.backward(), &generator);
            generator = g_opt.step(config.lr, generator, grads);
            history.critic_loss.push(d_loss_value);
            history.generator_loss.push(g_value);
            history.penalty.push(gp_value);
            progress(step, d_loss_value);
        }
        let mut potential = Self {
            critic: critic.no_grad(),
            norm,
            eta: config.eta,
            d_mean: 0.0,
            d_std: 1.0,
            floor: config.floor,
            obs_dim,
            dense: Default::default(),
            tapes: Default::default(),
        };
        if config.standardize {
            let d = crate::nets::values(
                &potential
                    .critic
                    .forward(tensor2(data.clone(), rows, dim, &device))
                    .detach(),
            );
            let d: Vec<f64> = d.iter().map(|&x| x as f64).collect();
            (potential.d_mean, potential.d_std) = crate::nets::standardizing_moments(&d);
        }
        (potential, history)
    }

    /// `Phi` for raw observation and action rows (f32, row-major).
    pub fn values(&self, obs: &[f32], actions: &[f32], act_dim: usize) -> Vec<f32> {
        Potential::values(self, obs, actions, self.obs_dim, act_dim)
    }
}

impl GanPotential {
    /// The standardised critic `z = (D - d_mean) / d_std`, differentiable.
    fn standardized(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let normalized = self.norm.normalize_tensor(obs);
        self.critic
            .forward(Tensor::cat(vec![normalized, action], 1))
            .sub_scalar(self.d_mean)
            .div_scalar(self.d_std)
    }
}

impl Potential for GanPotential {
    fn phi(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let z = self.standardized(obs, action);
        if self.floor > 0.0 {
            soft_floor(z, self.floor).mul_scalar(self.eta)
        } else {
            z.mul_scalar(self.eta)
        }
    }

    /// `eta * z`: the floored potential's maximisers, with a gradient far from the data too.
    fn ascent(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        self.standardized(obs, action).mul_scalar(self.eta)
    }

    /// The same values and action gradients as burn's autodiff through `phi`, by the
    /// critic's hand-written backward pass.
    fn rows(
        &self,
        obs: &[f32],
        actions: &[f32],
        obs_dim: usize,
        act_dim: usize,
        ascent: bool,
        grad: bool,
    ) -> Option<(Vec<f32>, Vec<f32>)> {
        Some(self.phi_and_grad_rows(obs, actions, obs_dim, act_dim, ascent, grad))
    }
}

impl GanPotential {
    fn phi_and_grad_rows(
        &self,
        obs: &[f32],
        actions: &[f32],
        obs_dim: usize,
        act_dim: usize,
        ascent: bool,
        grad: bool,
    ) -> (Vec<f32>, Vec<f32>) {
        let x = self.critic_input(obs, actions, obs_dim, act_dim);
        let rows = obs.len() / obs_dim;
        let net = self.dense();
        let mut tape = self.tapes.take();
        let (phi, dd): (Vec<f32>, Vec<f32>) = net
            .forward(&x, rows, &mut tape, 1)
            .iter()
            .map(|&d| self.of_critic(d, ascent))
            .unzip();
        if !grad {
            self.tapes.put(tape);
            return (phi, Vec::new());
        }
        let mut gx = Vec::new();
        net.backward(&mut tape, &dd, None, Some(&mut gx), 1);
        self.tapes.put(tape);
        let width = obs_dim + act_dim;
        let grad = (0..rows)
            .flat_map(|r| gx[r * width + obs_dim..(r + 1) * width].iter().copied())
            .collect();
        (phi, grad)
    }
}

impl GanPotential {
    fn dense(&self) -> &crate::dense::Dense {
        self.dense.get_or_init(|| self.critic.to_dense())
    }

    /// The critic's input rows `[normalise(s) | a]`.
    fn critic_input(&self, obs: &[f32], actions: &[f32], n: usize, m: usize) -> Vec<f32> {
        let mut x = Vec::new();
        crate::dense::concat_columns(
            &self.norm.normalize(obs),
            n,
            actions,
            m,
            obs.len() / n,
            &mut x,
        );
        x
    }

    /// `Phi` (or `eta * z` if `ascent`) at critic output `d`, and its derivative in `d`.
    fn of_critic(&self, d: f32, ascent: bool) -> (f32, f32) {
        let z = (d as f64 - self.d_mean) / self.d_std;
        if self.floor > 0.0 && !ascent {
            // eta * (logaddexp(z, -k) + k); its slope in z is sigmoid(z + k).
            let (value, slope) = crate::nets::soft_floor_and_slope(z, self.floor);
            (
                (self.eta * value) as f32,
                (self.eta * slope / self.d_std) as f32,
            )
        } else {
            ((self.eta * z) as f32, (self.eta / self.d_std) as f32)
        }
    }
}

impl GanPotential {
    /// Saves the critic, the observation statistics and the settings to `path` (safetensors).
    pub fn save(
        &self,
        path: &std::path::Path,
        config: &GanConfig,
        act_dim: usize,
    ) -> Result<(), crate::checkpoint::CheckpointError> {
        let meta = std::collections::HashMap::from([
            ("kind".to_string(), "gan".to_string()),
            ("eta".to_string(), self.eta.to_string()),
            ("d_mean".to_string(), self.d_mean.to_string()),
            ("d_std".to_string(), self.d_std.to_string()),
            ("floor".to_string(), self.floor.to_string()),
            ("obs_dim".to_string(), self.obs_dim.to_string()),
            ("act_dim".to_string(), act_dim.to_string()),
            (
                "hidden".to_string(),
                config
                    .hidden
                    .iter()
                    .map(|h| h.to_string())
                    .collect::<Vec<_>>()
                    .join(","),
            ),
        ]);
        let (mean, std) = (self.norm.mean(), self.norm.std());
        crate::checkpoint::save(
            path,
            &[("critic", &self.critic)],
            &[("obs_mean", &mean), ("obs_std", &std)],
            meta,
        )
    }

    /// Loads a potential saved by [`GanPotential::save`] for `obs_dim` observations and
    /// `act_dim` actions; a file of another shape is refused.
    pub fn load(
        path: &std::path::Path,
        obs_dim: usize,
        act_dim: usize,
    ) -> Result<Self, crate::checkpoint::CheckpointError> {
        let ck = crate::checkpoint::Checkpoint::open(path)?;
        ck.expect_kind("gan", "a GAN potential")?;
        let hidden: Vec<usize> = ck
            .meta("hidden")?
            .split(',')
            .filter_map(|h| h.parse().ok())
            .collect();
        let eta = ck.meta_number("eta")?;
        let (d_mean, d_std) = (ck.meta_number("d_mean")?, ck.meta_number("d_std")?);
        // Files written before the floor existed are unbounded.
        let floor = ck.meta_number_if_present("floor")?.unwrap_or(0.0);
        let mut sizes = vec![obs_dim + act_dim];
        sizes.extend(&hidden);
        sizes.push(1);
        let device = Device::flex().autodiff();
        let critic = ck.mlp("critic", &sizes, &device)?.no_grad();
        Ok(Self {
            critic,
            norm: ck.obs_norm(obs_dim)?,
            eta,
            d_mean,
            d_std,
            floor,
            obs_dim,
            dense: Default::default(),
            tapes: Default::default(),
        })
    }
}

impl GanPotential {
    /// An untrained potential with random critic weights (for benchmarks and tests).
    pub fn untrained(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        eta: f64,
        seed: u64,
    ) -> Self {
        let device = Device::flex().autodiff();
        let mut sizes = vec![obs_dim + act_dim];
        sizes.extend(hidden);
        sizes.push(1);
        let critic = Mlp::new(&sizes, &device, &mut Rng::new(seed)).no_grad();
        Self {
            critic,
            norm: RunningNorm::from_stats(&vec![0.0; obs_dim], &vec![1.0; obs_dim]),
            eta,
            d_mean: 0.0,
            d_std: 1.0,
            floor: 0.0,
            obs_dim,
            dense: Default::default(),
            tapes: Default::default(),
        }
    }
}
