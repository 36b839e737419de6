//! Geometry shared by every INVS crate: oriented 3D boxes, detections, poses
//! (`world_from_vehicle`), rotated BEV / 3D IoU and rotated NMS.
//!
//! Conventions (DESIGN.md §4, §6): frames are right-handed, x forward, y left, z up; a box's
//! centre is its geometric centre; `yaw_rad` turns the box's length axis from +x towards +y.
//! Boxes and points are `f32` (glam); poses are `f64` (nalgebra).

mod boxes;
mod iou;
mod nms;
mod pose;

pub use boxes::{Box3d, BoxError, Detection, rectangle_corners};
pub use iou::{
    PreparedBox, bev_intersection_area, bev_intersection_area_parry, bev_iou, iou_3d,
    iou_3d_prepared, polygon_area,
};
pub use nms::{nms_bev, nms_bev_into};
pub use pose::Pose;

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap_angle_rad(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let mut r = a.rem_euclid(TAU);
    if r > PI {
        r -= TAU;
    }
    r
}

/// `f32` version of [`wrap_angle_rad`].
#[inline]
pub fn wrap_angle_rad_f32(a: f32) -> f32 {
    wrap_angle_rad(a as f64) as f32
}
