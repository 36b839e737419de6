//! LiDAR-frame boxes ↔ KITTI camera boxes, and projection into the image.
//! Not the wire conversions (invs-learner's `convert`: invs-msgs ↔ geometry types).
//!
//! Conventions (the devkit's and OpenPCDet's `boxes3d_kitti_camera_to_lidar`):
//! - a LiDAR box has its geometric centre, size (l, w, h) and yaw about +z (x fwd, y left, z up);
//! - a KITTI box has its *bottom* centre in the rectified camera frame (x right, y down,
//!   z forward), dimensions (h, w, l) and `ry` about the camera's y axis, the length axis being
//!   (cos ry, 0, −sin ry);
//! - the bottom centre is taken along the LiDAR's z axis and mapped through the calibration;
//!   `ry = −yaw − π/2`. For the simulator's virtual camera (a pure axis permutation) this is exact;
//!   for a real calibration (a camera tilted by a fraction of a degree) it is the convention every
//!   KITTI tool uses, so results agree with theirs.

use crate::{Calib, KittiLabel};
use glam::Vec3;
use invs_geometry::{Box3d, wrap_angle_rad};
use nalgebra::{Matrix4, Vector3, Vector4};
use std::f64::consts::FRAC_PI_2;

/// A box in KITTI's camera convention.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraBox {
    /// Bottom centre in the rectified camera frame (m).
    pub location_cam_m: Vec3,
    /// Height, width, length (m).
    pub dimensions_hwl_m: [f32; 3],
    /// Rotation about the camera's y axis (rad), in (−π, π].
    pub rotation_y_rad: f32,
}

/// A box's footprint in the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageBox {
    /// Left, top, right, bottom (px), clipped to the image.
    pub bbox_px: [f32; 4],
    /// Fraction of the unclipped 2D box's area outside the image, 0 ..= 1.
    pub truncated: f32,
}

fn apply(m: &Matrix4<f64>, p: Vec3) -> Vector3<f64> {
    let q = m * Vector4::new(p.x as f64, p.y as f64, p.z as f64, 1.0);
    Vector3::new(q.x, q.y, q.z)
}

/// LiDAR-frame box → KITTI camera box.
pub fn camera_from_box(b: &Box3d, calib: &Calib) -> CameraBox {
    let bottom_velo = b.center_m - Vec3::new(0.0, 0.0, 0.5 * b.size_m.z);
    let loc = apply(&calib.rect_from_velo(), bottom_velo);
    CameraBox {
        location_cam_m: Vec3::new(loc.x as f32, loc.y as f32, loc.z as f32),
        dimensions_hwl_m: [b.size_m.z, b.size_m.y, b.size_m.x],
        rotation_y_rad: wrap_angle_rad(-(b.yaw_rad as f64) - FRAC_PI_2) as f32,
    }
}

/// KITTI camera box → LiDAR-frame box. `None` if the calibration cannot be inverted.
pub fn box_from_camera(c: &CameraBox, calib: &Calib) -> Option<Box3d> {
    let velo_from_rect = calib.velo_from_rect()?;
    let [h, w, l] = c.dimensions_hwl_m;
    let bottom = apply(&velo_from_rect, c.location_cam_m);
    Some(Box3d {
        center_m: Vec3::new(
            bottom.x as f32,
            bottom.y as f32,
            (bottom.z + 0.5 * h as f64) as f32,
        ),
        size_m: Vec3::new(l, w, h),
        yaw_rad: wrap_angle_rad(-(c.rotation_y_rad as f64) - FRAC_PI_2) as f32,
    })
}

/// KITTI's observation angle: `ry − atan2(x, z)` of the box's location, in (−π, π].
pub fn alpha_from_location(location_cam_m: Vec3, rotation_y_rad: f32) -> f32 {
    let ray = (location_cam_m.x as f64).atan2(location_cam_m.z as f64);
    wrap_angle_rad(rotation_y_rad as f64 - ray) as f32
}

/// Depth below which a point counts as behind the camera when projecting (m).
const NEAR_M: f64 = 0.1;

