//! Detection losses on the sparse head and their gradients w.r.t. the raw head values.
//!
//! Heatmap: CenterNet focal loss (α = 2, β = 4) on the sigmoid of channel 0, normalised by the
//! number of positives. Boxes: L1 on the 8 regression channels of each positive, normalised by
//! the number of positives and weighted by `box_weight` (CenterPoint's `loc_weight` 2). IoU
//! quality (heads with a tenth channel): binary cross-entropy of that channel's sigmoid against
//! the 3-D IoU of the positive's decoded box with its target box, weighted by `iou_weight`; the
//! IoU is a target, not differentiated through the box (AFDetV2, CIA-SSD). Cells the targets
//! mark as ignored contribute neither loss nor gradient.

use crate::decode::decode_box;
use crate::targets::{
    BOX_CHANNELS, BevGrid, CH_HEATMAP, CH_IOU, HEAD_CHANNELS, Targets, head_has_iou,
};

const ALPHA: i32 = 2;
const BETA: i32 = 4;

/// How the loss terms are weighted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossWeights {
    /// Weight of the L1 box terms relative to the heatmap focal loss.
    pub box_weight: f32,
    /// Weight of the IoU-quality term (heads with the IoU channel).
    pub iou_weight: f32,
}

/// The parts of one frame's loss.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossParts {
    pub heatmap: f32,
    /// Mean L1 per positive (sum over its 8 channels), before `box_weight`.
    pub box_l1: f32,
    /// Mean IoU-quality cross-entropy per positive, before `iou_weight` (0 without the channel).
    pub iou: f32,
    /// `heatmap + box_weight · box_l1 + iou_weight · iou`.
    pub total: f32,
    pub positives: u32,
}

/// Why the loss cannot be computed (shape mismatches between head values and targets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LossError {
    #[error("head has {0} channels, expected {HEAD_CHANNELS} or {with_iou} (with IoU)", with_iou = HEAD_CHANNELS + 1)]
    Channels(usize),
    #[error("head values hold {values} floats for {cells} cells × {channels} channels")]
    Length {
        values: usize,
        cells: usize,
        channels: usize,
    },
}

/// `log σ(x)` and `log(1 − σ(x))`, stable for large |x|.
#[inline]
fn log_sigmoids(x: f32) -> (f32, f32) {
    // softplus(z) = max(z, 0) + ln(1 + e^{−|z|})
    let sp = (-x.abs()).exp().ln_1p();
    let log_p = -(sp + (-x).max(0.0));
    let log_q = -(sp + x.max(0.0));
    (log_p, log_q)
}

