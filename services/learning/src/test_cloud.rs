//! Synthetic clouds for the tests of the label refinement and discovery: the faces of a box
//! a sensor at the origin sees, and the road it does not hide.

use glam::Vec3;
use invs_geometry::Box3d;

pub const SENSOR_HEIGHT_M: f32 = 2.5;
pub const GROUND_Z_M: f32 = -SENSOR_HEIGHT_M;

/// A box standing on the road, centre (x, y), size (l, w, h), heading `yaw`.
pub fn standing(x: f32, y: f32, l: f32, w: f32, h: f32, yaw: f32) -> Box3d {
    Box3d::new(
        Vec3::new(x, y, GROUND_Z_M + 0.5 * h),
        Vec3::new(l, w, h),
        yaw,
    )
}

/// The faces of `b` the sensor at the origin sees (a convex box hides nothing else of
/// itself), sampled every 0.1 m, plus a patch of road around it.
pub fn cloud_of(b: &Box3d) -> Vec<[f32; 4]> {
    let (sin, cos) = b.yaw_rad.sin_cos();
    let (hl, hw, hh) = (0.5 * b.size_m.x, 0.5 * b.size_m.y, 0.5 * b.size_m.z);
    let world = |u: f32, v: f32, z: f32| {
        [
            b.center_m.x + cos * u - sin * v,
            b.center_m.y + sin * u + cos * v,
            b.center_m.z + z,
            0.5,
        ]
    };
    let steps = |half: f32| {
        let n = (2.0 * half / 0.1).round() as i32;
        (0..=n).map(move |i| -half + 2.0 * half * i as f32 / n as f32)
    };
    let mut out = Vec::new();
    // (normal in the box frame, the face's samples)
    for (nu, nv) in [(1.0f32, 0.0f32), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
        let face = world(nu * hl, nv * hw, 0.0);
        let n_world = [cos * nu - sin * nv, sin * nu + cos * nv];
        if n_world[0] * -face[0] + n_world[1] * -face[1] <= 0.0 {
            continue;
        }
        let half_along = if nu != 0.0 { hw } else { hl };
        for t in steps(half_along) {
            for z in steps(hh) {
                let (u, v) = if nu != 0.0 {
                    (nu * hl, t)
                } else {
                    (t, nv * hw)
                };
                out.push(world(u, v, z));
            }
        }
    }
    // The roof, seen from above when lower than the sensor.
    if b.center_m.z + hh < 0.0 {
        for u in steps(hl) {
            for v in steps(hw) {
                out.push(world(u, v, hh));
            }
        }
    }
    // The road, where the box does not hide it (the ray from the sensor to it misses the box).
    let inside = |q: [f32; 3]| {
        let (dx, dy) = (q[0] - b.center_m.x, q[1] - b.center_m.y);
        (cos * dx + sin * dy).abs() <= hl
            && (-sin * dx + cos * dy).abs() <= hw
            && (q[2] - b.center_m.z).abs() <= hh
    };
    for i in -20..=20 {
        for j in -20..=20 {
            let r = [
                b.center_m.x + 0.3 * i as f32,
                b.center_m.y + 0.3 * j as f32,
                GROUND_Z_M,
            ];
            let hidden = (1..=200).any(|k| {
                let t = k as f32 / 200.0;
                inside([t * r[0], t * r[1], t * (r[2] + 0.01)])
            });
            if !hidden {
                out.push([r[0], r[1], r[2], 0.1]);
            }
        }
    }
    out
}
