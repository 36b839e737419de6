//! "Vehicle k's map, cropped and scored" — the one implementation of DESIGN.md §8's per-vehicle
//! rule, used by the live monitor, the experiment and the offline `fuse --sim` / `eval` path,
//! so that their figures for the same frames agree.
//! An object map, not the simulator's road map (invs-sim's `map`).
//!
//! Vehicle k's map in frame t is either its own detections (its frame) or the global map
//! (world frame) brought into its frame with the pose k *reports* (as k itself would). Either
//! way it keeps the boxes that
//! 1. are valid under the fuser's limits ([`BoxLimits`], checked by
//!    [`Detection::validate`]; the global map in the world frame, an own map in k's frame),
//! 2. have their centre inside k's detection region ([`Region`], inclusive), and
//! 3. are not k's own body (BEV IoU with it ≤ [`EGO_IOU`]: the others see k and the global map
//!    holds it, but k is no object for itself).
//!
//! Its truth ([`VehicleTruth`]) is every object whose centre lies in k's region (in k's true
//! frame), counting when some intelligent vehicle has ≥ 5 points on it — the same truth with
//! and without fusion, so fusion is credited for objects k could not see. [`crate::bins`] then
//! scores the frames.

use crate::bins::{TruthObject, VehicleFrame};
use invs_dataset::truth::VehicleFrameMeta;
use invs_geometry::{Box3d, Detection, Pose, bev_iou};

/// A map box overlapping the evaluating vehicle's own body more than this (BEV IoU) is that
/// vehicle (seen by the others), not an object for it.
pub const EGO_IOU: f32 = 0.05;

/// A vehicle's detection region in its own frame (inclusive), on box centres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub x_m: [f64; 2],
    pub y_m: [f64; 2],
}

impl Region {
    pub fn contains(&self, b: &Box3d) -> bool {
        let (x, y) = (b.center_m.x as f64, b.center_m.y as f64);
        x >= self.x_m[0] && x <= self.x_m[1] && y >= self.y_m[0] && y <= self.y_m[1]
    }
}

/// Beyond these a box is corrupt: the fuser's `[fusion] max_box_size_m` and `max_abs_coord_m`
/// (the defaults are the fuser's defaults).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxLimits {
    pub max_size_m: f32,
    pub max_abs_coord_m: f32,
}

impl Default for BoxLimits {
    fn default() -> Self {
        Self {
            max_size_m: 30.0,
            max_abs_coord_m: 100_000.0,
        }
    }
}

impl BoxLimits {
    pub fn accepts(&self, d: &Detection) -> bool {
        d.validate(self.max_size_m, self.max_abs_coord_m).is_ok()
    }
}

/// Where vehicle k's map comes from.
#[derive(Debug, Clone, Copy)]
pub enum VehicleMap<'a> {
    /// k's own detections, in its own frame (no fusion).
    Own(&'a [Detection]),
    /// The global map, world frame, brought into k's frame with the pose k reports.
    Global {
        world_objects: &'a [Detection],
        reported_world_from_vehicle: &'a Pose,
    },
}

/// Vehicle k's truth in one frame (its true frame) and its own body.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleTruth {
    pub frame: u32,
    pub vehicle: u32,
    /// k's body in its own frame (see [`EGO_IOU`]).
    pub ego_box: Box3d,
    /// Every object with its centre in k's region, counting or not.
    pub objects: Vec<TruthObject>,
    /// The frame-wide high-density flag ([`crate::bins::frame_is_dense`] over every vehicle).
    pub dense: bool,
}

impl VehicleTruth {
    /// From the simulator's metadata of vehicle k, k's body (`SimFrame::ego_boxes`) and the
    /// frame-wide density.
    pub fn from_meta(meta: &VehicleFrameMeta, ego_box: Box3d, dense: bool) -> Self {
        Self {
            frame: meta.frame,
            vehicle: meta.vehicle_index,
            ego_box,
            objects: meta.objects.iter().map(TruthObject::from_view).collect(),
            dense,
        }
    }

    /// This truth against `dets`, taken as vehicle k's map as they are (e.g. made by
    /// [`MapRule::vehicle_map`] earlier).
    pub fn into_frame(self, dets: Vec<Detection>) -> VehicleFrame {
        VehicleFrame {
            frame: self.frame,
            vehicle: self.vehicle,
            truth: self.objects,
            dets,
            dense: self.dense,
        }
    }
}

/// The per-vehicle map rule of the module docs: k's region and the box limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapRule {
    pub region: Region,
    pub limits: BoxLimits,
}

impl MapRule {
    pub fn new(region: Region, limits: BoxLimits) -> Self {
        Self { region, limits }
    }

    /// Vehicle k's map in its frame: valid, inside its region, not its own body. Keeps the
    /// order of the input.
    pub fn vehicle_map(&self, map: VehicleMap<'_>, ego_box: &Box3d) -> Vec<Detection> {
        let keep =
            |d: &Detection| self.region.contains(&d.bbox) && bev_iou(ego_box, &d.bbox) <= EGO_IOU;
        match map {
            VehicleMap::Own(dets) => dets
                .iter()
                .filter(|d| self.limits.accepts(d))
                .copied()
                .filter(keep)
                .collect(),
            VehicleMap::Global {
                world_objects,
                reported_world_from_vehicle,
            } => {
                let vehicle_from_world = reported_world_from_vehicle.inverse();
                world_objects
                    .iter()
                    .filter(|d| self.limits.accepts(d))
                    .map(|d| Detection::new(vehicle_from_world.transform_box(&d.bbox), d.score))
                    .filter(keep)
                    .collect()
            }
        }
    }

