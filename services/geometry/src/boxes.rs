use glam::Vec3;
use serde::{Deserialize, Serialize};

/// An oriented box: geometric centre, size (length along the heading, width, height), yaw about z.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Box3d {
    /// Geometric centre (m).
    pub center_m: Vec3,
    /// Length (along the heading), width, height (m); all > 0 for a valid box.
    pub size_m: Vec3,
    /// Heading about +z (rad), length axis = (cos yaw, sin yaw).
    pub yaw_rad: f32,
}

/// Corners of a `l × w` rectangle at (cx, cy) turned by `yaw`, counter-clockwise from front-left.
pub fn rectangle_corners(cx: f32, cy: f32, l: f32, w: f32, yaw: f32) -> [[f32; 2]; 4] {
    let (s, c) = yaw.sin_cos();
    let (hl, hw) = (0.5 * l, 0.5 * w);
    let local = [[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]];
    local.map(|[x, y]| [cx + c * x - s * y, cy + s * x + c * y])
}

/// Why a box or detection is unusable. `Copy` so hot paths can count it without allocating.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BoxError {
    #[error("a box field is NaN or infinite")]
    NonFinite,
    #[error("a box size is not positive")]
    NonPositiveSize,
    #[error("a box size exceeds the allowed maximum")]
    SizeTooLarge,
    #[error("a box centre lies outside the allowed region")]
    CenterOutOfRange,
    #[error("score is outside (0, 1)")]
    ScoreOutOfRange,
}

impl Box3d {
    pub fn new(center_m: Vec3, size_m: Vec3, yaw_rad: f32) -> Self {
        Self {
            center_m,
            size_m,
            yaw_rad,
        }
    }

    /// Checks finiteness, positive size, size ≤ `max_size_m` and |centre| ≤ `max_abs_coord_m`.
    pub fn validate(&self, max_size_m: f32, max_abs_coord_m: f32) -> Result<(), BoxError> {
        let all = [
            self.center_m.x,
            self.center_m.y,
            self.center_m.z,
            self.size_m.x,
            self.size_m.y,
            self.size_m.z,
            self.yaw_rad,
        ];
        if all.iter().any(|v| !v.is_finite()) {
            return Err(BoxError::NonFinite);
        }
        if self.size_m.min_element() <= 0.0 {
            return Err(BoxError::NonPositiveSize);
        }
        if self.size_m.max_element() > max_size_m {
            return Err(BoxError::SizeTooLarge);
        }
        if self.center_m.abs().max_element() > max_abs_coord_m {
            return Err(BoxError::CenterOutOfRange);
        }
        Ok(())
    }

    /// BEV corners, counter-clockwise, starting at front-left.
    pub fn bev_corners(&self) -> [[f32; 2]; 4] {
        rectangle_corners(
            self.center_m.x,
            self.center_m.y,
            self.size_m.x,
            self.size_m.y,
            self.yaw_rad,
        )
    }

    /// Bottom and top z (m).
    pub fn z_range_m(&self) -> (f32, f32) {
        let h = 0.5 * self.size_m.z;
        (self.center_m.z - h, self.center_m.z + h)
    }

    pub fn volume_m3(&self) -> f32 {
        self.size_m.x * self.size_m.y * self.size_m.z
    }

    /// Whether `p` lies inside the box grown by `margin_m` on every side.
    pub fn contains_point(&self, p: Vec3, margin_m: f32) -> bool {
        let d = p - self.center_m;
        let (s, c) = self.yaw_rad.sin_cos();
        let lx = c * d.x + s * d.y;
        let ly = -s * d.x + c * d.y;
        lx.abs() <= 0.5 * self.size_m.x + margin_m
            && ly.abs() <= 0.5 * self.size_m.y + margin_m
            && d.z.abs() <= 0.5 * self.size_m.z + margin_m
    }

    /// Eight corners in 3D: bottom four (CCW from front-left), then the top four.
    pub fn corners(&self) -> [Vec3; 8] {
        let bev = self.bev_corners();
        let (z0, z1) = self.z_range_m();
        let mut out = [Vec3::ZERO; 8];
        for i in 0..4 {
            out[i] = Vec3::new(bev[i][0], bev[i][1], z0);
            out[i + 4] = Vec3::new(bev[i][0], bev[i][1], z1);
        }
        out
    }
}

/// A detected (or fused) object: box plus confidence in (0, 1).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection {
    pub bbox: Box3d,
    /// Confidence in (0, 1) (the sigmoid of the detector's logit).
    pub score: f32,
}

impl Detection {
    pub fn new(bbox: Box3d, score: f32) -> Self {
        Self { bbox, score }
    }

    /// [`Box3d::validate`] plus `0 < score < 1`… inclusive of 1.0 for a teacher's certain labels.
    pub fn validate(&self, max_size_m: f32, max_abs_coord_m: f32) -> Result<(), BoxError> {
        self.bbox.validate(max_size_m, max_abs_coord_m)?;
        if !self.score.is_finite() || self.score <= 0.0 || self.score > 1.0 {
            return Err(BoxError::ScoreOutOfRange);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_rejects_bad_boxes() {
        let ok = Box3d::new(Vec3::new(1.0, 2.0, 0.5), Vec3::new(4.0, 2.0, 1.5), 0.3);
        assert!(ok.validate(30.0, 1e4).is_ok());
        let mut b = ok;
        b.center_m.x = f32::NAN;
        assert_eq!(b.validate(30.0, 1e4), Err(BoxError::NonFinite));
        let mut b = ok;
        b.size_m.y = 0.0;
        assert_eq!(b.validate(30.0, 1e4), Err(BoxError::NonPositiveSize));
        let mut b = ok;
        b.size_m.x = 100.0;
        assert_eq!(b.validate(30.0, 1e4), Err(BoxError::SizeTooLarge));
        let mut b = ok;
        b.center_m.y = 2e4;
        assert_eq!(b.validate(30.0, 1e4), Err(BoxError::CenterOutOfRange));
        let d = Detection::new(ok, 1.5);
        assert_eq!(d.validate(30.0, 1e4), Err(BoxError::ScoreOutOfRange));
    }

    #[test]
    fn contains_point_respects_yaw() {
        let b = Box3d::new(
            Vec3::ZERO,
            Vec3::new(4.0, 2.0, 2.0),
            std::f32::consts::FRAC_PI_2,
        );
        assert!(b.contains_point(Vec3::new(0.0, 1.9, 0.0), 0.0));
        assert!(!b.contains_point(Vec3::new(1.9, 0.0, 0.0), 0.0));
    }
}
