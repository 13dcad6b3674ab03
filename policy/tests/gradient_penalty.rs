//! The WGAN-GP penalty's parameter gradient (burn, through the explicit input gradient)
//! against central finite differences of a plain f64 implementation of the same penalty.

use advice_policy::Rng;
use advice_policy::gan::{gradient_penalty, input_gradient};
use advice_policy::nets::{Mlp, tensor2, values};
use burn::optim::GradientsParams;
use burn::tensor::Device;

/// Plain f64 ReLU MLP: layers of ([in x out] row-major weights, bias).
struct Plain {
    layers: Vec<(Vec<f64>, Vec<f64>, usize, usize)>,
}

impl Plain {
    fn from(mlp: &Mlp) -> Self {
        let layers = mlp
            .layers
            .iter()
            .map(|l| {
                let [i, o] = l.weight.val().dims();
                let w = values(&l.weight.val()).iter().map(|&x| x as f64).collect();
                let b = values(&l.bias.as_ref().unwrap().val())
                    .iter()
                    .map(|&x| x as f64)
                    .collect();
                (w, b, i, o)
            })
            .collect();
        Self { layers }
    }

    /// D(x) for one row.
    fn d(&self, x: &[f64]) -> f64 {
        let mut h = x.to_vec();
        let last = self.layers.len() - 1;
        for (k, (w, b, i, o)) in self.layers.iter().enumerate() {
            let mut y = b.clone();
            for a in 0..*i {
                for c in 0..*o {
                    y[c] += h[a] * w[a * o + c];
                }
            }
            if k < last {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            h = y;
        }
        h[0]
    }

    /// mean over rows of (||grad_x D|| - 1)^2, the input gradient by central differences.
    fn penalty(&self, xs: &[Vec<f64>]) -> f64 {
        let h = 1e-6;
        xs.iter()
            .map(|x| {
                let g: Vec<f64> = (0..x.len())
                    .map(|k| {
                        let (mut p, mut m) = (x.clone(), x.clone());
                        p[k] += h;
                        m[k] -= h;
                        (self.d(&p) - self.d(&m)) / (2.0 * h)
                    })
                    .collect();
                (g.iter().map(|v| v * v).sum::<f64>().sqrt() - 1.0).powi(2)
            })
            .sum::<f64>()
            / xs.len() as f64
    }
}

#[test]
fn input_gradient_matches_finite_differences() {
    let device = Device::flex().autodiff();
    let mlp = Mlp::new(&[4, 16, 16, 1], &device, &mut Rng::new(1));
    let plain = Plain::from(&mlp);
    let mut rng = Rng::new(2);
    let xs: Vec<Vec<f64>> = (0..8)
        .map(|_| (0..4).map(|_| rng.range(-1.0, 1.0)).collect())
        .collect();
    let flat: Vec<f32> = xs.iter().flatten().map(|&v| v as f32).collect();
    let g = values(&input_gradient(&mlp, tensor2(flat, 8, 4, &device)));
    for (r, x) in xs.iter().enumerate() {
        for k in 0..4 {
            let (mut p, mut m) = (x.clone(), x.clone());
            p[k] += 1e-6;
            m[k] -= 1e-6;
            let fd = (plain.d(&p) - plain.d(&m)) / 2e-6;
            assert!(
                (g[r * 4 + k] as f64 - fd).abs() < 1e-4 * (1.0 + fd.abs()),
                "row {r} input {k}: {} vs {fd}",
                g[r * 4 + k]
            );
        }
    }
}

#[test]
fn penalty_parameter_gradient_matches_finite_differences() {
    let device = Device::flex().autodiff();
    let mlp = Mlp::new(&[3, 8, 8, 1], &device, &mut Rng::new(5));
    let mut rng = Rng::new(6);
    let xs: Vec<Vec<f64>> = (0..6)
        .map(|_| (0..3).map(|_| rng.range(-1.0, 1.0)).collect())
        .collect();
    let flat: Vec<f32> = xs.iter().flatten().map(|&v| v as f32).collect();
    let penalty = gradient_penalty(&mlp, tensor2(flat, 6, 3, &device));
    let mut grads = GradientsParams::from_grads(penalty.backward(), &mlp);
    let mut checked = 0;
    let mut worst: f64 = 0.0;
    for layer in 0..3 {
        let weight = &mlp.layers[layer].weight;
        let g = values(&grads.remove::<2>(weight.id).expect("gradient of a weight"));
        let plain = Plain::from(&mlp);
        let (i, o) = (plain.layers[layer].2, plain.layers[layer].3);
        for idx in (0..i * o).step_by(3) {
            let h = 1e-5;
            let (mut p, mut m) = (Plain::from(&mlp), Plain::from(&mlp));
            p.layers[layer].0[idx] += h;
            m.layers[layer].0[idx] -= h;
            let fd = (p.penalty(&xs) - m.penalty(&xs)) / (2.0 * h);
            let ours = g[idx] as f64;
            let scale = fd.abs().max(ours.abs()).max(1e-3);
            worst = worst.max((ours - fd).abs() / scale);
            checked += 1;
        }
    }
    eprintln!("checked {checked} weights, worst relative error {worst:e}");
    assert!(checked > 20);
    assert!(worst < 1e-3, "worst relative error {worst}");
}
