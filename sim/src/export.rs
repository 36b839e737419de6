//! KITTI-format export of a scenario, one folder per intelligent vehicle (`velodyne/`,
//! `label_2/`, `calib/`, `meta/`) plus `world/`, in the layout [`invs_dataset::layout`] defines
//! and [`invs_dataset::read`] reads back.
//!
//! Simulation and casting run on the calling thread while a second thread formats and writes
//! the files, so both cores work.

use crate::truth::{VehicleFrameMeta, WorldFrameTruth};
use crate::{MIN_POINTS_SEEN, World};
use invs_dataset::layout;
use invs_kitti::{Calib, KittiError, KittiLabel, VIRTUAL_IMAGE_HEIGHT_PX, VIRTUAL_IMAGE_WIDTH_PX};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Kitti(#[from] KittiError),
    #[error("cannot serialise {what}: {source}")]
    Json {
        what: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("the writer thread panicked")]
    WriterPanicked,
}

/// Everything written for one frame.
#[derive(Debug, Clone)]
pub struct FrameBundle {
    pub frame: u32,
    pub world: WorldFrameTruth,
    /// Per intelligent vehicle: its cloud and its metadata.
    pub vehicles: Vec<(Vec<[f32; 4]>, VehicleFrameMeta)>,
}

/// Totals of an export.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ExportSummary {
    pub frames: u32,
    pub points: u64,
    pub labels: u64,
}

/// Casts every vehicle's LiDAR for the world's current frame and gathers the truth.
pub fn capture(world: &mut World) -> FrameBundle {
    let clouds: Vec<Vec<[f32; 4]>> = (0..world.num_intelligent())
        .map(|k| {
            let mut cloud = Vec::with_capacity(world.max_points_per_scan());
            world.scan_into(k, &mut cloud);
            cloud
        })
        .collect();
    // Every scan of the frame is cast, so `seen_by` is complete.
    let vehicles = clouds
        .into_iter()
        .enumerate()
        .map(|(k, c)| (c, world.vehicle_meta(k)))
        .collect();
    FrameBundle {
        frame: world.frame(),
        world: world.world_truth(),
        vehicles,
    }
}

/// KITTI occlusion level from the visibility (0 fully visible … 2 largely occluded).
pub fn occlusion_level(visibility: f32) -> i32 {
    if visibility >= 0.7 {
        0
    } else if visibility >= 0.3 {
        1
    } else {
        2
    }
}

/// The `label_2` lines of one vehicle and frame: objects in its region that its own cloud
/// has at least [`MIN_POINTS_SEEN`] points on, every kind labelled `Car`.
pub fn labels(meta: &VehicleFrameMeta, calib: &Calib) -> Vec<KittiLabel> {
    meta.objects
        .iter()
        .filter(|o| o.points >= MIN_POINTS_SEEN)
        .map(|o| {
            let mut l = invs_kitti::label_from_box(
                &o.vehicle_box,
                None,
                calib,
                VIRTUAL_IMAGE_WIDTH_PX,
                VIRTUAL_IMAGE_HEIGHT_PX,
            );
            l.occluded = occlusion_level(o.visibility);
            l
        })
        .collect()
}

fn write(path: PathBuf, bytes: &[u8]) -> Result<(), ExportError> {
    std::fs::write(&path, bytes).map_err(|source| ExportError::Io { path, source })
}

fn mkdir(path: PathBuf) -> Result<(), ExportError> {
    std::fs::create_dir_all(&path).map_err(|source| ExportError::Io { path, source })
}

/// Creates the folder tree for `k_n` vehicles.
pub fn create_dirs(out: &Path, k_n: usize) -> Result<(), ExportError> {
    mkdir(out.join(layout::WORLD_DIR))?;
    for k in 0..k_n as u32 {
        for sub in layout::SEQUENCE_DIRS {
            mkdir(layout::vehicle_dir(out, k).join(sub))?;
        }
    }
    Ok(())
}

