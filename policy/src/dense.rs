//! Small ReLU MLPs with hand-written forward and backward passes (f32, row-major), and Adam:
//! the learner's networks.
//!
//! At the paper's sizes (3 x 256, batches of 256) a training step is a few dozen matrix
//! products of at most 256 x 256 x 256 and a little elementwise work. A general autodiff
//! graph spends as long building, allocating and walking itself as the products take; here
//! every buffer is allocated once and reused, the products are [`gemm`]'s kernels, and the
//! elementwise work is fused into the loops around them (bias, ReLU and its mask). Results are
//! bit-for-bit repeatable: each product's summation order is fixed by its shape alone.
//!
//! Layout: a network's parameters are one flat vector, layer by layer, the weight `[in, out]`
//! (row-major) and then the bias `[out]`; gradients and Adam moments have the same layout.

use gemm::Parallelism;

use crate::Rng;
use crate::actor::{Activation, ActorWeights};

/// A function compiled three times: for any x86-64, for AVX2 with FMA and for AVX-512, picked
/// at run time. The body is plain Rust (no fused multiply-adds are introduced, so all give the
/// same bits).
macro_rules! wide {
    ($(#[$m:meta])* pub fn $name:ident($($arg:ident: $ty:ty),*) $body:block) => {
        $(#[$m])*
        pub fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn plain($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                unsafe fn avx512($($arg: $ty),*) {
                    plain($($arg),*)
                }
                #[target_feature(enable = "avx2,fma")]
                unsafe fn avx2($($arg: $ty),*) {
                    plain($($arg),*)
                }
                if std::is_x86_feature_detected!("avx512f") {
                    // SAFETY: this CPU has the features `avx512` is compiled for.
                    return unsafe { avx512($($arg),*) };
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: this CPU has the features `avx2` is compiled for.
                    return unsafe { avx2($($arg),*) };
                }
            }
            plain($($arg),*)
        }
    };
}

/// `d = d` where `x > 0`, else `+0.0`, element by element over the first `d.len()`: the one
/// loop behind [`relu`] (`x` = `d`) and [`relu_mask`]. Written with AVX2 intrinsics where the
/// CPU has them: from a plain `if x > 0 { d } else { 0 }` the compiler makes a masked store of
/// the zeros (`vmaskmovps`), many times slower than a plain store on AMD's cores. The bits are
/// those of the plain loop (`NaN` and `-0.0` in `x` give `+0.0`).
fn keep_positive(d: &mut [f32], x: Option<&[f32]>) {
    let n = d.len();
    if let Some(x) = x {
        assert!(x.len() >= n, "mask shorter than the values");
    }
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: this CPU has AVX2; the slices hold at least `n` elements (asserted above).
        done = unsafe { keep_positive_avx2(d, x) };
    }
    for i in done..n {
        let v = x.map_or(d[i], |x| x[i]);
        d[i] = if v > 0.0 { d[i] } else { 0.0 };
    }
}

/// [`keep_positive`] on whole groups of 8; returns how many elements it did.
///
/// # Safety
/// The CPU has AVX2, and `x`, if given, holds at least `d.len()` elements.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn keep_positive_avx2(d: &mut [f32], x: Option<&[f32]>) -> usize {
    use std::arch::x86_64::{_CMP_GT_OQ, _mm256_and_ps, _mm256_cmp_ps, _mm256_loadu_ps};
    use std::arch::x86_64::{_mm256_setzero_ps, _mm256_storeu_ps};
    let n = d.len() / 8 * 8;
    let zero = _mm256_setzero_ps();
    let dp = d.as_mut_ptr();
    let xp = x.map_or(dp.cast_const(), <[f32]>::as_ptr);
    for i in (0..n).step_by(8) {
        // SAFETY: `i + 8 <= n <= d.len() <= x.len()`, so both 8-float loads and the store are
        // in bounds; unaligned loads and stores are allowed.
        unsafe {
            let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(_mm256_loadu_ps(xp.add(i)), zero);
            _mm256_storeu_ps(dp.add(i), _mm256_and_ps(_mm256_loadu_ps(dp.add(i)), keep));
        }
    }
    n
}

