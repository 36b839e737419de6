//! The whole system in one command: claims the iceoryx2 prefix (refusing a second runtime on
//! it, reclaiming what dead nodes left), starts the edge, the K vehicles and the world as child
//! processes, watches the run (status line, monitor), stops everything on Ctrl-C / SIGTERM /
//! the end of the scenario / `--duration`, and prints and writes the report.

use crate::observe::monitor::{self, Liveness, MonitorOptions, MonitorResult};
use crate::observe::shadow;
use crate::observe::stats::Histograms;
use crate::report::{LearningReport, PhaseAp, Report};
use crate::run::campaign::{BeforeReclaim, FaultCampaign, RunEnd, RunStart};
use crate::run::memory::{MemoryTrace, ORCHESTRATOR};
use crate::run::procfs::cpu_ns;
use crate::run::supervisor::{LaunchSpec, NodeRecord, Supervisor};
use anyhow::Context;
use invs_scenario::Config;
use invs_transport::Domain;
use invs_transport::clock::{Clock, FrameClock, SystemClock, mono_now_ns};
use invs_transport::node_names::NodeKind;
use std::borrow::Cow;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[derive(Debug, Clone, Default, clap::Args)]
pub struct Args {
    /// Output folder for report.json, latency.png, nodes.json and logs/ (default runs/<start time>/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// iceoryx2 prefix of the run's domain (default: `[runtime] prefix`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Stop after this long (e.g. 30s, 10m) instead of at the end of the scenario.
    #[arg(long, value_parser = parse_duration)]
    pub duration: Option<Duration>,
    /// Record every service's samples (and Foxglove view channels) into this MCAP file.
    #[arg(long, value_name = "R.mcap")]
    pub record: Option<PathBuf>,
    /// With --record: record the clouds of every N-th frame only (0: none). Clouds are most of
    /// a recording (~440 KB per vehicle and frame, ~9 MB/s per vehicle at 20 Hz).
    #[arg(long, value_name = "N", default_value_t = 1, requires = "record")]
    pub record_clouds: u32,
    /// With --record: `invs` (Foxglove view channels, protobuf) or `ros2` (ROS 2 messages in CDR:
    /// PointCloud2, MarkerArray, TFMessage, written as the rosbag2 folder R/ for R.mcap, with
    /// its metadata.yaml; `ros2 bag info R/`). Both keep the raw channels replay reads.
    #[arg(long, value_name = "PROFILE", default_value = "invs", requires = "record",
          value_parser = str::parse::<invs_replay::recorder::Profile>)]
    pub record_profile: invs_replay::recorder::Profile,
    /// Serve the live view (Foxglove WebSocket protocol, for Foxglove and Lichtblick) on ADDR
    /// while the run lasts [default ADDR: 127.0.0.1:8765]: `invs-runtime view` as a child
    /// process, off the real-time path (logs/viewer.log).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = "127.0.0.1:8765")]
    pub view: Option<std::net::SocketAddr>,
    /// No live status line.
    #[arg(long)]
    pub quiet: bool,
    /// Skip the live AP (no truth kept in memory).
    #[arg(long)]
    pub no_eval: bool,
    /// Intelligent vehicles K, overriding `[traffic] intelligent_vehicles` (at most the
    /// layout's spawn points: 16 on the crossroad).
    #[arg(long, value_name = "K")]
    pub vehicles: Option<u32>,
    /// Fault injection (tests): vehicle K sends malformed lists. Repeatable.
    #[arg(long, hide = true, value_name = "K")]
    pub inject_malformed: Vec<u32>,
    /// Fault injection (tests): vehicle K uploads its trained model with NaN values. Repeatable.
    #[arg(long, hide = true, value_name = "K")]
    pub inject_nan_upload: Vec<u32>,
    /// Fault injection (tests): vehicle K's detector takes 150 ms more per cloud. Repeatable.
    #[arg(long, hide = true, value_name = "K")]
    pub inject_slow_detector: Vec<u32>,
    /// Repeat the scenario until --duration ends (soak).
    #[arg(long, hide = true)]
    pub repeat: bool,
    /// Width of the end-to-end latency windows (`soak --window`; default 60 s).
    #[arg(skip)]
    pub latency_window: Option<Duration>,
    /// A multi-host run on this machine (`invs-runtime multihost`): where each node runs.
    /// `prefix` is then the edge host's prefix (the monitor's).
    #[arg(skip)]
    pub hosts: Option<crate::run::supervisor::HostPlan>,
}

