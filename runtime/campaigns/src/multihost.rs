//! The multi-host run (`invs-runtime multihost`): the whole system on this machine as K + 1
//! hosts — Linux network namespaces joined by veth pairs, each host with its own iceoryx2
//! prefix, zenoh between them (invs-bridge). The edge host runs the world (frame clock and
//! truth, no clouds), the edge and its bridge; vehicle k's host runs its own world follower
//! (its cloud only), the vehicle and its bridge. Needs root. The namespaces are removed at the
//! end, on Ctrl-C and on an error; a set left by a killed run is removed at the next start.
//! report.json gets a `network` section (bytes per frame beside the raw cloud, latency per
//! link, rejections).
//! Not the command's argument handling (invs-runtime's `commands::multihost`).
//!
//! The run goes in phases: [`prepare`] (root, stale namespaces, output folder, keys), the
//! hosts, [`claim_prefixes`], [`host_plan`] (each bridge's endpoints and link faults), the
//! orchestrator's run over the plan, and [`add_network_section`].

use anyhow::Context;
use invs_bridge::netns::{self, Hosts};
use invs_bridge::report::{self, HostEntry, NetworkReport};
use invs_realtime::run::orchestrator::{self, RunOutcome};
use invs_realtime::run::supervisor::{HostPlan, HostSlot};
use invs_scenario::Config;
use invs_transport::Domain;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, Clone, Default)]
pub struct MultihostOptions {
    /// Output folder for report.json, logs/, keys/ and network/ (default `runs/<start time>/`).
    pub out: Option<PathBuf>,
    /// Stop after this long instead of at the end of the scenario.
    pub duration: Option<Duration>,
    /// Intelligent vehicles K, overriding `[traffic] intelligent_vehicles`.
    pub vehicles: Option<u32>,
    /// First part of every host's iceoryx2 prefix (default `[runtime] prefix` + "mh_").
    pub prefix: Option<String>,
    /// Delay added to every message crossing to and from the impaired vehicle hosts (ms).
    pub delay_ms: f64,
    /// Fraction of the messages crossing to and from the impaired vehicle hosts that are lost.
    pub loss: f64,
    /// Vehicle hosts whose link gets the delay and loss (empty: every link).
    pub impair: Vec<u32>,
    /// The link heals this long after the start (None: the faults last the whole run).
    pub impair_for: Option<Duration>,
    pub quiet: bool,
    pub no_eval: bool,
    /// Fault injection (tests): vehicle 0's bridge also sends every N-th list forged,
    /// replayed and unsigned (0: none).
    pub inject_bad_every: u32,
    /// Multi-edge (`--edges N`, N ≥ 2): N such systems and a cloud host ([`crate::multi_edge`]).
    pub edges: u32,
    /// One edge's system of a multi-edge run: its link to the cloud.
    pub cloud: Option<EdgeCloud>,
    /// Fault injection (tests, `--edges`): edge E's host takes its link to the cloud down once
    /// N cloud models came, as (E, N).
    pub cloud_link_down: Option<(u32, u32)>,
}

/// The cloud an edge's system is linked to (one edge of a multi-edge run).
#[derive(Debug, Clone)]
pub struct EdgeCloud {
    pub edge_index: u32,
    /// The cloud host's namespace, which the edge host's veth joins.
    pub netns: String,
    /// The cloud's zenoh endpoint.
    pub endpoint: String,
    /// The cloud link's keys (`edge_<e>.key`, `cloud.pub`).
    pub keys_dir: PathBuf,
    pub key_prefix: String,
    /// Fault injection (tests): the edge host takes its link to the cloud down once this many
    /// cloud models came (0: never).
    pub link_down_after: u32,
}

/// Each host's iceoryx2 prefix: the edge host's `<base>edge_`, vehicle k's `<base>v<k>_`.
#[derive(Debug, Clone)]
pub struct Prefixes {
    pub base: String,
}

impl Prefixes {
    pub fn edge(&self) -> String {
        format!("{}edge_", self.base)
    }
    pub fn vehicle(&self, v: u32) -> String {
        format!("{}v{v}_", self.base)
    }
}

/// What a multi-host run hands back: its run and its `network` section.
#[derive(Debug)]
pub struct MultihostOutcome {
    pub run: RunOutcome,
    pub network: NetworkReport,
    /// When the impaired links healed (from the options).
    pub impair_for: Option<Duration>,
}

