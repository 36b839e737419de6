//! Evaluation frames from disk: KITTI label directories (truth in `label_2/`, detections with a
//! 16th score column) and, optionally, the simulator's per-vehicle `meta/` directory, read
//! through the one export reader (`invs_dataset::read`).
//! Not training samples (invs-perception's `dataset`) nor the reader itself (invs-dataset).

use crate::bins::VehicleFrame;
use crate::kitti::KittiLines;
use invs_dataset::{
    DatasetError, list_files, read_car_boxes, read_detections, read_meta, read_scored_labels,
};
use invs_geometry::Box3d;
use std::collections::BTreeMap;
use std::path::Path;

/// One vehicle's evaluation frames: every label file in `gt_dir` is a frame; its detections are
/// `det_dir/<same name>` (a missing file = no detections). With `meta_dir`, the truth is the
/// metadata's objects under the per-vehicle rule (see [`crate::bins`]) and the bins are
/// available; without it, the `Car` lines of the label files are the truth. The detections are
/// scored as given: maps written by `fuse --sim` already follow [`crate::map`]'s rule.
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

/// Every frame of `gt_dir` as whole label lines (all classes, `DontCare` too) beside the lines
/// of `det_dir/<same name>` (a missing file = no detections), for [`crate::kitti`]'s levels.
/// Every detection `Car` line must carry a score.
pub fn load_kitti_frames(gt_dir: &Path, det_dir: &Path) -> Result<Vec<KittiLines>, DatasetError> {
    if !det_dir.is_dir() {
        return Err(DatasetError::NotADirectory(det_dir.to_path_buf()));
    }
    let mut out = Vec::new();
    for (stem, gt_path) in list_files(gt_dir, "txt")? {
        let det_path = det_dir.join(format!("{stem}.txt"));
        let dets = if det_path.exists() {
            read_scored_labels(&det_path)?
        } else {
            Vec::new()
        };
        out.push(KittiLines {
            truth: invs_kitti::read_labels(&gt_path)?,
            dets,
        });
    }
    Ok(out)
}
