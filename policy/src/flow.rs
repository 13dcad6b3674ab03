//! The flow potential: a Masked Autoregressive Flow (Papamakarios et al. 2017) on
//! `z = (normalise(s), a)`, trained by maximum likelihood plus `eta_reg * ||grad_z log p(z)||^2`;
//! `Phi(s, a) = c * log(p(z) + eps)`, or the reference's bounded form
//! `Phi = c * (log(p + e^-k) + k) / k`.
//!
//! Each of the `layers` MADE blocks maps its input `v` to `u = (v - mu(v)) * exp(-alpha(v))`
//! with `mu`, `alpha` autoregressive in `v`; the order is reversed between blocks, and
//! `log p(z) = log N(u_K; 0, I) - sum_k sum_i alpha_k,i`. The penalty needs the input gradient of
//! `log p`, written here as an explicit vector-Jacobian product (`input_gradient`) so that one
//! first-order `backward()` differentiates it exactly.

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::Rng;
use crate::nets::{RunningNorm, soft_floor, soft_floor_and_slope, tensor2};
use crate::td3::Potential;

/// Flow settings (reference values in the docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FlowConfig {
    /// MADE blocks (ref 4).
    pub layers: usize,
    /// Hidden width of each MADE (two hidden layers; ref 256).
    pub hidden: usize,
    /// Weight of the Jacobian penalty.
    pub eta_reg: f64,
    /// Adam learning rate (ref 2e-4).
    pub lr: f64,
    /// Batch size (ref 128).
    pub batch_size: usize,
    /// Training steps.
    pub steps: usize,
    /// Scale `c` of the potential.
    pub scale: f64,
    /// Use the bounded form with this `k` (0: `c * log(p + eps)`).
    pub bounded_k: f64,
    /// Seed.
    pub seed: u64,
    /// Every this many steps (and at the last), the training loss on all demonstration pairs;
    /// the flow keeps the weights where it was lowest. 0: the weights of the last step.
    #[serde(default)]
    pub keep_best_every: usize,
    /// Standardise `log p` on the demonstrations, as the GAN's critic is:
    /// `Phi = scale * (logaddexp(z, -floor) + floor)` with `z = (log p - mean) / std` over all
    /// demonstration pairs, so the potential's spread on the demonstrations is `scale` whatever
    /// the density's units (`bounded_k` is then unused). false: the bounded form.
    #[serde(default)]
    pub standardize: bool,
    /// Soft floor of the standardised potential, in standard deviations of `log p` below its
    /// mean on the demonstrations (0: none).
    #[serde(default = "default_floor")]
    pub floor: f64,
}

fn default_floor() -> f64 {
    3.0
}

impl Default for FlowConfig {
    fn default() -> Self {
        Self {
            layers: 4,
            hidden: 256,
            eta_reg: 0.0,
            lr: 2e-4,
            batch_size: 128,
            steps: 2000,
            scale: 3.0,
            bounded_k: 5.0,
            seed: 1,
            keep_best_every: 0,
            standardize: false,
            floor: default_floor(),
        }
    }
}

/// Bound of `alpha` (log-scale) in each block.
const ALPHA_MAX: f32 = 30.0;
/// Bound of each block's output `u`.
const U_MAX: f32 = 1e3;

/// One MADE block: two masked hidden layers, then `mu` and `alpha` heads.
#[derive(Module, Debug)]
pub struct Made {
    /// Masked layers: input -> hidden, hidden -> hidden, hidden -> mu, hidden -> alpha.
    pub layers: Vec<Linear>,
}

/// The flow: MADE blocks with order reversal between them.
#[derive(Module, Debug)]
pub struct Maf {
    /// The blocks, applied in order to the data.
    pub blocks: Vec<Made>,
}

/// Autoregressive masks `[in, out]` of one MADE on `d` inputs with `h` hidden units.
pub fn made_masks(d: usize, h: usize) -> [Vec<f32>; 3] {
    let input: Vec<usize> = (1..=d).collect();
    let hidden: Vec<usize> = (0..h)
        .map(|k| if d > 1 { k % (d - 1) + 1 } else { 1 })
        .collect();
    let mask = |from: &[usize], to: &[usize], strict: bool| -> Vec<f32> {
        let mut m = vec![0.0; from.len() * to.len()];
        for (i, &a) in from.iter().enumerate() {
            for (j, &b) in to.iter().enumerate() {
                if (strict && b > a) || (!strict && b >= a) {
                    m[i * to.len() + j] = 1.0;
                }
            }
        }
        m
    };
    [
        mask(&input, &hidden, false),
        mask(&hidden, &hidden, false),
        mask(&hidden, &input, true),
    ]
}

