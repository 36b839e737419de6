//! Head values → boxes: sigmoid heatmap, 3×3 local maxima among the active cells, top-K,
//! box from the regression channels, IoU-aware score, rotated BEV NMS, score threshold.
//!
//! A head with the IoU-quality channel scores a box `p^(1−α) · q^α` (AFDetV2's IoU-aware
//! rectification), `p` the heatmap's sigmoid and `q` the predicted IoU, so the boxes that fit
//! best rank first: in NMS, in the fusion's weighted average and in the AP's ordering.

use crate::targets::{BevGrid, CH_HEATMAP, CH_IOU, HEAD_CHANNELS, head_has_iou};
use invs_geometry::{Box3d, Detection, nms_bev_into};
use std::collections::HashMap;

/// Decode settings (from `[detector]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecodeParams {
    pub score_threshold: f32,
    pub nms_iou: f32,
    pub top_k: usize,
    pub max_detections: usize,
    /// α of the IoU-aware score (0: the heatmap alone); heads without the channel ignore it.
    pub iou_alpha: f32,
}

impl Default for DecodeParams {
    fn default() -> Self {
        Self::from_config(&crate::config::DetectorConfig::default())
    }
}

impl DecodeParams {
    pub fn from_config(c: &crate::config::DetectorConfig) -> Self {
        Self {
            score_threshold: c.score_threshold,
            nms_iou: c.nms_iou,
            top_k: c.top_k,
            max_detections: c.max_detections,
            iou_alpha: c.iou_alpha,
        }
    }
}

/// Why head values cannot be decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    #[error("head has {0} channels, expected {HEAD_CHANNELS} or {with_iou} (with IoU)", with_iou = HEAD_CHANNELS + 1)]
    Channels(usize),
    #[error("head values hold {values} floats for {cells} cells")]
    Length { values: usize, cells: usize },
}

/// Sizes are clamped to this range (m) so a wild regression cannot produce a degenerate box.
const MIN_SIZE_M: f32 = 0.05;
const MAX_SIZE_M: f32 = 30.0;

#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Decodes the box regressed at cell `c` from its 8 regression values.
pub fn decode_box(grid: &BevGrid, c: [i32; 2], r: &[f32]) -> Box3d {
    let ctr = grid.cell_center_m(c);
    // Clamp after `exp` too: in f32, exp(ln 30) is 30.000002, which the fusion's size limit
    // (30 m) would reject.
    let size = |v: f32| {
        v.clamp(MIN_SIZE_M.ln(), MAX_SIZE_M.ln())
            .exp()
            .clamp(MIN_SIZE_M, MAX_SIZE_M)
    };
    Box3d::new(
        glam::Vec3::new(
            ctr[0] + r[0] * grid.cell_size_m[0],
            ctr[1] + r[1] * grid.cell_size_m[1],
            r[2],
        ),
        glam::Vec3::new(size(r[3]), size(r[4]), size(r[5])),
        grid.heading.decode(r[6], r[7]),
    )
}

/// Reusable decode state: after the first frames, decoding allocates nothing.
#[derive(Debug, Default)]
pub struct Decoder {
    pub params: DecodeParams,
    candidates: Vec<(f32, u32)>,
    logit_at: HashMap<(i32, i32), f32>,
    dets: Vec<Detection>,
    order: Vec<u32>,
    keep: Vec<u32>,
}

impl Decoder {
    pub fn new(params: DecodeParams) -> Self {
        Self {
            params,
            ..Default::default()
        }
    }

