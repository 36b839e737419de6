//! `[runtime]` section: the real-time loop, iceoryx2 domain and supervision.

use invs_config::{FieldError, Validate, check_range};
use serde::{Deserialize, Serialize};

/// What a vehicle node runs on its clouds: `[runtime] detector` (the one key for it; issue 31
/// calls it `[vehicle] detector`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VehicleDetector {
    /// The learned sparse-conv detector with `[detector] weights` (the product).
    Learned,
    /// No detector: vehicles publish empty lists. Only for transport and timing checks; the
    /// report says so and its AP is meaningless.
    None,
    /// Synthetic load: no clouds and no network. The world sends each vehicle what it could
    /// see (a coarse visibility cast) and the vehicle makes its object list from it through
    /// the shipped detector's measured error model (`noise_model`); vehicles are hosted many
    /// per process (`fleet_vehicles_per_process`), each with its own node and services, so
    /// the edge sees exactly what it would of separate vehicles. Every report says
    /// "synthetic load (noise-model)".
    #[serde(rename = "noise-model")]
    NoiseModel,
    /// Synthetic load: no clouds and no network. Each vehicle publishes, frame by frame, the
    /// list it published in a recording (`recorded_lists`, made by `--record` of a run of the
    /// same scenario and seed). Hosted in fleet processes as "noise-model" is, and the world
    /// sends the same seen lists (their headers pace the vehicles; their truth masks score
    /// the maps). Every report says "synthetic load (recorded lists)".
    Recorded,
}

impl VehicleDetector {
    /// The label every report of such a run carries (`None`: real detectors).
    pub fn synthetic_load(self) -> Option<&'static str> {
        match self {
            VehicleDetector::NoiseModel => Some("synthetic load (noise-model)"),
            VehicleDetector::Recorded => Some("synthetic load (recorded lists)"),
            VehicleDetector::Learned | VehicleDetector::None => None,
        }
    }

    /// Vehicles hosted many per process (`node fleet`), paced by the world's seen lists
    /// instead of clouds: "noise-model" and "recorded".
    pub fn fleet_hosted(self) -> bool {
        matches!(
            self,
            VehicleDetector::NoiseModel | VehicleDetector::Recorded
        )
    }

    pub const ALL: [VehicleDetector; 4] = [
        VehicleDetector::Learned,
        VehicleDetector::None,
        VehicleDetector::NoiseModel,
        VehicleDetector::Recorded,
    ];

    /// The detector of a config-file name (`None` for an unknown one).
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.name() == name)
    }

    /// Where a synthetic load's lists come from, for reports (`None`: a detector makes them).
    pub fn lists_origin(self) -> Option<&'static str> {
        match self {
            VehicleDetector::NoiseModel => Some("sampled from the detector's error model"),
            VehicleDetector::Recorded => {
                Some("published again from a recording of this world (`recorded_lists`)")
            }
            VehicleDetector::Learned | VehicleDetector::None => None,
        }
    }

    /// The name in the config file (`learned`, `none`, `noise-model`, `recorded`).
    pub fn name(self) -> &'static str {
        match self {
            VehicleDetector::Learned => "learned",
            VehicleDetector::None => "none",
            VehicleDetector::NoiseModel => "noise-model",
            VehicleDetector::Recorded => "recorded",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// The edge fuses a frame when all lists are in or this long after capture (ms), for the
    /// scenario's own fleet (`[traffic] intelligent_vehicles`); see `fusion_bound_max_ms`.
    pub fusion_bound_ms: f64,
    /// The latest the bound grows to when `--vehicles K` runs more intelligent vehicles than
    /// the scenario's K₀ (ms). K detectors sharing the same cores deliver their lists about
    /// K/K₀ times later, so the bound grows in proportion, `fusion_bound_ms · K/K₀`, up to
    /// this, which keeps the rest of the frame for fusing and publishing before the deadline.
    /// It never lowers the bound; equal to `fusion_bound_ms`, the bound stays fixed.
    pub fusion_bound_max_ms: f64,
    /// iceoryx2 `global.prefix` of the run's domain; `--prefix` overrides it.
    pub prefix: String,
    pub detector: VehicleDetector,
    /// Restart a node that dies (vehicle or edge; the world too, continuing the frame count).
    pub restart: bool,
    /// Delay before a restart (ms).
    pub restart_delay_ms: u64,
    /// Restarts per node before the supervisor gives up on it.
    pub max_restarts: u32,
    /// Capacity of the ring between a real-time loop and its stats thread (records).
    pub stats_ring: usize,
    /// Status-line refresh (ms).
    pub status_interval_ms: u64,
    /// Nice value of the world (the frame clock) and the edge (the map's deadline), where
    /// permitted (a negative value needs CAP_SYS_NICE or root; without it they keep the
    /// runtime's own). When K detectors need more CPU than there is, the vehicles wait — and
    /// shed the frames they cannot make — rather than the tick and the map.
    pub world_edge_nice: i32,
    /// SCHED_FIFO priority (1–99) of the world and the edge, where permitted (root or
    /// CAP_SYS_NICE; without it they stay under the normal scheduler, and nodes.json says
    /// which took); 0 (the default) leaves them to the normal scheduler with `world_edge_nice`.
    /// On a machine shared with other work, the deadline path then runs whenever it is ready,
    /// ahead of everything at normal priority. Off by default: each node blocks on its WaitSet
    /// between frames, but one that spun would hold a core.
    pub world_edge_rt_priority: u32,
    /// Nice value of the vehicle processes. Raising it always works, but on a machine shared
    /// with other work it also puts the detectors behind that work, hence 0.
    pub vehicle_nice: i32,
    /// The world casts the next frame's LiDAR clouds once the fusion bound of the frame it
    /// just sent has passed (when the detectors are done or late anyway), so a tick only sends
    /// them: the simulator's ray casting, which a real sensor does not have, leaves the
    /// frame's critical path. `false` casts every cloud at its tick, one vehicle after another.
    pub cast_ahead: bool,
    /// `detector = "noise-model"`: the error model vehicles sample their lists from.
    pub noise_model: std::path::PathBuf,
    /// `detector = "recorded"`: the recording (`.mcap`, from `--record`) whose object lists
    /// the vehicles publish again.
    pub recorded_lists: std::path::PathBuf,
    /// `detector = "noise-model"` or `"recorded"`: vehicles per fleet process (`node fleet --vehicles a..b`);
    /// K vehicles run in ⌈K / this⌉ processes.
    pub fleet_vehicles_per_process: u32,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            fusion_bound_ms: 35.0,
            fusion_bound_max_ms: 45.0,
            prefix: "invs_".into(),
            detector: VehicleDetector::Learned,
            restart: true,
            restart_delay_ms: 100,
            max_restarts: 20,
            stats_ring: 1 << 16,
            status_interval_ms: 500,
            world_edge_nice: -5,
            world_edge_rt_priority: 0,
            vehicle_nice: 0,
            cast_ahead: true,
            noise_model: "models/noise_model.json".into(),
            recorded_lists: std::path::PathBuf::new(),
            fleet_vehicles_per_process: 128,
        }
    }
}

