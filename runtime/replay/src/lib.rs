//! Record and replay of INVS runs, over invs-record's MCAP files: the [`recorder`] copies every
//! sample of a run's services into a recording (a thread of the orchestrator, or
//! `invs-runtime record` attached to a running system), and the replay [`driver`] publishes one
//! node's recorded inputs into a fresh prefix on the replayer's clock, lets the real node run
//! on them and compares its outputs with the recorded ones (`invs-runtime replay`);
//! [`points_in`] runs the same vehicle node on real LiDAR (`invs-runtime replay --points`).
//!
//! Not to be confused with invs-experiment's `replay` (rehearsal of source data during FL).

pub mod driver;
pub mod points_in;
pub mod recorder;
