//! The real-time actor: an MLP forward pass in plain f32 over contiguous weights, and the
//! versioned, checksummed weight blob the learner sends it.
//!
//! Blob layout (little endian):
//! ```text
//! magic  b"ADVW" | format u32 = 1 | policy version u64 | activation u32 (0 relu, 1 tanh)
//! | layer count L u32 | L+1 sizes u32 (input first) | obs mean f32 x in | obs std f32 x in
//! | per layer: W f32 x (out*in, row-major: one row per output) then b f32 x out
//! | checksum u64 (FNV-1a 64 of every byte before it)
//! ```
//! The output layer is always `tanh` (actions in [-1, 1]). Observations are normalised as
//! `clamp((obs - mean) / std, -5, 5)` before the first layer.

use crate::Policy;

const MAGIC: &[u8; 4] = b"ADVW";
const FORMAT: u32 = 1;
/// Most layers a blob may have.
pub const MAX_LAYERS: usize = 8;
/// Widest layer a blob may have.
pub const MAX_WIDTH: usize = 4096;
/// Normalised observations are clipped to +-this.
pub const OBS_CLIP: f32 = 5.0;

/// Why a weight blob was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BlobError {
    /// Shorter than its header or than its sizes say.
    #[error("weight blob truncated: {len} bytes, {needed} needed")]
    Truncated {
        /// Bytes given.
        len: usize,
        /// Bytes the header implies.
        needed: usize,
    },
    /// Longer than its sizes say.
    #[error("weight blob has {extra} bytes after its checksum")]
    TrailingBytes {
        /// Extra bytes.
        extra: usize,
    },
    /// Not a weight blob.
    #[error("not a weight blob (magic {0:?})")]
    BadMagic([u8; 4]),
    /// A format this build cannot read.
    #[error("weight blob format {0} is not supported (this build reads format {FORMAT})")]
    Format(u32),
    /// Unknown activation code.
    #[error("unknown activation code {0}")]
    Activation(u32),
    /// Layer count or a width out of bounds.
    #[error("bad architecture: {0}")]
    Shape(String),
    /// The shape does not fit the task.
    #[error("actor is {got_in} -> {got_out}, the task needs {want_in} -> {want_out}")]
    WrongDims {
        /// Blob input width.
        got_in: usize,
        /// Blob output width.
        got_out: usize,
        /// Task observation size.
        want_in: usize,
        /// Task action size.
        want_out: usize,
    },
    /// NaN or infinity in the weights, or a non-positive std.
    #[error("non-finite or invalid value in {0}")]
    NonFinite(&'static str),
    /// The checksum does not match the contents.
    #[error("checksum mismatch (stored {stored:#018x}, computed {computed:#018x})")]
    Checksum {
        /// In the blob.
        stored: u64,
        /// Of the blob's bytes.
        computed: u64,
    },
}

/// Hidden-layer activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// max(0, x).
    Relu,
    /// tanh(x).
    Tanh,
}

/// FNV-1a, 64 bit.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// Weights (`in * out` values) and bias (`out`) of one layer drawn like PyTorch's
/// `nn.Linear`: uniform in +-1/sqrt(in), weights first.
pub fn pytorch_init(rng: &mut crate::Rng, inp: usize, out: usize) -> (Vec<f32>, Vec<f32>) {
    let bound = 1.0 / (inp as f64).sqrt();
    let mut draw = |n: usize| {
        (0..n)
            .map(|_| rng.range(-bound, bound) as f32)
            .collect::<Vec<_>>()
    };
    (draw(inp * out), draw(out))
}

/// Actor weights in plain form, as the learner exports them.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorWeights {
    /// Policy version (increases with every publication).
    pub version: u64,
    /// Hidden activation.
    pub activation: Activation,
    /// Layer widths, input first.
    pub sizes: Vec<usize>,
    /// Observation mean.
    pub obs_mean: Vec<f32>,
    /// Observation std (> 0).
    pub obs_std: Vec<f32>,
    /// Per layer: weights (out x in, row-major) and bias.
    pub layers: Vec<(Vec<f32>, Vec<f32>)>,
}

