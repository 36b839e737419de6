//! The crossroad world that stands in for CARLA.

pub mod config;
pub mod truth;
