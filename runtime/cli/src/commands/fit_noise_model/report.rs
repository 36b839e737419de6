//! The noise model scored against the real detector on held-out validation frames: AP of both
//! lists under the one per-vehicle rule, recall and false positives by range, and the error
//! histograms of both side by side.

use super::{Record, sample_seed};
use invs_eval::{ApPair, Bin, BoxLimits, MapRule, Region, VehicleFrame, VehicleMap, VehicleTruth};
use invs_geometry::{Box3d, Detection, wrap_angle_rad_f32};
use invs_perception::noise_model::{NoiseModel, match_detections};
use serde::Serialize;

/// The paper's overlap threshold (as the experiment's).
pub const IOU: f32 = 0.7;

/// AP of the real and the model's lists in one bin.
#[derive(Debug, Clone, Serialize)]
pub struct ApRow {
    /// `fleet` (invs-eval's truth: some intelligent vehicle has ≥ 5 points on the object) or
    /// `own` (the vehicle itself has ≥ 5: the detector alone, as `train --eval-only`).
    pub truth: &'static str,
    pub bin: &'static str,
    pub real: ApPair,
    pub model: ApPair,
    /// A model fitted on the held-out frames themselves: what is left of the gap without the
    /// difference between the halves (the model's own limits).
    pub model_in_sample: ApPair,
}

/// One error's histogram, both lists, as shares of their matches per bin.
#[derive(Debug, Clone, Serialize)]
pub struct Histogram {
    pub name: &'static str,
    pub unit: &'static str,
    pub lo: f64,
    pub hi: f64,
    /// Shares per bin (values outside [lo, hi] land in the end bins).
    pub real: Vec<f64>,
    pub model: Vec<f64>,
    pub real_n: usize,
    pub model_n: usize,
    pub real_median: f64,
    pub model_median: f64,
    /// The 90th percentile of |value − reference| (0 for errors, 1 for ratios).
    pub real_p90_abs: f64,
    pub model_p90_abs: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ByRange {
    pub range_edges_m: Vec<f32>,
    pub seen_truth: Vec<usize>,
    pub real_recall: Vec<f64>,
    pub model_recall: Vec<f64>,
    pub real_fp_per_frame: Vec<f64>,
    pub model_fp_per_frame: Vec<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub note: &'static str,
    pub config: String,
    pub weights: String,
    pub scenario_seed: u64,
    pub fitted_frames: String,
    pub held_out_frames: String,
    pub held_out_vehicle_frames: usize,
    pub iou: f32,
    pub ap: Vec<ApRow>,
    pub by_range: ByRange,
    pub histograms: Vec<Histogram>,
    /// Real detections on truth the coarse cast called hidden (no noise-model list can make
    /// them): in the fitted half and in the held-out half, and the held-out half's real hits.
    pub real_hits_on_unseen_fit: u64,
    pub real_hits_on_unseen_held_out: usize,
    pub real_hits_held_out: usize,
}

/// Errors of matched detections, one list per quantity.
#[derive(Debug, Default)]
struct Errors {
    along: Vec<f64>,
    across: Vec<f64>,
    dz: Vec<f64>,
    yaw_deg: Vec<f64>,
    l: Vec<f64>,
    w: Vec<f64>,
    h: Vec<f64>,
    score: Vec<f64>,
    hits_by_range: Vec<usize>,
    fp_by_range: Vec<usize>,
    hits_on_unseen: usize,
}

impl Errors {
    fn new(range_bins: usize) -> Self {
        Self {
            hits_by_range: vec![0; range_bins],
            fp_by_range: vec![0; range_bins],
            ..Self::default()
        }
    }

    /// Matches `dets` to the record's truth (seen first, then the rest) as the fit does.
    fn add(&mut self, model: &NoiseModel, r: &Record, dets: &[Detection]) {
        let boxes: Vec<Box3d> = r
            .seen
            .iter()
            .map(|s| s.box_m)
            .chain(r.unseen.iter().copied())
            .collect();
        let (mut order, mut matched) = (Vec::new(), Vec::new());
        match_detections(
            &boxes,
            dets,
            model.match_distance_m,
            &mut order,
            &mut matched,
        );
        let mut taken = vec![false; dets.len()];
        for (i, m) in matched.iter().enumerate() {
            let Some(di) = *m else { continue };
            taken[di] = true;
            if i >= r.seen.len() {
                self.hits_on_unseen += 1;
                continue;
            }
            let t = &r.seen[i].box_m;
            let d = &dets[di].bbox;
            let c = t.center_m.truncate();
            let u = if c.length() > 1e-3 {
                c.normalize()
            } else {
                glam::Vec2::X
            };
            let e = d.center_m.truncate() - c;
            self.along.push(e.dot(u) as f64);
            self.across.push(e.dot(glam::Vec2::new(-u.y, u.x)) as f64);
            self.dz.push((d.center_m.z - t.center_m.z) as f64);
            self.yaw_deg
                .push(wrap_angle_rad_f32(d.yaw_rad - t.yaw_rad).to_degrees() as f64);
            self.l.push((d.size_m.x / t.size_m.x) as f64);
            self.w.push((d.size_m.y / t.size_m.y) as f64);
            self.h.push((d.size_m.z / t.size_m.z) as f64);
            self.score.push(dets[di].score as f64);
            self.hits_by_range
                [invs_perception::noise_model::bin_of(&model.range_edges_m, r.seen[i].range_m)] +=
                1;
        }
        for (d, t) in dets.iter().zip(&taken) {
            if !t {
                let range = d.bbox.center_m.truncate().length();
                self.fp_by_range
                    [invs_perception::noise_model::bin_of(&model.range_edges_m, range)] += 1;
            }
        }
    }
}

fn quantile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * p).round() as usize]
}