/// Runs the system as K + 1 namespaced hosts; `progress` gets the lines said before the run.
pub fn run(
    cfg: &Config,
    config_path: &Path,
    opts: &MultihostOptions,
    mut progress: impl FnMut(&str),
) -> anyhow::Result<MultihostOutcome> {
    let (mut cfg, dirs) = prepare(cfg, config_path, opts, &mut progress)?;
    let k = cfg.traffic.intelligent_vehicles;
    let hosts = Hosts::create(k)?;
    let prefixes = Prefixes {
        base: opts
            .prefix
            .clone()
            .unwrap_or_else(|| format!("{}mh_", cfg.runtime.prefix)),
    };
    claim_prefixes(&prefixes, k)?;
    if let Some(c) = &opts.cloud {
        netns::link_to_cloud(&hosts.edge.netns, &c.netns, c.edge_index)?;
    }
    // Every host reads one config: the keys and the run's own zenoh key prefix here; each
    // bridge's endpoints and link faults on its command line.
    cfg.network.keys_dir = dirs.keys.display().to_string();
    cfg.network.key_prefix = format!("invs/mh{}", std::process::id());
    let plan = host_plan(opts, &hosts, &prefixes, dirs.stats.clone());
    progress(&format!(
        "multihost: {} hosts in network namespaces ({} … {}), zenoh on {}",
        k + 1,
        hosts.edge.netns,
        hosts.vehicles.last().map_or("", |h| h.netns.as_str()),
        hosts.edge_endpoint(),
    ));
    let sys = orchestrator::Args {
        out: Some(dirs.out.clone()),
        prefix: Some(prefixes.edge()),
        duration: opts.duration,
        quiet: opts.quiet,
        no_eval: opts.no_eval,
        hosts: Some(plan),
        ..Default::default()
    };
    let outcome = orchestrator::run(&cfg, config_path, &sys);
    let entries = host_entries(&hosts, &prefixes);
    // The namespaces go first, whatever the run's outcome.
    drop(hosts);
    let run = outcome?;
    let network = report::build(&dirs.stats, entries);
    add_network_section(&run.out_dir.join("report.json"), &network)?;
    Ok(MultihostOutcome {
        run,
        network,
        impair_for: opts.impair_for,
    })
}

/// The run's folders: `out` as given, `keys` and `stats` (the bridges' `network/`) in it.
#[derive(Debug, Clone)]
pub struct RunDirs {
    pub out: PathBuf,
    pub keys: PathBuf,
    pub stats: PathBuf,
}

/// The fleet's config, checked for root, stale namespaces removed, the output folder made with
/// fresh keys and an empty `network/`.
pub fn prepare(
    cfg: &Config,
    config_path: &Path,
    opts: &MultihostOptions,
    progress: &mut impl FnMut(&str),
) -> anyhow::Result<(Config, RunDirs)> {
    let cfg = preflight(cfg, config_path, opts, progress)?;
    let k = cfg.traffic.intelligent_vehicles;
    let out = opts
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(orchestrator::timestamp()));
    std::fs::create_dir_all(&out)
        .with_context(|| format!("cannot create the output folder {}", out.display()))?;
    let out_abs = std::fs::canonicalize(&out)?;
    // Fresh keys per run; a deployment makes them once with `invs-runtime keygen`.
    let keys = out_abs.join("keys");
    invs_bridge::envelope::keygen(&keys, k)?;
    let stats = out_abs.join("network");
    std::fs::create_dir_all(&stats)?;
    for f in std::fs::read_dir(&stats)?.flatten() {
        let _ = std::fs::remove_file(f.path());
    }
    Ok((cfg, RunDirs { out, keys, stats }))
}

/// The fleet's config (`--vehicles` applied), checked for root, stale namespaces removed: what
/// a run must pass before it makes any namespace (one edge's, or the multi-edge run's).
pub fn preflight(
    cfg: &Config,
    config_path: &Path,
    opts: &MultihostOptions,
    progress: &mut impl FnMut(&str),
) -> anyhow::Result<Config> {
    let cfg = match opts.vehicles {
        Some(k) => orchestrator::with_vehicles(cfg, config_path, k)?,
        None => cfg.clone(),
    };
    if !netns::is_root() {
        return Err(netns::NetnsError::NotRoot.into());
    }
    for r in netns::clean_stale().context("cannot list the network namespaces")? {
        progress(&format!("removed a stale namespace of a killed run: {r}"));
    }
    Ok(cfg)
}

/// Every host's prefix: refused if a runtime is on it, dead nodes and old state removed.
pub fn claim_prefixes(prefixes: &Prefixes, k: u32) -> anyhow::Result<()> {
    for p in std::iter::once(prefixes.edge()).chain((0..k).map(|v| prefixes.vehicle(v))) {
        let d = Domain::new(&p)?;
        d.refuse_if_running(invs_transport::node_names::is_runtime_node_name)?;
        d.reclaim_stale()?;
        let _ = std::fs::remove_dir_all(d.state_dir());
    }
    Ok(())
}