/// This core's f32 peak in GFLOP/s, measured: twelve independent chains of fused
/// multiply-adds on the widest vectors the CPU has (AVX-512's 16 floats, else AVX2's 8) for
/// `flops` floating-point operations, so the latency of one chain is hidden and both FMA units
/// stay busy. `None` without FMA (or off x86-64). The ceiling a product is measured against.
pub fn fma_peak(flops: f64) -> Option<(f64, &'static str)> {
    #[cfg(target_arch = "x86_64")]
    {
        let start = std::time::Instant::now();
        let (done, width) = if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: this CPU has AVX-512F.
            (unsafe { fma_chains_avx512(flops) }, "AVX-512")
        } else if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: this CPU has AVX2 and FMA.
            (unsafe { fma_chains_avx2(flops) }, "AVX2 + FMA")
        } else {
            return None;
        };
        return Some((done / start.elapsed().as_secs_f64() / 1e9, width));
    }
    #[allow(unreachable_code)]
    {
        let _ = flops;
        None
    }
}

/// An `unsafe fn $name(flops: f64) -> f64` compiled for `$feature`: twelve chains of
/// `$lanes`-float FMAs (with that width's intrinsics), at least `flops` operations; returns how
/// many it did. The caller makes sure the CPU has `$feature`.
macro_rules! fma_chains {
    ($(#[$m:meta])* $name:ident, $feature:literal, $lanes:literal,
     $set1:ident, $fmadd:ident, $add:ident, $store:ident) => {
        $(#[$m])*
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feature)]
        unsafe fn $name(flops: f64) -> f64 {
            use std::arch::x86_64::{$add, $fmadd, $set1, $store};
            let (m, c) = ($set1(0.999_999), $set1(1e-7));
            let mut acc = [$set1(1.0); 12];
            let per_round = (12 * 2 * $lanes) as f64;
            let rounds = (flops / per_round).ceil() as u64;
            for _ in 0..rounds {
                for a in &mut acc {
                    *a = $fmadd(*a, m, c);
                }
            }
            let sum = acc.iter().fold($set1(0.0), |s, &a| $add(s, a));
            let mut out = [0.0f32; $lanes];
            // SAFETY: `out` holds the `$lanes` floats stored.
            unsafe { $store(out.as_mut_ptr(), sum) };
            std::hint::black_box(out);
            rounds as f64 * per_round
        }
    };
}

fma_chains!(
    /// [`fma_peak`]'s loop on AVX2's 8 floats.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA.
    fma_chains_avx2, "avx2,fma", 8,
    _mm256_set1_ps, _mm256_fmadd_ps, _mm256_add_ps, _mm256_storeu_ps
);

fma_chains!(
    /// [`fma_peak`]'s loop on AVX-512's 16 floats.
    ///
    /// # Safety
    /// The CPU has AVX-512F.
    fma_chains_avx512, "avx512f", 16,
    _mm512_set1_ps, _mm512_fmadd_ps, _mm512_add_ps, _mm512_storeu_ps
);

/// `v = max(v, 0)` (`NaN` and `-0.0` become `+0.0`).
pub fn relu(v: &mut [f32]) {
    keep_positive(v, None);
}

/// `d = 0` where the ReLU output `x` is 0 (its gradient's mask).
pub fn relu_mask(d: &mut [f32], x: &[f32]) {
    keep_positive(d, Some(x));
}

wide! {
    /// `sums[j] += sum_r g[r, j]` for `g` of rows `sums.len()` wide.
    pub fn add_column_sums(sums: &mut [f32], g: &[f32]) {
        let width = sums.len();
        for row in g.chunks_exact(width) {
            for (s, &v) in sums.iter_mut().zip(row) {
                *s += v;
            }
        }
    }
}

wide! {
    /// `t = t * (1 - tau) + s * tau`.
    pub fn polyak_into(t: &mut [f32], s: &[f32], tau: f32) {
        for (t, &s) in t.iter_mut().zip(s) {
            *t = *t * (1.0 - tau) + s * tau;
        }
    }
}

wide! {
    /// `a += b`.
    pub fn add_into(a: &mut [f32], b: &[f32]) {
        for (a, &b) in a.iter_mut().zip(b) {
            *a += b;
        }
    }
}

wide! {
    /// Adam's moments and step over a slice: `(lr, beta1, beta2, factor, eps)`, `factor` and
    /// `eps` already bias-corrected.
    pub fn adam_slice(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], k: (f32, f32, f32, f32, f32)) {
        let (lr, b1, b2, factor, eps) = k;
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            *m = *m * b1 + g * (1.0 - b1);
            *v = *v * b2 + g * g * (1.0 - b2);
            *p -= lr * (*m * factor / (v.sqrt() + eps));
        }
    }
}

