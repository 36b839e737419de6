//! `invs-runtime soak --config FILE --duration 10m`: repeats the scenario for a long time and
//! reports deadline misses per 10 000 frames, latency percentiles over time and resident memory
//! of every node at the start and the end. With `--chaos [--seed S]` it injects faults on a
//! seeded schedule (invs_realtime::campaigns::chaos); report.json then has a `chaos` section.

use invs_realtime::campaigns::chaos::ChaosPlan;
use invs_realtime::observe::stats::{LatencyWindow, Stage};
use invs_realtime::run::orchestrator::{self, parse_duration};
use serde::Serialize;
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

#[derive(Debug, Serialize)]
struct SoakReport {
    duration_s: f64,
    frames: u64,
    deadline_misses: u64,
    misses_per_10k_frames: f64,
    end_to_end_windows: Vec<LatencyWindow>,
    /// Per node (and the orchestrator): its last process's resident memory, first reading,
    /// half-way and end, and the growth over the second half of its life.
    memory_growth: Vec<invs_realtime::run::memory::Growth>,
    /// Every reading (every `every_s` seconds).
    memory: invs_realtime::run::memory::MemoryTrace,
    /// With --record: the file's size per minute of soak (MB = 10^6 bytes), samples dropped.
    #[serde(skip_serializing_if = "Option::is_none")]
    recording_mb_per_minute: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    recording_dropped: Option<u64>,
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!("soak-{}", orchestrator::timestamp()))
    });
    let o = orchestrator::run(
        &cfg,
        &path,
        &orchestrator::Args {
            out: Some(out.clone()),
            prefix: args.prefix.clone(),
            duration: Some(args.duration),
            quiet: args.quiet,
            record: args.record.clone(),
            record_clouds: args.record_clouds,
            no_eval: true,
            vehicles: args.vehicles,
            inject_malformed: Vec::new(),
            inject_nan_upload: Vec::new(),
            inject_slow_detector: Vec::new(),
            repeat: true,
            latency_window: Some(args.window),
            chaos: args.chaos.then_some(ChaosPlan {
                seed: args.seed,
                interval: args.chaos_interval,
            }),
            hosts: None,
        },
    )?;
    let r = &o.report;
    let windows = o.histograms.end_to_end_windows.clone().finish();
    let soak = SoakReport {
        duration_s: r.duration_s,
        frames: r.counters.frames,
        deadline_misses: r.counters.deadline_misses,
        misses_per_10k_frames: if r.counters.frames > 0 {
            r.counters.deadline_misses as f64 * 1e4 / r.counters.frames as f64
        } else {
            0.0
        },
        end_to_end_windows: windows,
        memory_growth: o.memory.growth(),
        memory: o.memory.clone(),
        recording_mb_per_minute: r
            .recording
            .as_ref()
            .map(|x| x.bytes as f64 / 1e6 / (r.duration_s / 60.0).max(1e-9)),
        recording_dropped: r.recording.as_ref().map(|x| x.dropped),
    };
    std::fs::write(out.join("soak.json"), serde_json::to_vec_pretty(&soak)?)?;
    print!("{}", r.to_text());
    println!(
        "soak: {} frames, {} deadline misses = {:.2} per 10 000 frames",
        soak.frames, soak.deadline_misses, soak.misses_per_10k_frames
    );
    if let (Some(mb), Some(d)) = (soak.recording_mb_per_minute, soak.recording_dropped) {
        println!("recording: {mb:.1} MB per minute, {d} samples dropped");
    }
    println!(
        "end-to-end over time ({} s windows):",
        args.window.as_secs_f64()
    );
    for w in &soak.end_to_end_windows {
        println!(
            "  t={:>7.0} s  maps {:>6}  p50 {:>8.1} µs  p99 {:>8.1} µs  max {:>8.1} µs",
            w.start_s, w.maps, w.p50_us, w.p99_us, w.max_us
        );
    }
    // Anon is private memory (what a leak grows); shmem is shared-memory pages touched, which
    // stops growing once every slot of a segment was touched.
    println!(
        "resident memory (each node's last process; second half of its life; anon = private, \
         shmem = shared memory touched):"
    );
    for g in &soak.memory_growth {
        println!(
            "  {:<13} first {:>7} kB  half-way {:>7} kB  end {:>7} kB  second half {:>+6} kB ({:+.0} kB/min)  anon {:>+6} kB ({:+.0} kB/min)  shmem {:>+6} kB (end {} of {} kB mapped)",
            g.node,
            g.first_kb,
            g.half_kb,
            g.end_kb,
            g.second_half_growth_kb,
            g.second_half_slope_kb_per_min,
            g.second_half_anon_growth_kb,
            g.second_half_anon_slope_kb_per_min,
            g.second_half_shmem_growth_kb,
            g.end_shmem_kb,
            g.end_shm_mapped_kb
        );
    }
    let _ = Stage::EndToEnd;
    println!("written: {}", out.display());
    Ok(())
}
