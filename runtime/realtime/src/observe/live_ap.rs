//! The live AP: what the monitor keeps of each frame (the world's truth, the global map, every
//! vehicle's object list) and the AP it gives. Each vehicle's map — its own list, or the global
//! map brought back with the pose it reported — is made and scored by the one per-vehicle rule
//! of the experiment and `fuse`/`eval` ([`invs_eval::map`]), so live and offline figures for the
//! same frames measure the same thing: `global_map` here is the experiment's "all vehicles" of
//! a fused scheme, `own_maps` its "no fusion".

use invs_eval::bins::{HD_MIN_VIEWERS, bev_distance_m};
use invs_eval::{ApPair, Bin, MapRule, VehicleFrame, VehicleMap, VehicleTruth};
use invs_geometry::{Detection, Pose};
use invs_learner::convert::box_from_truth;
use invs_msgs::TruthObject;
use serde::Serialize;
use std::collections::BTreeMap;

/// The paper's overlap threshold (AP@0.7, R40).
pub const LIVE_IOU: f32 = 0.7;

/// One vehicle's object list as it arrived: the pose it reported, the version of the model
/// that made it and its objects (own frame).
#[derive(Debug, Clone)]
pub(crate) struct ListIn {
    pub(crate) reported_world_from_vehicle: Pose,
    pub(crate) model_version: u32,
    pub(crate) objects: Vec<Detection>,
}

/// One frame's evaluation material.
#[derive(Debug, Default)]
pub(crate) struct LiveFrame {
    pub(crate) scenario_frame: u32,
    /// The world's truth list (world frame).
    pub(crate) truth: Vec<TruthObject>,
    /// The global map (world frame).
    pub(crate) map: Vec<Detection>,
    /// The vehicles whose lists the edge fused into `map`; `None` while no map arrived.
    pub(crate) map_mask: Option<u32>,
    /// `lists[k]`, when vehicle k's list arrived.
    pub(crate) lists: Vec<Option<ListIn>>,
}

/// What the live AP is computed from.
#[derive(Debug)]
pub struct EvalData {
    frames: BTreeMap<u64, LiveFrame>,
    k: usize,
    rule: MapRule,
}

/// The AP of the run's maps (AP@0.7, R40, BEV and 3D), per vehicle and pooled.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct LiveAp {
    pub frames: usize,
    /// Every vehicle's map from the global map (in its frame, cropped to its region), pooled
    /// over the vehicles — the experiment's "all" of a fused scheme.
    pub global_map: ApPair,
    /// `global_map_by_vehicle[k]`: vehicle k's map from the global map.
    pub global_map_by_vehicle: Vec<ApPair>,
    /// Every vehicle's own map, pooled — the experiment's "all" of no fusion.
    pub own_maps: ApPair,
    /// `vehicles[k]`: vehicle k's own map.
    pub vehicles: Vec<ApPair>,
}

impl EvalData {
    /// `k` intelligent vehicles, maps made by `rule` (the scenario's [`MapRule`]).
    pub fn new(k: usize, rule: MapRule) -> Self {
        Self {
            frames: BTreeMap::new(),
            k,
            rule,
        }
    }

    /// The world's truth of run frame `frame`.
    pub fn set_truth(&mut self, frame: u64, scenario_frame: u32, truth: &[TruthObject]) {
        let f = self.frames.entry(frame).or_default();
        f.truth = truth.to_vec();
        f.scenario_frame = scenario_frame;
    }

    /// Vehicle `vehicle`'s object list of `frame`, in its own frame, with the pose it reported
    /// and the version of the model that made it.
    pub fn set_list(
        &mut self,
        frame: u64,
        vehicle: usize,
        reported: Pose,
        model_version: u32,
        objects: Vec<Detection>,
    ) {
        if vehicle >= self.k {
            return;
        }
        let f = self.frames.entry(frame).or_default();
        if f.lists.len() < self.k {
            f.lists.resize(self.k, None);
        }
        f.lists[vehicle] = Some(ListIn {
            reported_world_from_vehicle: reported,
            model_version,
            objects,
        });
    }

    /// The global map of `frame` (world frame), fused from the lists of `received_mask`.
    pub fn set_map(
        &mut self,
        frame: u64,
        scenario_frame: u32,
        received_mask: u32,
        map: Vec<Detection>,
    ) {
        let f = self.frames.entry(frame).or_default();
        f.scenario_frame = scenario_frame;
        f.map = map;
        f.map_mask = Some(received_mask);
    }

    /// Intelligent vehicles K and the rule that makes their maps.
    pub(crate) fn fleet(&self) -> (usize, MapRule) {
        (self.k, self.rule)
    }

    /// The frames the AP scores (run frame → material): those with truth whose scenario frame
    /// satisfies `keep`, in run order. The shadow pass re-creates exactly these.
    pub(crate) fn scored_frames(
        &self,
        keep: impl Fn(u32) -> bool,
    ) -> impl Iterator<Item = (u64, &LiveFrame)> {
        self.frames
            .iter()
            .filter(move |(_, f)| !f.truth.is_empty() && keep(f.scenario_frame))
            .map(|(&seq, f)| (seq, f))
    }

