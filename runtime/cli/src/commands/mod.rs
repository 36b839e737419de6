//! `invs-runtime` subcommands. Each module owns its clap `Args` and a `run` function.

pub mod check;
pub mod detect;
pub mod detector_errors;
pub mod eval;
pub mod experiment;
pub mod fuse;
pub mod node;
pub mod record;
pub mod render;
pub mod replay;
pub mod run;
pub mod sim;
pub mod soak;
pub mod train;

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// INVS: networked vehicles and an edge server that fuse one dynamic traffic map in real time
/// and improve their detectors by federated learning.
#[derive(Debug, Parser)]
#[command(name = "invs-runtime", version, about, long_about = None)]
pub struct Cli {
    /// Scenario file; a NAME that is not an existing path is looked up as config/NAME(.toml).
    #[arg(long, global = true, default_value = "config/crossroad.toml")]
    pub config: PathBuf,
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
    /// Run a single node (world, vehicle or edge) of the real-time system.
    Node(node::Args),
    /// Repeat the scenario for a long time and count deadline misses.
    Soak(soak::Args),
    /// Reproduce the paper's comparison of fusion and FL schemes.
    Experiment(experiment::Args),
    /// Record a running system (an outside client) into an MCAP file.
    Record(record::Args),
    /// Replay a recording into one node and compare its outputs with the recorded ones.
    Replay(replay::Args),
}

pub fn init_tracing(verbose: u8) {
    let default = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

pub fn dispatch(cli: Cli) -> anyhow::Result<()> {
    let config = cli.config;
    match cli.command {
        None => run::run(&config, cli.run),
        Some(Command::Check(a)) => check::run(&config, a),
        Some(Command::Sim(a)) => sim::run(&config, a),
        Some(Command::Render(a)) => render::run(&config, a),
        Some(Command::Eval(a)) => eval::run(a),
        Some(Command::Fuse(a)) => fuse::run(&config, a),
        Some(Command::Train(a)) => train::run(&config, a),
        Some(Command::Detect(a)) => detect::run(&config, a),
        Some(Command::Node(a)) => node::run(&config, a),
        Some(Command::Soak(a)) => soak::run(&config, a),
        Some(Command::Experiment(a)) => experiment::run(&config, a),
        Some(Command::Record(a)) => record::run(&config, a),
        Some(Command::Replay(a)) => replay::run(a),
    }
}

/// Loads the config named on the command line, with the file in the error context.
pub fn load_config(path: &std::path::Path) -> anyhow::Result<(invs_scenario::Config, PathBuf)> {
    Ok(invs_scenario::Config::load(path)?)
}