/// `c = a b` or, if `accumulate`, `c += a b`, for row-major `a` (`[m, k]`, or `[k, m]` read
/// transposed if `a_t`), `b` (`[k, n]`, or `[n, k]` read transposed if `b_t`) and `c` (`[m, n]`).
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    (m, n, k): (usize, usize, usize),
    c: &mut [f32],
    accumulate: bool,
    a: &[f32],
    a_t: bool,
    b: &[f32],
    b_t: bool,
    threads: usize,
) {
    assert!(c.len() >= m * n && a.len() >= m * k && b.len() >= k * n);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    // (row stride, column stride) of each operand.
    let (a_rs, a_cs) = if a_t {
        (1, m as isize)
    } else {
        (k as isize, 1)
    };
    let (b_rs, b_cs) = if b_t {
        (1, k as isize)
    } else {
        (n as isize, 1)
    };
    let parallelism = if threads > 1 {
        Parallelism::Rayon(threads)
    } else {
        Parallelism::None
    };
    // SAFETY: the asserts above bound every index the strides reach: a's (i, p) at most
    // (m-1)*k + (k-1) (or its transpose), b's (p, j) likewise, c's (i, j) at most m*n - 1;
    // `c` is borrowed mutably and the operands immutably, so nothing aliases.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Copies `rows` rows of `a` (`wa` wide) and `b` (`wb` wide) side by side into `out`: a critic's
/// input `[s | a]`.
pub fn concat_columns(a: &[f32], wa: usize, b: &[f32], wb: usize, rows: usize, out: &mut Vec<f32>) {
    out.clear();
    out.reserve(rows * (wa + wb));
    for r in 0..rows {
        out.extend_from_slice(&a[r * wa..(r + 1) * wa]);
        out.extend_from_slice(&b[r * wb..(r + 1) * wb]);
    }
}

/// A ReLU MLP: ReLU between layers, the last layer linear.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    /// Layer widths, input first.
    pub sizes: Vec<usize>,
    /// All parameters, layer by layer: weight `[in, out]`, then bias `[out]`.
    pub params: Vec<f32>,
}

/// What a forward pass keeps for its backward pass: each layer's input (for the first layer,
/// a copy of the network's input; after it, the previous layer's ReLU output) and the output.
#[derive(Debug, Clone, Default)]
pub struct Tape {
    /// Rows of the pass.
    pub rows: usize,
    acts: Vec<Vec<f32>>,
    grad: [Vec<f32>; 2],
}

impl Tape {
    /// The network's output, `[rows, out]`.
    pub fn output(&self) -> &[f32] {
        self.acts.last().map_or(&[], Vec::as_slice)
    }
}

/// Buffers that calls in flight on several threads take and give back, so that a hot path
/// allocates them once.
#[derive(Debug, Default)]
pub struct Pool<T>(std::sync::Mutex<Vec<T>>);

impl<T: Default> Pool<T> {
    /// A buffer given back earlier, or a new one.
    pub fn take(&self) -> T {
        self.0
            .lock()
            .ok()
            .and_then(|mut t| t.pop())
            .unwrap_or_default()
    }

    /// Gives `buffer` back for the next call.
    pub fn put(&self, buffer: T) {
        if let Ok(mut t) = self.0.lock() {
            t.push(buffer);
        }
    }
}

/// Resizes `v` to `len` without shrinking its allocation.
fn fit(v: &mut Vec<f32>, len: usize) {
    v.resize(len, 0.0);
}

impl Dense {
    /// Layers of `sizes` initialised like PyTorch's `nn.Linear` from `rng` (as
    /// [`crate::nets::Mlp::new`] does, draw for draw).
    pub fn new(sizes: &[usize], rng: &mut Rng) -> Self {
        let mut params = Vec::with_capacity(Self::count(sizes));
        for w in sizes.windows(2) {
            let (weight, bias) = crate::actor::pytorch_init(rng, w[0], w[1]);
            params.extend(weight);
            params.extend(bias);
        }
        Self {
            sizes: sizes.to_vec(),
            params,
        }
    }

