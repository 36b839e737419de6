//! `calib/*.txt`: the camera projections P0..P3 (3×4), the rectifying rotation R0_rect (3×3),
//! and the rigid maps Tr_velo_to_cam and Tr_imu_to_velo (3×4), each a line `KEY: v v v …`
//! of row-major values.
//!
//! Frames: *velo* is the LiDAR frame (x forward, y left, z up); *rect* is the rectified camera
//! frame of camera 0 (x right, y down, z forward), `p_rect = R0_rect · Tr_velo_to_cam · p_velo`;
//! image_2 pixels are `P2 · p_rect` (the labels' 2D boxes live in image_2).

use crate::KittiError;
use glam::Vec3;
use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3, Vector4};
use std::fmt::Write as _;
use std::path::Path;

/// Image width of the simulator's virtual camera (px).
pub const VIRTUAL_IMAGE_WIDTH_PX: u32 = 1242;
/// Image height of the simulator's virtual camera (px).
pub const VIRTUAL_IMAGE_HEIGHT_PX: u32 = 375;
/// Focal length of the virtual camera (px): 1242 / (2·tan 45°), a 90° horizontal field of view.
pub const VIRTUAL_FOCAL_PX: f64 = 621.0;
/// Principal point of the virtual camera (px).
pub const VIRTUAL_CX_PX: f64 = 621.0;
pub const VIRTUAL_CY_PX: f64 = 187.5;

/// KITTI's camera 0 is 1.65 m above the road (Geiger et al., IJRR 2013, the recording
/// platform); a calibration places the Velodyne relative to it.
pub const KITTI_CAMERA_HEIGHT_M: f64 = 1.65;

/// A KITTI calibration file.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// Projection matrices of cameras 0..3 (rectified frame → pixels).
    pub p: [Matrix3x4<f64>; 4],
    pub r0_rect: Matrix3<f64>,
    pub tr_velo_to_cam: Matrix3x4<f64>,
    pub tr_imu_to_velo: Matrix3x4<f64>,
}

fn to_hom(m: &Matrix3x4<f64>) -> Matrix4<f64> {
    let mut h = Matrix4::identity();
    h.fixed_view_mut::<3, 4>(0, 0).copy_from(m);
    h
}

impl Calib {
    /// The documented virtual camera of the INVS simulator: 1242×375 px, f = 621 px,
    /// (cx, cy) = (621, 187.5), placed at the LiDAR and looking along its +x; R0_rect = I;
    /// Tr_velo_to_cam is the pure axis permutation camera x = −y_lidar, y = −z_lidar,
    /// z = x_lidar; all four P are the same `K [I | 0]`; Tr_imu_to_velo = identity (no IMU).
    pub fn virtual_camera() -> Self {
        let (f, cx, cy) = (VIRTUAL_FOCAL_PX, VIRTUAL_CX_PX, VIRTUAL_CY_PX);
        #[rustfmt::skip]
        let k = Matrix3x4::new(
            f, 0.0, cx, 0.0,
            0.0, f, cy, 0.0,
            0.0, 0.0, 1.0, 0.0,
        );
        #[rustfmt::skip]
        let tr = Matrix3x4::new(
            0.0, -1.0, 0.0, 0.0,
            0.0, 0.0, -1.0, 0.0,
            1.0, 0.0, 0.0, 0.0,
        );
        Calib {
            p: [k; 4],
            r0_rect: Matrix3::identity(),
            tr_velo_to_cam: tr,
            tr_imu_to_velo: Matrix3x4::identity(),
        }
    }

    /// The Velodyne's height above the road for a calibration of KITTI's recording platform:
    /// the camera's height ([`KITTI_CAMERA_HEIGHT_M`]) minus the Velodyne origin's y in the
    /// camera frame (y points down). 1.726 m for the training split (KITTI states 1.73 m).
    /// Meaningless for the simulator's virtual camera, which sits at the LiDAR.
    pub fn kitti_velodyne_height_m(&self) -> f64 {
        KITTI_CAMERA_HEIGHT_M - self.tr_velo_to_cam[(1, 3)]
    }

