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
    /// model → body type → how many of the objects the vehicle itself sees its own maps cover
    /// (absent in results.json written before it).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub detector_recall_by_kind: crate::score::RecallByModel,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::fixture;

    /// Every section present, so every field goes through serde.
    fn full() -> Results {
        let mut r = fixture::results();
        r.run.notes = Some("chosen on seed 4242".into());
        r.run.replay_samples = 8;
        r.run.replay_config = "config/kitti.toml".into();
        r.fusion_on_perfect_fl = Scheme::FUSION_METHODS
            .iter()
            .map(|k| (k.on_perfect_fl_key(), fixture::ap(0.61, 0.43)))
            .collect();
        r.detector_own_visible = ["pretrained", "perfect_fl", "edfl"]
            .iter()
            .map(|k| (k.to_string(), fixture::ap(0.7, 0.6)))
            .collect();
        r.ladder = Some(crate::ladder::Ladder::default());
        r
    }

    /// Written, read back and written again, byte for byte. The fixture's numbers have a few
    /// decimals: serde_json (without `float_roundtrip`) may read a 17-digit one back an ulp off,
    /// which is why `--replot` never writes results.json.
    #[test]
    fn serde_round_trip_is_byte_identical() {
        let r = full();
        let json = serde_json::to_string_pretty(&r).unwrap();
        let back: Results = serde_json::from_str(&json).unwrap();
        assert_eq!(back, r);
        assert_eq!(serde_json::to_string_pretty(&back).unwrap(), json);
    }

    #[test]
    fn keys_are_spelled_as_published() {
        let v = serde_json::to_value(fixture::results()).unwrap();
        let cell = &v["schemes"]["no_fusion"];
        // A vehicle's cell has no bins; "all" has both views' bins, by bin name.
        assert!(cell["1"].get("bins").is_none(), "{}", cell["1"]);
        assert!(cell["1"].get("3d_r40").is_some());
        let bins = cell["all"]["bins"].as_object().unwrap();
        let names: Vec<&str> = Bin::BREAKDOWN.iter().map(|b| b.name()).collect();
        let mut sorted = names.clone();
        sorted.sort_unstable();
        assert_eq!(bins.keys().map(String::as_str).collect::<Vec<_>>(), sorted);
        assert!(cell["all"]["bins_bev"].is_object());
        // Absent sections are left out, not written as null.
        assert!(v.get("ladder").is_none());
        assert!(v["run"].get("notes").is_none());
    }

    /// A results.json from before the later sections and fields still reads, with them empty.
    #[test]
    fn an_older_results_json_reads_with_defaults() {
        let mut v = serde_json::to_value(full()).unwrap();
        let top = v.as_object_mut().unwrap();
        for k in [
            "fusion_diagnostics",
            "fusion_on_perfect_fl",
            "ceiling",
            "detector_own_visible",
            "jackknife",
            "robustness",
            "ladder",
        ] {
            assert!(top.remove(k).is_some(), "{k}");
        }
        let run = top["run"].as_object_mut().unwrap();
        for k in ["replay_samples", "replay_config", "fusion", "notes"] {
            assert!(run.remove(k).is_some(), "{k}");
        }
        run["timings"].as_object_mut().unwrap().remove("replay_s");
        let r: Results = serde_json::from_value(v).unwrap();
        assert_eq!(r.fusion_diagnostics, FusionDiagnostics::default());
        assert!(r.fusion_on_perfect_fl.is_empty() && r.detector_own_visible.is_empty());
        assert!(r.ceiling.is_none() && r.jackknife.is_none() && r.ladder.is_none());
        assert_eq!((r.run.replay_samples, r.run.timings.replay_s), (0, 0.0));
        assert_eq!(r.run.notes, None);
        assert_eq!(r.schemes, fixture::results().schemes);
    }

    #[test]
    fn lookups_are_in_points_and_none_without_a_cell() {
        let r = fixture::results();
        assert_eq!(r.vehicles(), ["1", "2", "all"]);
        let edfl = r.ap(Scheme::Edfl, "all", false).unwrap();
        assert!((edfl - 35.0).abs() < 1e-9, "{edfl}");
        assert_eq!(r.ap(Scheme::EdflFusion, "2", true), None);
        assert_eq!(r.ap(Scheme::Edfl, "3", true), None);
        let lr = r.bin(Scheme::EdflFusion, "LR", true).unwrap();
        assert!((lr - 41.0).abs() < 1e-9, "{lr}");
        assert_eq!(r.bin(Scheme::Edfl, "XX", true), None);
    }

    #[test]
    fn with_bins_names_the_bins_in_breakdown_order() {
        let bins: Vec<ApPair> = (0..Bin::BREAKDOWN.len())
            .map(|i| fixture::ap(i as f64 / 10.0, i as f64 / 100.0))
            .collect();
        let e = SchemeEntry::with_bins(fixture::ap(0.5, 0.4), &bins);
        let (d3, bev) = (e.bins.unwrap(), e.bins_bev.unwrap());
        for (i, b) in Bin::BREAKDOWN.iter().enumerate() {
            assert_eq!(d3[b.name()], Some(i as f64 / 100.0), "{}", b.name());
            assert_eq!(bev[b.name()], Some(i as f64 / 10.0), "{}", b.name());
        }
    }

    #[test]
    fn ordinals() {
        let got: Vec<String> = [1, 2, 3, 4, 11, 12, 13, 21, 22, 23, 101, 111]
            .map(ordinal)
            .into();
        assert_eq!(
            got,
            [
                "frame", "2nd", "3rd", "4th", "11th", "12th", "13th", "21st", "22nd", "23rd",
                "101st", "111th"
            ]
        );
    }
}
