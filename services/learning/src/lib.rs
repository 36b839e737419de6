//! Federated averaging and knowledge distillation (paper Alg. 2 and 3, DESIGN.md §7).
//!
//! - [`model`]: the model as FL sees it — a flat `f32` vector plus a [`Manifest`] of tensor
//!   names and shapes; conversions from/to per-tensor buffers (e.g. the detector's parameters).
//! - [`aggregate`]: FedAvg weighted by sample counts, coordinate median, trimmed mean, the
//!   FedProx proximal gradient, and per-upload validation with typed [`RejectReason`]s.
//! - [`fedavg_stream`]: [`FedAvgAccumulator`], FedAvg folded upload by upload into one f64
//!   accumulator (the server's streaming path for rounds of many clients).
//! - [`round`]: [`FlServer`], the edge's round protocol (minimum clients, timeout,
//!   `accept_failures`, deterministic client order, round stats).
//! - [`wire`]: the byte format of uploads and of the global-model broadcast.
//! - [`kd`]: perfect-FL (teacher) and EDFL (ensemble) labels.
//! - [`discover`]: EDFL labels for the clusters no label explains (`kd_discover`).
//! - [`label_refiner`]: [`LabelRefiner`], refinement + discovery + size prior per vehicle.
//! - [`refine`]: EDFL labels refined on the vehicle's own points (`kd_refine`).
//! - [`student`]: the student-set rule (`student_mask` on a fused frame with feature `fusion`).
//! - `perception` (feature `perception`): conversions from/to the detector's `Param` tensors.
//! - `local` (feature `perception`): [`local::LocalTrainer`], the FL client's local round
//!   (used by the offline experiment and the live vehicle alike).
//!
//! A pure library: no transport, no clock, no iceoryx2.

pub mod aggregate;
pub mod cluster;
pub mod config;
pub mod discover;
pub mod fedavg_stream;
pub mod kd;
pub mod label_refiner;
#[cfg(feature = "perception")]
pub mod local;
pub mod model;
#[cfg(feature = "perception")]
pub mod perception;
pub mod refine;
pub mod round;
pub mod student;
#[cfg(test)]
mod test_cloud;
pub mod wire;

pub use aggregate::{
    AggregateError, Aggregator, RejectKind, RejectReason, ValidationConfig, add_proximal_grad,
    fedavg_into, l2_distance, median_into, proximal_loss, trimmed_mean_into, validate_update,
};
pub use config::{AggregatorKind, KdMode, KdRelabel, LearningConfig};
pub use discover::{DiscoverParams, DiscoverScratch, Discovered, discover_labels};
pub use fedavg_stream::FedAvgAccumulator;
pub use kd::{
    DetectionRegion, EdflParams, LabelStats, PointCounter, TeacherParams, TeacherScope, TruthView,
    edfl_labels, teacher_labels, teacher_labels_world,
};
pub use label_refiner::{LabelRefiner, MeasuredFrame, RefinerStats};
pub use model::{GlobalModel, Manifest, ModelError, ModelUpdate, TensorSpec};
pub use refine::{
    RefineParams, RefineScratch, RefineStats, SizePrior, complete_length, refine_labels,
};
pub use round::{FlServer, RoundError, RoundPolicy, RoundStats, RoundStatus, SkipReason};
#[cfg(feature = "fusion")]
pub use student::student_mask;
pub use student::{box_l2_diff, differs};
pub use wire::{DecodeError, PayloadKind, WireHeader};