    /// The 4×4 map LiDAR → rectified camera.
    pub fn rect_from_velo(&self) -> Matrix4<f64> {
        let mut r0 = Matrix4::identity();
        r0.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.r0_rect);
        r0 * to_hom(&self.tr_velo_to_cam)
    }

    /// The 4×4 map rectified camera → LiDAR (`None` if the calibration is singular).
    pub fn velo_from_rect(&self) -> Option<Matrix4<f64>> {
        self.rect_from_velo().try_inverse()
    }

    /// A LiDAR point in the rectified camera frame.
    pub fn rect_point_from_velo(&self, p_velo: Vec3) -> Vec3 {
        let q = self.rect_from_velo()
            * Vector4::new(p_velo.x as f64, p_velo.y as f64, p_velo.z as f64, 1.0);
        Vec3::new(q.x as f32, q.y as f32, q.z as f32)
    }

    /// Projects a rectified-camera point to image_2 pixels; `None` when it is not in front of
    /// the camera (depth ≤ 0).
    pub fn project_rect(&self, p_rect: Vector3<f64>) -> Option<[f64; 2]> {
        let q = self.p[2] * Vector4::new(p_rect.x, p_rect.y, p_rect.z, 1.0);
        if q.z <= 0.0 {
            return None;
        }
        Some([q.x / q.z, q.y / q.z])
    }

    /// Parses a calibration file's text. Keys may appear in any order; `R_rect` and
    /// `Tr_velo_cam`/`Tr_imu_velo` (the tracking benchmark's spelling) are accepted as aliases.
    /// Unknown keys are ignored (the raw-data files carry extra ones); missing P0..P3, R0_rect or
    /// Tr_velo_to_cam is an error; a missing Tr_imu_to_velo defaults to identity.
    pub fn parse(text: &str, origin: &str) -> Result<Self, KittiError> {
        let err = |line: usize, message: String| KittiError::Parse {
            origin: origin.to_string(),
            line,
            message,
        };
        let mut p: [Option<Matrix3x4<f64>>; 4] = [None; 4];
        let mut r0 = None;
        let mut tr = None;
        let mut imu = None;
        for (i, line) in text.lines().enumerate() {
            let line_no = i + 1;
            if line.trim().is_empty() {
                continue;
            }
            let Some((key, rest)) = line.split_once(':') else {
                return Err(err(
                    line_no,
                    format!("expected 'KEY: values', found '{line}'"),
                ));
            };
            let key = key.trim();
            let want = match key {
                "P0" | "P1" | "P2" | "P3" | "Tr_velo_to_cam" | "Tr_velo_cam" | "Tr_imu_to_velo"
                | "Tr_imu_velo" => 12,
                "R0_rect" | "R_rect" => 9,
                _ => continue,
            };
            let mut vals = Vec::with_capacity(12);
            for tok in rest.split_whitespace() {
                let v: f64 = tok
                    .parse()
                    .map_err(|_| err(line_no, format!("{key}: '{tok}' is not a number")))?;
                if !v.is_finite() {
                    return Err(err(line_no, format!("{key}: '{tok}' is not finite")));
                }
                vals.push(v);
            }
            if vals.len() != want {
                return Err(err(
                    line_no,
                    format!("{key}: expected {want} values, found {}", vals.len()),
                ));
            }
            match key {
                "R0_rect" | "R_rect" => r0 = Some(Matrix3::from_row_slice(&vals)),
                "Tr_velo_to_cam" | "Tr_velo_cam" => tr = Some(Matrix3x4::from_row_slice(&vals)),
                "Tr_imu_to_velo" | "Tr_imu_velo" => imu = Some(Matrix3x4::from_row_slice(&vals)),
                _ => {
                    let idx = (key.as_bytes()[1] - b'0') as usize;
                    p[idx] = Some(Matrix3x4::from_row_slice(&vals));
                }
            }
        }
        let missing = |what: &str| err(0, format!("missing {what}"));
        let mut pm = [Matrix3x4::zeros(); 4];
        for (i, m) in p.iter().enumerate() {
            pm[i] = m.ok_or_else(|| missing(&format!("P{i}")))?;
        }
        let calib = Calib {
            p: pm,
            r0_rect: r0.ok_or_else(|| missing("R0_rect"))?,
            tr_velo_to_cam: tr.ok_or_else(|| missing("Tr_velo_to_cam"))?,
            tr_imu_to_velo: imu.unwrap_or_else(Matrix3x4::identity),
        };
        if calib.velo_from_rect().is_none() {
            return Err(err(0, "R0_rect · Tr_velo_to_cam is singular".to_string()));
        }
        Ok(calib)
    }

    /// Reads and parses a calibration file.
    pub fn read(path: &Path) -> Result<Self, KittiError> {
        let text = std::fs::read_to_string(path).map_err(|e| KittiError::io(path, e))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// The file's text in the devkit's layout (`%.12e` values, one key per line).
    pub fn to_text(&self) -> String {
        let mut s = String::with_capacity(1200);
        let mut line = |key: &str, vals: &[f64]| {
            s.push_str(key);
            s.push(':');
            for v in vals {
                s.push(' ');
                push_sci(&mut s, *v);
            }
            s.push('\n');
        };
        let rows34 = |m: &Matrix3x4<f64>| -> Vec<f64> {
            (0..3)
                .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
                .collect()
        };
        for (i, p) in self.p.iter().enumerate() {
            line(&format!("P{i}"), &rows34(p));
        }
        let r0: Vec<f64> = (0..3)
            .flat_map(|r| (0..3).map(move |c| self.r0_rect[(r, c)]))
            .collect();
        line("R0_rect", &r0);
        line("Tr_velo_to_cam", &rows34(&self.tr_velo_to_cam));
        line("Tr_imu_to_velo", &rows34(&self.tr_imu_to_velo));
        s
    }

    /// Writes the file.
    pub fn write(&self, path: &Path) -> Result<(), KittiError> {
        std::fs::write(path, self.to_text()).map_err(|e| KittiError::io(path, e))
    }
}

