//! The results model: the serde structs of `results.json`, built from what the experiment
//! measured and read back by `experiment --replot` (fields added later carry
//! `#[serde(default)]` so older files still read).

use crate::data::TestFrame;
use crate::fl::{FlOutcome, FlSpec, Poison, RoundSummary};
use crate::labels::LabelReport;
use crate::scheme::Scheme;
use crate::score::{ApPair, FusionDiagnostics};
use invs_eval::Bin;
use invs_learning::Aggregator;
use invs_scenario::Config;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// One scheme × vehicle cell of `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SchemeEntry {
    pub bev_r40: Option<f64>,
    #[serde(rename = "3d_r40")]
    pub three_d_r40: Option<f64>,
    /// Only for "all": AP_3D (R40, IoU 0.7) per bin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bins: Option<BTreeMap<String, Option<f64>>>,
    /// Only for "all": AP_BEV (R40, IoU 0.7) per bin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bins_bev: Option<BTreeMap<String, Option<f64>>>,
    pub num_gt: usize,
    pub num_det: usize,
    pub tp_bev: usize,
    pub tp_3d: usize,
}

impl SchemeEntry {
    pub fn plain(a: ApPair) -> Self {
        Self {
            bev_r40: a.bev_r40,
            three_d_r40: a.three_d_r40,
            bins: None,
            bins_bev: None,
            num_gt: a.num_gt,
            num_det: a.num_det,
            tp_bev: a.tp_bev,
            tp_3d: a.tp_3d,
        }
    }

    pub fn with_bins(a: ApPair, bins: &[ApPair]) -> Self {
        let mut e = Self::plain(a);
        let names = Bin::BREAKDOWN.iter().map(|b| b.name().to_string());
        e.bins = Some(
            names
                .clone()
                .zip(bins.iter().map(|b| b.three_d_r40))
                .collect(),
        );
        e.bins_bev = Some(names.zip(bins.iter().map(|b| b.bev_r40)).collect());
        e
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Simulating frames 0..train_end and detecting the training frames (pretrained model).
    pub train_frames_s: f64,
    pub labels_s: f64,
    /// Simulating the replayed scenario's frames (`[learning] replay_samples`; 0 without), before
    /// the training frames.
    #[serde(default)]
    pub replay_s: f64,
    /// All FL runs (in parallel).
    pub fl_s: f64,
    /// Simulating and detecting the test frames with every model.
    pub test_frames_s: f64,
    /// Fusion and AP (and the robustness sweeps).
    pub score_s: f64,
    pub total_s: f64,
}

/// What was run, for the record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    pub config: String,
    pub scenario: String,
    pub seed: u64,
    pub intelligent_vehicles: u32,
    pub ordinary_vehicles: u32,
    pub frames: u32,
    pub train_frames: String,
    pub training_frames_per_vehicle: usize,
    pub test_frames: String,
    pub rounds: u32,
    pub local_epochs: u32,
    pub lr: f32,
    pub lr_final: f32,
    pub batch_size: u32,
    pub aggregator: String,
    pub kd_min_points: u32,
    pub kd_margin_m: f32,
    pub kd_min_score: f32,
    pub students_only: bool,
    /// Labelled frames of `replay_config` each client also trains on (0: none).
    #[serde(default)]
    pub replay_samples: u32,
    #[serde(default)]
    pub replay_config: String,
    pub detector_weights: String,
    /// The fusion settings the three methods ran with (a one-line summary).
    #[serde(default)]
    pub fusion: String,
    /// Markdown from `experiment --notes FILE`: what was chosen on validation, and how.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub notes: Option<String>,
    pub detector_parameters: usize,
    pub score_threshold: f32,
    pub threads: usize,
    pub timings: Timings,
}

/// One line on how the maps were fused (DESIGN.md §6).
fn fusion_summary(f: &invs_fusion::FusionConfig) -> String {
    let gate = if f.average_min_iou > 0.0 {
        format!(
            "over the members with {} IoU ≥ {} to the most confident one",
            f.average_gate.name(),
            f.average_min_iou
        )
    } else {
        "over every member".to_string()
    };
    format!(
        "DBSCAN on the {:?} distance (eps {}, min_samples {}); three-stage: score-weighted average \
         {gate}, score rule {:?}; pruning at 3D IoU > {}",
        f.association, f.eps_m, f.min_samples, f.score_rule, f.prune_iou
    )
    .to_lowercase()
}