/// Projects a LiDAR-frame box into image_2 (through `P2`): the 2D box of its eight corners,
/// with edges that cross behind the camera cut at a near plane, clipped to the
/// `width_px × height_px` image (pixel centres 0 ..= size − 1, as the devkit's labels).
/// `None` when no part of the box is in front of the camera or inside the image.
pub fn project_box(b: &Box3d, calib: &Calib, width_px: u32, height_px: u32) -> Option<ImageBox> {
    let rect_from_velo = calib.rect_from_velo();
    let corners = b.corners().map(|c| apply(&rect_from_velo, c));
    const EDGES: [(usize, usize); 12] = [
        (0, 1),
        (1, 2),
        (2, 3),
        (3, 0),
        (4, 5),
        (5, 6),
        (6, 7),
        (7, 4),
        (0, 4),
        (1, 5),
        (2, 6),
        (3, 7),
    ];
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    let mut any = false;
    let mut add = |p: Vector3<f64>| {
        if let Some([u, v]) = calib.project_rect(p) {
            x0 = x0.min(u);
            y0 = y0.min(v);
            x1 = x1.max(u);
            y1 = y1.max(v);
            any = true;
        }
    };
    for c in &corners {
        if c.z > NEAR_M {
            add(*c);
        }
    }
    for (i, j) in EDGES {
        let (a, bb) = (corners[i], corners[j]);
        if (a.z > NEAR_M) != (bb.z > NEAR_M) {
            let t = (NEAR_M - a.z) / (bb.z - a.z);
            add(a + (bb - a) * t);
        }
    }
    if !any {
        return None;
    }
    let (wmax, hmax) = (
        (width_px as f64 - 1.0).max(0.0),
        (height_px as f64 - 1.0).max(0.0),
    );
    let (cx0, cy0) = (x0.clamp(0.0, wmax), y0.clamp(0.0, hmax));
    let (cx1, cy1) = (x1.clamp(0.0, wmax), y1.clamp(0.0, hmax));
    if cx1 <= cx0 || cy1 <= cy0 {
        return None;
    }
    let full = (x1 - x0) * (y1 - y0);
    let clipped = (cx1 - cx0) * (cy1 - cy0);
    let truncated = if full > 0.0 {
        (1.0 - clipped / full).clamp(0.0, 1.0)
    } else {
        0.0
    };
    Some(ImageBox {
        bbox_px: [cx0 as f32, cy0 as f32, cx1 as f32, cy1 as f32],
        truncated: truncated as f32,
    })
}

/// A KITTI label line for a LiDAR-frame box: class `Car`, the projected 2D box and truncation,
/// `occluded` 0 (callers that know the visibility set it), `alpha`, and `score` if given.
/// A box that does not reach the image gets the 2D box `[0, 0, 0, 0]` and truncation 1.
pub fn label_from_box(
    b: &Box3d,
    score: Option<f32>,
    calib: &Calib,
    width_px: u32,
    height_px: u32,
) -> KittiLabel {
    let cam = camera_from_box(b, calib);
    let img = project_box(b, calib, width_px, height_px);
    let (bbox_px, truncated) = match img {
        Some(i) => (i.bbox_px, i.truncated),
        None => ([0.0; 4], 1.0),
    };
    KittiLabel {
        kind: "Car".to_string(),
        truncated,
        occluded: 0,
        alpha_rad: alpha_from_location(cam.location_cam_m, cam.rotation_y_rad),
        bbox_px,
        dimensions_hwl_m: cam.dimensions_hwl_m,
        location_cam_m: cam.location_cam_m.to_array(),
        rotation_y_rad: cam.rotation_y_rad,
        score,
    }
}

impl KittiLabel {
    /// The label's 3D box in KITTI's camera convention.
    pub fn camera_box(&self) -> CameraBox {
        CameraBox {
            location_cam_m: Vec3::from_array(self.location_cam_m),
            dimensions_hwl_m: self.dimensions_hwl_m,
            rotation_y_rad: self.rotation_y_rad,
        }
    }

