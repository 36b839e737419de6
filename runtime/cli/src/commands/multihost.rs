//! `invs-runtime multihost`: the whole system on this machine as K + 1 hosts — Linux network
//! namespaces joined by veth pairs, each host with its own iceoryx2 prefix, zenoh between
//! them (invs-bridge). The edge host runs the world (frame clock and truth, no clouds), the
//! edge and its bridge; vehicle k's host runs its own world follower (its cloud only), the
//! vehicle and its bridge. Needs root. The namespaces are removed at the end, on Ctrl-C and
//! on an error; a set left by a killed run is removed at the next start. report.json gets a
//! `network` section (bytes per frame beside the raw cloud, latency per link, rejections).
//! `invs-runtime keygen` writes the hosts' ed25519 keys for real machines.

use anyhow::Context;
use invs_bridge::netns::{self, Hosts};
use invs_bridge::report::{self, HostEntry};
use invs_realtime::run::supervisor::{HostPlan, HostSlot};
use invs_transport::Domain;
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
    let mut cfg = match args.vehicles {
        Some(k) => invs_realtime::run::orchestrator::with_vehicles(&cfg, &path, k)?,
        None => cfg,
    };
    if !netns::is_root() {
        return Err(netns::NetnsError::NotRoot.into());
    }
    let k = cfg.traffic.intelligent_vehicles;
    for r in netns::clean_stale().context("cannot list the network namespaces")? {
        eprintln!("removed a stale namespace of a killed run: {r}");
    }
    let out_dir = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(invs_realtime::run::orchestrator::timestamp())
    });
    std::fs::create_dir_all(&out_dir)
        .with_context(|| format!("cannot create the output folder {}", out_dir.display()))?;
    let out_abs = std::fs::canonicalize(&out_dir)?;
    // Fresh keys per run; a deployment makes them once with `invs-runtime keygen`.
    let keys = out_abs.join("keys");
    invs_bridge::envelope::keygen(&keys, k)?;
    let stats_dir = out_abs.join("network");
    std::fs::create_dir_all(&stats_dir)?;
    for f in std::fs::read_dir(&stats_dir)?.flatten() {
        let _ = std::fs::remove_file(f.path());
    }

    let hosts = Hosts::create(k)?;
    let base = args
        .prefix
        .clone()
        .unwrap_or_else(|| format!("{}mh_", cfg.runtime.prefix));
    let edge_prefix = format!("{base}edge_");
    let vehicle_prefix = |v: u32| format!("{base}v{v}_");
    for p in std::iter::once(edge_prefix.clone()).chain((0..k).map(vehicle_prefix)) {
        let d = Domain::new(&p)?;
        d.refuse_if_running(invs_transport::node_names::is_runtime_node_name)?;
        d.reclaim_stale()?;
        let _ = std::fs::remove_dir_all(d.state_dir());
    }
    // Every host reads one config: the keys and the run's own zenoh key prefix here; each
    // bridge's endpoints and link faults on its command line.
    cfg.network.keys_dir = keys.display().to_string();
    cfg.network.key_prefix = format!("invs/mh{}", std::process::id());
    let endpoint = hosts.edge_endpoint();
    let impaired = |v: u32| {
        (args.delay_ms > 0.0 || args.loss > 0.0)
            && (args.impair.is_empty() || args.impair.contains(&v))
    };
    // One absolute end for every bridge (CLOCK_REALTIME), so a restarted bridge does not
    // start its faults over.
    let impair_until_ns = args.impair_for.map_or(0, |d| {
        invs_bridge::bridge::real_now_ns() + d.as_nanos() as u64
    });
    let fault_args = || {
        vec![
            "--delay-ms".to_string(),
            args.delay_ms.to_string(),
            "--loss".to_string(),
            args.loss.to_string(),
            "--impair-until-realtime-ns".to_string(),
            impair_until_ns.to_string(),
        ]
    };
    let edge_args = {
        let mut a = vec!["--listen".to_string(), endpoint.clone()];
        // The edge side of an impaired link: the edge receives every vehicle's list, so a
        // delay here is on all links; only when every link is impaired.
        if (0..k).all(impaired) {
            a.extend(fault_args());
        }
        a
    };
    let plan = HostPlan {
        edge: HostSlot {
            netns: hosts.edge.netns.clone(),
            prefix: edge_prefix.clone(),
            bridge_args: edge_args,
        },
        vehicles: hosts
            .vehicles
            .iter()
            .enumerate()
            .map(|(v, h)| {
                let v = v as u32;
                let mut a = vec!["--connect".to_string(), endpoint.clone()];
                if impaired(v) {
                    a.extend(fault_args());
                }
                if v == 0 && args.inject_bad_every > 0 {
                    a.extend([
                        "--inject-bad-every".into(),
                        args.inject_bad_every.to_string(),
                    ]);
                }
                HostSlot {
                    netns: h.netns.clone(),
                    prefix: vehicle_prefix(v),
                    bridge_args: a,
                }
            })
            .collect(),
        stats_dir: stats_dir.clone(),
    };
    eprintln!(
        "multihost: {} hosts in network namespaces ({} … {}), zenoh on {endpoint}",
        k + 1,
        hosts.edge.netns,
        hosts.vehicles.last().map_or("", |h| h.netns.as_str()),
    );
    let sys = invs_realtime::run::orchestrator::Args {
        out: Some(out_dir.clone()),
        prefix: Some(edge_prefix.clone()),
        duration: args.duration,
        quiet: args.quiet,
        no_eval: args.no_eval,
        hosts: Some(plan),
        ..Default::default()
    };
    let outcome = invs_realtime::run::orchestrator::run(&cfg, &path, &sys);
    let entries: Vec<HostEntry> = hosts
        .all()
        .map(|h| HostEntry {
            name: h.name.clone(),
            namespace: h.netns.clone(),
            address: h.address.clone(),
            iceoryx2_prefix: if h.name == "edge" {
                edge_prefix.clone()
            } else {
                vehicle_prefix(h.name.trim_start_matches("vehicle_").parse().unwrap_or(0))
            },
        })
        .collect();
    // The namespaces go first, whatever the run's outcome.
    drop(hosts);
    let o = outcome?;
    let net = report::build(&stats_dir, entries);
    let report_path = o.out_dir.join("report.json");
    let mut json: serde_json::Value = serde_json::from_slice(
        &std::fs::read(&report_path)
            .with_context(|| format!("cannot read {}", report_path.display()))?,
    )?;
    json["network"] = serde_json::to_value(&net)?;
    std::fs::write(&report_path, serde_json::to_vec_pretty(&json)?)
        .with_context(|| format!("cannot write {}", report_path.display()))?;
    print!("{}", o.report.to_text());
    print!("{}", network_text(&net));
    if let Some(d) = args.impair_for {
        // Whether the system came back once the link healed, window by window.
        let w = &o.report.counters.lists_by_window;
        let series: Vec<String> = w
            .iter()
            .map(|w| {
                format!(
                    "{:.0}s {:.1}%",
                    w.start_s,
                    100.0 * w.lists_late_or_missing as f64 / w.lists_expected.max(1) as f64
                )
            })
            .collect();
        println!(
            "  link healed {:.0} s after the start; lists late or missing per window: {}",
            d.as_secs_f64(),
            series.join(", ")
        );
    }
    println!(
        "written: {} (report.json with `network`, latency.png, nodes.json, logs/, network/, keys/)",
        o.out_dir.display()
    );
    Ok(())
}

