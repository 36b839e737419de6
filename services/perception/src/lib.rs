//! The vehicle's point-cloud detector Φ(·|w): voxelizer and sparse-convolution network
//! (`voxel`, `sparse`, `network`), and around it the targets, losses, decode, optimiser,
//! augmentation, weights I/O, datasets and the training loop.

pub mod augment;
pub mod config;
pub mod dataset;
pub mod decode;
pub mod detector;
pub mod frame;
pub mod ground;
pub mod loss;
pub mod metrics;
pub mod network;
pub mod noise_model;
pub mod optim;
pub mod paste;
pub mod pretrain;
pub mod sparse;
pub mod targets;
pub mod train;
pub mod voxel;
pub mod weights;

pub use decode::{DecodeParams, Decoder};
pub use detector::Detector;
pub use network::{Network, NetworkConfig};
