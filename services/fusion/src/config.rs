//! `[fusion]` section.

use invs_config::{FieldError, Validate, check_range};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// DBSCAN neighbourhood radius on BEV centres (m), inclusive.
    pub eps_m: f64,
    pub min_samples: u32,
    /// Pruning: drop a box whose 3D IoU with a kept box exceeds this.
    pub prune_iou: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            eps_m: 1.5,
            min_samples: 1,
            prune_iou: 0.1,
        }
    }
}

impl Validate for FusionConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "eps_m", self.eps_m, 0.0, 100.0)?;
        check_range(s, "min_samples", self.min_samples, 1, 1000)?;
        check_range(s, "prune_iou", self.prune_iou, 0.0, 1.0)
    }
}
