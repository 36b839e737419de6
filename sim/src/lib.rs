//! The crossroad world that stands in for CARLA.

pub mod config;
