//! Three-stage map fusion (paper Alg. 1) and its baselines.

pub mod config;
