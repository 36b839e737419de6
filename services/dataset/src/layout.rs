//! The simulator's export layout, one folder per intelligent vehicle. The simulator writes
//! these paths and the `read` module reads them; nothing else spells them out.
//! Not a scenario's road layout (invs-sim's `layout`).
//!
//! ```text
//! DIR/vehicle_<k>/velodyne/<frame:06>.bin   float32 x, y, z, intensity (LiDAR frame)
//! DIR/vehicle_<k>/label_2/<frame:06>.txt    objects in the region with ≥ 5 points in k's own cloud
//! DIR/vehicle_<k>/calib/<frame:06>.txt      the virtual camera (invs_kitti::Calib::virtual_camera)
//! DIR/vehicle_<k>/meta/<frame:06>.json      VehicleFrameMeta: poses and truth of every object in the region
//! DIR/world/<frame:06>.json                 WorldFrameTruth: every object in the world frame
//! DIR/sensor.json                           SensorInfo: the LiDAR's height above the road
//! ```
//!
//! A plain KITTI folder (`DIR/{velodyne,label_2,calib}`) is one "sequence" of the same shape
//! without `meta/`.

use std::path::{Path, PathBuf};

pub const WORLD_DIR: &str = "world";
pub const VELODYNE_DIR: &str = "velodyne";
pub const LABEL_DIR: &str = "label_2";
pub const CALIB_DIR: &str = "calib";
pub const META_DIR: &str = "meta";
/// The export's sensor declaration (`read::SensorInfo`), beside the vehicle folders.
pub const SENSOR_FILE: &str = "sensor.json";
/// The folders of one vehicle's sequence.
pub const SEQUENCE_DIRS: [&str; 4] = [VELODYNE_DIR, LABEL_DIR, CALIB_DIR, META_DIR];
const VEHICLE_PREFIX: &str = "vehicle_";

/// A frame's file stem: `000123`.
pub fn frame_stem(frame: u32) -> String {
    format!("{frame:06}")
}

/// `DIR/vehicle_<k>`.
pub fn vehicle_dir(root: &Path, k: u32) -> PathBuf {
    root.join(format!("{VEHICLE_PREFIX}{k}"))
}

/// `k` of a folder named `vehicle_<k>`.
pub fn vehicle_of_dir_name(name: &str) -> Option<u32> {
    name.strip_prefix(VEHICLE_PREFIX)?.parse().ok()
}

/// `DIR/world/<stem>.json`.
pub fn world_path(root: &Path, stem: &str) -> PathBuf {
    root.join(WORLD_DIR).join(format!("{stem}.json"))
}

/// `SEQ/velodyne/<stem>.bin`.
pub fn velodyne_path(seq: &Path, stem: &str) -> PathBuf {
    seq.join(VELODYNE_DIR).join(format!("{stem}.bin"))
}

/// `SEQ/label_2/<stem>.txt`.
pub fn label_path(seq: &Path, stem: &str) -> PathBuf {
    seq.join(LABEL_DIR).join(format!("{stem}.txt"))
}

/// `SEQ/calib/<stem>.txt`.
pub fn calib_path(seq: &Path, stem: &str) -> PathBuf {
    seq.join(CALIB_DIR).join(format!("{stem}.txt"))
}

/// `SEQ/meta/<stem>.json`.
pub fn meta_path(seq: &Path, stem: &str) -> PathBuf {
    seq.join(META_DIR).join(format!("{stem}.json"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_follow_the_layout() {
        let root = Path::new("/x");
        assert_eq!(frame_stem(12), "000012");
        let v = vehicle_dir(root, 3);
        assert_eq!(v, Path::new("/x/vehicle_3"));
        assert_eq!(vehicle_of_dir_name("vehicle_3"), Some(3));
        assert_eq!(vehicle_of_dir_name("vehicle_x"), None);
        assert_eq!(vehicle_of_dir_name("world"), None);
        assert_eq!(
            meta_path(&v, "000012"),
            Path::new("/x/vehicle_3/meta/000012.json")
        );
        assert_eq!(
            velodyne_path(&v, "000012"),
            Path::new("/x/vehicle_3/velodyne/000012.bin")
        );
        assert_eq!(
            label_path(&v, "000012"),
            Path::new("/x/vehicle_3/label_2/000012.txt")
        );
        assert_eq!(
            calib_path(&v, "000012"),
            Path::new("/x/vehicle_3/calib/000012.txt")
        );
        assert_eq!(
            world_path(root, "000012"),
            Path::new("/x/world/000012.json")
        );
    }
}
