//! `invs-runtime` subcommands. Each module owns its clap `Args` and a `run` function.

pub mod check;
pub mod detect;
pub mod detector_errors;
pub mod eval;
pub mod experiment;
pub mod fit_noise_model;
pub mod fuse;
pub mod multihost;
pub mod node;
pub mod record;
pub mod render;
pub mod replay;
pub mod replay_points;
pub mod run;
pub mod scale;
pub mod sim;
pub mod soak;
pub mod train;
pub mod view;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// INVS: networked vehicles and an edge server that fuse one dynamic traffic map in real time
/// and improve their detectors by federated learning.
#[derive(Debug, Parser)]
#[command(name = "invs-runtime", version, about, long_about = None)]
pub struct Cli {
    /// Scenario file; a NAME that is not an existing path is looked up as config/NAME(.toml).
    /// [default: config/crossroad.toml]
    // No clap default: `replay` and `render --recording` tell a given --config from none.
    #[arg(long, global = true, value_name = "CONFIG")]
    pub config: Option<PathBuf>,
    /// Override one field of the scenario file, as `section.field=VALUE` (a TOML value; a bare
    /// word is a string); repeatable. A run writes the config it used, overrides included, to
    /// its output folder as config.toml.
    #[arg(long = "set", global = true, value_name = "KEY=VALUE")]
    pub set: Vec<invs_scenario::Override>,
    /// More log output (-v info, -vv debug); RUST_LOG overrides it.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Option<Command>,
    /// Arguments of the main job (when no subcommand is given).
    #[command(flatten)]
    pub run: run::Args,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Validate a config file and print a summary.
    Check(check::Args),
    /// Run the simulator and export KITTI-format data.
    Sim(sim::Args),
    /// Draw a bird's-eye picture of one frame.
    Render(render::Args),
    /// Average precision of KITTI detections against KITTI labels.
    Eval(eval::Args),
    /// Fuse local object maps into a global map.
    Fuse(fuse::Args),
    /// Train the detector.
    Train(train::Args),
    /// Run the detector over exported point clouds.
    Detect(detect::Args),
    /// Run a single node (world, vehicle, edge or a host's bridge) of the real-time system.
    Node(node::Args),
    /// The whole system as K + 1 hosts in network namespaces, zenoh between them (root).
    Multihost(multihost::Args),
    /// Write ed25519 keys for the edge and K vehicle hosts (`[network] keys_dir`).
    Keygen(multihost::KeygenArgs),
    /// Repeat the scenario for a long time and count deadline misses.
    Soak(soak::Args),
    /// Run K = k1, k2, … intelligent vehicles in turn: the cost curve (scale.json, scale.png).
    Scale(scale::Args),
    /// Fit the detector's error model for noise-model (synthetic-load) vehicles on the
    /// validation scenario.
    FitNoiseModel(fit_noise_model::Args),
    /// Reproduce the paper's comparison of fusion and FL schemes.
    Experiment(experiment::Args),
    /// Record a running system (an outside client) into an MCAP file.
    Record(record::Args),
    /// Replay a recording into one node and compare its outputs with the recorded ones; or,
    /// with --points, run a vehicle node on real LiDAR (a ROS 2 bag or a KITTI folder).
    Replay(replay::Args),
    /// Serve the live view of a running system to Foxglove / Lichtblick (WebSocket).
    View(view::Args),
}

pub fn init_tracing(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    // Colour only on a terminal: the nodes' stderr is a file (logs/<node>.log).
    use std::io::IsTerminal as _;
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

/// The command line's `--set` overrides: set once in [`dispatch`], read by [`load_config`], so
/// every subcommand that reads the scenario file applies them the same way.
static OVERRIDES: std::sync::OnceLock<Vec<invs_scenario::Override>> = std::sync::OnceLock::new();

/// The scenario file when `--config` is not given.
pub const DEFAULT_CONFIG: &str = "config/crossroad.toml";

pub fn dispatch(cli: Cli) -> anyhow::Result<()> {
    let given_config = cli.config.clone();
    let config = cli.config.unwrap_or_else(|| PathBuf::from(DEFAULT_CONFIG));
    let _ = OVERRIDES.set(cli.set);
    match cli.command {
        None => run::run(&config, cli.run),
        Some(Command::Check(a)) => check::run(&config, a),
        Some(Command::Sim(a)) => sim::run(&config, a),
        Some(Command::Render(a)) => render::run(&config, given_config.is_some(), a),
        Some(Command::Eval(a)) => eval::run(a),
        Some(Command::Fuse(a)) => fuse::run(&config, a),
        Some(Command::Train(a)) => train::run(&config, a),
        Some(Command::Detect(a)) => detect::run(&config, a),
        Some(Command::Node(a)) => node::run(&config, a),
        Some(Command::Multihost(a)) => multihost::run(&config, a),
        Some(Command::Keygen(a)) => multihost::keygen(&config, a),
        Some(Command::Soak(a)) => soak::run(&config, a),
        Some(Command::Scale(a)) => scale::run(&config, a),
        Some(Command::Experiment(a)) => experiment::run(&config, a),
        Some(Command::FitNoiseModel(a)) => fit_noise_model::run(&config, a),
        Some(Command::Record(a)) => record::run(&config, a),
        Some(Command::View(a)) => view::run(&config, a),
        Some(Command::Replay(a)) => replay::run(a, given_config.as_deref(), overrides()),
    }
}

/// The command line's `--set` overrides.
pub fn overrides() -> &'static [invs_scenario::Override] {
    OVERRIDES.get().map_or(&[][..], |o| &o[..])
}

/// Loads the config named on the command line, with the file in the error context.
pub fn load_config(path: &std::path::Path) -> anyhow::Result<(invs_scenario::Config, PathBuf)> {
    Ok(invs_scenario::Config::load_with(path, overrides())?)
}
