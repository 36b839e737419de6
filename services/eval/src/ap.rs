//! Average precision, KITTI-like, exactly as DESIGN.md §8 defines it.
//!
//! Detections of all frames are pooled and sorted by score, highest first. Each takes the
//! not-yet-matched truth box of its own frame with the highest IoU; when that IoU is **greater**
//! than the threshold it is a true positive (or, if that truth is ignored, it is dropped and the
//! truth consumed, as in the devkit), otherwise a false positive (or dropped, if the detection
//! itself is marked ignorable). The precision–recall curve is sampled after each run of equal
//! scores (so the order of tied detections, and of frames, cannot change the result), precision
//! is interpolated as the running maximum from the right, and AP_R40 averages it at recall
//! 1/40 … 1, AP_R11 at 0, 0.1 … 1.

use invs_geometry::{Box3d, Detection, bev_iou, iou_3d};
use serde::Serialize;

/// Which overlap decides a match.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum IouKind {
    /// Rotated IoU of the ground-plane footprints.
    Bev,
    /// Rotated BEV intersection × z overlap over the union volume.
    ThreeD,
}

impl IouKind {
    pub fn iou(self, a: &Box3d, b: &Box3d) -> f32 {
        match self {
            IouKind::Bev => bev_iou(a, b),
            IouKind::ThreeD => iou_3d(a, b),
        }
    }
}

/// One frame's truth and detections, in one common frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvalFrame {
    pub gt: Vec<Box3d>,
    /// Per truth box: ignored (outside the bin, or not knowable): a detection matched to it is
    /// neither TP nor FP. Empty = none ignored.
    pub gt_ignore: Vec<bool>,
    pub dets: Vec<Detection>,
    /// Per detection: dropped instead of counted as FP when it matches no truth (e.g. outside a
    /// distance bin). Empty = none.
    pub det_ignore: Vec<bool>,
}

impl EvalFrame {
    pub fn new(gt: Vec<Box3d>, dets: Vec<Detection>) -> Self {
        Self {
            gt,
            dets,
            ..Default::default()
        }
    }
}

/// AP and the counts behind it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ApResult {
    /// Truth boxes that count (not ignored).
    pub num_gt: usize,
    /// Detections given (ignored or not).
    pub num_det: usize,
    pub tp: usize,
    pub fp: usize,
    /// `None` when there is no truth to recall.
    pub r40: Option<f64>,
    pub r11: Option<f64>,
}

/// What became of one detection of a frame (see [`FrameMatches`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Tp,
    Fp,
    /// Matched an ignored truth box, or unmatched and ignored itself: neither TP nor FP.
    Ignored,
}

/// One frame matched: its counting truth boxes and each detection's score and outcome. A
/// frame's matching does not depend on the other frames (detections claim truth boxes in score
/// order within their frame), so AP over any reweighting of the frames is
/// [`SortedMatches::evaluate`] over their matches, without matching again.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameMatches {
    pub num_gt: usize,
    pub dets: Vec<(f32, Outcome)>,
}

impl FrameMatches {
    /// Greedy matching of `f` by descending score (ties by index); TP iff IoU > threshold.
    pub fn of(f: &EvalFrame, kind: IouKind, iou_threshold: f32) -> Self {
        let num_gt = (0..f.gt.len())
            .filter(|&i| !f.gt_ignore.get(i).copied().unwrap_or(false))
            .count();
        let mut order: Vec<u32> = (0..f.dets.len() as u32).collect();
        order.sort_unstable_by(|&a, &b| {
            f.dets[b as usize]
                .score
                .total_cmp(&f.dets[a as usize].score)
                .then(a.cmp(&b))
        });
        let mut matched = vec![false; f.gt.len()];
        let mut dets = Vec::with_capacity(order.len());
        for di in order {
            let d = &f.dets[di as usize];
            let mut best: Option<(usize, f32)> = None;
            for (gi, g) in f.gt.iter().enumerate() {
                if matched[gi] {
                    continue;
                }
                let iou = kind.iou(&d.bbox, g);
                if best.is_none_or(|(_, b)| iou > b) {
                    best = Some((gi, iou));
                }
            }
            let outcome = match best {
                Some((gi, iou)) if iou > iou_threshold => {
                    matched[gi] = true;
                    if f.gt_ignore.get(gi).copied().unwrap_or(false) {
                        Outcome::Ignored
                    } else {
                        Outcome::Tp
                    }
                }
                _ if f.det_ignore.get(di as usize).copied().unwrap_or(false) => Outcome::Ignored,
                _ => Outcome::Fp,
            };
            dets.push((d.score, outcome));
        }
        Self { num_gt, dets }
    }
}