/// `30s`, `10m`, `1h`, `250ms` or plain seconds; the CLI's one duration parser. Not humantime
/// (in Cargo.lock only through a dependency): it refuses plain seconds (`2`) and decimals
/// (`1.5m`), which these flags accept.
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let (num, mul) = if let Some(v) = s.strip_suffix("ms") {
        (v, 1e-3)
    } else if let Some(v) = s.strip_suffix('s') {
        (v, 1.0)
    } else if let Some(v) = s.strip_suffix('m') {
        (v, 60.0)
    } else if let Some(v) = s.strip_suffix('h') {
        (v, 3600.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a duration (examples: 30s, 10m, 1h, 250ms)"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!("{s:?} must be a positive duration"));
    }
    Ok(Duration::from_secs_f64(v * mul))
}

/// Raised by SIGINT/SIGTERM ([`invs_transport::stop_signal`]); cleared at the start of each run.
static STOP: AtomicBool = AtomicBool::new(false);

/// `YYYYmmdd-HHMMSS` (UTC) of now, for the default output folder.
pub fn timestamp() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil-from-days (H. Hinnant).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + (m <= 2) as i64;
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// What `run` hands back besides printing it (the soak uses the histograms).
#[derive(Debug)]
pub struct RunOutcome {
    pub report: Report,
    pub histograms: Histograms,
    pub out_dir: PathBuf,
    /// Resident memory of every node and of the orchestrator, sampled through the run.
    pub memory: MemoryTrace,
    /// CPU time (user + system, ns) per node over its life, read just before the shutdown
    /// (a restarted node: its last incarnation only).
    pub cpu_ns: Vec<(String, u64)>,
    /// The orchestrator's own CPU time (monitor, stats, live AP, supervisor) from the start of
    /// [`run`] to the shutdown of its nodes (not what the process did before, nor the report).
    pub orchestrator_cpu_ns: u64,
}

/// A learning run needs a learned detector and test frames after the training phase.
fn check_learning(cfg: &Config) -> anyhow::Result<()> {
    if cfg.learning.enabled {
        anyhow::ensure!(
            cfg.runtime.detector == invs_scenario::runtime::VehicleDetector::Learned,
            "[learning] enabled needs `[runtime] detector = \"learned\"`: there is nothing to \
             train with detector = \"none\""
        );
        anyhow::ensure!(
            cfg.learning.train_frames_end < cfg.scenario.frames,
            "[learning] train_frames_end = {} leaves no test frames: the scenario has {} frames",
            cfg.learning.train_frames_end,
            cfg.scenario.frames
        );
    }
    Ok(())
}

/// `cfg` with `--vehicles K` (the run, soak, scale and node commands); the error names the
/// file and the field.
pub fn with_vehicles(cfg: &Config, config_path: &Path, k: u32) -> anyhow::Result<Config> {
    cfg.with_intelligent_vehicles(k).map_err(|e| {
        anyhow::anyhow!(
            "{}: invalid value for `{}`: {}",
            config_path.display(),
            e.path,
            e.message
        )
    })
}

/// Runs the whole system; see the module docs.
pub fn run(cfg: &Config, config_path: &Path, args: &Args) -> anyhow::Result<RunOutcome> {
    run_with(cfg, config_path, args, None)
}

