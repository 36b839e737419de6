//! EDFL label refinement on the vehicle's own points (`[learning] kd_refine`).
//!
//! A cloud trained on compact cars puts car-sized boxes on vans and trucks, and the fused map
//! inherits them: at BEV IoU > 0.5 the labels cover most vans, at > 0.7 half of them. The
//! vehicle that trains on a label holds the points the box sits on, so it can correct the box
//! before training:
//!
//! - the label keeps its heading (with `kd_refine_reorient`, it first turns to the heading of
//!   the cluster it sits on: an L-shape fit, since a cloud trained on cars lays some boxes
//!   across a van) and grows to hold the cluster of non-ground points it sits on
//!   (it never shrinks to them: an occluder cuts a face, and a cut face is no face);
//! - a part of the box beyond the points where the sensor sees the road is empty: trimmed;
//! - a length the points measure (a side is in view and they span it) joins the
//!   [`SizePrior`]; a length they do not (a vehicle seen from behind) comes from it, the box
//!   lengthened on its far side ([`complete_length`]).
//!
//! A cluster that is no single vehicle (larger than any, out of the search window, cut by the
//! field of view, or moving the box off its label) leaves the label as it was. The label
//! refiner (`label_refiner.rs`) runs refinement, discovery and the prior together, frame by frame.

use crate::cluster::{Grower, SIDE_IN_VIEW_M, extents, l_shape_heading, long_side, near_fov_edge};
use invs_geometry::{Box3d, Detection};

/// How labels are refined (`[learning] kd_refine_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineParams {
    /// Points closer than this belong to one object (m).
    pub link_m: f32,
    /// Points lower than the road plus this are road (m).
    pub ground_clearance_m: f32,
    /// How far beyond the box's ends, and beyond its sides, the cluster is searched (m).
    pub search_length_m: f32,
    pub search_width_m: f32,
    /// Largest refined box (length, width, height, m); a larger cluster is not one vehicle.
    pub max_size_m: [f32; 3],
    /// Seeds: at least this many of the cluster's points inside the label's box.
    pub min_seed_points: u32,
    /// The sensor's horizontal field of view (centre, half width; rad): a cluster reaching
    /// its edge is cut by it, not by the object's end.
    pub fov_center_rad: f32,
    pub fov_half_rad: f32,
    /// The refined box must keep at least this BEV IoU with the label: a larger move means
    /// the cluster is another object's.
    pub min_iou_with_label: f32,
    /// Turn the label to the heading its points show before growing it (`kd_refine_reorient`;
    /// the L-shape fit of the cluster it sits on).
    pub reorient: bool,
}

impl Default for RefineParams {
    fn default() -> Self {
        Self {
            link_m: 0.6,
            ground_clearance_m: 0.3,
            search_length_m: 4.0,
            search_width_m: 1.0,
            max_size_m: [12.0, 3.0, 4.2],
            min_seed_points: 5,
            fov_center_rad: 0.0,
            fov_half_rad: std::f32::consts::PI,
            min_iou_with_label: 0.4,
            reorient: false,
        }
    }
}

/// What happened to the labels of one [`refine_labels`] call.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RefineStats {
    /// Boxes whose extent or position changed.
    pub refined: u32,
    /// Of those, boxes turned to the heading their points show.
    pub reoriented: u32,
    /// Too few seed points on the box: left as it was.
    pub few_points: u32,
    /// The cluster is no single vehicle: the sum of the four reasons after it.
    pub not_one_object: u32,
    pub cut_by_fov: u32,
    pub leaves_window: u32,
    pub too_large: u32,
    pub moved_off: u32,
}

impl RefineStats {
    pub fn add(&mut self, o: RefineStats) {
        self.refined += o.refined;
        self.reoriented += o.reoriented;
        self.few_points += o.few_points;
        self.not_one_object += o.not_one_object;
        self.cut_by_fov += o.cut_by_fov;
        self.leaves_window += o.leaves_window;
        self.too_large += o.too_large;
        self.moved_off += o.moved_off;
    }
}

