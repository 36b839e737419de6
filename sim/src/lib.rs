//! The world that stands in for CARLA: a junction with lanes (a crossroad, a T-junction, or a
//! city grid of junctions joined by roads), turning traffic of shaped vehicles, buildings that
//! occlude, one angular-grid LiDAR per intelligent vehicle, exact ground truth and
//! KITTI-format export.
//!
//! ```no_run
//! use invs_sim::{World, config::*};
//! let mut w = World::new(&ScenarioConfig::default(), &TrafficConfig::default(), &LidarConfig::default())?;
//! let mut cloud = Vec::new();
//! w.scan(0, |_, p| cloud.push(p));
//! let meta = w.vehicle_meta(0);
//! w.step();
//! # Ok::<(), invs_sim::SimError>(())
//! ```

pub mod building;
pub mod clutter;
pub mod config;
pub mod export;
pub mod layout;
pub mod lidar;
pub mod map;
pub mod noise;
pub mod render;
pub mod scene;
pub mod shapes;
pub mod traffic;
pub mod visibility;
mod world;

/// The truth types live in `invs-dataset` (their one home); re-exported for the simulator's users.
pub use invs_dataset::truth;

pub use visibility::SeenObject;
pub use world::{MIN_POINTS_SEEN, World};

/// Why a world could not be built.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid configuration: {0}")]
    Config(#[from] invs_config::FieldError),
    #[error("cannot place the vehicles: {0}")]
    Placement(String),
    #[error("traffic.gps_sigma_m / gps_sigma_deg: {0}")]
    GpsNoise(#[from] rand_distr::NormalError),
}
