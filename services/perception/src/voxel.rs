//! Voxelizer: points in the detection region → active voxels with mean
//! features, written straight into a [`Sites`] set (the first layer's input).
//!
//! Voxel rows come in order of first appearance in the point list, so the
//! same cloud always gives the same rows (no sorting needed for determinism).

use crate::sparse::{Real, Sites};
use invs_config::{FieldError, Validate, check_positive, check_range, join};
use serde::{Deserialize, Serialize};

/// Features per voxel, in this order:
/// 0. mean x, `(x̄ − x_min) / (x_max − x_min)` (0..1: range from the sensor)
/// 1. mean y, `(ȳ − y_mid) / (y_max − y_min)` (−½..½)
/// 2. mean z, `(z̄ − z_min) / (z_max − z_min)` (0..1: absolute height, which
///    translation-invariant convolutions could not otherwise see)
/// 3. mean intensity
/// 4. – 6. mean x, y, z offset from the voxel centre, in voxel sizes (−½..½)
pub const VOXEL_FEATURES: usize = 7;

/// `[detector.network.voxel]`: the detection region around the LiDAR (vehicle
/// sensor frame, x forward, y left, z up) and the voxel grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VoxelConfig {
    /// Region lower corner `[x, y, z]` (inclusive).
    pub range_min_m: [f32; 3],
    /// Region upper corner `[x, y, z]` (exclusive).
    pub range_max_m: [f32; 3],
    pub voxel_size_m: [f32; 3],
    /// Points that would open a voxel beyond this many are dropped.
    pub max_voxels: usize,
}

impl Default for VoxelConfig {
    fn default() -> Self {
        Self {
            range_min_m: [0.0, -40.0, -3.0],
            range_max_m: [80.0, 40.0, 1.0],
            voxel_size_m: [0.1, 0.1, 0.2],
            max_voxels: 40_000,
        }
    }
}

impl VoxelConfig {
    /// Voxel grid shape `[nx, ny, nz]` (each extent rounded up to whole voxels).
    pub fn grid_shape(&self) -> [u32; 3] {
        std::array::from_fn(|d| {
            ((self.range_max_m[d] - self.range_min_m[d]) / self.voxel_size_m[d] - 1e-3)
                .ceil()
                .max(1.0) as u32
        })
    }
}

impl Validate for VoxelConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        const AXES: [&str; 3] = ["x", "y", "z"];
        for (d, axis) in AXES.iter().enumerate() {
            check_positive(
                s,
                &format!("voxel_size_m[{d}]"),
                self.voxel_size_m[d] as f64,
            )?;
            let (lo, hi) = (self.range_min_m[d], self.range_max_m[d]);
            if !(lo.is_finite() && hi.is_finite() && hi > lo) {
                return Err(FieldError::new(
                    join(s, "range_max_m"),
                    format!(
                        "{axis} range [{lo}, {hi}) is empty or not finite (range_max_m must exceed range_min_m)"
                    ),
                ));
            }
        }
        let shape = self.grid_shape();
        let cells = shape.iter().map(|&v| v as u64).product::<u64>();
        if cells > u32::MAX as u64 - 1 {
            return Err(FieldError::new(
                join(s, "voxel_size_m"),
                format!(
                    "grid {shape:?} has {cells} cells; at most 2^32 − 1 fit the packed coordinate"
                ),
            ));
        }
        check_range(s, "max_voxels", self.max_voxels, 1, 10_000_000)?;
        Ok(())
    }
}

/// What one voxelization kept and dropped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VoxelStats {
    pub points_in: usize,
    pub points_used: usize,
    /// Points outside the region (or not finite).
    pub points_outside: usize,
    /// Points dropped because `max_voxels` was reached.
    pub points_over_cap: usize,
    pub voxels: usize,
}

/// Reusable voxelizer (its buffers are kept across frames).
#[derive(Debug, Clone)]
pub struct Voxelizer {
    cfg: VoxelConfig,
    shape: [u32; 3],
    inv_size: [f32; 3],
    /// Per voxel: Σx, Σy, Σz, Σintensity, count.
    sums: Vec<[f32; 5]>,
}

impl Voxelizer {
    /// `cfg` should have passed [`Validate`].
    pub fn new(cfg: &VoxelConfig) -> Self {
        Self::with_grid_multiple(cfg, 1)
    }

