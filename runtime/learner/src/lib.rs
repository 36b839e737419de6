//! A vehicle's side of federated learning, without iceoryx2 (the vehicle node of invs-realtime
//! feeds it): the training-frame capture with its KD labels and the local-training worker
//! ([`learner`]), and the conversions between the wire messages and the geometry types
//! ([`convert`]).

pub mod convert;
pub mod learner;
