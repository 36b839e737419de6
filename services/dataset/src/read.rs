//! The one reader of the export layout ([`crate::layout`]) and of KITTI folders: sequence and
//! frame listing, the simulator's metadata and world truth, KITTI label files as truth or as
//! scored detections, and the trainable boxes of a frame.
//!
//! Boxes from label files are returned in a z-up frame obtained through the simulator's virtual
//! camera ([`Calib::virtual_camera`], a pure axis permutation) unless a frame's own calibration
//! is used ([`read_training_boxes`]). That map is rigid, so IoUs equal the devkit's camera-frame
//! IoUs whatever camera the files came from, and for the simulator's export it is exactly the
//! vehicle's LiDAR frame, where the metadata's boxes live.

use crate::layout;
use crate::truth::{VehicleFrameMeta, WorldFrameTruth};
use invs_geometry::{Box3d, Detection};
use invs_kitti::{Calib, KittiError, KittiLabel, read_labels};
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// Why an export or a KITTI folder could not be read.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error(transparent)]
    Kitti(#[from] KittiError),
    #[error("cannot read {path}: {source}")]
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
    #[error("{path}: `{field}`: {message}")]
    Invalid {
        path: PathBuf,
        field: String,
        message: String,
    },
    #[error("{0}: not a directory")]
    NotADirectory(PathBuf),
    #[error("{0} holds no velodyne/ folder and no vehicle_<k>/ folders")]
    NoData(PathBuf),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn read_dir_paths(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    if !dir.is_dir() {
        return Err(DatasetError::NotADirectory(dir.to_path_buf()));
    }
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(io(dir))? {
        out.push(e.map_err(io(dir))?.path());
    }
    Ok(out)
}

fn read_text(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(io(path))
}

fn parse_json<T: DeserializeOwned>(text: &str, path: &Path) -> Result<T, DatasetError> {
    serde_json::from_str(text).map_err(|source| DatasetError::Json {
        path: path.to_path_buf(),
        source,
    })
}

/// Largest |coordinate| (m) a truth box or pose may have: far beyond any scenario, small
/// enough that f32 arithmetic on it stays exact to the centimetre.
pub const MAX_TRUTH_COORD_M: f32 = 1.0e5;
/// Largest truth box side (m).
pub const MAX_TRUTH_SIZE_M: f32 = 100.0;

fn check_box(path: &Path, field: String, b: &Box3d) -> Result<(), DatasetError> {
    b.validate(MAX_TRUTH_SIZE_M, MAX_TRUTH_COORD_M)
        .map_err(|e| DatasetError::Invalid {
            path: path.to_path_buf(),
            field,
            message: e.to_string(),
        })
}

fn check_pose(path: &Path, field: &str, p: &invs_geometry::Pose) -> Result<(), DatasetError> {
    let max = MAX_TRUTH_COORD_M as f64;
    if !p.is_finite() || [p.x_m, p.y_m, p.z_m].iter().any(|v| v.abs() > max) {
        return Err(DatasetError::Invalid {
            path: path.to_path_buf(),
            field: field.to_string(),
            message: format!("a pose must be finite with |x|, |y|, |z| ≤ {max} m"),
        });
    }
    Ok(())
}

/// Parses a simulator metadata file's text; every box and pose must be finite and in range
/// (an error names the file and the field). `path` is only used in messages.
pub fn parse_meta(text: &str, path: &Path) -> Result<VehicleFrameMeta, DatasetError> {
    let m: VehicleFrameMeta = parse_json(text, path)?;
    check_pose(path, "world_from_vehicle", &m.world_from_vehicle)?;
    check_pose(
        path,
        "reported_world_from_vehicle",
        &m.reported_world_from_vehicle,
    )?;
    for (i, o) in m.objects.iter().enumerate() {
        check_box(path, format!("objects[{i}].vehicle_box"), &o.vehicle_box)?;
        if !(o.distance_m.is_finite() && o.visibility.is_finite()) {
            return Err(DatasetError::Invalid {
                path: path.to_path_buf(),
                field: format!("objects[{i}]"),
                message: "distance_m and visibility must be finite".into(),
            });
        }
    }
    Ok(m)
}

/// Parses a world truth file's text; every box must be finite and in range.
pub fn parse_world(text: &str, path: &Path) -> Result<WorldFrameTruth, DatasetError> {
    let w: WorldFrameTruth = parse_json(text, path)?;
    for (i, o) in w.objects.iter().enumerate() {
        check_box(path, format!("objects[{i}].world_box"), &o.world_box)?;
    }
    Ok(w)
}

/// `(stem, path)` of every `*.<ext>` file in `dir`, sorted by stem.
pub fn list_files(dir: &Path, ext: &str) -> Result<Vec<(String, PathBuf)>, DatasetError> {
    let mut out: Vec<(String, PathBuf)> = read_dir_paths(dir)?
        .into_iter()
        .filter(|p| p.extension().is_some_and(|x| x == ext))
        .filter_map(|p| Some((p.file_stem()?.to_str()?.to_string(), p.clone())))
        .collect();
    out.sort();
    Ok(out)
}

/// The intelligent vehicles of a simulator export: `(k, DIR/vehicle_<k>)`, sorted by k.
pub fn sim_vehicle_dirs(dir: &Path) -> Result<Vec<(u32, PathBuf)>, DatasetError> {
    let mut out: Vec<(u32, PathBuf)> = read_dir_paths(dir)?
        .into_iter()
        .filter(|p| p.is_dir())
        .filter_map(|p| {
            let k = layout::vehicle_of_dir_name(p.file_name()?.to_str()?)?;
            Some((k, p))
        })
        .collect();
    out.sort();
    Ok(out)
}

/// The sequences under `dir`: `dir` itself when it holds `velodyne/` (a plain KITTI folder),
/// else its `vehicle_<k>/` folders that hold `velodyne/`, sorted by k.
pub fn sequence_dirs(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    if dir.join(layout::VELODYNE_DIR).is_dir() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let out: Vec<PathBuf> = sim_vehicle_dirs(dir)?
        .into_iter()
        .filter(|(_, p)| p.join(layout::VELODYNE_DIR).is_dir())
        .map(|(_, p)| p)
        .collect();
    if out.is_empty() {
        return Err(DatasetError::NoData(dir.to_path_buf()));
    }
    Ok(out)
}

/// Frame numbers and stems (`000123`) of `seq/velodyne/*.bin`, sorted by number (files whose
/// stem is not a number are skipped).
pub fn frame_stems(seq: &Path) -> Result<Vec<(u32, String)>, DatasetError> {
    let mut out: Vec<(u32, String)> = list_files(&seq.join(layout::VELODYNE_DIR), "bin")?
        .into_iter()
        .filter_map(|(stem, _)| Some((stem.parse().ok()?, stem)))
        .collect();
    out.sort();
    Ok(out)
}

/// Reads one simulator metadata file (`vehicle_<k>/meta/<frame>.json`).
pub fn read_meta(path: &Path) -> Result<VehicleFrameMeta, DatasetError> {
    parse_meta(&read_text(path)?, path)
}

/// Reads one world truth file (`world/<frame>.json`).
pub fn read_world(path: &Path) -> Result<WorldFrameTruth, DatasetError> {
    parse_world(&read_text(path)?, path)
}

/// A label's box in the z-up comparison frame (the simulator's virtual camera), where truth
/// and detections read from label files are compared.
pub fn comparison_box(l: &KittiLabel) -> Box3d {
    l.to_lidar_box(&Calib::virtual_camera())
        .expect("the virtual camera is invertible")
}

/// `Car` boxes of a label file in the z-up comparison frame, with their scores (if any).
pub fn read_car_boxes(path: &Path) -> Result<Vec<(Box3d, Option<f32>)>, DatasetError> {
    Ok(read_labels(path)?
        .into_iter()
        .filter(|l| l.is_car())
        .map(|l| (comparison_box(&l), l.score))
        .collect())
}

/// Every line of a detection label file, all types kept; every `Car` line must carry a score
/// (else the error names its line).
pub fn read_scored_labels(path: &Path) -> Result<Vec<KittiLabel>, DatasetError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    let labels = invs_kitti::parse_labels(&text, &path.display().to_string())?;
    let mut lines = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty());
    for l in &labels {
        let line_no = lines.next().map_or(0, |(i, _)| i + 1);
        if l.is_car() && l.score.is_none() {
            return Err(DatasetError::MissingScore {
                path: path.to_path_buf(),
                line: line_no,
            });
        }
    }
    Ok(labels)
}