    /// As [`Voxelizer::new`], with the grid shape rounded up to a multiple of
    /// `multiple` per dimension (the extra cells lie outside the region and
    /// stay empty), so stride-2 stages never drop a trailing row.
    pub fn with_grid_multiple(cfg: &VoxelConfig, multiple: u32) -> Self {
        let m = multiple.max(1);
        Self {
            cfg: cfg.clone(),
            shape: cfg.grid_shape().map(|v| v.div_ceil(m) * m),
            inv_size: cfg.voxel_size_m.map(|v| 1.0 / v),
            sums: Vec::with_capacity(cfg.max_voxels),
        }
    }

    pub fn config(&self) -> &VoxelConfig {
        &self.cfg
    }

    pub fn shape(&self) -> [u32; 3] {
        self.shape
    }

    /// Voxelizes `points` (`[x, y, z, intensity]`, sensor frame) into `sites`
    /// (reset to the voxel grid) and `features` (`sites.len() × VOXEL_FEATURES`).
    pub fn voxelize<T: Real>(
        &mut self,
        points: &[[f32; 4]],
        sites: &mut Sites,
        features: &mut Vec<T>,
    ) -> VoxelStats {
        let cfg = &self.cfg;
        let (lo, hi) = (cfg.range_min_m, cfg.range_max_m);
        let expected = (points.len() / 2).min(cfg.max_voxels);
        sites.reset(self.shape, expected);
        self.sums.clear();
        let mut st = VoxelStats {
            points_in: points.len(),
            ..Default::default()
        };
        let (mut last_key, mut last_row) = (u32::MAX, 0u32);
        for p in points {
            // `!(a && b)` so NaN falls outside too.
            if !(p[0] >= lo[0]
                && p[0] < hi[0]
                && p[1] >= lo[1]
                && p[1] < hi[1]
                && p[2] >= lo[2]
                && p[2] < hi[2])
            {
                st.points_outside += 1;
                continue;
            }
            let c: [u32; 3] = std::array::from_fn(|d| {
                let v = (p[d] - lo[d]) * self.inv_size[d];
                // SAFETY: `lo ≤ p < hi` (checked above, so finite), hence `v`
                // is finite and in `[0, 2^33)`, inside `i64`: one truncating
                // convert, without the saturating `as` cast's fix-ups.
                let i = unsafe { v.to_int_unchecked::<i64>() };
                i.min(self.shape[d] as i64 - 1) as u32
            });
            // Consecutive returns often share a voxel (near range, one beam
            // column): reuse the last row without a lookup.
            let key = sites.key(c);
            let row = if key == last_key {
                last_row
            } else if sites.len() < cfg.max_voxels {
                let (row, inserted) = sites.insert(c);
                if inserted {
                    self.sums.push([0.0; 5]);
                }
                row
            } else if let Some(row) = sites.row(c) {
                row
            } else {
                st.points_over_cap += 1;
                continue;
            };
            (last_key, last_row) = (key, row);
            let s = &mut self.sums[row as usize];
            s[0] += p[0];
            s[1] += p[1];
            s[2] += p[2];
            s[3] += p[3];
            s[4] += 1.0;
            st.points_used += 1;
        }
        st.voxels = sites.len();
        let n = sites.len();
        features.clear();
        features.resize(n * VOXEL_FEATURES, T::ZERO);
        let ext: [f32; 3] = std::array::from_fn(|d| 1.0 / (hi[d] - lo[d]));
        let y_mid = 0.5 * (lo[1] + hi[1]);
        let vs = cfg.voxel_size_m;
        for ((f, s), c) in features
            .chunks_exact_mut(VOXEL_FEATURES)
            .zip(&self.sums)
            .zip(sites.coords())
        {
            let inv_n = 1.0 / s[4];
            let m = [s[0] * inv_n, s[1] * inv_n, s[2] * inv_n, s[3] * inv_n];
            let centre: [f32; 3] = std::array::from_fn(|d| lo[d] + (c[d] as f32 + 0.5) * vs[d]);
            let vals = [
                (m[0] - lo[0]) * ext[0],
                (m[1] - y_mid) * ext[1],
                (m[2] - lo[2]) * ext[2],
                m[3],
                (m[0] - centre[0]) * self.inv_size[0],
                (m[1] - centre[1]) * self.inv_size[1],
                (m[2] - centre[2]) * self.inv_size[2],
            ];
            for (o, v) in f.iter_mut().zip(vals) {
                *o = T::from_f32(v);
            }
        }
        st
    }
}

