//! invs-learner, the vehicle's side of FL, without iceoryx2 (the vehicle node, invs-nodes'
//! `vehicle_fl`, feeds it): the training-frame capture with its KD labels and the local-training
//! worker ([`learner`]), and the conversions between the wire messages and the geometry types
//! ([`convert`]).
//! Not to be confused with invs-learning: FL itself (FedAvg server, aggregation, KD labels).

pub mod convert;
pub mod learner;
