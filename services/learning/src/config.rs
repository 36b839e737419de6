//! `[learning]` section: federated rounds, aggregation, update validation, knowledge
//! distillation and the training-data schedule (DESIGN.md §7, paper Alg. 2 and 3).

use crate::kd::TeacherScope;
use invs_config::{FieldError, Validate, check_against, check_positive, check_range, join};
use serde::{Deserialize, Serialize};

/// How the edge combines the accepted uploads of a round.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AggregatorKind {
    /// g = Σ n_k w_k / Σ n_k (the paper's FedAvg; equal n_k give the plain mean).
    #[default]
    Fedavg,
    /// Coordinate-wise median (unweighted; robust to < K/2 bad clients).
    Median,
    /// Coordinate-wise mean after dropping the `trim_fraction` lowest and highest values.
    TrimmedMean,
}

/// Which labels the vehicles train on during the FL phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KdMode {
    /// Teacher-student ("perfect FL"): labels from a teacher that knows the truth.
    Perfect,
    /// Ensemble distillation: global-map boxes brought back into each vehicle's frame.
    #[default]
    Edfl,
}

/// When the offline experiment makes EDFL's labels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KdRelabel {
    /// Once, before the first round, from the fused maps of w⁰ (paper Alg. 3 as written).
    #[default]
    Once,
    /// Before every round, from the fused maps the current global model g makes of the same
    /// training frames (iterative self-training, as ST3D): labels improve as g does.
    EveryRound,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearningConfig {
    /// Run the FL/KD phases live inside the runtime.
    pub enabled: bool,
    /// FL rounds, I_max in the paper.
    pub rounds: u32,
    /// Local epochs per round, E in the paper.
    pub local_epochs: u32,
    pub aggregator: AggregatorKind,
    /// `trimmed_mean`: fraction of clients dropped at each end per coordinate, in [0, 0.5).
    pub trim_fraction: f32,
    /// FedProx proximal weight μ; 0 disables the term (plain FedAvg local training).
    pub fedprox_mu: f32,
    /// A round with fewer accepted uploads keeps the previous global model.
    pub min_clients: u32,
    /// The edge closes a round this long after it opened, with whatever arrived.
    pub round_timeout_s: f64,
    /// When false, any rejected or missing upload makes the round keep the previous model
    /// (Flower's `accept_failures = False`).
    pub accept_failures: bool,
    /// Reject an upload whose ‖w_k − g‖₂ exceeds this.
    pub max_update_norm: f32,
    /// Also reject an upload whose norm exceeds this multiple of the round's median update
    /// norm; 0 disables the relative check.
    pub max_update_norm_ratio: f32,
    pub kd_mode: KdMode,
    pub teacher_scope: TeacherScope,
    /// Perfect FL: a truth object is a label when it has at least this many points.
    pub teacher_min_points: u32,
    /// EDFL: a global-map box is a label when vehicle k's cloud has MORE than this many points
    /// inside the box grown by `kd_margin_m` (reference code: > 5).
    pub kd_min_points: u32,
    /// EDFL: growth of the box on every side for the point count (m).
    pub kd_margin_m: f32,
    /// EDFL: only global-map objects scoring at least this become labels (reference code: a
    /// fused cluster is output when its best logit exceeds −0.8, i.e. sigmoid ≈ 0.31).
    pub kd_min_score: f32,
    /// EDFL confidence bands (ST3D): a global-map box scoring at least `kd_min_score` but less
    /// than this is *uncertain*. With `kd_ignore_uncertain` it is ignored in the heatmap loss;
    /// without, it is a label like the confident ones. Equal to `kd_min_score`: one band.
    pub kd_confident_score: f32,
    /// Leave out of the heatmap loss, instead of calling them background, the boxes a label
    /// rule is unsure of: EDFL's uncertain band and its boxes with too few own points (but at
    /// least one), and the teacher's objects with too few own points (but at least one).
    pub kd_ignore_uncertain: bool,
    /// EDFL: each vehicle refines its labels on its own points before training
    /// ([`crate::refine`]): a box keeps its heading (unless `kd_refine_reorient`), grows to
    /// hold the cluster of non-ground points it sits on, is trimmed where the road shows
    /// through it, and takes a length no point measured from the lengths the fleet's points
    /// measured.
    pub kd_refine: bool,
    /// Refinement: first turn each label to the heading its points show (an L-shape fit of
    /// the cluster it sits on; [`crate::refine`]): a cloud trained on cars lays some boxes
    /// across a van or a truck.
    pub kd_refine_reorient: bool,
    /// Refinement: points closer than this are one object (m).
    pub kd_refine_link_m: f32,
    /// Refinement: the cluster is searched this far beyond the box's ends and sides (m).
    pub kd_refine_search_m: [f32; 2],
    /// Refinement: a cluster larger than this (length, width, height; m) is not one vehicle
    /// and leaves the label as it was.
    pub kd_refine_max_size_m: [f32; 3],
    /// EDFL: each vehicle also labels the clusters of its own points that no label explains
    /// and that stand taller than `kd_discover_min_height_m` ([`crate::discover`]): the
    /// vehicles a cloud trained on cars does not see.
    pub kd_discover: bool,
    pub kd_discover_min_height_m: f32,
    /// EDFL with `kd_discover`: a cluster as tall as a candidate that becomes no label (cut by
    /// the field of view, no vehicle's footprint) and a discovered face no length can complete
    /// are left out of the heatmap loss instead of teaching "background".
    pub kd_discover_ignore: bool,
    /// Vehicle k's detection region, x range in its own frame (m), inclusive.
    pub kd_region_x_m: [f32; 2],
    /// Vehicle k's detection region, y range in its own frame (m), inclusive.
    pub kd_region_y_m: [f32; 2],
    /// A vehicle is a student for a frame when some local box differs from its fused box by
    /// more than this in L2 over (x, y, z, l, w, h).
    pub student_l2_threshold: f32,
    /// EDFL: a vehicle trains only on the frames where it is a student (paper Alg. 3).
    pub students_only: bool,
    /// EDFL: labels made once from w⁰'s maps, or anew before every round from g's. Read by the
    /// offline experiment; live FL needs no switch: it labels each frame from the maps the
    /// fleet publishes at the time, made with g once a round has aggregated.
    pub kd_relabel: KdRelabel,
    /// Vehicles keep every n-th frame for training…
    pub train_every_nth_frame: u32,
    /// …of the frames before this one (the rest of the scenario is the test phase).
    pub train_frames_end: u32,
    /// Learning rate of the first round's local training.
    pub lr: f32,
    /// Learning rate of the last round; rounds in between interpolate geometrically.
    pub lr_final: f32,
    /// Source-data replay (ST3D++ keeps labelled source data while it self-trains): each
    /// client also trains, every local epoch, on this many labelled frames of the scenario
    /// `replay_config` (the pretraining data, its own truth as labels); 0 disables. Offline
    /// experiment only: the live learner refuses it.
    pub replay_samples: u32,
    /// The scenario file whose labelled frames are replayed (relative to the working
    /// directory, as `detector.weights`); its `[detector.train] frame_stride` and held-out
    /// split pick the frames, so they are pretraining frames, not its held-out ones.
    pub replay_config: std::path::PathBuf,
    /// The experiment's ladder (DESIGN.md §7): epochs of centralised fine-tuning of w⁰ on the
    /// perfect-FL label set of all vehicles pooled, one one-cycle AdamW schedule peaking at
    /// `lr` — what those frames can give at all, against FL's fixed budget; 0 skips the rung.
    /// 30: the training loss had flattened on config/crossroad_val.toml (config/crossroad.toml).
    /// Offline experiment only.
    pub centralised_epochs: u32,
    /// The ladder's oracle: a detector trained with truth in the fleet's domain (on a scenario
    /// seed used neither for validation nor test). Absent, or the file missing: the oracle rung
    /// is reported as absent. Offline experiment only.
    pub oracle_weights: Option<std::path::PathBuf>,
    /// Live FL: after the run, off the deadline path, score the test-phase frames again with
    /// w⁰ (`[detector] weights`) on re-created clouds, so the report gives g − w⁰ on the same
    /// frames (invs-realtime's shadow pass). Runtime only; false skips it.
    pub shadow_w0: bool,
    pub seed: u64,
    /// Multi-edge runs (`invs-runtime multihost --edges N` sets it): the edge's rounds take
    /// part in the cloud's, uploading its g and the round's samples to the cloud.
    pub cloud: bool,
    /// With `cloud`: a cloud round after every this many edge rounds (and after the last), whose
    /// model the edge broadcasts as g.
    pub cloud_every_rounds: u32,
    /// With `cloud`: the edge waits this long for the cloud's model, then keeps its own; the
    /// cloud closes a round this long after its first upload, with the edges that answered.
    pub cloud_timeout_s: f64,
}