/// A deterministic synthetic LiDAR frame for tests and benchmarks (until
/// simulator frames are used): 64 beams from +10° to −30°, 0.2° azimuth steps
/// over the front 90°, mounted 2.5 m above a flat road, with building walls
/// and car-shaped boxes (body + cabin). Gives about 20–30 k points.
pub mod synthetic {
    use invs_geometry::Box3d;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Ray–box hit distance (box in the sensor frame, yaw about z).
    fn ray_box(o: [f32; 3], d: [f32; 3], b: &Box3d) -> Option<f32> {
        let (s, c) = b.yaw_rad.sin_cos();
        let rel = [
            o[0] - b.center_m.x,
            o[1] - b.center_m.y,
            o[2] - b.center_m.z,
        ];
        let lo = [c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2]];
        let ld = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
        let half = [b.size_m.x * 0.5, b.size_m.y * 0.5, b.size_m.z * 0.5];
        let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
        for a in 0..3 {
            if ld[a].abs() < 1e-9 {
                if lo[a].abs() > half[a] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / ld[a];
            let (mut ta, mut tb) = ((-half[a] - lo[a]) * inv, (half[a] - lo[a]) * inv);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
            if t0 > t1 {
                return None;
            }
        }
        (t0 > 0.0).then_some(t0)
    }

    /// Car label boxes (road at z = −2.5 m) and the shapes that get hit.
    pub fn cars(seed: u64, n: usize) -> (Vec<Box3d>, Vec<Box3d>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut labels: Vec<Box3d> = Vec::new();
        let mut shapes = Vec::new();
        let mut tries = 0;
        while labels.len() < n && tries < 10_000 {
            tries += 1;
            let x = rng.random_range(5.0..70.0f32);
            let y = rng.random_range(-0.9..0.9f32) * x;
            let (l, w, h) = (
                rng.random_range(3.8..4.8f32),
                rng.random_range(1.7..2.0f32),
                rng.random_range(1.4..1.7f32),
            );
            let yaw = rng.random_range(-3.1..3.1f32);
            if labels
                .iter()
                .any(|b| (b.center_m.x - x).hypot(b.center_m.y - y) < 6.0)
            {
                continue;
            }
            let label = Box3d {
                center_m: glam::Vec3::new(x, y, -2.5 + h * 0.5),
                size_m: glam::Vec3::new(l, w, h),
                yaw_rad: yaw,
            };
            let body_h = h * 0.55;
            let body = Box3d {
                center_m: glam::Vec3::new(x, y, -2.5 + 0.15 + body_h * 0.5),
                size_m: glam::Vec3::new(l, w, body_h - 0.3),
                yaw_rad: yaw,
            };
            let (s, c) = yaw.sin_cos();
            let cabin = Box3d {
                center_m: glam::Vec3::new(
                    x - 0.1 * l * c,
                    y - 0.1 * l * s,
                    -2.5 + body_h + (h - body_h) * 0.5,
                ),
                size_m: glam::Vec3::new(l * 0.5, w * 0.9, h - body_h),
                yaw_rad: yaw,
            };
            labels.push(label);
            shapes.push(body);
            shapes.push(cabin);
        }
        (labels, shapes)
    }