/// Refines `labels` (vehicle frame, LiDAR at the origin) on `points` (the same frame, x y z
/// intensity) of a sensor `sensor_height_m` above a flat road. `length_observed[i]` tells
/// whether label i's length is measured by its points (the sensor sees a side of the object
/// and the points span at least the label's length): such shapes feed a [`SizePrior`], the
/// others may take their length from it ([`complete_length`]).
pub fn refine_labels(
    labels: &mut [Detection],
    points: &[[f32; 4]],
    sensor_height_m: f32,
    p: &RefineParams,
    scratch: &mut RefineScratch,
    length_observed: &mut Vec<bool>,
) -> RefineStats {
    let mut s = RefineStats::default();
    length_observed.clear();
    for d in labels.iter_mut() {
        let turned = p
            .reorient
            .then(|| reorient(&d.bbox, points, -sensor_height_m, p, scratch))
            .flatten();
        let label = turned.map_or(d.bbox, |yaw_rad| Box3d { yaw_rad, ..d.bbox });
        match refine_box(&label, points, -sensor_height_m, p, scratch) {
            Refined::Box(b, observed) => {
                if b != d.bbox {
                    s.refined += 1;
                    s.reoriented += turned.is_some() as u32;
                }
                d.bbox = b;
                length_observed.push(observed);
            }
            Refined::FewPoints => {
                s.few_points += 1;
                length_observed.push(false);
            }
            Refined::NotOneObject(why) => {
                s.not_one_object += 1;
                match why {
                    Why::Fov => s.cut_by_fov += 1,
                    Why::Window => s.leaves_window += 1,
                    Why::TooLarge => s.too_large += 1,
                    Why::Moved => s.moved_off += 1,
                }
                length_observed.push(false);
            }
        }
    }
    s
}

enum Refined {
    /// The refined box, and whether its length is measured.
    Box(Box3d, bool),
    FewPoints,
    NotOneObject(Why),
}

/// Why a cluster is no single vehicle.
enum Why {
    /// It reaches the field of view's edge.
    Fov,
    /// It runs out of the search window.
    Window,
    /// It is larger than `max_size_m`.
    TooLarge,
    /// The box it gives keeps less than `min_iou_with_label` of the label.
    Moved,
}

/// Lengths of the objects whose length the fleet's own points measured, by width and height:
/// the size prior of the fleet's domain, learnt without labels. A vehicle seen from behind
/// shows its width and height but not its length; a cloud trained on compact cars then
/// labels a van with a car's length.
#[derive(Debug, Clone, Default)]
pub struct SizePrior {
    /// (width, height, length) of each measured object, m.
    shapes: Vec<[f32; 3]>,
}

impl SizePrior {
    /// Neighbours within this of the query's width and height (m) vote…
    pub const TOLERANCE_M: f32 = 0.25;
    /// …when there are at least this many of them.
    pub const MIN_VOTES: usize = 20;
    /// The quantile of their lengths taken.
    pub const QUANTILE: f32 = 0.75;

    pub fn observe(&mut self, b: &Box3d) {
        self.shapes.push([b.size_m.y, b.size_m.z, b.size_m.x]);
    }

    pub fn len(&self) -> usize {
        self.shapes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.shapes.is_empty()
    }

    /// The upper-quartile length of the measured objects as wide and as high as `b`, if enough.
    pub fn length_for(&self, b: &Box3d) -> Option<f32> {
        let t = Self::TOLERANCE_M;
        let mut ls: Vec<f32> = self
            .shapes
            .iter()
            .filter(|s| (s[0] - b.size_m.y).abs() <= t && (s[1] - b.size_m.z).abs() <= t)
            .map(|s| s[2])
            .collect();
        if ls.len() < Self::MIN_VOTES {
            return None;
        }
        // A measured length is a lower bound (an occluder cuts a side short, nothing makes it
        // longer): an upper quantile, not the median.
        let at = ((ls.len() - 1) as f32 * Self::QUANTILE).round() as usize;
        Some(*ls.select_nth_unstable_by(at, f32::total_cmp).1)
    }
}

/// `b` (vehicle frame, LiDAR at the origin) lengthened to `length_m` on its far side, the
/// side the sensor cannot see; a box at least that long is returned as it is.
pub fn complete_length(b: &Box3d, length_m: f32) -> Box3d {
    // NaN compares false: no length, no change.
    if length_m.partial_cmp(&b.size_m.x) != Some(std::cmp::Ordering::Greater) {
        return *b;
    }
    let (sin, cos) = b.yaw_rad.sin_cos();
    // The far end lies along +axis when the centre is ahead of the sensor along it.
    let ahead = cos * b.center_m.x + sin * b.center_m.y;
    let shift = 0.5 * (length_m - b.size_m.x) * if ahead >= 0.0 { 1.0 } else { -1.0 };
    let mut out = *b;
    out.center_m.x += cos * shift;
    out.center_m.y += sin * shift;
    out.size_m.x = length_m;
    out
}

