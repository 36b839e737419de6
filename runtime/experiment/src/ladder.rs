//! The ladder that tells a small FL gain from a small gap (DESIGN.md §7, issue 29): source
//! only (w⁰) · EDFL · perfect FL (the paper's budget) · centralised fine-tuning of w⁰ on the
//! same perfectly labelled frames of all vehicles pooled, to convergence (what those frames
//! can give at all) · an oracle trained with truth in the fleet's domain. Each rung is scored
//! as the experiment scores a model: its own maps (all vehicles), its own maps against the
//! objects the vehicle itself sees, and the three-stage fused map of its local maps.
//!
//! "Closed gap" = (EDFL − source) / (oracle − source); "FL efficiency" = (perfect FL − source)
//! / (centralised − source). Where the denominator is not positive (the upper rung does not
//! beat the source) or a rung is absent, the ratio is undefined (`null`), never inf or NaN.

use super::data::TestFrame;
use super::score::ApPair;
use super::score::SchemeScore;
use invs_fusion::{Fuser, Method};
use invs_perception::Network;
use invs_perception::NetworkConfig;
use invs_perception::config::TrainConfig;
use invs_perception::dataset::Sample;
use invs_perception::optim::OneCycle;
use invs_perception::train::{StepStats, TrainError, Trainer, epoch_order};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;
use std::time::Instant;

/// One rung's numbers, all vehicles pooled (AP as fractions, as everywhere in results.json).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RungScores {
    /// The detector alone: its own maps against the fleet's truth (the `no_fusion` view).
    pub alone: ApPair,
    /// Its own maps against the objects the vehicle itself sees (≥ 5 own points).
    pub own_visible: ApPair,
    /// Three-stage fusion of this detector's local maps.
    pub fused: ApPair,
}

impl RungScores {
    /// Scores model `model` of `test` the way the experiment scores its schemes.
    pub fn of(
        test: &[TestFrame],
        model: usize,
        k_n: usize,
        fuser: &mut Fuser,
        rule: &invs_eval::MapRule,
    ) -> Self {
        let reported = |t: &TestFrame, k: usize| t.metas[k].reported_world_from_vehicle;
        let all = |s: SchemeScore| s.all;
        Self {
            alone: all(super::score::score(
                &super::score::own_frames(test, model, rule),
                k_n,
                false,
            )),
            own_visible: all(super::score::score(
                &super::score::own_visible_frames(test, model, rule),
                k_n,
                false,
            )),
            fused: all(super::score::score(
                &super::score::fused_frames(test, model, Method::ThreeStage, fuser, reported, rule),
                k_n,
                false,
            )),
        }
    }
}

/// A ratio of AP gains in BEV and in 3D; `None` where it is undefined.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RatioPair {
    pub bev: Option<f64>,
    #[serde(rename = "3d")]
    pub three_d: Option<f64>,
}

/// A ratio for each view of a rung.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Ratios {
    pub alone: RatioPair,
    pub own_visible: RatioPair,
    pub fused: RatioPair,
}

/// (a − source) / (top − source): the share of the source-to-top gain that `a` reaches.
/// Undefined (`None`) when any value is missing or not finite, or when top does not lie above
/// the source (a zero or negative denominator).
pub fn gain_ratio(a: Option<f64>, source: Option<f64>, top: Option<f64>) -> Option<f64> {
    let (a, s, t) = (a?, source?, top?);
    let den = t - s;
    if !(a.is_finite() && s.is_finite() && den.is_finite()) || den <= 0.0 {
        return None;
    }
    Some((a - s) / den)
}

fn ratio_pair(a: &ApPair, source: &ApPair, top: Option<&ApPair>) -> RatioPair {
    RatioPair {
        bev: gain_ratio(a.bev_r40, source.bev_r40, top.and_then(|t| t.bev_r40)),
        three_d: gain_ratio(
            a.three_d_r40,
            source.three_d_r40,
            top.and_then(|t| t.three_d_r40),
        ),
    }
}

/// [`gain_ratio`] of rung `a` between `source` and `top` (absent: every ratio undefined), per view.
pub fn ratios(a: &RungScores, source: &RungScores, top: Option<&RungScores>) -> Ratios {
    Ratios {
        alone: ratio_pair(&a.alone, &source.alone, top.map(|t| &t.alone)),
        own_visible: ratio_pair(
            &a.own_visible,
            &source.own_visible,
            top.map(|t| &t.own_visible),
        ),
        fused: ratio_pair(&a.fused, &source.fused, top.map(|t| &t.fused)),
    }
}

