//! Detector weights in safetensors: one F32 tensor per network parameter (the parameter's name
//! and shape, little-endian, row-major), plus metadata (`format`, `version`, `network_config` as
//! JSON). Training checkpoints add the AdamW moments as `optim.m.<name>` / `optim.v.<name>` and a
//! `train_state` JSON entry. See `docs/weights.md`.

use crate::optim::TrainableParam;
use safetensors::{Dtype, SafeTensors, tensor::TensorView};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

/// Value of the `format` metadata entry.
pub const FORMAT: &str = "invs-detector";
/// Value of the `version` metadata entry; bump on any incompatible layout change.
pub const VERSION: &str = "1";
/// Longest header a safetensors file may have (the `safetensors` crate's limit, 100 MB).
pub const MAX_HEADER_BYTES: u64 = 100_000_000;
/// Prefix of optimiser-state tensors in checkpoints (ignored when loading weights only).
pub const OPTIM_PREFIX: &str = "optim.";

#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("cannot access weights file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("weights file {path} is truncated: {detail}")]
    Truncated { path: PathBuf, detail: String },
    /// The file does not begin as a safetensors file does (random bytes, another format).
    #[error("weights file {path} is not a safetensors file: {detail}")]
    NotSafetensors { path: PathBuf, detail: String },
    #[error("weights file {path} is not a valid safetensors file: {detail}")]
    Corrupt { path: PathBuf, detail: String },
    #[error("weights file {path} lacks tensor `{name}`")]
    MissingTensor { path: PathBuf, name: String },
    #[error(
        "weights file {path}: tensor `{name}` has shape {found:?}, the network expects {expected:?}"
    )]
    ShapeMismatch {
        path: PathBuf,
        name: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("weights file {path}: tensor `{name}` has dtype {found}, expected F32")]
    Dtype {
        path: PathBuf,
        name: String,
        found: String,
    },
    #[error("weights file {path} holds tensor `{name}`, which this network does not have")]
    UnexpectedTensor { path: PathBuf, name: String },
    #[error("weights file {path}: metadata `{key}`: {detail}")]
    Metadata {
        path: PathBuf,
        key: String,
        detail: String,
    },
}

/// A parsed weights file: tensors (shape, values) by name and the metadata.
#[derive(Debug, Clone)]
pub struct WeightsFile {
    pub path: PathBuf,
    pub metadata: HashMap<String, String>,
    pub tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
}

impl WeightsFile {
    pub fn read(path: &Path) -> Result<Self, WeightsError> {
        let bytes = std::fs::read(path).map_err(|source| WeightsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path)
    }

    /// Parses safetensors bytes; `path` is only used in messages. The framing is checked
    /// first, so a file of another kind or one cut short is named as such, not as "corrupt".
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, WeightsError> {
        let n = header_len(bytes, path)?;
        check_data_len(bytes, n, path)?;
        let corrupt = |e: safetensors::SafeTensorError| WeightsError::Corrupt {
            path: path.to_path_buf(),
            detail: e.to_string(),
        };
        let (_, meta) = SafeTensors::read_metadata(bytes).map_err(corrupt)?;
        let st = SafeTensors::deserialize(bytes).map_err(corrupt)?;
        let mut tensors = HashMap::new();
        for (name, view) in st.iter() {
            if view.dtype() != Dtype::F32 {
                return Err(WeightsError::Dtype {
                    path: path.to_path_buf(),
                    name: name.to_string(),
                    found: format!("{:?}", view.dtype()),
                });
            }
            let values: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            tensors.insert(name.to_string(), (view.shape().to_vec(), values));
        }
        Ok(Self {
            path: path.to_path_buf(),
            metadata: meta.metadata().clone().unwrap_or_default(),
            tensors,
        })
    }