struct Masks {
    m1: Tensor<2>,
    m2: Tensor<2>,
    out: Tensor<2>,
}

fn masked(layer: &Linear, mask: &Tensor<2>) -> (Tensor<2>, Tensor<2>) {
    let w = layer.weight.val() * mask.clone();
    let b = layer.bias.as_ref().expect("bias").val().unsqueeze::<2>();
    (w, b)
}

/// Intermediate values of one block, for the backward pass of the input gradient.
struct BlockTrace {
    h1_mask: Tensor<2>,
    h2_mask: Tensor<2>,
    scale: Tensor<2>,
    u: Tensor<2>,
}

/// A trained flow potential.
pub struct FlowPotential {
    /// The flow.
    pub maf: Maf,
    masks_data: [Vec<f32>; 3],
    dim: usize,
    hidden: usize,
    /// Observation statistics of the demonstrations.
    pub norm: RunningNorm,
    /// Potential form.
    pub scale: f64,
    /// Bounded form's `k` (0: unbounded).
    pub bounded_k: f64,
    /// `(mean, std, floor)` of `log p` on the demonstrations for the standardised form; None:
    /// the bounded form.
    pub standardized: Option<(f64, f64, f64)>,
    obs_dim: usize,
    /// The blocks as masked plain arrays, built on first use: the learner's path for `Phi` and
    /// its action gradient ([`DenseMade`]).
    dense: std::sync::OnceLock<Vec<DenseMade>>,
    /// Buffers the learner's calls reuse (one per thread in flight).
    tapes: crate::dense::Pool<FlowTape>,
}

impl Maf {
    /// A flow of `layers` blocks on `d` dimensions with `h` hidden units, seeded; `alpha` heads
    /// start near zero so the flow starts near the identity.
    pub fn new(d: usize, h: usize, layers: usize, device: &Device, rng: &mut Rng) -> Self {
        let mut linear = |i: usize, o: usize, gain: f64| {
            let bound = gain / (i as f64).sqrt();
            let w: Vec<f32> = (0..i * o)
                .map(|_| rng.range(-bound, bound) as f32)
                .collect();
            let b: Vec<f32> = (0..o)
                .map(|_| rng.range(-bound, bound) as f32 * gain as f32)
                .collect();
            Linear {
                weight: Param::from_tensor(tensor2(w, i, o, device)),
                bias: Some(Param::from_tensor(Tensor::<1>::from_data(
                    burn::tensor::TensorData::new(b, [o]),
                    device,
                ))),
            }
        };
        let blocks = (0..layers)
            .map(|_| Made {
                layers: vec![
                    linear(d, h, 1.0),
                    linear(h, h, 1.0),
                    linear(h, d, 1.0),
                    linear(h, d, 0.01),
                ],
            })
            .collect();
        Self { blocks }
    }

    fn masks(data: &[Vec<f32>; 3], d: usize, h: usize, device: &Device) -> Masks {
        Masks {
            m1: tensor2(data[0].clone(), d, h, device),
            m2: tensor2(data[1].clone(), h, h, device),
            out: tensor2(data[2].clone(), h, d, device),
        }
    }

    /// `log p(z)` per row `[B, 1]`, and the traces for [`Maf::input_gradient`].
    fn log_prob_traced(&self, z: Tensor<2>, masks: &Masks) -> (Tensor<2>, Vec<BlockTrace>) {
        let [rows, d] = z.dims();
        let mut v = z;
        let mut log_det = Tensor::<2>::zeros([rows, 1], &v.device());
        let mut traces = Vec::new();
        for (k, block) in self.blocks.iter().enumerate() {
            if k > 0 {
                v = v.flip([1]);
            }
            let (w1, b1) = masked(&block.layers[0], &masks.m1);
            let (w2, b2) = masked(&block.layers[1], &masks.m2);
            let (wm, bm) = masked(&block.layers[2], &masks.out);
            let (wa, ba) = masked(&block.layers[3], &masks.out);
            let p1 = v.clone().matmul(w1) + b1;
            let h1_mask = p1.clone().detach().greater_elem(0.0).float();
            let h1 = relu(p1);
            let p2 = h1.matmul(w2) + b2;
            let h2_mask = p2.clone().detach().greater_elem(0.0).float();
            let h2 = relu(p2);
            let mu = h2.clone().matmul(wm) + bm;
            // The clamps keep log p finite far outside the data (where an unbounded scale
            // overflows f32); on the data they are inactive, so training is unchanged.
            let alpha = (h2.matmul(wa) + ba).clamp(-ALPHA_MAX, ALPHA_MAX);
            let scale = alpha.clone().neg().exp();
            let u = ((v - mu) * scale.clone()).clamp(-U_MAX, U_MAX);
            log_det = log_det - alpha.sum_dim(1);
            traces.push(BlockTrace {
                h1_mask,
                h2_mask,
                scale,
                u: u.clone(),
            });
            v = u;
        }
        let log_normal = v.powi_scalar(2).sum_dim(1).mul_scalar(-0.5)
            - (d as f64) * 0.5 * (2.0 * std::f64::consts::PI).ln();
        (log_normal + log_det, traces)
    }