impl RuntimeConfig {
    /// The fusion bound for `k` intelligent vehicles when the scenario has `k_own` (ms): the
    /// configured bound, grown by `k / k_own` for a larger fleet up to `fusion_bound_max_ms`.
    pub fn fusion_bound_for_fleet_ms(&self, k: u32, k_own: u32) -> f64 {
        if k <= k_own || k_own == 0 {
            return self.fusion_bound_ms;
        }
        let grown = self.fusion_bound_ms * f64::from(k) / f64::from(k_own);
        grown
            .min(self.fusion_bound_max_ms)
            .max(self.fusion_bound_ms)
    }
}

impl Validate for RuntimeConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "fusion_bound_ms", self.fusion_bound_ms, 0.1, 10_000.0)?;
        check_range(
            s,
            "fusion_bound_max_ms",
            self.fusion_bound_max_ms,
            0.1,
            10_000.0,
        )?;
        if self.prefix.is_empty()
            || self.prefix.len() > 64
            || !self
                .prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.')
        {
            return Err(FieldError {
                path: format!("{s}.prefix"),
                message: format!(
                    "{:?} is not a valid iceoryx2 prefix: use 1-64 characters of [A-Za-z0-9_.-]",
                    self.prefix
                ),
            });
        }
        check_range(s, "restart_delay_ms", self.restart_delay_ms, 0, 60_000)?;
        check_range(s, "max_restarts", self.max_restarts, 0, 1_000_000)?;
        check_range(s, "stats_ring", self.stats_ring, 16, 1 << 24)?;
        check_range(s, "status_interval_ms", self.status_interval_ms, 10, 60_000)?;
        check_range(s, "world_edge_nice", self.world_edge_nice, -20, 19)?;
        check_range(
            s,
            "world_edge_rt_priority",
            self.world_edge_rt_priority,
            0,
            99,
        )?;
        check_range(
            s,
            "fleet_vehicles_per_process",
            self.fleet_vehicles_per_process,
            1,
            invs_msgs::MAX_VEHICLES as u32,
        )?;
        if self.detector == VehicleDetector::Recorded && self.recorded_lists.as_os_str().is_empty()
        {
            return Err(FieldError::new(
                format!("{s}.recorded_lists"),
                "detector = \"recorded\" needs the recording to take the lists from: set \
                 `recorded_lists = \"PATH.mcap\"` (a run's `--record` file of the same scenario)",
            ));
        }
        check_range(s, "vehicle_nice", self.vehicle_nice, -20, 19)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_named() {
        RuntimeConfig::default().validate("runtime").unwrap();
        let c = RuntimeConfig {
            prefix: "a/b".into(),
            ..Default::default()
        };
        assert_eq!(c.validate("runtime").unwrap_err().path, "runtime.prefix");
        let c = RuntimeConfig {
            fusion_bound_ms: 0.0,
            ..Default::default()
        };
        assert_eq!(
            c.validate("runtime").unwrap_err().path,
            "runtime.fusion_bound_ms"
        );
        let c = RuntimeConfig {
            vehicle_nice: 20,
            ..Default::default()
        };
        assert_eq!(
            c.validate("runtime").unwrap_err().path,
            "runtime.vehicle_nice"
        );
        let c = RuntimeConfig {
            fusion_bound_max_ms: -1.0,
            ..Default::default()
        };
        assert_eq!(
            c.validate("runtime").unwrap_err().path,
            "runtime.fusion_bound_max_ms"
        );
        let t: RuntimeConfig = toml::from_str("detector = 'none'\nprefix = 'x_'").unwrap();
        assert_eq!(t.detector, VehicleDetector::None);
        let t: RuntimeConfig = toml::from_str("detector = 'noise-model'").unwrap();
        assert_eq!(t.detector, VehicleDetector::NoiseModel);
        assert_eq!(t.detector.name(), "noise-model");
        assert_eq!(
            t.detector.synthetic_load(),
            Some("synthetic load (noise-model)")
        );
        assert_eq!(VehicleDetector::Learned.synthetic_load(), None);
        let c = RuntimeConfig {
            world_edge_rt_priority: 100,
            ..Default::default()
        };
        assert_eq!(
            c.validate("runtime").unwrap_err().path,
            "runtime.world_edge_rt_priority"
        );
        let c = RuntimeConfig {
            fleet_vehicles_per_process: 0,
            ..Default::default()
        };
        assert_eq!(
            c.validate("runtime").unwrap_err().path,
            "runtime.fleet_vehicles_per_process"
        );
        assert!(toml::from_str::<RuntimeConfig>("bogus = 1").is_err());
        let t: RuntimeConfig = toml::from_str("detector = 'recorded'").unwrap();
        assert_eq!(t.detector.name(), "recorded");
        for d in VehicleDetector::ALL {
            assert_eq!(VehicleDetector::from_name(d.name()), Some(d));
            assert_eq!(d.synthetic_load().is_some(), d.lists_origin().is_some());
        }
        assert_eq!(VehicleDetector::from_name("bogus"), None);
        assert!(t.detector.fleet_hosted() && VehicleDetector::NoiseModel.fleet_hosted());
        assert!(!VehicleDetector::Learned.fleet_hosted());
        assert_eq!(
            t.validate("runtime").unwrap_err().path,
            "runtime.recorded_lists"
        );
        let t: RuntimeConfig =
            toml::from_str("detector = 'recorded'\nrecorded_lists = 'r.mcap'").unwrap();
        t.validate("runtime").unwrap();
    }

    #[test]
    fn the_bound_grows_with_the_fleet_up_to_its_maximum() {
        let c = RuntimeConfig::default();
        // The scenario's own fleet and smaller ones keep the configured bound.
        assert_eq!(c.fusion_bound_for_fleet_ms(5, 5), 35.0);
        assert_eq!(c.fusion_bound_for_fleet_ms(1, 5), 35.0);
        // 6 of 5: 35 · 6/5 = 42; 10 of 5 would be 70, capped at 45.
        assert!((c.fusion_bound_for_fleet_ms(6, 5) - 42.0).abs() < 1e-9);
        assert_eq!(c.fusion_bound_for_fleet_ms(10, 5), 45.0);
        // A maximum below the bound never lowers it; equal to it, the bound is fixed.
        let pinned = RuntimeConfig {
            fusion_bound_max_ms: 20.0,
            ..c.clone()
        };
        assert_eq!(pinned.fusion_bound_for_fleet_ms(10, 5), 35.0);
        assert_eq!(c.fusion_bound_for_fleet_ms(3, 0), 35.0);
    }
}
