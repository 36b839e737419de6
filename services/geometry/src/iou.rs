//! Rotated IoU by convex-polygon clipping (Sutherland–Hodgman) on fixed-size arrays, so it never
//! allocates and is cheap enough for NMS, fusion pruning and AP matching. Computed in f64: the
//! areas of nearly-identical boxes would otherwise lose their last digits.

use crate::Box3d;
use crate::boxes::rectangle_corners;

fn corners_f64(b: &Box3d) -> [[f64; 2]; 4] {
    let (s, c) = (b.yaw_rad as f64).sin_cos();
    let (cx, cy) = (b.center_m.x as f64, b.center_m.y as f64);
    let (hl, hw) = (0.5 * b.size_m.x as f64, 0.5 * b.size_m.y as f64);
    [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]]
        .map(|[x, y]| [cx + c * x - s * y, cy + s * x + c * y])
}

/// Shoelace area of a simple polygon (positive when counter-clockwise).
pub fn polygon_area(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    let mut a = 0.0;
    for i in 0..n {
        let j = (i + 1) % n;
        a += p[i][0] * p[j][1] - p[j][0] * p[i][1];
    }
    0.5 * a
}

/// Area of the intersection of the two boxes' ground-plane rectangles (m²).
pub fn bev_intersection_area(a: &Box3d, b: &Box3d) -> f64 {
    if circles_apart(
        a.center_m.truncate(),
        circumradius(a),
        b.center_m.truncate(),
        circumradius(b),
    ) {
        return 0.0;
    }
    clipped_area(&corners_f64(a), &corners_f64(b))
}

fn circumradius(b: &Box3d) -> f64 {
    0.5 * ((b.size_m.x as f64).hypot(b.size_m.y as f64))
}

/// Quick reject on circumscribed circles.
#[inline]
fn circles_apart(ca: glam::Vec2, ra: f64, cb: glam::Vec2, rb: f64) -> bool {
    let dx = (ca.x - cb.x) as f64;
    let dy = (ca.y - cb.y) as f64;
    dx * dx + dy * dy >= (ra + rb) * (ra + rb)
}

/// Area of the intersection of two convex CCW quadrilaterals: clips `pa` by each edge of `pb`.
fn clipped_area(pa: &[[f64; 2]; 4], pb: &[[f64; 2]; 4]) -> f64 {
    let mut buf = [[0.0f64; 2]; 16];
    let mut tmp = [[0.0f64; 2]; 16];
    buf[..4].copy_from_slice(pa);
    let mut n = 4usize;
    for e in 0..4 {
        let p0 = pb[e];
        let p1 = pb[(e + 1) % 4];
        let (ex, ey) = (p1[0] - p0[0], p1[1] - p0[1]);
        let side = |q: [f64; 2]| ex * (q[1] - p0[1]) - ey * (q[0] - p0[0]);
        let mut m = 0usize;
        for i in 0..n {
            let cur = buf[i];
            let nxt = buf[(i + 1) % n];
            let sc = side(cur);
            let sn = side(nxt);
            if sc >= 0.0 {
                tmp[m] = cur;
                m += 1;
            }
            if (sc >= 0.0) != (sn >= 0.0) {
                let t = sc / (sc - sn);
                tmp[m] = [
                    cur[0] + t * (nxt[0] - cur[0]),
                    cur[1] + t * (nxt[1] - cur[1]),
                ];
                m += 1;
            }
        }
        n = m;
        if n < 3 {
            return 0.0;
        }
        buf[..n].copy_from_slice(&tmp[..n]);
    }
    polygon_area(&buf[..n]).max(0.0)
}

/// A box with what [`iou_3d`] derives from it (footprint corners, circumradius, height range,
/// volume) computed once, for a box compared with many others (the fusion's pruning and its
/// average's gate). [`iou_3d_prepared`] gives bit for bit what [`iou_3d`] gives.
#[derive(Debug, Clone, Copy)]
pub struct PreparedBox {
    corners: [[f64; 2]; 4],
    center: glam::Vec2,
    radius: f64,
    z_range: (f32, f32),
    volume_m3: f32,
}

impl PreparedBox {
    pub fn new(b: &Box3d) -> Self {
        Self {
            corners: corners_f64(b),
            center: b.center_m.truncate(),
            radius: circumradius(b),
            z_range: b.z_range_m(),
            volume_m3: b.volume_m3(),
        }
    }

    /// The footprint's circumradius (m).
    pub fn radius_m(&self) -> f64 {
        self.radius
    }