fn histogram(
    name: &'static str,
    unit: &'static str,
    (lo, hi, bins): (f64, f64, usize),
    reference: f64,
    real: &[f64],
    model: &[f64],
) -> Histogram {
    let shares = |v: &[f64]| {
        let mut h = vec![0.0; bins];
        for x in v {
            let i = (((x - lo) / (hi - lo)) * bins as f64).floor();
            h[(i.max(0.0) as usize).min(bins - 1)] += 1.0;
        }
        let n = v.len().max(1) as f64;
        h.iter().map(|c| c / n).collect::<Vec<f64>>()
    };
    let abs = |v: &[f64]| {
        v.iter()
            .map(|x| (x - reference).abs())
            .collect::<Vec<f64>>()
    };
    Histogram {
        name,
        unit,
        lo,
        hi,
        real: shares(real),
        model: shares(model),
        real_n: real.len(),
        model_n: model.len(),
        real_median: quantile(real, 0.5),
        model_median: quantile(model, 0.5),
        real_p90_abs: quantile(&abs(real), 0.9),
        model_p90_abs: quantile(&abs(model), 0.9),
    }
}

/// The model against the real detector on the held-out records.
pub fn score(
    cfg: &invs_scenario::Config,
    model: &NoiseModel,
    in_sample: &NoiseModel,
    held_out: &[&Record],
    real_hits_on_unseen_fit: u64,
) -> Report {
    let rule = MapRule::new(
        Region {
            x_m: cfg.scenario.region_x_m,
            y_m: cfg.scenario.region_y_m,
        },
        BoxLimits::default(),
    );
    let nr = model.range_bins();
    let (mut real_e, mut model_e) = (Errors::new(nr), Errors::new(nr));
    let (mut real_frames, mut model_frames, mut in_frames) = (Vec::new(), Vec::new(), Vec::new());
    let mut seen_by_range = vec![0usize; nr];
    let mut sampled = Vec::new();
    for r in held_out {
        model.sample(
            &r.seen,
            sample_seed(cfg.scenario.seed, r.frame, r.vehicle),
            &mut sampled,
        );
        real_e.add(model, r, &r.dets);
        model_e.add(model, r, &sampled);
        for s in &r.seen {
            seen_by_range[invs_perception::noise_model::bin_of(&model.range_edges_m, s.range_m)] +=
                1;
        }
        let truth = VehicleTruth::from_meta(&r.meta, r.ego, r.dense);
        real_frames.push(rule.vehicle_frame(&truth, VehicleMap::Own(&r.dets)));
        model_frames.push(rule.vehicle_frame(&truth, VehicleMap::Own(&sampled)));
        in_sample.sample(
            &r.seen,
            sample_seed(cfg.scenario.seed, r.frame, r.vehicle),
            &mut sampled,
        );
        in_frames.push(rule.vehicle_frame(&truth, VehicleMap::Own(&sampled)));
    }
    // The "own" truth: objects this vehicle itself has ≥ 5 points on.
    let own = |frames: &[VehicleFrame]| -> Vec<VehicleFrame> {
        frames
            .iter()
            .zip(held_out)
            .map(|(f, r)| {
                let mut f = f.clone();
                for (t, o) in f.truth.iter_mut().zip(&r.meta.objects) {
                    t.counts &= o.points >= invs_dataset::MIN_POINTS_SEEN;
                }
                f
            })
            .collect()
    };
    let (real_own, model_own, in_own) = (own(&real_frames), own(&model_frames), own(&in_frames));
    let mut ap = Vec::new();
    for bin in [
        Bin::All,
        Bin::Sr,
        Bin::Mr,
        Bin::Lr,
        Bin::No,
        Bin::Po,
        Bin::Lo,
    ] {
        ap.push(ApRow {
            truth: "own",
            bin: bin.name(),
            real: ApPair::of(&real_own, bin, IOU),
            model: ApPair::of(&model_own, bin, IOU),
            model_in_sample: ApPair::of(&in_own, bin, IOU),
        });
    }
    for bin in [Bin::All, Bin::Sr, Bin::Mr, Bin::Lr] {
        ap.push(ApRow {
            truth: "fleet",
            bin: bin.name(),
            real: ApPair::of(&real_frames, bin, IOU),
            model: ApPair::of(&model_frames, bin, IOU),
            model_in_sample: ApPair::of(&in_frames, bin, IOU),
        });
    }
    let frames = held_out.len().max(1) as f64;
    let rate = |hits: &[usize]| -> Vec<f64> {
        hits.iter()
            .zip(&seen_by_range)
            .map(|(h, n)| *h as f64 / (*n).max(1) as f64)
            .collect()
    };
    let per_frame = |fp: &[usize]| fp.iter().map(|n| *n as f64 / frames).collect();
    let (r, m) = (&real_e, &model_e);
    let histograms = vec![
        histogram(
            "centre error along the line of sight",
            "m",
            (-2.0, 2.0, 40),
            0.0,
            &r.along,
            &m.along,
        ),
        histogram(
            "centre error across the line of sight",
            "m",
            (-2.0, 2.0, 40),
            0.0,
            &r.across,
            &m.across,
        ),
        histogram("centre error in z", "m", (-1.0, 1.0, 40), 0.0, &r.dz, &m.dz),
        histogram(
            "heading error",
            "deg",
            (-180.0, 180.0, 72),
            0.0,
            &r.yaw_deg,
            &m.yaw_deg,
        ),
        histogram(
            "length detection / truth",
            "",
            (0.5, 1.5, 40),
            1.0,
            &r.l,
            &m.l,
        ),
        histogram(
            "width detection / truth",
            "",
            (0.5, 1.5, 40),
            1.0,
            &r.w,
            &m.w,
        ),
        histogram(
            "height detection / truth",
            "",
            (0.5, 1.5, 40),
            1.0,
            &r.h,
            &m.h,
        ),
        histogram(
            "score of the hits",
            "",
            (0.0, 1.0, 20),
            0.0,
            &r.score,
            &m.score,
        ),
    ];
    let first = held_out.first().map_or(0, |r| r.frame);
    let last = held_out.last().map_or(0, |r| r.frame);
    Report {
        note: super::NOTE,
        config: model.provenance.config.clone(),
        weights: model.provenance.weights.clone(),
        scenario_seed: model.provenance.scenario_seed,
        fitted_frames: model.provenance.frames.clone(),
        held_out_frames: format!("{first}-{last}"),
        held_out_vehicle_frames: held_out.len(),
        iou: IOU,
        ap,
        by_range: ByRange {
            range_edges_m: model.range_edges_m.clone(),
            seen_truth: seen_by_range.clone(),
            real_recall: rate(&r.hits_by_range),
            model_recall: rate(&m.hits_by_range),
            real_fp_per_frame: per_frame(&r.fp_by_range),
            model_fp_per_frame: per_frame(&m.fp_by_range),
        },
        histograms,
        real_hits_on_unseen_fit,
        real_hits_on_unseen_held_out: r.hits_on_unseen,
        real_hits_held_out: r.along.len(),
    }
}

