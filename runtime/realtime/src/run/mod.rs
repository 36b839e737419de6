//! Running the system on one host: the orchestrator (one `invs-runtime --config` run, from the
//! domain check to the report), the hook a campaign of faults acts through inside a run, the
//! supervisor of the node processes, the live view's process, and the memory and /proc
//! readers that watch them.
//! Not the `invs-runtime --config` command's arguments (invs-runtime's `commands::run`).

pub mod campaign;
pub mod memory;
pub mod orchestrator;
pub mod procfs;
pub mod supervisor;
pub mod viewer_child;
