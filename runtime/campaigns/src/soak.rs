//! The soak (`invs-runtime soak --config FILE --duration 10m`): the scenario repeated for a long
//! time in one run, reported as deadline misses per 10 000 frames, latency percentiles over
//! time and every node's resident memory at the start and the end (`soak.json`). With a
//! [`ChaosPlan`] the run is under the chaos soak's faults and report.json gets its `chaos`
//! section.
//! Not the command's argument handling (invs-runtime's `commands::soak`).

use crate::chaos::{ChaosCampaign, ChaosPlan};
use invs_realtime::observe::stats::LatencyWindow;
use invs_realtime::run::campaign::FaultCampaign;
use invs_realtime::run::memory::{Growth, MemoryTrace};
use invs_realtime::run::orchestrator::{self, RunOutcome};
use invs_scenario::Config;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, Clone)]
pub struct SoakOptions {
    pub duration: Duration,
    /// Width of the latency-over-time windows.
    pub window: Duration,
    pub out: PathBuf,
    /// iceoryx2 prefix (default: `[runtime] prefix`).
    pub prefix: Option<String>,
    pub quiet: bool,
    /// Intelligent vehicles K, overriding `[traffic] intelligent_vehicles`.
    pub vehicles: Option<u32>,
    /// Record the soak into this MCAP file, the clouds of every `record_clouds`-th frame.
    pub record: Option<PathBuf>,
    pub record_clouds: u32,
    /// Inject faults on this seeded schedule.
    pub chaos: Option<ChaosPlan>,
}

/// `soak.json`.
#[derive(Debug, Serialize)]
pub struct SoakReport {
    pub duration_s: f64,
    pub frames: u64,
    pub deadline_misses: u64,
    pub misses_per_10k_frames: f64,
    pub end_to_end_windows: Vec<LatencyWindow>,
    /// Per node (and the orchestrator): its last process's resident memory, first reading,
    /// half-way and end, and the growth over the second half of its life.
    pub memory_growth: Vec<Growth>,
    /// Every reading (every `every_s` seconds).
    pub memory: MemoryTrace,
    /// With --record: the file's size per minute of soak (MB = 10^6 bytes), samples dropped.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording_mb_per_minute: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording_dropped: Option<u64>,
}

/// What a soak hands back: its run and its `soak.json`.
#[derive(Debug)]
pub struct SoakOutcome {
    pub run: RunOutcome,
    pub soak: SoakReport,
    pub window: Duration,
}

/// Runs the soak and writes `soak.json` beside the run's report.
pub fn run(cfg: &Config, config_path: &Path, opts: &SoakOptions) -> anyhow::Result<SoakOutcome> {
    let mut chaos = opts.chaos.clone().map(ChaosCampaign::new);
    let o = orchestrator::run_with(
        cfg,
        config_path,
        &orchestrator::Args {
            out: Some(opts.out.clone()),
            prefix: opts.prefix.clone(),
            duration: Some(opts.duration),
            quiet: opts.quiet,
            record: opts.record.clone(),
            record_clouds: opts.record_clouds,
            record_profile: Default::default(),
            view: None,
            no_eval: true,
            vehicles: opts.vehicles,
            inject_malformed: Vec::new(),
            inject_nan_upload: Vec::new(),
            inject_slow_detector: Vec::new(),
            repeat: true,
            latency_window: Some(opts.window),
            hosts: None,
        },
        chaos.as_mut().map(|c| c as &mut dyn FaultCampaign),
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
    std::fs::write(
        opts.out.join("soak.json"),
        serde_json::to_vec_pretty(&soak)?,
    )?;
    Ok(SoakOutcome {
        run: o,
        soak,
        window: opts.window,
    })
}

impl SoakOutcome {
    /// The run's report, then the soak's misses, recording, latency windows and memory.
    pub fn to_text(&self) -> String {
        let mut o = self.run.report.to_text();
        let soak = &self.soak;
        let _ = writeln!(
            o,
            "soak: {} frames, {} deadline misses = {:.2} per 10 000 frames",
            soak.frames, soak.deadline_misses, soak.misses_per_10k_frames
        );
        if let (Some(mb), Some(d)) = (soak.recording_mb_per_minute, soak.recording_dropped) {
            let _ = writeln!(o, "recording: {mb:.1} MB per minute, {d} samples dropped");
        }
        let _ = writeln!(
            o,
            "end-to-end over time ({} s windows):",
            self.window.as_secs_f64()
        );
        for w in &soak.end_to_end_windows {
            let _ = writeln!(
                o,
                "  t={:>7.0} s  maps {:>6}  p50 {:>8.1} µs  p99 {:>8.1} µs  max {:>8.1} µs",
                w.start_s, w.maps, w.p50_us, w.p99_us, w.max_us
            );
        }
        // Anon is private memory (what a leak grows); shmem is shared-memory pages touched,
        // which stops growing once every slot of a segment was touched.
        let _ = writeln!(
            o,
            "resident memory (each node's last process; second half of its life; anon = \
             private, shmem = shared memory touched):"
        );
        for g in &soak.memory_growth {
            let _ = writeln!(
                o,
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
        o
    }
}
