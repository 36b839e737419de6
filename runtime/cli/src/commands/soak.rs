//! `invs-runtime soak --config FILE --duration 10m`: repeats the scenario for a long time and
//! reports deadline misses per 10 000 frames, latency percentiles over time and resident memory
//! of every node at the start and the end (invs_campaigns::soak). With `--chaos [--seed S]` it
//! injects faults on a seeded schedule (invs_campaigns::chaos); report.json then has a `chaos`
//! section.
//! The command only; the campaign itself is invs-campaigns' `soak`.

use invs_campaigns::chaos::ChaosPlan;
use invs_campaigns::soak::{self, SoakOptions};
use invs_realtime::run::orchestrator::{self, parse_duration};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// How long to run (e.g. 10m, 90s).
    #[arg(long, value_parser = parse_duration, default_value = "10m")]
    pub duration: Duration,
    /// Width of the latency-over-time windows.
    #[arg(long, value_parser = parse_duration, default_value = "60s")]
    pub window: Duration,
    /// Output folder (default runs/soak-<start time>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// iceoryx2 prefix (default: `[runtime] prefix`).
    #[arg(long)]
    pub prefix: Option<String>,
    #[arg(long)]
    pub quiet: bool,
    /// Intelligent vehicles K, overriding `[traffic] intelligent_vehicles`.
    #[arg(long, value_name = "K")]
    pub vehicles: Option<u32>,
    /// Record the soak into this MCAP file (to measure what recording costs).
    #[arg(long, value_name = "R.mcap")]
    pub record: Option<PathBuf>,
    /// With --record: the clouds of every N-th frame only (0: none).
    #[arg(long, value_name = "N", default_value_t = 1, requires = "record")]
    pub record_clouds: u32,
    /// Inject faults on a seeded schedule: kills, a stopped vehicle, a rogue publisher, stale
    /// shared memory at the start (and a NaN upload when live FL runs).
    #[arg(long)]
    pub chaos: bool,
    /// Seed of the chaos schedule.
    #[arg(long, default_value_t = 1, requires = "chaos")]
    pub seed: u64,
    /// Spacing between one fault's recovery and the next fault: this to twice this (tests use
    /// a dense schedule).
    #[arg(long, hide = true, value_parser = parse_duration, default_value = "20s")]
    pub chaos_interval: Duration,
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!("soak-{}", orchestrator::timestamp()))
    });
    let opts = SoakOptions {
        duration: args.duration,
        window: args.window,
        out: out.clone(),
        prefix: args.prefix,
        quiet: args.quiet,
        vehicles: args.vehicles,
        record: args.record,
        record_clouds: args.record_clouds,
        chaos: args.chaos.then_some(ChaosPlan {
            seed: args.seed,
            interval: args.chaos_interval,
        }),
    };
    let o = soak::run(&cfg, &path, &opts)?;
    print!("{}", o.to_text());
    println!("written: {}", out.display());
    Ok(())
}
