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

use crate::cluster::{Grower, SIDE_IN_VIEW_M, extents, l_shape_heading, long_side, near_fov_edge};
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
    /// Shortest vehicle (m): a footprint of two faces, both shorter, is a corner of one.
    pub min_length_m: f32,
    /// Fewest points of a candidate.
    pub min_points: u32,
    /// Points inside a label grown by this (m) are the label's, not a new object's.
    pub label_margin_m: f32,
    /// The sensor's horizontal field of view (centre, half width; rad).
    pub fov_center_rad: f32,
    pub fov_half_rad: f32,
    /// The fused score a discovered label carries.
    pub score: f32,
    /// A cluster as tall as a candidate that becomes no label (cut by the field of view, no
    /// vehicle's footprint, outside the region) is returned to be left out of the heatmap
    /// loss: the vehicle cannot label it, so it must not teach "background" either.
    pub ignore_rejected: bool,
}

impl Default for DiscoverParams {
    fn default() -> Self {
        Self {
            link_m: 0.6,
            ground_clearance_m: 0.3,
            min_height_m: 2.5,
            max_size_m: [12.0, 3.0, 4.2],
            min_width_m: 1.2,
            min_length_m: 3.0,
            min_points: 30,
            label_margin_m: 0.3,
            fov_center_rad: 0.0,
            fov_half_rad: std::f32::consts::PI,
            score: 0.5,
            ignore_rejected: false,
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
/// `labels` explains and that is a vehicle taller than `min_height_m`; `length_observed` (one
/// flag per label in `labels`, true: the length is measured; filled with true if short) gets
/// one flag per added label. A cluster whose length is unseen and that continues a label's
/// vehicle away from the sensor ([`continued_label`]) joins that label instead, whose length
/// is then unseen too. With `ignore_rejected`, the box around every candidate cluster that
/// becomes no label is appended to `rejected`.
#[allow(clippy::too_many_arguments)]
pub fn discover_labels(
    points: &[[f32; 4]],
    labels: &mut Vec<Detection>,
    sensor_height_m: f32,
    region: &DetectionRegion,
    p: &DiscoverParams,
    scratch: &mut DiscoverScratch,
    length_observed: &mut Vec<bool>,
    rejected: &mut Vec<Box3d>,
) -> Discovered {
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
    let n_labels = labels.len();
    length_observed.resize(n_labels, true);
    let (mut added, mut merged) = (0, 0);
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
        if h < p.min_height_m || h > p.max_size_m[2] {
            continue;
        }
        let fit = if cut {
            None
        } else {
            fit_vehicle(&s.xy, ground, h, p)
        };
        if let Some((b, observed)) = fit
            && region.contains(&b)
        {
            if !observed && let Some(j) = continued_label(&b, &labels[..n_labels]) {
                // The rest of a labelled vehicle (a truck's box behind the cab the detector
                // took for a car): one label, its length from the prior.
                labels[j].bbox = joined(&labels[j].bbox, &b);
                length_observed[j] = false;
                merged += 1;
                continue;
            }
            labels.push(Detection::new(b, p.score));
            length_observed.push(observed);
            added += 1;
        } else if p.ignore_rejected {
            rejected.push(footprint_box(&s.xy, ground, h));
        }
    }
    Discovered { added, merged }
}

/// The axis-aligned box around footprint `xy`, from the road at `ground_z_m` up `h`.
fn footprint_box(xy: &[[f32; 2]], ground_z_m: f32, h: f32) -> Box3d {
    let [x0, x1, y0, y1] = extents(xy, 0.0, 1.0);
    Box3d::new(
        Vec3::new(0.5 * (x0 + x1), 0.5 * (y0 + y1), ground_z_m + 0.5 * h),
        Vec3::new(x1 - x0, y1 - y0, h),
        0.0,
    )
}

/// What one [`discover_labels`] call did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Discovered {
    /// New labels appended.
    pub added: u32,
    /// Clusters joined to the label of the vehicle they continue.
    pub merged: u32,
}

/// The label among `labels` whose vehicle discovered box `b` (its far part, the length
/// unseen) continues: as headed, within its width, nearer the sensor and at most
/// [`JOIN_GAP_M`] from it along its axis. The nearest such, if any.
fn continued_label(b: &Box3d, labels: &[Detection]) -> Option<usize> {
    let (sin, cos) = b.yaw_rad.sin_cos();
    let range = b.center_m.truncate().length();
    labels
        .iter()
        .enumerate()
        .filter_map(|(j, l)| {
            let c = l.bbox.center_m;
            let (dx, dy) = (c.x - b.center_m.x, c.y - b.center_m.y);
            let (u, v) = (cos * dx + sin * dy, -sin * dx + cos * dy);
            let turn = (l.bbox.yaw_rad - b.yaw_rad).rem_euclid(std::f32::consts::PI);
            let aligned = turn.min(std::f32::consts::PI - turn) <= JOIN_TURN_RAD;
            let gap = u.abs() - 0.5 * (l.bbox.size_m.x + b.size_m.x);
            (aligned
                && v.abs() <= 0.5 * b.size_m.y
                && gap <= JOIN_GAP_M
                && c.truncate().length() < range)
                .then_some((j, gap))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(j, _)| j)
}

/// The box holding `l` and `d`, headed as `d` (whose heading the points gave), on the road.
fn joined(l: &Box3d, d: &Box3d) -> Box3d {
    let (sin, cos) = d.yaw_rad.sin_cos();
    let (dx, dy) = (l.center_m.x - d.center_m.x, l.center_m.y - d.center_m.y);
    let (u, v) = (cos * dx + sin * dy, -sin * dx + cos * dy);
    // The label's footprint along d's axes (it is within JOIN_TURN_RAD of them).
    let (hl, hw) = (0.5 * l.size_m.x, 0.5 * l.size_m.y);
    let u0 = (u - hl).min(-0.5 * d.size_m.x);
    let u1 = (u + hl).max(0.5 * d.size_m.x);
    let v0 = (v - hw).min(-0.5 * d.size_m.y);
    let v1 = (v + hw).max(0.5 * d.size_m.y);
    let (cu, cv) = (0.5 * (u0 + u1), 0.5 * (v0 + v1));
    let ground = d.center_m.z - 0.5 * d.size_m.z;
    let h = d.size_m.z.max(l.size_m.z);
    Box3d::new(
        Vec3::new(
            d.center_m.x + cos * cu - sin * cv,
            d.center_m.y + sin * cu + cos * cv,
            ground + 0.5 * h,
        ),
        Vec3::new(u1 - u0, v1 - v0, h),
        d.yaw_rad,
    )
}

/// [`continued_label`]: the farthest a label may end short of the discovered part (m)…
const JOIN_GAP_M: f32 = 1.0;
/// …and its largest turn from it.
const JOIN_TURN_RAD: f32 = 0.26;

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
    let ext = extents(xy, sin, cos);
    let [a0, a1, b0, b1] = ext;
    let (ca, cb) = (0.5 * (a0 + a1), 0.5 * (b0 + b1));
    let (cx, cy) = (cos * ca - sin * cb, sin * ca + cos * cb);
    // The longer side is the length…
    let (long, short, long_yaw) = long_side(theta, ext);
    let [max_l, max_w, _] = p.max_size_m;
    let z = ground_z_m + 0.5 * h;
    if short >= p.min_width_m {
        if long > max_l || short > max_w {
            return None;
        }
        if long < p.min_length_m {
            // Shorter than any vehicle: a corner of one (a truck's cab under the front of its
            // box), its length unseen. The length runs along the axis nearer the line of sight.
            let ray = cy.atan2(cx);
            let (yaw, along, across) = if (theta - ray).cos().abs() >= (theta - ray).sin().abs() {
                (theta, a1 - a0, b1 - b0)
            } else {
                (theta + FRAC_PI_2, b1 - b0, a1 - a0)
            };
            let b = Box3d::new(Vec3::new(cx, cy, z), Vec3::new(along, across, h), yaw);
            return Some((b, false));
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
            &mut Vec::new(),
        );
        assert_eq!(n.added as usize, out.len() - labels.len());
        out[labels.len()..]
            .iter()
            .map(|d| d.bbox)
            .zip(observed[labels.len()..].iter().copied())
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
    fn a_footprint_shorter_than_any_vehicle_is_a_corner_headed_along_the_line_of_sight() {
        // 2 m deep, 2.45 m wide, rear and right side in view: the L of a truck's first
        // two metres, not a 2.45 m long vehicle across the lane.
        let corner = standing(30.0, 4.0, 2.0, 2.45, 3.3, 0.0);
        let found = discover(&cloud_of(&corner), &[]);
        assert_eq!(found.len(), 1, "{found:?}");
        let (b, observed) = found[0];
        assert!(!observed, "its length is unseen");
        assert!(b.yaw_rad.cos().abs() > 0.99, "{b:?}");
        assert!((b.size_m.y - 2.45).abs() < 0.1, "{b:?}");
    }

    #[test]
    fn a_far_part_joins_the_label_of_the_vehicle_it_continues() {
        // A car-sized label on a truck's cab, 20-23.9 m ahead; the box behind the cab,
        // seen as a face at 24.4 m whose length runs away from the sensor.
        let cab = Detection::new(standing(21.95, 0.1, 3.9, 1.8, 1.6, 0.02), 0.7);
        let part = standing(25.0, 0.0, 1.2, 2.45, 3.3, 0.0);
        assert_eq!(continued_label(&part, &[cab]), Some(0));
        let j = joined(&cab.bbox, &part);
        assert!(
            (j.center_m.x - 0.5 * j.size_m.x - 20.0).abs() < 0.05,
            "{j:?}"
        );
        assert!(
            (j.center_m.x + 0.5 * j.size_m.x - 25.6).abs() < 0.05,
            "{j:?}"
        );
        assert!(
            (j.size_m.y - 2.45).abs() < 0.05 && (j.size_m.z - 3.3).abs() < 1e-4,
            "{j:?}"
        );
        assert_eq!(j.yaw_rad, part.yaw_rad);
        // Not across the lane, not beside it, not behind the part, not beyond the gap.
        for other in [
            standing(21.95, 0.1, 3.9, 1.8, 1.6, 1.5),
            standing(21.95, 2.5, 3.9, 1.8, 1.6, 0.0),
            standing(28.5, 0.0, 3.9, 1.8, 1.6, 0.0),
            standing(20.0, 0.0, 3.9, 1.8, 1.6, 0.0),
        ] {
            assert_eq!(
                continued_label(&part, &[Detection::new(other, 0.7)]),
                None,
                "{other:?}"
            );
        }
    }

    /// The points of `b`, of a low car and of a tall block.
    fn beside_a_car_and_a_block(b: &Box3d) -> Vec<[f32; 4]> {
        let car = standing(25.0, 6.0, 4.6, 1.85, 1.45, 0.0);
        let block = standing(50.0, 20.0, 10.0, 10.0, 15.0, 0.0);
        let mut cloud = cloud_of(b);
        cloud.extend(cloud_of(&car));
        cloud.extend(cloud_of(&block));
        cloud
    }

    #[test]
    fn labelled_cars_and_buildings_are_not_discovered() {
        // A van the detector labelled (its points are the label's), a low car, a tall block.
        let van = standing(20.0, -6.0, 5.2, 2.0, 2.6, 0.0);
        let cloud = beside_a_car_and_a_block(&van);
        let found = discover(&cloud, &[Detection::new(van, 0.6)]);
        assert!(found.is_empty(), "{found:?}");
        let found = discover(&cloud, &[]);
        assert_eq!(found.len(), 1, "only the unlabelled van: {found:?}");
    }

    #[test]
    fn a_truck_the_field_of_view_cuts_is_no_label_but_is_left_out_of_the_loss() {
        // A truck across the right edge of the 90° view (bearing −45°), a car and a tall block.
        let truck = standing(20.0, -20.0, 7.6, 2.45, 3.3, 0.3);
        let cloud = beside_a_car_and_a_block(&truck);
        let run = |ignore_rejected: bool| {
            let p = DiscoverParams {
                ignore_rejected,
                ..params()
            };
            let (mut labels, mut observed, mut rejected) = (Vec::new(), Vec::new(), Vec::new());
            discover_labels(
                &cloud,
                &mut labels,
                SENSOR_HEIGHT_M,
                &DetectionRegion::default(),
                &p,
                &mut DiscoverScratch::default(),
                &mut observed,
                &mut rejected,
            );
            (labels, rejected)
        };
        let (labels, rejected) = run(false);
        assert!(
            labels.is_empty() && rejected.is_empty(),
            "{labels:?} {rejected:?}"
        );
        let (labels, rejected) = run(true);
        assert!(labels.is_empty(), "{labels:?}");
        assert_eq!(
            rejected.len(),
            1,
            "only the truck, not the car or the block: {rejected:?}"
        );
        let r = rejected[0];
        // The box around the truck's points in view: on the road, as tall as the truck.
        assert!(invs_geometry::bev_iou(&r, &truck) > 0.2, "{r:?}");
        assert!(
            (r.center_m.z - 0.5 * r.size_m.z + SENSOR_HEIGHT_M).abs() < 1e-4,
            "{r:?}"
        );
        assert!((r.size_m.z - 3.3).abs() < 0.1, "{r:?}");
    }
}