    /// One frame: points `[x, y, z, intensity]` and the car label boxes.
    pub fn scan(seed: u64, n_cars: usize) -> (Vec<[f32; 4]>, Vec<Box3d>) {
        let (labels, mut shapes) = cars(seed, n_cars);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        // Building walls (thin tall boxes) and a few poles.
        for side in [-1.0f32, 1.0] {
            let off = rng.random_range(18.0..30.0f32);
            shapes.push(Box3d {
                center_m: glam::Vec3::new(60.0, side * off, 2.5),
                size_m: glam::Vec3::new(80.0, 0.5, 10.0),
                yaw_rad: 0.0,
            });
        }
        for _ in 0..12 {
            let x = rng.random_range(5.0..80.0f32);
            let y = rng.random_range(-15.0..15.0f32);
            if labels
                .iter()
                .any(|b| (b.center_m.x - x).hypot(b.center_m.y - y) < 4.0)
            {
                continue;
            }
            shapes.push(Box3d {
                center_m: glam::Vec3::new(x, y, 0.0),
                size_m: glam::Vec3::new(0.3, 0.3, 5.0),
                yaw_rad: 0.0,
            });
        }
        let mut points = Vec::with_capacity(30_000);
        let origin = [0.0f32; 3];
        let ground_z = -2.5f32;
        for beam in 0..64 {
            let el = (10.0 - 40.0 * beam as f32 / 63.0).to_radians();
            for step in 0..450 {
                let az = (-45.0 + 0.2 * step as f32).to_radians();
                let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
                let mut best = 100.0f32;
                let mut hit = false;
                if d[2] < 0.0 {
                    let t = ground_z / d[2];
                    if t < best {
                        best = t;
                        hit = true;
                    }
                }
                for s in &shapes {
                    if let Some(t) = ray_box(origin, d, s)
                        && t < best
                    {
                        best = t;
                        hit = true;
                    }
                }
                if !hit || rng.random::<f32>() < 0.05 {
                    continue;
                }
                let r = best + rng.random_range(-0.02..0.02f32);
                let intensity = (1.0 - r / 120.0).clamp(0.0, 1.0) * rng.random_range(0.3..1.0f32);
                points.push([d[0] * r, d[1] * r, d[2] * r, intensity]);
            }
        }
        (points, labels)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn means_and_offsets_are_per_voxel() {
        let cfg = VoxelConfig::default();
        let mut vx = Voxelizer::new(&cfg);
        let mut sites = Sites::new();
        let mut f: Vec<f32> = Vec::new();
        let pts = [
            [10.01, 0.01, -2.9, 0.2],
            [10.03, 0.05, -2.85, 0.4],
            [50.0, -39.99, 0.99, 1.0],
            [80.0, 0.0, 0.0, 1.0],     // x_max is exclusive
            [f32::NAN, 0.0, 0.0, 1.0], // not finite
            [10.02, 0.03, -2.88, 0.6], // same voxel as the first
        ];
        let st = vx.voxelize(&pts, &mut sites, &mut f);
        assert_eq!(st.voxels, 2);
        assert_eq!(st.points_outside, 2);
        assert_eq!(st.points_used, 4);
        assert_eq!(sites.shape(), [800, 800, 20]);
        assert_eq!(sites.coords()[0], [100, 400, 0]);
        let v0 = &f[..VOXEL_FEATURES];
        assert!((v0[0] - 10.02 / 80.0).abs() < 1e-6);
        assert!((v0[3] - 0.4).abs() < 1e-6);
        // mean x 10.02 in voxel [10.0, 10.1): centre 10.05 → offset −0.3 voxels
        assert!((v0[4] + 0.3).abs() < 1e-3, "{v0:?}");
        assert!((v0[5] + 0.2).abs() < 1e-3, "{v0:?}");
    }

    #[test]
    fn max_voxels_caps_and_counts() {
        let cfg = VoxelConfig {
            max_voxels: 3,
            ..Default::default()
        };
        let mut vx = Voxelizer::new(&cfg);
        let mut sites = Sites::new();
        let mut f: Vec<f64> = Vec::new();
        let pts: Vec<[f32; 4]> = (0..10).map(|i| [1.0 + i as f32, 0.0, 0.0, 0.5]).collect();
        let st = vx.voxelize(&pts, &mut sites, &mut f);
        assert_eq!((st.voxels, st.points_over_cap, st.points_used), (3, 7, 3));
        assert_eq!(f.len(), 3 * VOXEL_FEATURES);
    }

    #[test]
    fn invalid_config_names_the_field() {
        let bad = VoxelConfig {
            voxel_size_m: [0.1, 0.0, 0.2],
            ..Default::default()
        };
        assert_eq!(
            bad.validate("detector.network.voxel").unwrap_err().path,
            "detector.network.voxel.voxel_size_m[1]"
        );
        let bad = VoxelConfig {
            range_max_m: [0.0, 40.0, 1.0],
            ..Default::default()
        };
        assert!(bad.validate("v").unwrap_err().message.contains("x range"));
        let tiny = VoxelConfig {
            voxel_size_m: [0.001; 3],
            ..Default::default()
        };
        assert!(tiny.validate("v").is_err());
        assert!(VoxelConfig::default().validate("v").is_ok());
    }

    #[test]
    fn synthetic_scan_is_deterministic_and_realistic() {
        let (a, boxes) = synthetic::scan(1, 12);
        let (b, _) = synthetic::scan(1, 12);
        assert_eq!(a, b);
        assert_eq!(boxes.len(), 12);
        assert!((15_000..35_000).contains(&a.len()), "{} points", a.len());
    }
}
