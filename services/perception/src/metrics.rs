//! Held-out accuracy during training, scored by the evaluation crate's AP
//! ([`invs_eval::average_precision`], the one AP of the tree, DESIGN.md §8): every sample is a
//! frame, its boxes are the truth (none ignored), its detections are scored as they are.

use crate::dataset::Sample;
use invs_eval::{EvalFrame, IouKind, average_precision};
use invs_geometry::Detection;

/// The IoU a held-out match needs (greater than, as everywhere).
pub const HELD_OUT_IOU: f32 = 0.7;
/// The score above which the held-out recall counts a detection.
pub const RECALL_MIN_SCORE: f32 = 0.3;

/// One evaluation frame per sample: its boxes against `dets` (one list per sample).
pub fn eval_frames(samples: &[Sample], dets: Vec<Vec<Detection>>) -> Vec<EvalFrame> {
    samples
        .iter()
        .zip(dets)
        .map(|(s, d)| EvalFrame::new(s.boxes.clone(), d))
        .collect()
}

/// AP_R40 at `iou_threshold`; 0 when there is no truth.
pub fn r40(frames: &[EvalFrame], kind: IouKind, iou_threshold: f32) -> f32 {
    average_precision(frames, kind, iou_threshold)
        .r40
        .unwrap_or(0.0) as f32
}

/// Share of the truth matched (IoU > threshold, greedy by score) by detections scoring at
/// least `min_score`; 0 when there is no truth.
pub fn recall(frames: &[EvalFrame], kind: IouKind, iou_threshold: f32, min_score: f32) -> f32 {
    let kept: Vec<EvalFrame> = frames
        .iter()
        .map(|f| {
            let dets = f.dets.iter().filter(|d| d.score >= min_score).copied();
            EvalFrame::new(f.gt.clone(), dets.collect())
        })
        .collect();
    let r = average_precision(&kept, kind, iou_threshold);
    if r.num_gt == 0 {
        0.0
    } else {
        r.tp as f32 / r.num_gt as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::PointSource;
    use glam::Vec3;
    use invs_geometry::Box3d;

    fn car(x: f32) -> Box3d {
        Box3d::new(Vec3::new(x, 0.0, -1.0), Vec3::new(4.0, 1.8, 1.5), 0.0)
    }

    fn frame(truth: &[Box3d], dets: &[(Box3d, f32)]) -> Vec<EvalFrame> {
        let s = Sample {
            id: "0".into(),
            frame: 0,
            points: PointSource::Memory(Vec::new()),
            sensor_height_m: crate::frame::DEFAULT_SENSOR_HEIGHT_M,
            boxes: truth.to_vec(),
            ignore: Vec::new(),
        };
        let d = dets.iter().map(|&(b, p)| Detection::new(b, p)).collect();
        eval_frames(&[s], vec![d])
    }

    #[test]
    fn perfect_half_and_ranked_detections() {
        let truth = [car(10.0), car(20.0)];
        let perfect = frame(&truth, &[(truth[0], 0.9), (truth[1], 0.9)]);
        assert_eq!(r40(&perfect, IouKind::Bev, 0.7), 1.0);
        assert_eq!(r40(&perfect, IouKind::ThreeD, 0.7), 1.0);
        // One hit, one miss: recall reaches 0.5 → 20 of 40 recall points at precision 1.
        let half = frame(&truth, &[(car(10.0), 0.9)]);
        assert!((r40(&half, IouKind::Bev, 0.7) - 0.5).abs() < 1e-6);
        assert!((recall(&half, IouKind::Bev, 0.7, 0.1) - 0.5).abs() < 1e-6);
        assert_eq!(recall(&half, IouKind::Bev, 0.7, 0.95), 0.0);
        // A false positive ranked first: recall 0.5 at precision 1/2, recall 1 at precision
        // 2/3 → interpolated 2/3 everywhere.
        let fp_first = frame(
            &truth,
            &[(car(50.0), 0.95), (car(10.0), 0.9), (car(20.0), 0.8)],
        );
        let ap = r40(&fp_first, IouKind::Bev, 0.7);
        assert!((ap - 2.0 / 3.0).abs() < 1e-5, "{ap}");
        assert_eq!(r40(&frame(&[], &[(car(1.0), 0.5)]), IouKind::Bev, 0.7), 0.0);
    }
}