impl RunInfo {
    pub fn new(
        cfg: &Config,
        opts: &crate::Options,
        detector_parameters: usize,
        n_train: usize,
        test: &[TestFrame],
        timings: Timings,
    ) -> Self {
        let l = &cfg.learning;
        Self {
            config: opts.config_path.clone(),
            scenario: cfg.scenario.name.clone(),
            seed: cfg.scenario.seed,
            intelligent_vehicles: cfg.traffic.intelligent_vehicles,
            ordinary_vehicles: cfg.traffic.ordinary_vehicles,
            frames: cfg.scenario.frames,
            train_frames: format!(
                "every {} of 0-{}",
                ordinal(l.train_every_nth_frame),
                l.train_frames_end.saturating_sub(1)
            ),
            training_frames_per_vehicle: n_train,
            test_frames: format!(
                "{}-{} ({} frames)",
                test.first().map_or(0, |t| t.frame),
                test.last().map_or(0, |t| t.frame),
                test.len()
            ),
            rounds: l.rounds,
            local_epochs: l.local_epochs,
            lr: l.lr,
            lr_final: l.lr_final,
            batch_size: cfg.detector.train.batch_size,
            aggregator: format!("{:?}", l.aggregator).to_lowercase(),
            kd_min_points: l.kd_min_points,
            kd_margin_m: l.kd_margin_m,
            kd_min_score: l.kd_min_score,
            students_only: l.students_only,
            replay_samples: l.replay_samples,
            replay_config: l.replay_config.display().to_string(),
            detector_weights: cfg.detector.weights.display().to_string(),
            fusion: fusion_summary(&cfg.fusion),
            notes: opts.notes.clone(),
            detector_parameters,
            score_threshold: cfg.detector.score_threshold,
            threads: opts.threads,
            timings,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FlReport {
    pub samples_per_client: Vec<u64>,
    pub train_s: f64,
    pub rounds: Vec<RoundSummary>,
}

impl From<&FlOutcome> for FlReport {
    fn from(o: &FlOutcome) -> Self {
        Self {
            samples_per_client: o.samples_per_client.clone(),
            train_s: o.train_s,
            rounds: o.rounds.clone(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoisonResult {
    pub run: String,
    pub poison: String,
    pub aggregator: String,
    /// Uploads of the poisoned vehicle refused, over all rounds.
    pub poisoned_rejected: usize,
    pub rounds: usize,
    /// First refusal reason of the poisoned vehicle, if any.
    pub reason: Option<String>,
    /// The FL model's own maps, all vehicles.
    pub own_all: ApPair,
    /// Three-stage fusion of the FL models' maps, all vehicles.
    pub fused_all: ApPair,
    /// AP points (×100) against the clean EDFL run: own BEV, own 3D, fused BEV, fused 3D.
    pub delta_points: [f64; 4],
    pub within_1_point: bool,
}

fn pts(a: Option<f64>, b: Option<f64>) -> f64 {
    100.0 * (a.unwrap_or(0.0) - b.unwrap_or(0.0))
}

impl PoisonResult {
    pub fn new(
        spec: &FlSpec,
        o: &FlOutcome,
        own_all: ApPair,
        fused_all: ApPair,
        clean_own: ApPair,
        clean_fused: ApPair,
    ) -> Self {
        let pv = spec.poison.map_or(0, |(v, _)| v as u32 + 1);
        let rejected: Vec<&String> = o
            .rounds
            .iter()
            .flat_map(|r| r.rejected.iter().filter(|(c, _)| *c == pv).map(|(_, w)| w))
            .collect();
        let delta_points = [
            pts(own_all.bev_r40, clean_own.bev_r40),
            pts(own_all.three_d_r40, clean_own.three_d_r40),
            pts(fused_all.bev_r40, clean_fused.bev_r40),
            pts(fused_all.three_d_r40, clean_fused.three_d_r40),
        ];
        Self {
            run: spec.name.clone(),
            poison: match spec.poison.map(|(_, p)| p) {
                Some(Poison::Nan) => "NaN (every 1000th value)".into(),
                Some(Poison::Scale(s)) => format!("scaled x{s}"),
                None => "none".into(),
            },
            aggregator: match spec.aggregator {
                Aggregator::FedAvg => format!(
                    "fedavg, norm bound {} / {}x median",
                    spec.validation.max_update_norm, spec.validation.max_update_norm_ratio
                ),
                Aggregator::Median => "coordinate median, no norm bound".into(),
                Aggregator::TrimmedMean { trim_fraction } => {
                    format!("trimmed mean {trim_fraction}")
                }
            },
            poisoned_rejected: rejected.len(),
            rounds: o.rounds.len(),
            reason: rejected.first().map(|s| s.to_string()),
            own_all,
            fused_all,
            within_1_point: delta_points.iter().all(|d| d.abs() <= 1.0),
            delta_points,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NoiseSweep {
    /// σ in metres (x, y) and degrees (yaw) at once.
    pub sigmas: Vec<f64>,
    /// Method → "all" AP at each σ (pretrained maps).
    pub methods: BTreeMap<String, Vec<ApPair>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Robustness {
    /// 1-based.
    pub poison_vehicle: u32,
    pub poison: Vec<PoisonResult>,
    pub noise: NoiseSweep,
}

/// The oracle detector's maps (see `ceiling` in the experiment).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ceiling {
    pub own: ApPair,
    pub three_stage: ApPair,
}

/// Everything the experiment measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// scheme → vehicle ("1".., "all") → AP.
    pub schemes: BTreeMap<String, BTreeMap<String, SchemeEntry>>,
    pub run: RunInfo,
    pub labels: LabelReport,
    /// Pretrained maps: how the three fusion methods' boxes fit the truth per cluster.
    #[serde(default)]
    pub fusion_diagnostics: FusionDiagnostics,
    /// The three fusion methods on the perfect-FL maps, all vehicles (not in the paper).
    #[serde(default)]
    pub fusion_on_perfect_fl: BTreeMap<String, ApPair>,
    /// The oracle's own and fused maps: the most these definitions allow.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ceiling: Option<Ceiling>,
    /// Each model's own maps against the objects the vehicle itself sees (≥ 5 own points):
    /// whether FL made the detector better, apart from what only the fleet sees.
    #[serde(default)]
    pub detector_own_visible: BTreeMap<String, ApPair>,
    /// The claims' differences with their block-jackknife intervals over test frames.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jackknife: Option<crate::jackknife::Jackknife>,
    pub fl: BTreeMap<String, FlReport>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robustness: Option<Robustness>,
    /// Source only · EDFL · perfect FL · centralised fine-tuning · oracle, with the closed gap
    /// and FL efficiency (absent in results.json written before the ladder).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ladder: Option<crate::ladder::Ladder>,
}

impl Results {
    pub(super) fn cell(&self, scheme: Scheme, vehicle: &str) -> Option<&SchemeEntry> {
        self.schemes.get(scheme.key()).and_then(|m| m.get(vehicle))
    }

    /// AP ×100 (None when the cell does not exist or has no truth).
    pub(super) fn ap(&self, scheme: Scheme, vehicle: &str, three_d: bool) -> Option<f64> {
        self.cell(scheme, vehicle)
            .and_then(|e| if three_d { e.three_d_r40 } else { e.bev_r40 })
            .map(|v| 100.0 * v)
    }

    pub(super) fn bin(&self, scheme: Scheme, bin: &str, three_d: bool) -> Option<f64> {
        self.cell(scheme, "all")
            .and_then(|e| {
                if three_d {
                    e.bins.as_ref()
                } else {
                    e.bins_bev.as_ref()
                }
            })
            .and_then(|b| b.get(bin).copied().flatten())
            .map(|v| 100.0 * v)
    }

    pub(super) fn vehicles(&self) -> Vec<String> {
        let mut v: Vec<String> = (1..=self.run.intelligent_vehicles)
            .map(|k| k.to_string())
            .collect();
        v.push("all".into());
        v
    }
}

/// "frame", "2nd", "3rd", "4th", … (for "every N-th frame").
fn ordinal(n: u32) -> String {
    match (n, n % 10, n % 100) {
        (1, _, _) => "frame".into(),
        (_, _, 11..=13) => format!("{n}th"),
        (_, 1, _) => format!("{n}st"),
        (_, 2, _) => format!("{n}nd"),
        (_, 3, _) => format!("{n}rd"),
        _ => format!("{n}th"),
    }
}