/// Detections of a label file (every `Car` line must carry a score), in the comparison frame.
pub fn read_detections(path: &Path) -> Result<Vec<Detection>, DatasetError> {
    Ok(read_scored_labels(path)?
        .into_iter()
        .filter(|l| l.is_car())
        .map(|l| {
            let score = l.score.expect("read_scored_labels checked every Car line");
            Detection::new(comparison_box(&l), score)
        })
        .collect())
}

/// The trainable boxes of frame `stem` of sequence `seq` (vehicle frame, geometric centre): with
/// the `meta/` sidecar, its objects having ≥ `min_points` points in this vehicle's cloud;
/// without it, the `Car` lines of `label_2` through the frame's `calib` (or the virtual camera);
/// no label file = no boxes.
pub fn read_training_boxes(
    seq: &Path,
    stem: &str,
    min_points: u32,
) -> Result<Vec<Box3d>, DatasetError> {
    let meta = layout::meta_path(seq, stem);
    if meta.is_file() {
        return Ok(read_meta(&meta)?
            .objects
            .into_iter()
            .filter(|o| o.points >= min_points)
            .map(|o| o.vehicle_box)
            .collect());
    }
    let label = layout::label_path(seq, stem);
    if !label.is_file() {
        return Ok(Vec::new());
    }
    let calib = read_calib_or_virtual(seq, stem)?;
    Ok(read_labels(&label)?
        .iter()
        .filter(|l| l.is_car())
        .filter_map(|l| l.to_lidar_box(&calib))
        .collect())
}

