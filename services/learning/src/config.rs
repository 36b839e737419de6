//! `[learning]` section.

use invs_config::{FieldError, Validate};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearningConfig {
    /// Run the FL/KD phases live inside the runtime.
    pub enabled: bool,
}

impl Validate for LearningConfig {
    fn validate(&self, _s: &str) -> Result<(), FieldError> {
        Ok(())
    }
}
