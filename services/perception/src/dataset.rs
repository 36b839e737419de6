//! Training samples: one LiDAR cloud and the boxes to learn (vehicle frame), read from a
//! simulator/KITTI export or built in memory.
//!
//! Export layout (the simulator's KITTI export): `DIR/vehicle_<k>/{velodyne,label_2,calib}/<frame>.*`
//! plus an optional `meta/<frame>.json` sidecar; or a plain KITTI `DIR/{velodyne,label_2,calib}`.
//! With the sidecar, the boxes are its `objects[*].vehicle_box` having ≥ `min_points` points in
//! this vehicle's cloud; without it, the `Car` lines of `label_2` (through `calib`).

use invs_geometry::Box3d;
use serde::Deserialize;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Kitti(#[from] invs_kitti::KittiError),
    #[error("{path}: {detail}")]
    Format { path: PathBuf, detail: String },
    #[error("{0} holds no velodyne/ folder and no vehicle_<k>/ folders")]
    NoData(PathBuf),
}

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
    /// Trainable objects (vehicle frame, geometric centre).
    pub boxes: Vec<Box3d>,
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

/// Only the sidecar fields this crate needs (the full type lives in `invs_sim::truth`).
#[derive(Deserialize)]
struct MetaLite {
    objects: Vec<ObjectLite>,
}
#[derive(Deserialize)]
struct ObjectLite {
    vehicle_box: Box3d,
    points: u32,
}

/// The per-vehicle (or plain KITTI) folders under `dir`, sorted; `dir` itself if it has `velodyne/`.
pub fn sequence_dirs(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    if dir.join("velodyne").is_dir() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let rd = std::fs::read_dir(dir).map_err(|source| DatasetError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut out: Vec<(u32, PathBuf)> = rd
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let k: u32 = name.strip_prefix("vehicle_")?.parse().ok()?;
            e.path().join("velodyne").is_dir().then(|| (k, e.path()))
        })
        .collect();
    out.sort();
    if out.is_empty() {
        return Err(DatasetError::NoData(dir.to_path_buf()));
    }
    Ok(out.into_iter().map(|(_, p)| p).collect())
}

/// Frame stems (`000123`) of `seq/velodyne/*.bin`, sorted by number.
pub fn frame_stems(seq: &Path) -> Result<Vec<(u32, String)>, DatasetError> {
    let vd = seq.join("velodyne");
    let rd = std::fs::read_dir(&vd).map_err(|source| DatasetError::Io {
        path: vd.clone(),
        source,
    })?;
    let mut out: Vec<(u32, String)> = rd
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let p = e.path();
            if p.extension()? != "bin" {
                return None;
            }
            let stem = p.file_stem()?.to_string_lossy().to_string();
            Some((stem.parse().ok()?, stem))
        })
        .collect();
    out.sort();
    Ok(out)
}

/// Reads every labelled frame of an export (points read lazily). Frames are kept when
/// `frame % frame_stride == 0` and `frame` is in `frames` (if given).
pub fn read_export(
    dir: &Path,
    min_points: u32,
    frame_stride: u32,
    frames: Option<std::ops::RangeInclusive<u32>>,
) -> Result<Vec<Sample>, DatasetError> {
    let mut out = Vec::new();
    let plain = dir.join("velodyne").is_dir();
    for seq in sequence_dirs(dir)? {
        let prefix = if plain {
            String::new()
        } else {
            format!("{}/", seq.file_name().unwrap_or_default().to_string_lossy())
        };
        for (frame, stem) in frame_stems(&seq)? {
            if frame % frame_stride.max(1) != 0
                || frames.as_ref().is_some_and(|r| !r.contains(&frame))
            {
                continue;
            }
            let boxes = read_boxes(&seq, &stem, min_points)?;
            out.push(Sample {
                id: format!("{prefix}{stem}"),
                frame,
                points: PointSource::File(seq.join("velodyne").join(format!("{stem}.bin"))),
                boxes,
            });
        }
    }
    Ok(out)
}

/// The trainable boxes of one frame (see the module docs).
pub fn read_boxes(seq: &Path, stem: &str, min_points: u32) -> Result<Vec<Box3d>, DatasetError> {
    let meta = seq.join("meta").join(format!("{stem}.json"));
    if meta.is_file() {
        let text = std::fs::read_to_string(&meta).map_err(|source| DatasetError::Io {
            path: meta.clone(),
            source,
        })?;
        let m: MetaLite = serde_json::from_str(&text).map_err(|e| DatasetError::Format {
            path: meta.clone(),
            detail: e.to_string(),
        })?;
        return Ok(m
            .objects
            .into_iter()
            .filter(|o| o.points >= min_points)
            .map(|o| o.vehicle_box)
            .collect());
    }
    let label = seq.join("label_2").join(format!("{stem}.txt"));
    if !label.is_file() {
        return Ok(Vec::new());
    }
    let calib_path = seq.join("calib").join(format!("{stem}.txt"));
    let calib = if calib_path.is_file() {
        invs_kitti::Calib::read(&calib_path)?
    } else {
        invs_kitti::Calib::virtual_camera()
    };
    let labels = invs_kitti::read_labels(&label)?;
    Ok(labels
        .iter()
        .filter(|l| l.is_car())
        .filter_map(|l| l.to_lidar_box(&calib))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_real_kitti_frame() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data/kitti/training");
        if !dir.is_dir() {
            eprintln!("skipped: {} not present", dir.display());
            return;
        }
        let s = read_export(&dir, 5, 1, None).unwrap();
        assert_eq!(s.len(), 1);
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
        let e = read_export(Path::new("/nonexistent/export"), 5, 1, None).unwrap_err();
        assert!(e.to_string().contains("/nonexistent/export"), "{e}");
    }
}