    /// Checks `format` and `version` and returns a metadata entry.
    pub fn meta(&self, key: &str) -> Result<&str, WeightsError> {
        self.metadata
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| WeightsError::Metadata {
                path: self.path.clone(),
                key: key.to_string(),
                detail: "missing".into(),
            })
    }

    /// Fails unless the file is this crate's format at this version.
    pub fn check_format(&self) -> Result<(), WeightsError> {
        let bad = |key: &str, detail: String| WeightsError::Metadata {
            path: self.path.clone(),
            key: key.into(),
            detail,
        };
        let f = self.meta("format")?;
        if f != FORMAT {
            return Err(bad("format", format!("is `{f}`, expected `{FORMAT}`")));
        }
        let v = self.meta("version")?;
        if v != VERSION {
            return Err(bad(
                "version",
                format!("is `{v}`, this build reads `{VERSION}`"),
            ));
        }
        Ok(())
    }

    /// Copies every parameter's tensor into `params`; fails naming the first missing tensor,
    /// wrong shape, or extra (non-optimiser) tensor.
    pub fn load_into<P: TrainableParam>(&self, params: &mut [P]) -> Result<(), WeightsError> {
        for prm in params.iter() {
            let (shape, _) = self.expect(prm.name(), prm.shape())?;
            debug_assert_eq!(shape, prm.shape());
        }
        let known: std::collections::HashSet<&str> = params.iter().map(|p| p.name()).collect();
        let mut extra: Vec<&String> = self
            .tensors
            .keys()
            .filter(|k| !k.starts_with(OPTIM_PREFIX) && !known.contains(k.as_str()))
            .collect();
        extra.sort();
        if let Some(name) = extra.first() {
            return Err(WeightsError::UnexpectedTensor {
                path: self.path.clone(),
                name: (*name).clone(),
            });
        }
        for prm in params.iter_mut() {
            let (_, values) = &self.tensors[prm.name()];
            prm.value_and_grad().0.copy_from_slice(values);
        }
        Ok(())
    }

    /// The tensor `name`, which must have `shape`.
    pub fn expect(&self, name: &str, shape: &[usize]) -> Result<(&[usize], &[f32]), WeightsError> {
        let (s, v) = self
            .tensors
            .get(name)
            .ok_or_else(|| WeightsError::MissingTensor {
                path: self.path.clone(),
                name: name.to_string(),
            })?;
        if s.as_slice() != shape {
            return Err(WeightsError::ShapeMismatch {
                path: self.path.clone(),
                name: name.to_string(),
                expected: shape.to_vec(),
                found: s.clone(),
            });
        }
        Ok((s, v))
    }
}

/// The header's length, once `bytes` begin as a safetensors file does: the length (8 bytes, at
/// most `MAX_HEADER_BYTES`) and then a JSON object, all of it present. Anything else is another
/// kind of file, not a safetensors file cut short.
fn header_len(bytes: &[u8], path: &Path) -> Result<usize, WeightsError> {
    let p = || path.to_path_buf();
    if bytes.len() < 8 {
        return Err(WeightsError::NotSafetensors {
            path: p(),
            detail: format!(
                "it holds {} bytes, and a safetensors file begins with an 8-byte header \
                 length (an empty or cut-off file?)",
                bytes.len()
            ),
        });
    }
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap_or([0; 8]));
    let not_st = |detail: String| WeightsError::NotSafetensors { path: p(), detail };
    if n > MAX_HEADER_BYTES {
        return Err(not_st(format!(
            "it does not begin with a safetensors header (its first 8 bytes would give a \
             header of {n} bytes; safetensors allows at most {MAX_HEADER_BYTES})"
        )));
    }
    if n < 2 || bytes.get(8).is_some_and(|&b| b != b'{') {
        return Err(not_st(
            "it does not begin with a safetensors header (a length, then a JSON object)"
                .to_string(),
        ));
    }
    if n > (bytes.len() - 8) as u64 {
        return Err(WeightsError::Truncated {
            path: p(),
            detail: format!(
                "the header says {n} bytes but only {} follow",
                bytes.len() - 8
            ),
        });
    }
    Ok(n as usize)
}

