//! results.md: the run, the AP tables, the claims ([`super::claims`]), the jackknife intervals,
//! the diagnostics and the robustness figures, top to bottom in the order it is read, each
//! section its own function.

use super::claims::claims;
use super::model::{Results, Robustness};
use crate::jackknife::{DiffInterval, Jackknife};
use crate::scheme::Scheme::{self, *};
use crate::score::ApPair;
use invs_eval::Bin;
use std::fmt::Write as _;

/// The "Choices made on validation" of a results.md that [`markdown`] wrote, as the notes that
/// made it: `--replot` without `--notes` keeps notes given to an earlier `--replot --notes`,
/// which results.json does not hold (it keeps the run's own), so results.md stays whole.
pub fn notes_in_markdown(md: &str) -> Option<String> {
    const HEAD: &str = "## Choices made on validation\n\n";
    let start = md.find(&format!("\n{HEAD}"))? + 1 + HEAD.len();
    let end = start + md[start..].rfind("\n\n## The paper's claims, checked\n")?;
    Some(md[start..end].to_string())
}

/// The whole of results.md.
pub fn markdown(r: &Results) -> String {
    let mut s = String::new();
    run_md(&mut s, r);
    if let Some(l) = &r.ladder {
        s.push_str(&crate::ladder::markdown(l));
    }
    ap_per_vehicle_md(&mut s, r);
    ap_per_bin_md(&mut s, r);
    if let Some(notes) = &r.run.notes {
        let _ = writeln!(s, "## Choices made on validation\n\n{}\n", notes.trim_end());
    }
    claims(&mut s, r);
    if let Some(j) = &r.jackknife {
        jackknife_md(&mut s, j);
    }
    diagnostics_md(&mut s, r);
    if let Some(rob) = &r.robustness {
        robustness_md(&mut s, r, rob);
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

/// AP ×100 with one decimal, "–" where there is none.
pub(super) fn f1(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{x:.1}"))
}

/// One AP of a pair, ×100 with one decimal.
fn f1_ap(a: &ApPair, three_d: bool) -> String {
    f1(if three_d { a.three_d_r40 } else { a.bev_r40 }.map(|v| 100.0 * v))
}

/// The title and what was run: scenario, FL, labels, fusion, replay, wall time.
fn run_md(s: &mut String, r: &Results) {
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
}

/// AP_BEV, then AP_3D: every scheme per vehicle and over all vehicles.
fn ap_per_vehicle_md(s: &mut String, r: &Results) {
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
}

/// AP_3D, then AP_BEV: every scheme per bin (all vehicles), and what the bins mean.
fn ap_per_bin_md(s: &mut String, r: &Results) {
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
}

/// The jackknife table: each claim's difference and whether the test frames' spread covers 0.
fn jackknife_md(s: &mut String, j: &Jackknife) {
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
    let cell = |d: &DiffInterval| {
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
}

/// Labels, fusion fits, the other maps (perfect-FL fusion, own-visible, ceiling), FL rounds.
fn diagnostics_md(s: &mut String, r: &Results) {
    let _ = writeln!(s, "## Diagnostics\n");
    labels_md(s, r);
    fusion_fits_md(s, r);
    other_maps_md(s, r);
    fl_rounds_md(s, r);
    let _ = writeln!(s);
}

/// How many labels each kind of training got, and how the EDFL labels match the perfect ones.
fn labels_md(s: &mut String, r: &Results) {
    let l = &r.labels;
    let _ = writeln!(
        s,
        "- Training labels over {} frames × {} vehicles: perfect {} boxes, EDFL {} boxes \
         ({} global objects under the KD score bound, {} candidates outside the region, {} with too \
         few own points). EDFL labels matching a perfect label: precision {:.1} % / recall {:.1} % \
         at BEV IoU > 0.7, {:.1} % / {:.1} % at > 0.5, {:.1} % / {:.1} % at 3D IoU > 0.7.",
        l.frames_per_vehicle,
        r.run.intelligent_vehicles,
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
    if l.edfl_refined + l.edfl_refine_few_points + l.edfl_refine_not_one_object > 0 {
        let _ = writeln!(
            s,
            "- EDFL labels refined on the vehicles' own points (`kd_refine`): {} changed, {} left \
             for too few points, {} left on a cluster that is no single vehicle; {} lengths \
             measured by the points, {} labels lengthened from them.",
            l.edfl_refined,
            l.edfl_refine_few_points,
            l.edfl_refine_not_one_object,
            l.edfl_size_prior_shapes,
            l.edfl_lengthened,
        );
        if l.edfl_reoriented > 0 {
            let _ = writeln!(
                s,
                "- Of the changed, {} were first turned to the heading their points show \
                 (`kd_refine_reorient`).",
                l.edfl_reoriented
            );
        }
    }
    if !l.edfl_recall_by_kind.is_empty() {
        let cells: Vec<String> = l
            .edfl_recall_by_kind
            .iter()
            .map(|(kind, k)| {
                let pct = |n: u64| 100.0 * n as f64 / k.perfect.max(1) as f64;
                format!(
                    "{kind} {:.1} / {:.1} % of {}",
                    pct(k.covered_05),
                    pct(k.covered_07),
                    k.perfect
                )
            })
            .collect();
        let _ = writeln!(
            s,
            "- Perfect labels covered by an EDFL label, by body type (BEV IoU > 0.5 / > 0.7): {}.",
            cells.join(", ")
        );
    }
    let _ = writeln!(
        s,
        "- Student frames per vehicle: {:?}; EDFL training frames per vehicle: {:?}.",
        l.student_frames, l.edfl_frames
    );
}

/// How the three fusion methods' boxes fit the truth per cluster (pretrained maps).
fn fusion_fits_md(s: &mut String, r: &Results) {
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
}

/// The fusion methods on the perfect-FL maps, each detector alone on what it sees, the ceiling.
fn other_maps_md(s: &mut String, r: &Results) {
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
    if !r.detector_recall_by_kind.is_empty() {
        let models = [
            ("pretrained", "pretrained"),
            ("perfect_fl", "perfect FL"),
            ("edfl", "EDFL"),
            ("oracle", "oracle"),
        ];
        let per_model: Vec<String> = models
            .iter()
            .filter_map(|(key, label)| {
                let kinds = r.detector_recall_by_kind.get(*key)?;
                let per_kind: Vec<String> = kinds
                    .iter()
                    .map(|(kind, k)| {
                        let pct = |c: u64| 100.0 * c as f64 / k.objects.max(1) as f64;
                        format!("{kind} {:.1} / {:.1}", pct(k.bev), pct(k.three_d))
                    })
                    .collect();
                Some(format!("{label}: {}", per_kind.join(", ")))
            })
            .collect();
        let objects: Vec<String> = r
            .detector_recall_by_kind
            .values()
            .next()
            .into_iter()
            .flatten()
            .map(|(kind, k)| format!("{kind} {}", k.objects))
            .collect();
        let _ = writeln!(
            s,
            "- Each detector's own maps, the share of the objects the vehicle itself sees that \
             some box covers, by body type (BEV IoU > 0.7 / 3D IoU > 0.7, %; objects {}): {}.",
            objects.join(", "),
            per_model.join("; "),
        );
    }
    if let Some(c) = &r.ceiling {
        let _ = writeln!(
            s,
            "- Ceiling (an oracle detector: every object with ≥ 5 own points in the region, exact \
             box, score 1; all vehicles, AP_BEV / AP_3D): own map {} / {}, three-stage fused \
             map {} / {}. Truth for vehicle k is what any intelligent vehicle sees in k's region.",
            f1_ap(&c.own, false),
            f1_ap(&c.own, true),
            f1_ap(&c.three_stage, false),
            f1_ap(&c.three_stage, true),
        );
    }
}

/// Every FL run, round by round.
fn fl_rounds_md(s: &mut String, r: &Results) {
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
                "  round {}: lr {:.1e}, mean loss {:.3}, {}; update norms [{}]; ‖Δg‖ {:.3}{}{}",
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
                },
                if rd.bank_objects.is_empty() {
                    String::new()
                } else {
                    let b: Vec<String> = rd
                        .bank_objects
                        .iter()
                        .map(|(c, n)| format!("v{c} {n}"))
                        .collect();
                    format!("; objects to paste [{}]", b.join(", "))
                }
            );
        }
    }
}

