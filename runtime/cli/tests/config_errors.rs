//! Golden invalid configs (`config/invalid/*.toml`): each must be rejected with a message that
//! names the file, the line and column of the offending key, and the field. The repository's
//! scenario files must load.

use invs_scenario::{Config, ConfigError};
use std::path::PathBuf;

fn config_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config")
}

/// (file, line, column, field named in the message, part of the message)
const GOLDEN: &[(&str, usize, usize, &str, &str)] = &[
    (
        "unknown_field",
        14,
        1,
        "lidar.chanels",
        "unknown field `lidar.chanels` (did you mean `lidar.channels`?); the fields of `[lidar]` \
         are `channels`, `upper_fov_deg`",
    ),
    (
        "unknown_section",
        13,
        2,
        "lidarr",
        "unknown section `[lidarr]` (did you mean `[lidar]`?); the sections are [scenario], \
         [traffic], [lidar]",
    ),
    (
        "wrong_type",
        14,
        12,
        "lidar.channels",
        "`lidar.channels`: invalid type: string \"sixty-four\", expected u32",
    ),
    ("zero_channels", 14, 1, "lidar.channels", "out of range"),
    ("negative_rate", 7, 1, "scenario.rate_hz", "positive"),
    ("fov_over_360", 16, 1, "lidar.horizontal_fov_deg", "360"),
    (
        "too_many_intelligent",
        11,
        1,
        "traffic.intelligent_vehicles",
        "spawn points",
    ),
    (
        "lidar_rate_mismatch",
        15,
        1,
        "lidar.rate_hz",
        "scenario.rate_hz",
    ),
    (
        "inverted_vertical_fov",
        16,
        1,
        "lidar.lower_fov_deg",
        "below upper_fov_deg",
    ),
    (
        "network_endpoint",
        21,
        12,
        "network.connect[0]",
        "not a zenoh endpoint",
    ),
    (
        "turn_probabilities",
        13,
        1,
        "traffic.turn_right_prob",
        "must not exceed 1",
    ),
    // Cross-field rules (invs_scenario::rules): the message names every field involved.
    (
        "fusion_bound_past_period",
        19,
        1,
        "runtime.fusion_bound_ms",
        "runtime.fusion_bound_ms = 60 ms must be below the frame period 50 ms (1000 / \
         scenario.rate_hz = 20 Hz)",
    ),
    (
        "fusion_bound_max_below_bound",
        20,
        1,
        "runtime.fusion_bound_max_ms",
        "runtime.fusion_bound_max_ms = 30 ms must not be below runtime.fusion_bound_ms = 40 ms",
    ),
    (
        "fusion_bound_max_past_period",
        19,
        1,
        "runtime.fusion_bound_max_ms",
        "runtime.fusion_bound_max_ms = 55 ms must be below the frame period 50 ms (1000 / \
         scenario.rate_hz = 20 Hz)",
    ),
    (
        "learning_no_test_frames",
        21,
        1,
        "learning.train_frames_end",
        "learning.train_frames_end = 10 must be below scenario.frames = 10",
    ),
    (
        "learning_min_clients",
        20,
        1,
        "learning.min_clients",
        "learning.min_clients = 3 exceeds traffic.intelligent_vehicles = 2",
    ),
    (
        "learning_without_detector",
        22,
        1,
        "learning.enabled",
        "learning.enabled = true needs runtime.detector = \"learned\"",
    ),
];