/// AP over `frames` with overlap `kind` and threshold `iou_threshold` (TP iff IoU > threshold).
pub fn average_precision(frames: &[EvalFrame], kind: IouKind, iou_threshold: f32) -> ApResult {
    let matches: Vec<FrameMatches> = frames
        .iter()
        .map(|f| FrameMatches::of(f, kind, iou_threshold))
        .collect();
    SortedMatches::new(&matches).evaluate(&vec![1; matches.len()])
}

/// Every detection of a set of matched frames in one descending score order, so that AP over
/// any reweighting of the frames (frame i counted `w[i]` times: 0 leaves it out) is one
/// linear pass ([`SortedMatches::evaluate`]), not a sort.
#[derive(Debug, Clone, Default)]
pub struct SortedMatches {
    /// (score, frame index, outcome), score descending.
    dets: Vec<(f32, u32, Outcome)>,
    num_gt: Vec<usize>,
}

impl SortedMatches {
    pub fn new(frames: &[FrameMatches]) -> Self {
        let mut dets: Vec<(f32, u32, Outcome)> = frames
            .iter()
            .enumerate()
            .flat_map(|(i, m)| m.dets.iter().map(move |&(s, o)| (s, i as u32, o)))
            .collect();
        dets.sort_unstable_by(|a, b| b.0.total_cmp(&a.0));
        Self {
            dets,
            num_gt: frames.iter().map(|m| m.num_gt).collect(),
        }
    }

    /// AP and its counts with frame i counted `weights[i]` times.
    ///
    /// # Panics
    /// If `weights` does not have one entry per frame.
    pub fn evaluate(&self, weights: &[u32]) -> ApResult {
        let (items, num_gt) = self.weighted(weights);
        let (tp, fp, ap) = curve_ap(items, num_gt);
        ApResult {
            num_gt,
            num_det: self
                .dets
                .iter()
                .map(|&(_, i, _)| weights[i as usize] as usize)
                .sum(),
            tp,
            fp,
            r40: ap.map(|a| a.r40),
            r11: ap.map(|a| a.r11),
        }
    }

    /// AP R40 with frame i counted `weights[i]` times (`None` without truth).
    pub fn r40(&self, weights: &[u32]) -> Option<f64> {
        self.evaluate(weights).r40
    }

    /// The all-point AP (area under the interpolated curve) with the same weights.
    pub fn all_points(&self, weights: &[u32]) -> Option<f64> {
        let (items, num_gt) = self.weighted(weights);
        curve_ap(items, num_gt).2.map(|a| a.area)
    }

    fn weighted<'a>(
        &'a self,
        weights: &'a [u32],
    ) -> (impl Iterator<Item = (f32, Outcome, usize)> + 'a, usize) {
        assert_eq!(weights.len(), self.num_gt.len(), "one weight per frame");
        let num_gt = self
            .num_gt
            .iter()
            .zip(weights)
            .map(|(&g, &w)| g * w as usize)
            .sum();
        let items = self
            .dets
            .iter()
            .map(move |&(s, i, o)| (s, o, weights[i as usize] as usize));
        (items, num_gt)
    }
}

/// TP, FP and (R40, R11) of detections in descending score order, each `(score, outcome,
/// count)`; the curve gets a point after the last detection of each tie.
fn curve_ap(
    items: impl Iterator<Item = (f32, Outcome, usize)>,
    num_gt: usize,
) -> (usize, usize, Option<CurveAp>) {
    let (mut tp, mut fp) = (0usize, 0usize);
    let mut curve: Vec<(f64, f64)> = Vec::new(); // (recall, precision)
    let mut items = items.peekable();
    while let Some((score, outcome, n)) = items.next() {
        match outcome {
            Outcome::Tp => tp += n,
            Outcome::Fp => fp += n,
            Outcome::Ignored => {}
        }
        let last_of_tie = items.peek().is_none_or(|next| next.0 != score);
        if last_of_tie && tp + fp > 0 && num_gt > 0 {
            curve.push((tp as f64 / num_gt as f64, tp as f64 / (tp + fp) as f64));
        }
    }
    if num_gt == 0 {
        return (tp, fp, None);
    }
    // Running maximum from the right.
    for i in (0..curve.len().saturating_sub(1)).rev() {
        curve[i].1 = curve[i].1.max(curve[i + 1].1);
    }
    let at = |r: f64| -> f64 {
        // First point whose recall reaches r (recall is non-decreasing along the curve).
        let i = curve.partition_point(|&(rec, _)| rec < r - 1e-12);
        curve.get(i).map_or(0.0, |&(_, p)| p)
    };
    let r40 = (1..=40).map(|i| at(i as f64 / 40.0)).sum::<f64>() / 40.0;
    let r11 = (0..=10).map(|i| at(i as f64 / 10.0)).sum::<f64>() / 11.0;
    let mut area = 0.0;
    let mut prev_recall = 0.0;
    for &(r, p) in &curve {
        area += (r - prev_recall) * p;
        prev_recall = r;
    }
    (tp, fp, Some(CurveAp { r40, r11, area }))
}

