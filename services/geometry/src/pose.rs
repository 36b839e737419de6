use crate::{Box3d, wrap_angle_rad};
use glam::Vec3;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A planar-yaw rigid pose in f64: translation (m) and yaw about +z (rad).
///
/// Named after what it maps: `world_from_vehicle.transform_point(p_vehicle) == p_world`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub yaw_rad: f64,
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        x_m: 0.0,
        y_m: 0.0,
        z_m: 0.0,
        yaw_rad: 0.0,
    };

    pub fn new(x_m: f64, y_m: f64, z_m: f64, yaw_rad: f64) -> Self {
        Self {
            x_m,
            y_m,
            z_m,
            yaw_rad,
        }
    }

    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite()
            && self.y_m.is_finite()
            && self.z_m.is_finite()
            && self.yaw_rad.is_finite()
    }

    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.x_m, self.y_m, self.z_m),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_rad),
        )
    }

    /// The inverse map (`vehicle_from_world` for a `world_from_vehicle`).
    pub fn inverse(&self) -> Pose {
        let (s, c) = self.yaw_rad.sin_cos();
        Pose {
            x_m: -(c * self.x_m + s * self.y_m),
            y_m: -(-s * self.x_m + c * self.y_m),
            z_m: -self.z_m,
            yaw_rad: wrap_angle_rad(-self.yaw_rad),
        }
    }

    /// `a_from_c = a_from_b.compose(&b_from_c)`.
    pub fn compose(&self, b_from_c: &Pose) -> Pose {
        let (s, c) = self.yaw_rad.sin_cos();
        Pose {
            x_m: self.x_m + c * b_from_c.x_m - s * b_from_c.y_m,
            y_m: self.y_m + s * b_from_c.x_m + c * b_from_c.y_m,
            z_m: self.z_m + b_from_c.z_m,
            yaw_rad: wrap_angle_rad(self.yaw_rad + b_from_c.yaw_rad),
        }
    }

    /// Maps a point given in f64.
    pub fn transform_point_f64(&self, p: [f64; 3]) -> [f64; 3] {
        let (s, c) = self.yaw_rad.sin_cos();
        [
            self.x_m + c * p[0] - s * p[1],
            self.y_m + s * p[0] + c * p[1],
            self.z_m + p[2],
        ]
    }

    /// Maps an f32 point (computed in f64 so large world coordinates keep their precision).
    pub fn transform_point(&self, p: Vec3) -> Vec3 {
        let q = self.transform_point_f64([p.x as f64, p.y as f64, p.z as f64]);
        Vec3::new(q[0] as f32, q[1] as f32, q[2] as f32)
    }

    /// Maps a box: centre moved, yaw turned, size kept.
    pub fn transform_box(&self, b: &Box3d) -> Box3d {
        Box3d {
            center_m: self.transform_point(b.center_m),
            size_m: b.size_m,
            yaw_rad: wrap_angle_rad(b.yaw_rad as f64 + self.yaw_rad) as f32,
        }
    }

    /// The same map through nalgebra, for callers that work in `Point3<f64>`.
    pub fn transform_point3(&self, p: &Point3<f64>) -> Point3<f64> {
        self.to_isometry() * p
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_and_compose_round_trip() {
        let a = Pose::new(10.0, -3.0, 1.5, 0.7);
        let id = a.compose(&a.inverse());
        assert!(id.x_m.abs() < 1e-12 && id.y_m.abs() < 1e-12 && id.yaw_rad.abs() < 1e-12);
        let p = [1.0, 2.0, 3.0];
        let q = a.transform_point_f64(p);
        let r = a.inverse().transform_point_f64(q);
        for i in 0..3 {
            assert!((p[i] - r[i]).abs() < 1e-12);
        }
        let n = a.transform_point3(&Point3::new(1.0, 2.0, 3.0));
        assert!((n.x - q[0]).abs() < 1e-12 && (n.y - q[1]).abs() < 1e-12);
    }
}
