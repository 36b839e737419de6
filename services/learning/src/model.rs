//! The model as federated learning sees it: one flat `f32` vector plus a manifest of tensor
//! names and shapes. Flat so aggregation is a few streaming passes; the manifest so an upload
//! with the wrong architecture is caught before it is averaged.
//! Not the experiment's results model (invs-experiment's `report::model`).

use std::ops::Range;
use std::sync::Arc;

/// Name and shape of one tensor.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TensorSpec {
    pub name: String,
    pub shape: Vec<usize>,
}

impl TensorSpec {
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

/// Why a manifest or a model could not be built from the given tensors.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ModelError {
    #[error("tensor name {0:?} appears twice")]
    DuplicateName(String),
    #[error("tensor {0:?} has an empty name")]
    EmptyName(usize),
    #[error(
        "tensor {name:?} has shape {shape:?}, which holds {expected} values, but {got} were given"
    )]
    DataLength {
        name: String,
        shape: Vec<usize>,
        expected: usize,
        got: usize,
    },
    #[error("{got} tensors were given for a manifest of {expected}")]
    TensorCount { expected: usize, got: usize },
    #[error("flat parameter vector has {got} values, the manifest expects {expected}")]
    FlatLength { expected: usize, got: usize },
}

/// Ordered tensor names and shapes, with their offsets in the flat vector and a stable hash.
#[derive(Debug, Clone)]
pub struct Manifest {
    tensors: Vec<TensorSpec>,
    offsets: Vec<usize>,
    total_len: usize,
    hash: u64,
}

impl PartialEq for Manifest {
    fn eq(&self, other: &Self) -> bool {
        self.hash == other.hash && self.tensors == other.tensors
    }
}
impl Eq for Manifest {}

impl Manifest {
    /// Builds a manifest from tensors in model order. Names must be unique and non-empty.
    pub fn new(tensors: Vec<TensorSpec>) -> Result<Self, ModelError> {
        let mut seen = std::collections::HashSet::with_capacity(tensors.len());
        let mut offsets = Vec::with_capacity(tensors.len() + 1);
        let mut off = 0usize;
        let mut h = Fnv64::new();
        h.write_u64(tensors.len() as u64);
        for (i, t) in tensors.iter().enumerate() {
            if t.name.is_empty() {
                return Err(ModelError::EmptyName(i));
            }
            if !seen.insert(t.name.as_str()) {
                return Err(ModelError::DuplicateName(t.name.clone()));
            }
            offsets.push(off);
            off += t.numel();
            h.write_u64(t.name.len() as u64);
            h.write(t.name.as_bytes());
            h.write_u64(t.shape.len() as u64);
            for &d in &t.shape {
                h.write_u64(d as u64);
            }
        }
        offsets.push(off);
        Ok(Self {
            tensors,
            offsets,
            total_len: off,
            hash: h.finish(),
        })
    }

