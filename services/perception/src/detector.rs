//! The detector: the network plus decode, with reusable buffers, and its weights I/O.

use crate::decode::{DecodeError, DecodeParams, Decoder};
use crate::network::{Network, NetworkConfig, Param};
use crate::optim::TrainableParam;
use crate::weights::{self, TensorRef, WeightsError, WeightsFile};
use invs_geometry::Detection;
use std::collections::HashMap;
use std::path::Path;

impl TrainableParam for Param {
    fn name(&self) -> &str {
        &self.name
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn value(&self) -> &[f32] {
        &self.data
    }
    fn grad(&self) -> &[f32] {
        &self.grad
    }
    fn value_and_grad(&mut self) -> (&mut [f32], &[f32]) {
        (&mut self.data, &self.grad)
    }
}

/// Builds the network described by a weights file's metadata and loads its tensors.
pub fn network_from_weights(file: &WeightsFile) -> Result<(Network, NetworkConfig), WeightsError> {
    file.check_format()?;
    let json = file.meta("network_config")?;
    let bad = |e: serde_json::Error| WeightsError::Metadata {
        path: file.path.clone(),
        key: "network_config".into(),
        detail: format!("not a network config: {e}"),
    };
    let mut value: serde_json::Value = serde_json::from_str(json).map_err(bad)?;
    // Files written before the heading encoding was recorded regress (sin θ, cos θ).
    if let Some(obj) = value.as_object_mut() {
        obj.entry("heading")
            .or_insert_with(|| serde_json::json!("directed"));
    }
    let cfg: NetworkConfig = serde_json::from_value(value).map_err(bad)?;
    let mut net = Network::new(&cfg, 0);
    file.load_into(net.params_mut())?;
    Ok((net, cfg))
}

/// Writes `net`'s parameters (and `extra` tensors, `extra_meta` entries) to `path`.
pub fn save_network(
    path: &Path,
    net: &Network,
    cfg: &NetworkConfig,
    extra: &[TensorRef<'_>],
    extra_meta: HashMap<String, String>,
) -> Result<(), WeightsError> {
    let json = serde_json::to_string(cfg).map_err(|e| WeightsError::Metadata {
        path: path.to_path_buf(),
        key: "network_config".into(),
        detail: e.to_string(),
    })?;
    let mut meta = weights::base_metadata(json);
    meta.extend(extra_meta);
    weights::save(path, net.params(), extra, meta)
}

/// Network + decode. `detect` allocates nothing once its buffers have grown (after warm-up).
pub struct Detector {
    pub net: Network,
    pub network_config: NetworkConfig,
    pub decoder: Decoder,
}

impl std::fmt::Debug for Detector {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Detector")
            .field("params", &self.net.params().len())
            .field("decode", &self.decoder.params)
            .finish()
    }
}

impl Detector {
    /// A detector with freshly initialised (untrained) weights.
    pub fn new(cfg: &NetworkConfig, seed: u64, decode: DecodeParams) -> Self {
        Self {
            net: Network::new(cfg, seed),
            network_config: cfg.clone(),
            decoder: Decoder::new(decode),
        }
    }

    /// Loads a weights file written by [`save_network`] (e.g. `weights/pretrained.safetensors`).
    pub fn from_weights(path: &Path, decode: DecodeParams) -> Result<Self, WeightsError> {
        let file = WeightsFile::read(path)?;
        let (net, network_config) = network_from_weights(&file)?;
        Ok(Self {
            net,
            network_config,
            decoder: Decoder::new(decode),
        })
    }

    /// Detects cars in one cloud (vehicle frame); `out` is cleared first, best score first.
    pub fn detect(
        &mut self,
        points: &[[f32; 4]],
        out: &mut Vec<Detection>,
    ) -> Result<(), DecodeError> {
        let head = self.net.forward(points);
        let grid = head.grid();
        self.decoder
            .decode(&grid, head.cells, head.values, head.channels, out)
    }

    pub fn save(&self, path: &Path) -> Result<(), WeightsError> {
        save_network(path, &self.net, &self.network_config, &[], HashMap::new())
    }
}
