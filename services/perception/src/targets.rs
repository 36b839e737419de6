//! Training targets on the sparse active BEV cells (VoxelNeXt style).
//!
//! Each ground-truth box is assigned to its nearest active cell, which becomes a positive
//! (heatmap target 1) and carries the box regression target. The heatmap target of every other
//! active cell is the maximum of two Gaussians per box, one around the box centre and one around
//! the assigned cell (VoxelNeXt's `gt_center` + `nearst`), with the CenterNet radius from
//! overlap 0.1 and a minimum radius of 2 cells. Nothing is evaluated off the active cells.

use invs_geometry::Box3d;

/// Channels of the head without the IoU-quality channel, in order (the head channel contract;
/// `network.rs` builds the head with these).
pub const HEAD_CHANNELS: usize = 9;
/// Index of the heatmap logit.
pub const CH_HEATMAP: usize = 0;
/// Number of regression channels that follow the heatmap logit.
pub const BOX_CHANNELS: usize = 8;
/// Index of the IoU-quality logit, after the box channels, in a head that has one
/// (`NetworkConfig::iou_head`).
pub const CH_IOU: usize = HEAD_CHANNELS;

/// Whether a head of `channels` has the IoU-quality channel; `None` when it is neither layout.
#[inline]
pub fn head_has_iou(channels: usize) -> Option<bool> {
    match channels {
        HEAD_CHANNELS => Some(false),
        c if c == HEAD_CHANNELS + 1 => Some(true),
        _ => None,
    }
}

/// How the head's last two regression channels hold the heading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HeadingEncoding {
    /// `(sin θ, cos θ)`, decoded by `atan2`: a car whose front and back the points cannot tell
    /// apart has two targets half a turn apart, and L1 regression settles between them, near
    /// (0, 0), where the decoded angle is noise — 90° errors included. Weights files written
    /// before the encoding was recorded have this one.
    Directed,
    /// `(sin 2θ, cos 2θ)`, decoded by `½·atan2` into (−π/2, π/2]: the box without its direction,
    /// which is all that IoU, the fusion's association and its π-aligned yaw mean use. 180°
    /// flips cost nothing; the regression has one target per box.
    #[default]
    Axial,
}

impl HeadingEncoding {
    /// The two channel values of `yaw_rad`.
    #[inline]
    pub fn encode(self, yaw_rad: f32) -> [f32; 2] {
        let (s, c) = match self {
            Self::Directed => yaw_rad.sin_cos(),
            Self::Axial => (2.0 * yaw_rad).sin_cos(),
        };
        [s, c]
    }

    /// The yaw of the two channel values.
    #[inline]
    pub fn decode(self, sin: f32, cos: f32) -> f32 {
        match self {
            Self::Directed => sin.atan2(cos),
            Self::Axial => 0.5 * sin.atan2(cos),
        }
    }
}

/// Where the head's cells lie and how its channels encode a box: cell `(ix, iy)` covers
/// `origin + [ix, ix + 1) · cell_size` on each axis; its centre is at `ix + 0.5`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BevGrid {
    pub cell_size_m: [f32; 2],
    pub origin_m: [f32; 2],
    pub heading: HeadingEncoding,
}

impl BevGrid {
    /// Centre of cell `c` in metres.
    #[inline]
    pub fn cell_center_m(&self, c: [i32; 2]) -> [f32; 2] {
        [
            self.origin_m[0] + (c[0] as f32 + 0.5) * self.cell_size_m[0],
            self.origin_m[1] + (c[1] as f32 + 0.5) * self.cell_size_m[1],
        ]
    }

    /// A point in continuous cell units (cell `ix` spans `[ix, ix + 1)`).
    #[inline]
    pub fn to_cells(&self, x_m: f32, y_m: f32) -> [f32; 2] {
        [
            (x_m - self.origin_m[0]) / self.cell_size_m[0],
            (y_m - self.origin_m[1]) / self.cell_size_m[1],
        ]
    }
}

/// Regression target of a box seen from cell `c`:
/// `[dx, dy (cells from the cell centre), z (m), ln l, ln w, ln h, heading (2 channels)]`.
pub fn encode_box(grid: &BevGrid, c: [i32; 2], b: &Box3d) -> [f32; BOX_CHANNELS] {
    let p = grid.to_cells(b.center_m.x, b.center_m.y);
    let [s, co] = grid.heading.encode(b.yaw_rad);
    [
        p[0] - (c[0] as f32 + 0.5),
        p[1] - (c[1] as f32 + 0.5),
        b.center_m.z,
        b.size_m.x.max(1e-3).ln(),
        b.size_m.y.max(1e-3).ln(),
        b.size_m.z.max(1e-3).ln(),
        s,
        co,
    ]
}