/// [`run`] with a campaign of faults acting in it (the chaos soak): see [`FaultCampaign`].
pub fn run_with(
    cfg: &Config,
    config_path: &Path,
    args: &Args,
    mut campaign: Option<&mut (dyn FaultCampaign + '_)>,
) -> anyhow::Result<RunOutcome> {
    // This process's CPU time is counted from here: a `scale` sweep runs one K after another in
    // the same process, and the earlier runs are not this one's cost.
    let own_cpu_start_ns = cpu_ns(std::process::id()).unwrap_or(0);
    let cfg = &*fleet_config(cfg, config_path, args)?;
    check_learning(cfg)?;
    let claimed = claim(cfg, args, campaign.as_deref_mut())?;
    let k = cfg.traffic.intelligent_vehicles;
    let frame_clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);
    // The nodes are processes on CLOCK_MONOTONIC; the monitor and supervisor read the same.
    let clock = SystemClock::shared();
    let run_id = invs_transport::run_id::new_run_id();
    let mut nan_upload = args.inject_nan_upload.clone();
    if let Some(c) = campaign.as_deref_mut() {
        nan_upload.extend(c.start(RunStart {
            vehicles: k,
            run_id,
            period_ns: frame_clock.period_ns,
            domain: &claimed.domain,
            learning: cfg.learning.enabled,
            reclaimed: claimed.reclaimed,
            reclaim_ms: claimed.reclaim_ms,
        }));
    }

    invs_transport::stop_signal::raise_on_stop_signals(&STOP)
        .context("cannot install the SIGINT/SIGTERM handler")?;
    STOP.store(false, Ordering::SeqCst);
    let live = Arc::new(Liveness::default());
    let monitor = spawn_monitor(
        cfg,
        args,
        &claimed.domain,
        frame_clock,
        &clock,
        run_id,
        &live,
    )?;
    // Before the nodes, as the recording: a viewer already connected sees the first frame.
    let viewer = match args.view {
        Some(addr) => Some(start_viewer(args, &claimed, addr)?),
        None => None,
    };
    // Before the nodes: the recording holds the run's first frame.
    let recorder = match &args.record {
        Some(p) => Some(start_recorder(cfg, config_path, args, &claimed, run_id, p)?),
        None => None,
    };
    let mut sup = supervisor(cfg, args, &claimed, run_id, nan_upload, &live, &clock);
    let nodes_json = claimed.out_dir.join("nodes.json");
    let started = clock.now_ns();
    let result = drive(
        cfg,
        args,
        &claimed.domain,
        &mut sup,
        &live,
        &nodes_json,
        &*clock,
        campaign.as_deref_mut(),
    );
    // Whatever happened, stop every child before reporting.
    live.shutdown_ns.store(clock.now_ns(), Ordering::Relaxed);
    sup.shutdown(Duration::from_secs(3));
    if let Some(v) = viewer {
        v.stop();
    }
    let _ = std::fs::remove_dir_all(claimed.domain.state_dir());
    let _ = sup.write_nodes(&nodes_json);
    let recording = recorder.map(|r| r.stop());
    live.stop.store(true, Ordering::Relaxed);
    let mon = monitor
        .join()
        .map_err(|_| anyhow::anyhow!("the monitor thread panicked"))??;
    // Before the report is written and plotted: that is not the run's cost.
    let own_cpu_ns = cpu_ns(std::process::id())
        .unwrap_or(0)
        .saturating_sub(own_cpu_start_ns);
    let (ended, memory, cpu) = result?;
    if !args.quiet {
        eprintln!();
    }
    let ran = Ran {
        config_path,
        args,
        claimed: &claimed,
        run_id,
        period_ns: frame_clock.period_ns,
        duration_s: clock.elapsed(started).as_secs_f64(),
        ended,
    };
    let mut report = build_report(cfg, &ran, &mon, sup.records(), campaign);
    report.recording = recording;
    write_outputs(
        &claimed.out_dir,
        &report,
        &mon.histograms,
        frame_clock.period_ns as f64 / 1e6,
        cfg.runtime.fusion_bound_ms,
    )?;
    Ok(RunOutcome {
        report,
        histograms: mon.histograms,
        out_dir: claimed.out_dir,
        memory,
        cpu_ns: cpu,
        orchestrator_cpu_ns: own_cpu_ns,
    })
}

/// `cfg`, or with `--vehicles K` the config of that fleet.
fn fleet_config<'a>(
    cfg: &'a Config,
    config_path: &Path,
    args: &Args,
) -> anyhow::Result<Cow<'a, Config>> {
    let Some(k) = args.vehicles else {
        return Ok(Cow::Borrowed(cfg));
    };
    let overridden = with_vehicles(cfg, config_path, k)?;
    if overridden.runtime.fusion_bound_ms != cfg.runtime.fusion_bound_ms {
        tracing::info!(
            vehicles = k,
            fusion_bound_ms = overridden.runtime.fusion_bound_ms,
            scenario_vehicles = cfg.traffic.intelligent_vehicles,
            scenario_bound_ms = cfg.runtime.fusion_bound_ms,
            "fusion bound grown with the fleet (runtime.fusion_bound_max_ms)"
        );
    }
    Ok(Cow::Owned(overridden))
}

