//! The multi-edge run (`invs-runtime multihost --edges N`): N edges, each a whole multi-host
//! system of its own (its edge host, its K vehicle hosts, its own scenario seed:
//! `[scenario] seed` + e), and one cloud host, all in network namespaces on this machine. Each
//! edge runs its FL rounds with its vehicles; every `[learning] cloud_every_rounds` rounds (and
//! after the last) it uploads its g and the round's samples to the cloud, which averages the
//! edges' models by samples and sends the result down; the edge broadcasts it as g, so the
//! vehicles' test phase runs on the cloud's model. A missing edge (its host gone, its link
//! down) is treated as a missing vehicle is at its edge: no heartbeat → gone, the cloud round
//! aggregates the rest; an edge without an answer keeps its own g after `cloud_timeout_s`.
//!
//! Each edge's run is a child `invs-runtime multihost` process (its own namespaces, prefixes,
//! keys and report in `OUT/edge_<e>/`), linked to the cloud's namespace by a veth pair; the
//! cloud is `invs-runtime node cloud` in its own namespace. `OUT/multi_edge.json` gathers the
//! edges' rounds, the cloud's rounds and the bytes per round of every link.
//! Not one edge's multi-host run ([`crate::multihost`]), which this starts N times.

use crate::multihost::MultihostOptions;
use anyhow::Context;
use invs_bridge::cloud::{self, CloudRound, CloudStats};
use invs_bridge::netns::CloudHost;
use invs_scenario::Config;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// One edge's outcome, from its report.json.
#[derive(Debug, Clone, Serialize)]
pub struct EdgeSummary {
    pub edge: u32,
    pub scenario_seed: u64,
    pub out_dir: PathBuf,
    /// The child's exit (`exit code 0`, …).
    pub exit: String,
    pub ended: Option<String>,
    pub vehicles: u32,
    /// The edge's own rounds: round, status, round_ms, accepted vehicles.
    pub rounds: serde_json::Value,
    /// The FL phase at the edge, first broadcast → final broadcast (s), cloud waits included.
    pub edge_fl_s: Option<f64>,
    pub final_model_version: Option<u64>,
    /// Whether the final g is a cloud model (version ≥ invs-nodes' CLOUD_VERSION_BASE).
    pub final_model_from_cloud: bool,
    /// Test-phase object lists by the model version that made them.
    pub test_lists_by_model_version: BTreeMap<String, u64>,
    pub point_cloud_bytes_crossing_hosts: u64,
}

/// Bytes per round of one link, each direction (signed envelopes; zenoh and TCP framing not
/// counted), and the rounds they are divided by.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LinkBytes {
    pub rounds: u64,
    /// Towards the cloud / the edge (from a vehicle, from an edge): the uploads.
    pub up_bytes_per_round: f64,
    /// Away from it: g or the cloud model, and the acks.
    pub down_bytes_per_round: f64,
    /// Heartbeats over the whole run (not per round: they go on at 4 Hz).
    pub heartbeat_bytes: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct MultiEdgeReport {
    pub edges: u32,
    pub cloud_every_rounds: u32,
    pub cloud_timeout_s: f64,
    pub cloud_rounds: Vec<CloudRound>,
    pub cloud_rejected: invs_bridge::envelope::RejectCounts,
    pub per_edge: Vec<EdgeSummary>,
    /// `edge_<e><->cloud` (per cloud round) and `edge_<e>/vehicle_<k><->edge_<e>` (per edge
    /// round).
    pub links: BTreeMap<String, LinkBytes>,
    pub point_cloud_bytes_crossing_hosts: u64,
    /// Whole run, command start → every edge done (s).
    pub wall_s: f64,
}

/// The model version from which a g is the cloud's (invs-nodes' `fl_edge::CLOUD_VERSION_BASE`).
pub const CLOUD_VERSION_BASE: u64 = 100_000;

