//! The whole-scenario configuration file: one TOML file, one section per owning crate, parsed
//! with `deny_unknown_fields` and validated section by section. Every error names the file, the
//! line and column, and the field.

use invs_config::{FieldError, Validate};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub mod runtime;
pub use runtime::{RuntimeConfig, VehicleDetector};

/// One scenario: world, traffic, sensors, detector, fusion, learning and runtime settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub scenario: invs_sim::config::ScenarioConfig,
    pub traffic: invs_sim::config::TrafficConfig,
    pub lidar: invs_sim::config::LidarConfig,
    #[serde(default)]
    pub detector: invs_perception::config::DetectorConfig,
    #[serde(default)]
    pub fusion: invs_fusion::config::FusionConfig,
    #[serde(default)]
    pub learning: invs_learning::config::LearningConfig,
    #[serde(default)]
    pub runtime: RuntimeConfig,
}

/// A configuration file that could not be read, parsed or accepted.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}:{column}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        column: usize,
        message: String,
    },
    #[error("{path}:{line}:{column}: invalid value for `{field}`: {message}")]
    Invalid {
        path: PathBuf,
        line: usize,
        column: usize,
        field: String,
        message: String,
    },
}

impl Config {
    /// How this scenario scores a vehicle's map (DESIGN.md §8): `[scenario]`'s detection region
    /// and `[fusion]`'s box limits — the one rule of the live monitor, the experiment and `fuse`.
    pub fn map_rule(&self) -> invs_eval::MapRule {
        invs_eval::MapRule::new(
            invs_eval::Region {
                x_m: self.scenario.region_x_m,
                y_m: self.scenario.region_y_m,
            },
            invs_eval::BoxLimits {
                max_size_m: self.fusion.max_box_size_m as f32,
                max_abs_coord_m: self.fusion.max_abs_coord_m as f32,
            },
        )
    }

    /// Resolves `name` (a path, or a file under `config/`), reads, parses and validates it.
    pub fn load(name: &Path) -> Result<(Config, PathBuf), ConfigError> {
        let path = resolve_config_path(name);
        let text = std::fs::read_to_string(&path).map_err(|source| ConfigError::Io {
            path: path.clone(),
            source,
        })?;
        let cfg = Self::from_toml_str(&text, &path)?;
        Ok((cfg, path))
    }

    /// Parses and validates `text`; `path` is only used in error messages.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((1, 1));
            ConfigError::Parse {
                path: path.to_path_buf(),
                line,
                column,
                message: e.message().trim().to_string(),
            }
        })?;
        cfg.validate().map_err(|fe| {
            let (line, column) = locate_key(text, &fe.path).unwrap_or((1, 1));
            ConfigError::Invalid {
                path: path.to_path_buf(),
                line,
                column,
                field: fe.path,
                message: fe.message,
            }
        })?;
        Ok(cfg)
    }

    /// This scenario with `k` intelligent vehicles (`--vehicles K`, overriding `[traffic]
    /// intelligent_vehicles`), validated again: a K beyond the layout's spawn points or the
    /// messages' limit is an error naming the field and the limit.
    pub fn with_intelligent_vehicles(&self, k: u32) -> Result<Config, FieldError> {
        let mut c = self.clone();
        c.traffic.intelligent_vehicles = k;
        c.validate().map_err(|e| FieldError {
            message: format!("--vehicles {k} (overrides it): {}", e.message),
            ..e
        })?;
        Ok(c)
    }

    /// Checks every section and the rules that span sections.
    pub fn validate(&self) -> Result<(), FieldError> {
        self.scenario.validate("scenario")?;
        self.traffic.validate("traffic")?;
        self.lidar.validate("lidar")?;
        self.detector.validate("detector")?;
        self.fusion.validate("fusion")?;
        self.learning.validate("learning")?;
        self.runtime.validate("runtime")?;
        invs_sim::config::validate_world(&self.scenario, &self.traffic, &self.lidar)?;
        Ok(())
    }
}

/// `NAME` as given when it exists, else `config/NAME`, else `config/NAME.toml`; the first
/// candidate is returned when none exists, so the error names what the user typed.
pub fn resolve_config_path(name: &Path) -> PathBuf {
    if name.exists() {
        return name.to_path_buf();
    }
    let in_dir = Path::new("config").join(name);
    if in_dir.exists() {
        return in_dir;
    }
    let with_ext = in_dir.with_extension("toml");
    if with_ext.exists() {
        return with_ext;
    }
    name.to_path_buf()
}

/// 1-based line and column of byte offset `pos`.
fn line_col(text: &str, pos: usize) -> (usize, usize) {
    let pos = pos.min(text.len());
    let before = &text[..pos];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rsplit('\n')
        .next()
        .map(|l| l.chars().count())
        .unwrap_or(0)
        + 1;
    (line, column)
}

/// Finds the key at a dotted path (`lidar.channels`, `vehicles[2].spawn`) in the TOML text and
/// returns its line and column; falls back to the deepest enclosing table that exists.
fn locate_key(text: &str, dotted: &str) -> Option<(usize, usize)> {
    use toml::de::{DeTable, DeValue};
    let root = DeTable::parse(text).ok()?;
    let mut table = root.get_ref();
    let mut found: Option<usize> = None;
    let mut parts = dotted.split('.').peekable();
    while let Some(part) = parts.next() {
        let (key, index) = match part.split_once('[') {
            Some((k, rest)) => (k, rest.trim_end_matches(']').parse::<usize>().ok()),
            None => (part, None),
        };
        let (k, v) = table.get_key_value(key)?;
        found = Some(k.span().start);
        let mut value = v.get_ref();
        if let (Some(i), DeValue::Array(arr)) = (index, value) {
            let item = arr.get(i)?;
            found = Some(item.span().start);
            value = item.get_ref();
        }
        match value {
            DeValue::Table(t) if parts.peek().is_some() => table = t,
            _ => break,
        }
    }
    found.map(|p| line_col(text, p))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vehicles_override_is_validated() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/crossroad.toml"
        ));
        let (cfg, _) = Config::load(path).unwrap();
        assert_eq!(cfg.traffic.intelligent_vehicles, 5);
        let c16 = cfg.with_intelligent_vehicles(16).unwrap();
        assert_eq!(c16.traffic.intelligent_vehicles, 16);
        assert_eq!(c16.scenario, cfg.scenario);
        for bad in [0, 17] {
            let e = cfg.with_intelligent_vehicles(bad).unwrap_err();
            assert_eq!(e.path, "traffic.intelligent_vehicles");
            assert!(
                e.message.contains(&format!("--vehicles {bad}")),
                "{}",
                e.message
            );
            assert!(e.message.contains("16"), "{}", e.message);
        }
    }

    #[test]
    fn line_col_counts_from_one() {
        let t = "a = 1\nbb = 2\n";
        assert_eq!(line_col(t, 0), (1, 1));
        assert_eq!(line_col(t, 6), (2, 1));
        assert_eq!(line_col(t, 9), (2, 4));
    }

    #[test]
    fn locate_key_finds_nested_keys() {
        let t = "[scenario]\nname = 'x'\n\n[lidar]\nrange_m = 3\nchannels = 0\n";
        assert_eq!(locate_key(t, "lidar.channels"), Some((6, 1)));
        assert_eq!(locate_key(t, "scenario.name"), Some((2, 1)));
    }
}
