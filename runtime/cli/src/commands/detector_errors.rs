//! `train --eval-only … --errors`: where a detector's boxes go wrong, per body type — the
//! axial heading error (|Δθ| folded into [0°, 90°]; 180° flips leave IoU unchanged, 90° ones
//! swap length and width) and the size error of the detection nearest each truth box; and for
//! the boxes with no detection on them, why (a detection below the score, one off-centre, none
//! near) and how many own points they had (a well-seen missed box is the detector's fault, a
//! few-point one may be the data's).
//!
//! The body type of a truth box is read from its height: the simulator's nominal heights
//! (`invs_sim::shapes::nominal_size_m`) are 1.45 / 1.75 / 2.1 / 3.3 m with a per-vehicle jitter of
//! ±4 %, so the classes do not overlap.

use invs_dataset::VehicleKind;
use invs_fusion::axial_heading_diff_rad;
use invs_geometry::{Box3d, Detection, bev_iou};
use invs_learning::PointCounter;
use invs_perception::dataset::Sample;
use invs_sim::shapes::nominal_size_m;

const KINDS: [VehicleKind; 4] = VehicleKind::ALL;
/// Upper edges (degrees) of the heading-error bins; the last bin ends at 90°.
const HEADING_EDGES_DEG: [f64; 5] = [5.0, 10.0, 20.0, 45.0, 70.0];
/// A detection counts as "on" a truth box when its centre is this close (BEV).
const MATCH_DISTANCE_M: f32 = 2.0;
/// A missed box with a detection of any score within this distance was found off-centre
/// (or weakly); beyond it, not at all.
const NEAR_MISS_DISTANCE_M: f32 = 5.0;

fn kind_of(b: &Box3d) -> VehicleKind {
    let h = b.size_m.z;
    *KINDS
        .iter()
        .min_by(|a, c| {
            let da = (nominal_size_m(**a).z - h).abs();
            let dc = (nominal_size_m(**c).z - h).abs();
            da.total_cmp(&dc)
        })
        .unwrap_or(&VehicleKind::Sedan)
}

#[derive(Default)]
struct KindErrors {
    truth: usize,
    matched: usize,
    iou_over_07: usize,
    heading_bins: [usize; HEADING_EDGES_DEG.len() + 1],
    /// Sums of detection / truth for l, w, h over matches whose heading error is < 20°.
    size_ratio_sum: [f64; 3],
    size_n: usize,
    /// Missed boxes by cause: a detection within `MATCH_DISTANCE_M` below the score, the
    /// nearest detection of any score `MATCH_DISTANCE_M..NEAR_MISS_DISTANCE_M` away, none nearer.
    missed_low_score: usize,
    missed_off_centre: usize,
    missed_none: usize,
    /// Own points of the matched and of the missed boxes (for their medians).
    points_matched: Vec<u32>,
    points_missed: Vec<u32>,
}

/// Why a truth box has no detection of the reporting score on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum MissCause {
    /// A detection is on it, below the score.
    LowScore,
    /// The nearest detection of any score is off its centre by up to `NEAR_MISS_DISTANCE_M`.
    OffCentre,
    /// Nothing was detected near it.
    None,
}

impl MissCause {
    /// The cause, from the BEV distance of the nearest detection of any score (∞ if none).
    fn of(nearest_any_m: f32) -> Self {
        if nearest_any_m < MATCH_DISTANCE_M {
            Self::LowScore
        } else if nearest_any_m < NEAR_MISS_DISTANCE_M {
            Self::OffCentre
        } else {
            Self::None
        }
    }
}

fn median(v: &mut [u32]) -> u32 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    v[v.len() / 2]
}

