//! The flow potential: its explicit input gradient against burn's own autodiff, its Jacobian
//! penalty's parameter gradient against finite differences of a plain f64 implementation, and
//! its density on a known 2-D Gaussian mixture.

use advice_policy::Rng;
use advice_policy::flow::{FlowConfig, FlowPotential, Maf, log_prob_and_gradient, made_masks};
use advice_policy::nets::{tensor2, values};
use burn::optim::GradientsParams;
use burn::tensor::Device;

#[test]
fn explicit_input_gradient_matches_autodiff() {
    let device = Device::flex().autodiff();
    let (d, h) = (3, 16);
    let maf = Maf::new(d, h, 3, &device, &mut Rng::new(1));
    let masks = made_masks(d, h);
    let mut rng = Rng::new(2);
    let x: Vec<f32> = (0..10 * d).map(|_| rng.range(-1.5, 1.5) as f32).collect();
    let z = tensor2(x, 10, d, &device).require_grad();
    let (lp, g) = log_prob_and_gradient(&maf, z.clone(), &masks, h);
    let explicit = values(&g.detach());
    let grads = lp.sum().backward();
    let auto = values(&z.grad(&grads).expect("input gradient"));
    for (e, a) in explicit.iter().zip(&auto) {
        assert!(
            (e - a).abs() <= 1e-4 * (1.0 + a.abs()),
            "explicit {e} vs autodiff {a}"
        );
    }
}

/// One plain layer: weights `[in x out]`, bias, in, out.
type Layer = (Vec<f64>, Vec<f64>, usize, usize);

/// The same flow in plain f64.
struct Plain {
    blocks: Vec<Vec<Layer>>,
    masks: [Vec<f64>; 3],
    d: usize,
}

impl Plain {
    fn from(maf: &Maf, d: usize, h: usize) -> Self {
        let m = made_masks(d, h);
        let blocks = maf
            .blocks
            .iter()
            .map(|b| {
                b.layers
                    .iter()
                    .map(|l| {
                        let [i, o] = l.weight.val().dims();
                        (
                            values(&l.weight.val()).iter().map(|&x| x as f64).collect(),
                            values(&l.bias.as_ref().unwrap().val())
                                .iter()
                                .map(|&x| x as f64)
                                .collect(),
                            i,
                            o,
                        )
                    })
                    .collect()
            })
            .collect();
        Self {
            blocks,
            masks: m.map(|v| v.iter().map(|&x| x as f64).collect()),
            d,
        }
    }

    fn dense(x: &[f64], (w, b, i, o): &Layer, mask: &[f64], relu: bool) -> Vec<f64> {
        (0..*o)
            .map(|c| {
                let s: f64 = (0..*i)
                    .map(|a| x[a] * w[a * o + c] * mask[a * o + c])
                    .sum::<f64>()
                    + b[c];
                if relu { s.max(0.0) } else { s }
            })
            .collect()
    }

    fn log_prob(&self, z: &[f64]) -> f64 {
        let mut v = z.to_vec();
        let mut log_det = 0.0;
        for (k, layers) in self.blocks.iter().enumerate() {
            if k > 0 {
                v.reverse();
            }
            let h1 = Self::dense(&v, &layers[0], &self.masks[0], true);
            let h2 = Self::dense(&h1, &layers[1], &self.masks[1], true);
            let mu = Self::dense(&h2, &layers[2], &self.masks[2], false);
            let alpha = Self::dense(&h2, &layers[3], &self.masks[2], false);
            v = (0..self.d)
                .map(|i| (v[i] - mu[i]) * (-alpha[i]).exp())
                .collect();
            log_det -= alpha.iter().sum::<f64>();
        }
        -0.5 * v.iter().map(|x| x * x).sum::<f64>()
            - 0.5 * self.d as f64 * (2.0 * std::f64::consts::PI).ln()
            + log_det
    }