impl Default for LearningConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            rounds: 5,
            local_epochs: 2,
            aggregator: AggregatorKind::Fedavg,
            trim_fraction: 0.2,
            fedprox_mu: 0.0,
            min_clients: 3,
            round_timeout_s: 60.0,
            accept_failures: true,
            max_update_norm: 100.0,
            max_update_norm_ratio: 4.0,
            kd_mode: KdMode::Edfl,
            teacher_scope: TeacherScope::Own,
            teacher_min_points: 5,
            kd_min_points: 5,
            kd_margin_m: 0.2,
            kd_min_score: 0.3,
            kd_confident_score: 0.3,
            kd_ignore_uncertain: false,
            kd_refine: false,
            kd_refine_reorient: false,
            kd_refine_link_m: 0.6,
            kd_refine_search_m: [4.0, 1.0],
            kd_refine_max_size_m: [12.0, 3.0, 4.2],
            kd_discover: false,
            kd_discover_min_height_m: 2.5,
            kd_discover_ignore: false,
            kd_region_x_m: [0.0, 80.0],
            kd_region_y_m: [-40.0, 40.0],
            student_l2_threshold: 0.5,
            students_only: true,
            kd_relabel: KdRelabel::Once,
            train_every_nth_frame: 3,
            train_frames_end: 510,
            lr: 1e-4,
            lr_final: 1e-6,
            replay_samples: 0,
            replay_config: "config/pretrain.toml".into(),
            centralised_epochs: 30,
            oracle_weights: None,
            shadow_w0: true,
            seed: 7,
            cloud: false,
            cloud_every_rounds: 1,
            cloud_timeout_s: 120.0,
        }
    }
}

