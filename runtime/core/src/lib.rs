//! The INVS runtime: configuration, the iceoryx2 transport, the frame clock, deadlines, latency
//! histograms and the supervisor, plus the command-line front end of every tool.

pub mod clock;
pub mod commands;
pub mod config;
pub mod experiment;
pub mod monitor;
pub mod nodes;
pub mod orchestrator;
pub mod plot;
pub mod raster;
pub mod report;
pub mod runtime_config;
pub mod stats;
pub mod supervisor;
pub mod transport;