fn network_text(n: &report::NetworkReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "network: {} between {} hosts ({})",
        n.transport,
        n.hosts.len(),
        n.zenoh
    );
    for (host, b) in &n.bytes_per_frame {
        let _ = write!(
            s,
            "  {host:<11} sent {:>8.0} B/frame  received {:>8.0} B/frame",
            b.sent_bytes_per_frame, b.received_bytes_per_frame
        );
        if let Some(raw) = b.raw_cloud_bytes_per_frame {
            let _ = write!(s, "  (its raw cloud {raw:.0} B/frame stays on the host)");
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(
        s,
        "  point cloud bytes crossing hosts: {}",
        n.point_cloud_bytes_crossing_hosts
    );
    for (link, l) in &n.latency {
        let _ = writeln!(
            s,
            "  {link:<20} p50 {:>7.0} µs  p99 {:>7.0} µs  ({} messages)",
            l.p50_us, l.p99_us, l.messages
        );
    }
    let r = &n.rejected;
    let _ = writeln!(
        s,
        "  rejected by signature check: {} (forged {}, replayed {}, unsigned {}, unknown sender {}, malformed {})",
        r.total(),
        r.forged,
        r.replayed,
        r.unsigned,
        r.unknown_sender,
        r.malformed
    );
    if !n.missing_stats.is_empty() {
        let _ = writeln!(s, "  hosts without bridge stats: {:?}", n.missing_stats);
    }
    s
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
