//! Seating boxes on the road around them (`invs-runtime detect --local-ground`).
//!
//! The ground-aligned frame ([`crate::frame`]) puts the road on one plane, the one the
//! sensor's height implies, and a network trained in the simulator puts every box's bottom on
//! it. A real street is not that plane: on KITTI's frame 000008 the road rises about 0.2 m
//! over 40 m, and the boxes on far cars sit that much below their labels, which is enough to
//! fail 3D IoU 0.7. A vehicle stands on the road it is on, so each box is moved in z until its
//! bottom is on the road measured around it. Footprint, heading, size and score are kept: no
//! BEV figure can change.
//!
//! The road around a box is the median of the lowest third of the points in a ring around its
//! footprint: the ring holds the road, but also the lower parts of neighbours, kerbs and
//! walls, and the lowest third of it is road.

use invs_geometry::Detection;

/// How boxes are seated ([`seat_on_local_ground`]); the defaults were fixed before any run
/// (results/kitti_local_ground/RULE.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalGround {
    /// The ring's outer edge, beyond the footprint (m).
    pub ring_m: f32,
    /// The ring's inner edge, beyond the footprint (m): the object's own sides stay out.
    pub clearance_m: f32,
    /// Only points at most this far above the box's bottom (m): the road may be higher than
    /// the bottom, roofs and walls are much higher.
    pub max_above_bottom_m: f32,
    /// Fewer ring points than this leave the box as it was.
    pub min_points: usize,
    /// A larger shift (m) is no road under the box (a wall, a slope's far side): left as it was.
    pub max_shift_m: f32,
}

impl Default for LocalGround {
    fn default() -> Self {
        Self {
            ring_m: 2.0,
            clearance_m: 0.3,
            max_above_bottom_m: 0.5,
            min_points: 12,
            max_shift_m: 0.5,
        }
    }
}

/// What one [`seat_on_local_ground`] call did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeatStats {
    /// Boxes moved in z.
    pub seated: u32,
    /// Boxes left as they were: too few ring points.
    pub few_points: u32,
    /// Boxes left as they were: the road around them is more than `max_shift_m` off.
    pub too_far: u32,
}

impl SeatStats {
    pub fn add(&mut self, o: SeatStats) {
        self.seated += o.seated;
        self.few_points += o.few_points;
        self.too_far += o.too_far;
    }
}

/// The road's height around `d`'s footprint, from `points` (x y z intensity, the boxes' frame);
/// `None` with fewer than `p.min_points` ring points. `heights` is scratch.
pub fn road_height_m(
    d: &Detection,
    points: &[[f32; 4]],
    p: &LocalGround,
    heights: &mut Vec<f32>,
) -> Option<f32> {
    let b = &d.bbox;
    let (sin, cos) = b.yaw_rad.sin_cos();
    let (half_l, half_w) = (0.5 * b.size_m.x, 0.5 * b.size_m.y);
    let (out_u, out_v) = (half_l + p.ring_m, half_w + p.ring_m);
    let (in_u, in_v) = (half_l + p.clearance_m, half_w + p.clearance_m);
    let z_max = b.z_range_m().0 + p.max_above_bottom_m;
    let radius_sq = out_u * out_u + out_v * out_v;
    heights.clear();
    for q in points {
        let (dx, dy) = (q[0] - b.center_m.x, q[1] - b.center_m.y);
        if q[2] > z_max || dx * dx + dy * dy > radius_sq {
            continue;
        }
        let (u, v) = ((cos * dx + sin * dy).abs(), (-sin * dx + cos * dy).abs());
        if u <= out_u && v <= out_v && (u > in_u || v > in_v) {
            heights.push(q[2]);
        }
    }
    if heights.len() < p.min_points.max(1) {
        return None;
    }
    // Partitioned at its (third - 1)-th smallest, the front `third` heights are the lowest third.
    let third = (heights.len() / 3).max(1);
    heights.select_nth_unstable_by(third - 1, f32::total_cmp);
    let (_, m, _) = heights[..third].select_nth_unstable_by((third - 1) / 2, f32::total_cmp);
    Some(*m)
}

