//! Fitting a [`NoiseModel`] from frames of seen truth and the real detector's boxes.

use super::{
    FLIP_THRESHOLD_RAD, FalsePositives, Hit, MATCH_DISTANCE_M, NOISE_MODEL_VERSION, NoiseModel,
    Provenance, Quantiles, SeenTruth, TruthBin, bin_of,
};
use invs_geometry::{Box3d, Detection, wrap_angle_rad_f32};
use std::f32::consts::PI;

/// The fit's bins and pooling rules.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    pub range_edges_m: Vec<f32>,
    pub visibility_edges: Vec<f32>,
    pub quantile_probs: Vec<f32>,
    pub match_distance_m: f32,
    /// A bin with fewer seen truths takes its range row's detection probability.
    pub min_truth_per_bin: u32,
    /// A bin with fewer matches takes its range row's errors (or the whole fit's).
    pub min_matches_per_bin: u32,
    /// Hits kept per bin (spread evenly over the bin's matches in frame order): the file's
    /// size against the variety of the sampled errors.
    pub max_hits_per_bin: u32,
    pub fov_deg: f32,
    pub fov_center_deg: f32,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            range_edges_m: vec![0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0],
            // The cast's fractions are k / 24 (invs_sim::visibility::RAYS); the last bin holds
            // the fully visible.
            visibility_edges: vec![0.0, 0.25, 0.5, 0.75, 0.999, 1.001],
            quantile_probs: vec![
                0.0, 0.01, 0.025, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.975,
                0.99, 1.0,
            ],
            match_distance_m: MATCH_DISTANCE_M,
            min_truth_per_bin: 20,
            min_matches_per_bin: 30,
            max_hits_per_bin: 64,
            fov_deg: 90.0,
            fov_center_deg: 0.0,
        }
    }
}

/// Matches detections to truth boxes: best score first, each detection takes the nearest
/// unmatched truth whose BEV centre is within `max_dist_m`. `out[i]` = the detection on truth
/// i (cleared and resized first).
pub fn match_detections(
    truth: &[Box3d],
    dets: &[Detection],
    max_dist_m: f32,
    order: &mut Vec<usize>,
    out: &mut Vec<Option<usize>>,
) {
    out.clear();
    out.resize(truth.len(), None);
    order.clear();
    order.extend(0..dets.len());
    order.sort_by(|&a, &b| dets[b].score.total_cmp(&dets[a].score).then(a.cmp(&b)));
    for &di in order.iter() {
        let c = dets[di].bbox.center_m.truncate();
        let best = truth
            .iter()
            .enumerate()
            .filter(|(ti, _)| out[*ti].is_none())
            .map(|(ti, t)| (ti, (t.center_m.truncate() - c).length()))
            .filter(|(_, d)| *d < max_dist_m)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((ti, _)) = best {
            out[ti] = Some(di);
        }
    }
}

/// The error samples of one bin.
#[derive(Debug, Clone, Default)]
struct Samples {
    truth: u32,
    detected: u32,
    flips: u32,
    along: Vec<f32>,
    across: Vec<f32>,
    dz: Vec<f32>,
    l: Vec<f32>,
    w: Vec<f32>,
    h: Vec<f32>,
    yaw: Vec<f32>,
    score: Vec<f32>,
}

impl Samples {
    fn add(&mut self, o: &Samples) {
        self.truth += o.truth;
        self.detected += o.detected;
        self.flips += o.flips;
        for (a, b) in [
            (&mut self.along, &o.along),
            (&mut self.across, &o.across),
            (&mut self.dz, &o.dz),
            (&mut self.l, &o.l),
            (&mut self.w, &o.w),
            (&mut self.h, &o.h),
            (&mut self.yaw, &o.yaw),
            (&mut self.score, &o.score),
        ] {
            a.extend_from_slice(b);
        }
    }
}

/// The error of detection `d` on truth `t`, into `s`.
fn record(s: &mut Samples, t: &Box3d, d: &Detection) {
    let r = t.center_m.truncate().length();
    let u = if r > 1e-3 {
        t.center_m.truncate() / r
    } else {
        glam::Vec2::X
    };
    let n = glam::Vec2::new(-u.y, u.x);
    let e = d.bbox.center_m.truncate() - t.center_m.truncate();
    s.detected += 1;
    s.along.push(e.dot(u));
    s.across.push(e.dot(n));
    s.dz.push(d.bbox.center_m.z - t.center_m.z);
    s.l.push(d.bbox.size_m.x / t.size_m.x);
    s.w.push(d.bbox.size_m.y / t.size_m.y);
    s.h.push(d.bbox.size_m.z / t.size_m.z);
    let dyaw = wrap_angle_rad_f32(d.bbox.yaw_rad - t.yaw_rad);
    if dyaw.abs() > FLIP_THRESHOLD_RAD {
        s.flips += 1;
        s.yaw.push(wrap_angle_rad_f32(dyaw - PI));
    } else {
        s.yaw.push(dyaw);
    }
    s.score.push(d.score);
}

