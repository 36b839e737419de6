//! The three kinds of node process: the world (frame clock, LiDAR, truth), a vehicle (detector)
//! and the edge (fusion). Each runs one blocking WaitSet loop that does not allocate or lock.

pub mod edge;
pub mod fl_edge;
pub mod sim_world;
pub mod vehicle;
pub mod vehicle_fl;
pub mod world;

use crate::clock::{Clock, SystemClock};
pub use invs_learner::convert::{
    box_from_truth, detection_from_map, detection_from_msg, detection_to_msg, pose_from_msg,
    pose_to_msg,
};
pub use invs_learner::learner;
use std::sync::Arc;

/// What every node needs to join a run.
#[derive(Debug, Clone)]
pub struct NodeContext {
    pub cfg: invs_scenario::Config,
    pub domain: crate::transport::Domain,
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
    pub fn new(cfg: invs_scenario::Config, domain: crate::transport::Domain, run_id: u64) -> Self {
        Self {
            cfg,
            domain,
            run_id,
            clock: SystemClock::shared(),
            replay_clock: false,
        }
    }

    /// This node follows the replayer's clock ([`crate::replay_clock::ClockFollower`]).
    pub fn following_replay(mut self) -> Self {
        self.replay_clock = true;
        self
    }
}

/// How often a replayed node's WaitSet returns without a step, in real time: only to notice a
/// termination request; such a wake-up changes nothing.
pub(crate) const REPLAY_POLL: std::time::Duration = std::time::Duration::from_millis(500);

/// Result of one WaitSet wake-up: whether the loop should end.
///
/// `Interrupt` is not a stop: Linux returns EINTR from a blocking wait after SIGSTOP/SIGCONT
/// (job control, a debugger, a frozen cgroup) without any signal handler running, and iceoryx2
/// reports that as `Interrupt`. A real SIGINT/SIGTERM is caught by iceoryx2's handler, and the
/// next wait returns `TerminationRequest`.
pub(crate) fn should_stop(r: &iceoryx2::waitset::WaitSetRunResult) -> bool {
    use iceoryx2::waitset::WaitSetRunResult as R;
    matches!(r, R::TerminationRequest | R::StopRequest)
}
