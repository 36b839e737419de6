//! The whole-scenario configuration file: one TOML file, one section per owning crate, parsed
//! with `deny_unknown_fields` and validated section by section. Every error names the file, the
//! line and column, and the field.

use invs_config::{FieldError, Validate};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub mod network;
pub mod rules;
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
    /// A syntax error, or a key or value that does not fit the sections' structs (an unknown
    /// section or field, a wrong type); `message` names the field where there is one.
    #[error("{path}:{line}:{column}: {message}")]
    Parse {
        path: PathBuf,
        line: usize,
        column: usize,
        /// Dotted path of the key the error is about (`lidar.channels`), when it has one.
        field: Option<String>,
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
        // Deserialized from the merged table written out again, so that a type error or an
        // unknown key has a span, hence a key path, whether it came from the file or a --set.
        let merged = toml::to_string(&table).map_err(|e| ConfigError::WithOverrides {
            path: path.to_path_buf(),
            keys: keys.clone(),
            message: e.to_string(),
        })?;
        let cfg: Config = toml::from_str(&merged).map_err(|e| {
            let key = e.span().and_then(|s| key_at(&merged, s.start));
            let (field, message) = describe(e.message(), key);
            match field {
                // A key of the file itself: its line and column there.
                Some(f) if !overrides.iter().any(|o| names(&f, &o.key)) => {
                    let (line, column) = locate_key(text, &f).unwrap_or((1, 1));
                    ConfigError::Parse {
                        path: path.to_path_buf(),
                        line,
                        column,
                        field: Some(f),
                        message,
                    }
                }
                _ => ConfigError::WithOverrides {
                    path: path.to_path_buf(),
                    keys: keys.clone(),
                    message,
                },
            }
        })?;
        cfg.validate().map_err(|fe| {
            // A cross-field rule names every field it involves in its message.
            let involved = |o: &&Override| names(&fe.path, &o.key) || mentions(&fe.message, &o.key);
            match overrides.iter().find(involved) {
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

    /// Checks every section, then the rules that span sections: the world's
    /// ([`invs_sim::config::validate_world`]) and the runtime's and learning's ([`rules`]).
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
        rules::validate(self)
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

/// A TOML syntax or type error at its line and column of `text`, naming the key it is about.
fn parse_error(text: &str, path: &Path, e: &toml::de::Error) -> ConfigError {
    let start = e.span().map(|s| s.start);
    let (line, column) = start.map(|p| line_col(text, p)).unwrap_or((1, 1));
    let key = start.and_then(|p| key_at(text, p));
    let (field, message) = describe(e.message(), key);
    ConfigError::Parse {
        path: path.to_path_buf(),
        line,
        column,
        field,
        message,
    }
}

/// The key an error is about: its dotted path and whether its value is a table (a section).
#[derive(Debug, Clone, PartialEq)]
struct KeyAt {
    path: String,
    is_table: bool,
}

/// Rewords a serde/toml error `message` about `key` so that it names the field: an unknown
/// top-level key is an unknown *section* (with the valid sections and the nearest one), an
/// unknown key inside a section is an unknown field named by its dotted path (with the
/// section's fields and the nearest one), and any other error (a
/// wrong type, an unknown variant) is prefixed with the field's dotted path.
fn describe(message: &str, key: Option<KeyAt>) -> (Option<String>, String) {
    let message = message.trim();
    let Some(key) = key else {
        return (None, message.to_string());
    };
    if let Some((name, valid)) = unknown_field(message) {
        let section = key.path.rsplit_once('.').map(|(s, _)| s);
        let nearest = nearest(name, &valid);
        let message = match section {
            None => {
                let what = if key.is_table {
                    format!("unknown section `[{name}]`")
                } else {
                    format!("`{name}` lies outside every section: unknown section `[{name}]`")
                };
                let list = valid
                    .iter()
                    .map(|v| format!("[{v}]"))
                    .collect::<Vec<_>>()
                    .join(", ");
                match nearest {
                    Some(n) => format!("{what} (did you mean `[{n}]`?); the sections are {list}"),
                    None => format!("{what}; the sections are {list}"),
                }
            }
            Some(section) => {
                let list = if valid.is_empty() {
                    format!("`[{section}]` has no fields")
                } else {
                    format!("the fields of `[{section}]` are `{}`", valid.join("`, `"))
                };
                let what = format!("unknown field `{}`", key.path);
                match nearest {
                    Some(n) => format!("{what} (did you mean `{section}.{n}`?); {list}"),
                    None => format!("{what}; {list}"),
                }
            }
        };
        return (Some(key.path), message);
    }
    let message = format!("`{}`: {message}", key.path);
    (Some(key.path), message)
}

/// serde's `unknown field `NAME`, expected one of `A`, `B`` (or `…, there are no fields`):
/// the name and the valid names.
fn unknown_field(message: &str) -> Option<(&str, Vec<&str>)> {
    let rest = message.strip_prefix("unknown field `")?;
    let (name, rest) = rest.split_once('`')?;
    let valid = rest
        .split('`')
        .skip(1)
        .step_by(2)
        .filter(|v| !v.is_empty())
        .collect();
    Some((name, valid))
}

/// The valid name closest to a misspelt `name`, if it is close (a typo, not another word).
fn nearest<'a>(name: &str, valid: &[&'a str]) -> Option<&'a str> {
    valid
        .iter()
        .map(|v| (edit_distance(name, v), *v))
        .filter(|&(d, v)| d <= 2.max(v.len() / 4))
        .min_by_key(|&(d, _)| d)
        .map(|(_, v)| v)
}

/// Levenshtein distance over chars.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut diag = row[0];
        row[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let next = (diag + usize::from(ca != cb))
                .min(row[j] + 1)
                .min(row[j + 1] + 1);
            diag = row[j + 1];
            row[j + 1] = next;
        }
    }
    row[b.len()]
}