/// Prints, per body type, the match rate, BEV IoU > 0.7 rate, the heading error histogram and
/// the mean size ratios of the detection (score ≥ `min_score`) nearest each truth box, and why
/// the missed ones were missed. `dets` holds every decoded detection, below `min_score` too.
pub fn print(
    samples: &[Sample],
    dets: &[Vec<Detection>],
    min_score: f32,
) -> Result<(), invs_perception::dataset::DatasetError> {
    let mut per: Vec<KindErrors> = KINDS.iter().map(|_| KindErrors::default()).collect();
    let mut points = Vec::new();
    for (s, d) in samples.iter().zip(dets) {
        s.points_into(&mut points)?;
        for t in &s.boxes {
            let e = &mut per[KINDS.iter().position(|k| *k == kind_of(t)).unwrap_or(0)];
            e.truth += 1;
            let own_points = PointCounter::new(t, 0.0).count(&points, u32::MAX);
            let bev_dist = |x: &Detection| {
                let dx = x.bbox.center_m.x - t.center_m.x;
                let dy = x.bbox.center_m.y - t.center_m.y;
                (dx * dx + dy * dy).sqrt()
            };
            let near = d
                .iter()
                .filter(|x| x.score >= min_score)
                .map(|x| (bev_dist(x), x))
                .filter(|(dist, _)| *dist < MATCH_DISTANCE_M)
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let Some((_, x)) = near else {
                let nearest_any_m = d.iter().map(bev_dist).fold(f32::INFINITY, f32::min);
                *match MissCause::of(nearest_any_m) {
                    MissCause::LowScore => &mut e.missed_low_score,
                    MissCause::OffCentre => &mut e.missed_off_centre,
                    MissCause::None => &mut e.missed_none,
                } += 1;
                e.points_missed.push(own_points);
                continue;
            };
            e.matched += 1;
            e.points_matched.push(own_points);
            if bev_iou(&x.bbox, t) > 0.7 {
                e.iou_over_07 += 1;
            }
            let err_deg =
                axial_heading_diff_rad(x.bbox.yaw_rad as f64, t.yaw_rad as f64).to_degrees();
            let bin = HEADING_EDGES_DEG
                .iter()
                .position(|&edge| err_deg < edge)
                .unwrap_or(HEADING_EDGES_DEG.len());
            e.heading_bins[bin] += 1;
            if err_deg < 20.0 {
                for a in 0..3 {
                    e.size_ratio_sum[a] += (x.bbox.size_m[a] / t.size_m[a]) as f64;
                }
                e.size_n += 1;
            }
        }
    }
    println!(
        "errors of the nearest detection (score >= {min_score}, centre within {MATCH_DISTANCE_M} m), per body type:\n  \
         axial heading error in % of the matched, mean size detection/truth (heading error < 20°)"
    );
    println!(
        "  {:<6} {:>6} {:>8} {:>8} | {:>5} {:>5} {:>5} {:>5} {:>5} {:>5} | {:>5} {:>5} {:>5}",
        "kind",
        "truth",
        "matched",
        "IoU>0.7",
        "<5°",
        "5-10",
        "10-20",
        "20-45",
        "45-70",
        ">=70",
        "l",
        "w",
        "h"
    );
    for (k, e) in KINDS.iter().zip(&per) {
        let m = e.matched.max(1) as f64;
        let pct = |n: usize| 100.0 * n as f64 / m;
        let sn = e.size_n.max(1) as f64;
        println!(
            "  {:<6} {:>6} {:>7.1}% {:>7.1}% | {:>5.1} {:>5.1} {:>5.1} {:>5.1} {:>5.1} {:>5.1} | {:.3} {:.3} {:.3}",
            k.name(),
            e.truth,
            100.0 * e.matched as f64 / e.truth.max(1) as f64,
            100.0 * e.iou_over_07 as f64 / e.truth.max(1) as f64,
            pct(e.heading_bins[0]),
            pct(e.heading_bins[1]),
            pct(e.heading_bins[2]),
            pct(e.heading_bins[3]),
            pct(e.heading_bins[4]),
            pct(e.heading_bins[5]),
            e.size_ratio_sum[0] / sn,
            e.size_ratio_sum[1] / sn,
            e.size_ratio_sum[2] / sn,
        );
    }
    println!(
        "missed boxes by cause, in % of the truth: a detection within {MATCH_DISTANCE_M} m below the \
         score, the nearest {MATCH_DISTANCE_M}–{NEAR_MISS_DISTANCE_M} m off, none within \
         {NEAR_MISS_DISTANCE_M} m; median own points of the matched / missed"
    );
    println!(
        "  {:<6} {:>9} {:>10} {:>6} | {:>8} {:>7}",
        "kind", "low score", "off centre", "none", "matched", "missed"
    );
    for (k, e) in KINDS.iter().zip(per.iter_mut()) {
        let pct = |n: usize| 100.0 * n as f64 / e.truth.max(1) as f64;
        println!(
            "  {:<6} {:>8.1}% {:>9.1}% {:>5.1}% | {:>8} {:>7}",
            k.name(),
            pct(e.missed_low_score),
            pct(e.missed_off_centre),
            pct(e.missed_none),
            median(&mut e.points_matched),
            median(&mut e.points_missed),
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn a_miss_is_told_by_the_distance_of_the_nearest_detection() {
        assert_eq!(MissCause::of(0.3), MissCause::LowScore);
        assert_eq!(MissCause::of(MATCH_DISTANCE_M), MissCause::OffCentre);
        assert_eq!(MissCause::of(4.9), MissCause::OffCentre);
        assert_eq!(MissCause::of(NEAR_MISS_DISTANCE_M), MissCause::None);
        assert_eq!(MissCause::of(f32::INFINITY), MissCause::None);
        assert_eq!(median(&mut []), 0);
        assert_eq!(median(&mut [9, 1, 5]), 5);
    }

    #[test]
    fn body_type_is_read_from_height() {
        for k in KINDS {
            let n = nominal_size_m(k);
            for s in [0.96, 1.0, 1.04] {
                let b = Box3d::new(Vec3::ZERO, n * s, 0.0);
                assert_eq!(kind_of(&b), k, "{k:?} at scale {s}");
            }
        }
    }
}