    /// A network of `sizes` from its layers' (weight `[in, out]`, bias `[out]`).
    pub fn from_layers(sizes: &[usize], layers: &[(Vec<f32>, Vec<f32>)]) -> Self {
        assert_eq!(
            layers.len() + 1,
            sizes.len(),
            "one (weight, bias) per layer"
        );
        let mut params = Vec::with_capacity(Self::count(sizes));
        for ((w, b), s) in layers.iter().zip(sizes.windows(2)) {
            assert_eq!((w.len(), b.len()), (s[0] * s[1], s[1]), "layer shape");
            params.extend(w);
            params.extend(b);
        }
        Self {
            sizes: sizes.to_vec(),
            params,
        }
    }

    /// Parameters of a network of `sizes`.
    pub fn count(sizes: &[usize]) -> usize {
        sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Where layer `l`'s weight starts, its width in and out.
    fn offset(&self, l: usize) -> (usize, usize, usize) {
        let at = self.sizes[..=l]
            .windows(2)
            .map(|w| w[0] * w[1] + w[1])
            .sum();
        (at, self.sizes[l], self.sizes[l + 1])
    }

    /// Layer `l`'s weight `[in, out]` and bias `[out]`.
    pub fn layer(&self, l: usize) -> (&[f32], &[f32]) {
        let (at, i, o) = self.offset(l);
        (
            &self.params[at..at + i * o],
            &self.params[at + i * o..at + i * o + o],
        )
    }

    /// Layers.
    pub fn depth(&self) -> usize {
        self.sizes.len() - 1
    }

    /// Input width.
    pub fn input_width(&self) -> usize {
        self.sizes[0]
    }

    /// Output width.
    pub fn output_width(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// The forward pass on `rows` rows of `x` (`[rows, in]`), kept in `tape`; returns the
    /// output `[rows, out]`.
    pub fn forward<'t>(
        &self,
        x: &[f32],
        rows: usize,
        tape: &'t mut Tape,
        threads: usize,
    ) -> &'t [f32] {
        assert_eq!(x.len(), rows * self.input_width(), "input shape");
        let depth = self.depth();
        tape.rows = rows;
        tape.acts.resize_with(depth + 1, Vec::new);
        fit(&mut tape.acts[0], x.len());
        tape.acts[0].copy_from_slice(x);
        for l in 0..depth {
            let (w, b) = self.layer(l);
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            let (before, after) = tape.acts.split_at_mut(l + 1);
            let out = &mut after[0];
            fit(out, rows * o);
            for r in 0..rows {
                out[r * o..(r + 1) * o].copy_from_slice(b);
            }
            matmul(
                (rows, o, i),
                out,
                true,
                &before[l],
                false,
                w,
                false,
                threads,
            );
            if l + 1 < depth {
                relu(out);
            }
        }
        tape.output()
    }

    /// The forward pass without a tape (for evaluation): the output `[rows, out]`.
    pub fn eval(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let mut tape = Tape::default();
        self.forward(x, rows, &mut tape, 1);
        tape.acts.pop().unwrap_or_default()
    }

    /// The backward pass of the forward pass in `tape`, from the gradient `grad_out` of a loss
    /// with respect to the output (`[rows, out]`). Adds the parameter gradients to `grads` if
    /// given (the caller zeroes them), and writes the gradient with respect to the input to
    /// `input_grad` if given.
    pub fn backward(
        &self,
        tape: &mut Tape,
        grad_out: &[f32],
        mut grads: Option<&mut [f32]>,
        input_grad: Option<&mut Vec<f32>>,
        threads: usize,
    ) {
        let rows = tape.rows;
        let depth = self.depth();
        assert_eq!(grad_out.len(), rows * self.output_width(), "gradient shape");
        let [g, next] = &mut tape.grad;
        fit(g, grad_out.len());
        g.copy_from_slice(grad_out);
        let wants_input = input_grad.is_some();
        for l in (0..depth).rev() {
            let (at, i, o) = self.offset(l);
            if let Some(grads) = grads.as_deref_mut() {
                let (gw, gb) = grads[at..at + i * o + o].split_at_mut(i * o);
                // dW += x^T g
                matmul(
                    (i, o, rows),
                    gw,
                    true,
                    &tape.acts[l],
                    true,
                    g,
                    false,
                    threads,
                );
                add_column_sums(gb, g);
            }
            if l == 0 && !wants_input {
                break;
            }
            // dx = g W^T, through the ReLU that made x (not for the network's input).
            let w = &self.params[at..at + i * o];
            fit(next, rows * i);
            matmul((rows, i, o), next, false, g, false, w, true, threads);
            if l > 0 {
                relu_mask(next, &tape.acts[l]);
            }
            std::mem::swap(g, next);
        }
        if let Some(out) = input_grad {
            fit(out, g.len());
            out.copy_from_slice(g);
        }
    }

