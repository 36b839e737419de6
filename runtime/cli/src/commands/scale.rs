//! `invs-runtime scale --config FILE --vehicles 1,2,4,8,12,16 --duration 30s --out DIR`: the
//! real-time system once per K, in turn (invs_campaigns::scale); writes scale.json and
//! scale.png and prints the largest K within 0.1 % deadline misses and 1 % lists late or
//! missing.
//! The command only; the campaign itself is invs-campaigns' `scale`.

use invs_campaigns::scale::{self, ScaleOptions};
use invs_realtime::run::orchestrator::{parse_duration, timestamp};
use invs_scenario::runtime::VehicleDetector;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The K to run, comma-separated (e.g. 1,2,4,8,12,16).
    #[arg(long, value_delimiter = ',', required = true, value_name = "K,K,…")]
    pub vehicles: Vec<u32>,
    /// Wall time of each K (the scenario repeats if it is shorter).
    #[arg(long, value_parser = parse_duration, default_value = "30s")]
    pub duration: Duration,
    /// Output folder (default runs/scale-<start time>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// iceoryx2 prefix (default: `[runtime] prefix`); K runs under `<prefix>k<K>_`.
    #[arg(long)]
    pub prefix: Option<String>,
    /// No live status line during the runs.
    #[arg(long)]
    pub quiet: bool,
    /// What the vehicles run, overriding `[runtime] detector`: `learned`, `none`,
    /// `noise-model` (synthetic load for the edge's capacity: lists from the detector's
    /// measured error model, vehicles hosted many per process; every report says so) or
    /// `recorded` (the lists of `[runtime] recorded_lists`, a recording of the same scenario
    /// with the same K).
    #[arg(long, value_parser = parse_detector)]
    pub detector: Option<VehicleDetector>,
}

fn parse_detector(s: &str) -> Result<VehicleDetector, String> {
    VehicleDetector::from_name(s)
        .ok_or_else(|| format!("{s:?}: expected learned, none, noise-model or recorded"))
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (mut cfg, path) = super::load_config(config)?;
    if let Some(d) = args.detector {
        cfg.runtime.detector = d;
        cfg.validate()
            .map_err(|e| anyhow::anyhow!("--detector {}: {}: {}", d.name(), e.path, e.message))?;
    }
    let out = args
        .out
        .unwrap_or_else(|| PathBuf::from("runs").join(format!("scale-{}", timestamp())));
    let opts = ScaleOptions {
        vehicles: args.vehicles,
        duration: args.duration,
        out: out.clone(),
        prefix: args.prefix,
        quiet: args.quiet,
    };
    let r = scale::run(&cfg, &path, &opts, |line| eprintln!("{line}"))?;
    for p in &r.points {
        println!("{}", scale::point_line(p));
    }
    match r.largest_k_within_limits {
        Some(k) => println!(
            "largest K with <= {} % deadline misses and <= {} % lists late or missing: {k}",
            100.0 * r.miss_rate_limit,
            100.0 * r.list_loss_limit
        ),
        None => println!(
            "no K ran within {} % deadline misses and {} % lists late or missing",
            100.0 * r.miss_rate_limit,
            100.0 * r.list_loss_limit
        ),
    }
    println!("written: {} (scale.json, scale.png, k<K>/)", out.display());
    Ok(())
}
