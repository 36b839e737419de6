//! Evaluation: KITTI-like AP (R40 / R11, BEV / 3D, any IoU threshold) exactly as DESIGN.md §8
//! defines it, the paper's breakdown bins (SR/MR/LR, NO/PO/LO, LD/HD), the one per-vehicle map
//! rule ("vehicle k's map, cropped and scored", [`map`]) that the live monitor, the experiment
//! and `fuse`/`eval` share, loading of KITTI label directories, the KITTI benchmark's
//! difficulty levels for real labels ([`kitti`]), and a detector-noise model that is test data.
//!
//! A leaf above `invs-geometry`, `invs-kitti` and `invs-dataset` only: whoever compares fusion schemes or
//! detectors (the experiment, the CLI, the detector's training) sits above it.

pub mod ap;
pub mod bins;
pub mod dataset;
pub mod kitti;
pub mod map;
pub mod synthetic;

pub use ap::{
    ApResult, EvalFrame, FrameMatches, IouKind, Outcome, SortedMatches, average_precision,
};
pub use bins::{
    ApPair, Bin, BinReport, TruthObject, VehicleFrame, evaluate_all_bins, evaluate_bin,
    frame_is_dense,
};
pub use kitti::Difficulty;
pub use map::{BoxLimits, EGO_IOU, MapRule, Region, VehicleMap, VehicleTruth};