    /// [`MapRule::vehicle_map`] against `truth`: one frame of vehicle k, ready for
    /// [`crate::bins::evaluate_bin`].
    pub fn vehicle_frame(&self, truth: &VehicleTruth, map: VehicleMap<'_>) -> VehicleFrame {
        let dets = self.vehicle_map(map, &truth.ego_box);
        truth.clone().into_frame(dets)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ap::IouKind;
    use crate::bins::{Bin, evaluate_bin};
    use glam::Vec3;

    fn car(x: f32, y: f32) -> Box3d {
        Box3d::new(Vec3::new(x, y, -1.7), Vec3::new(4.5, 1.8, 1.6), 0.0)
    }

    fn rule() -> MapRule {
        MapRule::new(
            Region {
                x_m: [0.0, 80.0],
                y_m: [-40.0, 40.0],
            },
            BoxLimits::default(),
        )
    }

    fn truth(objects: Vec<TruthObject>) -> VehicleTruth {
        VehicleTruth {
            frame: 3,
            vehicle: 1,
            ego_box: car(0.0, 0.0),
            objects,
            dense: false,
        }
    }

    fn object(b: Box3d, counts: bool) -> TruthObject {
        TruthObject {
            bbox: b,
            distance_m: b.center_m.truncate().length(),
            visibility: 1.0,
            counts,
        }
    }

    #[test]
    fn region_is_inclusive() {
        let r = rule().region;
        let b = |x: f32, y: f32| Box3d::new(Vec3::new(x, y, 0.0), Vec3::ONE, 0.0);
        assert!(r.contains(&b(0.0, 40.0)));
        assert!(!r.contains(&b(-0.1, 0.0)));
        assert!(!r.contains(&b(10.0, 40.5)));
    }

    #[test]
    fn own_map_drops_invalid_outside_and_ego_boxes() {
        let mut huge = car(20.0, 0.0);
        huge.size_m.x = 31.0;
        let nan = Detection::new(car(f32::NAN, 0.0), 0.5);
        let dets = [
            Detection::new(car(10.0, 0.0), 0.9),
            Detection::new(car(90.0, 0.0), 0.8), // outside the region
            Detection::new(car(0.5, 0.2), 0.7),  // the ego vehicle
            Detection::new(huge, 0.6),           // beyond the fuser's size limit
            nan,
            Detection::new(car(30.0, -40.0), 0.5), // on the region's edge: kept
        ];
        let m = rule().vehicle_map(VehicleMap::Own(&dets), &car(0.0, 0.0));
        assert_eq!(m, vec![dets[0], dets[5]]);
    }

    #[test]
    fn global_map_comes_back_with_the_reported_pose() {
        // Vehicle at (100, 50) heading +y; an object 10 m ahead of it is at (100, 60).
        let pose = Pose::new(100.0, 50.0, 2.5, std::f64::consts::FRAC_PI_2);
        let ahead = Box3d::new(
            Vec3::new(100.0, 60.0, 0.8),
            Vec3::new(4.5, 1.8, 1.6),
            std::f32::consts::FRAC_PI_2,
        );
        let me = Box3d::new(
            ahead.center_m - Vec3::new(0.0, 10.0, 0.0),
            ahead.size_m,
            ahead.yaw_rad,
        );
        let world = [
            Detection::new(ahead, 0.9),
            Detection::new(me, 0.8),
            // Its world centre is beyond the fuser's coordinate limit.
            Detection::new(Box3d::new(Vec3::new(2e5, 0.0, 0.0), ahead.size_m, 0.0), 0.5),
        ];
        let ego = Box3d::new(Vec3::new(0.0, 0.0, -1.7), ahead.size_m, 0.0);
        let m = rule().vehicle_map(
            VehicleMap::Global {
                world_objects: &world,
                reported_world_from_vehicle: &pose,
            },
            &ego,
        );
        assert_eq!(m.len(), 1, "{m:?}");
        let b = m[0].bbox;
        assert!(
            (b.center_m - Vec3::new(10.0, 0.0, -1.7))
                .abs()
                .max_element()
                < 1e-4,
            "{b:?}"
        );
        assert!(b.yaw_rad.abs() < 1e-6);
        assert_eq!(m[0].score, 0.9);
    }

    #[test]
    fn vehicle_frame_scores_fusion_on_the_same_truth() {
        // k sees object A; the fleet also saw B (behind a building for k); C nobody saw.
        let (a, b, c) = (car(10.0, 0.0), car(30.0, 5.0), car(50.0, -5.0));
        let t = truth(vec![object(a, true), object(b, true), object(c, false)]);
        let own = [Detection::new(a, 0.9)];
        let pose = Pose::IDENTITY;
        let global = [
            Detection::new(a, 0.9),
            Detection::new(b, 0.8),
            Detection::new(c, 0.7), // on ignored truth: neither TP nor FP
            Detection::new(car(0.0, 0.0), 0.95), // k itself
        ];
        let r = rule();
        let own_f = r.vehicle_frame(&t, VehicleMap::Own(&own));
        let fused_f = r.vehicle_frame(
            &t,
            VehicleMap::Global {
                world_objects: &global,
                reported_world_from_vehicle: &pose,
            },
        );
        assert_eq!((own_f.frame, own_f.vehicle), (3, 1));
        assert_eq!(fused_f.dets.len(), 3, "the ego box is dropped");
        let ap = |f: &VehicleFrame| {
            evaluate_bin(std::slice::from_ref(f), Bin::All, IouKind::ThreeD, 0.7)
        };
        let (o, g) = (ap(&own_f), ap(&fused_f));
        assert_eq!((o.num_gt, o.tp, o.fp), (2, 1, 0));
        assert_eq!((g.num_gt, g.tp, g.fp), (2, 2, 0));
        assert_eq!(g.r40, Some(1.0));
        assert_eq!(o.r40, Some(0.5));
    }
}