/// Reused buffers of [`refine_labels`]: candidate points in the box's frame, the grid and the
/// BFS queue (kept from frame to frame, they stop allocating once grown).
#[derive(Debug, Default)]
pub struct RefineScratch {
    local: Vec<[f32; 3]>,
    azimuth: Vec<f32>,
    /// Road points inside the label's footprint (its frame, u v).
    road: Vec<[f32; 2]>,
    grower: Grower,
    queue: Vec<u32>,
    /// The cluster's footprint for the reorientation, and the part of it the fit looks at.
    xy: Vec<[f32; 2]>,
    fit: Vec<[f32; 2]>,
}

impl RefineScratch {
    /// Grows, over the candidates in `local` (the label's frame), the cluster the label sits
    /// on into `queue`: seeded by the candidates inside its footprint (half extents `half_l`,
    /// `half_w`) grown by half a link, since a label a little off still sits on its object.
    /// False when there are fewer than `min_seed_points` seeds.
    fn grow_from_footprint(&mut self, half_l: f32, half_w: f32, p: &RefineParams) -> bool {
        self.grower.index(&self.local, p.link_m);
        self.queue.clear();
        let grow = 0.5 * p.link_m;
        for (i, q) in self.local.iter().enumerate() {
            if q[0].abs() <= half_l + grow && q[1].abs() <= half_w + grow {
                self.grower.taken[i] = true;
                self.queue.push(i as u32);
            }
        }
        if (self.queue.len() as u32) < p.min_seed_points {
            return false;
        }
        self.grower.grow(&self.local, &mut self.queue);
        true
    }
}