    /// [`LiveAp`] over every frame that has truth. Frames without a map or a list count with
    /// no detections.
    pub fn live_ap(&self) -> LiveAp {
        self.live_ap_where(|_| true)
    }

    /// [`EvalData::live_ap`] over the frames whose scenario frame satisfies `keep`.
    pub fn live_ap_where(&self, keep: impl Fn(u32) -> bool) -> LiveAp {
        let mut own: Vec<Vec<VehicleFrame>> = vec![Vec::new(); self.k];
        let mut fused: Vec<Vec<VehicleFrame>> = vec![Vec::new(); self.k];
        let mut frames = 0;
        for (seq, f) in self.scored_frames(keep) {
            frames += 1;
            let dense = frame_is_dense(&f.truth);
            // The truth's region and seen masks are u32: vehicles 0..32 are scored (at a
            // larger K, a sample of the fleet; the global map holds every vehicle's objects).
            for k in 0..self.k.min(SCORED_VEHICLES) {
                let list = f.lists.get(k).and_then(|l| l.as_ref());
                let reported = list.map(|l| &l.reported_world_from_vehicle);
                let Some((truth, true_pose)) =
                    vehicle_truth(seq as u32, k, &f.truth, reported, dense)
                else {
                    continue;
                };
                let objects = list.map_or(&[][..], |l| &l.objects[..]);
                own[k].push(self.rule.vehicle_frame(&truth, VehicleMap::Own(objects)));
                let global = VehicleMap::Global {
                    world_objects: &f.map,
                    reported_world_from_vehicle: reported.unwrap_or(&true_pose),
                };
                fused[k].push(self.rule.vehicle_frame(&truth, global));
            }
        }
        let pair = |fs: &[VehicleFrame]| ApPair::of(fs, Bin::All, LIVE_IOU);
        let pooled = |per: &[Vec<VehicleFrame>]| pair(&per.concat());
        LiveAp {
            frames,
            global_map: pooled(&fused),
            global_map_by_vehicle: fused.iter().map(|f| pair(f)).collect(),
            own_maps: pooled(&own),
            vehicles: own.iter().map(|f| pair(f)).collect(),
        }
    }
}

/// Vehicles whose maps the live AP scores: the truth's per-vehicle masks are `u32`
/// ([`TruthObject::region_mask`]); a fleet beyond them is scored on its first 32.
pub const SCORED_VEHICLES: usize = 32;

/// The frame-wide high-density rule (DESIGN.md §8) on the world's truth list: some object is
/// seen by at least three intelligent vehicles.
fn frame_is_dense(truth: &[TruthObject]) -> bool {
    truth
        .iter()
        .any(|t| t.seen_mask.count_ones() as usize >= HD_MIN_VIEWERS)
}