impl LearningConfig {
    /// Whether frame `frame` is kept for training (every n-th frame before `train_frames_end`).
    pub fn is_training_frame(&self, frame: u32) -> bool {
        frame < self.train_frames_end && frame.is_multiple_of(self.train_every_nth_frame.max(1))
    }

    /// Learning rate for 0-based `round`: `lr` at round 0, `lr_final` at the last round,
    /// geometric in between.
    pub fn lr_for_round(&self, round: u32) -> f32 {
        if self.rounds <= 1 {
            return self.lr;
        }
        let t = (round.min(self.rounds - 1)) as f64 / (self.rounds - 1) as f64;
        let (a, b) = (self.lr as f64, self.lr_final as f64);
        (a * (b / a).powf(t)) as f32
    }

    /// With `cloud`: whether 0-based edge round `round` ends with a cloud round (every
    /// `cloud_every_rounds`-th, and the last, so the test phase runs on the cloud's model).
    pub fn is_cloud_round(&self, round: u32) -> bool {
        self.cloud
            && ((round + 1).is_multiple_of(self.cloud_every_rounds.max(1))
                || round + 1 >= self.rounds)
    }

    /// The aggregation rule with its parameter.
    pub fn aggregator(&self) -> crate::Aggregator {
        match self.aggregator {
            AggregatorKind::Fedavg => crate::Aggregator::FedAvg,
            AggregatorKind::Median => crate::Aggregator::Median,
            AggregatorKind::TrimmedMean => crate::Aggregator::TrimmedMean {
                trim_fraction: self.trim_fraction,
            },
        }
    }

    /// The update-validation bounds.
    pub fn validation(&self) -> crate::ValidationConfig {
        crate::ValidationConfig {
            max_update_norm: self.max_update_norm,
            max_update_norm_ratio: self.max_update_norm_ratio,
        }
    }

    /// The round policy (minimum clients, failures).
    pub fn round_policy(&self) -> crate::RoundPolicy {
        crate::RoundPolicy {
            min_clients: self.min_clients as usize,
            accept_failures: self.accept_failures,
            round_timeout: std::time::Duration::from_secs_f64(self.round_timeout_s),
        }
    }

    /// The EDFL label parameters.
    pub fn edfl(&self) -> crate::EdflParams {
        crate::EdflParams {
            min_points: self.kd_min_points,
            margin_m: self.kd_margin_m,
            region: self.region(),
            min_score: self.kd_min_score,
            confident_score: self.kd_confident_score,
            ignore_uncertain: self.kd_ignore_uncertain,
        }
    }

