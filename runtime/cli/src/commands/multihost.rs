//! `invs-runtime multihost`: the whole system on this machine as K + 1 hosts — Linux network
//! namespaces joined by veth pairs, zenoh between them (invs_campaigns::multihost, which says
//! how). Needs root. report.json gets a `network` section. `invs-runtime keygen` writes the
//! hosts' ed25519 keys for real machines.
//! The command only; the run itself is invs-campaigns' `multihost`.

use invs_campaigns::multihost::{self, MultihostOptions};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder for report.json, logs/, keys/ and network/ (default runs/<start time>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Stop after this long (e.g. 30s, 10m) instead of at the end of the scenario.
    #[arg(long, value_parser = invs_realtime::run::orchestrator::parse_duration)]
    pub duration: Option<Duration>,
    /// Intelligent vehicles K, overriding `[traffic] intelligent_vehicles`.
    #[arg(long, value_name = "K")]
    pub vehicles: Option<u32>,
    /// First part of every host's iceoryx2 prefix (default `[runtime] prefix` + "mh_"); the
    /// edge host gets `<P>edge_`, vehicle k's host `<P>v<k>_`.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Delay added to every message crossing to and from the impaired vehicle hosts (ms).
    #[arg(long, default_value_t = 0.0)]
    pub delay_ms: f64,
    /// Fraction of the messages crossing to and from the impaired vehicle hosts that are lost.
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    /// Vehicle hosts whose link gets --delay-ms / --loss (repeatable; default: every link).
    #[arg(long = "impair", value_name = "K")]
    pub impair: Vec<u32>,
    /// The link heals this long after the start (e.g. 20s): --delay-ms / --loss end then;
    /// default: they last the whole run.
    #[arg(long, value_parser = invs_realtime::run::orchestrator::parse_duration)]
    pub impair_for: Option<Duration>,
    /// No live status line.
    #[arg(long)]
    pub quiet: bool,
    /// Skip the live AP.
    #[arg(long)]
    pub no_eval: bool,
    /// Fault injection (tests): vehicle 0's bridge also sends every N-th list forged,
    /// replayed and unsigned.
    #[arg(long, hide = true, default_value_t = 0)]
    pub inject_bad_every: u32,
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    let opts = MultihostOptions {
        out: args.out,
        duration: args.duration,
        vehicles: args.vehicles,
        prefix: args.prefix,
        delay_ms: args.delay_ms,
        loss: args.loss,
        impair: args.impair,
        impair_for: args.impair_for,
        quiet: args.quiet,
        no_eval: args.no_eval,
        inject_bad_every: args.inject_bad_every,
    };
    let o = multihost::run(&cfg, &path, &opts, |line| eprintln!("{line}"))?;
    print!("{}", o.to_text());
    println!(
        "written: {} (report.json with `network`, latency.png, nodes.json, logs/, network/, keys/)",
        o.run.out_dir.display()
    );
    Ok(())
}

/// `invs-runtime keygen --out DIR [--vehicles K]`.
#[derive(Debug, clap::Args)]
pub struct KeygenArgs {
    /// Folder for `edge.key`/`edge.pub` and `vehicle_<k>.key`/`.pub`.
    #[arg(long)]
    pub out: PathBuf,
    /// Vehicles (default: the scenario's `[traffic] intelligent_vehicles`).
    #[arg(long, value_name = "K")]
    pub vehicles: Option<u32>,
}

pub fn keygen(config: &Path, args: KeygenArgs) -> anyhow::Result<()> {
    let k = match args.vehicles {
        Some(k) => k,
        None => super::load_config(config)?.0.traffic.intelligent_vehicles,
    };
    let files = invs_bridge::envelope::keygen(&args.out, k)?;
    println!(
        "wrote {} key files to {} (each host keeps its own .key and every .pub)",
        files.len(),
        args.out.display()
    );
    Ok(())
}
