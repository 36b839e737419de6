//! Watching a run from outside its nodes: the monitor (a subscriber of every service), its
//! deadline accounting, the latency statistics and the live AP.

pub mod accounting;
pub mod live_ap;
pub mod monitor;
pub mod stats;
