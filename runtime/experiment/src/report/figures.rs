//! The figures beside results.md: which numbers of [`Results`] go on each (AP as fractions,
//! one series per scheme); [`crate::plot`] draws them.

use super::model::{Results, Robustness};
use crate::plot;
use crate::scheme::Scheme;
use invs_eval::Bin;
use std::path::Path;

/// One series per scheme, one value per point (AP from 0 to 1; `None` where there is none).
type Series = Vec<Vec<Option<f64>>>;

/// `ap_by_vehicle.png`, `bins_radar.png` and, with robustness, `pose_noise.png` into `dir`.
pub fn write_plots(r: &Results, dir: &Path) -> anyhow::Result<()> {
    ap_by_vehicle(r, dir)?;
    bins_radar(r, dir)?;
    if let Some(rob) = &r.robustness {
        pose_noise(rob, dir)?;
    }
    Ok(())
}

/// "vehicle 1", …, "all": the groups of the bar chart.
fn vehicle_groups(r: &Results) -> Vec<String> {
    r.vehicles()
        .iter()
        .map(|v| {
            if v == "all" {
                "all".into()
            } else {
                format!("vehicle {v}")
            }
        })
        .collect()
}

/// Every scheme's AP per vehicle, then over all vehicles.
fn vehicle_series(r: &Results, three_d: bool) -> Series {
    let vehicles = r.vehicles();
    Scheme::ALL
        .iter()
        .map(|&key| {
            vehicles
                .iter()
                .map(|v| r.ap(key, v, three_d).map(|x| x / 100.0))
                .collect()
        })
        .collect()
}

/// Every scheme's AP per bin (all vehicles), bins in [`Bin::BREAKDOWN`] order.
fn bin_series(r: &Results, three_d: bool) -> Series {
    Scheme::ALL
        .iter()
        .map(|&key| {
            Bin::BREAKDOWN
                .iter()
                .map(|b| r.bin(key, b.name(), three_d).map(|x| x / 100.0))
                .collect()
        })
        .collect()
}

/// The fusion methods' AP at each σ of the pose-noise sweep.
fn noise_series(rob: &Robustness, three_d: bool) -> Series {
    Scheme::FUSION_METHODS
        .iter()
        .map(|k| {
            rob.noise.methods.get(k.key()).map_or(Vec::new(), |v| {
                v.iter()
                    .map(|a| if three_d { a.three_d_r40 } else { a.bev_r40 })
                    .collect()
            })
        })
        .collect()
}

fn scheme_names() -> Vec<&'static str> {
    Scheme::ALL.iter().map(|s| s.label()).collect()
}

fn ap_by_vehicle(r: &Results, dir: &Path) -> anyhow::Result<()> {
    plot::grouped_bars(
        &dir.join("ap_by_vehicle.png"),
        &format!(
            "Object maps AP at IoU 0.7 ({}, test frames {})",
            r.run.scenario, r.run.test_frames
        ),
        &vehicle_groups(r),
        &scheme_names(),
        &vehicle_series(r, false),
        &vehicle_series(r, true),
    )
}

fn bins_radar(r: &Results, dir: &Path) -> anyhow::Result<()> {
    let axes: Vec<&str> = Bin::BREAKDOWN.iter().map(|b| b.name()).collect();
    let (bev, d3) = (bin_series(r, false), bin_series(r, true));
    plot::radar(
        &dir.join("bins_radar.png"),
        "Map fusion schemes per bin, AP at IoU 0.7 (all vehicles)",
        &axes,
        &scheme_names(),
        &[("AP_BEV (R40)", &bev), ("AP_3D (R40)", &d3)],
    )
}

fn pose_noise(rob: &Robustness, dir: &Path) -> anyhow::Result<()> {
    let (bev, d3) = (noise_series(rob, false), noise_series(rob, true));
    plot::lines(
        &dir.join("pose_noise.png"),
        "Fusion AP vs pose noise (all vehicles, pretrained maps)",
        "pose noise σ (m and deg)",
        &rob.noise.sigmas,
        &Scheme::FUSION_METHODS.map(|s| s.label()),
        // The colours these schemes have in the other figures.
        3,
        &[
            ("AP_BEV @ IoU 0.7 (R40)", &bev),
            ("AP_3D @ IoU 0.7 (R40)", &d3),
        ],
    )
}
