//! `results.json`, `results.md` (tables and the paper's claims checked against the numbers)
//! and the figures, all from [`Results`] so they can be regenerated from the JSON.

use super::data::TestFrame;
use super::fl::{FlOutcome, FlSpec, Poison, RoundSummary};
use super::labels::LabelReport;
use super::plot;
use super::scheme::Scheme::{self, *};
use super::score::{ApPair, FusionDiagnostics};
use anyhow::Context;
use invs_eval::Bin;
use invs_learning::Aggregator;
use invs_scenario::Config;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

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
        opts: &super::Options,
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

/// Everything the experiment measured.
/// The oracle detector's maps (see `ceiling` in the experiment).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ceiling {
    pub own: ApPair,
    pub three_stage: ApPair,
}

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
    fn cell(&self, scheme: Scheme, vehicle: &str) -> Option<&SchemeEntry> {
        self.schemes.get(scheme.key()).and_then(|m| m.get(vehicle))
    }

    /// AP ×100 (None when the cell does not exist or has no truth).
    fn ap(&self, scheme: Scheme, vehicle: &str, three_d: bool) -> Option<f64> {
        self.cell(scheme, vehicle)
            .and_then(|e| if three_d { e.three_d_r40 } else { e.bev_r40 })
            .map(|v| 100.0 * v)
    }

    fn bin(&self, scheme: Scheme, bin: &str, three_d: bool) -> Option<f64> {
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

    fn vehicles(&self) -> Vec<String> {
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

fn f1(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.1}"))
}

fn verdict(b: bool) -> &'static str {
    if b { "**holds**" } else { "**does not hold**" }
}

/// Writes `results.json`, `results.md`, `ap_by_vehicle.png`, `bins_radar.png` (and
/// `pose_noise.png` with robustness) into `dir`.
pub fn write_all(r: &Results, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let json = serde_json::to_string_pretty(r)?;
    let p = dir.join("results.json");
    std::fs::write(&p, json + "\n").with_context(|| format!("writing {}", p.display()))?;
    write_report(r, dir)
}

/// `results.md` and the figures only: `experiment --replot` leaves results.json as the run
/// wrote it (read back and written again, a float's last digit can change).
pub fn write_report(r: &Results, dir: &Path) -> anyhow::Result<()> {
    let p = dir.join("results.md");
    std::fs::write(&p, markdown(r)).with_context(|| format!("writing {}", p.display()))?;
    write_plots(r, dir)
}

pub fn write_plots(r: &Results, dir: &Path) -> anyhow::Result<()> {
    let names: Vec<&str> = Scheme::ALL.iter().map(|s| s.label()).collect();
    let vehicles = r.vehicles();
    let groups: Vec<String> = vehicles
        .iter()
        .map(|v| {
            if v == "all" {
                "all".into()
            } else {
                format!("vehicle {v}")
            }
        })
        .collect();
    let series = |three_d: bool| -> Vec<Vec<Option<f64>>> {
        Scheme::ALL
            .iter()
            .map(|&key| {
                vehicles
                    .iter()
                    .map(|v| r.ap(key, v, three_d).map(|x| x / 100.0))
                    .collect()
            })
            .collect()
    };
    plot::grouped_bars(
        &dir.join("ap_by_vehicle.png"),
        &format!(
            "Object maps AP at IoU 0.7 ({}, test frames {})",
            r.run.scenario, r.run.test_frames
        ),
        &groups,
        &names,
        &series(false),
        &series(true),
    )?;
    let axes: Vec<&str> = Bin::BREAKDOWN.iter().map(|b| b.name()).collect();
    let radar_vals = |three_d: bool| -> Vec<Vec<Option<f64>>> {
        Scheme::ALL
            .iter()
            .map(|&key| {
                axes.iter()
                    .map(|b| r.bin(key, b, three_d).map(|x| x / 100.0))
                    .collect()
            })
            .collect()
    };
    let (bev, d3) = (radar_vals(false), radar_vals(true));
    plot::radar(
        &dir.join("bins_radar.png"),
        "Map fusion schemes per bin, AP at IoU 0.7 (all vehicles)",
        &axes,
        &names,
        &[("AP_BEV (R40)", &bev), ("AP_3D (R40)", &d3)],
    )?;
    if let Some(rob) = &r.robustness {
        let vals = |three_d: bool| -> Vec<Vec<Option<f64>>> {
            Scheme::FUSION_METHODS
                .iter()
                .map(|k| {
                    rob.noise.methods.get(k.key()).map_or(Vec::new(), |v| {
                        v.iter()
                            .map(|a| if three_d { a.three_d_r40 } else { a.bev_r40 })
                            .collect()
                    })
                })
                .collect()
        };
        let (bev, d3) = (vals(false), vals(true));
        plot::lines(
            &dir.join("pose_noise.png"),
            "Fusion AP vs pose noise (all vehicles, pretrained maps)",
            "pose noise σ (m and deg)",
            &rob.noise.sigmas,
            &Scheme::FUSION_METHODS.map(|s| s.label()),
            // The colours these schemes have in the other figures.
            3,
            &[
                ("AP_BEV @ IoU 0.7 (R40)", &bev),
                ("AP_3D @ IoU 0.7 (R40)", &d3),
            ],
        )?;
    }
    Ok(())
}

