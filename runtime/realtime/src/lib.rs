//! The real-time INVS runtime: the iceoryx2 transport (typed send / receive operations), the
//! clock seam ([`clock::Clock`]: the system clock, or a manual one for tests and replay) and
//! the frame clock, deadlines, latency histograms, the world, vehicle and edge nodes (each a
//! testable core plus a thin I/O shell), the supervisor, the live monitor and the run report.
//! The command-line front end is `invs-runtime` (runtime/cli).

pub mod chaos;
pub mod live_ap;
pub mod memory;
pub mod monitor;
pub mod orchestrator;
pub mod plot;
pub mod report;
pub mod scale;
pub mod stats;
pub mod supervisor;