fn refine_box(
    b: &Box3d,
    points: &[[f32; 4]],
    ground_z_m: f32,
    p: &RefineParams,
    s: &mut RefineScratch,
) -> Refined {
    let (sin, cos) = b.yaw_rad.sin_cos();
    let (half_l, half_w) = (0.5 * b.size_m.x, 0.5 * b.size_m.y);
    let (win_u, win_v) = (half_l + p.search_length_m, half_w + p.search_width_m);
    let z_lo = ground_z_m + p.ground_clearance_m;
    let z_hi = ground_z_m + p.max_size_m[2] + p.link_m;
    let to_local = |x: f32, y: f32| {
        let (dx, dy) = (x - b.center_m.x, y - b.center_m.y);
        (cos * dx + sin * dy, -sin * dx + cos * dy)
    };
    let radius_sq = win_u * win_u + win_v * win_v;
    s.local.clear();
    s.azimuth.clear();
    s.road.clear();
    let road_lo = ground_z_m - p.ground_clearance_m;
    for q in points {
        let (dx, dy) = (q[0] - b.center_m.x, q[1] - b.center_m.y);
        if dx * dx + dy * dy > radius_sq || q[2] <= road_lo || q[2] > z_hi {
            continue;
        }
        let (u, v) = to_local(q[0], q[1]);
        if u.abs() > win_u || v.abs() > win_v {
            continue;
        }
        if q[2] <= z_lo {
            // The road where a label is: the sensor sees through that part of the box.
            if u.abs() <= half_l && v.abs() <= half_w {
                s.road.push([u, v]);
            }
        } else {
            s.local.push([u, v, q[2]]);
            s.azimuth.push(q[1].atan2(q[0]));
        }
    }
    if !s.grow_from_footprint(half_l, half_w, p) {
        return Refined::FewPoints;
    }
    let (mut u0, mut u1, mut v0, mut v1, mut z1) =
        (f32::MAX, f32::MIN, f32::MAX, f32::MIN, f32::MIN);
    for &i in &s.queue {
        if near_fov_edge(s.azimuth[i as usize], p.fov_center_rad, p.fov_half_rad) {
            return Refined::NotOneObject(Why::Fov);
        }
        let q = s.local[i as usize];
        u0 = u0.min(q[0]);
        u1 = u1.max(q[0]);
        v0 = v0.min(q[1]);
        v1 = v1.max(q[1]);
        z1 = z1.max(q[2]);
    }
    // A cluster touching the window's edge may go on beyond it.
    let edge = p.link_m;
    if u0 < -win_u + edge || u1 > win_u - edge || v0 < -win_v + edge || v1 > win_v - edge {
        return Refined::NotOneObject(Why::Window);
    }
    if u1 - u0 > p.max_size_m[0] || v1 - v0 > p.max_size_m[1] || z1 - ground_z_m > p.max_size_m[2] {
        return Refined::NotOneObject(Why::TooLarge);
    }
    let (mut ua, mut ub) = fit_axis(u0, u1, b.size_m.x);
    let (mut va, mut vb) = fit_axis(v0, v1, b.size_m.y);
    // A part of the label beyond the points where the sensor sees the road is empty: trim.
    let seen_road = |ua: f32, ub: f32, va: f32, vb: f32| {
        s.road
            .iter()
            .filter(|r| r[0] >= ua && r[0] <= ub && r[1] >= va && r[1] <= vb)
            .count()
            >= ROAD_POINTS_SEEN
    };
    let tol = TRIM_TOLERANCE_M;
    if u0 - ua > tol && seen_road(ua, u0 - tol, v0, v1) {
        ua = u0;
    }
    if ub - u1 > tol && seen_road(u1 + tol, ub, v0, v1) {
        ub = u1;
    }
    if v0 - va > tol && seen_road(ua, ub, va, v0 - tol) {
        va = v0;
    }
    if vb - v1 > tol && seen_road(ua, ub, v1 + tol, vb) {
        vb = v1;
    }
    let (cu, l) = (0.5 * (ua + ub), ub - ua);
    let (cv, w) = (0.5 * (va + vb), vb - va);
    let h = b.size_m.z.max(z1 - ground_z_m);
    let center = glam::Vec3::new(
        b.center_m.x + cos * cu - sin * cv,
        b.center_m.y + sin * cu + cos * cv,
        ground_z_m + 0.5 * h,
    );
    let refined = Box3d::new(center, glam::Vec3::new(l, w, h), b.yaw_rad);
    if invs_geometry::bev_iou(&refined, b) < p.min_iou_with_label {
        return Refined::NotOneObject(Why::Moved);
    }
    // The sensor sees a side (it is off the box's sides) and the points span the length.
    let sv = -sin * (-b.center_m.x) + cos * (-b.center_m.y) - cv;
    let observed = sv.abs() > 0.5 * w + SIDE_IN_VIEW_M && u1 - u0 >= b.size_m.x;
    Refined::Box(refined, observed)
}