    /// `grad_z log p(z)` `[B, d]` as a differentiable expression of the weights.
    fn input_gradient(&self, traces: &[BlockTrace], masks: &Masks) -> Tensor<2> {
        // d log N(u_K) / d u_K = -u_K.
        let mut g = traces.last().expect("one block at least").u.clone().neg();
        for (k, (block, t)) in self.blocks.iter().zip(traces).enumerate().rev() {
            let (w1, _) = masked(&block.layers[0], &masks.m1);
            let (w2, _) = masked(&block.layers[1], &masks.m2);
            let (wm, _) = masked(&block.layers[2], &masks.out);
            let (wa, _) = masked(&block.layers[3], &masks.out);
            // u = (v - mu) * s: cotangents on v (direct), mu and alpha (with the -sum alpha term).
            let direct = g.clone() * t.scale.clone();
            let c_mu = direct.clone().neg();
            let c_alpha = (g * t.u.clone() + 1.0).neg();
            let d_h2 =
                (c_mu.matmul(wm.transpose()) + c_alpha.matmul(wa.transpose())) * t.h2_mask.clone();
            let d_h1 = d_h2.matmul(w2.transpose()) * t.h1_mask.clone();
            g = direct + d_h1.matmul(w1.transpose());
            if k > 0 {
                g = g.flip([1]);
            }
        }
        g
    }
}

/// `log p(z)` and `grad_z log p(z)` of `maf` (explicit, differentiable) at `z`.
pub fn log_prob_and_gradient(
    maf: &Maf,
    z: Tensor<2>,
    masks_data: &[Vec<f32>; 3],
    hidden: usize,
) -> (Tensor<2>, Tensor<2>) {
    let d = z.dims()[1];
    let masks = Maf::masks(masks_data, d, hidden, &z.device());
    let (lp, traces) = maf.log_prob_traced(z, &masks);
    let g = maf.input_gradient(&traces, &masks);
    (lp, g)
}

/// How a flow's training went: what `FlowPotential::train` returns beside the flow.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowFit {
    /// The minibatch NLL of every step.
    pub nll: Vec<f32>,
    /// `(step, training loss on all demonstration pairs)` at each `keep_best_every` checkpoint.
    pub checkpoints: Vec<(usize, f32)>,
    /// The step whose weights the flow kept: the last one, or the best checkpoint's.
    pub kept_step: usize,
}

/// Rows per forward pass when the loss is taken over all demonstration pairs.
const FULL_DATA_CHUNK: usize = 4096;

/// The training objective, `-mean log p + eta_reg * mean ||grad_z log p||^2`, over every row
/// of `data` (flow coordinates, `d` columns), without a graph.
fn full_data_loss(
    maf: &Maf,
    data: &[f32],
    d: usize,
    masks_data: &[Vec<f32>; 3],
    config: &FlowConfig,
    device: &Device,
) -> f32 {
    let maf = maf.clone().no_grad();
    let rows = data.len() / d;
    let (mut sum_lp, mut sum_g2) = (0.0f64, 0.0f64);
    for chunk in data.chunks(FULL_DATA_CHUNK * d) {
        let n = chunk.len() / d;
        let z = tensor2(chunk.to_vec(), n, d, device);
        let (lp, g) = log_prob_and_gradient(&maf, z, masks_data, config.hidden);
        sum_lp += crate::nets::values(&lp.detach())
            .iter()
            .map(|&v| v as f64)
            .sum::<f64>();
        if config.eta_reg > 0.0 {
            sum_g2 += crate::nets::values(&g.detach().powi_scalar(2))
                .iter()
                .map(|&v| v as f64)
                .sum::<f64>();
        }
    }
    (-sum_lp / rows as f64 + config.eta_reg * sum_g2 / rows as f64) as f32
}

