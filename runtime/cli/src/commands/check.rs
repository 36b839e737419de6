//! `invs-runtime check --config FILE`: validate and summarise.

use std::path::Path;

#[derive(Debug, clap::Args)]
pub struct Args {}

pub fn run(config: &Path, _args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    println!("{}: ok", path.display());
    println!(
        "scenario  {} (seed {}), {} frames at {} Hz",
        cfg.scenario.name, cfg.scenario.seed, cfg.scenario.frames, cfg.scenario.rate_hz
    );
    println!(
        "traffic   {} intelligent + {} ordinary vehicles",
        cfg.traffic.intelligent_vehicles, cfg.traffic.ordinary_vehicles
    );
    println!(
        "lidar     {} channels, {} m",
        cfg.lidar.channels, cfg.lidar.range_m
    );
    println!("detector  weights {}", cfg.detector.weights.display());
    println!(
        "fusion    {} association, eps {}, min_samples {}, prune IoU > {}",
        cfg.fusion.association, cfg.fusion.eps_m, cfg.fusion.min_samples, cfg.fusion.prune_iou
    );
    println!(
        "learning  {}",
        if cfg.learning.enabled {
            "enabled"
        } else {
            "disabled"
        }
    );
    println!("runtime   fusion bound {} ms", cfg.runtime.fusion_bound_ms);
    Ok(())
}
