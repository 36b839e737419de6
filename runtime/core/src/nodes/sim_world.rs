//! The simulator as the world node's [`WorldSource`](super::world::WorldSource).

use super::world::WorldSource;
use crate::config::Config;

/// The crossroad simulator of `invs-sim`.
pub fn make(cfg: &Config) -> anyhow::Result<Unavailable> {
    let _ = cfg;
    anyhow::bail!(
        "the world node needs invs-sim's World, which this build does not provide yet \
         (scenario {:?})",
        cfg.scenario.name
    )
}

/// Placeholder type until `invs_sim::World` exists; never constructed.
pub enum Unavailable {}

impl WorldSource for Unavailable {
    fn num_intelligent(&self) -> usize {
        match *self {}
    }
    fn max_points_per_scan(&self) -> usize {
        match *self {}
    }
    fn frame(&self) -> u32 {
        match *self {}
    }
    fn step(&mut self) {
        match *self {}
    }
    fn reported_world_from_vehicle(&self, _k: usize) -> invs_geometry::Pose {
        match *self {}
    }
    fn scan<F: FnMut(usize, [f32; 4])>(&mut self, _k: usize, _sink: F) -> usize {
        match *self {}
    }
    fn truth(&mut self, _out: &mut invs_msgs::TruthList) {
        match *self {}
    }
}