impl ActorWeights {
    /// Random weights (uniform +-1/sqrt(in), as PyTorch's default init) for `sizes`.
    pub fn random(sizes: &[usize], version: u64, seed: u64) -> Self {
        let mut rng = crate::Rng::new(seed);
        let layers = sizes
            .windows(2)
            .map(|w| pytorch_init(&mut rng, w[0], w[1]))
            .collect();
        Self {
            version,
            activation: Activation::Relu,
            sizes: sizes.to_vec(),
            obs_mean: vec![0.0; sizes[0]],
            obs_std: vec![1.0; sizes[0]],
            layers,
        }
    }

    /// The blob of these weights.
    pub fn to_blob(&self) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&FORMAT.to_le_bytes());
        b.extend_from_slice(&self.version.to_le_bytes());
        b.extend_from_slice(&(self.activation as u32).to_le_bytes());
        b.extend_from_slice(&((self.sizes.len() - 1) as u32).to_le_bytes());
        for &s in &self.sizes {
            b.extend_from_slice(&(s as u32).to_le_bytes());
        }
        let floats = self.obs_mean.iter().chain(&self.obs_std).chain(
            self.layers
                .iter()
                .flat_map(|(w, bias)| w.iter().chain(bias)),
        );
        for f in floats {
            b.extend_from_slice(&f.to_le_bytes());
        }
        let sum = fnv1a(&b);
        b.extend_from_slice(&sum.to_le_bytes());
        b
    }
}

struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> Result<[u8; N], BlobError> {
        let end = self.at + N;
        let slice = self.bytes.get(self.at..end).ok_or(BlobError::Truncated {
            len: self.bytes.len(),
            needed: end,
        })?;
        self.at = end;
        Ok(slice.try_into().expect("N bytes"))
    }
    fn u32(&mut self) -> Result<u32, BlobError> {
        Ok(u32::from_le_bytes(self.take()?))
    }
}

/// The real-time actor. Built (and validated) off the control path; [`Actor::forward`] does
/// not allocate.
#[derive(Debug, Clone)]
pub struct Actor {
    version: u64,
    activation: Activation,
    sizes: Vec<usize>,
    /// mean, std, then per layer W (input-major: column i of W is contiguous) and b.
    params: Vec<f32>,
    /// Offsets of each layer's W in `params`.
    offsets: Vec<usize>,
    scratch: [Vec<f32>; 2],
}

impl Actor {
    /// Parses and validates a blob: magic, format, shapes, length, finite values, checksum.
    pub fn from_blob(bytes: &[u8]) -> Result<Self, BlobError> {
        let mut r = Reader { bytes, at: 0 };
        let magic: [u8; 4] = r.take()?;
        if &magic != MAGIC {
            return Err(BlobError::BadMagic(magic));
        }
        let format = r.u32()?;
        if format != FORMAT {
            return Err(BlobError::Format(format));
        }
        let version = u64::from_le_bytes(r.take()?);
        let activation = match r.u32()? {
            0 => Activation::Relu,
            1 => Activation::Tanh,
            other => return Err(BlobError::Activation(other)),
        };
        let layers = r.u32()? as usize;
        if layers == 0 || layers > MAX_LAYERS {
            return Err(BlobError::Shape(format!(
                "{layers} layers (1..={MAX_LAYERS} allowed)"
            )));
        }
        let mut sizes = Vec::with_capacity(layers + 1);
        for _ in 0..=layers {
            let s = r.u32()? as usize;
            if s == 0 || s > MAX_WIDTH {
                return Err(BlobError::Shape(format!(
                    "layer width {s} (1..={MAX_WIDTH} allowed)"
                )));
            }
            sizes.push(s);
        }
        let count = 2 * sizes[0] + sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum::<usize>();
        let body_end = r.at + 4 * count;
        let needed = body_end + 8;
        if bytes.len() < needed {
            return Err(BlobError::Truncated {
                len: bytes.len(),
                needed,
            });
        }
        if bytes.len() > needed {
            return Err(BlobError::TrailingBytes {
                extra: bytes.len() - needed,
            });
        }
        let stored = u64::from_le_bytes(bytes[body_end..needed].try_into().expect("8 bytes"));
        let computed = fnv1a(&bytes[..body_end]);
        if stored != computed {
            return Err(BlobError::Checksum { stored, computed });
        }
        let params: Vec<f32> = bytes[r.at..body_end]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        let n = sizes[0];
        if !params[..n].iter().all(|x| x.is_finite()) {
            return Err(BlobError::NonFinite("observation mean"));
        }
        if !params[n..2 * n].iter().all(|x| x.is_finite() && *x > 0.0) {
            return Err(BlobError::NonFinite("observation std"));
        }
        if !params[2 * n..].iter().all(|x| x.is_finite()) {
            return Err(BlobError::NonFinite("layer weights"));
        }
        let mut params = params;
        let mut offsets = Vec::with_capacity(layers);
        let mut at = 2 * n;
        for w in sizes.windows(2) {
            offsets.push(at);
            let (inp, out) = (w[0], w[1]);
            // Row-major (out x in) in the blob; input-major in memory for the forward pass.
            let rows = params[at..at + inp * out].to_vec();
            for o in 0..out {
                for i in 0..inp {
                    params[at + i * out + o] = rows[o * inp + i];
                }
            }
            at += inp * out + out;
        }
        let widest = *sizes.iter().max().expect("sizes");
        Ok(Self {
            version,
            activation,
            sizes,
            params,
            offsets,
            scratch: [vec![0.0; widest], vec![0.0; widest]],
        })
    }

