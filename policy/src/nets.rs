//! Networks for learning (burn, CPU): a ReLU MLP with seeded initialisation, polyak averaging,
//! and conversion to and from [`crate::dense::Dense`] (which exports the actor's weight blob).

use burn::module::{Module, Param};
use burn::nn::Linear;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};

use crate::Rng;

/// A multilayer perceptron: ReLU between layers, the last layer linear.
#[derive(Module, Debug)]
pub struct Mlp {
    /// The layers, input first. Weights are `[in, out]`.
    pub layers: Vec<Linear>,
}

/// A `[rows, cols]` tensor of `values` (row-major).
pub fn tensor2(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

/// The values of a tensor, row-major.
pub fn values<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
    t.to_data().as_slice::<f32>().expect("f32 tensor").to_vec()
}

/// Mean and standard deviation (over the values, not a sample) of `values`, the deviation at
/// least 1e-6: the moments both potentials standardise by on their demonstrations (the GAN's
/// critic, the flow's `log p`). No values: 0 and 1e-6.
pub fn standardizing_moments(values: &[f64]) -> (f64, f64) {
    let n = values.len().max(1) as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt().max(1e-6))
}

/// `logaddexp(x, -k) + k`, elementwise and differentiable: about `x + k` well above `-k`,
/// about 0 well below it, never below 0. Computed as `max(x, -k) + log(1 + e^-|x + k|)`, which
/// does not overflow. The bounded form of both potentials (the flow's `log p`, the GAN's
/// standardised critic).
pub fn soft_floor(x: Tensor<2>, k: f64) -> Tensor<2> {
    let m = x.clone().clamp_min(-k);
    let lse = m.clone() + ((x - m.clone()).exp() + (m.neg() - k).exp()).log();
    lse + k
}

/// [`soft_floor`] of one value in f64, `logaddexp(x, -k) + k`, and its slope `sigmoid(x + k)`:
/// the hand-written potentials' form of it.
pub fn soft_floor_and_slope(x: f64, k: f64) -> (f64, f64) {
    let m = x.max(-k);
    let value = m + ((x - m).exp() + (-k - m).exp()).ln() + k;
    (value, 1.0 / (1.0 + (-(x + k)).exp()))
}

impl Mlp {
    /// Layers of `sizes` (input first), initialised like PyTorch's `nn.Linear`
    /// (uniform in +-1/sqrt(fan_in)) from `rng`.
    pub fn new(sizes: &[usize], device: &Device, rng: &mut Rng) -> Self {
        let layers = sizes
            .windows(2)
            .map(|w| {
                let (w_values, b_values) = crate::actor::pytorch_init(rng, w[0], w[1]);
                let weight = tensor2(w_values, w[0], w[1], device);
                let bias = Tensor::<1>::from_data(TensorData::new(b_values, [w[1]]), device);
                Linear {
                    weight: Param::from_tensor(weight),
                    bias: Some(Param::from_tensor(bias)),
                }
            })
            .collect();
        Self { layers }
    }

    /// The output for a `[batch, in]` input.
    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = relu(x);
            }
        }
        x
    }

    /// `self = tau * source + (1 - tau) * self`, parameter by parameter (no gradient).
    pub fn polyak(self, source: &Mlp, tau: f32) -> Self {
        let layers = self
            .layers
            .into_iter()
            .zip(&source.layers)
            .map(|(t, s)| {
                let sw = s.weight.val().detach();
                let weight = t
                    .weight
                    .map(|w| (w.detach() * (1.0 - tau) + sw * tau).detach());
                let bias = match (t.bias, &s.bias) {
                    (Some(tb), Some(sb)) => {
                        let sb = sb.val().detach();
                        Some(tb.map(|b| (b.detach() * (1.0 - tau) + sb * tau).detach()))
                    }
                    (b, _) => b,
                };
                Linear { weight, bias }
            })
            .collect();
        Self { layers }
    }

    /// The same network with burn tensors (for autodiff through it, and checkpoints).
    pub fn from_dense(net: &crate::dense::Dense, device: &Device) -> Self {
        let layers = (0..net.depth())
            .map(|l| {
                let (w, b) = net.layer(l);
                let weight = tensor2(w.to_vec(), net.sizes[l], net.sizes[l + 1], device);
                let bias = Tensor::<1>::from_data(TensorData::new(b.to_vec(), [b.len()]), device);
                Linear {
                    weight: Param::from_tensor(weight),
                    bias: Some(Param::from_tensor(bias)),
                }
            })
            .collect();
        Self { layers }
    }

    /// The same network as a [`crate::dense::Dense`] (a missing bias is zero).
    pub fn to_dense(&self) -> crate::dense::Dense {
        let sizes = self.sizes();
        let layers: Vec<_> = self
            .layers
            .iter()
            .map(|l| {
                let w = values(&l.weight.val());
                let out = l.weight.val().dims()[1];
                let b = l.bias.as_ref().map_or(vec![0.0; out], |b| values(&b.val()));
                (w, b)
            })
            .collect();
        crate::dense::Dense::from_layers(&sizes, &layers)
    }

    /// Layer widths, input first.
    pub fn sizes(&self) -> Vec<usize> {
        let mut s = vec![self.layers[0].weight.val().dims()[0]];
        s.extend(self.layers.iter().map(|l| l.weight.val().dims()[1]));
        s
    }
}

