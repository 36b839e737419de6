//! `invs-runtime render --config FILE --frame N --out bev.png`: a bird's-eye picture of one frame.

use anyhow::Context;
use invs_sim::World;
use invs_sim::render::{RenderOptions, render_bev};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Frame to draw (the world is simulated up to it).
    #[arg(long, default_value_t = 0)]
    pub frame: u32,
    /// PNG file to write.
    #[arg(long, default_value = "bev.png")]
    pub out: PathBuf,
    /// Half the side of the square area shown, around the junction (m).
    #[arg(long, default_value_t = 80.0)]
    pub half_extent_m: f32,
    /// Resolution (pixels per metre).
    #[arg(long, default_value_t = 8.0)]
    pub px_per_m: f32,
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    anyhow::ensure!(
        args.half_extent_m > 0.0
            && args.px_per_m > 0.0
            && args.half_extent_m * args.px_per_m <= 4096.0,
        "--half-extent-m × --px-per-m must be positive and at most 4096 (an 8192-pixel image)"
    );
    let mut world = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)
        .with_context(|| format!("building the world of {}", path.display()))?;
    for _ in 0..args.frame {
        world.step();
    }
    let img = render_bev(
        &mut world,
        &RenderOptions {
            half_extent_m: args.half_extent_m,
            px_per_m: args.px_per_m,
            ..Default::default()
        },
    )?;
    invs_plot::write_rgb_png(&args.out, img.width, img.height, &img.rgb)?;
    println!(
        "{}: frame {} of {} ({}×{} px)",
        args.out.display(),
        args.frame,
        cfg.scenario.name,
        img.width,
        img.height
    );
    Ok(())
}
