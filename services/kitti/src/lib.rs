//! KITTI 3D-object formats (Geiger et al., 2012), as read and written by the devkit and by
//! OpenPCDet-style tools:
//!
//! - [`label`]: `label_2/*.txt` lines `type trunc occ alpha x1 y1 x2 y2 h w l x y z ry [score]`;
//! - [`calib`]: `calib/*.txt` (P0..P3, R0_rect, Tr_velo_to_cam, Tr_imu_to_velo) and the virtual
//!   camera of the INVS simulator ([`Calib::virtual_camera`]);
//! - [`velodyne`]: `velodyne/*.bin` clouds of float32 x, y, z, intensity;
//! - [`convert`]: LiDAR-frame [`invs_geometry::Box3d`] (geometric centre, x fwd, y left, z up)
//!   ↔ KITTI camera box (bottom centre in the rectified camera frame, y down,
//!   `ry = −yaw − π/2`), and projection to a clipped 2D box with `alpha`.

pub mod calib;
pub mod convert;
pub mod label;
pub mod velodyne;

pub use calib::{
    Calib, VIRTUAL_CX_PX, VIRTUAL_CY_PX, VIRTUAL_FOCAL_PX, VIRTUAL_IMAGE_HEIGHT_PX,
    VIRTUAL_IMAGE_WIDTH_PX,
};
pub use convert::{
    CameraBox, ImageBox, alpha_from_location, box_from_camera, camera_from_box, label_from_box,
    project_box,
};
pub use label::{
    KittiLabel, format_labels, parse_label_line, parse_labels, read_labels, write_labels,
};
pub use velodyne::{
    parse_velodyne, read_velodyne, read_velodyne_into, velodyne_bytes, write_velodyne,
};

use std::path::PathBuf;

/// Everything that can go wrong reading or writing KITTI files. Parse errors name the file
/// (or the caller's `origin` string) and the 1-based line.
#[derive(Debug, thiserror::Error)]
pub enum KittiError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{origin}:{line}: {message}")]
    Parse {
        origin: String,
        line: usize,
        message: String,
    },
    #[error("{origin}: velodyne data is {len} bytes, not a multiple of 16 (4 × float32 per point)")]
    VelodyneLength { origin: String, len: usize },
}

impl KittiError {
    pub(crate) fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        KittiError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}