    /// The footprints' circumcircles do not meet, so they cannot overlap: the quick reject
    /// of [`iou_3d_prepared`], for a caller that tests many pairs before the IoU itself.
    #[inline]
    pub fn footprints_apart(&self, other: &PreparedBox) -> bool {
        circles_apart(self.center, self.radius, other.center, other.radius)
    }
}

/// [`iou_3d`] of two prepared boxes.
pub fn iou_3d_prepared(a: &PreparedBox, b: &PreparedBox) -> f32 {
    let va = a.volume_m3 as f64;
    let vb = b.volume_m3 as f64;
    if !(va > 0.0 && vb > 0.0) {
        return 0.0;
    }
    let (a0, a1) = a.z_range;
    let (b0, b1) = b.z_range;
    let dz = (a1.min(b1) - a0.max(b0)) as f64;
    if dz <= 0.0 {
        return 0.0;
    }
    let area = if a.footprints_apart(b) {
        0.0
    } else {
        clipped_area(&a.corners, &b.corners)
    };
    let inter = area * dz;
    let union = va + vb - inter;
    if union <= 0.0 {
        0.0
    } else {
        (inter / union).clamp(0.0, 1.0) as f32
    }
}

/// [`bev_intersection_area`] by parry2d's convex-polygon intersection (O'Rourke's algorithm,
/// in f32): the hand clipper's oracle in the property tests and its opponent in the benchmark
/// (`benches/benches/parry_vs_hand.rs`). The hand clipper stays on the hot path because it is
/// faster (BENCHMARKS.md) and works in f64.
pub fn bev_intersection_area_parry(a: &Box3d, b: &Box3d) -> f64 {
    use glam::Vec2;
    let d = (b.center_m - a.center_m).truncate();
    let ra = 0.5 * a.size_m.x.hypot(a.size_m.y);
    let rb = 0.5 * b.size_m.x.hypot(b.size_m.y);
    if d.length_squared() >= (ra + rb) * (ra + rb) {
        return 0.0;
    }
    // Relative to a's centre, so f32 spends its digits on the shapes, not on the position.
    let pa = rectangle_corners(0.0, 0.0, a.size_m.x, a.size_m.y, a.yaw_rad).map(Vec2::from);
    let pb = rectangle_corners(d.x, d.y, b.size_m.x, b.size_m.y, b.yaw_rad).map(Vec2::from);
    let mut pts = [[0.0f64; 2]; 16];
    let mut n = 0;
    parry2d::transformation::convex_polygons_intersection(&pa, &pb, |on_a, on_b| {
        let p = match (on_a, on_b) {
            (Some(l), _) => l.to_point(&pa),
            (None, Some(l)) => l.to_point(&pb),
            (None, None) => return,
        };
        if n < pts.len() {
            pts[n] = [p.x as f64, p.y as f64];
            n += 1;
        }
    });
    polygon_area(&pts[..n]).abs()
}

/// Rotated IoU on the ground plane, in [0, 1]. Degenerate boxes give 0.
pub fn bev_iou(a: &Box3d, b: &Box3d) -> f32 {
    let area_a = a.size_m.x as f64 * a.size_m.y as f64;
    let area_b = b.size_m.x as f64 * b.size_m.y as f64;
    if !(area_a > 0.0 && area_b > 0.0) {
        return 0.0;
    }
    let inter = bev_intersection_area(a, b);
    let union = area_a + area_b - inter;
    if union <= 0.0 {
        0.0
    } else {
        (inter / union).clamp(0.0, 1.0) as f32
    }
}

