//! invs-campaigns: runs of many runs, or of runs under faults, each built on invs-realtime's
//! one run ([`invs_realtime::run::orchestrator`]): [`chaos`] (the chaos soak's plan, seeded
//! schedule, faults and miss accounting, acting inside the run through
//! [`invs_realtime::run::campaign::FaultCampaign`]), [`soak`] (the long run and its
//! `soak.json`), [`scale`] (the sweep over K and its cost curve) and [`multihost`] (the system as
//! K + 1 namespaced hosts joined by invs-bridge).
//!
//! Not to be confused with: invs-realtime (one run: orchestrator, supervisor, monitor and the
//! report, whose `chaos` section's types live there); invs-experiment and invs-suite (the
//! offline FL experiment and its claims over scenarios, no real-time run); invs-bridge (the
//! zenoh link between hosts, which [`multihost`] only starts). The `invs-runtime soak`,
//! `scale` and `multihost` commands (runtime/cli) are thin calls into this crate.

pub mod chaos;
pub mod multi_edge;
pub mod multihost;
pub mod scale;
pub mod soak;
