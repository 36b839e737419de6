//! The detector: the network plus decode, with reusable buffers, and its weights I/O.
//! Not the vehicle node's adapter (invs-nodes' `detector`, which runs none or this one).

use crate::decode::{DecodeError, DecodeParams, Decoder};
use crate::frame;
use crate::network::{Network, NetworkConfig, Param};
use crate::optim::TrainableParam;
use crate::weights::{self, TensorRef, WeightsError, WeightsFile};
use invs_config::Validate;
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
    // A file is outside input: its config gets the checks a TOML `[detector.network]` gets, and
    // every parameter must be in the file with its shape before the network is allocated, so
    // a hostile config cannot ask for more memory than the file itself holds.
    cfg.validate("network_config")
        .map_err(|e| WeightsError::Metadata {
            path: file.path.clone(),
            key: "network_config".into(),
            detail: format!("`{}`: {}", e.path, e.message),
        })?;
    for (name, shape) in crate::network::param_shapes(&cfg) {
        file.expect(&name, &shape)?;
    }
    let mut net = Network::new(&cfg, 0);
    file.load_into(net.params_mut())?;
    net.set_sensor_height_m(sensor_height_from_meta(file)?);
    Ok((net, cfg))
}

/// The frame a weights file was trained in: its `sensor_height_m` entry, or
/// [`frame::DEFAULT_SENSOR_HEIGHT_M`] for files written before the entry existed.
fn sensor_height_from_meta(file: &WeightsFile) -> Result<f32, WeightsError> {
    let Ok(text) = file.meta(frame::META_SENSOR_HEIGHT) else {
        return Ok(frame::DEFAULT_SENSOR_HEIGHT_M);
    };
    text.trim()
        .parse::<f64>()
        .map_err(|e| e.to_string())
        .and_then(frame::check_sensor_height_m)
        .map_err(|detail| WeightsError::Metadata {
            path: file.path.clone(),
            key: frame::META_SENSOR_HEIGHT.into(),
            detail: format!("{text:?}: {detail}"),
        })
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
    meta.insert(
        frame::META_SENSOR_HEIGHT.to_string(),
        net.sensor_height_m().to_string(),
    );
    meta.extend(extra_meta);
    weights::save(path, net.params(), extra, meta)
}