/// The run's prefix, claimed, and its output folder, made.
struct Claimed {
    prefix: String,
    domain: Domain,
    out_dir: PathBuf,
    log_dir: PathBuf,
    /// The run's own config.toml, which the nodes read.
    config_abs: PathBuf,
    exe: PathBuf,
    /// Dead nodes reclaimed under the prefix, and how long that took.
    reclaimed: usize,
    reclaim_ms: f64,
}

/// Claims the prefix (refusing a second runtime on it, reclaiming what dead nodes left) and
/// makes the output folder with the run's config in it.
fn claim(
    cfg: &Config,
    args: &Args,
    campaign: Option<&mut (dyn FaultCampaign + '_)>,
) -> anyhow::Result<Claimed> {
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| cfg.runtime.prefix.clone());
    let domain = Domain::new(&prefix)?;
    // Outside clients (a Python subscriber waiting for the system) are not a runtime.
    domain.refuse_if_running(invs_transport::node_names::is_runtime_node_name)?;
    let out_dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(timestamp()));
    let log_dir = out_dir.join("logs");
    std::fs::create_dir_all(&log_dir)
        .with_context(|| format!("cannot create the output folder {}", log_dir.display()))?;
    // The nodes read the config this run uses (`--set` overrides included) from the run's
    // folder, which also keeps it with the results.
    let run_config = out_dir.join("config.toml");
    std::fs::write(
        &run_config,
        cfg.to_toml().context("cannot write the config as TOML")?,
    )
    .with_context(|| format!("cannot write {}", run_config.display()))?;
    let config_abs = std::fs::canonicalize(&run_config).unwrap_or(run_config);
    let exe = std::env::current_exe().context("cannot find the invs-runtime executable")?;
    if let Some(c) = campaign {
        c.before_reclaim(BeforeReclaim {
            exe: &exe,
            config: &config_abs,
            prefix: &prefix,
            domain: &domain,
        });
    }
    // State a previous run under this prefix left (the edge's final model of another run).
    let _ = std::fs::remove_dir_all(domain.state_dir());
    let reclaim_t0 = mono_now_ns();
    let reclaimed = domain.reclaim_stale()?;
    let reclaim_ms = (mono_now_ns() - reclaim_t0) as f64 / 1e6;
    Ok(Claimed {
        prefix,
        domain,
        out_dir,
        log_dir,
        config_abs,
        exe,
        reclaimed,
        reclaim_ms,
    })
}

/// The monitor thread, its services open.
fn spawn_monitor(
    cfg: &Config,
    args: &Args,
    domain: &Domain,
    frame: FrameClock,
    clock: &Arc<dyn Clock>,
    run_id: u64,
    live: &Arc<Liveness>,
) -> anyhow::Result<std::thread::JoinHandle<anyhow::Result<MonitorResult>>> {
    monitor::spawn(
        domain.clone(),
        MonitorOptions {
            k: cfg.traffic.intelligent_vehicles as usize,
            clouds: !cfg.runtime.detector.fleet_hosted(),
            frame,
            clock: Arc::clone(clock),
            run_id,
            evaluate: !args.no_eval,
            map_rule: cfg.map_rule(),
            stats_ring: cfg.runtime.stats_ring,
            latency_window: args
                .latency_window
                .unwrap_or(crate::observe::stats::DEFAULT_WINDOW),
            train_frames_end: cfg.learning.train_frames_end,
        },
        live.clone(),
    )
}

/// The recording of the run into `path` (`--record`).
fn start_recorder(
    cfg: &Config,
    config_path: &Path,
    args: &Args,
    claimed: &Claimed,
    run_id: u64,
    path: &Path,
) -> anyhow::Result<invs_replay::recorder::Recorder> {
    invs_replay::recorder::Recorder::spawn(
        claimed.domain.clone(),
        invs_replay::recorder::RecorderOptions::new(
            path,
            cfg,
            config_path,
            &claimed.prefix,
            run_id,
        )
        .with_clouds_every(args.record_clouds)
        .with_profile(args.record_profile),
    )
    .with_context(|| format!("cannot start the recording {}", path.display()))
}

