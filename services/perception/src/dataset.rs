//! Training samples: one LiDAR cloud and the boxes to learn (vehicle frame), read from a
//! simulator/KITTI export or built in memory.
//! Not the export reader (invs-dataset) nor evaluation frames (invs-eval's `dataset`).
//!
//! The folders are read through the one export reader (`invs_dataset::read`): the simulator's
//! export `DIR/vehicle_<k>/{velodyne,label_2,calib,meta}/<frame>.*` or a plain KITTI
//! `DIR/{velodyne,label_2,calib}`; the boxes of a frame are
//! [`invs_dataset::read_training_boxes`] (the sidecar's objects with ≥ `min_points` points in
//! this vehicle's cloud, else the `Car` lines of `label_2`).

use invs_dataset::{frame_stems, layout, read_training_boxes, sequence_dirs};
use invs_geometry::Box3d;
use std::path::{Path, PathBuf};

/// The export reader's error (one enum for every reader of the layout).
pub use invs_dataset::DatasetError;

/// Where a sample's points are.
#[derive(Debug, Clone)]
pub enum PointSource {
    Memory(Vec<[f32; 4]>),
    /// A KITTI `.bin` file, read on demand.
    File(PathBuf),
}

/// One training/evaluation sample.
#[derive(Debug, Clone)]
pub struct Sample {
    /// `vehicle_<k>/<frame>` or `<frame>`, for messages and file names.
    pub id: String,
    /// Frame number (from the file name).
    pub frame: u32,
    pub points: PointSource,
    /// Height above the road of the sensor whose frame the points and boxes are in (z = 0 at
    /// the sensor): what moves them into a network's frame ([`crate::frame`]).
    pub sensor_height_m: f32,
    /// Trainable objects (vehicle frame, geometric centre).
    pub boxes: Vec<Box3d>,
    /// Objects the labeller is unsure of (vehicle frame): the active cells under their
    /// footprint are neither positive nor background in the heatmap loss (ST3D's ignored
    /// band). Empty for ground-truth data.
    pub ignore: Vec<Box3d>,
}

impl Sample {
    /// Writes the sample's points into `buf` (cleared first).
    pub fn points_into(&self, buf: &mut Vec<[f32; 4]>) -> Result<(), DatasetError> {
        match &self.points {
            PointSource::Memory(p) => {
                buf.clear();
                buf.extend_from_slice(p);
                Ok(())
            }
            PointSource::File(path) => Ok(invs_kitti::read_velodyne_into(path, buf)?),
        }
    }
}

/// Reads every labelled frame of an export (points read lazily). Frames are kept when
/// `frame % frame_stride == 0` and `frame` is in `frames` (if given). The sensor height of
/// each sequence is `sensor_height_m` when given, else what the data declare
/// ([`invs_dataset::read::declared_sensor_height_m`]: a simulator export's `sensor.json`, a
/// KITTI calibration), else [`crate::frame::DEFAULT_SENSOR_HEIGHT_M`].
pub fn read_export(
    dir: &Path,
    min_points: u32,
    frame_stride: u32,
    frames: Option<std::ops::RangeInclusive<u32>>,
    sensor_height_m: Option<f32>,
) -> Result<Vec<Sample>, DatasetError> {
    let mut out = Vec::new();
    let plain = dir.join(layout::VELODYNE_DIR).is_dir();
    for seq in sequence_dirs(dir)? {
        let prefix = if plain {
            String::new()
        } else {
            format!("{}/", seq.file_name().unwrap_or_default().to_string_lossy())
        };
        let height = match sensor_height_m {
            Some(h) => h,
            None => invs_dataset::read::declared_sensor_height_m(&seq)?
                .map_or(crate::frame::DEFAULT_SENSOR_HEIGHT_M, |h| h as f32),
        };
        for (frame, stem) in frame_stems(&seq)? {
            if frame % frame_stride.max(1) != 0
                || frames.as_ref().is_some_and(|r| !r.contains(&frame))
            {
                continue;
            }
            let boxes = read_training_boxes(&seq, &stem, min_points)?;
            out.push(Sample {
                id: format!("{prefix}{stem}"),
                frame,
                points: PointSource::File(layout::velodyne_path(&seq, &stem)),
                sensor_height_m: height,
                boxes,
                ignore: Vec::new(),
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_real_kitti_frame() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/kitti/training");
        // As services/kitti/tests/real_frame.rs: the frame ships in the repository, and a test
        // that skipped when it is missing would pass without reading anything.
        assert!(
            dir.is_dir(),
            "{} not present (the real KITTI frame 000008, see tests/data/kitti/README.md)",
            dir.display()
        );
        let s = read_export(&dir, 5, 1, None, None).unwrap();
        assert_eq!(s.len(), 1);
        // The Velodyne's height from the frame's calibration: KITTI states 1.73 m.
        assert!(
            (s[0].sensor_height_m - 1.73).abs() < 0.01,
            "{}",
            s[0].sensor_height_m
        );
        let forced = read_export(&dir, 5, 1, None, Some(2.0)).unwrap();
        assert_eq!(forced[0].sensor_height_m, 2.0);
        assert_eq!(s[0].id, "000008");
        assert_eq!(s[0].boxes.len(), 6, "6 Car labels");
        let mut buf = Vec::new();
        s[0].points_into(&mut buf).unwrap();
        assert_eq!(buf.len(), 17_238);
        // Cars are in front of the LiDAR, near the ground (HDL-64E at 1.73 m).
        for b in &s[0].boxes {
            assert!(b.center_m.x > 0.0 && b.center_m.z < 0.0, "{b:?}");
        }
    }

    #[test]
    fn missing_folder_is_named() {
        let e = read_export(Path::new("/nonexistent/export"), 5, 1, None, None).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/export"), "{e}");
    }
}
