//! The main job: `invs-runtime --config config/crossroad.toml` starts the world, the K vehicles
//! and the edge as child processes, runs the scenario in real time with a live status line, and
//! prints and writes the report (`invs_realtime::run::orchestrator`).
//!
//! `--summary` instead runs the world alone, as fast as it goes, and prints a compact per-frame
//! summary: objects on the map, and per intelligent vehicle the points of its cloud, the
//! objects in its detection region and how many of them it sees (≥ 5 points).

use anyhow::Context;
use invs_sim::{MIN_POINTS_SEEN, World};
use std::path::Path;
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub system: invs_realtime::run::orchestrator::Args,
    /// Print the world's per-frame summary instead of running the real-time system.
    #[arg(long)]
    pub summary: bool,
    /// With --summary: frames to run (default: the scenario's `frames`).
    #[arg(long, requires = "summary")]
    pub frames: Option<u32>,
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    if !args.summary {
        let o = invs_realtime::run::orchestrator::run(&cfg, &path, &args.system)?;
        print!("{}", o.report.to_text());
        println!(
            "written: {} (report.json, latency.png, nodes.json, logs/)",
            o.out_dir.display()
        );
        return Ok(());
    }
    let frames = args.frames.unwrap_or(cfg.scenario.frames);
    let mut world = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)
        .with_context(|| format!("building the world of {}", path.display()))?;
    let k_n = world.num_intelligent();
    println!(
        "{}: {} frames at {} Hz, {} intelligent vehicles; per vehicle: points / objects in region / seen",
        cfg.scenario.name, frames, cfg.scenario.rate_hz, k_n
    );
    let t0 = Instant::now();
    let mut line = String::new();
    for f in 0..frames {
        if f > 0 {
            world.step();
        }
        use std::fmt::Write as _;
        line.clear();
        let truth_objects = world.vehicles().iter().filter(|v| v.active).count();
        let _ = write!(
            line,
            "frame {:5} t={:6.2}s objects {:3} |",
            world.frame(),
            world.time_s(),
            truth_objects
        );
        let mut points = vec![0usize; k_n];
        for (k, p) in points.iter_mut().enumerate() {
            *p = world.scan(k, |_, _| {});
        }
        for (k, p) in points.iter().enumerate() {
            let meta = world.vehicle_meta(k);
            let seen = meta
                .objects
                .iter()
                .filter(|o| o.points >= MIN_POINTS_SEEN)
                .count();
            let _ = write!(line, " v{k} {:5}/{:2}/{:2}", p, meta.objects.len(), seen);
        }
        println!("{line}");
    }
    println!(
        "{} frames in {:.2} s ({:.1} frames/s)",
        frames,
        t0.elapsed().as_secs_f64(),
        frames as f64 / t0.elapsed().as_secs_f64()
    );
    Ok(())
}