    /// The label refinement's parameters for a sensor whose horizontal field of view is
    /// centred on `fov_center_deg` and `fov_deg` wide; `None` when `kd_refine` is off.
    pub fn refine(&self, fov_center_deg: f64, fov_deg: f64) -> Option<crate::RefineParams> {
        self.kd_refine.then(|| crate::RefineParams {
            fov_center_rad: fov_center_deg.to_radians() as f32,
            fov_half_rad: (0.5 * fov_deg).to_radians() as f32,
            link_m: self.kd_refine_link_m,
            search_length_m: self.kd_refine_search_m[0],
            search_width_m: self.kd_refine_search_m[1],
            max_size_m: self.kd_refine_max_size_m,
            reorient: self.kd_refine_reorient,
            ..crate::RefineParams::default()
        })
    }

    /// The label discovery's parameters (sizes and link shared with the refinement); `None`
    /// when `kd_discover` is off.
    pub fn discover(&self, fov_center_deg: f64, fov_deg: f64) -> Option<crate::DiscoverParams> {
        self.kd_discover.then(|| crate::DiscoverParams {
            link_m: self.kd_refine_link_m,
            min_height_m: self.kd_discover_min_height_m,
            max_size_m: self.kd_refine_max_size_m,
            ignore_rejected: self.kd_discover_ignore,
            fov_center_rad: fov_center_deg.to_radians() as f32,
            fov_half_rad: (0.5 * fov_deg).to_radians() as f32,
            ..crate::DiscoverParams::default()
        })
    }

    /// The perfect-FL teacher parameters.
    pub fn teacher(&self) -> crate::TeacherParams {
        crate::TeacherParams {
            scope: self.teacher_scope,
            min_points: self.teacher_min_points,
            region: self.region(),
            ignore_few_points: self.kd_ignore_uncertain,
        }
    }

    pub fn region(&self) -> crate::DetectionRegion {
        crate::DetectionRegion {
            x_m: self.kd_region_x_m,
            y_m: self.kd_region_y_m,
        }
    }
}

fn check_interval(s: &str, field: &str, v: [f32; 2], lo: f32, hi: f32) -> Result<(), FieldError> {
    check_range(s, field, v[0], lo, hi)?;
    check_range(s, field, v[1], lo, hi)?;
    if v[0] >= v[1] {
        return Err(FieldError::new(
            join(s, field),
            format!("[{}, {}] must be an increasing interval", v[0], v[1]),
        ));
    }
    Ok(())
}