/// Fails when the tensor data is shorter than the header's largest data offset: this turns
/// safetensors' generic "incomplete buffer" into a message about truncation.
fn check_data_len(bytes: &[u8], n: usize, path: &Path) -> Result<(), WeightsError> {
    let header = &bytes[8..8 + n];
    let json: serde_json::Value =
        serde_json::from_slice(header).map_err(|e| WeightsError::Corrupt {
            path: path.to_path_buf(),
            detail: format!("header is not JSON: {e}"),
        })?;
    let data_len = json
        .as_object()
        .map(|o| {
            o.iter()
                .filter(|(k, _)| k.as_str() != "__metadata__")
                .filter_map(|(_, v)| v.get("data_offsets")?.get(1)?.as_u64())
                .max()
                .unwrap_or(0)
        })
        .unwrap_or(0);
    let have = (bytes.len() - 8 - n) as u64;
    if data_len > have {
        return Err(WeightsError::Truncated {
            path: path.to_path_buf(),
            detail: format!("tensor data needs {data_len} bytes but only {have} are present"),
        });
    }
    Ok(())
}

/// A tensor to write.
#[derive(Debug, Clone, Copy)]
pub struct TensorRef<'a> {
    pub name: &'a str,
    pub shape: &'a [usize],
    pub data: &'a [f32],
}

/// Serialises tensors and metadata to safetensors bytes.
pub fn to_bytes(
    tensors: &[TensorRef<'_>],
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>, safetensors::SafeTensorError> {
    let raw: Vec<Vec<u8>> = tensors
        .iter()
        .map(|t| t.data.iter().flat_map(|v| v.to_le_bytes()).collect())
        .collect();
    let mut views = Vec::with_capacity(tensors.len());
    for (t, bytes) in tensors.iter().zip(&raw) {
        views.push((
            t.name,
            TensorView::new(Dtype::F32, t.shape.to_vec(), bytes)?,
        ));
    }
    safetensors::serialize(views, Some(metadata)).map(sorted_header)
}

/// A safetensors header with its metadata keys and tensor names in sorted order.
#[derive(serde::Deserialize, serde::Serialize)]
struct SortedHeader {
    #[serde(
        rename = "__metadata__",
        default,
        skip_serializing_if = "Option::is_none"
    )]
    metadata: Option<BTreeMap<String, String>>,
    #[serde(flatten)]
    tensors: BTreeMap<String, serde_json::Value>,
}

/// The `safetensors` crate writes `__metadata__` from a `HashMap`, in an order that changes from
/// process to process, so two runs of the same seeded training wrote different bytes. Rewriting
/// the header sorted makes a file's bytes a function of its contents: a retrain reproduces its
/// sha256. The sorted header holds the same entries, so it has the same length and the tensor
/// data stay where they are.
fn sorted_header(mut bytes: Vec<u8>) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().expect("a header length")) as usize;
    let header: SortedHeader =
        serde_json::from_slice(&bytes[8..8 + n]).expect("safetensors wrote this header");
    let text = serde_json::to_string(&header).expect("strings and JSON values serialise");
    assert!(
        text.len() <= n && n - text.len() < 8,
        "the sorted header ({} bytes) has the length of the written one ({n}, padded to 8)",
        text.len()
    );
    bytes[8..8 + text.len()].copy_from_slice(text.as_bytes());
    bytes[8 + text.len()..8 + n].fill(b' ');
    bytes
}

/// Metadata of a weights file for a network with config JSON `network_config`.
pub fn base_metadata(network_config_json: String) -> HashMap<String, String> {
    HashMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("version".to_string(), VERSION.to_string()),
        ("network_config".to_string(), network_config_json),
    ])
}

