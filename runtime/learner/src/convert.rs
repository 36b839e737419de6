//! Wire messages (invs-msgs) ↔ geometry types: the one place both sides of the wire convert.
//! Not KITTI's box conversions (invs-kitti's `convert`: LiDAR ↔ camera frame).

use invs_geometry::{Detection, Pose};
use invs_msgs::{MapObject, ObjectMsg, PoseMsg, TruthObject};

pub fn pose_to_msg(p: &Pose) -> PoseMsg {
    PoseMsg {
        x_m: p.x_m,
        y_m: p.y_m,
        z_m: p.z_m,
        yaw_rad: p.yaw_rad,
    }
}

pub fn pose_from_msg(p: &PoseMsg) -> Pose {
    Pose::new(p.x_m, p.y_m, p.z_m, p.yaw_rad)
}

pub fn detection_to_msg(d: &Detection, id: u32) -> ObjectMsg {
    let b = &d.bbox;
    ObjectMsg {
        center_m: b.center_m.to_array(),
        size_m: b.size_m.to_array(),
        yaw_rad: b.yaw_rad,
        score: d.score,
        id,
        _reserved: 0,
    }
}

pub fn detection_from_msg(o: &ObjectMsg) -> Detection {
    Detection::new(
        invs_geometry::Box3d::new(o.center_m.into(), o.size_m.into(), o.yaw_rad),
        o.score,
    )
}

pub fn detection_from_map(o: &MapObject) -> Detection {
    Detection::new(
        invs_geometry::Box3d::new(o.center_m.into(), o.size_m.into(), o.yaw_rad),
        o.score,
    )
}

pub fn box_from_truth(o: &TruthObject) -> invs_geometry::Box3d {
    invs_geometry::Box3d::new(o.center_m.into(), o.size_m.into(), o.yaw_rad)
}