/// Network + decode. `detect` allocates nothing once its buffers have grown (after warm-up).
pub struct Detector {
    pub net: Network,
    pub network_config: NetworkConfig,
    pub decoder: Decoder,
    /// Height above the road of the sensor whose clouds `detect` gets ([`crate::frame`]);
    /// the network's own until [`Detector::set_source_sensor_height_m`].
    source_sensor_height_m: f32,
    /// The cloud moved into the network's frame, when the heights differ.
    aligned: Vec<[f32; 4]>,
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
        Self::from_network(Network::new(cfg, seed), cfg.clone(), decode)
    }

    /// A detector around `net`, fed clouds from a sensor at the network's own height.
    pub fn from_network(net: Network, network_config: NetworkConfig, decode: DecodeParams) -> Self {
        Self {
            source_sensor_height_m: net.sensor_height_m(),
            net,
            network_config,
            decoder: Decoder::new(decode),
            aligned: Vec::new(),
        }
    }

    /// The clouds given to [`Detector::detect`] come from a sensor `h` metres above the road
    /// (the simulator's `lidar.mount_height_m`, a KITTI calibration's, a recording's): they
    /// are moved into the network's frame and the boxes back.
    pub fn set_source_sensor_height_m(&mut self, h: f32) {
        self.source_sensor_height_m = h;
    }

    pub fn source_sensor_height_m(&self) -> f32 {
        self.source_sensor_height_m
    }

    /// Loads a weights file written by [`save_network`] (e.g. `weights/pretrained.safetensors`).
    pub fn from_weights(path: &Path, decode: DecodeParams) -> Result<Self, WeightsError> {
        let file = WeightsFile::read(path)?;
        let (net, network_config) = network_from_weights(&file)?;
        Ok(Self::from_network(net, network_config, decode))
    }

    /// Detects cars in one cloud (the source sensor's frame); `out` is cleared first, best
    /// score first, boxes in the same frame as the points.
    pub fn detect(
        &mut self,
        points: &[[f32; 4]],
        out: &mut Vec<Detection>,
    ) -> Result<(), DecodeError> {
        let dz = frame::z_shift_m(self.source_sensor_height_m, self.net.sensor_height_m());
        let input = if dz == 0.0 {
            points
        } else {
            self.aligned.clear();
            self.aligned.extend_from_slice(points);
            frame::shift_points(&mut self.aligned, dz);
            &self.aligned
        };
        let head = self.net.forward(input);
        let grid = head.grid();
        self.decoder
            .decode(&grid, head.cells, head.values, head.channels, out)?;
        frame::shift_detections(out, -dz);
        Ok(())
    }

    pub fn save(&self, path: &Path) -> Result<(), WeightsError> {
        save_network(path, &self.net, &self.network_config, &[], HashMap::new())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A weights file holding `net`'s tensors with `network_config` replaced by `json`.
    fn file_with_config(net: &Network, json: &str) -> WeightsFile {
        let tensors = weights::tensor_refs(net.params());
        let bytes = weights::to_bytes(&tensors, weights::base_metadata(json.to_string())).unwrap();
        WeightsFile::from_bytes(&bytes, Path::new("w.safetensors")).unwrap()
    }

    #[test]
    fn a_valid_file_loads() {
        let cfg = NetworkConfig::tiny();
        let net = Network::new(&cfg, 3);
        let f = file_with_config(&net, &serde_json::to_string(&cfg).unwrap());
        let (back, back_cfg) = network_from_weights(&f).unwrap();
        assert_eq!(back_cfg, cfg);
        assert_eq!(back.params(), net.params());
    }

    /// Regression (fuzzing, issue 13): the config in a file's metadata was used unvalidated, so
    /// `stage_kernel: 0` underflowed `(kernel − 1) / 2` and huge channel counts made
    /// `Network::new` allocate (or overflow) before any tensor was compared.
    #[test]
    fn a_hostile_config_is_refused_before_the_network_is_built() {
        let cfg = NetworkConfig::tiny();
        let net = Network::new(&cfg, 3);
        let mut v = serde_json::to_value(&cfg).unwrap();
        v["stage_kernel"] = 0.into();
        let e = network_from_weights(&file_with_config(&net, &v.to_string()))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("network_config") && e.contains("stage_kernel"),
            "{e}"
        );

        let mut v = serde_json::to_value(&cfg).unwrap();
        v["stage_channels"] = serde_json::json!([1024, 1024, 1024]);
        v["stage_subm"] = serde_json::json!([8, 8, 8]);
        let e = network_from_weights(&file_with_config(&net, &v.to_string()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("conv1.weight") && e.contains("shape"), "{e}");

        let mut v = serde_json::to_value(&cfg).unwrap();
        v["voxel"]["voxel_size_m"] = serde_json::json!([0.0, 0.4, 0.2]);
        let e = network_from_weights(&file_with_config(&net, &v.to_string()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("voxel_size_m[0]"), "{e}");
    }

    /// Regression (found reviewing the parsers for fuzzing, issue 13): a grid under the voxel
    /// check's 2^32 − 1 cells that padding to multiples of 8 pushes past it validated, and the
    /// first forward pass panicked in `Sites::reset` (the sparse key space).
    #[test]
    fn a_grid_that_padding_pushes_past_the_key_space_is_refused() {
        let mut cfg = NetworkConfig::tiny();
        cfg.voxel.range_min_m = [0.0, -4096.5, -3.0];
        cfg.voxel.range_max_m = [65529.0, 4096.5, -2.0];
        cfg.voxel.voxel_size_m = [1.0, 1.0, 1.0];
        cfg.voxel.validate("v").unwrap();
        let e = cfg.validate("network").unwrap_err();
        assert_eq!(e.path, "network.voxel.voxel_size_m", "{e:?}");
        assert!(e.message.contains("[65536, 8200, 8]"), "{e:?}");
    }

    #[test]
    fn a_file_records_its_frame_and_older_files_are_the_simulators_mount() {
        let cfg = NetworkConfig::tiny();
        let mut net = Network::new(&cfg, 3);
        // No entry: trained before the frame was recorded, on the 2.5 m mount.
        let old = file_with_config(&net, &serde_json::to_string(&cfg).unwrap());
        assert_eq!(network_from_weights(&old).unwrap().0.sensor_height_m(), 2.5);
        net.set_sensor_height_m(1.73);
        let path =
            std::env::temp_dir().join(format!("invs-frame-{}.safetensors", std::process::id()));
        save_network(&path, &net, &cfg, &[], HashMap::new()).unwrap();
        let back = Detector::from_weights(&path, DecodeParams::default()).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(back.net.sensor_height_m(), 1.73);
        // Until told otherwise the source is the network's own mount: nothing is moved.
        assert_eq!(back.source_sensor_height_m(), 1.73);

        let tensors = weights::tensor_refs(net.params());
        let mut meta = weights::base_metadata(serde_json::to_string(&cfg).unwrap());
        meta.insert(frame::META_SENSOR_HEIGHT.into(), "tall".into());
        let bytes = weights::to_bytes(&tensors, meta).unwrap();
        let f = WeightsFile::from_bytes(&bytes, Path::new("w.safetensors")).unwrap();
        let e = network_from_weights(&f).unwrap_err().to_string();
        assert!(e.contains("sensor_height_m") && e.contains("tall"), "{e}");
    }

    /// A cloud from a 2.5 m mount given to a network trained at 1.73 m is detected exactly as
    /// the same cloud moved down by hand, and the boxes come back in the 2.5 m sensor's frame.
    #[test]
    fn a_cloud_from_another_mount_is_moved_into_the_networks_frame() {
        use rand::{Rng, SeedableRng};
        let cfg = NetworkConfig::tiny();
        let mut net = Network::new(&cfg, 7);
        net.set_sensor_height_m(1.73);
        let decode = DecodeParams {
            score_threshold: 0.0,
            ..DecodeParams::default()
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let cloud: Vec<[f32; 4]> = (0..3000)
            .map(|_| {
                [
                    rng.random_range(1.0..39.0),
                    rng.random_range(-19.0..19.0),
                    rng.random_range(-2.5..-0.5),
                    0.5,
                ]
            })
            .collect();
        let dz = frame::z_shift_m(2.5, 1.73);
        let mut by_hand = cloud.clone();
        frame::shift_points(&mut by_hand, dz);

        let mut a = Detector::from_network(net.clone(), cfg.clone(), decode);
        a.set_source_sensor_height_m(2.5);
        let mut b = Detector::from_network(net, cfg, decode);
        let (mut da, mut db) = (Vec::new(), Vec::new());
        a.detect(&cloud, &mut da).unwrap();
        b.detect(&by_hand, &mut db).unwrap();
        assert!(!da.is_empty());
        assert_eq!(da.len(), db.len());
        for (x, y) in da.iter().zip(&db) {
            assert_eq!(x.score, y.score);
            assert_eq!(x.bbox.center_m.x, y.bbox.center_m.x);
            assert!((x.bbox.center_m.z - (y.bbox.center_m.z - dz)).abs() < 1e-5);
        }
    }
}
