//! Three-stage map fusion (the paper's Alg. 1, made exact in DESIGN.md §6) and its baselines.
//!
//! 1. every local object goes to the world frame with its sender's `world_from_vehicle`;
//! 2. DBSCAN (eps inclusive, `min_samples`) on a spatial grid, over the 7-D box distance
//!    √(Δx² + Δy² + Δz² + Δl² + Δw² + Δh² + δ²) with δ the axial heading difference in
//!    [0, π/2] (the authors' clustering space without its seam; [`Association::Box`], the
//!    default) or over BEV centres only ([`Association::Centre`]);
//! 3. per cluster, weights γ = p/Σp: centre and size Σγ·u, yaw the weighted circular mean after
//!    π-alignment to the heaviest member, score q = Σγ·p (or the configured [`ScoreRule`]);
//! 4. greedy pruning by q: a box whose 3D IoU with a kept box exceeds δ is dropped.
//!
//! The baselines ([`Method::Mean`], [`Method::MaxScore`]) share the clusters and the pruning.
//! [`Fuser`] keeps its buffers between frames (no allocation after warm-up); [`fuse_frame`] is
//! the allocating one-shot form.

pub mod config;
pub mod dbscan;
mod fuse;
pub mod grid;
pub mod local_maps;

pub use config::{Association, AverageGate, FusionConfig, ScoreRule};
pub use fuse::{
    Assignment, FusedMap, FusedObject, Fuser, FusionStats, Method, Rejection, VehicleInput,
    association_distance_sq, axial_heading_diff_rad, fuse_frame,
};