    /// From `(name, shape)` pairs, e.g. `params.iter().map(|p| (p.name.as_str(), p.shape.as_slice()))`.
    pub fn from_named<'a>(
        it: impl IntoIterator<Item = (&'a str, &'a [usize])>,
    ) -> Result<Self, ModelError> {
        Self::new(
            it.into_iter()
                .map(|(n, s)| TensorSpec {
                    name: n.to_string(),
                    shape: s.to_vec(),
                })
                .collect(),
        )
    }

    pub fn tensors(&self) -> &[TensorSpec] {
        &self.tensors
    }

    /// Number of `f32` values in the flat vector.
    pub fn total_len(&self) -> usize {
        self.total_len
    }

    /// Stable 64-bit hash of names and shapes (FNV-1a), carried in every wire header.
    pub fn hash(&self) -> u64 {
        self.hash
    }

    /// Range of tensor `i` in the flat vector.
    pub fn range(&self, i: usize) -> Range<usize> {
        self.offsets[i]..self.offsets[i + 1]
    }

    /// Index of the tensor called `name`.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.tensors.iter().position(|t| t.name == name)
    }

    /// Copies per-tensor data (in manifest order) into `out` (resized to `total_len`).
    pub fn flatten_into<'a>(
        &self,
        data: impl IntoIterator<Item = &'a [f32]>,
        out: &mut Vec<f32>,
    ) -> Result<(), ModelError> {
        out.clear();
        out.reserve(self.total_len);
        let mut n = 0;
        for d in data {
            let Some(spec) = self.tensors.get(n) else {
                return Err(ModelError::TensorCount {
                    expected: self.tensors.len(),
                    got: n + 1,
                });
            };
            if d.len() != spec.numel() {
                return Err(ModelError::DataLength {
                    name: spec.name.clone(),
                    shape: spec.shape.clone(),
                    expected: spec.numel(),
                    got: d.len(),
                });
            }
            out.extend_from_slice(d);
            n += 1;
        }
        if n != self.tensors.len() {
            return Err(ModelError::TensorCount {
                expected: self.tensors.len(),
                got: n,
            });
        }
        Ok(())
    }

    /// Copies the flat vector back into per-tensor buffers (in manifest order).
    pub fn unflatten_into<'a>(
        &self,
        flat: &[f32],
        data: impl IntoIterator<Item = &'a mut [f32]>,
    ) -> Result<(), ModelError> {
        if flat.len() != self.total_len {
            return Err(ModelError::FlatLength {
                expected: self.total_len,
                got: flat.len(),
            });
        }
        let mut n = 0;
        for d in data {
            let Some(spec) = self.tensors.get(n) else {
                return Err(ModelError::TensorCount {
                    expected: self.tensors.len(),
                    got: n + 1,
                });
            };
            if d.len() != spec.numel() {
                return Err(ModelError::DataLength {
                    name: spec.name.clone(),
                    shape: spec.shape.clone(),
                    expected: spec.numel(),
                    got: d.len(),
                });
            }
            d.copy_from_slice(&flat[self.range(n)]);
            n += 1;
        }
        if n != self.tensors.len() {
            return Err(ModelError::TensorCount {
                expected: self.tensors.len(),
                got: n,
            });
        }
        Ok(())
    }
}

/// One client's locally trained model w_k, as uploaded after a round's local epochs.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelUpdate {
    /// The uploading vehicle (0-based index among the intelligent vehicles).
    pub client_id: u32,
    /// The FL round this update was trained in (from the global model it started from).
    pub round: u32,
    /// Local training samples n_k (FedAvg weight).
    pub num_samples: u64,
    /// Names and shapes of `params` (shared, so cloning an update does not copy it).
    pub manifest: Arc<Manifest>,
    /// All parameters, flat, in manifest order.
    pub params: Vec<f32>,
}

impl ModelUpdate {
    /// From per-tensor data in manifest order, e.g. `params.iter().map(|p| p.data.as_slice())`.
    pub fn from_tensors<'a>(
        client_id: u32,
        round: u32,
        num_samples: u64,
        manifest: Arc<Manifest>,
        data: impl IntoIterator<Item = &'a [f32]>,
    ) -> Result<Self, ModelError> {
        let mut params = Vec::new();
        manifest.flatten_into(data, &mut params)?;
        Ok(Self {
            client_id,
            round,
            num_samples,
            manifest,
            params,
        })
    }

    /// From an already flat vector.
    pub fn from_flat(
        client_id: u32,
        round: u32,
        num_samples: u64,
        manifest: Arc<Manifest>,
        params: Vec<f32>,
    ) -> Result<Self, ModelError> {
        if params.len() != manifest.total_len() {
            return Err(ModelError::FlatLength {
                expected: manifest.total_len(),
                got: params.len(),
            });
        }
        Ok(Self {
            client_id,
            round,
            num_samples,
            manifest,
            params,
        })
    }

    /// The slice of tensor `name`, if the manifest has it.
    pub fn tensor(&self, name: &str) -> Option<&[f32]> {
        let i = self.manifest.index_of(name)?;
        Some(&self.params[self.manifest.range(i)])
    }
}

