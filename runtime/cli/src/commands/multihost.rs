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
    /// Many edges and a cloud: N edges (2–16), each this system with its own fleet
    /// (`[scenario] seed` + e), and a cloud host averaging the edges' models every `[learning]
    /// cloud_every_rounds` edge rounds; needs live FL. OUT/multi_edge.json, OUT/edge_<e>/.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub edges: u32,
    /// One edge of a multi-edge run (set by `--edges`): this edge's index.
    #[arg(long, hide = true, requires_all = ["cloud_netns", "cloud_connect", "cloud_keys", "cloud_key_prefix"])]
    pub edge_index: Option<u32>,
    /// One edge of a multi-edge run: the cloud host's network namespace.
    #[arg(long, hide = true)]
    pub cloud_netns: Option<String>,
    /// One edge of a multi-edge run: the cloud's zenoh endpoint.
    #[arg(long, hide = true)]
    pub cloud_connect: Option<String>,
    /// One edge of a multi-edge run: the cloud link's keys folder.
    #[arg(long, hide = true)]
    pub cloud_keys: Option<PathBuf>,
    /// One edge of a multi-edge run: the cloud link's zenoh key prefix.
    #[arg(long, hide = true)]
    pub cloud_key_prefix: Option<String>,
    /// Fault injection (tests): with --edges, `E:N` takes edge E's link to the cloud down once
    /// N cloud models reached it; for one edge of a multi-edge run, N.
    #[arg(long, hide = true, value_name = "E:N|N")]
    pub inject_cloud_link_down_after: Option<String>,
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
        edges: args.edges,
        cloud_link_down: match &args.inject_cloud_link_down_after {
            Some(v) if args.edges > 1 => Some(parse_edge_n(v)?),
            _ => None,
        },
        cloud: match (
            args.edge_index,
            args.cloud_netns,
            args.cloud_connect,
            args.cloud_keys,
            args.cloud_key_prefix,
        ) {
            (Some(edge_index), Some(netns), Some(endpoint), Some(keys_dir), Some(key_prefix)) => {
                Some(multihost::EdgeCloud {
                    edge_index,
                    netns,
                    endpoint,
                    keys_dir,
                    key_prefix,
                    link_down_after: match &args.inject_cloud_link_down_after {
                        Some(n) => n.parse().map_err(|_| {
                            anyhow::anyhow!("--inject-cloud-link-down-after {n:?}: not a count")
                        })?,
                        None => 0,
                    },
                })
            }
            _ => None,
        },
    };
    if opts.edges > 1 {
        let r = invs_campaigns::multi_edge::run(&cfg, &path, &opts, |line| eprintln!("{line}"))?;
        print!("{}", r.to_text());
        println!(
            "written: {} (multi_edge.json; each edge's run in edge_<e>/, logs/, network/cloud.json)",
            opts.out
                .as_deref()
                .map_or_else(|| "runs/<start time>".into(), |p| p.display().to_string())
        );
        return Ok(());
    }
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

/// `E:N` of `--inject-cloud-link-down-after`.
fn parse_edge_n(v: &str) -> anyhow::Result<(u32, u32)> {
    let bad = || anyhow::anyhow!("--inject-cloud-link-down-after {v:?}: expected E:N");
    let (e, n) = v.split_once(':').ok_or_else(bad)?;
    Ok((e.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?))
}