/// Runs `opts.edges` edges and the cloud; `progress` gets the lines said before and during.
pub fn run(
    cfg: &Config,
    config_path: &Path,
    opts: &MultihostOptions,
    mut progress: impl FnMut(&str),
) -> anyhow::Result<MultiEdgeReport> {
    let edges = opts.edges;
    anyhow::ensure!(
        (2..=16).contains(&edges),
        "--edges takes 2 to 16 edges, not {edges}"
    );
    anyhow::ensure!(
        opts.delay_ms == 0.0
            && opts.loss == 0.0
            && opts.impair.is_empty()
            && opts.impair_for.is_none()
            && opts.inject_bad_every == 0,
        "--edges takes no --delay-ms, --loss, --impair, --impair-for or --inject-bad-every: \
         run one edge's system (without --edges) for a bad vehicle link"
    );
    anyhow::ensure!(
        cfg.learning.enabled,
        "--edges runs the edges' FL rounds and the cloud's: it needs live FL \
         (`--set learning.enabled=true`)"
    );
    // A bad --vehicles is refused here, naming the file and the field, rather than in every
    // edge's run (each applies it itself).
    crate::multihost::preflight(cfg, config_path, opts, &mut progress)?;
    // `[learning]` as each edge runs it: linked to the cloud.
    let mut l = cfg.learning.clone();
    l.cloud = true;
    let cloud_rounds = (0..l.rounds).filter(|&r| l.is_cloud_round(r)).count() as f64;
    // The world resumes after rounds × round_timeout_s + 120 s whatever the edge does; the
    // cloud's waits are not in that limit.
    if cloud_rounds * l.cloud_timeout_s > 120.0 {
        progress(&format!(
            "note: {cloud_rounds} cloud rounds × cloud_timeout_s {} s may outlast the world's FL              pause limit (rounds × round_timeout_s + 120 s) if the cloud never answers",
            l.cloud_timeout_s
        ));
    }
    let t0 = Instant::now();
    let out = opts.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(invs_realtime::run::orchestrator::timestamp())
    });
    std::fs::create_dir_all(out.join("logs"))
        .with_context(|| format!("cannot create the output folder {}", out.display()))?;
    let out = std::fs::canonicalize(&out)?;
    let keys = out.join("cloud_keys");
    cloud::keygen(&keys, edges)?;
    std::fs::create_dir_all(out.join("network"))?;
    let exe = std::env::current_exe().context("cannot find the invs-runtime executable")?;
    let base = opts
        .prefix
        .clone()
        .unwrap_or_else(|| format!("{}mh_", cfg.runtime.prefix));
    let key_prefix = format!("invs/cloud{}", std::process::id());

    // Each edge's own config: its scenario seed, and its rounds linked to the cloud.
    let mut configs = Vec::new();
    for e in 0..edges {
        let mut c = cfg.clone();
        c.scenario.seed = cfg.scenario.seed + e as u64;
        c.learning = l.clone();
        let p = out.join(format!("edge_{e}.toml"));
        std::fs::write(&p, c.to_toml().context("cannot write the config as TOML")?)?;
        configs.push((p, c.scenario.seed));
    }

    let host = CloudHost::create()?;
    let endpoint = host.endpoint(cloud::CLOUD_PORT);
    let cloud_stats = out.join("network/cloud.json");
    let mut cloud_child = spawn(
        &host.netns,
        &exe,
        &configs[0].0,
        &[
            "node".into(),
            "--prefix".into(),
            format!("{base}cloud_"),
            "cloud".into(),
            "--edges".into(),
            edges.to_string(),
            "--listen".into(),
            endpoint.clone(),
            "--keys".into(),
            keys.display().to_string(),
            "--key-prefix".into(),
            key_prefix.clone(),
            "--stats".into(),
            cloud_stats.display().to_string(),
        ],
        &out.join("logs/cloud.log"),
    )?;
    progress(&format!(
        "multihost --edges {edges}: the cloud in {} on {endpoint}; {edges} edges with {} \
         vehicle hosts each",
        host.netns,
        opts.vehicles.unwrap_or(cfg.traffic.intelligent_vehicles)
    ));
    let mut children: Vec<Child> = Vec::new();
    let started = (|| -> anyhow::Result<()> {
        for (e, (p, seed)) in configs.iter().enumerate() {
            let mut a: Vec<String> = vec![
                "multihost".into(),
                "--out".into(),
                out.join(format!("edge_{e}")).display().to_string(),
                "--prefix".into(),
                format!("{base}e{e}_"),
                "--quiet".into(),
                "--edge-index".into(),
                e.to_string(),
                "--cloud-netns".into(),
                host.netns.clone(),
                "--cloud-connect".into(),
                endpoint.clone(),
                "--cloud-keys".into(),
                keys.display().to_string(),
                "--cloud-key-prefix".into(),
                key_prefix.clone(),
            ];
            if let Some(d) = opts.duration {
                a.extend(["--duration".into(), format!("{}ms", d.as_millis())]);
            }
            if let Some(k) = opts.vehicles {
                a.extend(["--vehicles".into(), k.to_string()]);
            }
            if opts.no_eval {
                a.push("--no-eval".into());
            }
            if let Some((de, n)) = opts.cloud_link_down
                && de == e as u32
            {
                a.extend(["--inject-cloud-link-down-after".into(), n.to_string()]);
            }
            let log = out.join(format!("logs/edge_{e}.log"));
            children.push(spawn_plain(&exe, p, &a, &log)?);
            progress(&format!(
                "edge {e}: scenario seed {seed}, {}",
                log.display()
            ));
        }
        Ok(())
    })();
    let exits = wait_all(&mut children);
    // The cloud goes once every edge is done.
    stop(&mut cloud_child, Duration::from_secs(5));
    drop(host);
    started?;
    let stats: CloudStats = std::fs::read(&cloud_stats)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    let report = build(
        cfg,
        &out,
        &configs,
        &exits,
        &stats,
        t0.elapsed().as_secs_f64(),
    )?;
    std::fs::write(
        out.join("multi_edge.json"),
        serde_json::to_vec_pretty(&report)?,
    )?;
    Ok(report)
}