/// `DIR/sensor.json` of a simulator export: what the clouds' frame is.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorInfo {
    /// The LiDAR's height above the road (the clouds' origin), metres.
    pub sensor_height_m: f64,
}

/// The height above the road of the sensor of sequence `seq`, as the data declare it: a
/// simulator export's `sensor.json` (in the sequence or the folder above it); else a real
/// KITTI calibration of its first frame (not the simulator's virtual camera) through
/// [`Calib::kitti_velodyne_height_m`]; else `None` (undeclared, or no frames).
pub fn declared_sensor_height_m(seq: &Path) -> Result<Option<f64>, DatasetError> {
    for dir in [Some(seq), seq.parent()].into_iter().flatten() {
        let p = dir.join(layout::SENSOR_FILE);
        if p.is_file() {
            let info: SensorInfo =
                serde_json::from_str(&read_text(&p)?).map_err(|source| DatasetError::Json {
                    path: p.clone(),
                    source,
                })?;
            if !(info.sensor_height_m.is_finite() && (0.0..=20.0).contains(&info.sensor_height_m)) {
                return Err(DatasetError::Invalid {
                    path: p,
                    field: "sensor_height_m".into(),
                    message: format!(
                        "{} m is not a height above the road (0 to 20 m)",
                        info.sensor_height_m
                    ),
                });
            }
            return Ok(Some(info.sensor_height_m));
        }
    }
    let Some((_, stem)) = frame_stems(seq)?.into_iter().next() else {
        return Ok(None);
    };
    let calib = layout::calib_path(seq, &stem);
    if calib.is_file() {
        let c = Calib::read(&calib)?;
        if c != Calib::virtual_camera() {
            return Ok(Some(c.kitti_velodyne_height_m()));
        }
    }
    Ok(None)
}

/// The frame's `calib/<stem>.txt`, or the simulator's virtual camera when there is none.
pub fn read_calib_or_virtual(seq: &Path, stem: &str) -> Result<Calib, DatasetError> {
    let p = layout::calib_path(seq, stem);
    Ok(if p.is_file() {
        Calib::read(&p)?
    } else {
        Calib::virtual_camera()
    })
}

