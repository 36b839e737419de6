//! `[detector]` section: weights, decode thresholds and the training hyper-parameters.

use invs_config::{FieldError, Validate, check_positive, check_range, join};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// Weights file (safetensors), relative to the repository root or absolute.
    pub weights: PathBuf,
    /// Decode: boxes scoring below this are dropped.
    pub score_threshold: f32,
    /// Decode: rotated BEV NMS IoU threshold.
    pub nms_iou: f32,
    /// Decode: at most this many local maxima go into NMS.
    pub top_k: usize,
    /// Decode: at most this many boxes come out.
    pub max_detections: usize,
    /// Decode, for weights with the IoU-quality head: a box scores `p^(1−α) · q^α` (`p` the
    /// heatmap's confidence, `q` the predicted IoU). 0 scores by the heatmap alone; 0.3 gave the
    /// best validation three-stage fusion (`results/crossroad_val/choices.md`).
    pub iou_alpha: f32,
    /// Training labels: objects with fewer points in the vehicle's own cloud are ignored.
    pub min_points: u32,
    /// Network layout used when training from scratch (a weights file carries its own).
    pub network: crate::network::NetworkConfig,
    pub train: TrainConfig,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            weights: PathBuf::from("weights/pretrained.safetensors"),
            score_threshold: 0.1,
            nms_iou: 0.1,
            top_k: 128,
            max_detections: 64,
            iou_alpha: 0.3,
            min_points: 5,
            network: crate::network::NetworkConfig::default(),
            train: TrainConfig::default(),
        }
    }
}

/// `[detector.train]`: optimiser, schedule, augmentation and data split.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    pub epochs: u32,
    /// Peak learning rate of the one-cycle schedule.
    pub lr_max: f32,
    /// Fraction of all steps spent warming up from `lr_max / div_factor` to `lr_max`.
    pub pct_start: f32,
    pub div_factor: f32,
    /// Final learning rate is `lr_max / (div_factor · final_div_factor)` (PyTorch `OneCycleLR`).
    pub final_div_factor: f32,
    /// Decoupled (AdamW) weight decay, applied to weights only (not biases).
    pub weight_decay: f32,
    pub beta1: f32,
    pub beta2: f32,
    /// Global gradient-norm clip.
    pub grad_clip_norm: f32,
    /// Weight of the L1 box terms relative to the heatmap focal loss.
    pub box_weight: f32,
    /// Weight of the IoU-quality cross-entropy (networks with `iou_head`).
    pub iou_weight: f32,
    /// Gaussian radius from this minimum overlap (CenterNet).
    pub gaussian_overlap: f32,
    /// Minimum Gaussian radius, in BEV cells.
    pub min_radius_cells: u32,
    /// A box whose nearest active BEV cell is farther than this (cells) from its centre gets no
    /// positive. A truck seen from behind has its centre ~4.7 cells (3.8 m) from its rear face.
    pub max_assign_distance_cells: f32,
    /// Samples per optimiser step; gradients are averaged (split over `threads`).
    pub batch_size: u32,
    /// Worker threads computing gradients of different samples.
    pub threads: u32,
    pub seed: u64,
    /// Every `held_out_every`-th block of 50 frames is held out for evaluation.
    pub held_out_every: u32,
    /// Only every `frame_stride`-th simulated frame is used (consecutive frames are near duplicates).
    pub frame_stride: u32,
    pub augment: AugmentConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 20,
            lr_max: 3e-3,
            pct_start: 0.3,
            div_factor: 10.0,
            final_div_factor: 1e3,
            weight_decay: 0.01,
            beta1: 0.9,
            beta2: 0.999,
            grad_clip_norm: 10.0,
            box_weight: 2.0,
            iou_weight: 1.0,
            gaussian_overlap: 0.1,
            min_radius_cells: 2,
            max_assign_distance_cells: 4.0,
            batch_size: 2,
            threads: 2,
            seed: 1,
            held_out_every: 10,
            frame_stride: 1,
            augment: AugmentConfig::default(),
        }
    }
}

