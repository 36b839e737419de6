//! The main job: `invs-runtime --config config/crossroad.toml` starts the world, the K vehicles
//! and the edge as child processes, runs the scenario in real time with a live status line, and
//! prints and writes the report (see `crate::orchestrator`).

use std::path::Path;

pub use crate::orchestrator::Args;

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    let o = crate::orchestrator::run(&cfg, &path, &args)?;
    print!("{}", o.report.to_text());
    println!(
        "written: {} (report.json, latency.png, nodes.json, logs/)",
        o.out_dir.display()
    );
    Ok(())
}