/// The live view of the run on `addr` (`--view`), serving before this returns.
fn start_viewer(
    args: &Args,
    claimed: &Claimed,
    addr: std::net::SocketAddr,
) -> anyhow::Result<crate::run::viewer_child::ViewerChild> {
    let v = crate::run::viewer_child::ViewerChild::spawn(
        &claimed.exe,
        &claimed.config_abs,
        &claimed.prefix,
        addr,
        &claimed.log_dir,
    )?;
    if !args.quiet {
        eprintln!("{}", v.ready_line);
    }
    Ok(v)
}

/// The supervisor of the run's node processes (none started yet).
fn supervisor(
    cfg: &Config,
    args: &Args,
    claimed: &Claimed,
    run_id: u64,
    nan_upload: Vec<u32>,
    live: &Arc<Liveness>,
    clock: &Arc<dyn Clock>,
) -> Supervisor {
    Supervisor::new(
        LaunchSpec {
            exe: claimed.exe.clone(),
            config: claimed.config_abs.clone(),
            prefix: claimed.prefix.clone(),
            run_id,
            log_dir: claimed.log_dir.clone(),
            repeat_world: args.repeat,
            malformed: args.inject_malformed.clone(),
            nan_upload,
            slow_detector: args.inject_slow_detector.clone(),
            world_edge_nice: cfg.runtime.world_edge_nice,
            world_edge_rt_priority: cfg.runtime.world_edge_rt_priority,
            vehicle_nice: cfg.runtime.vehicle_nice,
            hosts: args.hosts.clone(),
        },
        &cfg.runtime,
        live.clone(),
        Arc::clone(clock),
    )
}

/// What the report says of the run besides what the monitor saw.
struct Ran<'a> {
    config_path: &'a Path,
    args: &'a Args,
    claimed: &'a Claimed,
    run_id: u64,
    period_ns: u64,
    duration_s: f64,
    ended: String,
}