/// A poisoned client, then pose noise.
fn robustness_md(s: &mut String, r: &Results, rob: &Robustness) {
    let _ = writeln!(s, "## Robustness\n");
    poisoned_client_md(s, r, rob);
    pose_noise_md(s, rob);
}

/// A poisoned client against the aggregators, beside the clean EDFL run.
fn poisoned_client_md(s: &mut String, r: &Results, rob: &Robustness) {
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
            f1_ap(&p.own_all, false),
            f1_ap(&p.own_all, true),
            f1_ap(&p.fused_all, false),
            f1_ap(&p.fused_all, true),
            p.delta_points[0],
            p.delta_points[1],
            p.delta_points[2],
            p.delta_points[3],
            if p.within_1_point { "yes" } else { "no" }
        );
    }
    let _ = writeln!(s);
}

/// The fusion methods' AP against pose noise.
fn pose_noise_md(s: &mut String, rob: &Robustness) {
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
                let _ = write!(s, " {} | {} |", f1_ap(a, false), f1_ap(a, true));
            }
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::fixture;

    /// Where each of `heads` starts in `md`, in order; panics on one that is missing.
    fn positions(md: &str, heads: &[&str]) -> Vec<usize> {
        heads
            .iter()
            .map(|h| {
                md.find(&format!("\n{h}\n"))
                    .or_else(|| md.starts_with(&format!("{h}\n")).then_some(0))
                    .unwrap_or_else(|| panic!("no line {h:?} in\n{md}"))
            })
            .collect()
    }

    #[test]
    fn the_sections_come_in_reading_order() {
        let md = markdown(&fixture::results());
        let heads = [
            "# The paper's comparison, reproduced: testville",
            "## AP_BEV @ IoU 0.7 (R40), per vehicle",
            "## AP_3D @ IoU 0.7 (R40), per vehicle",
            "## AP_3D @ IoU 0.7 (R40) per bin, all vehicles",
            "## AP_BEV @ IoU 0.7 (R40) per bin, all vehicles",
            "## The paper's claims, checked",
            "## The differences against the test frames' own spread",
            "## Diagnostics",
            "## Robustness",
            "### A poisoned client (vehicle 2 uploads a bad model every round, EDFL)",
        ];
        let at = positions(&md, &heads);
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{at:?}");
        assert!(md.contains("\n### Pose (GPS) noise on the three fusion methods"));
        assert!(!md.contains("## Choices made on validation"));
        assert!(
            md.ends_with(", `pose_noise.png` (AP vs pose noise).\n"),
            "{md}"
        );
    }

    #[test]
    fn numbers_are_points_with_one_decimal() {
        let md = markdown(&fixture::results());
        // AP_3D per vehicle: 0.1546 / 0.2546 / 0.2046 as points; no vehicle 2 for EDFL fusion.
        let per_vehicle = &md[md.find("## AP_3D @ IoU 0.7 (R40), per vehicle").unwrap()..];
        assert!(per_vehicle.starts_with(
            "## AP_3D @ IoU 0.7 (R40), per vehicle\n\n| scheme | vehicle 1 | vehicle 2 | all |\n\
             |---|---:|---:|---:|\n| No fusion / no FL | 15.5 | 25.5 | 20.5 |\n"
        ));
        assert!(per_vehicle.contains("\n| EDFL fusion | 35.0 | – | 40.0 |\n"));
        // Per bin: EDFL fusion 1 point under perfect-FL fusion in LR and LO, 3 elsewhere.
        assert!(md.contains(
            "\n| EDFL fusion | 39.0 | 39.0 | 41.0 | 39.0 | 39.0 | 41.0 | 39.0 | 39.0 |\n"
        ));
        assert!(md.contains("peak lr 1e-3 (round 1) → 1e-4 (round 3)"));
        assert!(
            md.contains(
                "Wall time 123 s on 2 threads (training frames 10 s, labels 0.3 s, FL 60 s"
            )
        );
        assert!(md.contains("Truth objects pooled over vehicles and test frames: 120."));
        // The jackknife: bold where the interval leaves 0 out.
        assert!(md.contains(
            "\n| Three-stage fusion − Mean fusion | **+5.00 [+3.04, +6.96]** | +3.00 [-0.50, +6.50] |\n"
        ));
        assert!(md.contains(
            "| edfl_nan | NaN (every 1000th value) | fedavg, norm bound 10 / 3x median | 3/3 (not \
             finite) | 35.0 | 25.0 | 57.5 | 40.0 | +0.0, +0.0, -0.5, +0.0 | yes |"
        ));
        assert!(md.contains("\n| method | σ=0 BEV | σ=0 3D | σ=0.5 BEV | σ=0.5 3D |\n"));
        assert!(md.contains("\n| Mean fusion | 50.0 | 30.0 | 25.0 | 12.5 |\n"));
        assert!(md.contains("own map 90.0 / 85.0, three-stage fused map 95.0 / 90.0."));
    }

    #[test]
    fn optional_sections_are_left_out() {
        let mut r = fixture::results();
        r.jackknife = None;
        r.robustness = None;
        r.ceiling = None;
        let md = markdown(&r);
        for h in [
            "## The differences against",
            "## Robustness",
            "Ceiling",
            "pose_noise",
        ] {
            assert!(!md.contains(h), "{h}");
        }
        assert!(md.ends_with("`bins_radar.png` (the eight bins per scheme).\n"));
        // The claims still come right after the per-bin tables.
        positions(&md, &["## The paper's claims, checked", "## Diagnostics"]);
    }

    #[test]
    fn notes_come_back_from_the_markdown() {
        let mut r = fixture::results();
        assert_eq!(notes_in_markdown(&markdown(&r)), None);
        let notes =
            "Chose lr 1e-3 on seeds 7717 and 4242.\n\n| lr | AP |\n|---|---|\n| 1e-3 | 36.1 |";
        r.run.notes = Some(format!("{notes}\n\n"));
        let md = markdown(&r);
        let at = positions(
            &md,
            &[
                "## Choices made on validation",
                "## The paper's claims, checked",
            ],
        );
        assert!(at[0] < at[1]);
        assert_eq!(notes_in_markdown(&md).as_deref(), Some(notes));
    }
}
