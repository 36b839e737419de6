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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::fixture;

    fn close(a: &[Option<f64>], b: &[Option<f64>]) -> bool {
        a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| match (x, y) {
                (Some(x), Some(y)) => (x - y).abs() < 1e-12,
                (None, None) => true,
                _ => false,
            })
    }

    #[test]
    fn series_are_fractions_one_per_scheme() {
        let r = fixture::results();
        assert_eq!(vehicle_groups(&r), ["vehicle 1", "vehicle 2", "all"]);
        let v = vehicle_series(&r, true);
        assert_eq!(v.len(), Scheme::ALL.len());
        assert!(
            close(&v[0], &[Some(0.1546), Some(0.2546), Some(0.2046)]),
            "{:?}",
            v[0]
        );
        assert!(close(&v[7], &[Some(0.35), None, Some(0.40)]), "{:?}", v[7]);
        let b = bin_series(&r, true);
        assert_eq!(b.len(), Scheme::ALL.len());
        let lr = Bin::BREAKDOWN
            .iter()
            .position(|b| b.name() == "LR")
            .unwrap();
        assert!(close(&b[7][lr..=lr], &[Some(0.41)]), "{:?}", b[7]);
        assert!(close(&b[7][..1], &[Some(0.39)]), "{:?}", b[7]);
        let rob = r.robustness.as_ref().unwrap();
        let n = noise_series(rob, true);
        assert_eq!(n.len(), Scheme::FUSION_METHODS.len());
        assert!(
            n.iter().all(|s| close(s, &[Some(0.3), Some(0.125)])),
            "{n:?}"
        );
    }

    #[test]
    fn pose_noise_is_drawn_only_with_robustness() {
        let dir = std::env::temp_dir().join(format!("invs_report_figs_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let (with, without) = (dir.join("with"), dir.join("without"));
        let mut r = fixture::results();
        std::fs::create_dir_all(&with).unwrap();
        write_plots(&r, &with).unwrap();
        r.robustness = None;
        std::fs::create_dir_all(&without).unwrap();
        write_plots(&r, &without).unwrap();
        for f in ["ap_by_vehicle.png", "bins_radar.png"] {
            assert!(with.join(f).is_file() && without.join(f).is_file(), "{f}");
        }
        assert!(with.join("pose_noise.png").is_file());
        assert!(!without.join("pose_noise.png").exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