impl FlowPotential {
    /// Trains a flow on demonstration observations and actions (row-major, raw); `progress`
    /// gets the step and the NLL. With `keep_best_every` the flow keeps the weights whose
    /// loss on all demonstration pairs was lowest at its checkpoints.
    pub fn train(
        config: &FlowConfig,
        obs: &[f32],
        actions: &[f32],
        obs_dim: usize,
        act_dim: usize,
        mut progress: impl FnMut(usize, f32),
    ) -> (Self, FlowFit) {
        let device = Device::flex().autodiff();
        let mut rng = Rng::new(config.seed);
        let rows = obs.len() / obs_dim;
        let mut norm = RunningNorm::new(obs_dim);
        for r in 0..rows {
            norm.update(
                &obs[r * obs_dim..(r + 1) * obs_dim]
                    .iter()
                    .map(|&x| x as f64)
                    .collect::<Vec<_>>(),
            );
        }
        let normalized = norm.normalize(obs);
        let d = obs_dim + act_dim;
        let data: Vec<f32> = (0..rows)
            .flat_map(|r| {
                normalized[r * obs_dim..(r + 1) * obs_dim]
                    .iter()
                    .chain(&actions[r * act_dim..(r + 1) * act_dim])
                    .copied()
                    .collect::<Vec<_>>()
            })
            .collect();
        let masks_data = made_masks(d, config.hidden);
        let mut maf = Maf::new(d, config.hidden, config.layers, &device, &mut rng);
        let mut opt: ModuleOptimizer = AdamConfig::new().with_epsilon(1e-8).init();
        let mut nll_curve = Vec::with_capacity(config.steps);
        let mut checkpoints = Vec::new();
        let mut best: Option<(f32, usize, Maf)> = None;
        for step in 0..config.steps {
            let mut batch = Vec::with_capacity(config.batch_size * d);
            for _ in 0..config.batch_size {
                let r = (rng.uniform() * rows as f64) as usize % rows;
                batch.extend_from_slice(&data[r * d..(r + 1) * d]);
            }
            let z = tensor2(batch, config.batch_size, d, &device);
            let (lp, g) = log_prob_and_gradient(&maf, z, &masks_data, config.hidden);
            let nll = lp.mean().neg();
            let nll_value = nll.clone().detach().into_scalar::<f32>();
            let loss = if config.eta_reg > 0.0 {
                nll + g
                    .powi_scalar(2)
                    .sum_dim(1)
                    .mean()
                    .mul_scalar(config.eta_reg)
            } else {
                nll
            };
            let grads = GradientsParams::from_grads(loss.backward(), &maf);
            maf = opt.step(config.lr, maf, grads);
            nll_curve.push(nll_value);
            progress(step, nll_value);
            let every = config.keep_best_every;
            if every > 0 && ((step + 1) % every == 0 || step + 1 == config.steps) {
                let loss = full_data_loss(&maf, &data, d, &masks_data, config, &device);
                checkpoints.push((step, loss));
                // NaN never compares below, so a diverged checkpoint is never kept.
                if best.as_ref().is_none_or(|(b, _, _)| loss < *b) {
                    best = Some((loss, step, maf.clone()));
                }
            }
        }
        let last = config.steps.saturating_sub(1);
        let (kept_step, maf) = match best {
            Some((_, step, kept)) => (step, kept),
            None => (last, maf),
        };
        let mut potential = Self {
            maf: maf.no_grad(),
            masks_data,
            dim: d,
            hidden: config.hidden,
            norm,
            scale: config.scale,
            bounded_k: config.bounded_k,
            standardized: None,
            obs_dim,
            dense: Default::default(),
            tapes: Default::default(),
        };
        if config.standardize {
            // Over every pair; a pair whose density is not finite is left out of the moments.
            let lp: Vec<f64> = data
                .chunks(FULL_DATA_CHUNK * d)
                .flat_map(|chunk| potential.log_prob(chunk))
                .map(|v| v as f64)
                .filter(|v| v.is_finite())
                .collect();
            let (mean, std) = crate::nets::standardizing_moments(&lp);
            potential.standardized = Some((mean, std, config.floor));
        }
        (
            potential,
            FlowFit {
                nll: nll_curve,
                checkpoints,
                kept_step,
            },
        )
    }

