//! Vehicle bodies: each kind is a union of boxes (lower body + cabin, or cab + cargo box) with
//! its own dimensions. The label box is the tight box around all parts, from the road up.
//! Also the footprints' overlap test, which the traffic, the map and the spawn points use.

use crate::truth::VehicleKind;
use glam::{Vec2, Vec3};

/// One box of a vehicle's shape, in the vehicle frame (origin at the footprint centre on the
/// road, x forward, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Part {
    /// Centre of the part's footprint (x, y) and its z range.
    pub center_xy_m: [f32; 2],
    pub half_xy_m: [f32; 2],
    pub z_m: [f32; 2],
    /// Reflectivity used for the LiDAR intensity (glass is darker than paint).
    pub reflectivity: f32,
}

/// Dimensions of the longest and widest kind (the truck); used for conservative checks.
pub const MAX_LENGTH_M: f32 = 7.6 * MAX_SCALE;
pub const MAX_WIDTH_M: f32 = 2.45 * MAX_SCALE;
/// Height of the tallest kind (the truck).
pub const MAX_HEIGHT_M: f32 = 3.3 * MAX_SCALE;
/// Per-vehicle size jitter is drawn from `1/MAX_SCALE ..= MAX_SCALE` (unless
/// `[traffic.sizes]` gives the kind a distribution, bounded by these same limits).
pub const MAX_SCALE: f32 = 1.04;

/// Nominal (l, w, h) of a kind.
pub fn nominal_size_m(kind: VehicleKind) -> Vec3 {
    match kind {
        VehicleKind::Sedan => Vec3::new(4.6, 1.85, 1.45),
        VehicleKind::Suv => Vec3::new(4.8, 1.95, 1.75),
        VehicleKind::Van => Vec3::new(5.2, 2.0, 2.1),
        VehicleKind::Truck => Vec3::new(7.6, 2.45, 3.3),
    }
}

const PAINT: f32 = 0.6;
const GLASS: f32 = 0.15;

/// The parts of `kind` scaled to the vehicle's size `size_m` (l, w, h). Always two parts.
pub fn parts(kind: VehicleKind, size_m: Vec3) -> [Part; 2] {
    let n = nominal_size_m(kind);
    let (sx, sy, sz) = (size_m.x / n.x, size_m.y / n.y, size_m.z / n.z);
    // (x0, x1, half width, z0, z1, reflectivity) in nominal metres.
    let raw: [(f32, f32, f32, f32, f32, f32); 2] = match kind {
        VehicleKind::Sedan => [
            (-2.3, 2.3, 0.925, 0.25, 0.95, PAINT),
            (-1.55, 0.95, 0.82, 0.95, 1.45, GLASS),
        ],
        VehicleKind::Suv => [
            (-2.4, 2.4, 0.975, 0.3, 1.05, PAINT),
            (-2.1, 1.1, 0.9, 1.05, 1.75, GLASS),
        ],
        VehicleKind::Van => [
            (-2.6, 2.6, 1.0, 0.3, 1.0, PAINT),
            (-2.6, 1.7, 0.98, 1.0, 2.1, PAINT),
        ],
        VehicleKind::Truck => [
            // Cab in front, cargo box behind (its floor sits high above the road).
            (2.0, 3.8, 1.2, 0.4, 2.9, PAINT),
            (-3.8, 1.8, 1.225, 0.9, 3.3, PAINT),
        ],
    };
    raw.map(|(x0, x1, hw, z0, z1, refl)| Part {
        center_xy_m: [0.5 * (x0 + x1) * sx, 0.0],
        half_xy_m: [0.5 * (x1 - x0) * sx, hw * sy],
        z_m: [z0 * sz, z1 * sz],
        reflectivity: refl,
    })
}

/// Separating-axis test of two rectangles (centre, heading, half extents) grown by `margin`.
pub fn rects_overlap(
    c1: Vec2,
    yaw1: f32,
    h1: Vec2,
    c2: Vec2,
    yaw2: f32,
    h2: Vec2,
    margin: f32,
) -> bool {
    let (h1, h2) = (
        h1 + Vec2::splat(margin * 0.5),
        h2 + Vec2::splat(margin * 0.5),
    );
    let d = c2 - c1;
    let r = h1.length() + h2.length();
    if d.length_squared() > r * r {
        return false;
    }
    let a1 = Vec2::from_angle(yaw1);
    let a2 = Vec2::from_angle(yaw2);
    let axes = [a1, a1.perp(), a2, a2.perp()];
    for ax in axes {
        let p1 = h1.x * a1.dot(ax).abs() + h1.y * a1.perp().dot(ax).abs();
        let p2 = h2.x * a2.dot(ax).abs() + h2.y * a2.perp().dot(ax).abs();
        if d.dot(ax).abs() > p1 + p2 {
            return false;
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn label_box_is_tight_around_the_parts() {
        for kind in [
            VehicleKind::Sedan,
            VehicleKind::Suv,
            VehicleKind::Van,
            VehicleKind::Truck,
        ] {
            let size = nominal_size_m(kind) * 1.02;
            let ps = parts(kind, size);
            let (mut x0, mut x1, mut y1, mut z1) = (f32::MAX, f32::MIN, 0.0f32, 0.0f32);
            for p in ps {
                x0 = x0.min(p.center_xy_m[0] - p.half_xy_m[0]);
                x1 = x1.max(p.center_xy_m[0] + p.half_xy_m[0]);
                y1 = y1.max(p.half_xy_m[1]);
                z1 = z1.max(p.z_m[1]);
                assert!(p.z_m[0] >= 0.0 && p.z_m[0] < p.z_m[1]);
            }
            assert!((x0 + 0.5 * size.x).abs() < 1e-4, "{kind:?}");
            assert!((x1 - 0.5 * size.x).abs() < 1e-4, "{kind:?}");
            assert!((2.0 * y1 - size.y).abs() < 1e-4, "{kind:?}");
            assert!((z1 - size.z).abs() < 1e-4, "{kind:?}");
            assert!(size.x <= MAX_LENGTH_M && size.y <= MAX_WIDTH_M && size.z <= MAX_HEIGHT_M);
        }
    }
}
