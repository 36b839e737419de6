//! The node processes of the INVS runtime: the world (frame clock, LiDAR, truth), a vehicle
//! (detector, and its side of federated learning in [`vehicle_fl`]), a fleet of noise-model
//! vehicles in one process ([`fleet`], synthetic load) and the edge (fusion, and its FL rounds
//! in [`fl_edge`]). Each runs one blocking WaitSet loop that does not allocate or
//! lock, around a testable core (inputs in, actions out) with the I/O in a thin shell. They talk
//! only through invs-transport; the orchestration that starts them is invs-realtime.

pub mod detector;
pub mod edge;
pub mod fl_edge;
pub mod fleet;
pub mod recorded_lists;
pub mod sim_world;
pub mod vehicle;
pub mod vehicle_fl;
pub mod world;

pub use invs_learner::convert::{
    box_from_truth, detection_from_map, detection_from_msg, detection_to_msg, pose_from_msg,
    pose_to_msg,
};
pub use invs_learner::learner;
use invs_transport::clock::{Clock, SystemClock};
use std::sync::Arc;

/// What every node needs to join a run.
#[derive(Debug, Clone)]
pub struct NodeContext {
    pub cfg: invs_scenario::Config,
    pub domain: invs_transport::Domain,
    /// 0 = adopt the run id of the world's samples (nodes started by hand).
    pub run_id: u64,
    /// Every timestamp and time decision of the node (a manual clock in tests and replay).
    pub clock: Arc<dyn Clock>,
    /// `node --replay-clock`: the node runs on the clock of `invs-runtime replay`
    /// ([`crate::replay_clock`]) instead of `clock`, woken only by its steps.
    pub replay_clock: bool,
}

impl NodeContext {
    /// A node of a real run: the system clock.
    pub fn new(cfg: invs_scenario::Config, domain: invs_transport::Domain, run_id: u64) -> Self {
        Self {
            cfg,
            domain,
            run_id,
            clock: SystemClock::shared(),
            replay_clock: false,
        }
    }

    /// This node follows the replayer's clock ([`invs_transport::replay_clock::ClockFollower`]).
    pub fn following_replay(mut self) -> Self {
        self.replay_clock = true;
        self
    }
}
