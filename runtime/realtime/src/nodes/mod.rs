//! The three kinds of node process: the world (frame clock, LiDAR, truth), a vehicle (detector)
//! and the edge (fusion). Each runs one blocking WaitSet loop that does not allocate or lock.

pub mod edge;
pub mod fl_edge;
pub mod learner;
pub mod sim_world;
pub mod vehicle;
pub mod vehicle_fl;
pub mod world;

use crate::clock::{Clock, SystemClock};
use invs_geometry::{Detection, Pose};
use invs_msgs::{MapObject, ObjectMsg, PoseMsg, TruthObject};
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
}

impl NodeContext {
    /// A node of a real run: the system clock.
    pub fn new(cfg: invs_scenario::Config, domain: crate::transport::Domain, run_id: u64) -> Self {
        Self {
            cfg,
            domain,
            run_id,
            clock: SystemClock::shared(),
        }
    }
}

pub fn pose_to_msg(p: &Pose) -> PoseMsg {
    PoseMsg {
        x_m: p.x_m,
        y_m: p.y_m,
        z_m: p.z_m,
        yaw_rad: p.yaw_rad,
    }
}

pub fn pose_from_msg(p: &PoseMsg) -> Pose {
    Pose::new(p.x_m, p.y_m, p.z_m, p.yaw_rad)
}

pub fn detection_to_msg(d: &Detection, id: u32) -> ObjectMsg {
    let b = &d.bbox;
    ObjectMsg {
        center_m: b.center_m.to_array(),
        size_m: b.size_m.to_array(),
        yaw_rad: b.yaw_rad,
        score: d.score,
        id,
        _reserved: 0,
    }
}

pub fn detection_from_msg(o: &ObjectMsg) -> Detection {
    Detection::new(
        invs_geometry::Box3d::new(o.center_m.into(), o.size_m.into(), o.yaw_rad),
        o.score,
    )
}

pub fn detection_from_map(o: &MapObject) -> Detection {
    Detection::new(
        invs_geometry::Box3d::new(o.center_m.into(), o.size_m.into(), o.yaw_rad),
        o.score,
    )
}

pub fn box_from_truth(o: &TruthObject) -> invs_geometry::Box3d {
    invs_geometry::Box3d::new(o.center_m.into(), o.size_m.into(), o.yaw_rad)
}

/// Result of one WaitSet wake-up: whether the loop should end.
pub(crate) fn should_stop(r: &iceoryx2::waitset::WaitSetRunResult) -> bool {
    use iceoryx2::waitset::WaitSetRunResult as R;
    matches!(r, R::Interrupt | R::TerminationRequest | R::StopRequest)
}