    /// `self = tau * source + (1 - tau) * self`, parameter by parameter.
    pub fn polyak(&mut self, source: &Dense, tau: f32) {
        polyak_into(&mut self.params, &source.params, tau);
    }

    /// Whether every parameter is finite.
    pub fn finite(&self) -> bool {
        self.params.iter().all(|v| v.is_finite())
    }

    /// The weights as a real-time actor blob (`tanh` output), with observation statistics.
    pub fn to_actor_weights(
        &self,
        version: u64,
        obs_mean: &[f32],
        obs_std: &[f32],
    ) -> ActorWeights {
        let layers = (0..self.depth())
            .map(|l| {
                let (w, b) = self.layer(l);
                let (inp, out) = (self.sizes[l], self.sizes[l + 1]);
                // Stored [in, out]; the blob holds one row per output.
                let mut rows = vec![0.0; inp * out];
                for i in 0..inp {
                    for o in 0..out {
                        rows[o * inp + i] = w[i * out + o];
                    }
                }
                (rows, b.to_vec())
            })
            .collect();
        ActorWeights {
            version,
            activation: Activation::Relu,
            sizes: self.sizes.clone(),
            obs_mean: obs_mean.to_vec(),
            obs_std: obs_std.to_vec(),
            layers,
        }
    }
}

/// Adam (Kingma and Ba), as PyTorch and burn define it: with bias-corrected moments `m^`, `v^`,
/// `p -= lr * m^ / (sqrt(v^) + eps)`.
#[derive(Debug, Clone)]
pub struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: i32,
    beta1: f32,
    beta2: f32,
    eps: f32,
}

impl Adam {
    /// Moments for `params` parameters, betas (0.9, 0.999), epsilon `eps`.
    pub fn new(params: usize, eps: f32) -> Self {
        Self {
            m: vec![0.0; params],
            v: vec![0.0; params],
            t: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps,
        }
    }

