//! `results.json`, `results.md` (tables and the paper's claims checked against the numbers)
//! and the figures, all from [`Results`] so they can be regenerated from the JSON.
//! Not a run's report.json (invs-realtime's `report`; its `network` part: invs-bridge's).
//!
//! - `model`: the serde structs of results.json;
//! - `markdown`: results.md, section by section;
//! - `claims`: the paper's claims and their verdicts (a section of results.md);
//! - `figures`: which numbers go on which figure ([`crate::plot`] draws them).

mod claims;
mod figures;
#[cfg(test)]
mod fixture;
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

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp_dir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("invs_report_{}_{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    /// What `experiment --replot` does: read results.json back, take the notes from
    /// results.md, write results.md and the figures again.
    #[test]
    fn a_replot_leaves_results_json_as_written_and_results_md_whole() {
        let dir = tmp_dir("replot");
        let mut r = fixture::results();
        r.run.notes = Some("Chose lr 1e-3 on seed 4242.\n\n| a | b |\n|---|---|".into());
        write_all(&r, &dir).unwrap();
        let json = std::fs::read(dir.join("results.json")).unwrap();
        let md = std::fs::read_to_string(dir.join("results.md")).unwrap();
        assert_eq!(md, markdown(&r));

        let mut back: Results = serde_json::from_slice(&json).unwrap();
        assert_eq!(back, r);
        back.run.notes = notes_in_markdown(&md);
        write_report(&back, &dir).unwrap();
        assert_eq!(std::fs::read(dir.join("results.json")).unwrap(), json);
        assert_eq!(std::fs::read_to_string(dir.join("results.md")).unwrap(), md);
        for f in ["ap_by_vehicle.png", "bins_radar.png", "pose_noise.png"] {
            assert!(dir.join(f).is_file(), "{f}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
