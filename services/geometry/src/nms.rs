//! Greedy rotated NMS on the ground plane.

use crate::{Detection, bev_iou};

/// Keeps detections in descending score; drops any whose BEV IoU with a kept one exceeds
/// `iou_threshold`. Writes kept indices into `keep` (cleared first; reuse it to avoid allocating)
/// and uses `order` as scratch. Ties keep input order.
pub fn nms_bev_into(
    dets: &[Detection],
    iou_threshold: f32,
    max_keep: usize,
    order: &mut Vec<u32>,
    keep: &mut Vec<u32>,
) {
    order.clear();
    order.extend(0..dets.len() as u32);
    order.sort_by(|&a, &b| {
        dets[b as usize]
            .score
            .total_cmp(&dets[a as usize].score)
            .then(a.cmp(&b))
    });
    keep.clear();
    for &i in order.iter() {
        if keep.len() >= max_keep {
            break;
        }
        let d = &dets[i as usize];
        if keep
            .iter()
            .all(|&k| bev_iou(&dets[k as usize].bbox, &d.bbox) <= iou_threshold)
        {
            keep.push(i);
        }
    }
}

/// Allocating convenience wrapper around [`nms_bev_into`]: returns the kept detections.
pub fn nms_bev(dets: &[Detection], iou_threshold: f32, max_keep: usize) -> Vec<Detection> {
    let (mut order, mut keep) = (Vec::new(), Vec::new());
    nms_bev_into(dets, iou_threshold, max_keep, &mut order, &mut keep);
    keep.iter().map(|&i| dets[i as usize]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Box3d;
    use glam::Vec3;

    #[test]
    fn suppresses_overlaps_by_score() {
        let b = |x: f32, s: f32| {
            Detection::new(
                Box3d::new(Vec3::new(x, 0.0, 0.0), Vec3::new(4.0, 2.0, 1.5), 0.0),
                s,
            )
        };
        let dets = [b(0.0, 0.5), b(0.3, 0.9), b(10.0, 0.4)];
        let kept = nms_bev(&dets, 0.1, 10);
        assert_eq!(kept.len(), 2);
        assert_eq!(kept[0].score, 0.9);
        assert_eq!(kept[1].score, 0.4);
    }
}