/// `%.12e` as C prints it (`7.215377000000e+02`): Rust's `{:e}` omits the exponent's sign and
/// padding, which some readers of KITTI files do not expect.
fn push_sci(s: &mut String, v: f64) {
    let t = format!("{v:.12e}");
    let (mant, exp) = t.split_once('e').unwrap_or((&t, "0"));
    let e: i32 = exp.parse().unwrap_or(0);
    let sign = if e < 0 { '-' } else { '+' };
    let _ = write!(s, "{mant}e{sign}{:02}", e.abs());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn virtual_camera_is_the_documented_permutation() {
        let c = Calib::virtual_camera();
        // camera x = −y_lidar, y = −z_lidar, z = x_lidar
        let q = c.rect_point_from_velo(Vec3::new(10.0, 2.0, -1.0));
        assert_eq!(q, Vec3::new(-2.0, 1.0, 10.0));
        // A point straight ahead projects to the principal point.
        let px = c.project_rect(Vector3::new(0.0, 0.0, 5.0)).unwrap();
        assert_eq!(px, [621.0, 187.5]);
        // The 90° field of view ends at the image's edges.
        let px = c.project_rect(Vector3::new(5.0, 0.0, 5.0)).unwrap();
        assert_eq!(px[0], 1242.0);
    }

    #[test]
    fn text_round_trip_is_exact_and_c_formatted() {
        let c = Calib::virtual_camera();
        let t = c.to_text();
        assert!(
            t.starts_with("P0: 6.210000000000e+02 0.000000000000e+00"),
            "{t}"
        );
        assert_eq!(Calib::parse(&t, "x").unwrap(), c);
    }

    #[test]
    fn parse_errors_name_the_line_and_key() {
        let t = Calib::virtual_camera()
            .to_text()
            .replace("R0_rect: 1", "R0_rect: x");
        let e = Calib::parse(&t, "calib/1.txt").unwrap_err().to_string();
        assert!(
            e.starts_with("calib/1.txt:5:") && e.contains("R0_rect"),
            "{e}"
        );
        let t: String = Calib::virtual_camera()
            .to_text()
            .lines()
            .filter(|l| !l.starts_with("P2"))
            .map(|l| format!("{l}\n"))
            .collect();
        let e = Calib::parse(&t, "c").unwrap_err().to_string();
        assert!(e.contains("missing P2"), "{e}");
        let e = Calib::parse("P0: 1 2 3\n", "c").unwrap_err().to_string();
        assert!(e.contains("expected 12 values, found 3"), "{e}");
    }
}
