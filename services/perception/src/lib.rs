//! The vehicle's point-cloud detector Φ(·|w): targets, losses, decode, optimiser, augmentation
//! and weights I/O around the sparse-convolution network.

pub mod augment;
pub mod config;
pub mod dataset;
pub mod decode;
pub mod loss;
pub mod metrics;
pub mod network;
pub mod optim;
pub mod sparse;
pub mod targets;
pub mod voxel;
pub mod weights;