/// Rotated 3D IoU (BEV intersection × z overlap over the union volume), in [0, 1].
pub fn iou_3d(a: &Box3d, b: &Box3d) -> f32 {
    let va = a.volume_m3() as f64;
    let vb = b.volume_m3() as f64;
    if !(va > 0.0 && vb > 0.0) {
        return 0.0;
    }
    let (a0, a1) = a.z_range_m();
    let (b0, b1) = b.z_range_m();
    let dz = (a1.min(b1) - a0.max(b0)) as f64;
    if dz <= 0.0 {
        return 0.0;
    }
    let inter = bev_intersection_area(a, b) * dz;
    let union = va + vb - inter;
    if union <= 0.0 {
        0.0
    } else {
        (inter / union).clamp(0.0, 1.0) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use proptest::prelude::*;

    fn bx(x: f32, y: f32, z: f32, l: f32, w: f32, h: f32, yaw: f32) -> Box3d {
        Box3d::new(Vec3::new(x, y, z), Vec3::new(l, w, h), yaw)
    }

    #[test]
    fn known_values() {
        let a = bx(0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0);
        let b = bx(1.0, 0.0, 0.0, 2.0, 2.0, 2.0, 0.0);
        assert!((bev_iou(&a, &b) - 1.0 / 3.0).abs() < 1e-6);
        assert!((iou_3d(&a, &b) - 1.0 / 3.0).abs() < 1e-6);
        let c = bx(0.0, 0.0, 1.0, 2.0, 2.0, 2.0, 0.0);
        assert!((iou_3d(&a, &c) - 1.0 / 3.0).abs() < 1e-6);
        // A square turned by 45° inside itself: intersection is an octagon of area 8(√2−1).
        let d = bx(0.0, 0.0, 0.0, 2.0, 2.0, 2.0, std::f32::consts::FRAC_PI_4);
        let inter = 8.0 * (2f64.sqrt() - 1.0);
        let want = inter / (8.0 - inter);
        assert!((bev_iou(&a, &d) as f64 - want).abs() < 1e-5);
    }

    fn arb_box() -> impl Strategy<Value = Box3d> {
        (
            -20.0f32..20.0,
            -20.0f32..20.0,
            -2.0f32..2.0,
            0.5f32..8.0,
            0.5f32..4.0,
            0.5f32..4.0,
            -4.0f32..4.0,
        )
            .prop_map(|(x, y, z, l, w, h, yaw)| bx(x, y, z, l, w, h, yaw))
    }

    proptest! {
        #[test]
        fn prepared_equals_iou_3d_bit_for_bit(
            a in arb_box(),
            b in arb_box(),
            shift in (-3.0f32..3.0, -3.0f32..3.0, -1.0f32..1.0),
            near in any::<bool>(),
        ) {
            // Half the pairs overlap: b moved next to a.
            let b = if near {
                Box3d { center_m: a.center_m + Vec3::new(shift.0, shift.1, shift.2), ..b }
            } else {
                b
            };
            let (pa, pb) = (PreparedBox::new(&a), PreparedBox::new(&b));
            prop_assert_eq!(iou_3d_prepared(&pa, &pb).to_bits(), iou_3d(&a, &b).to_bits());
            prop_assert_eq!(iou_3d_prepared(&pb, &pa).to_bits(), iou_3d(&b, &a).to_bits());
        }

        #[test]
        fn iou_symmetric_bounded(a in arb_box(), b in arb_box()) {
            let ab = bev_iou(&a, &b);
            let ba = bev_iou(&b, &a);
            prop_assert!((0.0..=1.0).contains(&ab));
            prop_assert!((ab - ba).abs() < 1e-5);
            let ab3 = iou_3d(&a, &b);
            prop_assert!((0.0..=1.0).contains(&ab3));
            prop_assert!((ab3 - iou_3d(&b, &a)).abs() < 1e-5);
        }

        #[test]
        fn iou_identity(a in arb_box()) {
            prop_assert!((bev_iou(&a, &a) - 1.0).abs() < 1e-5);
            prop_assert!((iou_3d(&a, &a) - 1.0).abs() < 1e-5);
        }

        #[test]
        fn iou_rigid_invariant(a in arb_box(), b in arb_box(), tx in -50.0f64..50.0, ty in -50.0f64..50.0, yaw in -3.2f64..3.2) {
            let p = crate::Pose::new(tx, ty, 0.3, yaw);
            let (ta, tb) = (p.transform_box(&a), p.transform_box(&b));
            prop_assert!((bev_iou(&a, &b) - bev_iou(&ta, &tb)).abs() < 1e-4);
            prop_assert!((iou_3d(&a, &b) - iou_3d(&ta, &tb)).abs() < 1e-4);
        }

        /// parry2d is the oracle of the hand clipper: the same intersection area, to f32
        /// precision of the boxes' own size.
        #[test]
        fn intersection_area_agrees_with_parry(a in arb_box(), b in arb_box(), near in 0.0f32..1.0) {
            // Pull b towards a so most pairs overlap.
            let mut b = b;
            b.center_m = b.center_m * near + a.center_m * (1.0 - near);
            let hand = bev_intersection_area(&a, &b);
            let oracle = bev_intersection_area_parry(&a, &b);
            let scale = (a.size_m.x * a.size_m.y).max(b.size_m.x * b.size_m.y) as f64;
            prop_assert!(
                (hand - oracle).abs() <= 1e-4 * scale,
                "hand {} parry {} for {:?} {:?}", hand, oracle, a, b
            );
        }

        #[test]
        fn iou_disjoint_zero(a in arb_box(), dx in 20.0f32..100.0) {
            let mut b = a;
            b.center_m.x += dx;
            prop_assert_eq!(bev_iou(&a, &b), 0.0);
            prop_assert_eq!(iou_3d(&a, &b), 0.0);
        }
    }
}