    /// `log p` of rows already in flow coordinates (normalised observation, action).
    pub fn log_prob(&self, z: &[f32]) -> Vec<f32> {
        let device = Device::flex().autodiff();
        let rows = z.len() / self.dim;
        let (lp, _) = log_prob_and_gradient(
            &self.maf,
            tensor2(z.to_vec(), rows, self.dim, &device),
            &self.masks_data,
            self.hidden,
        );
        crate::nets::values(&lp.detach())
    }

    /// `log p(normalise(s), a)` of raw observation and action rows (f32, row-major): the
    /// density `Phi` is the bounded form of, by the same path.
    pub fn log_prob_of_rows(&self, obs: &[f32], actions: &[f32], act_dim: usize) -> Vec<f32> {
        let device = Device::flex().autodiff();
        let rows = obs.len() / self.obs_dim;
        let lp = self.log_prob_of(
            tensor2(obs.to_vec(), rows, self.obs_dim, &device),
            tensor2(actions.to_vec(), rows, act_dim, &device),
        );
        crate::nets::values(&lp.detach())
    }

    fn phi_of_log_prob(&self, lp: Tensor<2>) -> Tensor<2> {
        // Far outside the data the flow can overflow to NaN: such pairs are as unlikely as can
        // be, so they get the lowest potential.
        let nan = lp.clone().is_nan();
        let lp = lp.mask_fill(nan, -1e30);
        if let Some((mean, std, floor)) = self.standardized {
            let z = lp.sub_scalar(mean).div_scalar(std);
            if floor > 0.0 {
                soft_floor(z, floor).mul_scalar(self.scale)
            } else {
                z.mul_scalar(self.scale)
            }
        } else if self.bounded_k > 0.0 {
            // log(p + e^-k) + k = logaddexp(log p, -k) + k.
            soft_floor(lp, self.bounded_k).mul_scalar(self.scale / self.bounded_k)
        } else {
            (lp.exp() + 1e-6).log().mul_scalar(self.scale)
        }
    }
}

impl FlowPotential {
    /// `log p(normalise(s), a)` of raw observation and action rows, differentiable.
    fn log_prob_of(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let device = obs.device();
        let normalized = self.norm.normalize_tensor(obs);
        let masks = Maf::masks(&self.masks_data, self.dim, self.hidden, &device);
        let (lp, _) = self
            .maf
            .log_prob_traced(Tensor::cat(vec![normalized, action], 1), &masks);
        lp
    }
}

impl Potential for FlowPotential {
    fn phi(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        self.phi_of_log_prob(self.log_prob_of(obs, action))
    }

    /// The same values and action gradients as burn's autodiff through `phi` (or `ascent`),
    /// by the blocks' hand-written backward pass.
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

    /// `scale * log p / k` (standardised: `scale * z`): the bounded potential's maximisers,
    /// with the unbounded log density's gradient far from the data.
    fn ascent(&self, obs: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        let lp = self.log_prob_of(obs, action);
        let nan = lp.clone().is_nan();
        let lp = lp.mask_fill(nan, -1e6);
        match self.standardized {
            Some((mean, std, _)) => lp.sub_scalar(mean).mul_scalar(self.scale / std),
            None => lp.mul_scalar(self.scale / self.bounded_k.max(1.0)),
        }
    }
}

impl FlowPotential {
    /// Observation width the potential was trained on.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
}

impl FlowPotential {
    /// Saves the flow, the observation statistics and the settings to `path` (safetensors).
    pub fn save(
        &self,
        path: &std::path::Path,
        act_dim: usize,
    ) -> Result<(), crate::checkpoint::CheckpointError> {
        let layers: Vec<(String, &Linear)> = self
            .maf
            .blocks
            .iter()
            .enumerate()
            .flat_map(|(b, block)| {
                block
                    .layers
                    .iter()
                    .enumerate()
                    .map(move |(l, layer)| (format!("maf.blocks.{b}.layers.{l}"), layer))
            })
            .collect();
        let mut meta = std::collections::HashMap::from([
            ("kind".to_string(), "flow".to_string()),
            ("obs_dim".to_string(), self.obs_dim.to_string()),
            ("act_dim".to_string(), act_dim.to_string()),
            ("blocks".to_string(), self.maf.blocks.len().to_string()),
            ("hidden".to_string(), self.hidden.to_string()),
            ("scale".to_string(), self.scale.to_string()),
            ("bounded_k".to_string(), self.bounded_k.to_string()),
        ]);
        if let Some((mean, std, floor)) = self.standardized {
            meta.insert("log_p_mean".to_string(), mean.to_string());
            meta.insert("log_p_std".to_string(), std.to_string());
            meta.insert("floor".to_string(), floor.to_string());
        }
        let (mean, std) = (self.norm.mean(), self.norm.std());
        crate::checkpoint::save_layers(
            path,
            &layers,
            &[("obs_mean", &mean), ("obs_std", &std)],
            meta,
        )
    }