/// CenterNet's Gaussian radius (in the units of `l`, `w`) such that a box shifted by the radius
/// still overlaps the original by `min_overlap` (CenterPoint `gaussian_radius`).
pub fn gaussian_radius(l: f32, w: f32, min_overlap: f32) -> f32 {
    let (h, w, o) = (l as f64, w as f64, min_overlap as f64);
    let b1 = h + w;
    let c1 = w * h * (1.0 - o) / (1.0 + o);
    let r1 = (b1 + (b1 * b1 - 4.0 * c1).max(0.0).sqrt()) / 2.0;
    let b2 = 2.0 * (h + w);
    let c2 = (1.0 - o) * w * h;
    let r2 = (b2 + (b2 * b2 - 16.0 * c2).max(0.0).sqrt()) / 2.0;
    let a3 = 4.0 * o;
    let b3 = -2.0 * o * (h + w);
    let c3 = (o - 1.0) * w * h;
    let r3 = (b3 + (b3 * b3 - 4.0 * a3 * c3).max(0.0).sqrt()) / 2.0;
    r1.min(r2).min(r3) as f32
}

/// One positive cell: the cell index into the head's cells and the box regression target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Positive {
    pub cell: u32,
    pub target: [f32; BOX_CHANNELS],
}

/// Targets for one frame; buffers are reused across frames.
#[derive(Debug, Default, Clone)]
pub struct Targets {
    /// Heatmap target per active cell, in [0, 1]; exactly 1 on positives.
    pub heatmap: Vec<f32>,
    pub positives: Vec<Positive>,
    /// Per active cell: left out of the heatmap loss (under an ignored box). Empty when the
    /// frame has no ignored boxes.
    pub ignored: Vec<bool>,
}

/// Parameters of the target assignment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetParams {
    pub gaussian_overlap: f32,
    pub min_radius_cells: u32,
    /// A box whose nearest active cell is farther than this (cells) gets no positive; its
    /// Gaussian is still drawn so the cells near it are not pushed towards "background".
    pub max_assign_distance_cells: f32,
}

impl Default for TargetParams {
    fn default() -> Self {
        Self {
            gaussian_overlap: 0.1,
            min_radius_cells: 2,
            max_assign_distance_cells: 4.0,
        }
    }
}

impl Targets {
    /// Builds the targets of `boxes` (already filtered to trainable objects, vehicle frame) on
    /// the active `cells`.
    pub fn build(&mut self, grid: &BevGrid, cells: &[[i32; 2]], boxes: &[Box3d], p: &TargetParams) {
        self.heatmap.clear();
        self.heatmap.resize(cells.len(), 0.0);
        self.positives.clear();
        self.ignored.clear();
        if cells.is_empty() {
            return;
        }
        for b in boxes {
            let l_cells = b.size_m.x / grid.cell_size_m[0];
            let w_cells = b.size_m.y / grid.cell_size_m[1];
            if !(l_cells > 0.0 && w_cells > 0.0) {
                continue;
            }
            let radius = (gaussian_radius(l_cells, w_cells, p.gaussian_overlap).floor() as u32)
                .max(p.min_radius_cells) as f32;
            let sigma = (2.0 * radius + 1.0) / 6.0;
            let inv_2s2 = 1.0 / (2.0 * sigma * sigma);
            let ctr = grid.to_cells(b.center_m.x, b.center_m.y);
            // Nearest active cell (its centre) to the box centre.
            let (mut best, mut best_d2) = (0usize, f32::INFINITY);
            for (i, c) in cells.iter().enumerate() {
                let d2 = sq_dist(ctr, c);
                if d2 < best_d2 {
                    best_d2 = d2;
                    best = i;
                }
            }
            let nc = [cells[best][0] as f32 + 0.5, cells[best][1] as f32 + 0.5];
            let assigned = best_d2.sqrt() <= p.max_assign_distance_cells;
            // Cells farther than 3σ contribute < 1.2e-2; skip the exp for them.
            let cutoff2 = 9.0 * sigma * sigma;
            for (i, c) in cells.iter().enumerate() {
                let d_gt = sq_dist(ctr, c);
                let d_nc = if assigned {
                    sq_dist(nc, c)
                } else {
                    f32::INFINITY
                };
                let d2 = d_gt.min(d_nc);
                if d2 > cutoff2 {
                    continue;
                }
                let g = (-d2 * inv_2s2).exp();
                if g > self.heatmap[i] {
                    self.heatmap[i] = g;
                }
            }
            if assigned {
                self.heatmap[best] = 1.0;
                let target = encode_box(grid, cells[best], b);
                // Two boxes on one cell: the later one wins (rare; cars do not overlap).
                if let Some(q) = self.positives.iter_mut().find(|q| q.cell == best as u32) {
                    q.target = target;
                } else {
                    self.positives.push(Positive {
                        cell: best as u32,
                        target,
                    });
                }
            }
        }
        // A Gaussian can round to 1.0 away from a positive; keep "== 1" meaning "positive".
        for (i, h) in self.heatmap.iter_mut().enumerate() {
            if *h >= 1.0 && !self.positives.iter().any(|q| q.cell as usize == i) {
                *h = 1.0 - 1e-6;
            }
        }
    }
}