    /// One step of `params` along `grads` at learning rate `lr`.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32) {
        let k = self.advance(lr);
        adam_slice(params, grads, &mut self.m, &mut self.v, k);
    }

    /// The same step with each half of the parameters on a thread of its own where two are
    /// free (every parameter is stepped on its own, so the bits are the same).
    pub fn step_halves(&mut self, params: &mut [f32], grads: &[f32], lr: f32) {
        let k = self.advance(lr);
        let mid = params.len() / 2;
        let (p0, p1) = params.split_at_mut(mid);
        let (g0, g1) = grads.split_at(mid);
        let (m0, m1) = self.m.split_at_mut(mid);
        let (v0, v1) = self.v.split_at_mut(mid);
        rayon::join(
            || adam_slice(p0, g0, m0, v0, k),
            || adam_slice(p1, g1, m1, v1, k),
        );
    }

    /// Counts the step; its constants `(lr, beta1, beta2, bias factor, epsilon)`.
    fn advance(&mut self, lr: f32) -> (f32, f32, f32, f32, f32) {
        self.t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let correction2 = (1.0 - b2.powi(self.t)).sqrt();
        let factor = correction2 / (1.0 - b1.powi(self.t));
        (lr, b1, b2, factor, self.eps * correction2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fma_peak_counts_whole_rounds_of_twelve_chains() {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: checked just above.
            let done = unsafe { fma_chains_avx2(1000.0) };
            assert_eq!(done, 1152.0, "six rounds of 12 chains x 8 lanes x 2");
            let (rate, width) = fma_peak(1e7).expect("a CPU with FMA has a peak");
            assert!(rate.is_finite() && rate > 0.0, "{rate} GFLOP/s");
            assert!(!width.is_empty());
        }
    }

    /// The loss `sum(out * weights)` of `net` at `x`, in f64 for finite differences.
    fn loss(net: &Dense, x: &[f32], rows: usize, weights: &[f32]) -> f64 {
        net.eval(x, rows)
            .iter()
            .zip(weights)
            .map(|(&o, &w)| o as f64 * w as f64)
            .sum()
    }

    #[test]
    fn relu_and_its_mask_give_the_bits_of_the_plain_loops() {
        let mut rng = Rng::new(5);
        let special = [
            f32::NAN,
            -0.0,
            0.0,
            -1.5,
            2.5,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e-45,
        ];
        for len in [0, 3, 8, 13, 64, 67] {
            let mut x: Vec<f32> = (0..len).map(|_| rng.normal() as f32).collect();
            let mut d: Vec<f32> = (0..len).map(|_| rng.normal() as f32).collect();
            for (k, v) in special.iter().enumerate().take(len) {
                x[(k * 5) % len] = *v;
                d[(k * 3) % len] = -*v;
            }
            let plain = |d: &[f32], x: &[f32]| -> Vec<u32> {
                d.iter()
                    .zip(x)
                    .map(|(&d, &x)| if x > 0.0 { d } else { 0.0 }.to_bits())
                    .collect()
            };
            let mut masked = d.clone();
            relu_mask(&mut masked, &x);
            let bits: Vec<u32> = masked.iter().map(|v| v.to_bits()).collect();
            assert_eq!(bits, plain(&d, &x), "mask, length {len}");
            let mut activated = x.clone();
            relu(&mut activated);
            let bits: Vec<u32> = activated.iter().map(|v| v.to_bits()).collect();
            assert_eq!(bits, plain(&x, &x), "relu, length {len}");
        }
    }

    #[test]
    fn backward_matches_finite_differences() {
        let mut rng = Rng::new(3);
        let net = Dense::new(&[5, 7, 6, 3], &mut rng);
        let rows = 4;
        let x: Vec<f32> = (0..rows * 5).map(|_| rng.normal() as f32).collect();
        let weights: Vec<f32> = (0..rows * 3).map(|_| rng.normal() as f32).collect();
        let mut tape = Tape::default();
        net.forward(&x, rows, &mut tape, 1);
        let mut grads = vec![0.0; net.params.len()];
        let mut gx = Vec::new();
        net.backward(&mut tape, &weights, Some(&mut grads), Some(&mut gx), 1);
        let h = 1e-2;
        for k in (0..net.params.len()).step_by(7) {
            let (mut up, mut down) = (net.clone(), net.clone());
            up.params[k] += h;
            down.params[k] -= h;
            let numeric = (loss(&up, &x, rows, &weights) - loss(&down, &x, rows, &weights))
                / (2.0 * h as f64);
            assert!(
                (numeric - grads[k] as f64).abs() < 2e-2 * (1.0 + numeric.abs()),
                "parameter {k}: analytic {} numeric {numeric}",
                grads[k]
            );
        }
        for k in 0..x.len() {
            let (mut up, mut down) = (x.clone(), x.clone());
            up[k] += h;
            down[k] -= h;
            let numeric = (loss(&net, &up, rows, &weights) - loss(&net, &down, rows, &weights))
                / (2.0 * h as f64);
            assert!(
                (numeric - gx[k] as f64).abs() < 2e-2 * (1.0 + numeric.abs()),
                "input {k}: analytic {} numeric {numeric}",
                gx[k]
            );
        }
    }

    #[test]
    fn products_are_the_same_on_one_and_two_threads_and_match_a_plain_loop() {
        let mut rng = Rng::new(5);
        let (m, n, k) = (67, 45, 129);
        let a: Vec<f32> = (0..m * k).map(|_| rng.normal() as f32).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
        let mut one = vec![0.0; m * n];
        let mut two = vec![0.0; m * n];
        matmul((m, n, k), &mut one, false, &a, false, &b, false, 1);
        matmul((m, n, k), &mut two, false, &a, false, &b, false, 2);
        assert_eq!(one, two);
        for i in 0..m {
            for j in 0..n {
                let plain: f64 = (0..k)
                    .map(|p| a[i * k + p] as f64 * b[p * n + j] as f64)
                    .sum();
                assert!((plain - one[i * n + j] as f64).abs() < 1e-3 * (1.0 + plain.abs()));
            }
        }
        // Transposed reads: (a^T)^T b^T^T = a b.
        let mut at = vec![0.0; m * k];
        for i in 0..m {
            for p in 0..k {
                at[p * m + i] = a[i * k + p];
            }
        }
        let mut bt = vec![0.0; k * n];
        for p in 0..k {
            for j in 0..n {
                bt[j * k + p] = b[p * n + j];
            }
        }
        let mut t = vec![0.0; m * n];
        matmul((m, n, k), &mut t, false, &at, true, &bt, true, 1);
        for (x, y) in t.iter().zip(&one) {
            assert!((x - y).abs() < 1e-3 * (1.0 + y.abs()));
        }
    }
}