/// One frame of a simulator export: every intelligent vehicle's metadata (sorted by vehicle)
/// and the world's truth.
#[derive(Debug, Clone, PartialEq)]
pub struct SimFrame {
    pub stem: String,
    pub metas: Vec<VehicleFrameMeta>,
    pub world: WorldFrameTruth,
}

impl SimFrame {
    /// `ego[k]`: vehicle k's body in its own (true) frame.
    pub fn ego_boxes(&self) -> Vec<Box3d> {
        self.metas.iter().map(|m| self.world.ego_box(m)).collect()
    }
}

/// A simulator export opened for reading: its vehicles and the frames of the first vehicle's
/// `meta/` folder.
#[derive(Debug, Clone)]
pub struct SimExport {
    pub root: PathBuf,
    /// `(k, DIR/vehicle_<k>)`, sorted by k.
    pub vehicles: Vec<(u32, PathBuf)>,
    /// Frame stems of `vehicle_<first>/meta/`, sorted.
    pub stems: Vec<String>,
}

impl SimExport {
    /// Lists the export's vehicles and frames (none of either is not an error here).
    pub fn open(root: &Path) -> Result<Self, DatasetError> {
        let vehicles = sim_vehicle_dirs(root)?;
        let stems = match vehicles.first() {
            Some((_, first)) => list_files(&first.join(layout::META_DIR), "json")?
                .into_iter()
                .map(|(s, _)| s)
                .collect(),
            None => Vec::new(),
        };
        Ok(Self {
            root: root.to_path_buf(),
            vehicles,
            stems,
        })
    }

    /// Frame `stem`: every vehicle's metadata and the world truth (an error if one is missing).
    pub fn frame(&self, stem: &str) -> Result<SimFrame, DatasetError> {
        let metas = self
            .vehicles
            .iter()
            .map(|(_, v)| read_meta(&layout::meta_path(v, stem)))
            .collect::<Result<_, _>>()?;
        Ok(SimFrame {
            stem: stem.to_string(),
            metas,
            world: read_world(&layout::world_path(&self.root, stem))?,
        })
    }