/// Writes one frame's files; returns the number of labels written.
pub fn write_bundle(
    out: &Path,
    b: &FrameBundle,
    calib: &Calib,
    calib_text: &str,
) -> Result<u64, ExportError> {
    let name = layout::frame_stem(b.frame);
    let json = serde_json::to_vec(&b.world).map_err(|source| ExportError::Json {
        what: "world truth",
        source,
    })?;
    write(layout::world_path(out, &name), &json)?;
    let mut n_labels = 0;
    for (k, (cloud, meta)) in b.vehicles.iter().enumerate() {
        let dir = layout::vehicle_dir(out, k as u32);
        write(
            layout::velodyne_path(&dir, &name),
            &invs_kitti::velodyne_bytes(cloud),
        )?;
        let ls = labels(meta, calib);
        n_labels += ls.len() as u64;
        write(
            layout::label_path(&dir, &name),
            invs_kitti::format_labels(&ls).as_bytes(),
        )?;
        write(layout::calib_path(&dir, &name), calib_text.as_bytes())?;
        let json = serde_json::to_vec(meta).map_err(|source| ExportError::Json {
            what: "vehicle metadata",
            source,
        })?;
        write(layout::meta_path(&dir, &name), &json)?;
    }
    Ok(n_labels)
}

/// Exports `frames` frames starting at the world's current frame (stepping it between frames).
/// `progress(done)` is called after each frame is written.
pub fn export(
    world: &mut World,
    out: &Path,
    frames: u32,
    mut progress: impl FnMut(u32),
) -> Result<ExportSummary, ExportError> {
    create_dirs(out, world.num_intelligent())?;
    // The clouds' frame, for readers that move them into a detector's (invs_perception::frame).
    let sensor = invs_dataset::read::SensorInfo {
        sensor_height_m: world.lidar_config().mount_height_m,
    };
    let json = serde_json::to_vec(&sensor).map_err(|source| ExportError::Json {
        what: "sensor declaration",
        source,
    })?;
    write(out.join(layout::SENSOR_FILE), &json)?;
    let calib = Calib::virtual_camera();
    let calib_text = calib.to_text();
    let (tx, rx) = crossbeam::channel::bounded::<FrameBundle>(4);
    let (done_tx, done_rx) = crossbeam::channel::unbounded::<Result<u64, ExportError>>();
    let mut summary = ExportSummary::default();
    crossbeam::thread::scope(|scope| -> Result<(), ExportError> {
        let (calib, calib_text) = (&calib, &calib_text);
        scope.spawn(move |_| {
            for b in rx {
                let r = write_bundle(out, &b, calib, calib_text);
                let failed = r.is_err();
                if done_tx.send(r).is_err() || failed {
                    break;
                }
            }
        });
        let mut written = 0;
        let mut drain = |summary: &mut ExportSummary, block: bool| -> Result<(), ExportError> {
            loop {
                let r = if block {
                    done_rx.recv().map_err(|_| ExportError::WriterPanicked)
                } else {
                    match done_rx.try_recv() {
                        Ok(r) => Ok(r),
                        Err(_) => return Ok(()),
                    }
                };
                summary.labels += r??;
                written += 1;
                summary.frames = written;
                progress(written);
                if block {
                    return Ok(());
                }
            }
        };
        for f in 0..frames {
            if f > 0 {
                world.step();
            }
            let b = capture(world);
            summary.points += b.vehicles.iter().map(|v| v.0.len() as u64).sum::<u64>();
            if tx.send(b).is_err() {
                // The writer stopped: its error is waiting in `done_rx`.
                break;
            }
            drain(&mut summary, false)?;
        }
        drop(tx);
        while summary.frames < frames {
            drain(&mut summary, true)?;
        }
        Ok(())
    })
    .map_err(|_| ExportError::WriterPanicked)??;
    Ok(summary)
}