    fn penalty(&self, xs: &[Vec<f64>]) -> f64 {
        let h = 1e-6;
        xs.iter()
            .map(|x| {
                (0..x.len())
                    .map(|k| {
                        let (mut p, mut m) = (x.clone(), x.clone());
                        p[k] += h;
                        m[k] -= h;
                        ((self.log_prob(&p) - self.log_prob(&m)) / (2.0 * h)).powi(2)
                    })
                    .sum::<f64>()
            })
            .sum::<f64>()
            / xs.len() as f64
    }
}

#[test]
fn jacobian_penalty_parameter_gradient_matches_finite_differences() {
    let device = Device::flex().autodiff();
    let (d, h) = (3, 8);
    let maf = Maf::new(d, h, 2, &device, &mut Rng::new(4));
    let masks = made_masks(d, h);
    let mut rng = Rng::new(5);
    let xs: Vec<Vec<f64>> = (0..6)
        .map(|_| (0..d).map(|_| rng.range(-1.0, 1.0)).collect())
        .collect();
    let flat: Vec<f32> = xs.iter().flatten().map(|&v| v as f32).collect();
    let (_, g) = log_prob_and_gradient(&maf, tensor2(flat, 6, d, &device), &masks, h);
    let penalty = g.powi_scalar(2).sum_dim(1).mean();
    let mut grads = GradientsParams::from_grads(penalty.backward(), &maf);
    let plain = Plain::from(&maf, d, h);
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    for (bi, block) in maf.blocks.iter().enumerate() {
        for (li, layer) in block.layers.iter().enumerate() {
            let ours = values(&grads.remove::<2>(layer.weight.id).expect("weight gradient"));
            let (i, o) = (plain.blocks[bi][li].2, plain.blocks[bi][li].3);
            for idx in (0..i * o).step_by(5) {
                if plain.masks[[0, 1, 2, 2][li]][idx] == 0.0 {
                    continue; // a masked-out weight has no effect
                }
                let step = 1e-5;
                let (mut p, mut m) = (Plain::from(&maf, d, h), Plain::from(&maf, d, h));
                p.blocks[bi][li].0[idx] += step;
                m.blocks[bi][li].0[idx] -= step;
                let fd = (p.penalty(&xs) - m.penalty(&xs)) / (2.0 * step);
                let scale = fd.abs().max((ours[idx] as f64).abs()).max(1e-2);
                worst = worst.max((ours[idx] as f64 - fd).abs() / scale);
                checked += 1;
            }
        }
    }
    eprintln!("checked {checked} weights, worst relative error {worst:e}");
    assert!(checked > 20);
    assert!(worst < 1e-3, "worst relative error {worst}");
}