/// Moves each box of `dets` in z so its bottom is on the road around it ([`road_height_m`]);
/// a box with too few ring points, or a road more than `p.max_shift_m` off, stays as it was.
pub fn seat_on_local_ground(
    dets: &mut [Detection],
    points: &[[f32; 4]],
    p: &LocalGround,
    heights: &mut Vec<f32>,
) -> SeatStats {
    let mut s = SeatStats::default();
    for d in dets.iter_mut() {
        let Some(road_m) = road_height_m(d, points, p, heights) else {
            s.few_points += 1;
            continue;
        };
        let shift_m = road_m - d.bbox.z_range_m().0;
        if shift_m.abs() > p.max_shift_m {
            s.too_far += 1;
            continue;
        }
        d.bbox.center_m.z += shift_m;
        s.seated += 1;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_geometry::Box3d;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A road rising `slope` m per m ahead from `z0` at the sensor, sampled on a 0.2 m grid
    /// (with 2 cm noise) from x 0..60, y −15..15, and a car-sized block of points standing on
    /// it at `car_x`, with a wall 6 m to the car's left.
    fn scene(z0: f32, slope: f32, car_x: f32) -> Vec<[f32; 4]> {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let road = |x: f32| z0 + slope * x;
        let mut pts = Vec::new();
        for i in 0..300 {
            for j in 0..150 {
                let (x, y) = (i as f32 * 0.2, -15.0 + j as f32 * 0.2);
                pts.push([x, y, road(x) + rng.random_range(-0.02..0.02), 0.3]);
            }
        }
        for i in 0..40 {
            for k in 0..15 {
                let (x, z) = (car_x - 2.0 + i as f32 * 0.1, 0.1 * k as f32);
                pts.push([x, -0.8, road(x) + 0.1 + z, 0.5]); // a side of the car
                pts.push([x, 6.0, road(x) + 2.0 * z, 0.5]); // the wall beyond the ring
            }
        }
        pts
    }

    fn car(x: f32, bottom_z: f32) -> Detection {
        Detection {
            bbox: Box3d::new(
                glam::Vec3::new(x, 0.0, bottom_z + 0.75),
                glam::Vec3::new(4.0, 1.6, 1.5),
                0.0,
            ),
            score: 0.8,
        }
    }

    fn bottom(d: &Detection) -> f32 {
        d.bbox.z_range_m().0
    }

    /// The bottom of a car at `x` decoded with its bottom at `bottom_z`, once seated on `pts`.
    fn seated_bottom(pts: &[[f32; 4]], x: f32, bottom_z: f32) -> f32 {
        let mut dets = vec![car(x, bottom_z)];
        seat_on_local_ground(&mut dets, pts, &LocalGround::default(), &mut Vec::new());
        bottom(&dets[0])
    }

    #[test]
    fn a_box_on_the_sensor_plane_rises_to_the_road_that_rises_ahead() {
        // 0.5 % up: at 30 m the road is 0.15 m above the plane at the sensor's foot.
        let pts = scene(-1.73, 0.005, 30.0);
        let mut dets = vec![car(30.0, -1.73)];
        let before = dets[0];
        let s = seat_on_local_ground(&mut dets, &pts, &LocalGround::default(), &mut Vec::new());
        assert_eq!(s.seated, 1);
        let road = -1.73 + 0.005 * 30.0;
        // The ring spans 8 m of the slope (4 cm), and its lowest third lies on the near side.
        assert!(
            (bottom(&dets[0]) - road).abs() < 0.04,
            "bottom {}",
            bottom(&dets[0])
        );
        // Only z moves.
        assert_eq!(dets[0].bbox.center_m.x, before.bbox.center_m.x);
        assert_eq!(dets[0].bbox.center_m.y, before.bbox.center_m.y);
        assert_eq!(dets[0].bbox.size_m, before.bbox.size_m);
        assert_eq!(dets[0].bbox.yaw_rad, before.bbox.yaw_rad);
        assert_eq!(dets[0].score, before.score);
    }

    #[test]
    fn on_a_flat_road_a_seated_box_barely_moves() {
        let pts = scene(-1.73, 0.0, 20.0);
        assert!((seated_bottom(&pts, 20.0, -1.73) + 1.73).abs() < 0.02);
    }

    #[test]
    fn a_box_sunk_into_the_road_comes_up_to_it() {
        let pts = scene(-1.73, 0.0, 20.0);
        assert!((seated_bottom(&pts, 20.0, -1.95) + 1.73).abs() < 0.02);
    }

    #[test]
    fn without_road_around_it_or_with_the_road_far_off_a_box_stays() {
        let p = LocalGround::default();
        // No points near the box.
        let pts = scene(-1.73, 0.0, 20.0);
        let mut dets = vec![car(80.0, -1.73)];
        let s = seat_on_local_ground(&mut dets, &pts, &p, &mut Vec::new());
        assert_eq!((s.seated, s.few_points), (0, 1));
        assert_eq!(dets[0], car(80.0, -1.73));
        // A box 1 m above the road: the road is too far off. One 0.6 m below it: the road
        // lies above the ring's window. Either way it stays.
        let mut dets = vec![car(20.0, -0.73)];
        let s = seat_on_local_ground(&mut dets, &pts, &p, &mut Vec::new());
        assert_eq!(s.too_far, 1);
        assert_eq!(dets[0], car(20.0, -0.73));
        let mut dets = vec![car(20.0, -2.33)];
        let s = seat_on_local_ground(&mut dets, &pts, &p, &mut Vec::new());
        assert_eq!(s.few_points, 1);
        assert_eq!(dets[0], car(20.0, -2.33));
    }

    #[test]
    fn the_road_height_is_the_median_of_the_lowest_third() {
        // 30 ring points at heights 0..29 (cm): the lowest third is 0..9, its median 4 or 5.
        let d = car(0.0, 0.0);
        let pts: Vec<[f32; 4]> = (0..30)
            .map(|i| [3.5, -1.0 + 0.05 * i as f32, 0.01 * i as f32, 0.0])
            .collect();
        let h = road_height_m(&d, &pts, &LocalGround::default(), &mut Vec::new()).unwrap();
        let mut sorted: Vec<f32> = pts.iter().map(|p| p[2]).collect();
        sorted.sort_by(f32::total_cmp);
        let lowest = &sorted[..10];
        assert!(h == lowest[4] || h == lowest[5], "got {h}");
    }
}