/// The tensors of `params`, borrowed, in order (what [`save`] and [`to_bytes`] write).
pub fn tensor_refs<P: TrainableParam>(params: &[P]) -> Vec<TensorRef<'_>> {
    params
        .iter()
        .map(|p| TensorRef {
            name: p.name(),
            shape: p.shape(),
            data: p.value(),
        })
        .collect()
}

/// Writes `params` (plus `extra` tensors) atomically: to `path.tmp`, then renamed.
pub fn save<P: TrainableParam>(
    path: &Path,
    params: &[P],
    extra: &[TensorRef<'_>],
    metadata: HashMap<String, String>,
) -> Result<(), WeightsError> {
    let mut all = tensor_refs(params);
    all.extend_from_slice(extra);
    let bytes = to_bytes(&all, metadata).map_err(|e| WeightsError::Corrupt {
        path: path.to_path_buf(),
        detail: format!("cannot serialise: {e}"),
    })?;
    let io = |source| WeightsError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    std::fs::write(&tmp, &bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::tests::T;

    fn params() -> Vec<T> {
        vec![
            T {
                name: "conv1.weight".into(),
                shape: vec![27, 4, 16],
                data: (0..27 * 4 * 16).map(|i| i as f32 * 0.01 - 3.0).collect(),
                grad: vec![0.0; 27 * 4 * 16],
            },
            T {
                name: "conv1.bias".into(),
                shape: vec![16],
                data: (0..16).map(|i| -(i as f32)).collect(),
                grad: vec![0.0; 16],
            },
        ]
    }

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("invs-weights-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    #[test]
    fn round_trip_preserves_values_shapes_and_metadata() {
        let p = tmp("rt.safetensors");
        let ps = params();
        save(&p, &ps, &[], base_metadata("{\"a\":1}".into())).unwrap();
        let f = WeightsFile::read(&p).unwrap();
        f.check_format().unwrap();
        assert_eq!(f.meta("network_config").unwrap(), "{\"a\":1}");
        let mut back = params();
        for b in &mut back {
            b.data.fill(0.0);
        }
        f.load_into(&mut back).unwrap();
        for (a, b) in ps.iter().zip(&back) {
            assert_eq!(a.data, b.data);
        }
        // Layout: the raw bytes of the bias are its f32 values, little-endian.
        let bytes = std::fs::read(&p).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let v = st.tensor("conv1.bias").unwrap();
        assert_eq!(&v.data()[4..8], &(-1.0f32).to_le_bytes());
    }

    #[test]
    fn the_same_contents_give_the_same_bytes_whatever_the_metadata_order() {
        // Each HashMap has its own random hasher, so six entries come out in a new order nearly
        // every time; the bytes must not follow it.
        let ps = params();
        let files: Vec<Vec<u8>> = (0..8)
            .map(|_| {
                let mut md = base_metadata("{\"a\":1}".into());
                for k in ["sensor_height_m", "trained_on", "zeta"] {
                    md.insert(k.into(), format!("value of {k}"));
                }
                to_bytes(&tensor_refs(&ps), md).unwrap()
            })
            .collect();
        assert!(files.iter().all(|f| f == &files[0]));
        let n = u64::from_le_bytes(files[0][..8].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&files[0][8..8 + n]).unwrap();
        assert!(
            header.starts_with(
                "{\"__metadata__\":{\"format\":\"invs-detector\",\"network_config\":\"{\\\"a\\\":1}\",\"sensor_height_m\""
            ),
            "{header}"
        );
        // Still a safetensors file, with the same tensors.
        let p = tmp("sorted.safetensors");
        std::fs::write(&p, &files[0]).unwrap();
        let f = WeightsFile::read(&p).unwrap();
        assert_eq!(f.meta("trained_on").unwrap(), "value of trained_on");
        let mut back = params();
        f.load_into(&mut back).unwrap();
        assert_eq!(back[0].data, ps[0].data);
    }

    #[test]
    fn bad_files_fail_naming_the_problem() {
        let p = tmp("bad.safetensors");
        let ps = params();
        save(&p, &ps, &[], base_metadata("{}".into())).unwrap();
        let bytes = std::fs::read(&p).unwrap();

        let e = WeightsFile::from_bytes(&bytes[..bytes.len() - 10], &p).unwrap_err();
        assert!(matches!(e, WeightsError::Truncated { .. }), "{e}");
        assert!(e.to_string().contains("truncated") && e.to_string().contains("bad.safetensors"));
        let e = WeightsFile::from_bytes(&bytes[..20], &p).unwrap_err();
        assert!(e.to_string().contains("truncated"), "{e}");
        let e = WeightsFile::from_bytes(&bytes[..3], &p).unwrap_err();
        assert!(
            e.to_string()
                .contains("not a safetensors file: it holds 3 bytes"),
            "{e}"
        );
        let e = WeightsFile::from_bytes(b"\x04\0\0\0\0\0\0\0{oops", &p).unwrap_err();
        assert!(matches!(e, WeightsError::Corrupt { .. }), "{e}");

        // Other bytes: not a safetensors file, whatever their first 8 bytes say (random
        // bytes, a huge header length; a plausible length followed by no JSON object; text).
        let mut random = vec![0u8; 4096];
        let mut x = 0x9e37_79b9_7f4a_7c15u64;
        for b in &mut random {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *b = x as u8;
        }
        random[..8].copy_from_slice(&16_580_555_527_519_091_693u64.to_le_bytes());
        let mut small_len = random.clone();
        small_len[..8].copy_from_slice(&100u64.to_le_bytes());
        small_len[8] = b'P';
        for (what, b) in [
            ("random bytes", &random[..]),
            ("a short length, no JSON", &small_len[..]),
            ("text", &b"# my notes on the detector\n"[..]),
            ("a zero length", &[0u8; 64][..]),
        ] {
            let e = WeightsFile::from_bytes(b, &p).unwrap_err();
            let msg = e.to_string();
            assert!(
                matches!(e, WeightsError::NotSafetensors { .. }),
                "{what}: {msg}"
            );
            assert!(
                msg.contains("bad.safetensors is not a safetensors file")
                    && !msg.contains("truncated"),
                "{what}: {msg}"
            );
        }

        // Missing tensor.
        save(&p, &ps[..1], &[], base_metadata("{}".into())).unwrap();
        let e = WeightsFile::read(&p)
            .unwrap()
            .load_into(&mut params())
            .unwrap_err();
        assert!(e.to_string().contains("lacks tensor `conv1.bias`"), "{e}");

        // Wrong shape.
        let mut wrong = params();
        wrong[1].shape = vec![4, 4];
        save(&p, &wrong, &[], base_metadata("{}".into())).unwrap();
        let e = WeightsFile::read(&p)
            .unwrap()
            .load_into(&mut params())
            .unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("`conv1.bias`") && msg.contains("[4, 4]") && msg.contains("[16]"),
            "{msg}"
        );

        // Extra tensor.
        let mut more = params();
        more.push(T {
            name: "head.extra".into(),
            shape: vec![1],
            data: vec![0.0],
            grad: vec![0.0],
        });
        save(&p, &more, &[], base_metadata("{}".into())).unwrap();
        let e = WeightsFile::read(&p)
            .unwrap()
            .load_into(&mut params())
            .unwrap_err();
        assert!(e.to_string().contains("head.extra"), "{e}");

        // Wrong version / missing file.
        let mut md = base_metadata("{}".into());
        md.insert("version".into(), "99".into());
        save(&p, &ps, &[], md).unwrap();
        let e = WeightsFile::read(&p).unwrap().check_format().unwrap_err();
        assert!(e.to_string().contains("version"), "{e}");
        let e = WeightsFile::read(Path::new("/nonexistent/x.safetensors")).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.safetensors"), "{e}");
    }
}
