//! `[detector]` section.

use invs_config::{FieldError, Validate};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectorConfig {
    /// Weights file (safetensors), relative to the repository root or absolute.
    pub weights: PathBuf,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            weights: PathBuf::from("weights/pretrained.safetensors"),
        }
    }
}

impl Validate for DetectorConfig {
    fn validate(&self, _s: &str) -> Result<(), FieldError> {
        Ok(())
    }
}