/// Where each node runs, and each bridge's command line: the edge's listens, the vehicles'
/// connect; the impaired links get the delay and loss.
pub fn host_plan(
    opts: &MultihostOptions,
    hosts: &Hosts,
    prefixes: &Prefixes,
    stats_dir: PathBuf,
) -> HostPlan {
    let k = hosts.vehicles.len() as u32;
    let endpoint = hosts.edge_endpoint();
    let impaired = |v: u32| {
        (opts.delay_ms > 0.0 || opts.loss > 0.0)
            && (opts.impair.is_empty() || opts.impair.contains(&v))
    };
    // One absolute end for every bridge (CLOCK_REALTIME), so a restarted bridge does not
    // start its faults over.
    let impair_until_ns = opts.impair_for.map_or(0, |d| {
        invs_bridge::bridge::real_now_ns() + d.as_nanos() as u64
    });
    let fault_args = || {
        vec![
            "--delay-ms".to_string(),
            opts.delay_ms.to_string(),
            "--loss".to_string(),
            opts.loss.to_string(),
            "--impair-until-realtime-ns".to_string(),
            impair_until_ns.to_string(),
        ]
    };
    let edge_args = {
        let mut a = vec!["--listen".to_string(), endpoint.clone()];
        if let Some(c) = &opts.cloud {
            a.extend([
                "--connect".into(),
                c.endpoint.clone(),
                "--cloud-keys".into(),
                c.keys_dir.display().to_string(),
                "--edge-index".into(),
                c.edge_index.to_string(),
                "--cloud-key-prefix".into(),
                c.key_prefix.clone(),
            ]);
            if c.link_down_after > 0 {
                a.extend([
                    "--inject-cloud-link-down-after".into(),
                    c.link_down_after.to_string(),
                ]);
            }
        }
        // The edge side of an impaired link: the edge receives every vehicle's list, so a
        // delay here is on all links; only when every link is impaired.
        if (0..k).all(impaired) {
            a.extend(fault_args());
        }
        a
    };
    let vehicle_slot = |v: u32, netns: &str| {
        let mut a = vec!["--connect".to_string(), endpoint.clone()];
        if impaired(v) {
            a.extend(fault_args());
        }
        if v == 0 && opts.inject_bad_every > 0 {
            a.extend([
                "--inject-bad-every".into(),
                opts.inject_bad_every.to_string(),
            ]);
        }
        HostSlot {
            netns: netns.to_string(),
            prefix: prefixes.vehicle(v),
            bridge_args: a,
        }
    };
    HostPlan {
        edge: HostSlot {
            netns: hosts.edge.netns.clone(),
            prefix: prefixes.edge(),
            bridge_args: edge_args,
        },
        vehicles: hosts
            .vehicles
            .iter()
            .enumerate()
            .map(|(v, h)| vehicle_slot(v as u32, &h.netns))
            .collect(),
        stats_dir,
    }
}

/// The hosts as the `network` section lists them.
fn host_entries(hosts: &Hosts, prefixes: &Prefixes) -> Vec<HostEntry> {
    hosts
        .all()
        .map(|h| HostEntry {
            name: h.name.clone(),
            namespace: h.netns.clone(),
            address: h.address.clone(),
            iceoryx2_prefix: if h.name == "edge" {
                prefixes.edge()
            } else {
                prefixes.vehicle(h.name.trim_start_matches("vehicle_").parse().unwrap_or(0))
            },
        })
        .collect()
}

/// Adds the `network` section to the run's report.json.
pub fn add_network_section(report_path: &Path, net: &NetworkReport) -> anyhow::Result<()> {
    let mut json: serde_json::Value = serde_json::from_slice(
        &std::fs::read(report_path)
            .with_context(|| format!("cannot read {}", report_path.display()))?,
    )?;
    json["network"] = serde_json::to_value(net)?;
    std::fs::write(report_path, serde_json::to_vec_pretty(&json)?)
        .with_context(|| format!("cannot write {}", report_path.display()))
}

impl MultihostOutcome {
    /// The run's report, the network's figures and, with healed links, whether the system
    /// came back.
    pub fn to_text(&self) -> String {
        let mut s = self.run.report.to_text();
        s.push_str(&network_text(&self.network));
        if let Some(d) = self.impair_for {
            // Whether the system came back once the link healed, window by window.
            let w = &self.run.report.counters.lists_by_window;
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
            let _ = writeln!(
                s,
                "  link healed {:.0} s after the start; lists late or missing per window: {}",
                d.as_secs_f64(),
                series.join(", ")
            );
        }
        s
    }
}

