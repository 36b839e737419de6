//! Global augmentation of one training sample (OpenPCDet defaults): mirror about the x axis,
//! rotation about z, uniform scaling — applied to points and boxes together — and, before it,
//! random object scaling (ST3D's ROS, [`scale_objects`]). Seeded: the same (seed, epoch,
//! sample) gives the same transform.

use crate::config::AugmentConfig;
use glam::Vec3;
use invs_geometry::{Box3d, bev_iou, wrap_angle_rad_f32};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One drawn global transform: optional flip (y → −y) first, then rotation, then scaling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GlobalAugment {
    pub flip_y: bool,
    pub rotation_rad: f32,
    pub scale: f32,
}

impl GlobalAugment {
    pub const IDENTITY: Self = Self {
        flip_y: false,
        rotation_rad: 0.0,
        scale: 1.0,
    };

    /// Draws a transform for (`seed`, `epoch`, `sample`); identity when disabled.
    pub fn draw(cfg: &AugmentConfig, seed: u64, epoch: u32, sample: u64) -> Self {
        if !cfg.enabled {
            return Self::IDENTITY;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ sample.rotate_left(32),
        );
        let flip_y = rng.random::<f32>() < cfg.flip_probability;
        let r = cfg.rotation_deg.to_radians();
        let rotation_rad = if r > 0.0 {
            rng.random_range(-r..=r)
        } else {
            0.0
        };
        let scale = if cfg.scale_max > cfg.scale_min {
            rng.random_range(cfg.scale_min..=cfg.scale_max)
        } else {
            cfg.scale_min
        };
        Self {
            flip_y,
            rotation_rad,
            scale,
        }
    }

    #[inline]
    fn xy(&self, x: f32, y: f32) -> (f32, f32) {
        let y = if self.flip_y { -y } else { y };
        let (s, c) = self.rotation_rad.sin_cos();
        (self.scale * (c * x - s * y), self.scale * (s * x + c * y))
    }

    /// Transforms points in place (intensity unchanged).
    pub fn apply_points(&self, points: &mut [[f32; 4]]) {
        for p in points {
            let (x, y) = self.xy(p[0], p[1]);
            p[0] = x;
            p[1] = y;
            p[2] *= self.scale;
        }
    }