/// Running mean and standard deviation of observations (Welford), as the learner normalises
/// its inputs and exports them with the actor.
#[derive(Debug, Clone)]
pub struct RunningNorm {
    count: f64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl RunningNorm {
    /// Statistics of `dim`-vectors, empty.
    pub fn new(dim: usize) -> Self {
        Self {
            count: 0.0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }

    /// Adds one observation.
    pub fn update(&mut self, x: &[f64]) {
        self.count += 1.0;
        for i in 0..self.mean.len() {
            let d = x[i] - self.mean[i];
            self.mean[i] += d / self.count;
            self.m2[i] += d * (x[i] - self.mean[i]);
        }
    }

    /// Mean (f32).
    pub fn mean(&self) -> Vec<f32> {
        self.mean.iter().map(|&m| m as f32).collect()
    }

    /// Standard deviation (f32), at least 1e-2 so a constant input does not blow up.
    pub fn std(&self) -> Vec<f32> {
        self.m2
            .iter()
            .map(|&m| ((m / self.count.max(1.0)).sqrt().max(1e-2)) as f32)
            .collect()
    }

    /// `clamp((x - mean) / std, -5, 5)` of a `[rows, dim]` tensor (differentiable in `x`).
    pub fn normalize_tensor(&self, x: Tensor<2>) -> Tensor<2> {
        let [rows, n] = x.dims();
        let device = x.device();
        let mean = tensor2(self.mean().repeat(rows), rows, n, &device);
        let std = tensor2(self.std().repeat(rows), rows, n, &device);
        ((x - mean) / std).clamp(-crate::actor::OBS_CLIP, crate::actor::OBS_CLIP)
    }

    /// `clamp((x - mean) / std, -5, 5)` of a row-major `[n, dim]` batch, as the actor does.
    pub fn normalize(&self, x: &[f32]) -> Vec<f32> {
        let (mean, std) = (self.mean(), self.std());
        let d = mean.len();
        x.iter()
            .enumerate()
            .map(|(k, v)| {
                ((v - mean[k % d]) / std[k % d])
                    .clamp(-crate::actor::OBS_CLIP, crate::actor::OBS_CLIP)
            })
            .collect()
    }
}

impl RunningNorm {
    /// Observations counted.
    pub fn count(&self) -> f64 {
        self.count
    }

    /// The running mean and sum of squared deviations (Welford's `M2`), as saved.
    pub fn moments(&self) -> (Vec<f32>, Vec<f32>) {
        (
            self.mean.iter().map(|&m| m as f32).collect(),
            self.m2.iter().map(|&m| m as f32).collect(),
        )
    }

    /// Statistics restored from [`RunningNorm::moments`] and [`RunningNorm::count`].
    pub fn from_moments(count: f64, mean: &[f32], m2: &[f32]) -> Self {
        Self {
            count,
            mean: mean.iter().map(|&m| m as f64).collect(),
            m2: m2.iter().map(|&m| m as f64).collect(),
        }
    }

    /// Statistics fixed to `mean` and `std` (as loaded from a checkpoint).
    pub fn from_stats(mean: &[f32], std: &[f32]) -> Self {
        let count = 1.0;
        Self {
            count,
            mean: mean.iter().map(|&m| m as f64).collect(),
            m2: std.iter().map(|&s| (s as f64).powi(2) * count).collect(),
        }
    }
}