/// The report of a finished run (without its recording, which the caller adds).
fn build_report(
    cfg: &Config,
    ran: &Ran<'_>,
    mon: &MonitorResult,
    nodes: Vec<NodeRecord>,
    campaign: Option<&mut (dyn FaultCampaign + '_)>,
) -> Report {
    let frames = mon.counters.frames;
    let no_eval = ran.args.no_eval;
    let learning = cfg.learning.enabled.then(|| {
        LearningReport::from_observed(
            &cfg.learning,
            cfg.traffic.intelligent_vehicles as usize,
            &mon.fl,
        )
    });
    let chaos = campaign.map(|c| {
        c.report(RunEnd {
            monitor: mon,
            learning: learning.as_ref(),
            period_ns: ran.period_ns,
        })
    });
    Report {
        scenario: cfg.scenario.name.clone(),
        config: ran.config_path.display().to_string(),
        prefix: ran.claimed.prefix.clone(),
        run_id: ran.run_id,
        detector: cfg.runtime.detector.name().to_string(),
        synthetic_load: cfg.runtime.detector.synthetic_load().map(str::to_string),
        vehicles: cfg.traffic.intelligent_vehicles,
        rate_hz: cfg.scenario.rate_hz,
        fusion_bound_ms: cfg.runtime.fusion_bound_ms,
        duration_s: ran.duration_s,
        ended: ran.ended.clone(),
        deadline_miss_rate: if frames > 0 {
            mon.counters.deadline_misses as f64 / frames as f64
        } else {
            0.0
        },
        counters: mon.counters.clone(),
        stages: Report::stages_from(&mon.histograms),
        ap: (!no_eval).then(|| mon.eval.live_ap()),
        nodes,
        recoveries: mon.recoveries.clone(),
        stale_nodes_reclaimed: ran.claimed.reclaimed,
        ap_by_phase: (!no_eval
            && (cfg.learning.enabled || cfg.learning.train_frames_end < cfg.scenario.frames))
            .then(|| PhaseAp::from_eval(&mon.eval, cfg.learning.train_frames_end)),
        learning,
        // After the nodes stopped: off the deadline path.
        shadow_w0: Some(shadow::for_run(
            cfg,
            &mon.eval,
            &mon.fl,
            !no_eval,
            ran.args.repeat,
        )),
        chaos,
        recording: None,
    }
}

/// `report.json` and `latency.png` in `out_dir`.
fn write_outputs(
    out_dir: &Path,
    report: &Report,
    h: &Histograms,
    period_ms: f64,
    bound_ms: f64,
) -> anyhow::Result<()> {
    std::fs::write(
        out_dir.join("report.json"),
        serde_json::to_vec_pretty(report)?,
    )
    .context("cannot write report.json")?;
    crate::report::latency_plot::write_png(
        &out_dir.join("latency.png"),
        h.end_to_end.points(),
        h.jitter.points(),
        period_ms,
        bound_ms,
    )
    .context("cannot write latency.png")
}

/// CPU time (ns) per node.
type Cpu = Vec<(String, u64)>;

/// Starts the nodes, then watches the run until it ends; returns how it ended, the memory
/// readings and every node's CPU time.
#[allow(clippy::too_many_arguments)]
fn drive(
    cfg: &Config,
    args: &Args,
    domain: &Domain,
    sup: &mut Supervisor,
    live: &Liveness,
    nodes_json: &Path,
    clock: &dyn Clock,
    mut campaign: Option<&mut (dyn FaultCampaign + '_)>,
) -> anyhow::Result<(String, MemoryTrace, Cpu)> {
    start_nodes(cfg, args, domain, sup, clock)?;
    // `--duration` counts from the frame clock's start: a fleet of hundreds of vehicles takes
    // seconds to open its services, and those are not the run.
    let started = clock.now_ns();
    sup.write_nodes(nodes_json)?;
    if let Some(c) = campaign.as_deref_mut() {
        c.begin(clock.now_ns());
    }
    let mut memory = MemoryTrace::new(RSS_EVERY.as_secs_f64());
    let ended = watch(
        cfg,
        args,
        sup,
        live,
        nodes_json,
        clock,
        started,
        &mut memory,
        campaign.as_deref_mut(),
    )?;
    if let Some(c) = campaign {
        // Before the shutdown: a stopped vehicle is continued so it can stop.
        c.finish(clock.now_ns());
    }
    sample_memory(&mut memory, sup, clock.elapsed(started));
    let cpu = sup
        .pids()
        .into_iter()
        .filter_map(|(n, p)| cpu_ns(p).map(|c| (n, c)))
        .collect();
    Ok((ended, memory, cpu))
}

/// Starts every node and waits until each is up: consumers first, the world (the clock) last,
/// so the first frames find everyone listening.
fn start_nodes(
    cfg: &Config,
    args: &Args,
    domain: &Domain,
    sup: &mut Supervisor,
    clock: &dyn Clock,
) -> anyhow::Result<()> {
    let k = cfg.traffic.intelligent_vehicles;
    let mut want: Vec<(Domain, String)> = Vec::new();
    if let Some(h) = &args.hosts {
        // Each host's bridge first: it opens the services that cross.
        sup.start(NodeKind::Bridge(None))?;
        for v in 0..k {
            sup.start(NodeKind::Bridge(Some(v)))?;
            sup.start(NodeKind::HostWorld(v))?;
        }
        for (v, slot) in h.vehicles.iter().enumerate() {
            let d = Domain::new(&slot.prefix)?;
            for n in ["bridge_in", "bridge_out", "world"] {
                want.push((d.clone(), n.into()));
            }
            want.push((d, format!("vehicle_{v}")));
        }
        want.push((domain.clone(), "bridge_in".into()));
        want.push((domain.clone(), "bridge_out".into()));
    } else {
        want.extend((0..k).map(|v| (domain.clone(), format!("vehicle_{v}"))));
    }
    want.push((domain.clone(), "edge".into()));
    sup.start(NodeKind::Edge)?;
    if cfg.runtime.detector.fleet_hosted() {
        // Synthetic load: the vehicles hosted many per process, each its own node.
        let per = cfg.runtime.fleet_vehicles_per_process;
        for r in invs_nodes::fleet::fleet_ranges(k, per) {
            sup.start(NodeKind::Fleet {
                first: r.start,
                count: r.end - r.start,
            })?;
        }
    } else {
        for v in 0..k {
            sup.start(NodeKind::Vehicle(v))?;
        }
    }
    // Opening a vehicle's services takes tens of ms on a loaded machine: the limit grows with K.
    let limit = Duration::from_secs(20) + Duration::from_millis(60) * k;
    wait_for_nodes(sup, &want, limit, clock)?;
    if let Some(h) = &args.hosts {
        wait_for_links(sup, h, k, Duration::from_secs(20), clock)?;
    }
    sup.start(NodeKind::World)
}

/// The orchestrator's loop, every 5 ms until the run ends: supervise, step the campaign, read
/// memory, print the status line. Returns how the run ended.
#[allow(clippy::too_many_arguments)]
fn watch(
    cfg: &Config,
    args: &Args,
    sup: &mut Supervisor,
    live: &Liveness,
    nodes_json: &Path,
    clock: &dyn Clock,
    started: u64,
    memory: &mut MemoryTrace,
    mut campaign: Option<&mut (dyn FaultCampaign + '_)>,
) -> anyhow::Result<String> {
    let status_every = Duration::from_millis(cfg.runtime.status_interval_ms);
    let mut last_status = clock.now_ns();
    let mut restarts_seen = 0;
    let mut world_done_at: Option<u64> = None;
    // The first reading after start-up, then every RSS_EVERY.
    let mut next_rss = started + RSS_FIRST.as_nanos() as u64;
    loop {
        if STOP.load(Ordering::SeqCst) {
            return Ok("interrupted".to_string());
        }
        if let Some(d) = args.duration
            && clock.elapsed(started) >= d
        {
            return Ok("duration reached".to_string());
        }
        sup.poll(false)?;
        if let Some(c) = campaign.as_deref_mut() {
            let left = args
                .duration
                .map(|d| d.saturating_sub(clock.elapsed(started)));
            c.step(clock.now_ns(), sup, live, left);
        }
        if sup.total_restarts() != restarts_seen {
            restarts_seen = sup.total_restarts();
            sup.write_nodes(nodes_json)?;
        }
        if let Some(n) = sup.gave_up() {
            return Ok(format!("node {n} died and is not restarted"));
        }
        if sup.world_finished() && world_done_at.is_none() {
            world_done_at = Some(clock.now_ns());
        }
        // Give the last frame time to be fused and published.
        if world_done_at.is_some_and(|t| clock.elapsed(t) > Duration::from_millis(300)) {
            return Ok("scenario complete".to_string());
        }
        if clock.now_ns() >= next_rss {
            next_rss += RSS_EVERY.as_nanos() as u64;
            sample_memory(memory, sup, clock.elapsed(started));
        }
        if !args.quiet && clock.elapsed(last_status) >= status_every {
            last_status = clock.now_ns();
            print_status(cfg, sup, live, clock.elapsed(started));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// The live status line (on stderr, over itself): the FL pause's rounds while the world is
/// paused, the frames, maps, misses and restarts otherwise.
fn print_status(cfg: &Config, sup: &Supervisor, live: &Liveness, t: Duration) {
    if live.fl_paused.load(Ordering::Relaxed) {
        eprint!(
            "\r[{:>6.1} s] world paused for federated learning: {}/{} rounds closed              ",
            t.as_secs_f64(),
            live.fl_rounds_closed.load(Ordering::Relaxed),
            cfg.learning.rounds
        );
    } else {
        eprint!(
            "\r[{:>6.1} s] frame {:>6}  maps {:>6}  misses {:>4}  e2e {:>6.1} ms  restarts {}   ",
            t.as_secs_f64(),
            live.last_frame.load(Ordering::Relaxed),
            live.maps.load(Ordering::Relaxed),
            live.misses.load(Ordering::Relaxed),
            live.last_e2e_us.load(Ordering::Relaxed) as f64 / 1e3,
            sup.total_restarts()
        );
    }
    let _ = std::io::stderr().flush();
}

/// When the first memory reading is taken (after start-up) and how often after it.
const RSS_FIRST: Duration = Duration::from_secs(3);
const RSS_EVERY: Duration = Duration::from_secs(10);

fn sample_memory(memory: &mut MemoryTrace, sup: &Supervisor, t: Duration) {
    let own = (ORCHESTRATOR.to_string(), std::process::id());
    memory.sample(t.as_secs_f64(), sup.pids().into_iter().chain([own]));
}

/// Waits until every `(domain, node name)` has its iceoryx2 node up (or one died).
fn wait_for_nodes(
    sup: &mut Supervisor,
    want: &[(Domain, String)],
    limit: Duration,
    clock: &dyn Clock,
) -> anyhow::Result<()> {
    let t0 = clock.now_ns();
    loop {
        sup.poll(false)?;
        if let Some(n) = sup.gave_up() {
            anyhow::bail!("node {n} failed to start; see its log in the output folder's logs/");
        }
        let mut alive: Vec<String> = Vec::new();
        let mut listed: Vec<&str> = Vec::new();
        for (d, _) in want {
            // Each domain once.
            if !listed.contains(&d.prefix.as_str()) {
                listed.push(&d.prefix);
                alive.extend(
                    d.list_nodes()?
                        .into_iter()
                        .filter(|(_, _, a)| *a)
                        .map(|(n, _, _)| format!("{}/{n}", d.prefix)),
                );
            }
        }
        let missing: Vec<String> = want
            .iter()
            .map(|(d, n)| format!("{}/{n}", d.prefix))
            .filter(|w| !alive.contains(w))
            .collect();
        if missing.is_empty() {
            // The node exists before its ports; give them a moment to open.
            std::thread::sleep(Duration::from_millis(150));
            return Ok(());
        }
        if STOP.load(Ordering::SeqCst) {
            return Ok(());
        }
        if clock.elapsed(t0) > limit {
            anyhow::bail!(
                "nodes not up after {:?}: missing {:?}; see the logs in the output folder",
                limit,
                missing
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Multi-host: waits until every vehicle host's bridge has a zenoh peer and the edge's has
/// all K (their stats files say so), so the first frames cross.
fn wait_for_links(
    sup: &mut Supervisor,
    hosts: &crate::run::supervisor::HostPlan,
    k: u32,
    limit: Duration,
    clock: &dyn Clock,
) -> anyhow::Result<()> {
    let t0 = clock.now_ns();
    let peers = |host: &str| -> usize {
        std::fs::read(hosts.stats_dir.join(format!("bridge_{host}.json")))
            .ok()
            .and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok())
            .and_then(|v| v.get("connected_peers")?.as_u64())
            .unwrap_or(0) as usize
    };
    loop {
        sup.poll(false)?;
        if let Some(n) = sup.gave_up() {
            anyhow::bail!("node {n} failed to start; see its log in the output folder's logs/");
        }
        let mut missing: Vec<String> = (0..k)
            .map(|v| format!("vehicle_{v}"))
            .filter(|h| peers(h) == 0)
            .collect();
        if peers("edge") < k as usize {
            missing.push("edge".into());
        }
        if missing.is_empty() {
            // Connected; give the subscriptions a moment to be declared to the peers.
            std::thread::sleep(Duration::from_millis(300));
            return Ok(());
        }
        if STOP.load(Ordering::SeqCst) {
            return Ok(());
        }
        if clock.elapsed(t0) > limit {
            anyhow::bail!(
                "zenoh links not up after {limit:?}: hosts without their peers {missing:?}; see \
                 the bridges' logs in the output folder"
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_parse() {
        assert_eq!(parse_duration("10m").unwrap(), Duration::from_secs(600));
        assert_eq!(parse_duration("30s").unwrap(), Duration::from_secs(30));
        assert_eq!(parse_duration("250ms").unwrap(), Duration::from_millis(250));
        assert_eq!(parse_duration("2").unwrap(), Duration::from_secs(2));
        assert!(parse_duration("-1s").is_err());
        assert!(parse_duration("soon").unwrap_err().contains("soon"));
    }

    #[test]
    fn own_cpu_time_is_read_and_grows() {
        let a = cpu_ns(std::process::id()).expect("/proc/self/stat");
        let t0 = std::time::Instant::now();
        let mut x = 0u64;
        while t0.elapsed() < Duration::from_millis(60) {
            x = std::hint::black_box(x.wrapping_mul(31).wrapping_add(7));
        }
        let b = cpu_ns(std::process::id()).unwrap();
        assert!(b > a, "{a} -> {b} after 60 ms of spinning");
        assert_eq!(cpu_ns(u32::MAX), None);
    }

    #[test]
    fn timestamps_look_like_dates() {
        let t = timestamp();
        assert_eq!(t.len(), 15, "{t}");
        assert!(t.starts_with("20"), "{t}");
    }
}
