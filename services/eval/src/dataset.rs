//! Loading evaluation data from disk: KITTI label directories (truth in `label_2/`, detections
//! with a 16th score column) and, optionally, the simulator's per-vehicle `meta/` directory.
//!
//! Boxes are compared in a z-up frame obtained through the simulator's virtual camera
//! ([`Calib::virtual_camera`], a pure axis permutation). That map is rigid, so IoUs equal the
//! devkit's camera-frame IoUs whatever camera the files came from, and for the simulator's
//! export it is exactly the vehicle's LiDAR frame, where the metadata's boxes live.

use crate::bins::VehicleFrame;
use invs_geometry::{Box3d, Detection};
use invs_kitti::{Calib, KittiError, read_labels};
use invs_sim::truth::VehicleFrameMeta;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Kitti(#[from] KittiError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{path}:{line}: a detection line needs a 16th column, the score")]
    MissingScore { path: PathBuf, line: usize },
    #[error("{path}: no metadata for frame {frame} (expected {expected})")]
    MissingMeta {
        path: PathBuf,
        frame: String,
        expected: PathBuf,
    },
    #[error("{0}: not a directory")]
    NotADirectory(PathBuf),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// `(stem, path)` of every `*.<ext>` file in `dir`, sorted by stem.
pub fn list_files(dir: &Path, ext: &str) -> Result<Vec<(String, PathBuf)>, DatasetError> {
    if !dir.is_dir() {
        return Err(DatasetError::NotADirectory(dir.to_path_buf()));
    }
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io(dir))? {
        let p = e.map_err(io(dir))?.path();
        if p.extension().is_some_and(|x| x == ext)
            && let Some(stem) = p.file_stem().and_then(|s| s.to_str())
        {
            out.push((stem.to_string(), p.clone()));
        }
    }
    out.sort();
    Ok(out)
}

/// `Car` boxes of a label file in the z-up comparison frame, with their scores (if any).
pub fn read_car_boxes(path: &Path) -> Result<Vec<(Box3d, Option<f32>)>, DatasetError> {
    let calib = Calib::virtual_camera();
    Ok(read_labels(path)?
        .into_iter()
        .filter(|l| l.is_car())
        .map(|l| {
            let b = l
                .to_lidar_box(&calib)
                .expect("the virtual camera is invertible");
            (b, l.score)
        })
        .collect())
}

/// Detections of a label file (every `Car` line must carry a score).
pub fn read_detections(path: &Path) -> Result<Vec<Detection>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let labels = invs_kitti::parse_labels(&text, &path.display().to_string())?;
    let calib = Calib::virtual_camera();
    let mut out = Vec::new();
    let mut line_no = 0;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    for l in labels {
        if let Some((i, _)) = lines.next() {
            line_no = i + 1;
        }
        if !l.is_car() {
            continue;
        }
        let Some(score) = l.score else {
            return Err(DatasetError::MissingScore {
                path: path.to_path_buf(),
                line: line_no,
            });
        };
        let b = l
            .to_lidar_box(&calib)
            .expect("the virtual camera is invertible");
        out.push(Detection::new(b, score));
    }
    Ok(out)
}

/// Reads one simulator metadata file.
pub fn read_meta(path: &Path) -> Result<VehicleFrameMeta, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|source| DatasetError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// One vehicle's evaluation frames: every label file in `gt_dir` is a frame; its detections are
/// `det_dir/<same name>` (a missing file = no detections). With `meta_dir`, the truth is the
/// metadata's objects under the per-vehicle rule (see [`crate::bins`]) and the bins are
/// available; without it, the `Car` lines of the label files are the truth.
pub fn load_vehicle(
    gt_dir: &Path,
    det_dir: &Path,
    meta_dir: Option<&Path>,
    vehicle: u32,
) -> Result<Vec<VehicleFrame>, DatasetError> {
    if !det_dir.is_dir() {
        return Err(DatasetError::NotADirectory(det_dir.to_path_buf()));
    }
    let mut out = Vec::new();
    for (i, (stem, gt_path)) in list_files(gt_dir, "txt")?.into_iter().enumerate() {
        let det_path = det_dir.join(format!("{stem}.txt"));
        let dets = if det_path.exists() {
            read_detections(&det_path)?
        } else {
            Vec::new()
        };
        let frame = stem.parse::<u32>().unwrap_or(i as u32);
        let vf = match meta_dir {
            Some(md) => {
                let mp = md.join(format!("{stem}.json"));
                if !mp.exists() {
                    return Err(DatasetError::MissingMeta {
                        path: gt_path,
                        frame: stem,
                        expected: mp,
                    });
                }
                let meta = read_meta(&mp)?;
                let mut vf = VehicleFrame::from_meta(&meta, dets);
                vf.frame = frame;
                vf.vehicle = vehicle;
                vf
            }
            None => {
                let gt: Vec<Box3d> = read_car_boxes(&gt_path)?
                    .into_iter()
                    .map(|(b, _)| b)
                    .collect();
                VehicleFrame::from_boxes(frame, vehicle, &gt, dets)
            }
        };
        out.push(vf);
    }
    Ok(out)
}

/// Applies the frame-wide density rule across vehicles: a frame is HD for everyone when it is
/// dense in any vehicle's region.
pub fn spread_density(frames: &mut [VehicleFrame]) {
    let mut dense: BTreeMap<u32, bool> = BTreeMap::new();
    for f in frames.iter() {
        *dense.entry(f.frame).or_default() |= f.dense;
    }
    for f in frames.iter_mut() {
        f.dense = dense[&f.frame];
    }
}

/// The intelligent vehicles of a simulator export: `(k, DIR/vehicle_<k>)`, sorted by k.
pub fn sim_vehicle_dirs(dir: &Path) -> Result<Vec<(u32, PathBuf)>, DatasetError> {
    if !dir.is_dir() {
        return Err(DatasetError::NotADirectory(dir.to_path_buf()));
    }
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io(dir))? {
        let p = e.map_err(io(dir))?.path();
        if let Some(k) = p
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("vehicle_"))
            .and_then(|n| n.parse::<u32>().ok())
            && p.is_dir()
        {
            out.push((k, p));
        }
    }
    out.sort();
    Ok(out)
}

/// The metadata of a whole simulator export: per frame (sorted), every vehicle's
/// `vehicle_<k>/meta/<frame>.json` (frames missing for some vehicle are skipped for all).
pub fn load_sim_metas(dir: &Path) -> Result<Vec<Vec<VehicleFrameMeta>>, DatasetError> {
    let vehicles = sim_vehicle_dirs(dir)?;
    let Some((_, first)) = vehicles.first() else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    'frames: for (stem, _) in list_files(&first.join("meta"), "json")? {
        let mut metas = Vec::with_capacity(vehicles.len());
        for (_, vdir) in &vehicles {
            let p = vdir.join("meta").join(format!("{stem}.json"));
            if !p.exists() {
                continue 'frames;
            }
            metas.push(read_meta(&p)?);
        }
        out.push(metas);
    }
    Ok(out)
}