/// The "Choices made on validation" of a results.md that [`markdown`] wrote, as the notes that
/// made it: `--replot` without `--notes` keeps notes given to an earlier `--replot --notes`,
/// which results.json does not hold (it keeps the run's own), so results.md stays whole.
pub fn notes_in_markdown(md: &str) -> Option<String> {
    const HEAD: &str = "## Choices made on validation\n\n";
    let start = md.find(&format!("\n{HEAD}"))? + 1 + HEAD.len();
    let end = start + md[start..].rfind("\n\n## The paper's claims, checked\n")?;
    Some(md[start..end].to_string())
}

/// The tables and the claims.
// Long by design: results.md top to bottom, one block per section, in the order it is read.
pub fn markdown(r: &Results) -> String {
    let mut s = String::new();
    let run = &r.run;
    let _ = writeln!(
        s,
        "# The paper's comparison, reproduced: {}\n",
        run.scenario
    );
    let _ = writeln!(
        s,
        "`invs-runtime experiment --config {}` — scenario seed {}, {} intelligent + {} ordinary \
         vehicles, {} frames; \
         FL/KD on {} ({} frames per vehicle), test frames {}. FL: {} rounds × {} local epochs, \
         {} aggregation, batch {}, one-cycle AdamW per round with peak lr {:.0e} (round 1) → {:.0e} \
         (round {}). EDFL labels: fused score ≥ {}, > {} own points in the box grown by {} m; \
         students only: {}. AP at IoU > 0.7, R40, in percent (KITTI-like, DESIGN.md §8); a fused map is \
         evaluated for vehicle k in k's frame, cropped to k's detection region, against k's truth \
         (objects in its region seen by ≥ 5 points of at least one intelligent vehicle).\n",
        run.config,
        run.seed,
        run.intelligent_vehicles,
        run.ordinary_vehicles,
        run.frames,
        run.train_frames,
        run.training_frames_per_vehicle,
        run.test_frames,
        run.rounds,
        run.local_epochs,
        run.aggregator,
        run.batch_size,
        run.lr,
        run.lr_final,
        run.rounds,
        run.kd_min_score,
        run.kd_min_points,
        run.kd_margin_m,
        run.students_only,
    );
    if !run.fusion.is_empty() {
        let _ = writeln!(s, "Fusion: {}.\n", run.fusion);
    }
    if run.replay_samples > 0 {
        let _ = writeln!(
            s,
            "Source-data replay: every vehicle also trains on {} labelled pretraining frames of \
             `{}` each local epoch (simulating them took {:.1} s).\n",
            run.replay_samples, run.replay_config, run.timings.replay_s
        );
    }
    let t = &run.timings;
    let _ = writeln!(
        s,
        "Wall time {:.0} s on {} threads (training frames {:.0} s, labels {:.1} s, FL {:.0} s, test \
         frames {:.0} s, scoring {:.0} s).\n",
        t.total_s, run.threads, t.train_frames_s, t.labels_s, t.fl_s, t.test_frames_s, t.score_s
    );

    if let Some(l) = &r.ladder {
        s.push_str(&crate::ladder::markdown(l));
    }
    let vehicles = r.vehicles();
    for (three_d, title) in [(false, "AP_BEV"), (true, "AP_3D")] {
        let _ = writeln!(s, "## {title} @ IoU 0.7 (R40), per vehicle\n");
        let _ = write!(s, "| scheme |");
        for v in &vehicles {
            let _ = write!(
                s,
                " {} |",
                if v == "all" {
                    "all".into()
                } else {
                    format!("vehicle {v}")
                }
            );
        }
        let _ = writeln!(s);
        let _ = writeln!(s, "|---|{}", "---:|".repeat(vehicles.len()));
        for key in Scheme::ALL {
            let name = key.label();
            let _ = write!(s, "| {name} |");
            for v in &vehicles {
                let _ = write!(s, " {} |", f1(r.ap(key, v, three_d)));
            }
            let _ = writeln!(s);
        }
        let _ = writeln!(s);
    }
    for (three_d, title) in [(true, "AP_3D"), (false, "AP_BEV")] {
        let _ = writeln!(s, "## {title} @ IoU 0.7 (R40) per bin, all vehicles\n");
        let _ = write!(s, "| scheme |");
        for b in Bin::BREAKDOWN {
            let _ = write!(s, " {} |", b.name());
        }
        let _ = writeln!(s);
        let _ = writeln!(s, "|---|{}", "---:|".repeat(Bin::BREAKDOWN.len()));
        for key in Scheme::ALL {
            let name = key.label();
            let _ = write!(s, "| {name} |");
            for b in Bin::BREAKDOWN {
                let _ = write!(s, " {} |", f1(r.bin(key, b.name(), three_d)));
            }
            let _ = writeln!(s);
        }
        let _ = writeln!(s);
    }
    if let Some(e) = r.cell(NoFusion, "all") {
        let _ = writeln!(
            s,
            "Truth objects pooled over vehicles and test frames: {}. Bins: SR < 20 m ≤ MR < 40 m ≤ LR; \
             visibility NO ≥ 0.7 > PO ≥ 0.3 > LO; HD = some object seen by ≥ 3 intelligent vehicles.\n",
            e.num_gt
        );
    }

    if let Some(notes) = &r.run.notes {
        let _ = writeln!(s, "## Choices made on validation\n\n{}\n", notes.trim_end());
    }
    s.push_str(&claims(r));
    if let Some(j) = &r.jackknife {
        s.push_str(&jackknife_md(j));
    }

    let _ = writeln!(s, "## Diagnostics\n");
    let l = &r.labels;
    let _ = writeln!(
        s,
        "- Training labels over {} frames × {} vehicles: perfect {} boxes, EDFL {} boxes \
         ({} global objects under the KD score bound, {} candidates outside the region, {} with too \
         few own points). EDFL labels matching a perfect label: precision {:.1} % / recall {:.1} % \
         at BEV IoU > 0.7, {:.1} % / {:.1} % at > 0.5, {:.1} % / {:.1} % at 3D IoU > 0.7.",
        l.frames_per_vehicle,
        run.intelligent_vehicles,
        l.perfect_labels,
        l.edfl_labels,
        l.edfl_low_score_dropped,
        l.edfl_outside_region,
        l.edfl_too_few_points,
        100.0 * l.edfl_label_precision_07,
        100.0 * l.edfl_label_recall_07,
        100.0 * l.edfl_label_precision_05,
        100.0 * l.edfl_label_recall_05,
        100.0 * l.edfl_label_precision_3d_07,
        100.0 * l.edfl_label_recall_3d_07,
    );
    let _ = writeln!(
        s,
        "- Student frames per vehicle: {:?}; EDFL training frames per vehicle: {:?}.",
        l.student_frames, l.edfl_frames
    );
    let fd = &r.fusion_diagnostics;
    let _ = writeln!(
        s,
        "- Fusion of the pretrained maps, per DBSCAN cluster: {} clusters, {} with one member; \
         {} with ≥ 2 members on a truth object. Their box fits the truth (BEV IoU > 0.7) in \
         {:.1} % (three-stage) / {:.1} % (mean) / {:.1} % (max-score) of them, mean IoU {:.3} / \
         {:.3} / {:.3}; the best member would in {:.1} %; the most confident member is the \
         best-fitting one in {:.1} %; members disagree in yaw by > 20° in {:.1} %. Where they agree \
         ({} clusters) the box fits in {:.1} / {:.1} / {:.1} %, where they disagree in {:.1} / {:.1} / \
         {:.1} % (three-stage / mean / max-score). A member's score and its BEV IoU with the \
         truth have Spearman ρ = {:.2} over these members ({:.2} within a cluster, mean). In 3D \
         (3D IoU > 0.7) the box fits in {:.1} / {:.1} / {:.1} %, the best member would in {:.1} %.",
        fd.clusters,
        fd.single_member,
        fd.multi_on_truth,
        100.0 * fd.share_iou_07[0],
        100.0 * fd.share_iou_07[1],
        100.0 * fd.share_iou_07[2],
        fd.mean_iou[0],
        fd.mean_iou[1],
        fd.mean_iou[2],
        100.0 * fd.share_best_member_07,
        100.0 * fd.share_max_score_is_best,
        100.0 * fd.share_yaw_spread_20deg,
        fd.yaw_agree,
        100.0 * fd.share_iou_07_yaw_agree[0],
        100.0 * fd.share_iou_07_yaw_agree[1],
        100.0 * fd.share_iou_07_yaw_agree[2],
        100.0 * fd.share_iou_07_yaw_disagree[0],
        100.0 * fd.share_iou_07_yaw_disagree[1],
        100.0 * fd.share_iou_07_yaw_disagree[2],
        fd.score_iou_spearman,
        fd.score_iou_spearman_within,
        100.0 * fd.share_iou3d_07[0],
        100.0 * fd.share_iou3d_07[1],
        100.0 * fd.share_iou3d_07[2],
        100.0 * fd.share_best_member_3d_07,
    );
    if !fd.by_kind.is_empty() {
        let parts: Vec<String> = fd
            .by_kind
            .iter()
            .map(|(kind, f)| {
                format!(
                    "{kind} {} truth objects, {} clusters, {:.1} / {:.1} / {:.1} %",
                    f.truth_objects,
                    f.multi_on_truth,
                    100.0 * f.share_iou3d_07[0],
                    100.0 * f.share_iou3d_07[2],
                    100.0 * f.share_best_member_3d_07,
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "- The same 3D fits by the body type of the truth object (three-stage / max-score / \
             best member): {}.",
            parts.join("; ")
        );
    }
    if !r.fusion_on_perfect_fl.is_empty() {
        let g = |k: Scheme, d: bool| {
            f1(r.fusion_on_perfect_fl
                .get(&k.on_perfect_fl_key())
                .and_then(|a| if d { a.three_d_r40 } else { a.bev_r40 })
                .map(|v| 100.0 * v))
        };
        let _ = writeln!(
            s,
            "- The three fusion methods on the perfect-FL maps (all vehicles, AP_BEV / AP_3D): \
             mean {} / {}, max-score {} / {}, three-stage {} / {}.",
            g(MeanFusion, false),
            g(MeanFusion, true),
            g(MaxScoreFusion, false),
            g(MaxScoreFusion, true),
            g(ThreeStage, false),
            g(ThreeStage, true),
        );
    }
    if !r.detector_own_visible.is_empty() {
        let p = |k: &str, d: bool| {
            f1(r.detector_own_visible
                .get(k)
                .and_then(|a| if d { a.three_d_r40 } else { a.bev_r40 })
                .map(|v| 100.0 * v))
        };
        let _ = writeln!(
            s,
            "- Each detector alone, against the objects the vehicle itself sees (≥ 5 own points; \
             all vehicles, AP_BEV / AP_3D): pretrained {} / {}, perfect FL {} / {}, EDFL {} / {}.",
            p("pretrained", false),
            p("pretrained", true),
            p("perfect_fl", false),
            p("perfect_fl", true),
            p("edfl", false),
            p("edfl", true),
        );
    }
    if let Some(c) = &r.ceiling {
        let p =
            |a: &ApPair, d: bool| f1(if d { a.three_d_r40 } else { a.bev_r40 }.map(|v| 100.0 * v));
        let _ = writeln!(
            s,
            "- Ceiling (an oracle detector: every object with ≥ 5 own points in the region, exact \
             box, score 1; all vehicles, AP_BEV / AP_3D): own map {} / {}, three-stage fused \
             map {} / {}. Truth for vehicle k is what any intelligent vehicle sees in k's region.",
            p(&c.own, false),
            p(&c.own, true),
            p(&c.three_stage, false),
            p(&c.three_stage, true),
        );
    }
    for (name, f) in &r.fl {
        let _ = writeln!(
            s,
            "- FL `{name}` ({:.0} s, samples per vehicle {:?}):",
            f.train_s, f.samples_per_client
        );
        for rd in &f.rounds {
            let norms: Vec<String> = rd
                .accepted
                .iter()
                .map(|(c, n)| format!("v{c} {n:.2}"))
                .collect();
            let rej: Vec<String> = rd
                .rejected
                .iter()
                .map(|(c, w)| format!("v{c}: {w}"))
                .collect();
            let _ = writeln!(
                s,
                "  round {}: lr {:.1e}, mean loss {:.3}, {}; update norms [{}]; ‖Δg‖ {:.3}{}",
                rd.round + 1,
                rd.lr,
                rd.mean_loss,
                rd.status,
                norms.join(", "),
                rd.global_delta_norm,
                if rej.is_empty() {
                    String::new()
                } else {
                    format!("; rejected: {}", rej.join("; "))
                }
            );
        }
    }
    let _ = writeln!(s);

    if let Some(rob) = &r.robustness {
        s.push_str(&robustness_md(r, rob));
    }
    let _ = writeln!(
        s,
        "Figures: `ap_by_vehicle.png` (grouped bars, BEV and 3D), `bins_radar.png` (the eight bins \
         per scheme){}.",
        if r.robustness.is_some() {
            ", `pose_noise.png` (AP vs pose noise)"
        } else {
            ""
        }
    );
    s
}

fn robustness_md(r: &Results, rob: &Robustness) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## Robustness\n");
    let _ = writeln!(
        s,
        "### A poisoned client (vehicle {} uploads a bad model every round, EDFL)\n",
        rob.poison_vehicle
    );
    let _ = writeln!(
        s,
        "Clean EDFL run for reference: own maps AP_BEV {} / AP_3D {}, EDFL fusion {} / {}.\n",
        f1(r.ap(Edfl, "all", false)),
        f1(r.ap(Edfl, "all", true)),
        f1(r.ap(EdflFusion, "all", false)),
        f1(r.ap(EdflFusion, "all", true)),
    );
    let _ = writeln!(
        s,
        "| run | upload | aggregation | refused | own BEV | own 3D | fused BEV | fused 3D | Δ points vs clean (own BEV, own 3D, fused BEV, fused 3D) | within 1 point |"
    );
    let _ = writeln!(s, "|---|---|---|---|---:|---:|---:|---:|---|---|");
    for p in &rob.poison {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {}/{}{} | {} | {} | {} | {} | {:+.1}, {:+.1}, {:+.1}, {:+.1} | {} |",
            p.run,
            p.poison,
            p.aggregator,
            p.poisoned_rejected,
            p.rounds,
            p.reason
                .as_ref()
                .map_or(String::new(), |w| format!(" ({w})")),
            f1(p.own_all.bev_r40.map(|v| 100.0 * v)),
            f1(p.own_all.three_d_r40.map(|v| 100.0 * v)),
            f1(p.fused_all.bev_r40.map(|v| 100.0 * v)),
            f1(p.fused_all.three_d_r40.map(|v| 100.0 * v)),
            p.delta_points[0],
            p.delta_points[1],
            p.delta_points[2],
            p.delta_points[3],
            if p.within_1_point { "yes" } else { "no" }
        );
    }
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "### Pose (GPS) noise on the three fusion methods (pretrained maps, all vehicles)\n\n\
         Every vehicle's reported pose gets x, y ~ N(0, σ² m²) and yaw ~ N(0, σ² deg²), seeded per \
         (frame, vehicle) so every σ sees the same unit draws; vehicle k brings the global map back \
         with its own noisy pose.\n"
    );
    let _ = write!(s, "| method |");
    for sg in &rob.noise.sigmas {
        let _ = write!(s, " σ={sg} BEV | σ={sg} 3D |");
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "|---|{}", "---:|---:|".repeat(rob.noise.sigmas.len()));
    for key in Scheme::FUSION_METHODS {
        let _ = write!(s, "| {} |", key.label());
        if let Some(v) = rob.noise.methods.get(key.key()) {
            for a in v {
                let _ = write!(
                    s,
                    " {} | {} |",
                    f1(a.bev_r40.map(|x| 100.0 * x)),
                    f1(a.three_d_r40.map(|x| 100.0 * x))
                );
            }
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s);
    s
}

