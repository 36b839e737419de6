//! Runs of many runs, or of runs under faults: the chaos soak and the scale sweep over K. (The
//! multi-host orchestration still lives in the CLI's `multihost` command.)

pub mod chaos;
pub mod scale;
