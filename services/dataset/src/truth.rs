//! Exact ground truth, as the simulator knows it: the contract between the simulator (which
//! fills these types), its export (which writes them as JSON), the evaluation and the
//! experiment (which read them).
//!
//! # Why truth has the types it has
//!
//! Truth appears in four shapes in the tree, and each exists because its consumer needs
//! something the others cannot give:
//!
//! - [`WorldObject`] / [`WorldFrameTruth`] (here): every object once, in the world frame —
//!   the export's `world/<frame>.json`, and where a vehicle's own body comes from.
//! - [`ObjectView`] / [`VehicleFrameMeta`] (here): one object as one intelligent vehicle sees
//!   it — box in that vehicle's frame, its own points, what it would get unoccluded, and which
//!   vehicles of the fleet see it. `Copy` and allocation-free (the fleet is a bit set), so the
//!   simulator's 20 Hz loop hands out the same type the export writes.
//! - `invs_eval::TruthObject`: what scoring needs of one truth box — box, distance,
//!   visibility, and whether it counts. It is built from an [`ObjectView`], from bare KITTI
//!   label boxes (no points, no visibility) and from the live wire (no per-vehicle points), so
//!   it cannot be an [`ObjectView`].
//! - `invs_msgs::TruthObject`: the `#[repr(C)]` shared-memory record of the live world (world
//!   frame, region and seen masks for every vehicle at once).
//!
//! (`invs_learning::kd::TruthView` is the perfect-FL teacher's input: own points and fleet
//! visibility, from an [`ObjectView`] offline or from the wire's teacher list live; learning
//! sits beside this crate, not above it.)

use invs_geometry::{Box3d, Pose};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Points an intelligent vehicle's cloud must have on an object for that vehicle to "see" it
/// (labels, the fleet's visibility, the evaluation's truth rule).
pub const MIN_POINTS_SEEN: u32 = 5;

/// Most intelligent vehicles a [`Viewers`] set can name.
pub const MAX_VIEWERS: u32 = 32;

/// Body type of a vehicle; each has its own dimensions and shape. All are labelled `Car`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VehicleKind {
    Sedan,
    Suv,
    Van,
    Truck,
}

impl VehicleKind {
    pub const ALL: [VehicleKind; 4] = [
        VehicleKind::Sedan,
        VehicleKind::Suv,
        VehicleKind::Van,
        VehicleKind::Truck,
    ];

    /// The name in files (as serialized).
    pub fn name(self) -> &'static str {
        match self {
            VehicleKind::Sedan => "sedan",
            VehicleKind::Suv => "suv",
            VehicleKind::Van => "van",
            VehicleKind::Truck => "truck",
        }
    }
}

/// One object of the world in the world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldObject {
    /// Stable id for the whole scenario (intelligent vehicles are objects too).
    pub id: u32,
    pub kind: VehicleKind,
    /// Tight box around the whole shape, world frame, geometric centre.
    pub world_box: Box3d,
    /// `Some(k)` when this object is intelligent vehicle k (0-based index among the K).
    pub intelligent_index: Option<u32>,
    /// Speed along the heading (m/s).
    pub speed_mps: f32,
}

/// `DIR/world/<frame>.json`: every object in the world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct WorldFrameTruth {
    pub frame: u32,
    pub time_s: f64,
    pub objects: Vec<WorldObject>,
}

impl WorldFrameTruth {
    /// Object `id`'s box in the frame of a vehicle at `world_from_vehicle`; `None` when the id
    /// is not in this frame.
    pub fn box_in(&self, id: u32, world_from_vehicle: &Pose) -> Option<Box3d> {
        let vehicle_from_world = world_from_vehicle.inverse();
        self.objects
            .iter()
            .find(|o| o.id == id)
            .map(|o| vehicle_from_world.transform_box(&o.world_box))
    }

    /// The body of the intelligent vehicle `meta` describes, in its own (true) frame. A vehicle
    /// is always on the map; if it were not, a zero box (which overlaps nothing) stands in.
    pub fn ego_box(&self, meta: &VehicleFrameMeta) -> Box3d {
        self.box_in(meta.object_id, &meta.world_from_vehicle)
            .unwrap_or_else(zero_box)
    }
}

/// A box of zero size at the origin: overlaps nothing.
pub fn zero_box() -> Box3d {
    Box3d::new(Default::default(), Default::default(), 0.0)
}

/// The intelligent vehicles (0-based indices) whose own cloud has at least
/// [`MIN_POINTS_SEEN`] points on an object: a bit set (bit q = vehicle q), written in JSON as
/// the sorted list of indices (`"seen_by": [0, 3]`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct Viewers(u32);

impl Viewers {
    pub const NONE: Viewers = Viewers(0);

    /// The set of the vehicles whose bits are set in `mask`.
    pub const fn from_mask(mask: u32) -> Self {
        Viewers(mask)
    }

    /// Bit q set = vehicle q sees the object.
    pub const fn mask(self) -> u32 {
        self.0
    }

    pub const fn is_empty(self) -> bool {
        self.0 == 0
    }

    pub const fn len(self) -> usize {
        self.0.count_ones() as usize
    }

    pub fn contains(&self, vehicle: &u32) -> bool {
        *vehicle < MAX_VIEWERS && self.0 & (1 << vehicle) != 0
    }

    /// The vehicle indices, ascending.
    pub fn iter(self) -> impl Iterator<Item = u32> {
        (0..MAX_VIEWERS).filter(move |q| self.0 & (1 << q) != 0)
    }
}

impl FromIterator<u32> for Viewers {
    /// Indices ≥ [`MAX_VIEWERS`] are dropped.
    fn from_iter<I: IntoIterator<Item = u32>>(it: I) -> Self {
        Viewers(
            it.into_iter()
                .filter(|&q| q < MAX_VIEWERS)
                .fold(0, |m, q| m | (1 << q)),
        )
    }
}