/// The global model g after `round` completed rounds (0 = the pretrained model).
#[derive(Debug, Clone, PartialEq)]
pub struct GlobalModel {
    pub round: u32,
    pub manifest: Arc<Manifest>,
    pub params: Vec<f32>,
}

impl GlobalModel {
    pub fn new(manifest: Arc<Manifest>, params: Vec<f32>) -> Result<Self, ModelError> {
        if params.len() != manifest.total_len() {
            return Err(ModelError::FlatLength {
                expected: manifest.total_len(),
                got: params.len(),
            });
        }
        Ok(Self {
            round: 0,
            manifest,
            params,
        })
    }
}

/// FNV-1a 64: tiny, dependency-free and stable across platforms and releases.
pub(crate) struct Fnv64(u64);

impl Fnv64 {
    pub(crate) fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    pub(crate) fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    pub(crate) fn write_u64(&mut self, v: u64) {
        self.write(&v.to_le_bytes());
    }
    pub(crate) fn finish(&self) -> u64 {
        self.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(name: &str, shape: &[usize]) -> TensorSpec {
        TensorSpec {
            name: name.into(),
            shape: shape.to_vec(),
        }
    }

    #[test]
    fn manifest_offsets_hash_and_round_trip() {
        let m = Manifest::new(vec![
            spec("a.w", &[2, 3]),
            spec("a.b", &[3]),
            spec("s", &[]),
        ])
        .unwrap();
        assert_eq!(m.total_len(), 10);
        assert_eq!(m.range(1), 6..9);
        assert_eq!(m.range(2), 9..10);
        // The hash depends on shapes, not only on the number of values.
        let m2 = Manifest::new(vec![
            spec("a.w", &[3, 2]),
            spec("a.b", &[3]),
            spec("s", &[]),
        ])
        .unwrap();
        assert_ne!(m.hash(), m2.hash());
        assert_ne!(m, m2);
        let a: Vec<f32> = (0..6).map(|v| v as f32).collect();
        let b = [6.0, 7.0, 8.0];
        let s = [9.0];
        let mut flat = Vec::new();
        m.flatten_into([a.as_slice(), &b, &s], &mut flat).unwrap();
        assert_eq!(flat, (0..10).map(|v| v as f32).collect::<Vec<_>>());
        let (mut a2, mut b2, mut s2) = (vec![0.0; 6], [0.0; 3], [0.0; 1]);
        m.unflatten_into(&flat, [a2.as_mut_slice(), &mut b2, &mut s2])
            .unwrap();
        assert_eq!((a2, b2, s2), (a, b, s));
    }

    #[test]
    fn bad_tensors_are_named() {
        assert_eq!(
            Manifest::new(vec![spec("x", &[1]), spec("x", &[2])]),
            Err(ModelError::DuplicateName("x".into()))
        );
        let m = Manifest::new(vec![spec("w", &[2, 2]), spec("b", &[2])]).unwrap();
        let mut out = Vec::new();
        let e = m
            .flatten_into([&[0.0f32; 4][..], &[0.0; 3][..]], &mut out)
            .unwrap_err();
        assert!(e.to_string().contains("\"b\""), "{e}");
        let e = m.flatten_into([&[0.0f32; 4][..]], &mut out).unwrap_err();
        assert_eq!(
            e,
            ModelError::TensorCount {
                expected: 2,
                got: 1
            }
        );
        let u = ModelUpdate::from_flat(0, 0, 1, Arc::new(m), vec![0.0; 5]).unwrap_err();
        assert_eq!(
            u,
            ModelError::FlatLength {
                expected: 6,
                got: 5
            }
        );
    }
}