impl Validate for LearningConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "rounds", self.rounds, 1, 10_000)?;
        check_range(s, "local_epochs", self.local_epochs, 1, 10_000)?;
        // < 0.5 so at least one value per coordinate survives the trim.
        check_range(s, "trim_fraction", self.trim_fraction, 0.0, 0.499)?;
        check_range(s, "fedprox_mu", self.fedprox_mu, 0.0, 1e6)?;
        check_range(s, "min_clients", self.min_clients, 1, 100_000)?;
        check_positive(s, "round_timeout_s", self.round_timeout_s)?;
        check_range(s, "round_timeout_s", self.round_timeout_s, 1e-3, 86_400.0)?;
        check_range(s, "cloud_every_rounds", self.cloud_every_rounds, 1, 10_000)?;
        check_positive(s, "cloud_timeout_s", self.cloud_timeout_s)?;
        check_range(s, "cloud_timeout_s", self.cloud_timeout_s, 1e-3, 86_400.0)?;
        check_positive(s, "max_update_norm", self.max_update_norm as f64)?;
        if self.max_update_norm_ratio != 0.0 {
            check_range(
                s,
                "max_update_norm_ratio",
                self.max_update_norm_ratio,
                1.0,
                1e9,
            )?;
        }
        check_range(
            s,
            "teacher_min_points",
            self.teacher_min_points,
            0,
            1_000_000,
        )?;
        check_range(s, "kd_min_points", self.kd_min_points, 0, 1_000_000)?;
        check_range(s, "kd_margin_m", self.kd_margin_m, 0.0, 10.0)?;
        check_range(s, "kd_min_score", self.kd_min_score, 0.0, 1.0)?;
        check_range(s, "kd_confident_score", self.kd_confident_score, 0.0, 1.0)?;
        check_against(
            s,
            "kd_confident_score",
            self.kd_confident_score,
            "kd_min_score",
            self.kd_min_score,
            false,
        )?;
        check_range(s, "kd_refine_link_m", self.kd_refine_link_m, 0.05, 5.0)?;
        check_range(
            s,
            "kd_refine_search_m",
            self.kd_refine_search_m[0],
            0.0,
            50.0,
        )?;
        check_range(
            s,
            "kd_refine_search_m",
            self.kd_refine_search_m[1],
            0.0,
            50.0,
        )?;
        for v in self.kd_refine_max_size_m {
            check_range(s, "kd_refine_max_size_m", v, 0.1, 100.0)?;
        }
        check_range(
            s,
            "kd_discover_min_height_m",
            self.kd_discover_min_height_m,
            0.5,
            100.0,
        )?;
        check_against(
            s,
            "kd_discover_min_height_m",
            self.kd_discover_min_height_m,
            "kd_refine_max_size_m",
            self.kd_refine_max_size_m[2],
            true,
        )?;
        if self.kd_discover_ignore && !self.kd_discover {
            return Err(FieldError::new(
                join(s, "kd_discover_ignore"),
                "leaves out what the label discovery refuses, so it needs kd_discover = true"
                    .to_string(),
            ));
        }
        check_interval(s, "kd_region_x_m", self.kd_region_x_m, -1000.0, 1000.0)?;
        check_interval(s, "kd_region_y_m", self.kd_region_y_m, -1000.0, 1000.0)?;
        check_range(
            s,
            "student_l2_threshold",
            self.student_l2_threshold,
            0.0,
            1e3,
        )?;
        check_range(
            s,
            "train_every_nth_frame",
            self.train_every_nth_frame,
            1,
            1_000_000,
        )?;
        check_range(s, "train_frames_end", self.train_frames_end, 1, u32::MAX)?;
        check_range(s, "lr", self.lr, 1e-12, 10.0)?;
        check_range(s, "lr_final", self.lr_final, 1e-12, self.lr)?;
        check_range(s, "replay_samples", self.replay_samples, 0, 100_000)?;
        check_range(s, "centralised_epochs", self.centralised_epochs, 0, 10_000)?;
        if self.replay_samples > 0 && self.replay_config.as_os_str().is_empty() {
            return Err(FieldError::new(
                join(s, "replay_config"),
                "replay_samples > 0 needs a scenario file to replay".to_string(),
            ));
        }
        if self.replay_samples > 0 && self.enabled {
            return Err(FieldError::new(
                join(s, "replay_samples"),
                "source-data replay runs in `invs-runtime experiment` only; live FL \
                 (`enabled = true`) needs replay_samples = 0"
                    .to_string(),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cloud_rounds_come_every_r_edge_rounds_and_after_the_last() {
        let c = LearningConfig {
            cloud: true,
            rounds: 5,
            cloud_every_rounds: 2,
            ..LearningConfig::default()
        };
        let at: Vec<u32> = (0..5).filter(|&r| c.is_cloud_round(r)).collect();
        assert_eq!(at, [1, 3, 4]);
        let off = LearningConfig {
            cloud: false,
            ..c.clone()
        };
        assert!((0..5).all(|r| !off.is_cloud_round(r)));
    }

    #[test]
    fn defaults_validate() {
        assert!(LearningConfig::default().validate("learning").is_ok());
    }

    #[test]
    fn bad_values_name_the_field() {
        type Mutation = Box<dyn Fn(&mut LearningConfig)>;
        let cases: Vec<(&str, Mutation)> = vec![
            ("learning.rounds", Box::new(|c| c.rounds = 0)),
            ("learning.local_epochs", Box::new(|c| c.local_epochs = 0)),
            (
                "learning.trim_fraction",
                Box::new(|c| c.trim_fraction = 0.5),
            ),
            ("learning.fedprox_mu", Box::new(|c| c.fedprox_mu = -1.0)),
            ("learning.min_clients", Box::new(|c| c.min_clients = 0)),
            (
                "learning.round_timeout_s",
                Box::new(|c| c.round_timeout_s = f64::NAN),
            ),
            (
                "learning.cloud_every_rounds",
                Box::new(|c| c.cloud_every_rounds = 0),
            ),
            (
                "learning.cloud_timeout_s",
                Box::new(|c| c.cloud_timeout_s = f64::NAN),
            ),
            (
                "learning.max_update_norm",
                Box::new(|c| c.max_update_norm = 0.0),
            ),
            (
                "learning.max_update_norm_ratio",
                Box::new(|c| c.max_update_norm_ratio = 0.5),
            ),
            ("learning.kd_margin_m", Box::new(|c| c.kd_margin_m = -0.1)),
            ("learning.kd_min_score", Box::new(|c| c.kd_min_score = 1.5)),
            (
                "learning.kd_refine_link_m",
                Box::new(|c| c.kd_refine_link_m = f32::NAN),
            ),
            (
                "learning.kd_refine_search_m",
                Box::new(|c| c.kd_refine_search_m = [-1.0, 1.0]),
            ),
            (
                "learning.kd_refine_max_size_m",
                Box::new(|c| c.kd_refine_max_size_m = [12.0, 0.0, 4.2]),
            ),
            (
                "learning.kd_discover_min_height_m",
                Box::new(|c| c.kd_discover_min_height_m = 5.0),
            ),
            (
                "learning.kd_discover_ignore",
                Box::new(|c| c.kd_discover_ignore = true),
            ),
            (
                "learning.kd_region_x_m",
                Box::new(|c| c.kd_region_x_m = [80.0, 0.0]),
            ),
            (
                "learning.kd_region_y_m",
                Box::new(|c| c.kd_region_y_m = [f32::NAN, 1.0]),
            ),
            (
                "learning.student_l2_threshold",
                Box::new(|c| c.student_l2_threshold = -1.0),
            ),
            (
                "learning.train_every_nth_frame",
                Box::new(|c| c.train_every_nth_frame = 0),
            ),
            (
                "learning.train_frames_end",
                Box::new(|c| c.train_frames_end = 0),
            ),
            ("learning.lr", Box::new(|c| c.lr = 0.0)),
            ("learning.lr_final", Box::new(|c| c.lr_final = 1.0)),
            (
                "learning.replay_samples",
                Box::new(|c| c.replay_samples = 200_000),
            ),
            (
                "learning.centralised_epochs",
                Box::new(|c| c.centralised_epochs = 20_000),
            ),
            (
                "learning.replay_config",
                Box::new(|c| {
                    c.replay_samples = 10;
                    c.replay_config = "".into();
                }),
            ),
            (
                "learning.replay_samples",
                Box::new(|c| {
                    c.replay_samples = 10;
                    c.enabled = true;
                }),
            ),
        ];
        for (path, mutate) in cases {
            let mut c = LearningConfig::default();
            mutate(&mut c);
            let e = c.validate("learning").unwrap_err();
            assert_eq!(e.path, path, "{e}");
        }
    }

    #[test]
    fn toml_round_trip_and_unknown_keys() {
        let c: LearningConfig = toml::from_str(
            "enabled = true\naggregator = \"trimmed_mean\"\nkd_mode = \"perfect\"\n\
             teacher_scope = \"fleet\"\nkd_region_x_m = [0.0, 70.4]\n",
        )
        .unwrap();
        assert!(c.enabled);
        assert_eq!(c.aggregator, AggregatorKind::TrimmedMean);
        assert_eq!(c.kd_mode, KdMode::Perfect);
        assert_eq!(c.teacher_scope, TeacherScope::Fleet);
        assert_eq!(c.kd_region_x_m, [0.0, 70.4]);
        assert_eq!(c.rounds, 5);
        assert_eq!(c.oracle_weights, None);
        assert!(c.shadow_w0, "the shadow pass is on by default");
        assert!(
            !toml::from_str::<LearningConfig>("shadow_w0 = false\n")
                .unwrap()
                .shadow_w0
        );
        let c: LearningConfig =
            toml::from_str("oracle_weights = \"weights/oracle.safetensors\"\n").unwrap();
        assert_eq!(
            c.oracle_weights.as_deref(),
            Some(std::path::Path::new("weights/oracle.safetensors"))
        );
        let e = toml::from_str::<LearningConfig>("round = 3\n").unwrap_err();
        assert!(e.to_string().contains("round"), "{e}");
        let e = toml::from_str::<LearningConfig>("aggregator = \"krum\"\n").unwrap_err();
        assert!(e.to_string().contains("krum"), "{e}");
    }

    #[test]
    fn schedule_and_lr() {
        let c = LearningConfig::default();
        let frames: Vec<u32> = (0..1010).filter(|&f| c.is_training_frame(f)).collect();
        assert_eq!(frames.len(), 170);
        assert_eq!(frames[0], 0);
        assert_eq!(*frames.last().unwrap(), 507);
        assert!((c.lr_for_round(0) - 1e-4).abs() < 1e-10);
        assert!((c.lr_for_round(4) - 1e-6).abs() < 1e-11);
        assert!((c.lr_for_round(2) - 1e-5).abs() < 1e-10);
    }
}