/// The heading the points under label `b` show, where it differs from the label's: the
/// cluster the label sits on (grown as in [`refine_box`], in a square window around it),
/// its rectangle from the L-shape fit ([`l_shape_heading`]), and its long side the length:
///
/// - two faces in view, one clearly longer: that one is the length (a cloud trained on cars
///   may lay a car's box across a van);
/// - two faces of about one size, or a single face of neither a rear's nor a side's width:
///   the rectangle's axis nearest the label's (a small correction);
/// - a single face as wide as a vehicle's rear: the length runs away from it; one as long as a
///   side: along it.
///
/// `None` keeps the label's heading: too few points, a cluster that is no single vehicle, or
/// a turn below [`REORIENT_MIN_TURN_RAD`].
fn reorient(
    b: &Box3d,
    points: &[[f32; 4]],
    ground_z_m: f32,
    p: &RefineParams,
    s: &mut RefineScratch,
) -> Option<f32> {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (sin, cos) = b.yaw_rad.sin_cos();
    let (half_l, half_w) = (0.5 * b.size_m.x, 0.5 * b.size_m.y);
    let win = half_l.max(half_w) + p.search_length_m;
    let z_lo = ground_z_m + p.ground_clearance_m;
    let z_hi = ground_z_m + p.max_size_m[2] + p.link_m;
    s.local.clear();
    s.azimuth.clear();
    for q in points {
        if q[2] <= z_lo || q[2] > z_hi {
            continue;
        }
        let (dx, dy) = (q[0] - b.center_m.x, q[1] - b.center_m.y);
        let (u, v) = (cos * dx + sin * dy, -sin * dx + cos * dy);
        if u.abs() > win || v.abs() > win {
            continue;
        }
        s.local.push([u, v, q[2]]);
        s.azimuth.push(q[1].atan2(q[0]));
    }
    if !s.grow_from_footprint(half_l, half_w, p) || s.queue.len() < REORIENT_MIN_POINTS {
        return None;
    }
    s.xy.clear();
    let edge = win - p.link_m;
    for &i in &s.queue {
        let q = s.local[i as usize];
        if q[0].abs() > edge
            || q[1].abs() > edge
            || near_fov_edge(s.azimuth[i as usize], p.fov_center_rad, p.fov_half_rad)
        {
            return None;
        }
        s.xy.push([q[0], q[1]]);
    }
    // The fit's cost grows with the points; a few hundred show the rectangle as well.
    let stride = s.xy.len().div_ceil(REORIENT_FIT_POINTS);
    s.fit.clear();
    s.fit.extend(s.xy.iter().step_by(stride));
    let theta = l_shape_heading(&s.fit);
    let (st, ct) = theta.sin_cos();
    let (long, short, long_dir) = long_side(theta, extents(&s.xy, st, ct));
    if long > p.max_size_m[0] || short > p.max_size_m[1] {
        return None;
    }
    // The turn from the label's axis, wrapped into (−π/2, π/2]: a box is the same box turned
    // by π.
    let wrap = |a: f32| {
        let d = (a + FRAC_PI_2).rem_euclid(PI) - FRAC_PI_2;
        if d <= -FRAC_PI_2 { d + PI } else { d }
    };
    let nearest = || {
        let (d0, d1) = (wrap(theta), wrap(theta + FRAC_PI_2));
        if d0.abs() <= d1.abs() { d0 } else { d1 }
    };
    let turn = if short >= REORIENT_FACE_M {
        if long >= REORIENT_LONGER * short {
            wrap(long_dir)
        } else {
            nearest()
        }
    } else if long >= REORIENT_SIDE_M {
        wrap(long_dir)
    } else if (REORIENT_FACE_M..=REORIENT_REAR_MAX_M).contains(&long) {
        wrap(long_dir + FRAC_PI_2)
    } else {
        nearest()
    };
    (turn.abs() >= REORIENT_MIN_TURN_RAD).then_some(b.yaw_rad + turn)
}

/// [`reorient`]: fewest cluster points to fit…
const REORIENT_MIN_POINTS: usize = 30;
/// …the most the fit looks at…
const REORIENT_FIT_POINTS: usize = 400;
/// …a face at least this long is seen (m)…
const REORIENT_FACE_M: f32 = 1.2;
/// …the length is the side at least this much longer than the other…
const REORIENT_LONGER: f32 = 1.3;
/// …a single face this long is a side (m), up to this long a rear or front (m)…
const REORIENT_SIDE_M: f32 = 3.0;
const REORIENT_REAR_MAX_M: f32 = 2.6;
/// …and a smaller turn is the fit's step, not the label's error.
const REORIENT_MIN_TURN_RAD: f32 = 0.05;

/// One box axis: the label's interval `[-size/2, size/2]` (its own frame) grown to hold the
/// cluster's observed interval `[lo, hi]`. The box never shrinks here and never moves off its
/// points: a face cut by an occluder is no face. (It is trimmed where the road shows through.)
fn fit_axis(lo: f32, hi: f32, size: f32) -> (f32, f32) {
    (lo.min(-0.5 * size), hi.max(0.5 * size))
}