/// AP summaries of one interpolated precision-recall curve.
#[derive(Debug, Clone, Copy, PartialEq)]
struct CurveAp {
    r40: f64,
    r11: f64,
    /// The area under the interpolated curve (all-point AP, as VOC 2010+): no fixed recall
    /// levels, so it moves smoothly when a few truth boxes are added or taken away.
    area: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use proptest::prelude::*;

    fn car(x: f32, y: f32) -> Box3d {
        Box3d::new(Vec3::new(x, y, -1.7), Vec3::new(4.5, 1.8, 1.6), 0.0)
    }

    #[test]
    fn hand_computed_curve() {
        // 2 truths; detections: TP (0.9), FP (0.8), TP (0.7).
        // Curve: (0.5, 1.0), (0.5, 0.5), (1.0, 0.667) → interpolated 1.0, 0.667, 0.667.
        let f = EvalFrame::new(
            vec![car(10.0, 0.0), car(20.0, 5.0)],
            vec![
                Detection::new(car(10.0, 0.0), 0.9),
                Detection::new(car(40.0, 0.0), 0.8),
                Detection::new(car(20.0, 5.0), 0.7),
            ],
        );
        let r = average_precision(std::slice::from_ref(&f), IouKind::ThreeD, 0.7);
        assert_eq!((r.tp, r.fp, r.num_gt), (2, 1, 2));
        let want40 = (20.0 * 1.0 + 20.0 * (2.0 / 3.0)) / 40.0;
        assert!((r.r40.unwrap() - want40).abs() < 1e-12);
        // R11: recall 0..0.5 → 1.0 (6 points), 0.6..1.0 → 2/3 (5 points).
        let want11 = (6.0 + 5.0 * (2.0 / 3.0)) / 11.0;
        assert!((r.r11.unwrap() - want11).abs() < 1e-12);
        // All-point: recall 0 → 0.5 at 1.0, 0.5 → 1.0 at 2/3.
        let m = FrameMatches::of(&f, IouKind::ThreeD, 0.7);
        let area = SortedMatches::new(&[m]).all_points(&[1]).unwrap();
        assert!((area - (0.5 + 0.5 * 2.0 / 3.0)).abs() < 1e-12, "{area}");
    }

    #[test]
    fn threshold_is_strict_and_duplicates_are_false_positives() {
        let g = car(10.0, 0.0);
        // Shift along x until BEV IoU is exactly 0.5: overlap 3.0 of 4.5 → 3/(6) = 0.5.
        let d = Box3d::new(Vec3::new(11.5, 0.0, -1.7), g.size_m, 0.0);
        assert!((bev_iou(&g, &d) - 0.5).abs() < 1e-6);
        let f = EvalFrame::new(vec![g], vec![Detection::new(d, 0.5)]);
        let at = |t| average_precision(std::slice::from_ref(&f), IouKind::Bev, t);
        assert_eq!(at(0.49).tp, 1);
        assert_eq!(at(0.5).tp, 0);
        let f = EvalFrame::new(
            vec![g],
            vec![Detection::new(g, 0.9), Detection::new(g, 0.8)],
        );
        let r = average_precision(&[f], IouKind::ThreeD, 0.7);
        assert_eq!((r.tp, r.fp), (1, 1));
        assert_eq!(r.r40, Some(1.0));
    }