    /// Transforms boxes in place.
    pub fn apply_boxes(&self, boxes: &mut [Box3d]) {
        for b in boxes {
            let (x, y) = self.xy(b.center_m.x, b.center_m.y);
            b.center_m = glam::Vec3::new(x, y, b.center_m.z * self.scale);
            b.size_m *= self.scale;
            let yaw = if self.flip_y { -b.yaw_rad } else { b.yaw_rad };
            b.yaw_rad = wrap_angle_rad_f32(yaw + self.rotation_rad);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn same_seed_same_transform_and_ranges_hold() {
        let cfg = AugmentConfig::default();
        let a = GlobalAugment::draw(&cfg, 5, 2, 17);
        assert_eq!(a, GlobalAugment::draw(&cfg, 5, 2, 17));
        assert_ne!(a, GlobalAugment::draw(&cfg, 5, 3, 17));
        let mut flips = 0;
        for s in 0..400 {
            let g = GlobalAugment::draw(&cfg, 1, 0, s);
            assert!(g.rotation_rad.abs() <= 45f32.to_radians() + 1e-6);
            assert!((0.95..=1.05).contains(&g.scale));
            flips += g.flip_y as u32;
        }
        assert!((150..250).contains(&flips), "{flips}");
        let off = AugmentConfig {
            enabled: false,
            ..cfg
        };
        assert_eq!(GlobalAugment::draw(&off, 1, 0, 0), GlobalAugment::IDENTITY);
    }

    #[test]
    fn points_on_a_box_stay_on_the_box() {
        let b = Box3d::new(Vec3::new(12.0, 3.0, -1.0), Vec3::new(4.0, 1.8, 1.5), 0.7);
        // Corners shrunk slightly towards the centre: inside before and after.
        let mut pts: Vec<[f32; 4]> = b
            .corners()
            .iter()
            .map(|c| {
                let q = b.center_m + (*c - b.center_m) * 0.95;
                [q.x, q.y, q.z, 0.3]
            })
            .collect();
        let g = GlobalAugment {
            flip_y: true,
            rotation_rad: 0.6,
            scale: 1.04,
        };
        let mut boxes = [b];
        g.apply_points(&mut pts);
        g.apply_boxes(&mut boxes);
        for p in &pts {
            assert!(
                boxes[0].contains_point(Vec3::new(p[0], p[1], p[2]), 1e-4),
                "{p:?}"
            );
            assert_eq!(p[3], 0.3);
        }
        assert!((boxes[0].size_m.x - 4.16).abs() < 1e-5);
    }
}

/// Points within this distance of a box's faces are the object's (as in `paste.rs`).
const OBJECT_MARGIN_M: f32 = 0.15;

/// Random object scaling (ST3D's ROS): every box whose scaled footprint overlaps no other box
/// gets a factor `s` drawn in `cfg.object_scale`; its points (those within
/// [`OBJECT_MARGIN_M`] of the box) and the box are scaled by `s` about the box's bottom centre,
/// so the object stays on the road, and other points inside the grown box are removed (they
/// would be inside a solid body). Off (and no draw) when the range is `[1, 1]` or augmentation
/// is disabled. Returns how many objects were scaled.
pub fn scale_objects(
    cfg: &AugmentConfig,
    seed: u64,
    epoch: u32,
    sample: u64,
    points: &mut Vec<[f32; 4]>,
    boxes: &mut [Box3d],
) -> u32 {
    let [lo, hi] = cfg.object_scale;
    if !cfg.enabled || (lo == 1.0 && hi == 1.0) {
        return 0;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(
        seed.rotate_left(7)
            ^ (epoch as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ sample.wrapping_mul(0x1656_67B1_9E37_79F9),
    );
    let mut scaled = 0;
    for i in 0..boxes.len() {
        let s = if hi > lo {
            rng.random_range(lo..=hi)
        } else {
            lo
        };
        let old = boxes[i];
        let anchor = old.center_m - Vec3::new(0.0, 0.0, 0.5 * old.size_m.z);
        let mut new = old;
        new.size_m *= s;
        new.center_m = anchor + Vec3::new(0.0, 0.0, 0.5 * new.size_m.z);
        let clear = boxes
            .iter()
            .enumerate()
            .all(|(j, b)| j == i || bev_iou(b, &new) <= 0.0);
        if !clear || s == 1.0 {
            continue;
        }
        points.retain_mut(|p| {
            let q = Vec3::new(p[0], p[1], p[2]);
            if old.contains_point(q, OBJECT_MARGIN_M) {
                let r = anchor + s * (q - anchor);
                (p[0], p[1], p[2]) = (r.x, r.y, r.z);
                true
            } else {
                !new.contains_point(q, 0.0)
            }
        });
        boxes[i] = new;
        scaled += 1;
    }
    scaled
}

#[cfg(test)]
mod object_scaling_tests {
    use super::*;

    fn cfg(range: [f32; 2]) -> AugmentConfig {
        AugmentConfig {
            object_scale: range,
            ..AugmentConfig::default()
        }
    }

    #[test]
    fn an_object_grows_about_its_bottom_centre_with_its_points() {
        let b = Box3d::new(Vec3::new(10.0, 0.0, -1.75), Vec3::new(4.0, 1.6, 1.5), 0.3);
        let mut boxes = [b];
        // A point on the roof, one on the road far away, one just beside the box that the
        // grown box swallows.
        let mut pts = vec![
            [10.0, 0.0, -1.0, 0.5],
            [30.0, 5.0, -2.5, 0.1],
            [10.0 + 0.3_f32.cos() * 2.3, 0.3_f32.sin() * 2.3, -2.0, 0.2],
        ];
        let n = scale_objects(&cfg([1.2, 1.2]), 1, 0, 7, &mut pts, &mut boxes);
        assert_eq!(n, 1);
        let g = boxes[0];
        assert!((g.size_m - b.size_m * 1.2).length() < 1e-5);
        // The bottom stays on the road (z = -2.5).
        assert!((g.center_m.z - 0.5 * g.size_m.z + 2.5).abs() < 1e-5);
        assert_eq!(pts.len(), 2, "{pts:?}");
        // The roof point moved up by 0.2 × its height above the road.
        assert!(
            (pts[0][2] - (-2.5 + 1.2 * 1.5)).abs() < 1e-5,
            "{:?}",
            pts[0]
        );
        assert_eq!(pts[1], [30.0, 5.0, -2.5, 0.1]);
    }

    #[test]
    fn off_by_default_and_overlapping_boxes_keep_their_size() {
        let a = Box3d::new(Vec3::new(10.0, 0.0, -1.75), Vec3::new(4.0, 1.6, 1.5), 0.0);
        let b = Box3d::new(Vec3::new(14.1, 0.0, -1.75), Vec3::new(4.0, 1.6, 1.5), 0.0);
        let mut boxes = [a, b];
        let mut pts = vec![[10.0, 0.0, -1.0, 0.5]];
        assert_eq!(
            scale_objects(&AugmentConfig::default(), 1, 0, 7, &mut pts, &mut boxes),
            0
        );
        // Grown by 1.1 each would overlap the other: neither is scaled.
        assert_eq!(
            scale_objects(&cfg([1.1, 1.1]), 1, 0, 7, &mut pts, &mut boxes),
            0
        );
        assert_eq!(boxes, [a, b]);
        assert_eq!(pts, vec![[10.0, 0.0, -1.0, 0.5]]);
    }
}
