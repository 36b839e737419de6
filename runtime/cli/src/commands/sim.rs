//! `invs-runtime sim --config FILE --out DIR [--frames N]`: run the simulator and export the
//! KITTI-format data set (layout in `invs_sim::export`).

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use invs_sim::World;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames to export (default: the scenario's `frames`).
    #[arg(long)]
    pub frames: Option<u32>,
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    let frames = args.frames.unwrap_or(cfg.scenario.frames);
    anyhow::ensure!(frames > 0, "--frames must be at least 1");
    let mut world = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)
        .with_context(|| format!("building the world of {}", path.display()))?;
    let pb = ProgressBar::new(frames as u64);
    pb.set_style(
        ProgressStyle::with_template(
            "{msg} [{bar:40}] {pos}/{len} frames {elapsed_precise} (eta {eta})",
        )
        .context("progress bar template")?
        .progress_chars("=> "),
    );
    pb.set_message(cfg.scenario.name.clone());
    let t0 = Instant::now();
    let summary = invs_sim::export::export(&mut world, &args.out, frames, |done| {
        pb.set_position(done as u64)
    })
    .with_context(|| format!("exporting to {}", args.out.display()))?;
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "{}: {} frames × {} vehicles, {} points, {} labels in {:.1} s ({:.1} frames/s) -> {}",
        cfg.scenario.name,
        summary.frames,
        world.num_intelligent(),
        summary.points,
        summary.labels,
        secs,
        summary.frames as f64 / secs,
        args.out.display()
    );
    if world.emergency_stops() > 0 {
        tracing::warn!(
            "traffic needed {} emergency stops to avoid overlaps",
            world.emergency_stops()
        );
    }
    Ok(())
}
