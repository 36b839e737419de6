//! `results.json`, `results.md` (tables and the paper's claims checked against the numbers)
//! and the figures, all from [`Results`] so they can be regenerated from the JSON.
//!
//! - `model`: the serde structs of results.json;
//! - `markdown`: results.md, section by section;
//! - `claims`: the paper's claims and their verdicts (a section of results.md);
//! - `figures`: which numbers go on which figure ([`crate::plot`] draws them).

mod claims;
mod figures;
mod markdown;
mod model;

pub use figures::write_plots;
pub use markdown::{markdown, notes_in_markdown};
pub use model::{
    Ceiling, FlReport, NoiseSweep, PoisonResult, Results, Robustness, RunInfo, SchemeEntry, Timings,
};

use anyhow::Context;
use std::path::Path;

/// Writes `results.json`, `results.md`, `ap_by_vehicle.png`, `bins_radar.png` (and
/// `pose_noise.png` with robustness) into `dir`.
pub fn write_all(r: &Results, dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let json = serde_json::to_string_pretty(r)?;
    let p = dir.join("results.json");
    std::fs::write(&p, json + "\n").with_context(|| format!("writing {}", p.display()))?;
    write_report(r, dir)
}

/// `results.md` and the figures only: `experiment --replot` leaves results.json as the run
/// wrote it (read back and written again, a float's last digit can change).
pub fn write_report(r: &Results, dir: &Path) -> anyhow::Result<()> {
    let p = dir.join("results.md");
    std::fs::write(&p, markdown(r)).with_context(|| format!("writing {}", p.display()))?;
    write_plots(r, dir)
}
