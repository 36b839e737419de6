//! Watching a run from outside its nodes: the monitor (a subscriber of every service), its
//! deadline accounting, the latency statistics, the live AP and, after a live-FL run, the
//! shadow pass that scores the test phase again with w⁰.

pub mod accounting;
pub mod live_ap;
pub mod monitor;
pub mod shadow;
pub mod stats;
