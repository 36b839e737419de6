//! The vehicle's point-cloud detector Φ(·|w).

pub mod config;