fn pct(x: Option<f64>) -> String {
    x.map_or("  -  ".into(), |v| format!("{:5.1}", 100.0 * v))
}

/// The report's tables on stdout.
pub fn print(rep: &Report) {
    println!(
        "noise model vs real detector, held-out validation frames {} ({} vehicle frames; \
         synthetic load), AP R40 at IoU {}:",
        rep.held_out_frames, rep.held_out_vehicle_frames, rep.iou
    );
    println!("  truth  bin  | real BEV  3D   | model BEV  3D  | in-sample BEV  3D");
    for row in &rep.ap {
        println!(
            "  {:<6} {:<4} |    {} {} |     {} {} |         {} {}",
            row.truth,
            row.bin,
            pct(row.real.bev_r40),
            pct(row.real.three_d_r40),
            pct(row.model.bev_r40),
            pct(row.model.three_d_r40),
            pct(row.model_in_sample.bev_r40),
            pct(row.model_in_sample.three_d_r40)
        );
    }
    let b = &rep.by_range;
    println!("  range (m)      | recall real model | FP/frame real model");
    for i in 0..b.seen_truth.len() {
        println!(
            "  {:>4}-{:<4}      |       {:.3} {:.3} |        {:.3} {:.3}",
            b.range_edges_m[i],
            b.range_edges_m[i + 1],
            b.real_recall[i],
            b.model_recall[i],
            b.real_fp_per_frame[i],
            b.model_fp_per_frame[i]
        );
    }
    for h in &rep.histograms {
        println!(
            "  {:<40} median real {:+.3} model {:+.3}, p90 |dev| real {:.3} model {:.3} {}",
            h.name, h.real_median, h.model_median, h.real_p90_abs, h.model_p90_abs, h.unit
        );
    }
}