    /// Decodes one frame's head into `out` (cleared first), best score first.
    pub fn decode(
        &mut self,
        grid: &BevGrid,
        cells: &[[i32; 2]],
        values: &[f32],
        channels: usize,
        out: &mut Vec<Detection>,
    ) -> Result<(), DecodeError> {
        out.clear();
        let has_iou = head_has_iou(channels).ok_or(DecodeError::Channels(channels))?;
        if values.len() != cells.len() * channels {
            return Err(DecodeError::Length {
                values: values.len(),
                cells: cells.len(),
            });
        }
        let p = self.params;
        let thr = p.score_threshold.clamp(1e-7, 1.0 - 1e-7);
        let logit_thr = (thr / (1.0 - thr)).ln();
        self.candidates.clear();
        self.logit_at.clear();
        for (i, c) in cells.iter().enumerate() {
            let x = values[i * channels + CH_HEATMAP];
            if x >= logit_thr && x.is_finite() {
                self.candidates.push((x, i as u32));
                self.logit_at.insert((c[0], c[1]), x);
            }
        }
        // 3×3 local maxima (the sparse counterpart of CenterNet's max-pool); ties survive.
        let map = &self.logit_at;
        self.candidates.retain(|&(x, i)| {
            let c = cells[i as usize];
            for dy in -1..=1 {
                for dx in -1..=1 {
                    if (dx, dy) != (0, 0)
                        && map.get(&(c[0] + dx, c[1] + dy)).is_some_and(|&n| n > x)
                    {
                        return false;
                    }
                }
            }
            true
        });
        let by_score = |a: &(f32, u32), b: &(f32, u32)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
        if self.candidates.len() > p.top_k {
            self.candidates.select_nth_unstable_by(p.top_k, by_score);
            self.candidates.truncate(p.top_k);
        }
        self.candidates.sort_unstable_by(by_score);
        self.dets.clear();
        for &(x, i) in &self.candidates {
            let base = i as usize * channels;
            let bbox = decode_box(
                grid,
                cells[i as usize],
                &values[base + 1..base + HEAD_CHANNELS],
            );
            if bbox.validate(MAX_SIZE_M, 1e4).is_err() {
                continue;
            }
            let mut score = sigmoid(x);
            if has_iou && p.iou_alpha > 0.0 {
                let q = values[base + CH_IOU];
                // A non-finite quality says nothing about the box: score it as a poor fit.
                let q = if q.is_finite() { sigmoid(q) } else { 0.0 };
                score = score.powf(1.0 - p.iou_alpha) * q.powf(p.iou_alpha);
            }
            let score = score.clamp(1e-6, 1.0 - 1e-6);
            self.dets.push(Detection::new(bbox, score));
        }
        nms_bev_into(
            &self.dets,
            p.nms_iou,
            p.max_detections,
            &mut self.order,
            &mut self.keep,
        );
        out.extend(self.keep.iter().map(|&k| self.dets[k as usize]));
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::targets::encode_box;
    use glam::Vec3;

    fn grid() -> BevGrid {
        BevGrid {
            cell_size_m: [0.8, 0.8],
            origin_m: [0.0, -40.0],
            heading: crate::targets::HeadingEncoding::Directed,
        }
    }

    #[test]
    fn sizes_stay_within_the_limits_the_fusion_accepts() {
        // ln 30 = 3.4012: a size regressed at the limit must not come out above it.
        let b = decode_box(
            &grid(),
            [3, 4],
            &[0.0, 0.0, 0.5, 99.0, -99.0, 3.4012, 0.0, 1.0],
        );
        assert_eq!(b.size_m.x, MAX_SIZE_M);
        assert_eq!(b.size_m.y, MIN_SIZE_M);
        assert!(b.size_m.z <= MAX_SIZE_M);
        let d = invs_geometry::Detection::new(b, 0.5);
        assert!(d.validate(MAX_SIZE_M, 1e5).is_ok(), "{b:?}");
    }

    /// Hand-made head: two cars, each with a peak and a weaker neighbour, plus background.
    #[test]
    fn decodes_hand_made_head_values() {
        let g = grid();
        let car_a = Box3d::new(Vec3::new(10.3, 2.1, -0.9), Vec3::new(4.2, 1.8, 1.5), 0.4);
        let car_b = Box3d::new(Vec3::new(25.0, -6.0, -1.0), Vec3::new(4.6, 1.9, 1.6), -2.0);
        let cells: Vec<[i32; 2]> = vec![[12, 52], [13, 52], [31, 42], [31, 43], [60, 10]];
        let mut values = vec![0.0f32; cells.len() * 9];
        let logits = [2.0, 0.5, 1.0, -0.5, -4.0];
        for (i, c) in cells.iter().enumerate() {
            values[i * 9] = logits[i];
            let b = if i < 2 { car_a } else { car_b };
            values[i * 9 + 1..i * 9 + 9].copy_from_slice(&encode_box(&g, *c, &b));
        }
        let mut dec = Decoder::new(DecodeParams {
            score_threshold: 0.3,
            ..Default::default()
        });
        let mut out = Vec::new();
        dec.decode(&g, &cells, &values, 9, &mut out).unwrap();
        assert_eq!(out.len(), 2, "{out:?}");
        assert!((out[0].score - sigmoid(2.0)).abs() < 1e-6);
        assert!((out[1].score - sigmoid(1.0)).abs() < 1e-6);
        for (d, want) in out.iter().zip([car_a, car_b]) {
            assert!((d.bbox.center_m - want.center_m).abs().max_element() < 1e-4);
            assert!((d.bbox.size_m - want.size_m).abs().max_element() < 1e-4);
            assert!((d.bbox.yaw_rad - want.yaw_rad).abs() < 1e-5);
        }
    }

    /// With the IoU channel the score is p^(1−α)·q^α and orders the boxes; α = 0 or a head
    /// without the channel gives the heatmap's score.
    #[test]
    fn iou_channel_rescores_and_reorders() {
        let g = grid();
        let car_a = Box3d::new(Vec3::new(10.3, 2.1, -0.9), Vec3::new(4.2, 1.8, 1.5), 0.4);
        let car_b = Box3d::new(Vec3::new(25.0, -6.0, -1.0), Vec3::new(4.6, 1.9, 1.6), -2.0);
        let cells: Vec<[i32; 2]> = vec![[12, 52], [31, 42]];
        // a: heatmap 2.0, IoU logit −2 (poor fit); b: heatmap 1.0, IoU logit 3 (good fit).
        let mut values = vec![0.0f32; cells.len() * 10];
        for (i, (c, b)) in cells.iter().zip([car_a, car_b]).enumerate() {
            values[i * 10] = [2.0, 1.0][i];
            values[i * 10 + 1..i * 10 + 9].copy_from_slice(&encode_box(&g, *c, &b));
            values[i * 10 + 9] = [-2.0, 3.0][i];
        }
        let mut out = Vec::new();
        let mut dec = Decoder::new(DecodeParams {
            iou_alpha: 0.5,
            ..Default::default()
        });
        dec.decode(&g, &cells, &values, 10, &mut out).unwrap();
        assert_eq!(out.len(), 2);
        let want_b = (sigmoid(1.0) * sigmoid(3.0)).sqrt();
        assert!((out[0].score - want_b).abs() < 1e-6, "{out:?}");
        assert!((out[0].bbox.center_m - car_b.center_m).abs().max_element() < 1e-4);
        assert!((out[1].score - (sigmoid(2.0) * sigmoid(-2.0)).sqrt()).abs() < 1e-6);
        dec.params.iou_alpha = 0.0;
        dec.decode(&g, &cells, &values, 10, &mut out).unwrap();
        assert!((out[0].score - sigmoid(2.0)).abs() < 1e-6, "{out:?}");
        // A NaN quality scores the box as a poor fit, not as NaN.
        values[19] = f32::NAN;
        dec.params.iou_alpha = 0.5;
        dec.decode(&g, &cells, &values, 10, &mut out).unwrap();
        assert!(
            out.iter().all(|d| d.score.is_finite() && d.score > 0.0),
            "{out:?}"
        );
        assert_eq!(
            dec.decode(&g, &cells, &values[..19], 10, &mut out),
            Err(DecodeError::Length {
                values: 19,
                cells: 2
            })
        );
        assert!(dec.decode(&g, &cells, &values, 11, &mut out).is_err());
    }

    #[test]
    fn nms_drops_overlapping_non_neighbours_and_threshold_drops_weak() {
        let g = grid();
        let car = Box3d::new(Vec3::new(10.0, 0.0, -1.0), Vec3::new(4.0, 1.8, 1.5), 0.0);
        // Cells two apart (not 3×3 neighbours) regress the same box: NMS keeps one.
        let cells: Vec<[i32; 2]> = vec![[11, 50], [13, 50], [40, 50]];
        let mut values = vec![0.0f32; 27];
        for (i, c) in cells.iter().enumerate() {
            values[i * 9] = [3.0, 2.5, -3.0][i];
            values[i * 9 + 1..i * 9 + 9].copy_from_slice(&encode_box(&g, *c, &car));
        }
        let mut dec = Decoder::new(DecodeParams::default());
        let mut out = Vec::new();
        dec.decode(&g, &cells, &values, 9, &mut out).unwrap();
        assert_eq!(out.len(), 1);
        assert!((out[0].score - sigmoid(3.0)).abs() < 1e-6);
        assert!(dec.decode(&g, &cells, &values[..20], 9, &mut out).is_err());
    }
}