#[test]
fn log_density_of_a_gaussian_mixture_is_within_a_tenth_of_a_nat() {
    // 0.5 N((-1, 0), 0.6^2 I) + 0.5 N((1, 0.5), 0.6^2 I): the first coordinate is the
    // "observation", the second the "action".
    let sigma = 0.6f64;
    let mut rng = Rng::new(6);
    let sample = |rng: &mut Rng| {
        let (cx, cy) = if rng.uniform() < 0.5 {
            (-1.0, 0.0)
        } else {
            (1.0, 0.5)
        };
        [cx + sigma * rng.normal(), cy + sigma * rng.normal()]
    };
    let density = |p: [f64; 2]| {
        let n = |cx: f64, cy: f64| {
            (-((p[0] - cx).powi(2) + (p[1] - cy).powi(2)) / (2.0 * sigma * sigma)).exp()
                / (2.0 * std::f64::consts::PI * sigma * sigma)
        };
        0.5 * n(-1.0, 0.0) + 0.5 * n(1.0, 0.5)
    };
    let train: Vec<[f64; 2]> = (0..4000).map(|_| sample(&mut rng)).collect();
    let obs: Vec<f32> = train.iter().map(|p| p[0] as f32).collect();
    let act: Vec<f32> = train.iter().map(|p| p[1] as f32).collect();
    let config = FlowConfig {
        layers: 4,
        hidden: 64,
        lr: 1e-3,
        batch_size: 256,
        steps: 1500,
        ..Default::default()
    };
    let (flow, fit) = FlowPotential::train(&config, &obs, &act, 1, 1, |_, _| {});
    let curve = fit.nll;
    assert!(curve.last().unwrap() < &curve[0]);
    let held_out: Vec<[f64; 2]> = (0..2000).map(|_| sample(&mut rng)).collect();
    // The flow sees the normalised observation: undo that Jacobian to compare densities of x.
    let (mean, std) = (flow.norm.mean()[0] as f64, flow.norm.std()[0] as f64);
    let z: Vec<f32> = held_out
        .iter()
        .flat_map(|p| [((p[0] - mean) / std) as f32, p[1] as f32])
        .collect();
    let ours: f64 = flow
        .log_prob(&z)
        .iter()
        .map(|&l| l as f64 - std.ln())
        .sum::<f64>()
        / 2000.0;
    let truth: f64 = held_out.iter().map(|&p| density(p).ln()).sum::<f64>() / 2000.0;
    eprintln!("held-out mean log-likelihood: flow {ours:.4}, truth {truth:.4}");
    assert!((ours - truth).abs() < 0.1, "flow {ours} vs truth {truth}");
}

/// `keep_best_every`: the checkpoints do not change the training (the same minibatch NLL at
/// every step as without them), the flow keeps the checkpoint with the lowest loss on all
/// pairs, and that loss is the kept flow's own mean NLL over the data, recomputed here.
#[test]
fn keep_best_keeps_the_checkpoint_with_the_lowest_loss_on_all_pairs() {
    let mut rng = Rng::new(5);
    // A thin ridge (the action a function of the state, as a noise-free expert's): the fit
    // climbs it in bursts and falls off it now and then at this learning rate.
    let obs: Vec<f32> = (0..600).map(|_| rng.range(-1.0, 1.0) as f32).collect();
    let act: Vec<f32> = obs
        .iter()
        .map(|&x| 0.5 * x + 0.01 * rng.range(-1.0, 1.0) as f32)
        .collect();
    let plain_config = FlowConfig {
        layers: 2,
        hidden: 32,
        lr: 5e-3,
        batch_size: 64,
        steps: 400,
        ..Default::default()
    };
    let config = FlowConfig {
        keep_best_every: 25,
        ..plain_config.clone()
    };
    let (plain, plain_fit) = FlowPotential::train(&plain_config, &obs, &act, 1, 1, |_, _| {});
    let (kept, fit) = FlowPotential::train(&config, &obs, &act, 1, 1, |_, _| {});
    assert!(plain_fit.checkpoints.is_empty());
    assert_eq!(plain_fit.kept_step, 399);
    assert_eq!(plain_fit.nll, fit.nll, "checkpoints changed the training");
    let steps: Vec<usize> = fit.checkpoints.iter().map(|c| c.0).collect();
    assert_eq!(steps, (1..=16).map(|k| 25 * k - 1).collect::<Vec<_>>());
    let (best_step, best_loss) = fit
        .checkpoints
        .iter()
        .copied()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap();
    assert_eq!(fit.kept_step, best_step);
    let z: Vec<f32> = kept
        .norm
        .normalize(&obs)
        .iter()
        .zip(&act)
        .flat_map(|(&o, &a)| [o, a])
        .collect();
    let mean_nll = |f: &FlowPotential| -> f32 {
        -f.log_prob(&z).iter().map(|&l| l as f64).sum::<f64>() as f32 / 600.0
    };
    let ours = mean_nll(&kept);
    assert!(
        (ours - best_loss).abs() <= 1e-4 * (1.0 + best_loss.abs()),
        "kept flow's NLL {ours} vs its checkpoint's {best_loss}"
    );
    let last_loss = fit.checkpoints.last().unwrap().1;
    assert!(
        (mean_nll(&plain) - last_loss).abs() <= 1e-4 * (1.0 + last_loss.abs()),
        "the plain flow is the last checkpoint"
    );
    eprintln!("kept step {best_step}: {best_loss:.4}; last {last_loss:.4}");
}

