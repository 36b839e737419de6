//! The simulator's configuration sections: `[scenario]`, `[traffic]`, `[lidar]`.
//! (Placeholder fields; the simulator issue fills these in.)

use invs_config::{FieldError, Validate, check_positive, check_range};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    pub name: String,
    pub seed: u64,
    pub frames: u32,
    pub rate_hz: f64,
}

impl Validate for ScenarioConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_positive(s, "rate_hz", self.rate_hz)?;
        check_range(s, "frames", self.frames, 1, 1_000_000)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrafficConfig {
    pub intelligent_vehicles: u32,
    pub ordinary_vehicles: u32,
}

impl Validate for TrafficConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "intelligent_vehicles", self.intelligent_vehicles, 1, 16)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LidarConfig {
    pub channels: u32,
    pub range_m: f64,
}

impl Validate for LidarConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "channels", self.channels, 1, 256)?;
        check_positive(s, "range_m", self.range_m)
    }
}

/// Rules that span the world's sections (e.g. more intelligent vehicles than spawn points).
pub fn validate_world(
    _scenario: &ScenarioConfig,
    _traffic: &TrafficConfig,
    _lidar: &LidarConfig,
) -> Result<(), FieldError> {
    Ok(())
}