/// `[detector.train.augment]`: global augmentations applied to points and boxes together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentConfig {
    pub enabled: bool,
    /// Probability of mirroring about the x axis (y → −y).
    pub flip_probability: f32,
    /// Rotation about z, uniform in ±this (degrees).
    pub rotation_deg: f32,
    pub scale_min: f32,
    pub scale_max: f32,
    /// Ground-truth sampling (`paste.rs`): objects pasted into each pretraining sample from a
    /// bank of the training set's long bodies; 0 turns it off.
    pub paste_objects: u32,
    /// Only boxes at least this long go into the bank (trucks: rare in the data).
    pub paste_min_length_m: f32,
    /// Only objects with at least this many points go into the bank.
    pub paste_min_points: u32,
    /// Random object scaling (ST3D's ROS): each labelled object's points and box are scaled
    /// about the box's bottom centre by a factor drawn uniformly in `[min, max]`, so a
    /// detector pretrained on one body-size distribution does not learn it as a prior. `[1, 1]`
    /// (the default) turns it off and draws nothing.
    pub object_scale: [f32; 2],
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            flip_probability: 0.5,
            rotation_deg: 45.0,
            scale_min: 0.95,
            scale_max: 1.05,
            paste_objects: 0,
            paste_min_length_m: 6.0,
            paste_min_points: 20,
            object_scale: [1.0, 1.0],
        }
    }
}

impl Validate for DetectorConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        if self.weights.as_os_str().is_empty() {
            return Err(FieldError::new(join(s, "weights"), "must name a file"));
        }
        check_range(s, "score_threshold", self.score_threshold, 0.0, 1.0)?;
        check_range(s, "nms_iou", self.nms_iou, 0.0, 1.0)?;
        check_range(s, "top_k", self.top_k, 1, 100_000)?;
        check_range(s, "max_detections", self.max_detections, 1, 100_000)?;
        check_range(s, "iou_alpha", self.iou_alpha, 0.0, 1.0)?;
        check_range(s, "min_points", self.min_points, 0, 1_000_000)?;
        self.network.validate(&join(s, "network"))?;
        self.train.validate(&join(s, "train"))
    }
}

impl Validate for TrainConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "epochs", self.epochs, 0, 100_000)?;
        check_positive(s, "lr_max", self.lr_max as f64)?;
        check_range(s, "pct_start", self.pct_start, 0.0, 1.0)?;
        check_range(s, "div_factor", self.div_factor, 1.0, 1e6)?;
        check_range(s, "final_div_factor", self.final_div_factor, 1.0, 1e9)?;
        check_range(s, "weight_decay", self.weight_decay, 0.0, 1.0)?;
        check_range(s, "beta1", self.beta1, 0.0, 0.9999)?;
        check_range(s, "beta2", self.beta2, 0.0, 0.999999)?;
        check_positive(s, "grad_clip_norm", self.grad_clip_norm as f64)?;
        check_range(s, "box_weight", self.box_weight, 0.0, 1e3)?;
        check_range(s, "iou_weight", self.iou_weight, 0.0, 1e3)?;
        check_range(s, "gaussian_overlap", self.gaussian_overlap, 0.01, 0.99)?;
        check_range(s, "min_radius_cells", self.min_radius_cells, 0, 64)?;
        check_range(
            s,
            "max_assign_distance_cells",
            self.max_assign_distance_cells,
            0.0,
            64.0,
        )?;
        check_range(s, "batch_size", self.batch_size, 1, 1024)?;
        check_range(s, "threads", self.threads, 1, 64)?;
        check_range(s, "held_out_every", self.held_out_every, 2, 1_000_000)?;
        check_range(s, "frame_stride", self.frame_stride, 1, 1_000_000)?;
        self.augment.validate(&join(s, "augment"))
    }
}

impl Validate for AugmentConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "flip_probability", self.flip_probability, 0.0, 1.0)?;
        check_range(s, "rotation_deg", self.rotation_deg, 0.0, 180.0)?;
        check_range(s, "scale_min", self.scale_min, 0.1, 10.0)?;
        check_range(s, "scale_max", self.scale_max, self.scale_min, 10.0)?;
        check_range(s, "paste_objects", self.paste_objects, 0, 64)?;
        check_range(s, "paste_min_length_m", self.paste_min_length_m, 0.0, 30.0)?;
        check_range(s, "paste_min_points", self.paste_min_points, 1, 1_000_000)?;
        check_range(s, "object_scale[0]", self.object_scale[0], 0.5, 2.0)?;
        check_range(
            s,
            "object_scale[1]",
            self.object_scale[1],
            self.object_scale[0],
            2.0,
        )
    }
}

#[cfg(test)]
#[allow(clippy::field_reassign_with_default)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_name_the_field() {
        assert!(DetectorConfig::default().validate("detector").is_ok());
        let mut c = DetectorConfig::default();
        c.train.augment.scale_max = 0.5;
        let e = c.validate("detector").unwrap_err();
        assert_eq!(e.path, "detector.train.augment.scale_max");
        let mut c = DetectorConfig::default();
        c.nms_iou = 1.5;
        assert_eq!(c.validate("detector").unwrap_err().path, "detector.nms_iou");
    }
}