#[test]
fn a_standardised_flow_has_the_spread_of_its_scale_on_the_demonstrations_and_survives_a_reload() {
    let mut rng = Rng::new(9);
    // Most pairs at one point (an expert at rest after the task), the rest spread: the density
    // of the bounded form is then far larger at the rest than anywhere on the way.
    let (mut obs, mut act) = (Vec::new(), Vec::new());
    for i in 0..600 {
        if i % 3 == 0 {
            let x = rng.range(-1.0, 1.0) as f32;
            obs.push(x);
            act.push(-0.5 * x + 0.05 * rng.range(-1.0, 1.0) as f32);
        } else {
            obs.push(0.0 + 0.001 * rng.range(-1.0, 1.0) as f32);
            act.push(0.001 * rng.range(-1.0, 1.0) as f32);
        }
    }
    let base = FlowConfig {
        layers: 2,
        hidden: 32,
        lr: 2e-3,
        batch_size: 64,
        steps: 300,
        scale: 3.0,
        ..Default::default()
    };
    let raw = FlowConfig {
        standardize: true,
        floor: 0.0,
        ..base.clone()
    };
    let floored = FlowConfig {
        standardize: true,
        floor: 3.0,
        ..base.clone()
    };
    let (bounded, _) = FlowPotential::train(&base, &obs, &act, 1, 1, |_, _| {});
    let (plain, _) = FlowPotential::train(&raw, &obs, &act, 1, 1, |_, _| {});
    let (soft, _) = FlowPotential::train(&floored, &obs, &act, 1, 1, |_, _| {});
    assert!(bounded.standardized.is_none());
    // The same training: only the form of Phi differs.
    assert_eq!(
        plain.log_prob_of_rows(&obs, &act, 1),
        bounded.log_prob_of_rows(&obs, &act, 1)
    );
    let moments = |v: &[f32]| {
        advice_policy::nets::standardizing_moments(&v.iter().map(|&x| x as f64).collect::<Vec<_>>())
    };
    let (m, s) = moments(&plain.values(&obs, &act, 1));
    assert!(
        m.abs() < 1e-3 && (s - 3.0).abs() < 1e-3,
        "mean {m}, std {s}"
    );
    let (_, bounded_spread) = moments(&bounded.values(&obs, &act, 1));
    // The bounded form's spread is in the density's units instead.
    assert!(
        (bounded_spread - 3.0).abs() > 0.1,
        "the bounded form's spread {bounded_spread}"
    );
    // With the floor: never below 0, and within the floor's softness of 3 * (z + 3) above it.
    let lp = plain.log_prob_of_rows(&obs, &act, 1);
    let (mean, std, floor) = soft.standardized.unwrap();
    assert_eq!(floor, 3.0);
    for (phi, l) in soft.values(&obs, &act, 1).iter().zip(&lp) {
        let z = (*l as f64 - mean) / std;
        assert!(*phi >= 0.0);
        assert!(*phi as f64 >= 3.0 * (z + 3.0) - 1e-3);
        assert!(*phi as f64 <= 3.0 * ((z + 3.0).max(0.0) + 2f64.ln()) + 1e-3);
    }
    // Saved and loaded, the same values; a file whose spread is not positive is refused.
    let dir = std::env::temp_dir().join(format!("advice-flow-std-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("flow.safetensors");
    soft.save(&file, 1).unwrap();
    let back = FlowPotential::load(&file, 1, 1).unwrap();
    assert_eq!(back.standardized, soft.standardized);
    assert_eq!(back.values(&obs, &act, 1), soft.values(&obs, &act, 1));
    let mut broken = soft;
    broken.standardized = Some((mean, 0.0, floor));
    broken.save(&file, 1).unwrap();
    let err = FlowPotential::load(&file, 1, 1)
        .err()
        .expect("a zero std is refused")
        .to_string();
    assert!(err.contains("log_p_std"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_hand_written_phi_and_action_gradient_match_burns_autodiff_in_every_form() {
    use advice_policy::td3::Potential;
    let mut rng = Rng::new(21);
    let (n, m) = (3, 2);
    // Demonstrations along a curve, actions a function of the state plus noise.
    let (mut obs, mut act) = (Vec::new(), Vec::new());
    for _ in 0..400 {
        let t = rng.range(-1.0, 1.0);
        obs.extend([t, t * t, 0.3 * t].map(|x| (x + 0.02 * rng.range(-1.0, 1.0)) as f32));
        act.extend([-t, 0.5 * t].map(|x| (x + 0.05 * rng.range(-1.0, 1.0)) as f32));
    }
    let base = FlowConfig {
        layers: 3,
        hidden: 24,
        lr: 2e-3,
        batch_size: 64,
        steps: 150,
        ..Default::default()
    };
    let forms = [
        ("bounded", base.clone()),
        (
            "unbounded",
            FlowConfig {
                bounded_k: 0.0,
                ..base.clone()
            },
        ),
        (
            "standardised",
            FlowConfig {
                standardize: true,
                floor: 0.0,
                ..base.clone()
            },
        ),
        (
            "standardised, floored",
            FlowConfig {
                standardize: true,
                ..base.clone()
            },
        ),
    ];
    // Rows on the data, beside it and far away (where the floor is flat and alpha may clamp);
    // an odd count, so the two threads' halves differ.
    let rows = 37;
    let (mut o, mut a) = (Vec::new(), Vec::new());
    for r in 0..rows {
        let spread = [0.05, 0.5, 4.0][r % 3];
        o.extend_from_slice(&obs[r * n..(r + 1) * n]);
        for v in o.iter_mut().rev().take(n) {
            *v += (spread * rng.range(-1.0, 1.0)) as f32;
        }
        a.extend((0..m).map(|_| (spread * rng.range(-1.0, 1.0)) as f32));
    }
    let close = |x: f32, y: f32| (x - y).abs() <= 2e-4 * (1.0 + y.abs());
    for (name, config) in forms {
        let (flow, _) = FlowPotential::train(&config, &obs, &act, n, m, |_, _| {});
        let burn = advice_policy::td3::Autodiff(&flow);
        let values = Potential::values(&flow, &o, &a, n, m);
        let reference = Potential::values(&burn, &o, &a, n, m);
        for (r, (v, w)) in values.iter().zip(&reference).enumerate() {
            assert!(close(*v, *w), "{name}, row {r}: Phi {v} against burn's {w}");
        }
        for ascent in [false, true] {
            let (v, g) = flow.phi_and_grad(&o, &a, n, m, ascent);
            let (w, h) = burn.phi_and_grad(&o, &a, n, m, ascent);
            assert_eq!((v.len(), g.len()), (rows, rows * m));
            for (r, (v, w)) in v.iter().zip(&w).enumerate() {
                assert!(
                    close(*v, *w),
                    "{name}, ascent {ascent}, row {r}: {v} against {w}"
                );
            }
            for (i, (g, h)) in g.iter().zip(&h).enumerate() {
                assert!(
                    close(*g, *h),
                    "{name}, ascent {ascent}, row {}, action {}: dPhi/da {g} against burn's {h}",
                    i / m,
                    i % m
                );
            }
            assert!(
                g.iter().any(|x| x.abs() > 1e-3),
                "{name}: a gradient that is not zero"
            );
        }
    }
}