    /// Every frame that every vehicle has metadata for (the others are skipped), in order.
    pub fn frames(&self) -> Result<Vec<SimFrame>, DatasetError> {
        let mut out = Vec::with_capacity(self.stems.len());
        for stem in &self.stems {
            let complete = self
                .vehicles
                .iter()
                .all(|(_, v)| layout::meta_path(v, stem).exists());
            if complete {
                out.push(self.frame(stem)?);
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::truth::{ObjectView, VehicleKind, Viewers, WorldObject};
    use glam::Vec3;
    use invs_geometry::Pose;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("invs-dataset-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn car(x: f32) -> Box3d {
        Box3d::new(Vec3::new(x, 0.0, -1.7), Vec3::new(4.5, 1.8, 1.6), 0.0)
    }

    fn meta(k: u32, frame: u32) -> VehicleFrameMeta {
        VehicleFrameMeta {
            frame,
            vehicle_index: k,
            object_id: 10 + k,
            world_from_vehicle: Pose::new(k as f64 * 5.0, 0.0, 2.5, 0.0),
            reported_world_from_vehicle: Pose::new(k as f64 * 5.0, 0.0, 2.5, 0.0),
            objects: vec![ObjectView::new(
                1,
                VehicleKind::Suv,
                car(12.0),
                40,
                80,
                Viewers::from_mask(1),
            )],
        }
    }

    fn write_json<T: serde::Serialize>(p: &Path, v: &T) {
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, serde_json::to_vec(v).unwrap()).unwrap();
    }

    /// Two vehicles, frames 0 and 1; vehicle 1 lacks frame 1's metadata.
    fn export(root: &Path) {
        for (k, frames) in [(0u32, vec![0u32, 1]), (1, vec![0])] {
            let v = layout::vehicle_dir(root, k);
            for f in frames {
                write_json(&layout::meta_path(&v, &layout::frame_stem(f)), &meta(k, f));
            }
        }
        for f in 0..2 {
            let world = WorldFrameTruth {
                frame: f,
                time_s: f as f64 * 0.05,
                objects: (0..2)
                    .map(|k| WorldObject {
                        id: 10 + k,
                        kind: VehicleKind::Sedan,
                        world_box: Box3d::new(
                            Vec3::new(k as f32 * 5.0, 0.0, 0.8),
                            Vec3::new(4.5, 1.8, 1.6),
                            0.0,
                        ),
                        intelligent_index: Some(k),
                        speed_mps: 0.0,
                    })
                    .collect(),
            };
            write_json(&layout::world_path(root, &layout::frame_stem(f)), &world);
        }
    }

    #[test]
    fn reads_a_sim_export_and_skips_incomplete_frames() {
        let root = tmp("export");
        export(&root);
        let e = SimExport::open(&root).unwrap();
        assert_eq!(e.vehicles.iter().map(|v| v.0).collect::<Vec<_>>(), [0, 1]);
        assert_eq!(e.stems, ["000000", "000001"]);
        let frames = e.frames().unwrap();
        assert_eq!(frames.len(), 1, "frame 1 lacks vehicle 1's metadata");
        let f = &frames[0];
        assert_eq!(f.metas, vec![meta(0, 0), meta(1, 0)]);
        for ego in f.ego_boxes() {
            assert!(ego.center_m.truncate().length() < 1e-5, "{ego:?}");
        }
        let err = e.frame("000001").unwrap_err();
        assert!(err.to_string().contains("vehicle_1"), "{err}");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn training_boxes_from_the_sidecar_or_the_labels() {
        let root = tmp("boxes");
        export(&root);
        let v0 = layout::vehicle_dir(&root, 0);
        assert_eq!(read_training_boxes(&v0, "000000", 5).unwrap(), [car(12.0)]);
        assert!(read_training_boxes(&v0, "000000", 41).unwrap().is_empty());
        // No sidecar, no label file: no boxes.
        assert!(read_training_boxes(&v0, "000009", 5).unwrap().is_empty());
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn detections_need_a_score_and_errors_name_the_place() {
        let root = tmp("dets");
        std::fs::create_dir_all(&root).unwrap();
        let p = root.join("000000.txt");
        let line = "Car 0.00 0 -1.57 0 0 100 100 1.60 1.80 4.50 0.00 1.70 10.00 0.00";
        std::fs::write(&p, format!("{line} 0.9\n")).unwrap();
        let d = read_detections(&p).unwrap();
        assert_eq!(d.len(), 1);
        assert!((d[0].score - 0.9).abs() < 1e-6);
        std::fs::write(&p, format!("{line} 0.9\n\n{line}\n")).unwrap();
        let e = read_detections(&p).unwrap_err();
        assert!(
            matches!(e, DatasetError::MissingScore { line: 3, .. }),
            "{e}"
        );
        assert_eq!(read_car_boxes(&p).unwrap().len(), 2);
        let e = sequence_dirs(&root.join("none")).unwrap_err();
        assert!(e.to_string().contains("none"), "{e}");
        let e = sequence_dirs(&root).unwrap_err();
        assert!(matches!(e, DatasetError::NoData(_)), "{e}");
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn truth_out_of_range_is_refused_naming_the_field() {
        let p = Path::new("w.json");
        let world = |size: &str| {
            format!(
                r#"{{"frame":1,"time_s":0.0,"objects":[{{"id":2,"kind":"van","world_box":
                {{"center_m":[1.0,2.0,0.5],"size_m":{size},"yaw_rad":0.0}},
                "intelligent_index":null,"speed_mps":0.0}}]}}"#
            )
        };
        assert_eq!(
            parse_world(&world("[4.0,2.0,1.5]"), p)
                .unwrap()
                .objects
                .len(),
            1
        );
        // 1e39 is a valid JSON number and infinite as f32; a zero side is no body.
        for size in ["[1e39,2.0,1.5]", "[4.0,0.0,1.5]"] {
            let e = parse_world(&world(size), p).unwrap_err().to_string();
            assert!(e.contains("w.json: `objects[0].world_box`"), "{e}");
        }
    }
}