/// The `network` section in a few lines.
pub fn network_text(n: &NetworkReport) -> String {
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

#[cfg(test)]
mod tests {
    use super::*;
    use invs_bridge::netns::Host;
    use std::mem::ManuallyDrop;

    /// Hosts that were never made: never dropped, since dropping removes their namespaces.
    fn hosts(k: u32) -> ManuallyDrop<Hosts> {
        let host = |name: String, last: u32| Host {
            netns: format!("ns-{name}"),
            address: format!("10.9.0.{last}"),
            name,
        };
        ManuallyDrop::new(Hosts {
            edge: host("edge".into(), 1),
            vehicles: (0..k)
                .map(|v| host(format!("vehicle_{v}"), 10 + v))
                .collect(),
        })
    }

    fn has(args: &[String], flag: &str, value: &str) -> bool {
        args.windows(2).any(|w| w[0] == flag && w[1] == value)
    }

    #[test]
    fn only_the_impaired_links_get_the_faults_and_the_edge_only_when_every_link_is() {
        let hosts = hosts(3);
        let prefixes = Prefixes { base: "t_".into() };
        let endpoint = hosts.edge_endpoint();
        let opts = MultihostOptions {
            delay_ms: 20.0,
            impair: vec![1],
            inject_bad_every: 3,
            ..Default::default()
        };
        let plan = host_plan(&opts, &hosts, &prefixes, PathBuf::from("net"));
        assert_eq!(plan.edge.bridge_args, ["--listen", endpoint.as_str()]);
        assert_eq!(plan.edge.prefix, "t_edge_");
        assert_eq!(plan.edge.netns, "ns-edge");
        let v: Vec<&[String]> = plan.vehicles.iter().map(|s| &s.bridge_args[..]).collect();
        assert!(v.iter().all(|a| has(a, "--connect", &endpoint)));
        assert!(has(v[1], "--delay-ms", "20") && has(v[1], "--impair-until-realtime-ns", "0"));
        assert!(!v[0].contains(&"--delay-ms".to_string()));
        assert!(!v[2].contains(&"--delay-ms".to_string()));
        // The forged lists come from vehicle 0's bridge only.
        assert!(has(v[0], "--inject-bad-every", "3"));
        assert!(!v[1].contains(&"--inject-bad-every".to_string()));
        assert_eq!(plan.vehicles[2].prefix, "t_v2_");
        assert_eq!(plan.vehicles[2].netns, "ns-vehicle_2");

        let every = MultihostOptions {
            loss: 0.25,
            ..Default::default()
        };
        let plan = host_plan(&every, &hosts, &prefixes, PathBuf::from("net"));
        assert!(has(&plan.edge.bridge_args, "--loss", "0.25"));
        assert!(
            plan.vehicles
                .iter()
                .all(|s| has(&s.bridge_args, "--loss", "0.25"))
        );
        // No delay and no loss: no link is impaired.
        let plan = host_plan(
            &MultihostOptions::default(),
            &hosts,
            &prefixes,
            PathBuf::new(),
        );
        assert!(plan.vehicles.iter().all(|s| s.bridge_args.len() == 2));
    }

    #[test]
    fn one_edge_of_a_multi_edge_run_connects_its_bridge_to_the_cloud_with_its_keys() {
        let hosts = hosts(2);
        let prefixes = Prefixes { base: "t_".into() };
        let opts = MultihostOptions {
            cloud: Some(EdgeCloud {
                edge_index: 2,
                netns: "ns-cloud".into(),
                endpoint: "tcp/10.232.0.1:7448".into(),
                keys_dir: PathBuf::from("/k"),
                key_prefix: "invs/cloud9".into(),
                link_down_after: 1,
            }),
            ..Default::default()
        };
        let plan = host_plan(&opts, &hosts, &prefixes, PathBuf::from("net"));
        let a = &plan.edge.bridge_args;
        assert!(has(a, "--listen", &hosts.edge_endpoint()));
        assert!(has(a, "--connect", "tcp/10.232.0.1:7448"));
        assert!(has(a, "--cloud-keys", "/k") && has(a, "--edge-index", "2"));
        assert!(has(a, "--cloud-key-prefix", "invs/cloud9"));
        assert!(has(a, "--inject-cloud-link-down-after", "1"));
        // The vehicles' bridges know nothing of the cloud.
        assert!(plan.vehicles.iter().all(|s| s.bridge_args.len() == 2));
    }

    #[test]
    fn the_network_section_is_added_to_report_json_keeping_the_rest() {
        let dir = std::env::temp_dir().join(format!("invs_mh_net_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("report.json");
        std::fs::write(
            &p,
            r#"{"frames": 60, "stages": {"fusion": {"p99_us": 1.5}}}"#,
        )
        .unwrap();
        let net = report::build(&dir, Vec::new());
        add_network_section(&p, &net).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
        assert_eq!(v["frames"], 60);
        assert_eq!(v["stages"]["fusion"]["p99_us"], 1.5);
        assert_eq!(v["network"], serde_json::to_value(&net).unwrap());
        assert!(network_text(&net).starts_with("network: "));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
