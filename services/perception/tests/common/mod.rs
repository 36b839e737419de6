//! Synthetic scenes for the perception tests: ground points plus box-shaped cars whose
//! sensor-facing faces are sampled (a cheap stand-in for ray casting; seeded).

#![allow(dead_code)]

use glam::Vec3;
use invs_geometry::Box3d;
use invs_perception::dataset::{PointSource, Sample};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub const GROUND_Z_M: f32 = -1.73;

pub fn scene(seed: u64, cars: usize) -> Sample {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut boxes: Vec<Box3d> = Vec::new();
    while boxes.len() < cars {
        let size = Vec3::new(
            rng.random_range(3.9..4.7),
            rng.random_range(1.7..1.95),
            rng.random_range(1.4..1.7),
        );
        let c = Vec3::new(
            rng.random_range(6.0..45.0),
            rng.random_range(-18.0..18.0),
            GROUND_Z_M + 0.5 * size.z,
        );
        let b = Box3d::new(c, size, rng.random_range(-3.1..3.1));
        if boxes
            .iter()
            .all(|o| (o.center_m - c).truncate().length() > 6.0)
        {
            boxes.push(b);
        }
    }
    let mut pts: Vec<[f32; 4]> = Vec::new();
    for _ in 0..4000 {
        let x = rng.random_range(1.0..60.0f32);
        let y = rng.random_range(-30.0..30.0f32);
        if boxes
            .iter()
            .any(|b| b.contains_point(Vec3::new(x, y, GROUND_Z_M + 0.1), 0.05))
        {
            continue;
        }
        pts.push([x, y, GROUND_Z_M + rng.random_range(-0.03..0.03), 0.2]);
    }
    for b in &boxes {
        let (s, c) = b.yaw_rad.sin_cos();
        let ax = [Vec3::new(c, s, 0.0), Vec3::new(-s, c, 0.0)];
        let half = [0.5 * b.size_m.x, 0.5 * b.size_m.y];
        // Faces whose outward normal points at the sensor (origin), plus the roof.
        let n_pts = (6000.0 / b.center_m.truncate().length().max(5.0)) as usize;
        for _ in 0..n_pts {
            let face = rng.random_range(0..5);
            let u = rng.random_range(-1.0..1.0f32);
            let v = rng.random_range(-1.0..1.0f32);
            let p = if face < 4 {
                let (a, sign) = (face / 2, if face % 2 == 0 { 1.0 } else { -1.0 });
                let normal = ax[a] * sign;
                if normal.dot(-b.center_m) <= 0.0 {
                    continue;
                }
                let other = ax[1 - a];
                b.center_m
                    + normal * half[a]
                    + other * (u * half[1 - a])
                    + Vec3::Z * (v * 0.5 * b.size_m.z)
            } else {
                b.center_m
                    + ax[0] * (u * half[0])
                    + ax[1] * (v * half[1])
                    + Vec3::Z * (0.5 * b.size_m.z)
            };
            pts.push([p.x, p.y, p.z, 0.6]);
        }
    }
    Sample {
        id: format!("synthetic_{seed}"),
        frame: seed as u32,
        points: PointSource::Memory(pts),
        sensor_height_m: invs_perception::frame::DEFAULT_SENSOR_HEIGHT_M,
        boxes,
        ignore: Vec::new(),
    }
}