/// The deepest key of `text` whose key or value spans byte `pos`: `lidar.channels`,
/// `traffic.speed_mps[1]`, `vehicles[2].spawn`.
fn key_at(text: &str, pos: usize) -> Option<KeyAt> {
    use toml::de::{DeTable, DeValue};
    fn in_table(t: &DeTable<'_>, pos: usize, prefix: &str) -> Option<KeyAt> {
        t.iter().find_map(|(k, v)| {
            let path = invs_config::join(prefix, k.get_ref());
            in_value(v, pos, path, k.span().contains(&pos))
        })
    }
    fn in_value(
        v: &toml::Spanned<DeValue<'_>>,
        pos: usize,
        path: String,
        on_key: bool,
    ) -> Option<KeyAt> {
        // A table's own span may not cover its keys (a `[header]` section), so look inside
        // whether or not it spans `pos`.
        let inner = match v.get_ref() {
            DeValue::Table(t) => in_table(t, pos, &path),
            DeValue::Array(a) => a
                .iter()
                .enumerate()
                .find_map(|(i, item)| in_value(item, pos, format!("{path}[{i}]"), false)),
            _ => None,
        };
        inner.or_else(|| {
            (on_key || v.span().contains(&pos)).then(|| KeyAt {
                path,
                is_table: matches!(v.get_ref(), DeValue::Table(_)),
            })
        })
    }
    let root = DeTable::parse(text).ok()?;
    in_table(root.get_ref(), pos, "")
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

/// Whether dotted `path` is `key` or lies inside it (`lidar.channels` in `lidar`, not in
/// `lid`).
fn names(path: &str, key: &str) -> bool {
    path.strip_prefix(key)
        .is_some_and(|rest| rest.is_empty() || rest.starts_with(['.', '[']))
}

/// Whether `message` names the dotted field `key` as a whole word (`runtime.fusion_bound_ms`,
/// not inside `runtime.fusion_bound_ms_x`).
fn mentions(message: &str, key: &str) -> bool {
    let word = |c: char| c.is_alphanumeric() || c == '_' || c == '.';
    message.match_indices(key).any(|(i, _)| {
        let before = message[..i].chars().next_back();
        let after = message[i + key.len()..].chars().next();
        !before.is_some_and(word) && !after.is_some_and(|c| word(c) && c != '.')
    })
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
    fn parse_errors_name_the_field() {
        let (text, p) = crossroad();
        let err = |from: &str, to: &str| {
            assert!(text.contains(from), "{from}");
            Config::from_toml_str(&text.replacen(from, to, 1), &p).unwrap_err()
        };
        // A wrong type names the field, at the value's line and column.
        let e = err("channels = 64", "channels = \"sixty-four\"");
        let msg = e.to_string();
        assert!(
            msg.contains("`lidar.channels`: invalid type: string \"sixty-four\", expected u32"),
            "{msg}"
        );
        assert!(
            matches!(&e, ConfigError::Parse { field: Some(f), .. } if f == "lidar.channels"),
            "{e:?}"
        );
        // Inside an inline table and an array.
        let e = err("sedan = 0.4", "sedan = \"x\"").to_string();
        assert!(e.contains("`traffic.kind_mix.sedan`: invalid type"), "{e}");
        let e = err("speed_mps = [7.0, 11.0]", "speed_mps = [7.0, \"x\"]").to_string();
        assert!(e.contains("`traffic.speed_mps[1]`: invalid type"), "{e}");
        // An unknown field names its section and the nearest field.
        let e = err("channels = 64", "chanels = 64").to_string();
        assert!(
            e.contains(
                "unknown field `lidar.chanels` (did you mean `lidar.channels`?); the fields of \
                 `[lidar]` are `channels`, "
            ),
            "{e}"
        );
        // A misspelt section is an unknown section, with the sections listed.
        let e = err("[lidar]", "[lidarr]").to_string();
        assert!(
            e.contains("unknown section `[lidarr]` (did you mean `[lidar]`?)")
                && e.contains("[scenario], [traffic], [lidar]"),
            "{e}"
        );
        assert!(!e.contains("unknown field"), "{e}");
        // A word nowhere near a section gets no suggestion.
        let e = err("[lidar]", "[zzzzzzzzzz]").to_string();
        assert!(e.contains("unknown section `[zzzzzzzzzz]`;"), "{e}");
    }

    #[test]
    fn override_type_errors_name_the_field_and_file_errors_keep_their_line() {
        let (text, p) = crossroad();
        let e = Config::from_toml_str_with(&text, &p, &[set("lidar.channels=\"x\"")])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--set lidar.channels") && e.contains("`lidar.channels`: invalid type"),
            "{e}"
        );
        // A wrong type in the file itself, with an unrelated --set: the file's line.
        let bad = text.replacen("channels = 64", "channels = \"x\"", 1);
        let line = bad
            .lines()
            .position(|l| l.starts_with("channels = "))
            .unwrap()
            + 1;
        let e = Config::from_toml_str_with(&bad, &p, &[set("learning.rounds=1")]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::Parse { line: l, field: Some(f), .. }
                if *l == line && f == "lidar.channels"),
            "{e:?}"
        );
    }

    #[test]
    fn cross_field_rules_name_every_field_involved() {
        let (text, p) = crossroad();
        let with = |sets: &[&str]| {
            let sets: Vec<Override> = sets.iter().map(|s| set(s)).collect();
            Config::from_toml_str_with(&text, &p, &sets).map_err(|e| e.to_string())
        };
        // The bound must lie before the 50 ms frame period of 20 Hz.
        let e = with(&["runtime.fusion_bound_ms=60"]).unwrap_err();
        assert!(
            e.starts_with("--set runtime.fusion_bound_ms: ")
                && e.contains(
                    "runtime.fusion_bound_ms = 60 ms must be below the frame period 50 ms \
                     (1000 / scenario.rate_hz = 20 Hz)"
                ),
            "{e}"
        );
        assert!(
            with(&[
                "runtime.fusion_bound_ms=49.5",
                "runtime.fusion_bound_max_ms=49.5"
            ])
            .is_ok()
        );
        assert!(
            with(&[
                "runtime.fusion_bound_ms=50",
                "runtime.fusion_bound_max_ms=50"
            ])
            .is_err()
        );
        // The maximum: not below the bound, and before the period too.
        let e = with(&[
            "runtime.fusion_bound_ms=45",
            "runtime.fusion_bound_max_ms=40",
        ])
        .unwrap_err();
        assert!(
            e.contains("runtime.fusion_bound_max_ms = 40 ms must not be below runtime.fusion_bound_ms = 45 ms"),
            "{e}"
        );
        let e = with(&["runtime.fusion_bound_max_ms=55"]).unwrap_err();
        assert!(
            e.contains("runtime.fusion_bound_max_ms = 55 ms must be below the frame period 50 ms"),
            "{e}"
        );
        // A faster frame rate shortens the period: the --set of the rate is the one named.
        let e = with(&["scenario.rate_hz=40", "lidar.rate_hz=40"]).unwrap_err();
        assert!(
            e.starts_with("--set scenario.rate_hz: ")
                && e.contains(
                    "runtime.fusion_bound_ms = 35 ms must be below the frame period 25 ms"
                ),
            "{e}"
        );
        // EDFL's confident band starts at or above the lowest score kept: raising the floor
        // alone is the --set named, not a line of the file that never sets the band.
        let e = with(&["learning.kd_min_score=0.5"]).unwrap_err();
        assert!(
            e.starts_with("--set learning.kd_min_score: ")
                && e.contains(
                    "`learning.kd_confident_score`: 0.3 is below `learning.kd_min_score` = 0.5"
                ),
            "{e}"
        );
        assert!(
            with(&[
                "learning.kd_min_score=0.5",
                "learning.kd_confident_score=0.5"
            ])
            .is_ok()
        );
        // Live learning: a learned detector, test frames after the phase, enough clients.
        let e = with(&["learning.enabled=true", "runtime.detector=none"]).unwrap_err();
        assert!(e.contains("runtime.detector = \"learned\""), "{e}");
        let e = with(&["learning.enabled=true", "runtime.detector=noise-model"]).unwrap_err();
        assert!(e.contains("runtime.detector = \"noise-model\""), "{e}");
        let e = with(&["learning.enabled=true", "learning.train_frames_end=1010"]).unwrap_err();
        assert!(
            e.contains("learning.train_frames_end = 1010 must be below scenario.frames = 1010"),
            "{e}"
        );
        let e = with(&["learning.enabled=true", "traffic.intelligent_vehicles=2"]).unwrap_err();
        assert!(
            e.starts_with("--set traffic.intelligent_vehicles: ")
                && e.contains("learning.min_clients = 3 exceeds traffic.intelligent_vehicles = 2"),
            "{e}"
        );
        // Without live learning the phases are not the runtime's concern.
        assert!(
            with(&[
                "learning.train_frames_end=5000",
                "traffic.intelligent_vehicles=2"
            ])
            .is_ok()
        );
        assert!(with(&["learning.enabled=true"]).is_ok());
    }

    #[test]
    fn mentions_and_names_match_whole_fields() {
        assert!(names("lidar.channels", "lidar"));
        assert!(names("network.connect[0]", "network.connect"));
        assert!(!names("lidar.channels", "lid"));
        assert!(mentions("a = 1 exceeds b.c = 2", "b.c"));
        assert!(mentions("must be below b.c.", "b.c"));
        assert!(!mentions("x.b.c = 2", "b.c"));
        assert!(!mentions("b.c_max = 2", "b.c"));
    }

    #[test]
    fn nearest_suggests_typos_only() {
        let valid = ["channels", "rate_hz", "range_m"];
        assert_eq!(nearest("chanels", &valid), Some("channels"));
        assert_eq!(nearest("rate", &valid), None);
        assert_eq!(nearest("zzz", &valid), None);
        assert_eq!(edit_distance("kitten", "sitting"), 3);
    }

    #[test]
    fn locate_key_finds_nested_keys() {
        let t = "[scenario]\nname = 'x'\n\n[lidar]\nrange_m = 3\nchannels = 0\n";
        assert_eq!(locate_key(t, "lidar.channels"), Some((6, 1)));
        assert_eq!(locate_key(t, "scenario.name"), Some((2, 1)));
    }
}
