//! The KITTI devkit's difficulty levels for the `Car` class, for real KITTI labels.
//!
//! DESIGN.md §8's rule counts every `Car` line, which suits the simulator's labels (every box
//! holds points). Real KITTI labels are written for the camera: far cars smaller than 25 px
//! are left unlabelled or fall in `DontCare` regions, vans are their own class, and the
//! benchmark scores cars at three levels. A LiDAR detector's boxes on those far objects are
//! false positives under §8 but not in the benchmark. The filtering here is the devkit's
//! (`evaluate_object.cpp`, `clean_data` and the `DontCare` step of `compute_statistics`):
//!
//! - truth: a `Car` counts at a level when its 2D box is taller than the level's minimum and
//!   its occlusion and truncation are within the level's limits; other `Car`s and every `Van`
//!   (the neighbouring class) are ignored: a detection on them is neither TP nor FP;
//! - detections: a `Car` box whose projection is shorter than the minimum height, or that lies
//!   over half inside a `DontCare` region, is dropped when it matches no truth.
//!
//! The matching and the AP stay §8's ([`crate::ap`]): detections claim truth in score order,
//! where the devkit lets each truth pick its detection. On a frame those orders rarely differ.

use crate::ap::EvalFrame;
use invs_dataset::comparison_box;
use invs_geometry::Detection;
use invs_kitti::KittiLabel;
use serde::Serialize;

/// A difficulty level of the KITTI object benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum Difficulty {
    Easy,
    Moderate,
    Hard,
}

impl Difficulty {
    pub const ALL: [Difficulty; 3] = [Difficulty::Easy, Difficulty::Moderate, Difficulty::Hard];

    pub fn name(self) -> &'static str {
        match self {
            Difficulty::Easy => "easy",
            Difficulty::Moderate => "moderate",
            Difficulty::Hard => "hard",
        }
    }

    /// The 2D box must be taller than this (pixels).
    pub fn min_height_px(self) -> f32 {
        match self {
            Difficulty::Easy => 40.0,
            Difficulty::Moderate | Difficulty::Hard => 25.0,
        }
    }

    /// Largest occlusion state counted (0 visible, 1 partly, 2 largely occluded).
    pub fn max_occlusion(self) -> i32 {
        match self {
            Difficulty::Easy => 0,
            Difficulty::Moderate => 1,
            Difficulty::Hard => 2,
        }
    }

    /// Largest fraction outside the image counted.
    pub fn max_truncation(self) -> f32 {
        match self {
            Difficulty::Easy => 0.15,
            Difficulty::Moderate => 0.3,
            Difficulty::Hard => 0.5,
        }
    }

    /// `true` when a `Car` truth line counts at this level.
    pub fn counts(self, l: &KittiLabel) -> bool {
        l.occluded <= self.max_occlusion()
            && l.truncated <= self.max_truncation()
            && height_px(l) > self.min_height_px()
    }
}

fn height_px(l: &KittiLabel) -> f32 {
    l.bbox_px[3] - l.bbox_px[1]
}

/// Intersection of two image boxes over the area of `a` (the devkit's criterion 0).
fn overlap_of_first(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let area = (a[2] - a[0]) * (a[3] - a[1]);
    if area > 0.0 { w * h / area } else { 0.0 }
}

/// One frame's label lines as written: the truth (every class, `DontCare` too) and the
/// detections (with scores).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct KittiLines {
    pub truth: Vec<KittiLabel>,
    pub dets: Vec<KittiLabel>,
}

