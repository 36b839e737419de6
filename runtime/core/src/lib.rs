//! The INVS runtime: configuration, the iceoryx2 transport, the frame clock, deadlines, latency
//! histograms and the supervisor, plus the command-line front end of every tool.

pub mod commands;
pub mod config;
pub mod runtime_config;