    /// The label's box in the LiDAR frame (`None` if the calibration cannot be inverted).
    pub fn to_lidar_box(&self, calib: &Calib) -> Option<Box3d> {
        box_from_camera(&self.camera_box(), calib)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f32::consts::PI;

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn virtual_camera_conversion_matches_the_documented_formulas() {
        let c = Calib::virtual_camera();
        let b = Box3d::new(Vec3::new(10.0, 3.0, -1.0), Vec3::new(4.0, 1.8, 1.5), 0.3);
        let cb = camera_from_box(&b, &c);
        // x_cam = −y, y_cam = −(z − h/2), z_cam = x
        assert_eq!(cb.location_cam_m, Vec3::new(-3.0, 1.75, 10.0));
        assert_eq!(cb.dimensions_hwl_m, [1.5, 1.8, 4.0]);
        assert!(close(cb.rotation_y_rad, -0.3 - PI / 2.0, 1e-6));
        // Length axis (cos ry, −sin ry) in camera x–z equals the LiDAR heading mapped to camera.
        let (s, co) = cb.rotation_y_rad.sin_cos();
        let heading_cam = [-(0.3f32.sin()), 0.3f32.cos()]; // (x_cam, z_cam) of (cos yaw, sin yaw, 0)
        assert!(close(co, heading_cam[0], 1e-6) && close(-s, heading_cam[1], 1e-6));
    }

    proptest! {
        #[test]
        fn round_trip_through_virtual_camera(
            x in -80.0f32..80.0, y in -80.0f32..80.0, z in -3.0f32..3.0,
            l in 0.5f32..20.0, w in 0.5f32..4.0, h in 0.5f32..5.0, yaw in -PI..PI,
        ) {
            let c = Calib::virtual_camera();
            let b = Box3d::new(Vec3::new(x, y, z), Vec3::new(l, w, h), yaw);
            let back = box_from_camera(&camera_from_box(&b, &c), &c).unwrap();
            prop_assert!((back.center_m - b.center_m).abs().max_element() < 1e-4);
            prop_assert!((back.size_m - b.size_m).abs().max_element() < 1e-6);
            let dyaw = invs_geometry::wrap_angle_rad_f32(back.yaw_rad - b.yaw_rad);
            prop_assert!(dyaw.abs() < 1e-5);
            // And through the text of a label line.
            let line = label_from_box(&b, Some(0.5), &c, 1242, 375).to_line();
            let parsed = crate::parse_label_line(&line).unwrap();
            let back = parsed.to_lidar_box(&c).unwrap();
            prop_assert!((back.center_m - b.center_m).abs().max_element() < 1e-4);
        }
    }

    #[test]
    fn projection_clips_and_measures_truncation() {
        let c = Calib::virtual_camera();
        let ahead = Box3d::new(Vec3::new(20.0, 0.0, 0.0), Vec3::new(4.0, 2.0, 1.5), 0.0);
        let img = project_box(&ahead, &c, 1242, 375).unwrap();
        assert_eq!(img.truncated, 0.0);
        // Centred horizontally: the box spans y ∈ [−1, 1] → symmetric about cx.
        assert!(close(img.bbox_px[0] + img.bbox_px[2], 2.0 * 621.0, 1e-3));
        // Near plane at x = 18 m (front face) gives the widest extent: f·1/18.
        assert!(close(img.bbox_px[2] - 621.0, 621.0 / 18.0, 1e-2));
        let behind = Box3d::new(Vec3::new(-20.0, 0.0, 0.0), Vec3::new(4.0, 2.0, 1.5), 0.0);
        assert!(project_box(&behind, &c, 1242, 375).is_none());
        // Half outside the right edge (camera x > 0 is lidar y < 0).
        let edge = Box3d::new(Vec3::new(10.0, -10.0, 0.0), Vec3::new(4.0, 2.0, 1.5), 0.0);
        let img = project_box(&edge, &c, 1242, 375).unwrap();
        assert_eq!(img.bbox_px[2], 1241.0);
        assert!(
            img.truncated > 0.2 && img.truncated < 0.8,
            "{}",
            img.truncated
        );
        // Straddling the camera (corners behind it) still projects, heavily truncated.
        let side = Box3d::new(Vec3::new(0.5, -3.0, 0.0), Vec3::new(4.5, 2.0, 1.5), 0.0);
        let img = project_box(&side, &c, 1242, 375).unwrap();
        assert!(img.truncated > 0.5);
    }

    #[test]
    fn alpha_is_ry_minus_viewing_ray() {
        // An object straight ahead: alpha = ry.
        assert!(close(
            alpha_from_location(Vec3::new(0.0, 1.0, 10.0), 0.4),
            0.4,
            1e-6
        ));
        // 45° to the right: alpha = ry − π/4.
        assert!(close(
            alpha_from_location(Vec3::new(10.0, 1.0, 10.0), 0.4),
            0.4 - PI / 4.0,
            1e-6
        ));
    }
}