/// How the centralised rung was trained.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CentralisedReport {
    pub epochs: u32,
    /// Peak learning rate of the one-cycle schedule over all epochs (`[learning] lr`).
    pub lr: f32,
    /// Samples pooled over all vehicles (the perfect-FL label set, with any replayed frames).
    pub samples: usize,
    pub steps: u64,
    /// Mean training loss of each epoch: whether it has flattened.
    pub epoch_mean_loss: Vec<f64>,
    pub train_s: f64,
}

/// The ladder in `results.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Ladder {
    pub source: RungScores,
    pub edfl: RungScores,
    pub perfect_fl: RungScores,
    /// `None`: not run (`learning.centralised_epochs = 0`, `--no-ladder`); see `centralised_absent`.
    #[serde(default)]
    pub centralised: Option<RungScores>,
    #[serde(default)]
    pub oracle: Option<RungScores>,
    #[serde(default)]
    pub centralised_training: Option<CentralisedReport>,
    /// Why a rung is absent, in words.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub centralised_absent: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oracle_absent: Option<String>,
    /// The oracle's weights file (as configured), when it was scored.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oracle_weights: Option<String>,
    /// (EDFL − source) / (oracle − source).
    pub closed_gap: Ratios,
    /// (perfect FL − source) / (centralised − source).
    pub fl_efficiency: Ratios,
}

impl Ladder {
    /// The ladder of these rungs, with its ratios.
    pub fn new(
        source: RungScores,
        edfl: RungScores,
        perfect_fl: RungScores,
        centralised: Option<RungScores>,
        oracle: Option<RungScores>,
    ) -> Self {
        Self {
            closed_gap: ratios(&edfl, &source, oracle.as_ref()),
            fl_efficiency: ratios(&perfect_fl, &source, centralised.as_ref()),
            source,
            edfl,
            perfect_fl,
            centralised,
            oracle,
            ..Default::default()
        }
    }
}

/// Fine-tunes `pretrained` on `samples` (every vehicle's perfect-FL set pooled) for `epochs`
/// epochs with the pretraining optimiser (AdamW, clip, augmentation), one one-cycle schedule
/// peaking at `lr` over all steps. One thread: the numbers do not depend on `--threads`.
/// `on_step` sees every optimiser step.
pub fn fine_tune_centralised(
    pretrained: &Network,
    network_config: &NetworkConfig,
    train: &TrainConfig,
    samples: &[&Sample],
    epochs: u32,
    lr: f32,
    mut on_step: impl FnMut(&StepStats),
) -> Result<(Network, CentralisedReport), TrainError> {
    let t0 = Instant::now();
    let mut tcfg = train.clone();
    tcfg.threads = 1;
    let mut trainer = Trainer::new(network_config, &tcfg, 1);
    trainer.set_sensor_height_m(pretrained.sensor_height_m());
    trainer.load_weights_from(pretrained);
    let steps = trainer.steps_per_epoch(samples.len()) * epochs as u64;
    trainer.schedule = OneCycle {
        lr_max: lr,
        ..OneCycle::new(&trainer.cfg, steps)
    };
    trainer.state.step = 0;
    // Ground-truth sampling as FL's clients do it (`invs_learning::local`), from the pooled set.
    trainer.paste_from(samples.iter().copied())?;
    // An order seed of its own, apart from the FL clients' `seed ^ ((k + 1) << 40)`.
    let order_seed = trainer.cfg.seed ^ (0xCE47 << 40);
    let batch = trainer.cfg.batch_size.max(1) as usize;
    let mut epoch_mean_loss = Vec::with_capacity(epochs as usize);
    // `Trainer::train_epoch` over references: the pooled set borrows the per-vehicle clouds.
    for e in 0..epochs {
        trainer.state.epoch = e;
        let order = epoch_order(samples.len(), order_seed, e);
        let (mut loss_sum, mut n) = (0.0f64, 0u64);
        for chunk in order.chunks(batch) {
            let refs: Vec<&Sample> = chunk.iter().map(|&i| samples[i]).collect();
            let ids: Vec<u64> = chunk.iter().map(|&i| i as u64).collect();
            let st = trainer.step(&refs, &ids)?;
            loss_sum += st.loss.total as f64;
            n += 1;
            on_step(&st);
        }
        epoch_mean_loss.push(if n == 0 { 0.0 } else { loss_sum / n as f64 });
    }
    let report = CentralisedReport {
        epochs,
        lr,
        samples: samples.len(),
        steps,
        epoch_mean_loss,
        train_s: t0.elapsed().as_secs_f64(),
    };
    Ok((trainer.network().clone(), report))
}