/// Road points that show a strip of a label to be empty…
const ROAD_POINTS_SEEN: usize = 3;
/// …when the strip reaches this far beyond the object's points (m).
const TRIM_TOLERANCE_M: f32 = 0.2;

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_cloud::{SENSOR_HEIGHT_M, cloud_of, standing};

    fn params() -> RefineParams {
        RefineParams {
            fov_center_rad: 0.0,
            fov_half_rad: 45f32.to_radians(),
            ..RefineParams::default()
        }
    }

    fn refine_one(label: Box3d, cloud: &[[f32; 4]]) -> (Box3d, bool, RefineStats) {
        refine_with(&params(), label, cloud)
    }

    fn refine_with(
        p: &RefineParams,
        label: Box3d,
        cloud: &[[f32; 4]],
    ) -> (Box3d, bool, RefineStats) {
        let mut labels = [Detection::new(label, 0.8)];
        let mut observed = Vec::new();
        let s = refine_labels(
            &mut labels,
            cloud,
            SENSOR_HEIGHT_M,
            p,
            &mut RefineScratch::default(),
            &mut observed,
        );
        (labels[0].bbox, observed[0], s)
    }

    fn reorienting() -> RefineParams {
        RefineParams {
            reorient: true,
            ..params()
        }
    }

    /// Heading difference modulo π (a box turned by π is the same box), in degrees.
    fn heading_error_deg(a: &Box3d, b: &Box3d) -> f32 {
        let d = (a.yaw_rad - b.yaw_rad).rem_euclid(std::f32::consts::PI);
        d.min(std::f32::consts::PI - d).to_degrees()
    }

    #[test]
    fn a_car_box_laid_across_a_van_is_turned_to_the_van_and_grows_to_it() {
        // Ahead and to the left, the rear and the right side in view; the label lies across.
        let van = standing(20.0, 6.0, 5.2, 2.0, 2.1, 0.0);
        let across = standing(19.0, 6.1, 4.2, 1.8, 1.6, std::f32::consts::FRAC_PI_2);
        let (kept, _, s) = refine_one(across, &cloud_of(&van));
        assert_eq!(s.reoriented, 0);
        assert!(
            invs_geometry::bev_iou(&kept, &van) < 0.5,
            "without: {kept:?}"
        );
        let (b, observed, s) = refine_with(&reorienting(), across, &cloud_of(&van));
        assert_eq!((s.refined, s.reoriented), (1, 1), "{s:?}");
        assert!(heading_error_deg(&b, &van) < 2.0, "{b:?}");
        assert!(observed, "the side is in view once the box lies along it");
        assert!(invs_geometry::bev_iou(&b, &van) > 0.85, "{b:?}");
    }

    #[test]
    fn a_box_a_little_off_takes_the_heading_of_its_points() {
        let car = standing(25.0, -5.0, 4.6, 1.85, 1.45, 0.3);
        let off = Box3d {
            yaw_rad: 0.3 + 12f32.to_radians(),
            ..car
        };
        let (b, _, s) = refine_with(&reorienting(), off, &cloud_of(&car));
        assert_eq!(s.reoriented, 1, "{s:?}");
        assert!(heading_error_deg(&b, &car) < 2.0, "{b:?}");
        assert!(invs_geometry::bev_iou(&b, &car) > 0.85, "{b:?}");
    }

    #[test]
    fn a_true_box_is_not_turned() {
        for (x, y, yaw) in [(15.0, -4.0, 0.3), (30.0, 8.0, 1.2), (40.0, 0.0, 0.0)] {
            let car = standing(x, y, 4.6, 1.85, 1.45, yaw);
            let (b, _, s) = refine_with(&reorienting(), car, &cloud_of(&car));
            assert_eq!(s.reoriented, 0, "{car:?} -> {b:?}");
            assert!(invs_geometry::bev_iou(&b, &car) > 0.95, "{car:?} -> {b:?}");
        }
    }

    #[test]
    fn a_van_seen_from_behind_under_a_box_across_it_is_turned_away_from_its_rear() {
        // Only the rear face (2 m wide) in view: the length runs away from it.
        let van = standing(20.0, 0.0, 5.2, 2.0, 2.8, 0.0);
        let across = standing(18.2, 0.0, 4.2, 2.0, 2.8, std::f32::consts::FRAC_PI_2);
        let (b, _, s) = refine_with(&reorienting(), across, &cloud_of(&van));
        assert_eq!(s.reoriented, 1, "{s:?}");
        assert!(heading_error_deg(&b, &van) < 2.0, "{b:?}");
    }

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn a_car_sized_label_grows_to_the_van_it_sits_on() {
        // Ahead and to the left: the sensor sees the van's rear and its right side.
        let van = standing(20.0, 6.0, 5.2, 2.0, 2.1, 0.0);
        let label = standing(19.0, 6.1, 4.2, 1.8, 1.6, 0.0);
        let (b, observed, s) = refine_one(label, &cloud_of(&van));
        assert_eq!(s.refined, 1, "{s:?}");
        assert!(observed, "the side is in view: the length is measured");
        assert!(close(b.size_m.x, 5.2, 0.15), "{b:?}");
        assert!(close(b.size_m.z, 2.1, 0.15), "{b:?}");
        assert!(close(b.center_m.x, 20.0, 0.1), "{b:?}");
        assert!(invs_geometry::bev_iou(&b, &van) > 0.85, "{b:?}");
    }

    #[test]
    fn a_true_box_stays_where_it_is() {
        for (x, y, yaw) in [(15.0, -4.0, 0.3), (30.0, 8.0, 1.2), (40.0, 0.0, 0.0)] {
            let car = standing(x, y, 4.6, 1.85, 1.45, yaw);
            let (b, _, _) = refine_one(car, &cloud_of(&car));
            assert!(invs_geometry::bev_iou(&b, &car) > 0.95, "{car:?} -> {b:?}");
        }
    }

    #[test]
    fn a_van_seen_from_behind_takes_its_length_from_the_size_prior() {
        // Straight ahead and taller than the sensor: only the rear face is seen, neither a
        // side nor the roof shows the length.
        let van = standing(20.0, 0.0, 5.2, 2.0, 2.8, 0.0);
        let label = standing(19.7, 0.0, 4.2, 2.0, 2.8, 0.0);
        let (b, observed, _) = refine_one(label, &cloud_of(&van));
        assert!(!observed);
        // Flush with the rear face the label missed by 0.2 m; no point shows the rest.
        assert!(close(b.center_m.x - 0.5 * b.size_m.x, 17.4, 0.02), "{b:?}");
        assert!(close(b.size_m.x, 4.4, 0.02), "{b:?}");
        let mut prior = SizePrior::default();
        assert_eq!(prior.length_for(&b), None);
        // Vans the fleet saw from the side, and sedans of another height.
        for i in 0..SizePrior::MIN_VOTES {
            prior.observe(&standing(0.0, 0.0, 5.1 + 0.01 * i as f32, 2.0, 2.8, 0.0));
            prior.observe(&standing(0.0, 0.0, 4.6, 1.85, 1.45, 0.0));
        }
        let l = prior.length_for(&b).expect("enough vans");
        // The upper quartile of 5.10 … 5.29 (a measured length is a lower bound).
        assert!(close(l, 5.24, 0.005), "{l}");
        let done = complete_length(&b, l);
        // Lengthened on the far side: the rear face stays where the points are.
        assert!(
            close(done.center_m.x - 0.5 * done.size_m.x, 17.4, 0.05),
            "{done:?}"
        );
        assert!(invs_geometry::bev_iou(&done, &van) > 0.9, "{done:?}");
    }

    #[test]
    fn lengthening_goes_away_from_the_sensor_either_way() {
        let ahead = standing(10.0, 0.0, 4.0, 1.8, 1.5, 0.0);
        assert!(close(complete_length(&ahead, 5.0).center_m.x, 10.5, 1e-5));
        // Heading back towards the sensor: the far side is still further away.
        let facing = standing(10.0, 0.0, 4.0, 1.8, 1.5, std::f32::consts::PI);
        assert!(close(complete_length(&facing, 5.0).center_m.x, 10.5, 1e-4));
        assert_eq!(complete_length(&ahead, 3.0), ahead, "never shortened");
        assert_eq!(complete_length(&ahead, f32::NAN), ahead);
    }

    #[test]
    fn an_object_cut_by_the_field_of_view_is_left_as_it_was() {
        // At ~44° azimuth: its far part lies outside the 90° field of view.
        let car = standing(10.0, 9.8, 4.6, 1.85, 1.45, 0.0);
        let label = standing(10.0, 9.8, 3.8, 1.6, 1.4, 0.0);
        let cloud: Vec<_> = cloud_of(&car)
            .into_iter()
            .filter(|p| p[1].atan2(p[0]).abs() <= 45f32.to_radians())
            .collect();
        let (b, observed, s) = refine_one(label, &cloud);
        assert_eq!((b, observed, s.not_one_object), (label, false, 1));
    }

    #[test]
    fn a_wall_is_no_vehicle_and_an_empty_box_no_seed() {
        let wall = standing(20.0, 6.0, 30.0, 0.3, 3.0, 0.0);
        let label = standing(20.0, 5.5, 4.2, 1.8, 1.6, 0.0);
        let (b, _, s) = refine_one(label, &cloud_of(&wall));
        assert_eq!((b, s.not_one_object), (label, 1));
        let (b, _, s) = refine_one(label, &[]);
        assert_eq!((b, s.few_points), (label, 1));
    }
}