/// The jackknife table: each claim's difference and whether the test frames' spread covers 0.
fn jackknife_md(j: &crate::jackknife::Jackknife) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "## The differences against the test frames' own spread\n\n\
         Delete-one-block jackknife: the test frames cut into {} blocks of {} consecutive \
         frames, each replicate leaving one block out for both schemes and every vehicle; all \
         vehicles, R40 AP points (a − b) and the 95 % interval, ± 1.96 jackknife standard \
         errors of the all-point AP difference (R40's fixed recall levels make its own jackknife \
         jump). An interval that holds 0 (not bold) means these frames cannot tell the two \
         apart.\n\n\
         | a − b | AP_BEV | AP_3D |\n|---|---:|---:|",
        j.blocks, j.block_frames
    );
    let label = |key: &str| {
        Scheme::ALL
            .iter()
            .find(|s| s.key() == key)
            .map_or(key.to_string(), |s| s.label().to_string())
    };
    let cell = |d: &crate::jackknife::DiffInterval| {
        let v = format!("{:+.2} [{:+.2}, {:+.2}]", d.diff, d.lo, d.hi);
        if d.excludes_zero() {
            format!("**{v}**")
        } else {
            v
        }
    };
    for p in &j.pairs {
        let _ = writeln!(
            s,
            "| {} − {} | {} | {} |",
            label(&p.a),
            label(&p.b),
            cell(&p.bev),
            cell(&p.three_d)
        );
    }
    let _ = writeln!(s);
    s
}