    #[test]
    fn ignored_truth_drops_its_detection() {
        let mut f = EvalFrame::new(
            vec![car(10.0, 0.0), car(30.0, 0.0)],
            vec![
                Detection::new(car(10.0, 0.0), 0.9),
                Detection::new(car(30.0, 0.0), 0.95),
            ],
        );
        f.gt_ignore = vec![false, true];
        let r = average_precision(&[f.clone()], IouKind::ThreeD, 0.7);
        assert_eq!((r.num_gt, r.tp, r.fp), (1, 1, 0));
        assert_eq!(r.r40, Some(1.0));
        // An ignorable detection that matches nothing is dropped, not a FP.
        f.dets.push(Detection::new(car(60.0, 0.0), 0.99));
        f.det_ignore = vec![false, false, true];
        let r = average_precision(&[f.clone()], IouKind::ThreeD, 0.7);
        assert_eq!((r.tp, r.fp), (1, 0));
        f.det_ignore.clear();
        let r = average_precision(&[f], IouKind::ThreeD, 0.7);
        assert_eq!((r.tp, r.fp), (1, 1));
        assert!(r.r40.unwrap() < 1.0);
    }

    #[test]
    fn no_truth_gives_none_and_no_detections_give_zero() {
        let f = EvalFrame::new(vec![], vec![Detection::new(car(1.0, 1.0), 0.5)]);
        assert_eq!(average_precision(&[f], IouKind::Bev, 0.7).r40, None);
        let f = EvalFrame::new(vec![car(1.0, 1.0)], vec![]);
        assert_eq!(average_precision(&[f], IouKind::Bev, 0.7).r40, Some(0.0));
    }

    fn random_frames() -> impl Strategy<Value = Vec<EvalFrame>> {
        // Truth on a grid (no overlaps); detections near some truths, some far off.
        prop::collection::vec(
            prop::collection::vec(
                (0u8..8, 0u8..4, -0.6f32..0.6, 0.01f32..0.99, any::<bool>()),
                0..8,
            ),
            1..6,
        )
        .prop_map(|frames| {
            frames
                .into_iter()
                .map(|objs| {
                    let mut gt = Vec::new();
                    let mut dets = Vec::new();
                    for (i, (gx, gy, dx, s, has_gt)) in objs.into_iter().enumerate() {
                        let g = car(gx as f32 * 10.0, gy as f32 * 5.0 + i as f32 * 0.0);
                        if has_gt && !gt.contains(&g) {
                            gt.push(g);
                        }
                        dets.push(Detection::new(car(g.center_m.x + dx, g.center_m.y), s));
                    }
                    EvalFrame::new(gt, dets)
                })
                .collect()
        })
    }