impl Targets {
    /// Leaves the cells under `ignore` (their BEV footprint grown by `margin_m`) out of the
    /// heatmap loss, except positives and cells a label's Gaussian already claims (an ignored
    /// box beside a label must not hide the label's neighbourhood). Call after [`Self::build`].
    pub fn ignore_boxes(
        &mut self,
        grid: &BevGrid,
        cells: &[[i32; 2]],
        ignore: &[Box3d],
        margin_m: f32,
    ) {
        if ignore.is_empty() || cells.is_empty() {
            return;
        }
        self.ignored.clear();
        self.ignored.resize(cells.len(), false);
        for b in ignore {
            for (i, c) in cells.iter().enumerate() {
                if self.heatmap[i] > 0.0 {
                    continue;
                }
                let m = grid.cell_center_m(*c);
                let p = glam::Vec3::new(m[0], m[1], b.center_m.z);
                if b.contains_point(p, margin_m) {
                    self.ignored[i] = true;
                }
            }
        }
    }
}

#[inline]
fn sq_dist(p: [f32; 2], c: &[i32; 2]) -> f32 {
    let dx = p[0] - (c[0] as f32 + 0.5);
    let dy = p[1] - (c[1] as f32 + 0.5);
    dx * dx + dy * dy
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn grid() -> BevGrid {
        BevGrid {
            cell_size_m: [0.8, 0.8],
            origin_m: [0.0, -40.0],
            heading: HeadingEncoding::Directed,
        }
    }

    #[test]
    fn radius_matches_centerpoint_reference() {
        // CenterPoint's gaussian_radius((5.625, 2.25), 0.1), from its Python code: 1.487671696817627.
        let r = gaussian_radius(5.625, 2.25, 0.1);
        assert!((r - 1.487_671_7).abs() < 1e-5, "{r}");
        assert!(gaussian_radius(1.0, 1.0, 0.7) < gaussian_radius(1.0, 1.0, 0.1));
    }

    #[test]
    fn box_goes_to_nearest_active_cell_with_encoded_offset() {
        let g = grid();
        let cells = vec![[10, 50], [12, 50], [30, 60], [11, 51]];
        let b = Box3d::new(Vec3::new(9.4, 0.5, -0.8), Vec3::new(4.0, 1.8, 1.5), 0.3);
        let mut t = Targets::default();
        t.build(&g, &cells, &[b], &TargetParams::default());
        assert_eq!(t.positives.len(), 1);
        // centre in cells: (11.75, 50.625) → nearest centre is cell (12, 50) at (12.5, 50.5).
        let p = t.positives[0];
        assert_eq!(p.cell, 1);
        assert!((p.target[0] + 0.75).abs() < 1e-5 && (p.target[1] - 0.125).abs() < 1e-5);
        assert!((p.target[2] + 0.8).abs() < 1e-6);
        assert!((p.target[3] - 4.0f32.ln()).abs() < 1e-6);
        assert!((p.target[6] - 0.3f32.sin()).abs() < 1e-6);
        assert_eq!(t.heatmap[1], 1.0);
        assert!(t.heatmap[0] > 0.0 && t.heatmap[0] < 1.0);
        assert!(t.heatmap[3] > 0.0 && t.heatmap[3] < 1.0);
        assert_eq!(t.heatmap[2], 0.0, "a far cell is background");
        // The encoding decodes back to the box centre.
        let c = g.cell_center_m(cells[1]);
        assert!((c[0] + p.target[0] * 0.8 - 9.4).abs() < 1e-4);
        assert!((c[1] + p.target[1] * 0.8 - 0.5).abs() < 1e-4);
    }

    #[test]
    fn ignored_box_masks_only_its_own_background_cells() {
        let g = grid();
        // A label at cell (12, 50); an ignored box 8 m further on, over cells (22..23, 50).
        let cells = vec![[12, 50], [22, 50], [23, 50], [40, 50]];
        let label = Box3d::new(Vec3::new(10.0, 0.4, -0.8), Vec3::new(4.0, 1.8, 1.5), 0.0);
        let unsure = Box3d::new(Vec3::new(18.4, 0.4, -0.8), Vec3::new(4.0, 1.8, 1.5), 0.0);
        let mut t = Targets::default();
        t.build(&g, &cells, &[label], &TargetParams::default());
        t.ignore_boxes(&g, &cells, &[unsure], 0.4);
        assert_eq!(t.ignored, vec![false, true, true, false]);
        assert_eq!(t.positives.len(), 1);
        // A rebuild forgets the mask.
        t.build(&g, &cells, &[label], &TargetParams::default());
        assert!(t.ignored.is_empty());
        // A label's own cells stay trained even under an ignored box.
        t.ignore_boxes(&g, &cells, &[label], 0.4);
        assert_eq!(t.ignored, vec![false; 4]);
    }

    #[test]
    fn box_without_nearby_cell_gets_no_positive() {
        let g = grid();
        let cells = vec![[0, 0], [1, 0]];
        let b = Box3d::new(Vec3::new(40.0, 0.0, 0.0), Vec3::new(4.0, 1.8, 1.5), 0.0);
        let mut t = Targets::default();
        t.build(&g, &cells, &[b], &TargetParams::default());
        assert!(t.positives.is_empty());
        assert!(t.heatmap.iter().all(|&h| h == 0.0));
    }
}
