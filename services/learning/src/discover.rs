//! EDFL label discovery on the vehicle's own points (`[learning] kd_discover`).
//!
//! A cloud trained on compact cars does not fire on a truck at all (the fused map covers no
//! truck at BEV IoU > 0.5 on the validation scenarios), so no refinement of its boxes can
//! give the fleet a truck label. The vehicle's own cloud shows the truck all the same: a
//! cluster of non-ground points, taller than any car, that no label explains. Such a cluster
//! becomes a label: its heading from an L-shape fit (the rectangle whose edges the points hug,
//! Zhang et al. 2017), its extents from the points, a length no point measured from the
//! fleet's size prior afterwards.
//!
//! Only what the detector cannot see is added (the height floor), and only what is one object
//! (sizes of a vehicle, not cut by the field of view, the region or the search height). The
//! simulated street has no furniture; a real one would also need a drivable-area mask.

use crate::cluster::{Grower, SIDE_IN_VIEW_M, near_fov_edge};
use crate::kd::DetectionRegion;
use glam::Vec3;
use invs_geometry::{Box3d, Detection};

/// How clusters become labels (`[learning] kd_discover_*`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscoverParams {
    /// Points closer than this are one object (m).
    pub link_m: f32,
    /// Points lower than the road plus this are road (m).
    pub ground_clearance_m: f32,
    /// A cluster is a candidate from this height up (m): taller than the detector's objects.
    pub min_height_m: f32,
    /// Largest vehicle (length, width, height; m).
    pub max_size_m: [f32; 3],
    /// A face at least this wide (m) is measured; narrower, the cluster is a single face.
    pub min_width_m: f32,
    /// Fewest points of a candidate.
    pub min_points: u32,
    /// Points inside a label grown by this (m) are the label's, not a new object's.
    pub label_margin_m: f32,
    /// The sensor's horizontal field of view (centre, half width; rad).
    pub fov_center_rad: f32,
    pub fov_half_rad: f32,
    /// The fused score a discovered label carries.
    pub score: f32,
}

impl Default for DiscoverParams {
    fn default() -> Self {
        Self {
            link_m: 0.6,
            ground_clearance_m: 0.3,
            min_height_m: 2.5,
            max_size_m: [12.0, 3.0, 4.2],
            min_width_m: 1.2,
            min_points: 30,
            label_margin_m: 0.3,
            fov_center_rad: 0.0,
            fov_half_rad: std::f32::consts::PI,
            score: 0.5,
        }
    }
}

/// Reused buffers of [`discover_labels`].
#[derive(Debug, Default)]
pub struct DiscoverScratch {
    points: Vec<[f32; 3]>,
    grower: Grower,
    queue: Vec<u32>,
    xy: Vec<[f32; 2]>,
}

/// Appends to `labels` a label for every cluster of `points` (vehicle frame, LiDAR at the
/// origin, `sensor_height_m` above a flat road) in `region` that none of the boxes already in
/// `labels` explains and that is a vehicle taller than `min_height_m`; `length_observed` gets
/// one flag per added label (true: the length is measured). Returns how many were added.
#[allow(clippy::too_many_arguments)]
pub fn discover_labels(
    points: &[[f32; 4]],
    labels: &mut Vec<Detection>,
    sensor_height_m: f32,
    region: &DetectionRegion,
    p: &DiscoverParams,
    scratch: &mut DiscoverScratch,
    length_observed: &mut Vec<bool>,
) -> u32 {
    let ground = -sensor_height_m;
    let (z_lo, z_hi) = (
        ground + p.ground_clearance_m,
        ground + p.max_size_m[2] + 2.0 * p.link_m,
    );
    let grown: Vec<crate::PointCounter> = labels
        .iter()
        .map(|d| crate::PointCounter::new(&d.bbox, p.label_margin_m))
        .collect();
    let s = scratch;
    s.points.clear();
    // Points up to above any vehicle: a building's cluster reaches above it and is refused.
    for q in points {
        if q[2] <= z_lo || q[2] > z_hi + 4.0 {
            continue;
        }
        if q[0] < region.x_m[0] - 5.0
            || q[0] > region.x_m[1] + 5.0
            || q[1] < region.y_m[0] - 5.0
            || q[1] > region.y_m[1] + 5.0
        {
            continue;
        }
        if grown.iter().any(|c| c.contains(q)) {
            continue;
        }
        s.points.push([q[0], q[1], q[2]]);
    }
    s.grower.index(&s.points, p.link_m);
    let mut added = 0;
    for seed in 0..s.points.len() {
        if s.grower.taken[seed] {
            continue;
        }
        s.grower.taken[seed] = true;
        s.queue.clear();
        s.queue.push(seed as u32);
        s.grower.grow(&s.points, &mut s.queue);
        if (s.queue.len() as u32) < p.min_points {
            continue;
        }
        let mut top = f32::MIN;
        let mut cut = false;
        s.xy.clear();
        for &i in &s.queue {
            let q = s.points[i as usize];
            top = top.max(q[2]);
            cut |= near_fov_edge(q[1].atan2(q[0]), p.fov_center_rad, p.fov_half_rad);
            s.xy.push([q[0], q[1]]);
        }
        let h = top - ground;
        if cut || h < p.min_height_m || h > p.max_size_m[2] {
            continue;
        }
        if let Some((b, observed)) = fit_vehicle(&s.xy, ground, h, p)
            && region.contains(&b)
        {
            labels.push(Detection::new(b, p.score));
            length_observed.push(observed);
            added += 1;
        }
    }
    added
}

