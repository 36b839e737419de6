//! Exact ground truth, as the simulator knows it. These types are the contract between the
//! simulator (which fills them), the KITTI/JSON export, the evaluation bins and the live edge.

use invs_geometry::{Box3d, Pose};
use serde::{Deserialize, Serialize};

/// Body type of a vehicle; each has its own dimensions and shape. All are labelled `Car`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VehicleKind {
    Sedan,
    Suv,
    Van,
    Truck,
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

/// One object as intelligent vehicle k sees it in one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// 0-based indices of the intelligent vehicles whose own cloud has ≥ 5 points on it.
    pub seen_by: Vec<u32>,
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