/// `exe --config CONFIG ARGS` in namespace `ns`, its output into `log`, dying with this one.
fn spawn(
    ns: &str,
    exe: &Path,
    config: &Path,
    args: &[String],
    log: &Path,
) -> anyhow::Result<Child> {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns]).arg(exe);
    finish_spawn(c, config, args, log)
}

fn spawn_plain(exe: &Path, config: &Path, args: &[String], log: &Path) -> anyhow::Result<Child> {
    finish_spawn(Command::new(exe), config, args, log)
}

fn finish_spawn(
    mut c: Command,
    config: &Path,
    args: &[String],
    log: &Path,
) -> anyhow::Result<Child> {
    let f =
        std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    c.arg("--config").arg(config).args(args);
    c.stdin(Stdio::null()).stdout(f.try_clone()?).stderr(f);
    if std::env::var_os("RUST_LOG").is_none() {
        c.env("RUST_LOG", "info");
    }
    // SAFETY: prctl is a plain system call, async-signal-safe, touching no parent memory.
    unsafe {
        use std::os::unix::process::CommandExt;
        c.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    c.spawn().context("cannot start a child invs-runtime")
}

/// Waits for every child; their exits as text.
fn wait_all(children: &mut [Child]) -> Vec<String> {
    let mut exits: Vec<Option<String>> = vec![None; children.len()];
    while exits.iter().any(Option::is_none) {
        for (c, x) in children.iter_mut().zip(exits.iter_mut()) {
            if x.is_none()
                && let Ok(Some(st)) = c.try_wait()
            {
                *x = Some(match st.code() {
                    Some(code) => format!("exit code {code}"),
                    None => format!("{st}"),
                });
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    exits.into_iter().map(Option::unwrap_or_default).collect()
}

/// SIGTERM, then SIGKILL after `grace`.
fn stop(c: &mut Child, grace: Duration) {
    // SAFETY: kill with a child's own pid.
    unsafe {
        libc::kill(c.id() as i32, libc::SIGTERM);
    }
    let t0 = Instant::now();
    while t0.elapsed() < grace {
        if matches!(c.try_wait(), Ok(Some(_))) {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = c.kill();
    let _ = c.wait();
}

fn traffic(v: &serde_json::Value, host: &str, dir: &str, key: &str) -> (u64, u64) {
    let t = &v["network"]["fl_traffic"][host][dir][key];
    (
        t["messages"].as_u64().unwrap_or(0),
        t["bytes"].as_u64().unwrap_or(0),
    )
}

/// The report from the edges' report.json files and the cloud's stats.
fn build(
    cfg: &Config,
    out: &Path,
    configs: &[(PathBuf, u64)],
    exits: &[String],
    stats: &CloudStats,
    wall_s: f64,
) -> anyhow::Result<MultiEdgeReport> {
    let mut per_edge = Vec::new();
    let mut links = BTreeMap::new();
    let mut clouds_crossing = 0;
    let cloud_rounds = stats.rounds.len() as u64;
    for (e, (_, seed)) in configs.iter().enumerate() {
        let e = e as u32;
        let dir = out.join(format!("edge_{e}"));
        let r: serde_json::Value = std::fs::read(dir.join("report.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok())
            .unwrap_or(serde_json::Value::Null);
        let l = &r["learning"];
        let fv = l["final_model_version"].as_u64();
        let pc = r["network"]["point_cloud_bytes_crossing_hosts"]
            .as_u64()
            .unwrap_or(0);
        clouds_crossing += pc;
        let vehicles = r["vehicles"].as_u64().unwrap_or(0) as u32;
        per_edge.push(EdgeSummary {
            edge: e,
            scenario_seed: *seed,
            out_dir: dir.clone(),
            exit: exits.get(e as usize).cloned().unwrap_or_default(),
            ended: r["ended"].as_str().map(str::to_string),
            vehicles,
            rounds: l["rounds"].clone(),
            edge_fl_s: l["edge_fl_s"].as_f64(),
            final_model_version: fv,
            final_model_from_cloud: fv.is_some_and(|v| v >= CLOUD_VERSION_BASE),
            test_lists_by_model_version: serde_json::from_value(
                l["lists_by_model_version"]["test_phase"].clone(),
            )
            .unwrap_or_default(),
            point_cloud_bytes_crossing_hosts: pc,
        });
        // The edge ↔ cloud link, as the edge's bridge counted it.
        let (_, up) = traffic(
            &r,
            "edge",
            "sent",
            &format!("{}/model", cloud::edge_name(e)),
        );
        let (_, down) = traffic(&r, "edge", "received", "cloud/model");
        let (_, beat) = traffic(
            &r,
            "edge",
            "sent",
            &format!("{}/alive", cloud::edge_name(e)),
        );
        let per = |b: u64, n: u64| if n > 0 { b as f64 / n as f64 } else { 0.0 };
        links.insert(
            format!("{}<->cloud", cloud::edge_name(e)),
            LinkBytes {
                rounds: cloud_rounds,
                up_bytes_per_round: per(up, cloud_rounds),
                down_bytes_per_round: per(down, cloud_rounds),
                heartbeat_bytes: beat,
            },
        );
        // Each vehicle ↔ its edge, as the vehicle host's bridge counted it.
        let rounds = cfg.learning.rounds as u64;
        for k in 0..vehicles {
            let host = format!("vehicle_{k}");
            let up_key = format!("{}/vehicle_{k}", invs_msgs::names::UPLOAD);
            let (_, up) = traffic(&r, &host, "sent", &up_key);
            let (_, g) = traffic(&r, &host, "received", invs_msgs::names::GLOBAL_MODEL);
            let (_, ack) = traffic(&r, &host, "received", &format!("{up_key}/ack"));
            let (_, beat) = traffic(&r, &host, "sent", &format!("invs/bridge/vehicle_{k}/alive"));
            links.insert(
                format!(
                    "{}/vehicle_{k}<->{}",
                    cloud::edge_name(e),
                    cloud::edge_name(e)
                ),
                LinkBytes {
                    rounds,
                    up_bytes_per_round: per(up, rounds),
                    down_bytes_per_round: per(g + ack, rounds),
                    heartbeat_bytes: beat,
                },
            );
        }
    }
    Ok(MultiEdgeReport {
        edges: configs.len() as u32,
        cloud_every_rounds: cfg.learning.cloud_every_rounds,
        cloud_timeout_s: cfg.learning.cloud_timeout_s,
        cloud_rounds: stats.rounds.clone(),
        cloud_rejected: stats.rejected,
        per_edge,
        links,
        point_cloud_bytes_crossing_hosts: clouds_crossing,
        wall_s,
    })
}

impl MultiEdgeReport {
    /// A few lines: the cloud's rounds, each edge's, the links.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "multi-edge FL: {} edges and a cloud, a cloud round every {} edge round(s) ({:.0} s)",
            self.edges, self.cloud_every_rounds, self.wall_s
        );
        for r in &self.cloud_rounds {
            let acc: Vec<String> = r
                .accepted
                .iter()
                .map(|u| {
                    format!(
                        "edge_{} ({} samples, +{:.1} s)",
                        u.edge, u.samples, u.arrived_s
                    )
                })
                .collect();
            let _ = writeln!(
                s,
                "  cloud round {}: {} in {:.1} s, averaged [{}], missing {:?} (gone {:?}), rejected {:?}",
                r.round,
                r.status,
                r.round_s,
                acc.join(", "),
                r.missing,
                r.gone,
                r.rejected
            );
        }
        for e in &self.per_edge {
            let _ = writeln!(
                s,
                "  edge_{} (seed {}, {} vehicles): {}, final g version {:?}{}, FL phase {:.1} s, \
                 test-phase lists by version {:?}",
                e.edge,
                e.scenario_seed,
                e.vehicles,
                e.ended.as_deref().unwrap_or(&e.exit),
                e.final_model_version,
                if e.final_model_from_cloud {
                    " (the cloud's)"
                } else {
                    " (its own)"
                },
                e.edge_fl_s.unwrap_or(f64::NAN),
                e.test_lists_by_model_version
            );
        }
        for (link, b) in &self.links {
            let _ = writeln!(
                s,
                "  {link:<28} up {:>9.0} B/round  down {:>9.0} B/round  ({} rounds; heartbeats {} B)",
                b.up_bytes_per_round, b.down_bytes_per_round, b.rounds, b.heartbeat_bytes
            );
        }
        let _ = writeln!(
            s,
            "  point cloud bytes crossing hosts: {}",
            self.point_cloud_bytes_crossing_hosts
        );
        s
    }
}