    /// Loads a flow saved by [`FlowPotential::save`]; a file of another shape is refused.
    pub fn load(
        path: &std::path::Path,
        obs_dim: usize,
        act_dim: usize,
    ) -> Result<Self, crate::checkpoint::CheckpointError> {
        let ck = crate::checkpoint::Checkpoint::open(path)?;
        ck.expect_kind("flow", "a flow potential")?;
        let (blocks, hidden) = (
            ck.meta_number("blocks")? as usize,
            ck.meta_number("hidden")? as usize,
        );
        let d = obs_dim + act_dim;
        let device = Device::flex().autodiff();
        let mut made = Vec::new();
        for b in 0..blocks {
            let shapes = [(d, hidden), (hidden, hidden), (hidden, d), (hidden, d)];
            let layers = shapes
                .iter()
                .enumerate()
                .map(|(l, &(i, o))| ck.linear(&format!("maf.blocks.{b}.layers.{l}"), i, o, &device))
                .collect::<Result<Vec<_>, _>>()?;
            made.push(Made { layers });
        }
        Ok(Self {
            maf: Maf { blocks: made }.no_grad(),
            masks_data: made_masks(d, hidden),
            dim: d,
            hidden,
            norm: ck.obs_norm(obs_dim)?,
            scale: ck.meta_number("scale")?,
            bounded_k: ck.meta_number("bounded_k")?,
            // Files of the bounded form (and those written before the standardised one
            // existed) carry no moments.
            standardized: match ck.meta_number_if_present("log_p_mean")? {
                None => None,
                Some(mean) => {
                    let std = ck.meta_number("log_p_std")?;
                    if !(std.is_finite() && std > 0.0) {
                        return Err(crate::checkpoint::CheckpointError::Missing {
                            path: path.to_path_buf(),
                            name: format!("a positive finite log_p_std (it is {std})"),
                        });
                    }
                    Some((mean, std, ck.meta_number("floor")?))
                }
            },
            obs_dim,
            dense: Default::default(),
            tapes: Default::default(),
        })
    }

    /// `Phi` for raw observation and action rows (f32, row-major).
    pub fn values(&self, obs: &[f32], actions: &[f32], act_dim: usize) -> Vec<f32> {
        Potential::values(self, obs, actions, self.obs_dim, act_dim)
    }
}

/// One MADE block as plain row-major arrays with its masks applied: weights `[in, out]`, then
/// biases, for the layers input -> hidden, hidden -> hidden, hidden -> `mu`, hidden -> `alpha`.
#[derive(Debug, Clone)]
struct DenseMade {
    layers: [(Vec<f32>, Vec<f32>); 4],
}

/// What one block's forward pass keeps for the backward pass, on `rows` rows.
#[derive(Debug, Default)]
struct BlockTape {
    /// The block's input `v` (after the order reversal).
    v: Vec<f32>,
    /// The two hidden layers' ReLU outputs.
    h1: Vec<f32>,
    h2: Vec<f32>,
    /// `alpha` before its clamp.
    alpha: Vec<f32>,
    /// `exp(-alpha)` of the clamped `alpha`.
    scale: Vec<f32>,
    /// `(v - mu) * scale` before its clamp: the block's output `u` is its clamp.
    t: Vec<f32>,
}

/// The buffers of one pass of the hand-written flow.
#[derive(Debug, Default)]
struct FlowTape {
    blocks: Vec<BlockTape>,
    mu: Vec<f32>,
    grads: [Vec<f32>; 5],
}