    /// The weights back in blob layout: `Actor::from_blob(&a.weights().to_blob())` acts as
    /// `a` does. Allocates: not for the control path's ticks.
    pub fn weights(&self) -> ActorWeights {
        let n = self.sizes[0];
        let layers = self
            .sizes
            .windows(2)
            .zip(&self.offsets)
            .map(|(w, &at)| {
                let (inp, out) = (w[0], w[1]);
                let mut rows = vec![0.0; inp * out];
                for o in 0..out {
                    for i in 0..inp {
                        rows[o * inp + i] = self.params[at + i * out + o];
                    }
                }
                let bias = self.params[at + inp * out..at + inp * out + out].to_vec();
                (rows, bias)
            })
            .collect();
        ActorWeights {
            version: self.version,
            activation: self.activation,
            sizes: self.sizes.clone(),
            obs_mean: self.params[..n].to_vec(),
            obs_std: self.params[n..2 * n].to_vec(),
            layers,
        }
    }

    /// Refuses an actor whose input or output width does not fit the task.
    pub fn check_dims(&self, obs_dim: usize, act_dim: usize) -> Result<(), BlobError> {
        let (i, o) = (self.sizes[0], *self.sizes.last().expect("sizes"));
        if i != obs_dim || o != act_dim {
            return Err(BlobError::WrongDims {
                got_in: i,
                got_out: o,
                want_in: obs_dim,
                want_out: act_dim,
            });
        }
        Ok(())
    }

    /// Policy version of these weights.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Layer widths, input first.
    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }

    /// Action in [-1, 1] for `obs`. No allocation.
    pub fn forward(&mut self, obs: &[f64], action: &mut [f64]) {
        let n = self.sizes[0];
        let (mean, std) = (&self.params[..n], &self.params[n..2 * n]);
        let [a, b] = &mut self.scratch;
        for i in 0..n {
            a[i] = ((obs[i] as f32 - mean[i]) / std[i]).clamp(-OBS_CLIP, OBS_CLIP);
        }
        let last = self.offsets.len() - 1;
        for (l, &off) in self.offsets.iter().enumerate() {
            let (inp, out) = (self.sizes[l], self.sizes[l + 1]);
            // Weights are stored input-major (transposed at load), so each input adds one
            // contiguous column: y += x_i * W[:, i]. Inputs that ReLU made zero are skipped.
            let w = &self.params[off..off + inp * out];
            let y = &mut b[..out];
            y.copy_from_slice(&self.params[off + inp * out..off + inp * out + out]);
            for (i, &xi) in a[..inp].iter().enumerate() {
                if xi != 0.0 {
                    let column = &w[i * out..(i + 1) * out];
                    for (yo, wo) in y.iter_mut().zip(column) {
                        *yo += xi * wo;
                    }
                }
            }
            let activation = if l == last {
                Activation::Tanh
            } else {
                self.activation
            };
            match activation {
                Activation::Relu => y.iter_mut().for_each(|v| *v = v.max(0.0)),
                Activation::Tanh => y.iter_mut().for_each(|v| *v = v.tanh()),
            }
            std::mem::swap(a, b);
        }
        for (o, v) in action.iter_mut().zip(a.iter()) {
            *o = *v as f64;
        }
    }
}