/// One frame's truth and detection lines (detections carry scores) scored at `level`.
pub fn eval_frame(truth: &[KittiLabel], dets: &[KittiLabel], level: Difficulty) -> EvalFrame {
    let mut f = EvalFrame::default();
    let mut dont_care: Vec<[f32; 4]> = Vec::new();
    for l in truth {
        match l.kind.as_str() {
            "Car" => {
                f.gt.push(comparison_box(l));
                f.gt_ignore.push(!level.counts(l));
            }
            "Van" => {
                f.gt.push(comparison_box(l));
                f.gt_ignore.push(true);
            }
            "DontCare" => dont_care.push(l.bbox_px),
            _ => {}
        }
    }
    for d in dets.iter().filter(|d| d.is_car()) {
        f.dets
            .push(Detection::new(comparison_box(d), d.score.unwrap_or(0.0)));
        let small = height_px(d) < level.min_height_px();
        let in_dont_care = dont_care
            .iter()
            .any(|r| overlap_of_first(&d.bbox_px, r) > 0.5);
        f.det_ignore.push(small || in_dont_care);
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ap::{IouKind, average_precision};
    use invs_kitti::parse_labels;

    fn labels(text: &str) -> Vec<KittiLabel> {
        parse_labels(text, "test").unwrap()
    }

    // A visible car 10 m ahead (2D box 120 px tall), a largely occluded one, a van, and a
    // DontCare region far right.
    const TRUTH: &str = "\
Car 0.00 0 0.0 500 150 700 270 1.5 1.6 3.9 0.0 1.7 10.0 0.0
Car 0.00 2 0.0 100 160 200 230 1.5 1.6 3.9 -6.0 1.7 15.0 0.0
Van 0.00 0 0.0 750 160 850 240 2.0 1.9 5.0 5.0 1.7 20.0 0.0
DontCare -1 -1 -10 1000 170 1100 200 -1 -1 -1 -1000 -1000 -1000 -10
";

    #[test]
    fn levels_count_what_the_devkit_counts() {
        let t = labels(TRUTH);
        assert!(Difficulty::Easy.counts(&t[0]) && Difficulty::Hard.counts(&t[0]));
        assert!(!Difficulty::Moderate.counts(&t[1]) && Difficulty::Hard.counts(&t[1]));
        // 25 px is not taller than 25 px.
        let mut short = t[0].clone();
        short.bbox_px = [500.0, 150.0, 700.0, 175.0];
        assert!(!Difficulty::Hard.counts(&short));
        short.bbox_px[3] = 175.5;
        assert!(Difficulty::Hard.counts(&short) && !Difficulty::Easy.counts(&short));
    }

    #[test]
    fn far_small_van_and_dont_care_boxes_are_not_false_positives() {
        let t = labels(TRUTH);
        let det = |line: &str| labels(line).remove(0);
        let dets = vec![
            // On the visible car: TP.
            det("Car 0 0 0 500 150 700 270 1.5 1.6 3.9 0.0 1.7 10.0 0.0 0.9"),
            // On the van: ignored.
            det("Car 0 0 0 750 160 850 240 2.0 1.9 5.0 5.0 1.7 20.0 0.0 0.8"),
            // Far and 20 px tall, on nothing: ignored.
            det("Car 0 0 0 600 180 640 200 1.5 1.6 3.9 1.0 1.7 50.0 0.0 0.7"),
            // Inside the DontCare region: ignored.
            det("Car 0 0 0 1010 172 1090 198 1.5 1.6 3.9 12.0 1.7 40.0 0.0 0.6"),
            // Tall, on nothing: FP.
            det("Car 0 0 0 300 150 400 260 1.5 1.6 3.9 -3.0 1.7 12.0 0.0 0.5"),
        ];
        let moderate = eval_frame(&t, &dets, Difficulty::Moderate);
        assert_eq!(moderate.gt_ignore, vec![false, true, true]);
        assert_eq!(moderate.det_ignore, vec![false, false, true, true, false]);
        let r = average_precision(&[moderate], IouKind::Bev, 0.7);
        assert_eq!((r.num_gt, r.tp, r.fp), (1, 1, 1));
        // At the first detection precision is 1 and recall 1: AP 1 however the FP ranks after.
        assert_eq!(r.r40, Some(1.0));
        // Under §8's rule all five count: the van and far boxes are false positives.
        let plain = EvalFrame::new(
            t.iter()
                .filter(|l| l.is_car())
                .map(comparison_box)
                .collect(),
            dets.iter()
                .map(|d| Detection::new(comparison_box(d), d.score.unwrap()))
                .collect(),
        );
        let r = average_precision(&[plain], IouKind::Bev, 0.7);
        assert_eq!((r.num_gt, r.tp, r.fp), (2, 1, 4));
        // Hard counts the occluded car too, which no detection finds.
        let hard = average_precision(
            &[eval_frame(&t, &dets, Difficulty::Hard)],
            IouKind::Bev,
            0.7,
        );
        assert_eq!((hard.num_gt, hard.tp), (2, 1));
    }
}
