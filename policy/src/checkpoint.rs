//! Checkpoints as safetensors (readable from PyTorch: `safetensors.torch.load_file`), with the
//! settings that produced them in the file's metadata.
//!
//! An MLP `name` is stored as `name.layers.{i}.weight` (`[in, out]`, f32) and
//! `name.layers.{i}.bias` (`[out]`); plain vectors under their own names.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::{Device, Tensor, TensorData};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::nets::{Mlp, values};

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// File system.
    #[error("{path}: {error}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        error: std::io::Error,
    },
    /// Not a safetensors file, or a corrupt one.
    #[error("{path}: not a valid safetensors file: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A tensor or metadata entry the model needs is missing.
    #[error("{path}: missing `{name}`")]
    Missing {
        /// The file.
        path: PathBuf,
        /// The entry.
        name: String,
    },
    /// A tensor of the wrong shape or type (a checkpoint of another architecture).
    #[error("{path}: `{name}` has shape {got:?}, this model needs {expected:?}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// What the model needs.
        expected: Vec<usize>,
        /// What the file has.
        got: Vec<usize>,
    },
    /// NaN or infinity in a tensor.
    #[error("{path}: `{name}` holds non-finite values")]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
    },
}

fn bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Writes `mlps` and `vectors` with `meta` to `path` (through a temporary file, so a failed
/// write leaves an existing checkpoint as it was).
pub fn save(
    path: &Path,
    mlps: &[(&str, &Mlp)],
    vectors: &[(&str, &[f32])],
    meta: HashMap<String, String>,
) -> Result<(), CheckpointError> {
    let layers: Vec<(String, &Linear)> = mlps
        .iter()
        .flat_map(|(name, mlp)| {
            mlp.layers
                .iter()
                .enumerate()
                .map(move |(i, l)| (format!("{name}.layers.{i}"), l))
        })
        .collect();
    save_layers(path, &layers, vectors, meta)
}

/// Writes the hand-written networks `nets` (`name.layers.{i}.weight` `[in, out]` and
/// `name.layers.{i}.bias`, the names and layout [`save`] writes for the same networks as burn
/// modules), `vectors` and `meta` to `path`, straight from their parameters: a learner that
/// checkpoints every few episodes builds no burn modules for it.
pub fn save_dense(
    path: &Path,
    nets: &[(&str, &crate::dense::Dense)],
    vectors: &[(&str, &[f32])],
    meta: HashMap<String, String>,
) -> Result<(), CheckpointError> {
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, net) in nets {
        for l in 0..net.depth() {
            let (w, b) = net.layer(l);
            owned.push((
                format!("{name}.layers.{l}.weight"),
                vec![net.sizes[l], net.sizes[l + 1]],
                bytes(w),
            ));
            owned.push((format!("{name}.layers.{l}.bias"), vec![b.len()], bytes(b)));
        }
    }
    write_owned(path, owned, vectors, meta)
}

/// Writes single layers (`name.weight`, `name.bias`), `vectors` and `meta` to `path`.
pub fn save_layers(
    path: &Path,
    layers: &[(String, &Linear)],
    vectors: &[(&str, &[f32])],
    meta: HashMap<String, String>,
) -> Result<(), CheckpointError> {
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, l) in layers {
        owned.push((
            format!("{name}.weight"),
            l.weight.val().dims().to_vec(),
            bytes(&values(&l.weight.val())),
        ));
        if let Some(b) = &l.bias {
            owned.push((
                format!("{name}.bias"),
                b.val().dims().to_vec(),
                bytes(&values(&b.val())),
            ));
        }
    }
    write_owned(path, owned, vectors, meta)
}

