//! The INVS runtime's orchestration: [`run`] (the orchestrator, the supervisor of the node
//! processes, memory and /proc readers), [`observe`] (the monitor, its deadline accounting, the
//! latency statistics, the live AP), [`report`] (report.json and the latency plot) and
//! [`campaigns`] (chaos soak, scale sweep, multi-host). The nodes themselves are invs-nodes, the
//! transport and clock invs-transport, record and replay invs-replay; the command-line front end
//! is `invs-runtime` (runtime/cli).

pub mod campaigns;
pub mod observe;
pub mod report;
pub mod run;