impl Serialize for Viewers {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.iter())
    }
}

impl<'de> Deserialize<'de> for Viewers {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Vec::<u32>::deserialize(d)?;
        if let Some(q) = v.iter().find(|&&q| q >= MAX_VIEWERS) {
            return Err(serde::de::Error::custom(format!(
                "seen_by names vehicle {q}; at most {MAX_VIEWERS} intelligent vehicles"
            )));
        }
        Ok(v.into_iter().collect())
    }
}

/// One object as intelligent vehicle k sees it in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ObjectView {
    pub id: u32,
    pub kind: VehicleKind,
    /// The object's box in this vehicle's (true) frame: x forward, y left, z up, LiDAR origin.
    pub vehicle_box: Box3d,
    /// Points of this vehicle's cloud that hit the object.
    pub points: u32,
    /// Points the object would get from this LiDAR with no occluders (cast alone).
    pub points_unoccluded: u32,
    /// BEV distance from the LiDAR to the box centre (m).
    pub distance_m: f32,
    /// `points / points_unoccluded` (0 when the latter is 0).
    pub visibility: f32,
    /// The intelligent vehicles whose own cloud has ≥ [`MIN_POINTS_SEEN`] points on it.
    pub seen_by: Viewers,
}

impl ObjectView {
    /// The view with its derived fields (`distance_m`, `visibility`) computed from the box and
    /// the point counts.
    pub fn new(
        id: u32,
        kind: VehicleKind,
        vehicle_box: Box3d,
        points: u32,
        points_unoccluded: u32,
        seen_by: Viewers,
    ) -> Self {
        ObjectView {
            id,
            kind,
            vehicle_box,
            points,
            points_unoccluded,
            distance_m: vehicle_box.center_m.truncate().length(),
            visibility: if points_unoccluded == 0 {
                0.0
            } else {
                (points as f32 / points_unoccluded as f32).min(1.0)
            },
            seen_by,
        }
    }

    /// Some intelligent vehicle of the fleet sees it (the evaluation's "counts as truth").
    pub fn fleet_seen(&self) -> bool {
        !self.seen_by.is_empty()
    }
}

/// `DIR/vehicle_<k>/meta/<frame>.json`: pose and truth of every object in the detection region.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VehicleFrameMeta {
    pub frame: u32,
    /// 0-based index among the intelligent vehicles.
    pub vehicle_index: u32,
    /// The object id of this vehicle in [`WorldFrameTruth`].
    pub object_id: u32,
    /// True pose of the LiDAR in the world.
    pub world_from_vehicle: Pose,
    /// Pose the vehicle reports (with the configured GPS noise; equal to the truth without it).
    pub reported_world_from_vehicle: Pose,
    /// Every other object whose centre lies in this vehicle's detection region, seen or not.
    pub objects: Vec<ObjectView>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn kind_names_are_the_serialized_names() {
        for k in VehicleKind::ALL {
            assert_eq!(
                serde_json::to_string(&k).unwrap(),
                format!("\"{}\"", k.name())
            );
        }
    }

    #[test]
    fn viewers_are_a_sorted_list_in_json() {
        let v: Viewers = [3, 0, 31].into_iter().collect();
        assert_eq!((v.len(), v.mask()), (3, 1 | 8 | (1 << 31)));
        assert!(v.contains(&3) && !v.contains(&1) && !v.contains(&40));
        assert_eq!(serde_json::to_string(&v).unwrap(), "[0,3,31]");
        let back: Viewers = serde_json::from_str("[31,3,0]").unwrap();
        assert_eq!(back, v);
        assert!(serde_json::from_str::<Viewers>("[32]").is_err());
        assert_eq!(serde_json::to_string(&Viewers::NONE).unwrap(), "[]");
    }

    #[test]
    fn view_derives_distance_and_visibility() {
        let b = Box3d::new(Vec3::new(3.0, 4.0, -1.0), Vec3::new(4.5, 1.8, 1.6), 0.0);
        let v = ObjectView::new(7, VehicleKind::Van, b, 30, 120, Viewers::from_mask(2));
        assert_eq!((v.distance_m, v.visibility), (5.0, 0.25));
        assert!(v.fleet_seen());
        let v = ObjectView::new(7, VehicleKind::Van, b, 0, 0, Viewers::NONE);
        assert_eq!(v.visibility, 0.0);
        assert!(!v.fleet_seen());
    }

    #[test]
    fn ego_box_is_the_vehicle_in_its_own_frame() {
        let pose = Pose::new(10.0, 5.0, 2.5, std::f64::consts::FRAC_PI_2);
        let world = WorldFrameTruth {
            frame: 0,
            time_s: 0.0,
            objects: vec![WorldObject {
                id: 4,
                kind: VehicleKind::Sedan,
                world_box: Box3d::new(Vec3::new(10.0, 5.0, 0.8), Vec3::new(4.5, 1.8, 1.6), 1.0),
                intelligent_index: Some(0),
                speed_mps: 3.0,
            }],
        };
        let meta = VehicleFrameMeta {
            frame: 0,
            vehicle_index: 0,
            object_id: 4,
            world_from_vehicle: pose,
            reported_world_from_vehicle: pose,
            objects: Vec::new(),
        };
        let ego = world.ego_box(&meta);
        assert!(ego.center_m.truncate().length() < 1e-5, "{ego:?}");
        assert!((ego.center_m.z - (0.8 - 2.5)).abs() < 1e-5);
        let other = VehicleFrameMeta {
            object_id: 9,
            ..meta
        };
        assert_eq!(world.ego_box(&other), zero_box());
    }
}
