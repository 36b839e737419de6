//! The simulator's data, one home below the evaluation and the detector: the ground-truth types
//! ([`truth`]), the export layout the simulator writes ([`layout`]) and the one reader of that
//! layout and of KITTI folders ([`read`], one error type: [`DatasetError`]).
//!
//! The simulator (`invs-sim`) fills and writes these types; the detector's training
//! (`invs-perception`), the evaluation (`invs-eval`), the experiment and the CLI read them back
//! through [`read`].

pub mod layout;
pub mod read;
pub mod truth;

pub use read::{
    DatasetError, SimExport, SimFrame, comparison_box, frame_stems, list_files,
    read_calib_or_virtual, read_car_boxes, read_detections, read_meta, read_scored_labels,
    read_training_boxes, read_world, sequence_dirs, sim_vehicle_dirs,
};
pub use truth::{
    MIN_POINTS_SEEN, ObjectView, VehicleFrameMeta, VehicleKind, Viewers, WorldFrameTruth,
    WorldObject,
};