/// Serialises the tensors `owned` (name, shape, little-endian f32 bytes), then `vectors`, with
/// `meta` to `path` through a temporary file.
fn write_owned(
    path: &Path,
    mut owned: Vec<(String, Vec<usize>, Vec<u8>)>,
    vectors: &[(&str, &[f32])],
    meta: HashMap<String, String>,
) -> Result<(), CheckpointError> {
    for (name, v) in vectors {
        owned.push((name.to_string(), vec![v.len()], bytes(v)));
    }
    let views: Vec<(String, TensorView)> = owned
        .iter()
        .map(|(n, s, b)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).expect("consistent view"),
            )
        })
        .collect();
    let data =
        safetensors::tensor::serialize(views, Some(meta)).map_err(|e| CheckpointError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    let partial = path.with_extension("safetensors.partial");
    std::fs::write(&partial, data).map_err(|error| CheckpointError::Io {
        path: partial.clone(),
        error,
    })?;
    std::fs::rename(&partial, path).map_err(|error| CheckpointError::Io {
        path: path.to_path_buf(),
        error,
    })
}

/// A checkpoint read into memory.
pub struct Checkpoint {
    path: PathBuf,
    bytes: Vec<u8>,
}

impl Checkpoint {
    /// Reads `path` and checks that it parses.
    pub fn open(path: &Path) -> Result<Self, CheckpointError> {
        let bytes = std::fs::read(path).map_err(|error| CheckpointError::Io {
            path: path.to_path_buf(),
            error,
        })?;
        SafeTensors::deserialize(&bytes).map_err(|e| CheckpointError::Format {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(Self {
            path: path.to_path_buf(),
            bytes,
        })
    }

    fn tensors(&self) -> SafeTensors<'_> {
        SafeTensors::deserialize(&self.bytes).expect("checked in open")
    }

    /// A metadata entry.
    pub fn meta(&self, key: &str) -> Result<String, CheckpointError> {
        let (_, m) =
            SafeTensors::read_metadata(&self.bytes).map_err(|e| CheckpointError::Format {
                path: self.path.clone(),
                message: e.to_string(),
            })?;
        m.metadata()
            .as_ref()
            .and_then(|m| m.get(key).cloned())
            .ok_or_else(|| CheckpointError::Missing {
                path: self.path.clone(),
                name: format!("metadata {key}"),
            })
    }

    /// Refuses a file whose metadata `kind` is not `kind`, naming `what` it should hold.
    pub fn expect_kind(&self, kind: &str, what: &str) -> Result<(), CheckpointError> {
        let found = self.meta("kind")?;
        if found == kind {
            return Ok(());
        }
        Err(CheckpointError::Missing {
            path: self.path.clone(),
            name: format!("{what} (kind = {kind}; the file holds `{found}`)"),
        })
    }

    /// The observation normaliser saved as `obs_mean` and `obs_std` of `obs_dim` values.
    pub fn obs_norm(&self, obs_dim: usize) -> Result<crate::nets::RunningNorm, CheckpointError> {
        let mean = self.vector("obs_mean", &[obs_dim])?;
        let std = self.vector("obs_std", &[obs_dim])?;
        Ok(crate::nets::RunningNorm::from_stats(&mean, &std))
    }

    /// A numeric metadata entry.
    pub fn meta_number(&self, key: &str) -> Result<f64, CheckpointError> {
        self.meta(key)?
            .parse()
            .map_err(|_| CheckpointError::Missing {
                path: self.path.clone(),
                name: format!("a numeric {key}"),
            })
    }

    /// A numeric metadata entry that files written before it existed lack: None if absent.
    /// Present but not a number is refused as [`Checkpoint::meta_number`] refuses it.
    pub fn meta_number_if_present(&self, key: &str) -> Result<Option<f64>, CheckpointError> {
        match self.meta(key) {
            Err(CheckpointError::Missing { .. }) => Ok(None),
            _ => self.meta_number(key).map(Some),
        }
    }

    /// A tensor's values, checked to have `shape` and to be finite.
    pub fn vector(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, CheckpointError> {
        let st = self.tensors();
        let t = st.tensor(name).map_err(|_| CheckpointError::Missing {
            path: self.path.clone(),
            name: name.to_string(),
        })?;
        if t.shape() != shape || t.dtype() != Dtype::F32 {
            return Err(CheckpointError::Shape {
                path: self.path.clone(),
                name: name.to_string(),
                expected: shape.to_vec(),
                got: t.shape().to_vec(),
            });
        }
        let v: Vec<f32> = t
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if !v.iter().all(|x| x.is_finite()) {
            return Err(CheckpointError::NonFinite {
                path: self.path.clone(),
                name: name.to_string(),
            });
        }
        Ok(v)
    }

    /// The layer `name` of `inp` inputs and `out` outputs.
    pub fn linear(
        &self,
        name: &str,
        inp: usize,
        out: usize,
        device: &Device,
    ) -> Result<Linear, CheckpointError> {
        let weight = self.vector(&format!("{name}.weight"), &[inp, out])?;
        let bias = self.vector(&format!("{name}.bias"), &[out])?;
        Ok(Linear {
            weight: Param::from_tensor(Tensor::<2>::from_data(
                TensorData::new(weight, [inp, out]),
                device,
            )),
            bias: Some(Param::from_tensor(Tensor::<1>::from_data(
                TensorData::new(bias, [out]),
                device,
            ))),
        })
    }

    /// The MLP `name` with layer widths `sizes`.
    pub fn mlp(
        &self,
        name: &str,
        sizes: &[usize],
        device: &Device,
    ) -> Result<Mlp, CheckpointError> {
        let mut layers = Vec::new();
        for (i, w) in sizes.windows(2).enumerate() {
            let weight = self.vector(&format!("{name}.layers.{i}.weight"), &[w[0], w[1]])?;
            let bias = self.vector(&format!("{name}.layers.{i}.bias"), &[w[1]])?;
            layers.push(Linear {
                weight: Param::from_tensor(Tensor::<2>::from_data(
                    TensorData::new(weight, [w[0], w[1]]),
                    device,
                )),
                bias: Some(Param::from_tensor(Tensor::<1>::from_data(
                    TensorData::new(bias, [w[1]]),
                    device,
                ))),
            });
        }
        let extra = format!("{name}.layers.{}.weight", sizes.len() - 1);
        if self.tensors().tensor(&extra).is_ok() {
            return Err(CheckpointError::Shape {
                path: self.path.clone(),
                name: extra,
                expected: vec![],
                got: vec![1],
            });
        }
        Ok(Mlp { layers })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The direct writer stores what the burn-module writer stores for the same networks:
    /// every tensor's name, shape and bytes, and the metadata.
    #[test]
    fn dense_networks_save_as_their_burn_modules_do() {
        let mut rng = crate::Rng::new(3);
        let a = crate::dense::Dense::new(&[5, 8, 8, 2], &mut rng);
        let b = crate::dense::Dense::new(&[7, 4, 1], &mut rng);
        let dir = std::env::temp_dir().join(format!("advice-ckpt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (direct, burn) = (dir.join("direct.safetensors"), dir.join("burn.safetensors"));
        let meta = HashMap::from([("kind".to_string(), "td3".to_string())]);
        let v = [0.5f32, -1.25];
        save_dense(
            &direct,
            &[("actor", &a), ("critic1", &b)],
            &[("v", &v)],
            meta.clone(),
        )
        .unwrap();
        let d = Device::flex().autodiff();
        let (ma, mb) = (Mlp::from_dense(&a, &d), Mlp::from_dense(&b, &d));
        save(
            &burn,
            &[("actor", &ma), ("critic1", &mb)],
            &[("v", &v)],
            meta,
        )
        .unwrap();
        let (x, y) = (
            Checkpoint::open(&direct).unwrap(),
            Checkpoint::open(&burn).unwrap(),
        );
        let (tx, ty) = (
            SafeTensors::deserialize(&x.bytes).unwrap(),
            SafeTensors::deserialize(&y.bytes).unwrap(),
        );
        let mut names = tx.names();
        names.sort();
        let mut other = ty.names();
        other.sort();
        assert_eq!(names, other);
        assert_eq!(names.len(), 3 * 2 + 2 * 2 + 1);
        for n in names {
            let (p, q) = (tx.tensor(n).unwrap(), ty.tensor(n).unwrap());
            assert_eq!(p.shape(), q.shape(), "{n}");
            assert_eq!(p.data(), q.data(), "{n}");
        }
        assert_eq!(x.meta("kind").unwrap(), "td3");
        let back = x.mlp("actor", &[5, 8, 8, 2], &d).unwrap().to_dense();
        assert_eq!(back.params, a.params);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