/// `out = rows copies of b`, then `out += x w` (`x` `[rows, i]`, `w` `[i, o]`).
fn affine(out: &mut Vec<f32>, x: &[f32], (w, b): &(Vec<f32>, Vec<f32>), rows: usize) {
    let (o, i) = (b.len(), w.len() / b.len());
    out.clear();
    for _ in 0..rows {
        out.extend_from_slice(b);
    }
    crate::dense::matmul((rows, o, i), out, true, x, false, w, false, 1);
}

/// Reverses the order of each `d`-wide row of `x` in place.
fn flip_rows(x: &mut [f32], d: usize) {
    for row in x.chunks_exact_mut(d) {
        row.reverse();
    }
}

/// Whether a value passes burn's `clamp(lo, hi)` gradient: not filled by either bound.
fn inside(x: f32, bound: f32) -> bool {
    !(x > bound || x < -bound)
}

impl FlowPotential {
    fn dense(&self) -> &[DenseMade] {
        self.dense.get_or_init(|| {
            let [m1, m2, out] = &self.masks_data;
            let masks = [m1, m2, out, out];
            self.maf
                .blocks
                .iter()
                .map(|block| DenseMade {
                    layers: std::array::from_fn(|l| {
                        let layer = &block.layers[l];
                        let w = crate::nets::values(&layer.weight.val())
                            .iter()
                            .zip(masks[l])
                            .map(|(w, m)| w * m)
                            .collect();
                        let b = crate::nets::values(&layer.bias.as_ref().expect("bias").val());
                        (w, b)
                    }),
                })
                .collect()
        })
    }

    /// `Phi` (or the ascent form) at `log p = lp` and its derivative in `lp`, as
    /// `phi_of_log_prob` and `ascent` compute them (a `NaN` density is the lowest potential,
    /// without a slope).
    fn phi_of(&self, lp: f32, ascent: bool) -> (f32, f32) {
        let (value, slope) = if ascent {
            if lp.is_nan() {
                (-1e6, 0.0)
            } else {
                let c = match self.standardized {
                    Some((_, std, _)) => self.scale / std,
                    None => self.scale / self.bounded_k.max(1.0),
                };
                let mean = self.standardized.map_or(0.0, |(mean, _, _)| mean);
                ((lp as f64 - mean) * c, c)
            }
        } else {
            let (lp, live) = if lp.is_nan() {
                (-1e30, 0.0)
            } else {
                (lp as f64, 1.0)
            };
            if let Some((mean, std, floor)) = self.standardized {
                let z = (lp - mean) / std;
                if floor > 0.0 {
                    let (v, s) = soft_floor_and_slope(z, floor);
                    (v * self.scale, live * s * self.scale / std)
                } else {
                    (z * self.scale, live * self.scale / std)
                }
            } else if self.bounded_k > 0.0 {
                let k = self.bounded_k;
                let (v, s) = soft_floor_and_slope(lp, k);
                (v * self.scale / k, live * s * self.scale / k)
            } else {
                let p = lp.exp();
                (
                    (p + 1e-6).ln() * self.scale,
                    live * self.scale * p / (p + 1e-6),
                )
            }
        };
        (value as f32, slope as f32)
    }

    fn phi_and_grad_rows(
        &self,
        obs: &[f32],
        actions: &[f32],
        n: usize,
        m: usize,
        ascent: bool,
        grad: bool,
    ) -> (Vec<f32>, Vec<f32>) {
        let rows = obs.len() / n;
        let d = self.dim;
        let mut z = Vec::new();
        crate::dense::concat_columns(&self.norm.normalize(obs), n, actions, m, rows, &mut z);
        let mut tape = self.tapes.take();
        let lp = self.log_prob_taped(&z, rows, &mut tape);
        let (phi, dlp): (Vec<f32>, Vec<f32>) = lp.iter().map(|&l| self.phi_of(l, ascent)).unzip();
        let gradient = if grad {
            let gz = self.input_gradient_taped(&dlp, rows, &mut tape);
            (0..rows)
                .flat_map(|r| gz[r * d + n..(r + 1) * d].iter().copied())
                .collect()
        } else {
            Vec::new()
        };
        self.tapes.put(tape);
        (phi, gradient)
    }