/// The paper's claims, each with the numbers and a verdict.
// Long by design: one block per claim of the paper, each checked in BEV and in 3D.
fn claims(r: &Results) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## The paper's claims, checked\n");
    let a = |k: Scheme, d: bool| r.ap(k, "all", d).unwrap_or(0.0);
    let both = |f: &dyn Fn(bool) -> bool| f(false) && f(true);

    // 1. Three-stage beats mean and max-score.
    let c1 =
        both(&|d| a(ThreeStage, d) > a(MeanFusion, d) && a(ThreeStage, d) > a(MaxScoreFusion, d));
    let bins_won = Bin::BREAKDOWN
        .iter()
        .filter(|b| {
            let v = |k: Scheme| r.bin(k, b.name(), true).unwrap_or(0.0);
            v(ThreeStage) >= v(MeanFusion) && v(ThreeStage) >= v(MaxScoreFusion)
        })
        .count();
    let _ = writeln!(
        s,
        "1. *Three-stage fusion beats mean and max-score fusion* — {}: all vehicles AP_BEV {:.1} vs \
         {:.1} (mean) / {:.1} (max-score); AP_3D {:.1} vs {:.1} / {:.1}. Best of the three fusion \
         methods in {}/8 bins (AP_3D).",
        verdict(c1),
        a(ThreeStage, false),
        a(MeanFusion, false),
        a(MaxScoreFusion, false),
        a(ThreeStage, true),
        a(MeanFusion, true),
        a(MaxScoreFusion, true),
        bins_won
    );
    // 2. FL beats no FL.
    let c2e = both(&|d| a(Edfl, d) > a(NoFusion, d));
    let c2p = both(&|d| a(PerfectFl, d) > a(NoFusion, d));
    let _ = writeln!(
        s,
        "2. *EDFL and perfect FL beat no FL* — EDFL {}, perfect FL {}: AP_BEV {:.1} (EDFL) / {:.1} \
         (perfect) vs {:.1} (no FL); AP_3D {:.1} / {:.1} vs {:.1}.",
        verdict(c2e),
        verdict(c2p),
        a(Edfl, false),
        a(PerfectFl, false),
        a(NoFusion, false),
        a(Edfl, true),
        a(PerfectFl, true),
        a(NoFusion, true)
    );
    // 3. FL-based fusion beats the rest.
    let rest = [
        NoFusion,
        Edfl,
        PerfectFl,
        MeanFusion,
        MaxScoreFusion,
        ThreeStage,
    ];
    let best_rest = |d: bool| rest.iter().map(|&k| a(k, d)).fold(f64::MIN, f64::max);
    let c3p = both(&|d| a(PerfectFlFusion, d) > best_rest(d));
    let c3e = both(&|d| a(EdflFusion, d) > best_rest(d));
    let _ = writeln!(
        s,
        "3. *FL-based fusion beats every other scheme* — perfect-FL fusion {}, EDFL fusion {}: AP_BEV \
         {:.1} / {:.1} vs best other {:.1}; AP_3D {:.1} / {:.1} vs {:.1}.",
        verdict(c3p),
        verdict(c3e),
        a(PerfectFlFusion, false),
        a(EdflFusion, false),
        best_rest(false),
        a(PerfectFlFusion, true),
        a(EdflFusion, true),
        best_rest(true)
    );
    // 4. EDFL fusion close to perfect-FL fusion, notably in LR and LO.
    let gap = |b: &str| {
        r.bin(PerfectFlFusion, b, true).unwrap_or(0.0) - r.bin(EdflFusion, b, true).unwrap_or(0.0)
    };
    let gap_all = [
        a(PerfectFlFusion, false) - a(EdflFusion, false),
        a(PerfectFlFusion, true) - a(EdflFusion, true),
    ];
    let others: Vec<f64> = Bin::BREAKDOWN
        .iter()
        .map(|b| b.name())
        .filter(|n| *n != "LR" && *n != "LO")
        .map(gap)
        .collect();
    let mean_other = others.iter().sum::<f64>() / others.len().max(1) as f64;
    let close = gap_all.iter().all(|g| g.abs() <= 5.0);
    let notably = gap("LR") <= mean_other && gap("LO") <= mean_other;
    let bins_txt: Vec<String> = Bin::BREAKDOWN
        .iter()
        .map(|b| format!("{} {:+.1}", b.name(), gap(b.name())))
        .collect();
    let _ = writeln!(
        s,
        "4. *EDFL fusion comes close to perfect-FL fusion (within 5 AP points on all vehicles), \
         notably in LR and LO (gap there ≤ the mean gap of the other six bins)* — close: {}, notably \
         in LR and LO: {}. Gap perfect − EDFL fusion: AP_BEV {:+.1}, AP_3D {:+.1}; per bin (AP_3D): {}; \
         mean of the other six {:+.1}.",
        verdict(close),
        verdict(notably),
        gap_all[0],
        gap_all[1],
        bins_txt.join(", "),
        mean_other
    );
    // 5. The radar: perfect-FL fusion outermost, no fusion innermost.
    let outer = Bin::BREAKDOWN
        .iter()
        .filter(|b| {
            let v = |k: Scheme| r.bin(k, b.name(), true).unwrap_or(0.0);
            Scheme::ALL.iter().all(|&k| v(PerfectFlFusion) >= v(k))
        })
        .count();
    let inner = Bin::BREAKDOWN
        .iter()
        .filter(|b| {
            let v = |k: Scheme| r.bin(k, b.name(), true).unwrap_or(0.0);
            Scheme::ALL.iter().all(|&k| v(NoFusion) <= v(k))
        })
        .count();
    let _ = writeln!(
        s,
        "5. *Radar: perfect-FL fusion is the outermost line, no fusion/no FL the innermost* — {}: \
         perfect-FL fusion is highest in {}/8 bins, no fusion lowest in {}/8 bins (AP_3D).\n",
        verdict(outer == 8 && inner == 8),
        outer,
        inner
    );
    s
}
