//! `[runtime]` section: the real-time loop, iceoryx2 domain and supervision.

use invs_config::{FieldError, Validate, check_range};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeConfig {
    /// The edge fuses a frame when all lists are in or this long after capture (ms).
    pub fusion_bound_ms: f64,
}

impl Default for RuntimeConfig {
    fn default() -> Self {
        Self {
            fusion_bound_ms: 35.0,
        }
    }
}

impl Validate for RuntimeConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "fusion_bound_ms", self.fusion_bound_ms, 0.1, 10_000.0)
    }
}