/// Up to `max` of the bin's measured hits, evenly spread over them, rounded to 1e-3 (mm,
/// mrad, 0.1 % of a size), clamped to the file's limits.
fn hits_of(s: &Samples, max: usize) -> Vec<Hit> {
    let n = s.along.len();
    let keep = n.min(max);
    let r = |x: f32, lo: f32, hi: f32| ((x * 1000.0).round() / 1000.0).clamp(lo, hi);
    (0..keep)
        .map(|i| {
            let j = i * n / keep;
            [
                r(s.along[j], -10.0, 10.0),
                r(s.across[j], -10.0, 10.0),
                r(s.dz[j], -10.0, 10.0),
                r(s.l[j], 0.01, 20.0),
                r(s.w[j], 0.01, 20.0),
                r(s.h[j], 0.01, 20.0),
                r(s.yaw[j], -0.5 * PI, 0.5 * PI),
                r(s.score[j], 0.001, 1.0),
            ]
        })
        .collect()
}

/// Quantiles of `v` at `probs`, clamped to [lo, hi]; `neutral` everywhere when empty.
fn quantiles(v: &[f32], probs: &[f32], lo: f32, hi: f32, neutral: f32) -> Quantiles {
    if v.is_empty() {
        return Quantiles(vec![neutral; probs.len()]);
    }
    let mut s: Vec<f32> = v.iter().copied().filter(|x| x.is_finite()).collect();
    s.sort_by(f32::total_cmp);
    if s.is_empty() {
        return Quantiles(vec![neutral; probs.len()]);
    }
    let last = (s.len() - 1) as f32;
    Quantiles(
        probs
            .iter()
            .map(|&p| {
                let x = p * last;
                let i = x.floor() as usize;
                let j = (i + 1).min(s.len() - 1);
                let t = x - i as f32;
                (s[i] + t * (s[j] - s[i])).clamp(lo, hi)
            })
            .collect(),
    )
}

/// Accumulates frames, then [`NoiseModelFit::finish`] makes the model.
#[derive(Debug, Clone)]
pub struct NoiseModelFit {
    opts: FitOptions,
    bins: Vec<Samples>,
    fp_by_range: Vec<u64>,
    fp: Samples,
    fp_z: Vec<f32>,
    vehicle_frames: u64,
    /// Detections on truth the coarse cast called hidden: neither hits nor false positives.
    on_unseen: u64,
    boxes: Vec<Box3d>,
    order: Vec<usize>,
    matched: Vec<Option<usize>>,
    taken: Vec<bool>,
}

impl NoiseModelFit {
    pub fn new(opts: FitOptions) -> Self {
        let n = (opts.range_edges_m.len() - 1) * (opts.visibility_edges.len() - 1);
        Self {
            bins: vec![Samples::default(); n],
            fp_by_range: vec![0; opts.range_edges_m.len() - 1],
            opts,
            fp: Samples::default(),
            fp_z: Vec::new(),
            vehicle_frames: 0,
            on_unseen: 0,
            boxes: Vec::new(),
            order: Vec::new(),
            matched: Vec::new(),
            taken: Vec::new(),
        }
    }

    pub fn options(&self) -> &FitOptions {
        &self.opts
    }