    /// `log p` of `rows` rows of `z` (flow coordinates), every block's values kept in `tape`.
    fn log_prob_taped(&self, z: &[f32], rows: usize, tape: &mut FlowTape) -> Vec<f32> {
        let d = self.dim;
        let blocks = self.dense();
        tape.blocks.resize_with(blocks.len(), BlockTape::default);
        let mut log_det = vec![0.0f32; rows];
        for (k, block) in blocks.iter().enumerate() {
            let (done, rest) = tape.blocks.split_at_mut(k);
            let bt = &mut rest[0];
            match done.last() {
                None => {
                    bt.v.clear();
                    bt.v.extend_from_slice(z);
                }
                Some(prev) => {
                    bt.v.clear();
                    bt.v.extend(prev.t.iter().map(|t| t.clamp(-U_MAX, U_MAX)));
                    flip_rows(&mut bt.v, d);
                }
            }
            affine(&mut bt.h1, &bt.v, &block.layers[0], rows);
            crate::dense::relu(&mut bt.h1);
            affine(&mut bt.h2, &bt.h1, &block.layers[1], rows);
            crate::dense::relu(&mut bt.h2);
            affine(&mut tape.mu, &bt.h2, &block.layers[2], rows);
            affine(&mut bt.alpha, &bt.h2, &block.layers[3], rows);
            bt.scale.clear();
            bt.t.clear();
            for (r, ld) in log_det.iter_mut().enumerate() {
                let mut sum = 0.0f32;
                for i in r * d..(r + 1) * d {
                    let alpha = bt.alpha[i].clamp(-ALPHA_MAX, ALPHA_MAX);
                    let s = (-alpha).exp();
                    bt.scale.push(s);
                    bt.t.push((bt.v[i] - tape.mu[i]) * s);
                    sum += alpha;
                }
                *ld -= sum;
            }
        }
        let last = tape.blocks.last().expect("one block at least");
        let constant = (d as f64 * 0.5 * (2.0 * std::f64::consts::PI).ln()) as f32;
        (0..rows)
            .map(|r| {
                let squares: f32 = last.t[r * d..(r + 1) * d]
                    .iter()
                    .map(|t| t.clamp(-U_MAX, U_MAX).powi(2))
                    .sum();
                squares * -0.5 - constant + log_det[r]
            })
            .collect()
    }

    /// The gradient with respect to `z` of `sum_r dlp[r] * log p(z_r)`, by the backward pass
    /// of the forward pass in `tape` (`[rows, d]`).
    fn input_gradient_taped(&self, dlp: &[f32], rows: usize, tape: &mut FlowTape) -> Vec<f32> {
        let d = self.dim;
        let blocks = self.dense();
        let h = blocks[0].layers[0].1.len();
        let [g, g_mu, g_alpha, g_h, g_h1] = &mut tape.grads;
        let last = tape.blocks.last().expect("one block at least");
        // d log N(u) / d u = -u, with u the clamp of t.
        g.clear();
        g.extend(
            last.t
                .iter()
                .enumerate()
                .map(|(i, &t)| -t.clamp(-U_MAX, U_MAX) * dlp[i / d]),
        );
        for (k, (block, bt)) in blocks.iter().zip(&tape.blocks).enumerate().rev() {
            // u = clamp(t), t = (v - mu) * exp(-alpha), log p gets -sum alpha.
            g_mu.clear();
            g_alpha.clear();
            for i in 0..rows * d {
                let gt = if inside(bt.t[i], U_MAX) { g[i] } else { 0.0 };
                let direct = gt * bt.scale[i];
                g_mu.push(-direct);
                let ga = -(gt * bt.t[i]) - dlp[i / d];
                g_alpha.push(if inside(bt.alpha[i], ALPHA_MAX) {
                    ga
                } else {
                    0.0
                });
                g[i] = direct;
            }
            g_h.resize(rows * h, 0.0);
            let (wm, wa) = (&block.layers[2].0, &block.layers[3].0);
            crate::dense::matmul((rows, h, d), g_h, false, g_mu, false, wm, true, 1);
            crate::dense::matmul((rows, h, d), g_h, true, g_alpha, false, wa, true, 1);
            crate::dense::relu_mask(g_h, &bt.h2);
            g_h1.resize(rows * h, 0.0);
            crate::dense::matmul(
                (rows, h, h),
                g_h1,
                false,
                g_h,
                false,
                &block.layers[1].0,
                true,
                1,
            );
            crate::dense::relu_mask(g_h1, &bt.h1);
            crate::dense::matmul(
                (rows, d, h),
                g,
                true,
                g_h1,
                false,
                &block.layers[0].0,
                true,
                1,
            );
            if k > 0 {
                flip_rows(g, d);
            }
        }
        g.clone()
    }
}