#[test]
fn golden_invalid_configs_name_file_line_column_and_field() {
    let dir = config_dir().join("invalid");
    let mut on_disk: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".toml"))
        .collect();
    on_disk.sort();
    let mut listed: Vec<String> = GOLDEN.iter().map(|g| format!("{}.toml", g.0)).collect();
    listed.sort();
    assert_eq!(on_disk, listed, "every golden file is checked here");
    for &(name, line, column, field, part) in GOLDEN {
        let path = dir.join(format!("{name}.toml"));
        let err = Config::load(&path).expect_err(name);
        let msg = err.to_string();
        let prefix = format!("{}:{line}:{column}: ", path.display());
        assert!(
            msg.starts_with(&prefix),
            "{name}: `{msg}` does not start with `{prefix}`"
        );
        assert!(
            msg.contains(field),
            "{name}: `{msg}` does not name `{field}`"
        );
        assert!(msg.contains(part), "{name}: `{msg}` does not say `{part}`");
        match err {
            ConfigError::Invalid { field: f, .. } => assert_eq!(f, field, "{name}"),
            ConfigError::Parse { field: f, .. } => {
                assert_eq!(
                    f.as_deref(),
                    Some(field),
                    "{name}: the key the error is about"
                )
            }
            ConfigError::Io { .. } => panic!("{name}: could not read the file"),
            e @ (ConfigError::Override { .. } | ConfigError::WithOverrides { .. }) => {
                panic!("{name}: no --set was given, yet {e}")
            }
        }
    }
}

#[test]
fn the_scenario_files_load() {
    for (name, k, frames) in [
        ("crossroad", 5, 1010),
        ("crossroad_val", 5, 1010),
        ("pretrain", 3, 2700),
        ("pretrain_sedans", 3, 900),
        ("pretrain_kitti", 3, 2700),
        ("smoke", 2, 60),
    ] {
        let (cfg, _) = Config::load(&config_dir().join(format!("{name}.toml"))).unwrap();
        assert_eq!(cfg.scenario.name, name);
        assert_eq!(cfg.traffic.intelligent_vehicles, k);
        assert_eq!(cfg.scenario.frames, frames);
        invs_sim::World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar).unwrap();
    }
    let (c, _) = Config::load(&config_dir().join("crossroad.toml")).unwrap();
    assert_eq!(c.traffic.ordinary_vehicles, 32);
    assert_eq!(c.lidar.channels, 64);
    assert_eq!(c.lidar.rays(), 28_800);
    assert!(c.traffic.sizes.is_empty());
    let (k, _) = Config::load(&config_dir().join("pretrain_kitti.toml")).unwrap();
    let car = k
        .traffic
        .sizes
        .sedan
        .as_ref()
        .expect("[traffic.sizes] sedan");
    assert_eq!(
        (car.mean_m, car.sigma_m),
        ([3.9, 1.6, 1.55], [0.4, 0.1, 0.15])
    );
    assert_eq!((k.lidar.upper_fov_deg, k.lidar.lower_fov_deg), (2.0, -24.9));
    assert_eq!(k.lidar.mount_height_m, 1.73);
}

/// `--set` reaches every subcommand that reads the file; a bad one is named on stderr.
#[test]
fn set_overrides_the_file_and_a_bad_one_is_named() {
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_invs-runtime"))
            .arg("--config")
            .arg(config_dir().join("smoke.toml"))
            .args(args)
            .output()
            .unwrap()
    };
    let ok = run(&["--set", "traffic.ordinary_vehicles=3", "check"]);
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    assert!(stdout.contains("+ 3 ordinary"), "{stdout}");
    for (set, want) in [
        (
            "learning.rounds=0",
            "--set learning.rounds: invalid value for `learning.rounds`",
        ),
        (
            "learning.roundz=2",
            "unknown field `learning.roundz` (did you mean `learning.rounds`?)",
        ),
        (
            "runtime.fusion_bound_ms=60",
            "--set runtime.fusion_bound_ms: invalid value for `runtime.fusion_bound_ms`: \
             runtime.fusion_bound_ms = 60 ms must be below the frame period 50 ms",
        ),
        ("rounds", "--set rounds: expected KEY=VALUE"),
    ] {
        let bad = run(&["--set", set, "check"]);
        let stderr = String::from_utf8_lossy(&bad.stderr);
        assert!(!bad.status.success(), "{set}");
        assert!(stderr.contains(want), "{set}: {stderr}");
    }
}
