//! The cost curve (`invs-runtime scale --vehicles 1,2,4,8 --duration 30s --out DIR`): the whole
//! real-time system ([`orchestrator::run`]) once per K intelligent vehicles, in turn, each for
//! the same wall time and repeating the scenario if it is shorter. Per K it keeps deadline
//! misses **and** lists late or missing at the fusion bound (a deadline met with lists missing
//! is not real time), the latency percentiles, CPU time per frame of every process kind,
//! resident memory and the global map's AP; `scale.json` and `scale.png` go to DIR, each
//! run's own report to `DIR/k<K>/`.
//! Not the command's argument handling (invs-runtime's `commands::scale`).

use invs_plot::plotters::prelude::*;
use invs_plot::{draw_png, house_mesh, house_series_labels, text};
use invs_realtime::report::Report;
use invs_realtime::run::orchestrator::{self, RunOutcome};
use invs_realtime::run::procfs::load_avg_1m;
use invs_scenario::Config;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The limits a K must meet to count as "keeps up": at most this share of deadline misses…
pub const MISS_RATE_LIMIT: f64 = 0.001;
/// …and at most this share of lists late or missing at the fusion bound.
pub const LIST_LOSS_LIMIT: f64 = 0.01;

#[derive(Debug, Clone)]
pub struct ScaleOptions {
    /// The K to run, in the order given.
    pub vehicles: Vec<u32>,
    /// Wall time of each run.
    pub duration: Duration,
    pub out: PathBuf,
    /// iceoryx2 prefix; each K runs under `<prefix>k<K>_` so no run meets another's services.
    pub prefix: Option<String>,
    /// No live status line in the runs (the progress lines stay).
    pub quiet: bool,
}

/// p50, p99 and p99.9 of one stage (µs).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Percentiles {
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
}

/// One process kind's open files at the mid-run reading: the most of one process, and that
/// process's soft RLIMIT_NOFILE.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Eq, Default)]
pub struct OpenFiles {
    pub processes: usize,
    pub max_in_use: usize,
    pub limit: Option<u64>,
}

/// What one K's run used of iceoryx2 and the machine, read once at 80 % of the run,
/// against the limits it was configured with.
#[derive(Debug, Clone, Serialize, PartialEq, Default)]
pub struct Resources {
    /// When it was read (s after the run began).
    pub sampled_at_s: f64,
    /// The run's prefix: live nodes (each vehicle is one, wherever it runs), services, and
    /// its files in /dev/shm against /dev/shm's size.
    #[serde(flatten)]
    pub usage: invs_transport::limits::DomainUsage,
    /// By process kind (`edge`, `world`, `vehicle` / `fleet`, `orchestrator`).
    pub open_files: BTreeMap<String, OpenFiles>,
    /// The configured limits: the messages' fleet (MAX_VEHICLES) and the per-service QoS of
    /// runtime/transport (constant in K: each vehicle has its own services).
    pub max_vehicles: usize,
    pub per_service_max_subscribers: usize,
    pub per_service_max_publishers: usize,
    pub per_service_max_nodes: usize,
}