/// The box of one cluster's footprint `xy` standing on the road at `ground_z_m`, `h` tall:
/// heading from the L-shape fit, and whether its length is measured. `None` when the
/// footprint is no vehicle's.
fn fit_vehicle(
    xy: &[[f32; 2]],
    ground_z_m: f32,
    h: f32,
    p: &DiscoverParams,
) -> Option<(Box3d, bool)> {
    use std::f32::consts::FRAC_PI_2;
    let theta = l_shape_heading(xy);
    let (sin, cos) = theta.sin_cos();
    let [a0, a1, b0, b1] = extents(xy, sin, cos);
    let (ca, cb) = (0.5 * (a0 + a1), 0.5 * (b0 + b1));
    let (cx, cy) = (cos * ca - sin * cb, sin * ca + cos * cb);
    // The longer side is the length…
    let (long, short, long_yaw) = if a1 - a0 >= b1 - b0 {
        (a1 - a0, b1 - b0, theta)
    } else {
        (b1 - b0, a1 - a0, theta + FRAC_PI_2)
    };
    let [max_l, max_w, _] = p.max_size_m;
    let z = ground_z_m + 0.5 * h;
    if short >= p.min_width_m {
        if long > max_l || short > max_w {
            return None;
        }
        let b = Box3d::new(Vec3::new(cx, cy, z), Vec3::new(long, short, h), long_yaw);
        // The length is measured where the sensor sees a side (it is off the box's sides);
        // from behind, a side's points end where the beams stop reaching it.
        let (s_y, c_y) = long_yaw.sin_cos();
        let sv = s_y * cx - c_y * cy;
        return Some((b, sv.abs() > 0.5 * short + SIDE_IN_VIEW_M));
    }
    // …unless the footprint is a single face: no wider than a vehicle, it is the rear or the
    // front, and the length runs away from the sensor, unseen.
    if long < p.min_width_m || long > max_w {
        return None; // a side seen alone, or a pole: nothing to stand the box on
    }
    let heading = long_yaw + FRAC_PI_2;
    let (s_h, c_h) = heading.sin_cos();
    let away = if c_h * cx + s_h * cy >= 0.0 {
        1.0
    } else {
        -1.0
    };
    // A stub as long as the face is thin; the size prior gives the length.
    let len = p.min_width_m;
    let shift = away * 0.5 * (len - short);
    let center = Vec3::new(cx + shift * c_h, cy + shift * s_h, z);
    Some((Box3d::new(center, Vec3::new(len, long, h), heading), false))
}

/// The footprint's extents along the axes (cos, sin) and (−sin, cos): [a0, a1, b0, b1].
fn extents(xy: &[[f32; 2]], sin: f32, cos: f32) -> [f32; 4] {
    let mut e = [f32::MAX, f32::MIN, f32::MAX, f32::MIN];
    for q in xy {
        let a = cos * q[0] + sin * q[1];
        let b = -sin * q[0] + cos * q[1];
        e = [e[0].min(a), e[1].max(a), e[2].min(b), e[3].max(b)];
    }
    e
}