/// Vehicle k's truth in one live frame, from the world's truth list, and k's true pose.
///
/// The true pose is read off k's own truth object (the LiDAR sits above the body's centre with
/// the body's heading); its height is that of the pose k `reported` (the simulator's GPS noise
/// is planar), or 0 without a list — truth and map then share it, so the overlaps do not
/// depend on it. `None` when k is not in the truth list and sent no list. The wire carries no
/// per-vehicle point counts, so the live truth's visibility is unknown (NaN: outside every
/// NO/PO/LO bin); `All`, the distance bins and LD/HD are exact.
pub fn vehicle_truth(
    frame: u32,
    k: usize,
    truth: &[TruthObject],
    reported: Option<&Pose>,
    dense: bool,
) -> Option<(VehicleTruth, Pose)> {
    let ego_world = truth
        .iter()
        .find(|t| t.intelligent as usize == k + 1)
        .map(box_from_truth);
    let z_m = reported.map_or(0.0, |p| p.z_m);
    let world_from_vehicle = match (ego_world, reported) {
        (Some(b), _) => Pose::new(
            b.center_m.x as f64,
            b.center_m.y as f64,
            z_m,
            b.yaw_rad as f64,
        ),
        (None, Some(p)) => *p,
        (None, None) => return None,
    };
    let vehicle_from_world = world_from_vehicle.inverse();
    let bit = 1u32.checked_shl(k as u32).unwrap_or(0);
    let objects = truth
        .iter()
        .filter(|t| t.region_mask & bit != 0)
        .map(|t| {
            let bbox = vehicle_from_world.transform_box(&box_from_truth(t));
            invs_eval::TruthObject {
                bbox,
                distance_m: bev_distance_m(&bbox),
                visibility: f32::NAN,
                counts: t.seen_mask != 0,
            }
        })
        .collect();
    let ego_box = ego_world.map_or_else(invs_dataset::truth::zero_box, |b| {
        vehicle_from_world.transform_box(&b)
    });
    let t = VehicleTruth {
        frame,
        vehicle: k as u32,
        ego_box,
        objects,
        dense,
    };
    Some((t, world_from_vehicle))
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_eval::{BoxLimits, Region};
    use invs_geometry::Box3d;

    fn truth_object(
        x: f32,
        y: f32,
        id: u32,
        intelligent: u32,
        region_mask: u32,
        seen_mask: u32,
    ) -> TruthObject {
        TruthObject {
            center_m: [x, y, 0.8],
            size_m: [4.5, 1.8, 1.6],
            yaw_rad: 0.0,
            id,
            region_mask,
            seen_mask,
            intelligent,
            kind: 0,
        }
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

    fn det(x: f32, y: f32, z: f32, score: f32) -> Detection {
        Detection::new(
            Box3d::new(
                glam::Vec3::new(x, y, z),
                glam::Vec3::new(4.5, 1.8, 1.6),
                0.0,
            ),
            score,
        )
    }

    /// Vehicle 0 (object 1) at (0, 0) and vehicle 1 (object 2) at (40, 10), both heading +x,
    /// regions [0, 80] × [-40, 40] ahead. Vehicle 1 is in 0's region and 0 sees it; object 7
    /// at (60, 0) is in both regions, seen by vehicle 1 only; object 8 at (100, 10) is in 1's
    /// region only, seen by nobody.
    fn world() -> Vec<TruthObject> {
        vec![
            truth_object(0.0, 0.0, 1, 1, 0, 0),
            truth_object(40.0, 10.0, 2, 2, 0b01, 0b01),
            truth_object(60.0, 0.0, 7, 0, 0b11, 0b10),
            truth_object(100.0, 10.0, 8, 0, 0b10, 0),
        ]
    }

    #[test]
    fn truth_is_k_s_region_in_its_frame() {
        let reported = Pose::new(0.0, 0.0, 2.5, 0.0);
        let (t, pose) = vehicle_truth(5, 0, &world(), Some(&reported), true).unwrap();
        assert_eq!(pose, reported);
        assert_eq!((t.frame, t.vehicle, t.dense), (5, 0, true));
        assert_eq!(t.objects.len(), 2, "{t:?}");
        assert!(t.objects.iter().all(|o| o.counts));
        let o7 = t.objects[1];
        assert_eq!(o7.bbox.center_m.to_array(), [60.0, 0.0, 0.8 - 2.5]);
        assert_eq!(o7.distance_m, 60.0);
        assert!(o7.visibility.is_nan(), "unknown live");
        assert!(t.ego_box.center_m.truncate().length() < 1e-6);
        // Vehicle 1 sent no list: its pose comes from its truth object, at height 0.
        let (t, pose) = vehicle_truth(5, 1, &world(), None, false).unwrap();
        assert_eq!(pose, Pose::new(40.0, 10.0, 0.0, 0.0));
        assert_eq!(t.objects.len(), 2);
        assert_eq!(t.objects.iter().filter(|o| o.counts).count(), 1);
        assert_eq!(t.objects[0].bbox.center_m.to_array(), [20.0, -10.0, 0.8]);
        assert!(vehicle_truth(5, 3, &world(), None, false).is_none());
    }

    #[test]
    fn live_ap_scores_own_and_global_maps_by_the_shared_rule() {
        let mut e = EvalData::new(2, rule());
        e.set_truth(1, 0, &world());
        // Vehicle 0 misses objects 2 and 7 and reports a box outside its region.
        let me = Pose::new(0.0, 0.0, 2.5, 0.0);
        e.set_list(1, 0, me, 0, vec![det(100.0, 0.0, -1.7, 0.9)]);
        // The global map: objects 7 and 2, and vehicle 0 itself (seen by vehicle 1).
        e.set_map(
            1,
            0,
            0b01,
            vec![
                det(60.0, 0.0, 0.8, 0.8),
                det(0.0, 0.0, 0.8, 0.9),
                det(40.0, 10.0, 0.8, 0.7),
            ],
        );
        let ap = e.live_ap();
        assert_eq!(ap.frames, 1);
        assert_eq!(ap.vehicles.len(), 2);
        let v0_own = ap.vehicles[0];
        assert_eq!((v0_own.num_gt, v0_own.num_det, v0_own.tp_3d), (2, 0, 0));
        assert_eq!(v0_own.three_d_r40, Some(0.0));
        // From the global map vehicle 0 gets both objects, not itself.
        let v0_map = ap.global_map_by_vehicle[0];
        assert_eq!((v0_map.num_gt, v0_map.num_det, v0_map.tp_3d), (2, 2, 2));
        assert_eq!(v0_map.three_d_r40, Some(1.0));
        // Vehicle 1 sent no list: no own detections; the global map, brought back with its
        // true pose, gives it object 7 (vehicle 0 is behind it, itself is dropped).
        let v1_map = ap.global_map_by_vehicle[1];
        assert_eq!((v1_map.num_gt, v1_map.num_det, v1_map.tp_3d), (1, 1, 1));
        assert_eq!((ap.global_map.num_gt, ap.global_map.tp_3d), (3, 3));
        assert_eq!(ap.global_map.bev_r40, Some(1.0));
        assert_eq!((ap.own_maps.num_gt, ap.own_maps.tp_bev), (3, 0));
        // A later phase filter keeps nothing.
        assert_eq!(e.live_ap_where(|f| f > 0).frames, 0);
    }
}
