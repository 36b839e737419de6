//! Detection losses on the sparse head and their gradients w.r.t. the raw head values.
//!
//! Heatmap: CenterNet focal loss (α = 2, β = 4) on the sigmoid of channel 0, normalised by the
//! number of positives. Boxes: L1 on the 8 regression channels of each positive, normalised by
//! the number of positives and weighted by `box_weight` (CenterPoint's `loc_weight` 2). Cells
//! the targets mark as ignored contribute neither loss nor gradient.

use crate::targets::{BOX_CHANNELS, CH_HEATMAP, HEAD_CHANNELS, Targets};

const ALPHA: i32 = 2;
const BETA: i32 = 4;

/// The parts of one frame's loss.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LossParts {
    pub heatmap: f32,
    /// Mean L1 per positive (sum over its 8 channels), before `box_weight`.
    pub box_l1: f32,
    /// `heatmap + box_weight · box_l1`.
    pub total: f32,
    pub positives: u32,
}

/// Why the loss cannot be computed (shape mismatches between head values and targets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LossError {
    #[error("head has {0} channels, expected {HEAD_CHANNELS}")]
    Channels(usize),
    #[error("head values hold {values} floats for {cells} cells × {HEAD_CHANNELS} channels")]
    Length { values: usize, cells: usize },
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

/// Computes the loss of `values` (cells × 9, raw) against `t` and writes its gradient into
/// `d_head` (same length; overwritten). Allocation-free.
pub fn detection_loss(
    values: &[f32],
    channels: usize,
    t: &Targets,
    box_weight: f32,
    d_head: &mut [f32],
) -> Result<LossParts, LossError> {
    if channels != HEAD_CHANNELS {
        return Err(LossError::Channels(channels));
    }
    let n = t.heatmap.len();
    if values.len() != n * HEAD_CHANNELS || d_head.len() != values.len() {
        return Err(LossError::Length {
            values: values.len(),
            cells: n,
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
        let x = values[i * HEAD_CHANNELS + CH_HEATMAP];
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
        d_head[i * HEAD_CHANNELS + CH_HEATMAP] = g * norm;
    }
    let mut l1 = 0.0f64;
    let scale = box_weight * norm;
    for pos in &t.positives {
        let base = pos.cell as usize * HEAD_CHANNELS + 1;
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
    }
    let heatmap = hm as f32 * norm;
    let box_l1 = l1 as f32 * norm;
    Ok(LossParts {
        heatmap,
        box_l1,
        total: heatmap + box_weight * box_l1,
        positives: npos as u32,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::targets::Positive;
    use rand::{Rng, SeedableRng};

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
        detection_loss(&values, 9, &t, 2.0, &mut d).unwrap();
        let mut scratch = vec![0.0; values.len()];
        let h = 1e-3f32;
        for i in 0..values.len() {
            let mut v = values.clone();
            v[i] += h;
            let lp = detection_loss(&v, 9, &t, 2.0, &mut scratch).unwrap().total as f64;
            v[i] -= 2.0 * h;
            let lm = detection_loss(&v, 9, &t, 2.0, &mut scratch).unwrap().total as f64;
            let fd = ((lp - lm) / (2.0 * h as f64)) as f32;
            // L1 kinks: skip channels sitting within h of their target.
            assert!(
                (fd - d[i]).abs() <= 2e-3 + 1e-2 * d[i].abs(),
                "value {i}: analytic {} vs numeric {fd}",
                d[i]
            );
        }
    }

    #[test]
    fn perfect_prediction_has_small_loss_and_wrong_one_large() {
        let (mut values, t) = setup();
        let mut d = vec![0.0; values.len()];
        let bad = detection_loss(&values, 9, &t, 2.0, &mut d).unwrap();
        for i in 0..t.heatmap.len() {
            values[i * 9] = if t.heatmap[i] >= 1.0 { 8.0 } else { -8.0 };
        }
        for p in &t.positives {
            for k in 0..8 {
                values[p.cell as usize * 9 + 1 + k] = p.target[k];
            }
        }
        let good = detection_loss(&values, 9, &t, 2.0, &mut d).unwrap();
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
        let l = detection_loss(&values, 9, &t, 2.0, &mut d).unwrap();
        assert!(l.total.is_finite() && l.total > 100.0);
        assert!(d.iter().all(|g| g.is_finite()));
        assert!(d[0] < 0.0 && d[9] > 0.0);
    }

    #[test]
    fn ignored_cells_have_no_loss_and_no_gradient() {
        let (values, mut t) = setup();
        let mut d = vec![0.0; values.len()];
        let all = detection_loss(&values, 9, &t, 2.0, &mut d).unwrap();
        // Ignore every background cell: only the positives' terms are left.
        t.ignored = t.heatmap.iter().map(|&h| h < 1.0).collect();
        let kept = detection_loss(&values, 9, &t, 2.0, &mut d).unwrap();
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
            detection_loss(&values, 7, &t, 2.0, &mut d),
            Err(LossError::Channels(7))
        );
        assert!(detection_loss(&values[1..], 9, &t, 2.0, &mut d[1..]).is_err());
    }
}