impl Policy for Actor {
    fn act(&mut self, obs: &[f64], action: &mut [f64]) {
        self.forward(obs, action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plain f64 forward pass to compare against.
    fn reference(w: &ActorWeights, obs: &[f64]) -> Vec<f64> {
        let mut x: Vec<f64> = obs
            .iter()
            .zip(w.obs_mean.iter().zip(&w.obs_std))
            .map(|(o, (m, s))| ((o - *m as f64) / *s as f64).clamp(-5.0, 5.0))
            .collect();
        for (l, (wt, b)) in w.layers.iter().enumerate() {
            let (inp, out) = (w.sizes[l], w.sizes[l + 1]);
            x = (0..out)
                .map(|o| {
                    let s: f64 =
                        (0..inp).map(|i| wt[o * inp + i] as f64 * x[i]).sum::<f64>() + b[o] as f64;
                    if l + 1 == w.layers.len() {
                        s.tanh()
                    } else {
                        s.max(0.0)
                    }
                })
                .collect();
        }
        x
    }

    #[test]
    fn forward_matches_an_f64_reference() {
        let mut w = ActorWeights::random(&[30, 256, 256, 4], 7, 1);
        w.obs_mean = (0..30).map(|i| i as f32 * 0.1).collect();
        w.obs_std = (0..30).map(|i| 0.5 + i as f32 * 0.05).collect();
        let mut actor = Actor::from_blob(&w.to_blob()).unwrap();
        assert_eq!(actor.version(), 7);
        let mut rng = crate::Rng::new(2);
        for _ in 0..50 {
            let obs: Vec<f64> = (0..30).map(|_| rng.range(-3.0, 6.0)).collect();
            let mut a = [0.0; 4];
            actor.forward(&obs, &mut a);
            for (x, y) in a.iter().zip(reference(&w, &obs)) {
                assert!((x - y).abs() < 1e-4, "{x} vs {y}");
            }
        }
    }

    #[test]
    fn an_actor_gives_back_the_blob_it_was_built_from() {
        let mut w = ActorWeights::random(&[5, 7, 3], 9, 4);
        w.activation = Activation::Tanh;
        w.obs_mean = vec![0.1, -0.2, 0.3, 0.0, 2.0];
        w.obs_std = vec![1.0, 0.5, 2.0, 3.0, 0.25];
        let blob = w.to_blob();
        let actor = Actor::from_blob(&blob).unwrap();
        assert_eq!(actor.weights().to_blob(), blob);
    }

    #[test]
    fn bad_blobs_are_refused_with_the_reason() {
        let w = ActorWeights::random(&[6, 16, 3], 1, 3);
        let good = w.to_blob();
        assert!(Actor::from_blob(&good).is_ok());
        assert!(matches!(
            Actor::from_blob(&good[..good.len() - 1]),
            Err(BlobError::Truncated { .. })
        ));
        assert!(matches!(
            Actor::from_blob(&good[..10]),
            Err(BlobError::Truncated { .. })
        ));
        let mut longer = good.clone();
        longer.push(0);
        assert!(matches!(
            Actor::from_blob(&longer),
            Err(BlobError::TrailingBytes { extra: 1 })
        ));
        let mut flipped = good.clone();
        flipped[60] ^= 1;
        assert!(matches!(
            Actor::from_blob(&flipped),
            Err(BlobError::Checksum { .. })
        ));
        let mut nan = w.clone();
        nan.layers[1].0[5] = f32::NAN;
        assert_eq!(
            Actor::from_blob(&nan.to_blob()).unwrap_err(),
            BlobError::NonFinite("layer weights")
        );
        let mut zero_std = w.clone();
        zero_std.obs_std[2] = 0.0;
        assert_eq!(
            Actor::from_blob(&zero_std.to_blob()).unwrap_err(),
            BlobError::NonFinite("observation std")
        );
        let mut magic = good.clone();
        magic[0] = b'X';
        assert!(matches!(
            Actor::from_blob(&magic),
            Err(BlobError::BadMagic(_))
        ));
        let actor = Actor::from_blob(&good).unwrap();
        assert!(actor.check_dims(6, 3).is_ok());
        assert!(matches!(
            actor.check_dims(7, 3),
            Err(BlobError::WrongDims { .. })
        ));
    }
}