/// One K of the curve.
#[derive(Debug, Clone, Serialize)]
pub struct ScalePoint {
    pub vehicles: u32,
    /// The fusion bound this K ran with (grown with the fleet, `[runtime]
    /// fusion_bound_max_ms`).
    pub fusion_bound_ms: f64,
    pub duration_s: f64,
    /// How the run ended ("duration reached" unless interrupted or a node gave up).
    pub ended: String,
    pub frames: u64,
    pub maps_published: u64,
    pub deadline_misses: u64,
    pub deadline_miss_rate: f64,
    /// K per frame whose deadline passed.
    pub lists_expected: u64,
    /// Lists not in their frame's map: late at the bound, never sent, rejected, or no map.
    pub lists_late_or_missing: u64,
    pub lists_late_or_missing_rate: f64,
    /// Of those, lists that did arrive, after their frame was fused.
    pub lists_late: u64,
    /// Clouds the vehicles skipped (stale, or too late to make the bound), in all and per vehicle.
    pub vehicle_skipped_clouds: u64,
    pub skipped_clouds_by_vehicle: Vec<u64>,
    pub maps_fused_at_bound: u64,
    /// "synthetic load (noise-model)" for noise-model vehicles; absent with real detectors.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub synthetic_load: Option<String>,
    pub end_to_end: Percentiles,
    pub detector: Percentiles,
    pub fusion: Percentiles,
    pub ray_cast: Percentiles,
    /// CPU time (user + system) per frame, ms, by process kind: `world`, `edge`, `vehicle`
    /// (mean of one vehicle), `vehicles` (all K), `orchestrator` (monitor, live AP,
    /// supervisor) and `total`.
    pub cpu_ms_per_frame: BTreeMap<String, f64>,
    /// Resident memory at the end (kB), by the same kinds.
    pub rss_kb: BTreeMap<String, u64>,
    /// iceoryx2 resources in use at 80 % of the run, against their limits.
    pub resources: Option<Resources>,
    /// AP@0.7 R40 of every vehicle's map taken from the global map, over the frames run.
    pub ap_frames: usize,
    pub global_map_ap_bev_r40: Option<f64>,
    pub global_map_ap_3d_r40: Option<f64>,
    /// The same from the vehicles' own maps (no fusion), for comparison.
    pub own_maps_ap_bev_r40: Option<f64>,
    /// Both limits met ([`MISS_RATE_LIMIT`], [`LIST_LOSS_LIMIT`]).
    pub within_limits: bool,
    /// /proc/loadavg (1 min) before and after the run.
    pub load_avg_before: Option<f64>,
    pub load_avg_after: Option<f64>,
    /// This K's own report.json, latency.png and logs.
    pub run_dir: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct ScaleReport {
    pub config: String,
    pub scenario: String,
    pub rate_hz: f64,
    /// The scenario's own bound; each point has the one its K ran with.
    pub fusion_bound_ms: f64,
    pub detector: String,
    /// "synthetic load (noise-model)" for noise-model vehicles; absent with real detectors.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub synthetic_load: Option<String>,
    pub duration_per_k_s: f64,
    pub cpus: usize,
    pub miss_rate_limit: f64,
    pub list_loss_limit: f64,
    pub points: Vec<ScalePoint>,
    /// The largest K such that it and every smaller K run meet both limits.
    pub largest_k_within_limits: Option<u32>,
}

fn percentiles(r: &Report, key: &str) -> Percentiles {
    let s = r.stages.get(key).copied().unwrap_or_default();
    Percentiles {
        count: s.count,
        p50_us: s.p50_us,
        p99_us: s.p99_us,
        p999_us: s.p999_us,
    }
}

/// The kind of a node name: `vehicle_3` → `vehicle`; a fleet process of noise-model vehicles
/// (`fleet_0-128`) counts as its vehicles.
fn kind_of(node: &str) -> &str {
    if node.starts_with("vehicle_") || node.starts_with("fleet_") {
        "vehicle"
    } else {
        node
    }
}

/// Sums per kind; `vehicle` becomes the mean of one vehicle and `vehicles` the sum.
fn by_kind(per_node: &[(String, u64)], own: u64, k: u32) -> BTreeMap<String, u64> {
    let mut m: BTreeMap<String, u64> = BTreeMap::new();
    for (n, v) in per_node {
        *m.entry(kind_of(n).to_string()).or_default() += v;
    }
    if let Some(all) = m.remove("vehicle") {
        m.insert("vehicles".into(), all);
        m.insert("vehicle".into(), all / k.max(1) as u64);
    }
    m.insert("orchestrator".into(), own);
    let total = per_node.iter().map(|x| x.1).sum::<u64>() + own;
    m.insert("total".into(), total);
    m
}

/// One K's figures from its run.
pub fn point_of(o: &RunOutcome, k: u32, load: (Option<f64>, Option<f64>)) -> ScalePoint {
    let r = &o.report;
    let c = &r.counters;
    let frames = c.frames.max(1) as f64;
    let cpu_ms_per_frame = by_kind(&o.cpu_ns, o.orchestrator_cpu_ns, k)
        .into_iter()
        .map(|(n, ns)| (n, ns as f64 / 1e6 / frames))
        .collect();
    let (nodes_kb, own_kb) = o.memory.end_kb();
    let rss_kb = by_kind(&nodes_kb, own_kb, k);
    let list_rate = c.lists_late_or_missing as f64 / c.lists_expected.max(1) as f64;
    let ap = r.ap.as_ref();
    ScalePoint {
        vehicles: k,
        fusion_bound_ms: r.fusion_bound_ms,
        duration_s: r.duration_s,
        ended: r.ended.clone(),
        frames: c.frames,
        maps_published: c.maps_published,
        deadline_misses: c.deadline_misses,
        deadline_miss_rate: r.deadline_miss_rate,
        lists_expected: c.lists_expected,
        lists_late_or_missing: c.lists_late_or_missing,
        lists_late_or_missing_rate: list_rate,
        lists_late: c.late_lists,
        vehicle_skipped_clouds: c.vehicle_skipped_clouds,
        skipped_clouds_by_vehicle: c.skipped_clouds_by_vehicle.clone(),
        maps_fused_at_bound: c.fused_at_bound,
        synthetic_load: r.synthetic_load.clone(),
        end_to_end: percentiles(r, "end_to_end"),
        detector: percentiles(r, "detector"),
        fusion: percentiles(r, "fusion"),
        ray_cast: percentiles(r, "ray_cast"),
        cpu_ms_per_frame,
        rss_kb,
        resources: None,
        ap_frames: ap.map(|a| a.frames).unwrap_or(0),
        global_map_ap_bev_r40: ap.and_then(|a| a.global_map.bev_r40),
        global_map_ap_3d_r40: ap.and_then(|a| a.global_map.three_d_r40),
        own_maps_ap_bev_r40: ap.and_then(|a| a.own_maps.bev_r40),
        within_limits: c.frames > 0
            && r.deadline_miss_rate <= MISS_RATE_LIMIT
            && list_rate <= LIST_LOSS_LIMIT,
        load_avg_before: load.0,
        load_avg_after: load.1,
        run_dir: o.out_dir.display().to_string(),
    }
}

/// The largest K such that it and every smaller K in `points` meet both limits.
pub fn largest_within_limits(points: &[ScalePoint]) -> Option<u32> {
    let mut by_k: Vec<&ScalePoint> = points.iter().collect();
    by_k.sort_by_key(|p| p.vehicles);
    by_k.iter()
        .take_while(|p| p.within_limits)
        .last()
        .map(|p| p.vehicles)
}

/// One progress line of a finished K.
pub fn point_line(p: &ScalePoint) -> String {
    let ms = |us: f64| us / 1e3;
    format!(
        "scale: K = {:>2}: bound {:.0} ms, {} frames, deadline misses {} ({:.3} %), lists late or \
         missing {} of {} ({:.2} %), skipped clouds {}, e2e p50/p99 {:.1}/{:.1} ms, detector \
         p50/p99 {:.1}/{:.1} ms, fusion p50/p99/p99.9 {:.2}/{:.2}/{:.2} ms, CPU {:.1} ms/frame \
         (edge {:.2}), edge RSS {} MB, AP BEV {}{}{}",
        p.vehicles,
        p.fusion_bound_ms,
        p.frames,
        p.deadline_misses,
        100.0 * p.deadline_miss_rate,
        p.lists_late_or_missing,
        p.lists_expected,
        100.0 * p.lists_late_or_missing_rate,
        p.vehicle_skipped_clouds,
        ms(p.end_to_end.p50_us),
        ms(p.end_to_end.p99_us),
        ms(p.detector.p50_us),
        ms(p.detector.p99_us),
        ms(p.fusion.p50_us),
        ms(p.fusion.p99_us),
        ms(p.fusion.p999_us),
        p.cpu_ms_per_frame.get("total").copied().unwrap_or(0.0),
        p.cpu_ms_per_frame.get("edge").copied().unwrap_or(0.0),
        p.rss_kb.get("edge").copied().unwrap_or(0) / 1024,
        p.global_map_ap_bev_r40
            .map(|a| format!("{:.2}", 100.0 * a))
            .unwrap_or("-".into()),
        if p.within_limits {
            ""
        } else {
            "  [over the limits]"
        },
        p.synthetic_load
            .as_deref()
            .map(|l| format!("  [{l}]"))
            .unwrap_or_default()
    )
}

/// Runs every K of `opts` in turn; `progress` gets a line before and after each. Stops early
/// (keeping what ran) when a run is interrupted.
pub fn run(
    cfg: &Config,
    config_path: &Path,
    opts: &ScaleOptions,
    mut progress: impl FnMut(&str),
) -> anyhow::Result<ScaleReport> {
    anyhow::ensure!(!opts.vehicles.is_empty(), "--vehicles: no K given");
    // Every K is checked before the first run starts, so a bad list fails at once.
    for &k in &opts.vehicles {
        orchestrator::with_vehicles(cfg, config_path, k)?;
    }
    std::fs::create_dir_all(&opts.out)?;
    let base_prefix = opts
        .prefix
        .clone()
        .unwrap_or_else(|| cfg.runtime.prefix.clone());
    let mut points = Vec::new();
    for (i, &k) in opts.vehicles.iter().enumerate() {
        progress(&format!(
            "scale: K = {k} ({} of {}), {:.0} s …",
            i + 1,
            opts.vehicles.len(),
            opts.duration.as_secs_f64()
        ));
        let before = load_avg_1m();
        let prefix = format!("{base_prefix}k{k}_");
        let run_dir = opts.out.join(format!("k{k}"));
        // Late in the run: a large fleet takes seconds to start.
        let probe = ResourceProbe::spawn(&prefix, &run_dir, opts.duration.mul_f64(0.8))?;
        let o = orchestrator::run(
            cfg,
            config_path,
            &orchestrator::Args {
                out: Some(run_dir.clone()),
                prefix: Some(prefix.clone()),
                duration: Some(opts.duration),
                quiet: opts.quiet,
                no_eval: false,
                vehicles: Some(k),
                repeat: true,
                ..Default::default()
            },
        )?;
        let mut p = point_of(&o, k, (before, load_avg_1m()));
        p.resources = probe.join();
        progress(&point_line(&p));
        let interrupted = p.ended == "interrupted";
        points.push(p);
        if interrupted {
            progress("scale: interrupted; writing what ran");
            break;
        }
    }
    let report = ScaleReport {
        config: config_path.display().to_string(),
        scenario: cfg.scenario.name.clone(),
        rate_hz: cfg.scenario.rate_hz,
        fusion_bound_ms: cfg.runtime.fusion_bound_ms,
        detector: cfg.runtime.detector.name().to_string(),
        synthetic_load: cfg.runtime.detector.synthetic_load().map(str::to_string),
        duration_per_k_s: opts.duration.as_secs_f64(),
        cpus: std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        miss_rate_limit: MISS_RATE_LIMIT,
        list_loss_limit: LIST_LOSS_LIMIT,
        largest_k_within_limits: largest_within_limits(&points),
        points,
    };
    std::fs::write(
        opts.out.join("scale.json"),
        serde_json::to_vec_pretty(&report)?,
    )?;
    write_png(
        &opts.out.join("scale.png"),
        &report.points,
        1e3 / cfg.scenario.rate_hz,
    )?;
    Ok(report)
}

/// Reads a run's resources once, `after` its start, from a thread beside the run: the prefix's
/// iceoryx2 nodes, services and shared memory, and the open files of the processes the run's
/// nodes.json lists.
struct ResourceProbe {
    handle: std::thread::JoinHandle<Option<Resources>>,
}

impl ResourceProbe {
    fn spawn(prefix: &str, run_dir: &Path, after: Duration) -> anyhow::Result<Self> {
        let domain = invs_transport::Domain::new(prefix)?;
        let nodes_json = run_dir.join("nodes.json");
        let handle = std::thread::Builder::new()
            .name("invs-scale-probe".into())
            .spawn(move || {
                let t0 = std::time::Instant::now();
                std::thread::sleep(after);
                read_resources(&domain, &nodes_json, t0.elapsed().as_secs_f64())
            })?;
        Ok(Self { handle })
    }

