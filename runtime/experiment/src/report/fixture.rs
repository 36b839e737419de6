//! A small hand-built [`Results`] for the report's tests: two intelligent vehicles, every
//! scheme with its bins, a jackknife pair, robustness and a ceiling; the numbers are chosen so
//! that every claim of results.md holds.

use super::model::{
    Ceiling, NoiseSweep, PoisonResult, Results, Robustness, RunInfo, SchemeEntry, Timings,
};
use crate::jackknife::{DiffInterval, Jackknife, PairDiff};
use crate::scheme::Scheme::{self, *};
use crate::score::{ApPair, FusionDiagnostics};
use invs_eval::Bin;
use std::collections::BTreeMap;

/// (scheme, AP_BEV, AP_3D) over all vehicles, as fractions. Every claim holds on these:
/// three-stage above mean and max-score, FL above no FL, FL-based fusion above the rest, EDFL
/// fusion 2 points under perfect-FL fusion.
pub const ALL_AP: [(Scheme, f64, f64); 8] = [
    (NoFusion, 0.30, 0.2046),
    (Edfl, 0.35, 0.25),
    (PerfectFl, 0.40, 0.28),
    (MeanFusion, 0.45, 0.30),
    (MaxScoreFusion, 0.44, 0.29),
    (ThreeStage, 0.50, 0.33),
    (PerfectFlFusion, 0.60, 0.42),
    (EdflFusion, 0.58, 0.40),
];

/// `x` to 4 decimals: a value serde_json reads back exactly (see the model's round trip).
fn r4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

pub fn ap(bev: f64, three_d: f64) -> ApPair {
    ApPair {
        bev_r40: Some(r4(bev)),
        three_d_r40: Some(r4(three_d)),
        num_gt: 120,
        num_det: 150,
        tp_bev: 80,
        tp_3d: 60,
    }
}

/// Every bin at the scheme's "all" AP_3D, but EDFL fusion 3 points under perfect-FL fusion,
/// 1 point in LR and LO (so "notably in LR and LO" holds).
fn bins_3d(k: Scheme, three_d: f64) -> Vec<ApPair> {
    Bin::BREAKDOWN
        .iter()
        .map(|b| {
            let d = match (k, b.name()) {
                (EdflFusion, "LR" | "LO") => 0.42 - 0.01,
                (EdflFusion, _) => 0.42 - 0.03,
                _ => three_d,
            };
            ap(three_d + 0.1, d)
        })
        .collect()
}

pub fn run_info() -> RunInfo {
    RunInfo {
        config: "config/testville.toml".into(),
        scenario: "testville".into(),
        seed: 7,
        intelligent_vehicles: 2,
        ordinary_vehicles: 3,
        frames: 40,
        train_frames: "every 2nd of 0-19".into(),
        training_frames_per_vehicle: 10,
        test_frames: "20-39 (20 frames)".into(),
        rounds: 3,
        local_epochs: 2,
        lr: 1e-3,
        lr_final: 1e-4,
        batch_size: 4,
        aggregator: "fedavg".into(),
        kd_min_points: 5,
        kd_margin_m: 0.5,
        kd_min_score: 0.3,
        students_only: true,
        replay_samples: 0,
        replay_config: String::new(),
        detector_weights: "weights/pretrained.safetensors".into(),
        fusion: "dbscan on the bev distance".into(),
        notes: None,
        detector_parameters: 1234,
        score_threshold: 0.1,
        threads: 2,
        timings: Timings {
            train_frames_s: 10.0,
            labels_s: 0.26,
            replay_s: 0.0,
            fl_s: 60.0,
            test_frames_s: 20.0,
            score_s: 5.0,
            total_s: 123.4,
        },
    }
}

fn interval(diff: f64, se: f64, lo: f64, hi: f64) -> DiffInterval {
    DiffInterval {
        diff,
        se,
        lo,
        hi,
        all_points_diff: diff,
        replicates: vec![diff - 0.5, diff + 0.5],
    }
}

/// Results of [`ALL_AP`]: vehicle 1 five points under "all", vehicle 2 five above, except EDFL
/// fusion, which has no vehicle 2 (a cell without truth).
pub fn results() -> Results {
    let schemes = ALL_AP
        .iter()
        .map(|&(k, bev, d3)| {
            let mut m = BTreeMap::new();
            m.insert(
                "1".to_string(),
                SchemeEntry::plain(ap(bev - 0.05, d3 - 0.05)),
            );
            if k != EdflFusion {
                m.insert(
                    "2".to_string(),
                    SchemeEntry::plain(ap(bev + 0.05, d3 + 0.05)),
                );
            }
            let all = SchemeEntry::with_bins(ap(bev, d3), &bins_3d(k, d3));
            m.insert("all".to_string(), all);
            (k.key().to_string(), m)
        })
        .collect();
    let noise = NoiseSweep {
        sigmas: vec![0.0, 0.5],
        methods: Scheme::FUSION_METHODS
            .iter()
            .map(|k| (k.key().to_string(), vec![ap(0.5, 0.3), ap(0.25, 0.125)]))
            .collect(),
    };
    let poison = PoisonResult {
        run: "edfl_nan".into(),
        poison: "NaN (every 1000th value)".into(),
        aggregator: "fedavg, norm bound 10 / 3x median".into(),
        poisoned_rejected: 3,
        rounds: 3,
        reason: Some("not finite".into()),
        own_all: ap(0.35, 0.25),
        fused_all: ap(0.5751, 0.4),
        delta_points: [0.0, 0.0, -0.5, 0.0],
        within_1_point: true,
    };
    Results {
        schemes,
        run: run_info(),
        labels: Default::default(),
        fusion_diagnostics: FusionDiagnostics::default(),
        fusion_on_perfect_fl: BTreeMap::new(),
        ceiling: Some(Ceiling {
            own: ap(0.9, 0.85),
            three_stage: ap(0.95, 0.9),
        }),
        detector_own_visible: BTreeMap::new(),
        detector_recall_by_kind: BTreeMap::new(),
        jackknife: Some(Jackknife {
            block_frames: 5,
            blocks: 4,
            pairs: vec![PairDiff {
                a: ThreeStage.key().into(),
                b: MeanFusion.key().into(),
                bev: interval(5.0, 1.0, 3.04, 6.96),
                three_d: interval(3.0, 1.75, -0.5, 6.5),
            }],
        }),
        fl: BTreeMap::new(),
        robustness: Some(Robustness {
            poison_vehicle: 2,
            poison: vec![poison],
            noise,
        }),
        ladder: None,
    }
}

/// `r` with scheme `k`'s "all" AP in one view set to `v` (a fraction).
pub fn set_all(r: &mut Results, k: Scheme, three_d: bool, v: f64) {
    let e = r
        .schemes
        .get_mut(k.key())
        .and_then(|m| m.get_mut("all"))
        .expect("the fixture has every scheme");
    if three_d {
        e.three_d_r40 = Some(v);
    } else {
        e.bev_r40 = Some(v);
    }
}
