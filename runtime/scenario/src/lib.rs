//! The whole-scenario configuration file: one TOML file, one section per owning crate, parsed
//! with `deny_unknown_fields` and validated section by section. Every error names the file, the
//! line and column, and the field.

use invs_config::{FieldError, Validate};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub mod network;
pub mod runtime;
pub use network::{HostRole, NetworkConfig};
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
    /// Multi-host deployment (role `single`, the default, is the one-host system).
    #[serde(default)]
    pub network: NetworkConfig,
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
    /// A `--set KEY=VALUE` override that is malformed or names no field.
    #[error("--set {key}: {message}")]
    Override { key: String, message: String },
    /// The file with its `--set` overrides applied does not make a valid scenario.
    #[error("{path} with --set {keys}: {message}")]
    WithOverrides {
        path: PathBuf,
        keys: String,
        message: String,
    },
}

/// One `--set section.field=VALUE` of the command line: VALUE is a TOML value (`5`, `true`,
/// `"text"`, `[1, 2]`); a bare word that is not one is taken as a string (`--set
/// runtime.prefix=my_run`).
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    /// Dotted path: `learning.rounds`.
    pub key: String,
    pub value: toml::Value,
}

impl std::str::FromStr for Override {
    type Err = ConfigError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |message: &str| ConfigError::Override {
            key: s.to_string(),
            message: message.to_string(),
        };
        let (key, raw) = s
            .split_once('=')
            .ok_or_else(|| bad("expected KEY=VALUE, e.g. learning.rounds=1"))?;
        let key = key.trim();
        if key.is_empty() || key.split('.').any(|p| p.trim().is_empty()) {
            return Err(bad("the key must be a dotted path like learning.rounds"));
        }
        let raw = raw.trim();
        // Parse VALUE as the right-hand side of a TOML key; a bare word falls back to a string.
        let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(raw.to_string()));
        Ok(Self {
            key: key.to_string(),
            value,
        })
    }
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
        Self::load_with(name, &[])
    }

    /// [`Config::load`] with `--set` overrides applied on top of the file, before validation.
    pub fn load_with(
        name: &Path,
        overrides: &[Override],
    ) -> Result<(Config, PathBuf), ConfigError> {
        let path = resolve_config_path(name);
        let text = std::fs::read_to_string(&path).map_err(|source| ConfigError::Io {
            path: path.clone(),
            source,
        })?;
        let cfg = if overrides.is_empty() {
            Self::from_toml_str(&text, &path)?
        } else {
            Self::from_toml_str_with(&text, &path, overrides)?
        };
        Ok((cfg, path))
    }

    /// [`Config::from_toml_str`] with overrides: syntax errors name the file's line, errors in
    /// an overridden field name its `--set`.
    pub fn from_toml_str_with(
        text: &str,
        path: &Path,
        overrides: &[Override],
    ) -> Result<Config, ConfigError> {
        let mut table: toml::Table =
            toml::from_str(text).map_err(|e| parse_error(text, path, &e))?;
        for o in overrides {
            set_dotted(&mut table, o)?;
        }
        let keys = overrides
            .iter()
            .map(|o| o.key.as_str())
            .collect::<Vec<_>>()
            .join(", ");
        let cfg: Config = Config::deserialize(table).map_err(|e| ConfigError::WithOverrides {
            path: path.to_path_buf(),
            keys: keys.clone(),
            message: e.message().trim().to_string(),
        })?;
        cfg.validate().map_err(|fe| {
            match overrides.iter().find(|o| fe.path.starts_with(&o.key)) {
                Some(o) => ConfigError::Override {
                    key: o.key.clone(),
                    message: format!("invalid value for `{}`: {}", fe.path, fe.message),
                },
                None => invalid(text, path, fe),
            }
        })?;
        Ok(cfg)
    }

    /// The scenario as a TOML file that loads back to the same `Config` (a run's
    /// `config.toml`: what its nodes read, overrides included).
    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }

    /// Parses and validates `text`; `path` is only used in error messages.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Config, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| parse_error(text, path, &e))?;
        cfg.validate().map_err(|fe| invalid(text, path, fe))?;
        Ok(cfg)
    }

    /// This scenario with `k` intelligent vehicles (`--vehicles K`, overriding `[traffic]
    /// intelligent_vehicles`), validated again: a K beyond the layout's spawn points or the
    /// messages' limit is an error naming the field and the limit. A larger fleet gets a
    /// later fusion bound ([`RuntimeConfig::fusion_bound_for_fleet_ms`]).
    pub fn with_intelligent_vehicles(&self, k: u32) -> Result<Config, FieldError> {
        let mut c = self.clone();
        c.traffic.intelligent_vehicles = k;
        c.runtime.fusion_bound_ms = self
            .runtime
            .fusion_bound_for_fleet_ms(k, self.traffic.intelligent_vehicles);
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
        self.network.validate("network")?;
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

/// A TOML syntax or type error at its line and column of `text`.
fn parse_error(text: &str, path: &Path, e: &toml::de::Error) -> ConfigError {
    let (line, column) = e.span().map(|s| line_col(text, s.start)).unwrap_or((1, 1));
    ConfigError::Parse {
        path: path.to_path_buf(),
        line,
        column,
        message: e.message().trim().to_string(),
    }
}

/// A value refused by `Validate`, at its key's line and column of `text`.
fn invalid(text: &str, path: &Path, fe: FieldError) -> ConfigError {
    let (line, column) = locate_key(text, &fe.path).unwrap_or((1, 1));
    ConfigError::Invalid {
        path: path.to_path_buf(),
        line,
        column,
        field: fe.path,
        message: fe.message,
    }
}

/// Sets `o.key` (dotted) in `table`, creating the tables on the way; a key inside a value that
/// is not a table is an error naming it.
fn set_dotted(table: &mut toml::Table, o: &Override) -> Result<(), ConfigError> {
    let parts: Vec<&str> = o.key.split('.').map(str::trim).collect();
    let (last, tables) = parts.split_last().expect("FromStr rejects an empty key");
    let mut t = table;
    for (i, p) in tables.iter().enumerate() {
        let entry = t
            .entry(p.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry.as_table_mut().ok_or_else(|| ConfigError::Override {
            key: o.key.clone(),
            message: format!("`{}` is a value, not a section", parts[..=i].join(".")),
        })?;
    }
    t.insert(last.to_string(), o.value.clone());
    Ok(())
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
        // A larger fleet gets the later bound (35 · 16/5, capped at 45 ms).
        assert_eq!(c16.runtime.fusion_bound_ms, 45.0);
        assert_eq!(cfg.with_intelligent_vehicles(5).unwrap(), cfg);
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

    fn crossroad() -> (String, PathBuf) {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/crossroad.toml");
        (std::fs::read_to_string(&p).unwrap(), p)
    }

    fn set(s: &str) -> Override {
        s.parse().unwrap()
    }

    #[test]
    fn overrides_set_fields_and_name_themselves_in_errors() {
        let (text, p) = crossroad();
        let base = Config::from_toml_str(&text, &p).unwrap();
        let c = Config::from_toml_str_with(
            &text,
            &p,
            &[
                set("learning.enabled=true"),
                set("learning.rounds = 1"),
                set("runtime.prefix=my_run"),
                set("fusion.eps_m=2.5"),
            ],
        )
        .unwrap();
        assert!(c.learning.enabled && !base.learning.enabled);
        assert_eq!(c.learning.rounds, 1);
        assert_eq!(c.runtime.prefix, "my_run");
        assert_eq!(c.fusion.eps_m, 2.5);
        assert_eq!(c.traffic, base.traffic, "untouched sections stay");

        let err = |o: &str| {
            Config::from_toml_str_with(&text, &p, &[set(o)])
                .unwrap_err()
                .to_string()
        };
        // An unknown field, a wrong type, an invalid value, a key through a value.
        assert!(
            err("learning.roundz=1").contains("roundz"),
            "{}",
            err("learning.roundz=1")
        );
        let e = err("learning.rounds=\"five\"");
        assert!(
            e.contains("--set learning.rounds") && e.contains("crossroad.toml"),
            "{e}"
        );
        let e = err("learning.rounds=0");
        assert!(e.starts_with("--set learning.rounds: invalid value"), "{e}");
        let e = err("learning.rounds.x=1");
        assert!(e.contains("`learning.rounds` is a value"), "{e}");
        for bad in ["rounds", "=1", "a..b=1"] {
            assert!(bad.parse::<Override>().is_err(), "{bad}");
        }
    }

    #[test]
    fn a_config_written_as_toml_loads_back_equal() {
        for name in [
            "crossroad.toml",
            "crossroad_val.toml",
            "smoke.toml",
            "pretrain.toml",
        ] {
            let p = Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../config")
                .join(name);
            let (c, _) = Config::load(&p).unwrap();
            let written = c.to_toml().unwrap();
            let back = Config::from_toml_str(&written, &p).unwrap();
            assert_eq!(back, c, "{name}");
        }
    }

    #[test]
    fn locate_key_finds_nested_keys() {
        let t = "[scenario]\nname = 'x'\n\n[lidar]\nrange_m = 3\nchannels = 0\n";
        assert_eq!(locate_key(t, "lidar.channels"), Some((6, 1)));
        assert_eq!(locate_key(t, "scenario.name"), Some((2, 1)));
    }
}