    fn join(self) -> Option<Resources> {
        self.handle.join().ok().flatten()
    }
}

fn read_resources(
    domain: &invs_transport::Domain,
    nodes_json: &Path,
    sampled_at_s: f64,
) -> Option<Resources> {
    use invs_transport::limits;
    let u = limits::domain_usage(domain).ok()?;
    let mut open_files: BTreeMap<String, OpenFiles> = BTreeMap::new();
    let mut add = |kind: &str, pid: u32| {
        let Some(n) = limits::open_files_of(pid) else {
            return;
        };
        let e = open_files.entry(kind.to_string()).or_default();
        e.processes += 1;
        if n >= e.max_in_use {
            e.max_in_use = n;
            e.limit = soft_open_files_limit(pid);
        }
    };
    let nodes: Vec<serde_json::Value> = std::fs::read(nodes_json)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_default();
    for n in &nodes {
        if let (Some(name), Some(pid)) = (n["node"].as_str(), n["pid"].as_u64())
            && n["running"].as_bool() == Some(true)
        {
            let kind = if name.starts_with("fleet_") {
                "fleet"
            } else {
                kind_of(name)
            };
            add(kind, pid as u32);
        }
    }
    add("orchestrator", std::process::id());
    Some(Resources {
        sampled_at_s,
        usage: u,
        open_files,
        max_vehicles: invs_msgs::MAX_VEHICLES,
        per_service_max_subscribers: invs_transport::MODEL_MAX_SUBSCRIBERS,
        per_service_max_publishers: invs_transport::MAX_PUBLISHERS,
        per_service_max_nodes: invs_transport::MAX_NODES,
    })
}

/// Process `pid`'s soft RLIMIT_NOFILE (`/proc/PID/limits`).
fn soft_open_files_limit(pid: u32) -> Option<u64> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/limits")).ok()?;
    let line = text.lines().find(|l| l.starts_with("Max open files"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

const W: u32 = 1100;
const H: u32 = 800;
pub const MISS: RGBColor = RGBColor(215, 40, 40);
pub const LISTS: RGBColor = RGBColor(30, 90, 200);
pub const E2E: RGBColor = RGBColor(140, 60, 190);
pub const DETECTOR: RGBColor = RGBColor(245, 150, 40);
pub const FUSION: RGBColor = RGBColor(40, 160, 70);
const LIMIT: RGBColor = RGBColor(140, 140, 140);

type Series<'a> = (&'a str, RGBColor, Vec<(f64, f64)>);

/// One panel: `series` against K, with horizontal limit lines.
fn panel(
    area: &invs_plot::Area<'_>,
    caption: &str,
    y_desc: &str,
    k_max: f64,
    series: &[Series<'_>],
    limits: &[(f64, String)],
) -> anyhow::Result<()> {
    let y_max = series
        .iter()
        .flat_map(|s| s.2.iter().map(|p| p.1))
        .chain(limits.iter().map(|l| l.0))
        .fold(0.0f64, f64::max)
        .max(1e-3)
        * 1.15;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, text(22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(64)
        .build_cartesian_2d(0f64..k_max + 1.0, 0f64..y_max)?;
    house_mesh(
        chart
            .configure_mesh()
            .x_desc("intelligent vehicles K")
            // One tick per integer K.
            .x_labels(k_max as usize + 2)
            .y_desc(y_desc)
            .x_label_formatter(&|k| format!("{k:.0}"))
            .y_label_formatter(&|v| format!("{v:.2}")),
        15,
        16,
    )
    .draw()?;
    for (name, colour, pts) in series {
        let c = *colour;
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
    }
    for (v, name) in limits {
        chart
            .draw_series(LineSeries::new(
                [(0.0, *v), (k_max + 1.0, *v)],
                LIMIT.stroke_width(1),
            ))?
            .label(name.as_str())
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], LIMIT.stroke_width(1)));
    }
    house_series_labels(&mut chart).draw()?;
    Ok(())
}

/// `scale.png`: top, deadline misses and lists late or missing (%) vs K with their limits;
/// bottom, end-to-end, detector and fusion p99 (ms) vs K with the deadline.
pub fn write_png(path: &Path, points: &[ScalePoint], period_ms: f64) -> anyhow::Result<()> {
    let mut pts: Vec<&ScalePoint> = points.iter().collect();
    pts.sort_by_key(|p| p.vehicles);
    let k_max = pts.last().map(|p| p.vehicles).unwrap_or(1) as f64;
    let xy = |f: &dyn Fn(&ScalePoint) -> f64| -> Vec<(f64, f64)> {
        pts.iter().map(|p| (p.vehicles as f64, f(p))).collect()
    };
    let rates = [
        (
            "deadline misses (%)",
            MISS,
            xy(&|p| 100.0 * p.deadline_miss_rate),
        ),
        (
            "lists late or missing at the bound (%)",
            LISTS,
            xy(&|p| 100.0 * p.lists_late_or_missing_rate),
        ),
    ];
    let p99 = [
        ("end-to-end p99", E2E, xy(&|p| p.end_to_end.p99_us / 1e3)),
        ("detector p99", DETECTOR, xy(&|p| p.detector.p99_us / 1e3)),
        ("fusion p99", FUSION, xy(&|p| p.fusion.p99_us / 1e3)),
    ];
    draw_png(path, (W, H), |root| {
        let (top, bottom) = root.split_vertically(H / 2);
        panel(
            &top,
            "Deadline misses and lists late or missing vs K",
            "% of frames / of lists",
            k_max,
            &rates,
            &[
                (100.0 * MISS_RATE_LIMIT, "limit 0.1 % misses".into()),
                (100.0 * LIST_LOSS_LIMIT, "limit 1 % lists".into()),
            ],
        )?;
        panel(
            &bottom,
            "p99 latency vs K (ms)",
            "ms",
            k_max,
            &p99,
            &[(period_ms, format!("deadline {period_ms:.0} ms"))],
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(k: u32, misses: f64, lists: f64) -> ScalePoint {
        ScalePoint {
            vehicles: k,
            fusion_bound_ms: 35.0,
            duration_s: 1.0,
            ended: "duration reached".into(),
            frames: 1000,
            maps_published: 1000,
            deadline_misses: (misses * 1000.0) as u64,
            deadline_miss_rate: misses,
            lists_expected: 1000 * k as u64,
            lists_late_or_missing: (lists * 1000.0 * k as f64) as u64,
            lists_late_or_missing_rate: lists,
            lists_late: 0,
            vehicle_skipped_clouds: 0,
            skipped_clouds_by_vehicle: vec![0; k as usize],
            maps_fused_at_bound: 0,
            synthetic_load: None,
            end_to_end: Percentiles {
                count: 1000,
                p50_us: 20_000.0,
                p99_us: 30_000.0 + 1000.0 * k as f64,
                p999_us: 31_000.0 + 1000.0 * k as f64,
            },
            detector: Percentiles {
                count: 1000,
                p50_us: 5_000.0,
                p99_us: 9_000.0,
                p999_us: 9_500.0,
            },
            fusion: Percentiles {
                count: 1000,
                p50_us: 200.0,
                p99_us: 400.0,
                p999_us: 450.0,
            },
            ray_cast: Percentiles {
                count: 1000,
                p50_us: 900.0,
                p99_us: 1200.0,
                p999_us: 1300.0,
            },
            cpu_ms_per_frame: BTreeMap::new(),
            rss_kb: BTreeMap::new(),
            resources: None,
            ap_frames: 0,
            global_map_ap_bev_r40: None,
            global_map_ap_3d_r40: None,
            own_maps_ap_bev_r40: None,
            within_limits: misses <= MISS_RATE_LIMIT && lists <= LIST_LOSS_LIMIT,
            load_avg_before: None,
            load_avg_after: None,
            run_dir: String::new(),
        }
    }

    #[test]
    fn the_largest_k_is_where_the_curve_first_breaks_a_limit() {
        let pts = vec![
            point(1, 0.0, 0.0),
            point(4, 0.0005, 0.004),
            point(8, 0.0, 0.3), // lists lost: over
            point(12, 0.0, 0.0),
        ];
        assert_eq!(largest_within_limits(&pts), Some(4));
        let order_given = vec![point(8, 0.01, 0.0), point(2, 0.0, 0.0)];
        assert_eq!(largest_within_limits(&order_given), Some(2));
        assert_eq!(largest_within_limits(&[point(1, 0.002, 0.0)]), None);
        assert!(point_line(&pts[2]).contains("over the limits"));
    }

    #[test]
    fn cpu_and_memory_are_summed_per_kind() {
        let nodes = vec![
            ("world".to_string(), 10),
            ("vehicle_0".to_string(), 30),
            ("vehicle_1".to_string(), 50),
            ("edge".to_string(), 5),
        ];
        let m = by_kind(&nodes, 7, 2);
        assert_eq!(m["vehicles"], 80);
        assert_eq!(m["vehicle"], 40);
        assert_eq!((m["world"], m["edge"], m["orchestrator"]), (10, 5, 7));
        assert_eq!(m["total"], 102);
    }

    #[test]
    fn the_png_shows_both_panels() {
        let dir = std::env::temp_dir().join(format!("invs_scale_png_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("scale.png");
        let pts = vec![
            point(1, 0.0, 0.0),
            point(4, 0.0005, 0.02),
            point(8, 0.004, 0.3),
        ];
        write_png(&p, &pts, 50.0).unwrap();
        let (w, h, rgb) = invs_plot::read_rgb_png(&p).unwrap();
        assert_eq!((w, h), (W, H));
        for (c, what) in [
            (MISS, "misses"),
            (LISTS, "lists"),
            (E2E, "end-to-end"),
            (DETECTOR, "detector"),
            (FUSION, "fusion"),
        ] {
            assert!(invs_plot::count_colour(&rgb, c) > 50, "{what} not drawn");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
