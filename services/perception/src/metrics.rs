//! Held-out accuracy during training: KITTI-like AP (DESIGN.md §8) over a set of frames —
//! detections of all frames sorted by score; each takes the unmatched truth box of its frame
//! with the highest IoU; TP when that IoU > threshold; AP_R40 from the interpolated precision.
//! (The evaluation crate owns the full evaluation with bins; this is the training monitor.)

use invs_geometry::{Box3d, Detection, bev_iou, iou_3d};

/// Which IoU an AP uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IouKind {
    Bev,
    ThreeD,
}

/// Detections and truth of one frame.
#[derive(Debug, Clone, Default)]
pub struct FrameResult {
    pub detections: Vec<Detection>,
    pub truth: Vec<Box3d>,
}

/// AP with 40 recall points (1/40 … 1) at `iou_threshold`.
pub fn average_precision_r40(frames: &[FrameResult], kind: IouKind, iou_threshold: f32) -> f32 {
    let n_truth: usize = frames.iter().map(|f| f.truth.len()).sum();
    if n_truth == 0 {
        return 0.0;
    }
    let mut order: Vec<(f32, usize, usize)> = frames
        .iter()
        .enumerate()
        .flat_map(|(fi, f)| {
            f.detections
                .iter()
                .enumerate()
                .map(move |(di, d)| (d.score, fi, di))
        })
        .collect();
    order.sort_by(|a, b| b.0.total_cmp(&a.0).then((a.1, a.2).cmp(&(b.1, b.2))));
    let mut matched: Vec<Vec<bool>> = frames.iter().map(|f| vec![false; f.truth.len()]).collect();
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut pr: Vec<(f32, f32)> = Vec::with_capacity(order.len());
    for &(_, fi, di) in &order {
        let d = &frames[fi].detections[di].bbox;
        let mut best: Option<(f32, usize)> = None;
        for (ti, t) in frames[fi].truth.iter().enumerate() {
            if matched[fi][ti] {
                continue;
            }
            let iou = match kind {
                IouKind::Bev => bev_iou(d, t),
                IouKind::ThreeD => iou_3d(d, t),
            };
            if best.is_none_or(|(b, _)| iou > b) {
                best = Some((iou, ti));
            }
        }
        match best {
            Some((iou, ti)) if iou > iou_threshold => {
                matched[fi][ti] = true;
                tp += 1;
            }
            _ => fp += 1,
        }
        pr.push((tp as f32 / n_truth as f32, tp as f32 / (tp + fp) as f32));
    }
    // Interpolated precision: running max from the right.
    for i in (0..pr.len().saturating_sub(1)).rev() {
        pr[i].1 = pr[i].1.max(pr[i + 1].1);
    }
    let mut ap = 0.0;
    for k in 1..=40 {
        let r = k as f32 / 40.0;
        let p = pr
            .iter()
            .find(|&&(rec, _)| rec >= r - 1e-6)
            .map_or(0.0, |&(_, p)| p);
        ap += p;
    }
    ap / 40.0
}

/// Fraction of truth boxes matched (IoU > threshold, greedy by score) by detections ≥ `min_score`.
pub fn recall(frames: &[FrameResult], kind: IouKind, iou_threshold: f32, min_score: f32) -> f32 {
    let filtered: Vec<FrameResult> = frames
        .iter()
        .map(|f| FrameResult {
            detections: f
                .detections
                .iter()
                .filter(|d| d.score >= min_score)
                .copied()
                .collect(),
            truth: f.truth.clone(),
        })
        .collect();
    let n: usize = frames.iter().map(|f| f.truth.len()).sum();
    if n == 0 {
        return 0.0;
    }
    let mut tp = 0usize;
    for f in &filtered {
        let mut used = vec![false; f.truth.len()];
        let mut dets = f.detections.clone();
        dets.sort_by(|a, b| b.score.total_cmp(&a.score));
        for d in &dets {
            let best = f
                .truth
                .iter()
                .enumerate()
                .filter(|(i, _)| !used[*i])
                .map(|(i, t)| {
                    let iou = match kind {
                        IouKind::Bev => bev_iou(&d.bbox, t),
                        IouKind::ThreeD => iou_3d(&d.bbox, t),
                    };
                    (iou, i)
                })
                .max_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((iou, i)) = best
                && iou > iou_threshold
            {
                used[i] = true;
                tp += 1;
            }
        }
    }
    tp as f32 / n as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn car(x: f32) -> Box3d {
        Box3d::new(Vec3::new(x, 0.0, -1.0), Vec3::new(4.0, 1.8, 1.5), 0.0)
    }

    #[test]
    fn perfect_half_and_ranked_detections() {
        let truth = vec![car(10.0), car(20.0)];
        let perfect = FrameResult {
            detections: truth.iter().map(|b| Detection::new(*b, 0.9)).collect(),
            truth: truth.clone(),
        };
        assert!(
            (average_precision_r40(std::slice::from_ref(&perfect), IouKind::Bev, 0.7) - 1.0).abs()
                < 1e-6
        );
        assert!((average_precision_r40(&[perfect], IouKind::ThreeD, 0.7) - 1.0).abs() < 1e-6);
        // One hit, one miss: recall reaches 0.5 → 20 of 40 recall points at precision 1.
        let half = FrameResult {
            detections: vec![Detection::new(car(10.0), 0.9)],
            truth: truth.clone(),
        };
        assert!(
            (average_precision_r40(std::slice::from_ref(&half), IouKind::Bev, 0.7) - 0.5).abs()
                < 1e-6
        );
        assert!((recall(&[half], IouKind::Bev, 0.7, 0.1) - 0.5).abs() < 1e-6);
        // A false positive ranked first halves precision at every recall.
        let fp_first = FrameResult {
            detections: vec![
                Detection::new(car(50.0), 0.95),
                Detection::new(car(10.0), 0.9),
                Detection::new(car(20.0), 0.8),
            ],
            truth,
        };
        let ap = average_precision_r40(&[fp_first], IouKind::Bev, 0.7);
        // recall 0.5 at precision 1/2, recall 1 at precision 2/3 → interpolated 2/3 everywhere.
        assert!((ap - 2.0 / 3.0).abs() < 1e-5, "{ap}");
    }
}