/// One row of the ladder's tables: a name and its six cells (alone, own-visible, fused; BEV, 3D).
fn table_row(s: &mut String, name: &str, cells: [String; 6]) {
    let _ = writeln!(s, "| {name} | {} |", cells.join(" | "));
}

fn pts(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{:.1}", 100.0 * x))
}

/// A ratio in percent with one decimal; a share that rounds to zero is "0.0 %", not "-0.0 %".
pub fn ratio_cell(v: Option<f64>) -> String {
    v.map_or("undefined".into(), |x| {
        let pct = (1000.0 * x).round() / 10.0;
        format!("{:.1} %", if pct == 0.0 { 0.0 } else { pct })
    })
}

/// The ladder's table for results.md: the rungs in BEV and 3D for each view, then the ratios.
pub fn markdown(l: &Ladder) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "## The ladder: how much of the gap FL closes\n\n\
         All vehicles, AP @ IoU 0.7 (R40), BEV / 3D. *Alone*: each detector's own maps against \
         the fleet's truth; *own-visible*: against the objects the vehicle itself sees (≥ 5 own \
         points); *fused*: three-stage fusion of that detector's local maps.\n"
    );
    let _ = writeln!(
        s,
        "| rung | alone BEV | alone 3D | own-visible BEV | own-visible 3D | fused BEV | fused 3D |\n\
         |---|---:|---:|---:|---:|---:|---:|"
    );
    let central_name = match &l.centralised_training {
        Some(c) => format!(
            "Centralised fine-tuning ({} epochs on {} pooled frames)",
            c.epochs, c.samples
        ),
        None => "Centralised fine-tuning".to_string(),
    };
    let oracle_name = match &l.oracle_weights {
        Some(w) => format!("Oracle (`{w}`)"),
        None => "Oracle".to_string(),
    };
    let rungs: [(&str, Option<&RungScores>, Option<&String>); 5] = [
        ("Source only (w⁰, no FL)", Some(&l.source), None),
        ("EDFL", Some(&l.edfl), None),
        ("Perfect FL (the paper's budget)", Some(&l.perfect_fl), None),
        (
            central_name.as_str(),
            l.centralised.as_ref(),
            l.centralised_absent.as_ref(),
        ),
        (
            oracle_name.as_str(),
            l.oracle.as_ref(),
            l.oracle_absent.as_ref(),
        ),
    ];
    for (name, r, why) in rungs {
        match r {
            Some(r) => table_row(
                &mut s,
                name,
                [
                    r.alone.bev_r40,
                    r.alone.three_d_r40,
                    r.own_visible.bev_r40,
                    r.own_visible.three_d_r40,
                    r.fused.bev_r40,
                    r.fused.three_d_r40,
                ]
                .map(pts),
            ),
            None => {
                let why = why.map_or(String::new(), |w| format!(" ({w})"));
                let _ = writeln!(s, "| {name}: absent{why} | – | – | – | – | – | – |");
            }
        }
    }
    let _ = writeln!(
        s,
        "\nClosed gap = (EDFL − source) / (oracle − source); FL efficiency = (perfect FL − \
         source) / (centralised − source). Undefined where a rung is absent or the upper rung \
         does not lie above the source.\n"
    );
    let _ = writeln!(
        s,
        "| ratio | alone BEV | alone 3D | own-visible BEV | own-visible 3D | fused BEV | fused 3D |\n\
         |---|---:|---:|---:|---:|---:|---:|"
    );
    for (name, r) in [
        ("Closed gap", &l.closed_gap),
        ("FL efficiency", &l.fl_efficiency),
    ] {
        let cells = [
            r.alone.bev,
            r.alone.three_d,
            r.own_visible.bev,
            r.own_visible.three_d,
            r.fused.bev,
            r.fused.three_d,
        ];
        table_row(&mut s, name, cells.map(ratio_cell));
    }
    if let Some(c) = &l.centralised_training {
        let losses: Vec<String> = c
            .epoch_mean_loss
            .iter()
            .map(|x| format!("{x:.3}"))
            .collect();
        let _ = writeln!(
            s,
            "\nCentralised fine-tuning: {} epochs × {} steps, one-cycle AdamW peaking at lr {:.0e}, \
             {:.0} s; mean training loss per epoch: {}.",
            c.epochs,
            if c.epochs == 0 {
                0
            } else {
                c.steps / c.epochs as u64
            },
            c.lr,
            c.train_s,
            losses.join(", ")
        );
    }
    let _ = writeln!(s);
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ap(bev: f64, d3: f64) -> ApPair {
        ApPair {
            bev_r40: Some(bev),
            three_d_r40: Some(d3),
            ..Default::default()
        }
    }

    fn rung(bev: f64, d3: f64) -> RungScores {
        RungScores {
            alone: ap(bev, d3),
            own_visible: ap(bev + 0.1, d3 + 0.1),
            fused: ap(bev + 0.2, d3 + 0.2),
        }
    }

    #[test]
    fn gain_ratio_is_the_share_of_the_gap() {
        assert_eq!(gain_ratio(Some(0.5), Some(0.25), Some(0.75)), Some(0.5));
        // Below the source: a negative share, not clamped.
        let r = gain_ratio(Some(0.1), Some(0.2), Some(0.6)).unwrap();
        assert!((r + 0.25).abs() < 1e-12, "{r}");
        // Beyond the top rung: above 1.
        let r = gain_ratio(Some(0.9), Some(0.2), Some(0.6)).unwrap();
        assert!((r - 1.75).abs() < 1e-12, "{r}");
    }

    #[test]
    fn a_zero_or_negative_denominator_is_undefined() {
        assert_eq!(gain_ratio(Some(0.5), Some(0.4), Some(0.4)), None);
        assert_eq!(gain_ratio(Some(0.5), Some(0.4), Some(0.3)), None);
        assert_eq!(gain_ratio(Some(0.5), None, Some(0.9)), None);
        assert_eq!(gain_ratio(None, Some(0.1), Some(0.9)), None);
        assert_eq!(gain_ratio(Some(0.5), Some(0.1), None), None);
        assert_eq!(gain_ratio(Some(f64::NAN), Some(0.1), Some(0.9)), None);
        assert_eq!(gain_ratio(Some(0.5), Some(0.1), Some(f64::INFINITY)), None);
    }

    #[test]
    fn the_ladder_computes_both_ratios_per_view() {
        let l = Ladder::new(
            rung(0.2, 0.1),
            rung(0.4, 0.2),
            rung(0.3, 0.15),
            Some(rung(0.6, 0.35)),
            Some(rung(0.7, 0.5)),
        );
        let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-9;
        assert!(close(l.closed_gap.alone.bev, 0.4), "{:?}", l.closed_gap);
        assert!(close(l.closed_gap.alone.three_d, 0.25));
        // The same offsets in every view: the same ratios.
        assert!(close(l.closed_gap.fused.bev, 0.4));
        assert!(close(l.closed_gap.own_visible.three_d, 0.25));
        assert!(
            close(l.fl_efficiency.alone.bev, 0.25),
            "{:?}",
            l.fl_efficiency
        );
        assert!(close(l.fl_efficiency.fused.three_d, 0.2));
        // Absent rungs: undefined ratios, and the table says so.
        let l = Ladder {
            oracle_absent: Some("no oracle_weights".into()),
            ..Ladder::new(rung(0.2, 0.1), rung(0.4, 0.2), rung(0.3, 0.1), None, None)
        };
        assert_eq!(l.closed_gap, Ratios::default());
        assert_eq!(l.fl_efficiency, Ratios::default());
        let md = markdown(&l);
        assert!(
            md.contains("| Oracle: absent (no oracle_weights) |"),
            "{md}"
        );
        assert!(md.contains("| Closed gap | undefined |"), "{md}");
        assert!(!md.contains("NaN") && !md.contains("inf"), "{md}");
        assert_eq!(ratio_cell(Some(-0.0004)), "0.0 %");
        assert_eq!(ratio_cell(Some(0.6657)), "66.6 %");
        assert_eq!(ratio_cell(Some(-0.25)), "-25.0 %");
    }

    #[test]
    fn the_ladder_round_trips_and_undefined_is_null() {
        let l = Ladder::new(
            rung(0.2, 0.1),
            rung(0.4, 0.2),
            rung(0.3, 0.1),
            None,
            Some(rung(0.2, 0.1)),
        );
        let j = serde_json::to_value(&l).unwrap();
        assert!(j["closed_gap"]["alone"]["bev"].is_null(), "{j}");
        assert!(j["fl_efficiency"]["fused"]["3d"].is_null(), "{j}");
        let back: Ladder = serde_json::from_value(j).unwrap();
        assert_eq!(back, l);
    }
}
