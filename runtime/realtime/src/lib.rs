//! invs-realtime: one run of the INVS system on one host (or as namespaced hosts on one
//! machine), from the domain check to the report. [`run`] holds the orchestrator, the
//! supervisor of the node processes, memory and /proc readers, and the hook a campaign of faults
//! acts through; [`observe`] the monitor, its deadline accounting, the latency statistics and
//! the live AP; [`report`] report.json (its `chaos` section included) and the latency plot.
//!
//! Not to be confused with: invs-campaigns (many runs, or runs under faults: the chaos soak,
//! the scale sweep over K, the multi-host orchestration — all built on this crate's one run);
//! invs-nodes (the node processes themselves); invs-transport (iceoryx2 operations, clock,
//! names); invs-replay (record and replay); the command-line front end is `invs-runtime`
//! (runtime/cli).

pub mod observe;
pub mod report;
pub mod run;