/// The heading in [0, π/2) whose rectangle the points hug closest: the closeness criterion
/// of Zhang et al. (2017), Σ 1 / max(d, 1 cm) with d each point's distance to the nearer of
/// the rectangle's edges, searched in 1° steps.
fn l_shape_heading(xy: &[[f32; 2]]) -> f32 {
    let mut best = (f32::MIN, 0.0);
    for step in 0..90 {
        let theta = (step as f32).to_radians();
        let (sin, cos) = theta.sin_cos();
        let [a0, a1, b0, b1] = extents(xy, sin, cos);
        let mut score = 0.0;
        for q in xy {
            let a = cos * q[0] + sin * q[1];
            let b = -sin * q[0] + cos * q[1];
            let da = (a - a0).min(a1 - a);
            let db = (b - b0).min(b1 - b);
            score += 1.0 / da.min(db).max(0.01);
        }
        if score > best.0 {
            best = (score, theta);
        }
    }
    best.1
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_cloud::{SENSOR_HEIGHT_M, cloud_of, standing};

    fn params() -> DiscoverParams {
        DiscoverParams {
            fov_half_rad: 45f32.to_radians(),
            ..DiscoverParams::default()
        }
    }

    fn discover(cloud: &[[f32; 4]], labels: &[Detection]) -> Vec<(Box3d, bool)> {
        let (mut out, mut observed) = (labels.to_vec(), Vec::new());
        let n = discover_labels(
            cloud,
            &mut out,
            SENSOR_HEIGHT_M,
            &DetectionRegion::default(),
            &params(),
            &mut DiscoverScratch::default(),
            &mut observed,
        );
        assert_eq!(n as usize, out.len() - labels.len());
        out[labels.len()..]
            .iter()
            .map(|d| d.bbox)
            .zip(observed)
            .collect()
    }

    #[test]
    fn a_truck_seen_from_the_side_is_found_and_measured() {
        let truck = standing(30.0, 8.0, 7.6, 2.45, 3.3, 0.1);
        let found = discover(&cloud_of(&truck), &[]);
        assert_eq!(found.len(), 1, "{found:?}");
        let (b, observed) = found[0];
        assert!(observed, "its side is in view");
        assert!(invs_geometry::bev_iou(&b, &truck) > 0.8, "{b:?}");
        assert!((b.size_m.z - 3.3).abs() < 0.1, "{b:?}");
    }

    #[test]
    fn a_truck_seen_from_behind_is_a_face_whose_length_is_unseen() {
        let truck = standing(30.0, 0.0, 7.6, 2.45, 3.3, 0.0);
        let found = discover(&cloud_of(&truck), &[]);
        assert_eq!(found.len(), 1, "{found:?}");
        let (b, observed) = found[0];
        assert!(!observed);
        // Standing on the rear face, across the lane, pointing away from the sensor.
        assert!(
            (b.center_m.x - 0.5 * b.size_m.x - 26.2).abs() < 0.05,
            "{b:?}"
        );
        assert!((b.size_m.y - 2.45).abs() < 0.1, "{b:?}");
        assert!(b.yaw_rad.cos().abs() > 0.99, "{b:?}");
        let done = crate::complete_length(&b, 7.6);
        assert!(invs_geometry::bev_iou(&done, &truck) > 0.9, "{done:?}");
    }

    #[test]
    fn labelled_cars_and_buildings_are_not_discovered() {
        // A van the detector labelled (its points are the label's), a low car, a tall block.
        let van = standing(20.0, -6.0, 5.2, 2.0, 2.6, 0.0);
        let car = standing(25.0, 6.0, 4.6, 1.85, 1.45, 0.0);
        let block = standing(50.0, 20.0, 10.0, 10.0, 15.0, 0.0);
        let mut cloud = cloud_of(&van);
        cloud.extend(cloud_of(&car));
        cloud.extend(cloud_of(&block));
        let found = discover(&cloud, &[Detection::new(van, 0.6)]);
        assert!(found.is_empty(), "{found:?}");
        let found = discover(&cloud, &[]);
        assert_eq!(found.len(), 1, "only the unlabelled van: {found:?}");
    }
}