    /// The implementation before per-frame matching (one greedy pass over all frames in
    /// global score order), kept as the oracle of [`average_precision`] and
    /// [`SortedMatches::evaluate`].
    fn global_greedy_ap(frames: &[EvalFrame], kind: IouKind, iou_threshold: f32) -> ApResult {
        let num_gt: usize = frames
            .iter()
            .map(|f| {
                (0..f.gt.len())
                    .filter(|&i| !f.gt_ignore.get(i).copied().unwrap_or(false))
                    .count()
            })
            .sum();
        let num_det: usize = frames.iter().map(|f| f.dets.len()).sum();
        let mut order: Vec<(f32, u32, u32)> = Vec::with_capacity(num_det);
        for (fi, f) in frames.iter().enumerate() {
            for (di, d) in f.dets.iter().enumerate() {
                order.push((d.score, fi as u32, di as u32));
            }
        }
        // Score descending; ties by frame then index, which only orders matching inside a frame.
        order.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));

        let mut matched: Vec<Vec<bool>> = frames.iter().map(|f| vec![false; f.gt.len()]).collect();
        let (mut tp, mut fp) = (0usize, 0usize);
        let mut curve: Vec<(f64, f64)> = Vec::new(); // (recall, precision)
        for (k, &(score, fi, di)) in order.iter().enumerate() {
            let f = &frames[fi as usize];
            let d = &f.dets[di as usize];
            let mut best: Option<(usize, f32)> = None;
            for (gi, g) in f.gt.iter().enumerate() {
                if matched[fi as usize][gi] {
                    continue;
                }
                let iou = kind.iou(&d.bbox, g);
                if best.is_none_or(|(_, b)| iou > b) {
                    best = Some((gi, iou));
                }
            }
            match best {
                Some((gi, iou)) if iou > iou_threshold => {
                    matched[fi as usize][gi] = true;
                    if !f.gt_ignore.get(gi).copied().unwrap_or(false) {
                        tp += 1;
                    }
                }
                _ => {
                    if !f.det_ignore.get(di as usize).copied().unwrap_or(false) {
                        fp += 1;
                    }
                }
            }
            let last_of_tie = order.get(k + 1).is_none_or(|n| n.0 != score);
            if last_of_tie && tp + fp > 0 && num_gt > 0 {
                curve.push((tp as f64 / num_gt as f64, tp as f64 / (tp + fp) as f64));
            }
        }
        if num_gt == 0 {
            return ApResult {
                num_gt,
                num_det,
                tp,
                fp,
                r40: None,
                r11: None,
            };
        }
        // Running maximum from the right.
        for i in (0..curve.len().saturating_sub(1)).rev() {
            curve[i].1 = curve[i].1.max(curve[i + 1].1);
        }
        let at = |r: f64| -> f64 {
            // First point whose recall reaches r (recall is non-decreasing along the curve).
            let i = curve.partition_point(|&(rec, _)| rec < r - 1e-12);
            curve.get(i).map_or(0.0, |&(_, p)| p)
        };
        let r40 = (1..=40).map(|i| at(i as f64 / 40.0)).sum::<f64>() / 40.0;
        let r11 = (0..=10).map(|i| at(i as f64 / 10.0)).sum::<f64>() / 11.0;
        ApResult {
            num_gt,
            num_det,
            tp,
            fp,
            r40: Some(r40),
            r11: Some(r11),
        }
    }

    proptest! {
        #[test]
        fn perfect_detector_scores_one(frames in random_frames()) {
            let perfect: Vec<EvalFrame> = frames.iter().enumerate().map(|(i, f)| {
                let dets = f.gt.iter().enumerate()
                    .map(|(j, g)| Detection::new(*g, 0.1 + 0.8 * (((i * 7 + j * 13) % 17) as f32 / 17.0)))
                    .collect();
                EvalFrame::new(f.gt.clone(), dets)
            }).collect();
            let r = average_precision(&perfect, IouKind::ThreeD, 0.7);
            if r.num_gt > 0 {
                prop_assert_eq!(r.r40, Some(1.0));
                prop_assert_eq!(r.r11, Some(1.0));
            }
        }

        #[test]
        fn lowest_scored_false_positive_leaves_r40(frames in random_frames(), at in 0usize..6) {
            let base = average_precision(&frames, IouKind::ThreeD, 0.7);
            let mut more = frames.clone();
            let i = at % more.len();
            more[i].dets.push(Detection::new(car(500.0, 500.0), 0.001));
            let r = average_precision(&more, IouKind::ThreeD, 0.7);
            prop_assert_eq!(r.fp, base.fp + 1);
            prop_assert_eq!(r.r40, base.r40);
        }

        #[test]
        fn shuffling_frames_changes_nothing(frames in random_frames(), seed in any::<u64>()) {
            let base = average_precision(&frames, IouKind::Bev, 0.5);
            let mut shuffled = frames.clone();
            // Deterministic Fisher–Yates from the seed.
            let mut s = seed | 1;
            for i in (1..shuffled.len()).rev() {
                s ^= s << 13; s ^= s >> 7; s ^= s << 17;
                shuffled.swap(i, (s % (i as u64 + 1)) as usize);
            }
            let r = average_precision(&shuffled, IouKind::Bev, 0.5);
            prop_assert_eq!(r, base);
        }

        #[test]
        fn per_frame_matching_equals_one_global_pass_also_on_resamples(
            frames in random_frames(),
            picks in proptest::collection::vec(any::<u16>(), 0..12),
        ) {
            for kind in [IouKind::Bev, IouKind::ThreeD] {
                prop_assert_eq!(
                    average_precision(&frames, kind, 0.5),
                    global_greedy_ap(&frames, kind, 0.5)
                );
                // A bootstrap resample (repeats allowed) from the matches alone.
                if frames.is_empty() {
                    continue;
                }
                let idx: Vec<usize> = picks.iter().map(|&p| p as usize % frames.len()).collect();
                let resample: Vec<EvalFrame> = idx.iter().map(|&i| frames[i].clone()).collect();
                let matches: Vec<FrameMatches> =
                    frames.iter().map(|f| FrameMatches::of(f, kind, 0.5)).collect();
                let reference = global_greedy_ap(&resample, kind, 0.5);
                // The same resample as weights over the original frames.
                let mut w = vec![0u32; frames.len()];
                for &i in &idx {
                    w[i] += 1;
                }
                let sorted = SortedMatches::new(&matches);
                prop_assert_eq!(sorted.evaluate(&w), reference);
                prop_assert_eq!(sorted.r40(&w), reference.r40);
                // The all-point AP lies within [0, 1] and is 1 exactly when R40 is.
                if let Some(a) = sorted.all_points(&w) {
                    prop_assert!((0.0..=1.0 + 1e-12).contains(&a), "{}", a);
                    prop_assert_eq!((a - 1.0).abs() < 1e-9, reference.r40 == Some(1.0));
                }
            }
        }
    }
}