/// Computes the loss of `values` (cells × `channels`, raw) against `t` and writes its gradient
/// into `d_head` (same length; overwritten). `grid` decodes the boxes whose IoU the quality
/// channel is trained on. Allocation-free.
pub fn detection_loss(
    values: &[f32],
    channels: usize,
    t: &Targets,
    grid: &BevGrid,
    w: LossWeights,
    d_head: &mut [f32],
) -> Result<LossParts, LossError> {
    let has_iou = head_has_iou(channels).ok_or(LossError::Channels(channels))?;
    let n = t.heatmap.len();
    if values.len() != n * channels || d_head.len() != values.len() {
        return Err(LossError::Length {
            values: values.len(),
            cells: n,
            channels,
        });
    }
    d_head.fill(0.0);
    let npos = t.positives.len();
    let norm = 1.0 / (npos.max(1) as f32);
    let mut hm = 0.0f64;
    for i in 0..n {
        if t.ignored.get(i).copied().unwrap_or(false) {
            continue;
        }
        let x = values[i * channels + CH_HEATMAP];
        let y = t.heatmap[i];
        let p = 1.0 / (1.0 + (-x).exp());
        let q = 1.0 - p;
        let (log_p, log_q) = log_sigmoids(x);
        let (l, g) = if y >= 1.0 {
            // L = −(1−p)^α log p ; dL/dx = α p (1−p)^α log p − (1−p)^{α+1}
            let qa = q.powi(ALPHA);
            (-qa * log_p, ALPHA as f32 * p * qa * log_p - qa * q)
        } else {
            // L = −(1−y)^β p^α log(1−p) ; dL/dx = w (p^{α+1} − α p^α (1−p) log(1−p))
            let w = (1.0 - y).powi(BETA);
            let pa = p.powi(ALPHA);
            (
                -w * pa * log_q,
                w * (pa * p - ALPHA as f32 * pa * q * log_q),
            )
        };
        hm += l as f64;
        d_head[i * channels + CH_HEATMAP] = g * norm;
    }
    let mut l1 = 0.0f64;
    let mut iou_ce = 0.0f64;
    let scale = w.box_weight * norm;
    for pos in &t.positives {
        let row = pos.cell as usize * channels;
        let base = row + 1;
        for k in 0..BOX_CHANNELS {
            let d = values[base + k] - pos.target[k];
            l1 += d.abs() as f64;
            // sign(0) = 0 keeps the subgradient symmetric.
            d_head[base + k] += scale
                * if d > 0.0 {
                    1.0
                } else if d < 0.0 {
                    -1.0
                } else {
                    0.0
                };
        }
        if has_iou {
            // Both boxes are decoded from the same cell, so the cell's position cancels.
            let pred = decode_box(grid, [0, 0], &values[base..base + BOX_CHANNELS]);
            let want = decode_box(grid, [0, 0], &pos.target);
            let target = invs_geometry::iou_3d(&pred, &want);
            let x = values[row + CH_IOU];
            let (log_p, log_q) = log_sigmoids(x);
            iou_ce -= (target * log_p + (1.0 - target) * log_q) as f64;
            let p = 1.0 / (1.0 + (-x).exp());
            d_head[row + CH_IOU] = w.iou_weight * norm * (p - target);
        }
    }
    let heatmap = hm as f32 * norm;
    let box_l1 = l1 as f32 * norm;
    let iou = iou_ce as f32 * norm;
    Ok(LossParts {
        heatmap,
        box_l1,
        iou,
        total: heatmap + w.box_weight * box_l1 + w.iou_weight * iou,
        positives: npos as u32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::targets::HeadingEncoding;
    use crate::targets::Positive;
    use rand::{Rng, SeedableRng};

    const W: LossWeights = LossWeights {
        box_weight: 2.0,
        iou_weight: 1.0,
    };

    fn grid() -> BevGrid {
        BevGrid {
            cell_size_m: [0.8, 0.8],
            origin_m: [0.0, -40.0],
            heading: HeadingEncoding::Axial,
        }
    }

    /// ∂loss/∂values[i] by central differences.
    fn numeric_gradient(values: &[f32], channels: usize, t: &Targets, i: usize) -> f32 {
        let mut scratch = vec![0.0; values.len()];
        let h = 1e-3f32;
        let mut v = values.to_vec();
        let mut loss = |v: &[f32]| {
            detection_loss(v, channels, t, &grid(), W, &mut scratch)
                .unwrap()
                .total as f64
        };
        v[i] += h;
        let lp = loss(&v);
        v[i] -= 2.0 * h;
        let lm = loss(&v);
        ((lp - lm) / (2.0 * h as f64)) as f32
    }

    /// `values` (9 channels) with an IoU logit appended to every cell.
    fn with_iou(values: &[f32], logits: impl Fn(usize) -> f32) -> Vec<f32> {
        values
            .chunks(9)
            .enumerate()
            .flat_map(|(i, c)| c.iter().copied().chain([logits(i)]))
            .collect()
    }

    fn setup() -> (Vec<f32>, Targets) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 12;
        let values: Vec<f32> = (0..n * HEAD_CHANNELS)
            .map(|_| rng.random_range(-3.0..3.0))
            .collect();
        let mut heatmap: Vec<f32> = (0..n).map(|_| rng.random_range(0.0..0.9)).collect();
        heatmap[2] = 1.0;
        heatmap[7] = 1.0;
        let positives = vec![
            Positive {
                cell: 2,
                target: [0.1, -0.2, -1.0, 1.4, 0.6, 0.4, 0.5, 0.8],
            },
            Positive {
                cell: 7,
                target: [-0.3, 0.2, -0.7, 1.5, 0.5, 0.3, -0.2, 0.9],
            },
        ];
        (
            values,
            Targets {
                heatmap,
                positives,
                ignored: Vec::new(),
            },
        )
    }

    #[test]
    fn gradient_matches_central_differences() {
        let (values, t) = setup();
        let mut d = vec![0.0; values.len()];
        detection_loss(&values, 9, &t, &grid(), W, &mut d).unwrap();
        for (i, &di) in d.iter().enumerate() {
            let fd = numeric_gradient(&values, 9, &t, i);
            // L1 kinks: skip channels sitting within h of their target.
            assert!(
                (fd - di).abs() <= 2e-3 + 1e-2 * di.abs(),
                "value {i}: analytic {di} vs numeric {fd}"
            );
        }
    }

    #[test]
    fn perfect_prediction_has_small_loss_and_wrong_one_large() {
        let (mut values, t) = setup();
        let mut d = vec![0.0; values.len()];
        let bad = detection_loss(&values, 9, &t, &grid(), W, &mut d).unwrap();
        for i in 0..t.heatmap.len() {
            values[i * 9] = if t.heatmap[i] >= 1.0 { 8.0 } else { -8.0 };
        }
        for p in &t.positives {
            for k in 0..8 {
                values[p.cell as usize * 9 + 1 + k] = p.target[k];
            }
        }
        let good = detection_loss(&values, 9, &t, &grid(), W, &mut d).unwrap();
        assert!(good.total < 1e-2 && bad.total > 1.0, "{good:?} {bad:?}");
        assert_eq!(good.positives, 2);
        assert!(good.box_l1.abs() < 1e-6);
    }

    #[test]
    fn large_logits_stay_finite() {
        let t = Targets {
            heatmap: vec![1.0, 0.0],
            positives: vec![],
            ignored: Vec::new(),
        };
        let values = vec![
            -100.0, 0., 0., 0., 0., 0., 0., 0., 0., 100.0, 0., 0., 0., 0., 0., 0., 0., 0.,
        ];
        let mut d = vec![0.0; 18];
        let l = detection_loss(&values, 9, &t, &grid(), W, &mut d).unwrap();
        assert!(l.total.is_finite() && l.total > 100.0);
        assert!(d.iter().all(|g| g.is_finite()));
        assert!(d[0] < 0.0 && d[9] > 0.0);
    }

    #[test]
    fn ignored_cells_have_no_loss_and_no_gradient() {
        let (values, mut t) = setup();
        let mut d = vec![0.0; values.len()];
        let all = detection_loss(&values, 9, &t, &grid(), W, &mut d).unwrap();
        // Ignore every background cell: only the positives' terms are left.
        t.ignored = t.heatmap.iter().map(|&h| h < 1.0).collect();
        let kept = detection_loss(&values, 9, &t, &grid(), W, &mut d).unwrap();
        assert!(kept.heatmap < all.heatmap, "{kept:?} {all:?}");
        assert_eq!(kept.box_l1, all.box_l1);
        for (i, ign) in t.ignored.iter().enumerate() {
            if *ign {
                assert_eq!(d[i * 9], 0.0, "cell {i}");
            }
        }
    }

    #[test]
    fn wrong_shapes_are_rejected() {
        let (values, t) = setup();
        let mut d = vec![0.0; values.len()];
        assert_eq!(
            detection_loss(&values, 7, &t, &grid(), W, &mut d),
            Err(LossError::Channels(7))
        );
        assert!(detection_loss(&values[1..], 9, &t, &grid(), W, &mut d[1..]).is_err());
    }

    #[test]
    fn iou_channel_is_trained_towards_the_boxes_iou_and_leaves_the_rest_alone() {
        let (values, t) = setup();
        let mut d9 = vec![0.0; values.len()];
        let l9 = detection_loss(&values, 9, &t, &grid(), W, &mut d9).unwrap();
        let v10 = with_iou(&values, |i| 0.3 * i as f32 - 1.0);
        let mut d10 = vec![0.0; v10.len()];
        let l10 = detection_loss(&v10, 10, &t, &grid(), W, &mut d10).unwrap();
        assert_eq!((l10.heatmap, l10.box_l1), (l9.heatmap, l9.box_l1));
        assert!(l10.iou > 0.0 && (l10.total - l9.total - l10.iou).abs() < 1e-4);
        for i in 0..t.heatmap.len() {
            // The box gradients do not see the IoU term (its target is not differentiated).
            assert_eq!(&d10[i * 10..i * 10 + 9], &d9[i * 9..i * 9 + 9], "cell {i}");
            let is_pos = t.positives.iter().any(|p| p.cell as usize == i);
            if !is_pos {
                assert_eq!(
                    d10[i * 10 + 9],
                    0.0,
                    "cell {i}: no IoU target off the positives"
                );
            }
        }
        // The IoU channel's gradient matches central differences of the loss.
        for p in &t.positives {
            let k = p.cell as usize * 10 + 9;
            let fd = numeric_gradient(&v10, 10, &t, k);
            assert!(
                (fd - d10[k]).abs() < 2e-3,
                "analytic {} vs numeric {fd}",
                d10[k]
            );
        }
        // A box regressed exactly has IoU 1: the gradient pushes its logit up; a box far off
        // (IoU 0) has it pushed down.
        let mut exact = values.clone();
        for p in &t.positives {
            let c = p.cell as usize;
            exact[c * 9 + 1..c * 9 + 9].copy_from_slice(&p.target);
        }
        let exact = with_iou(&exact, |_| 0.0);
        detection_loss(&exact, 10, &t, &grid(), W, &mut d10).unwrap();
        for p in &t.positives {
            assert!((d10[p.cell as usize * 10 + 9] + 0.5 / 2.0).abs() < 1e-4);
        }
        let mut far = exact.clone();
        for p in &t.positives {
            far[p.cell as usize * 10 + 1] += 40.0;
        }
        detection_loss(&far, 10, &t, &grid(), W, &mut d10).unwrap();
        for p in &t.positives {
            assert!((d10[p.cell as usize * 10 + 9] - 0.5 / 2.0).abs() < 1e-4);
        }
    }
}
