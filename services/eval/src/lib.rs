//! Evaluation: KITTI-like AP (R40 / R11, BEV / 3D, any IoU threshold) exactly as DESIGN.md §8
//! defines it, the paper's breakdown bins (SR/MR/LR, NO/PO/LO, LD/HD) from the simulator's
//! metadata, loading of KITTI label directories, and a detector-noise model that is test data.

pub mod ap;
pub mod bins;
pub mod compare;
pub mod dataset;
pub mod synthetic;

pub use ap::{ApResult, EvalFrame, IouKind, average_precision};
pub use bins::{
    Bin, BinReport, TruthObject, VehicleFrame, evaluate_all_bins, evaluate_bin, frame_is_dense,
};
