//! Global augmentation of one training sample (OpenPCDet defaults): mirror about the x axis,
//! rotation about z, uniform scaling — applied to points and boxes together. Seeded: the same
//! (seed, epoch, sample) gives the same transform.

use crate::config::AugmentConfig;
use invs_geometry::{Box3d, wrap_angle_rad_f32};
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