    /// One vehicle frame: the truth it could see (`seen`), the other truth of its region that
    /// the coarse cast found hidden (`unseen`: a detection on one is no false positive, and
    /// no hit the model could make), and the detector's boxes.
    pub fn add_frame(&mut self, seen: &[SeenTruth], unseen: &[Box3d], dets: &[Detection]) {
        self.vehicle_frames += 1;
        self.boxes.clear();
        self.boxes.extend(seen.iter().map(|s| s.box_m));
        self.boxes.extend_from_slice(unseen);
        match_detections(
            &self.boxes,
            dets,
            self.opts.match_distance_m,
            &mut self.order,
            &mut self.matched,
        );
        self.taken.clear();
        self.taken.resize(dets.len(), false);
        let nv = self.opts.visibility_edges.len() - 1;
        for (i, m) in self.matched.iter().enumerate() {
            if let Some(d) = m {
                self.taken[*d] = true;
            }
            if i >= seen.len() {
                self.on_unseen += u64::from(m.is_some());
                continue;
            }
            let s = &seen[i];
            let r = bin_of(&self.opts.range_edges_m, s.range_m);
            let v = bin_of(&self.opts.visibility_edges, s.visible_fraction);
            let b = &mut self.bins[r * nv + v];
            b.truth += 1;
            if let Some(d) = m {
                record(b, &s.box_m, &dets[*d]);
            }
        }
        for (d, taken) in dets.iter().zip(&self.taken) {
            if *taken {
                continue;
            }
            let r = bin_of(
                &self.opts.range_edges_m,
                d.bbox.center_m.truncate().length(),
            );
            self.fp_by_range[r] += 1;
            self.fp.l.push(d.bbox.size_m.x);
            self.fp.w.push(d.bbox.size_m.y);
            self.fp.h.push(d.bbox.size_m.z);
            self.fp_z.push(d.bbox.center_m.z);
            self.fp.score.push(d.score);
        }
    }

    /// Vehicle frames added so far.
    pub fn vehicle_frames(&self) -> u64 {
        self.vehicle_frames
    }

    /// Detections that fell on truth the coarse cast called hidden.
    pub fn detections_on_unseen(&self) -> u64 {
        self.on_unseen
    }

    /// The model of the frames added.
    pub fn finish(&self, provenance: Provenance, note: &str) -> NoiseModel {
        let o = &self.opts;
        let probs = &o.quantile_probs;
        let nv = o.visibility_edges.len() - 1;
        let nr = o.range_edges_m.len() - 1;
        let mut all = Samples::default();
        let rows: Vec<Samples> = (0..nr)
            .map(|r| {
                let mut row = Samples::default();
                for b in &self.bins[r * nv..(r + 1) * nv] {
                    row.add(b);
                }
                all.add(&row);
                row
            })
            .collect();
        let detections = (0..nr * nv)
            .map(|i| {
                let own = &self.bins[i];
                let row = &rows[i / nv];
                let p_of = |s: &Samples| s.detected as f32 / s.truth.max(1) as f32;
                let p_detect = if own.truth >= o.min_truth_per_bin {
                    p_of(own)
                } else if row.truth >= o.min_truth_per_bin {
                    p_of(row)
                } else {
                    p_of(&all)
                };
                let (src, pooled) = if own.detected >= o.min_matches_per_bin {
                    (own, false)
                } else if row.detected >= o.min_matches_per_bin {
                    (row, true)
                } else {
                    (&all, true)
                };
                TruthBin {
                    truth: own.truth,
                    detected: own.detected,
                    p_detect: p_detect.clamp(0.0, 1.0),
                    pooled,
                    p_flip: src.flips as f32 / src.detected.max(1) as f32,
                    hits: hits_of(src, o.max_hits_per_bin as usize),
                }
            })
            .collect();
        let frames = self.vehicle_frames.max(1) as f32;
        let fp = &self.fp;
        let q = |v: &[f32], lo, hi, neutral| quantiles(v, probs, lo, hi, neutral);
        NoiseModel {
            version: NOISE_MODEL_VERSION,
            note: note.to_string(),
            provenance: Provenance {
                vehicle_frames: self.vehicle_frames,
                ..provenance
            },
            match_distance_m: o.match_distance_m,
            fov_deg: o.fov_deg,
            fov_center_deg: o.fov_center_deg,
            range_edges_m: o.range_edges_m.clone(),
            visibility_edges: o.visibility_edges.clone(),
            quantile_probs: probs.clone(),
            detections,
            false_positives: FalsePositives {
                per_frame_by_range: self
                    .fp_by_range
                    .iter()
                    .map(|&n| n as f32 / frames)
                    .collect(),
                count: self.fp_by_range.iter().sum::<u64>() as u32,
                l_m: q(&fp.l, 0.01, 30.0, 4.5),
                w_m: q(&fp.w, 0.01, 30.0, 1.9),
                h_m: q(&fp.h, 0.01, 30.0, 1.6),
                z_m: q(&self.fp_z, -30.0, 30.0, 0.0),
                score: q(&fp.score, 0.0, 1.0, 0.5),
            },
        }
    }
}
