//! `invs-runtime eval`: average precision of KITTI detections against KITTI labels (DESIGN.md §8).
//!
//! `--gt` holds label files; `--det` files of the same names whose `Car` lines carry a 16th
//! column, the score (a missing file = no detections). Only `Car` lines count; no difficulty
//! filter. With `--meta` (the simulator's `meta/` directory for the same vehicle) the truth is
//! the metadata's objects under the per-vehicle rule (≥ 5 points in some intelligent vehicle's
//! cloud; the label files then only say which frames exist) and the SR/MR/LR, NO/PO/LO, LD/HD
//! bins are reported too. Repeat `--gt`/`--det` (and `--meta`) to pool several vehicles into one
//! "all vehicles" AP. With `--kitti-levels` (real KITTI labels) the devkit's easy / moderate /
//! hard rows are added: vans, `DontCare` regions and boxes under the level's height in the
//! image are not scored (`invs_eval::kitti`).

use anyhow::{Context, bail};
use invs_eval::bins::{Bin, BinReport, VehicleFrame, evaluate_all_bins, evaluate_bin};
use invs_eval::{ApResult, Difficulty, EvalFrame, IouKind, average_precision, dataset, kitti};
use serde_json::json;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Text,
    Json,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Directory of truth label files (KITTI `label_2`); repeat to pool vehicles.
    #[arg(long, required = true, value_name = "DIR")]
    pub gt: Vec<PathBuf>,
    /// Directory of detection files (KITTI lines + score); one per --gt, in the same order.
    #[arg(long, required = true, value_name = "DIR")]
    pub det: Vec<PathBuf>,
    /// IoU threshold: a detection is a true positive when its IoU is greater than this.
    #[arg(long, default_value_t = 0.7)]
    pub iou: f32,
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
    /// Simulator metadata directory (`vehicle_<k>/meta`) per --gt: adds the bins and the
    /// per-vehicle truth rule.
    #[arg(long, value_name = "DIR")]
    pub meta: Vec<PathBuf>,
    /// Also score the KITTI benchmark's easy / moderate / hard levels, for real KITTI labels:
    /// cars counted by 2D height, occlusion and truncation; vans, `DontCare` regions and boxes
    /// too short in the image not scored (the devkit's rules). Not with --meta.
    #[arg(long, conflicts_with = "meta")]
    pub kitti_levels: bool,
}

fn ap_json(r: &ApResult) -> serde_json::Value {
    json!({"r40": r.r40, "r11": r.r11})
}

fn fmt_ap(v: Option<f64>) -> String {
    v.map_or_else(|| "   -  ".to_string(), |x| format!("{:6.4}", x))
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.gt.len() != args.det.len() {
        bail!(
            "--gt was given {} times but --det {} times: give one detection directory per truth directory",
            args.gt.len(),
            args.det.len()
        );
    }
    if !args.meta.is_empty() && args.meta.len() != args.gt.len() {
        bail!(
            "--meta was given {} times for {} --gt directories: give one per --gt, or none",
            args.meta.len(),
            args.gt.len()
        );
    }
    if !(args.iou.is_finite() && (0.0..1.0).contains(&args.iou)) {
        bail!("--iou {} is outside [0, 1)", args.iou);
    }
    let mut frames: Vec<VehicleFrame> = Vec::new();
    for (v, (gt, det)) in args.gt.iter().zip(&args.det).enumerate() {
        let meta = args.meta.get(v).map(|p| p.as_path());
        let vf = dataset::load_vehicle(gt, det, meta, v as u32)
            .with_context(|| format!("loading --gt {} --det {}", gt.display(), det.display()))?;
        frames.extend(vf);
    }
    if frames.is_empty() {
        bail!("no label files (*.txt) in {}", args.gt[0].display());
    }
    if !args.meta.is_empty() {
        dataset::spread_density(&mut frames);
    }
    let bev = evaluate_bin(&frames, Bin::All, IouKind::Bev, args.iou);
    let d3 = evaluate_bin(&frames, Bin::All, IouKind::ThreeD, args.iou);
    let bins: Vec<(Bin, BinReport)> = if args.meta.is_empty() {
        Vec::new()
    } else {
        evaluate_all_bins(&frames, args.iou)
            .into_iter()
            .filter(|(b, _)| *b != Bin::All)
            .collect()
    };
    let levels: Vec<(Difficulty, ApResult, ApResult)> = if args.kitti_levels {
        let mut lines = Vec::new();
        for (gt, det) in args.gt.iter().zip(&args.det) {
            lines.extend(dataset::load_kitti_frames(gt, det).with_context(|| {
                format!("loading --gt {} --det {}", gt.display(), det.display())
            })?);
        }
        Difficulty::ALL
            .into_iter()
            .map(|level| {
                let frames: Vec<EvalFrame> = lines
                    .iter()
                    .map(|f| kitti::eval_frame(&f.truth, &f.dets, level))
                    .collect();
                (
                    level,
                    average_precision(&frames, IouKind::Bev, args.iou),
                    average_precision(&frames, IouKind::ThreeD, args.iou),
                )
            })
            .collect()
    } else {
        Vec::new()
    };
    match args.format {
        Format::Json => {
            let mut out = json!({
                "class": "Car",
                "iou": args.iou,
                "num_gt": bev.num_gt,
                "num_det": bev.num_det,
                "bev": ap_json(&bev),
                "3d": ap_json(&d3),
            });
            if !bins.is_empty() {
                let mut m = serde_json::Map::new();
                for (b, r) in &bins {
                    m.insert(
                        b.name().to_string(),
                        json!({"num_gt": r.bev.num_gt, "bev": ap_json(&r.bev), "3d": ap_json(&r.three_d)}),
                    );
                }
                out["bins"] = serde_json::Value::Object(m);
            }
            if !levels.is_empty() {
                let mut m = serde_json::Map::new();
                for (level, b, t) in &levels {
                    m.insert(
                        level.name().to_string(),
                        json!({"num_gt": b.num_gt, "bev": ap_json(b), "3d": ap_json(t)}),
                    );
                }
                out["kitti_levels"] = serde_json::Value::Object(m);
            }
            println!("{out}");
        }
        Format::Text => {
            println!(
                "Car AP @ IoU > {}: {} frames, {} truth, {} detections",
                args.iou,
                frames.len(),
                bev.num_gt,
                bev.num_det
            );
            let w = if levels.is_empty() { 5 } else { 8 };
            println!(
                "{:<w$} {:>6}  {:>7} {:>7}  {:>7} {:>7}",
                "bin", "gt", "BEV R40", "BEV R11", "3D R40", "3D R11"
            );
            let row = |name: &str, b: &ApResult, t: &ApResult| {
                println!(
                    "{:<w$} {:>6}  {:>7} {:>7}  {:>7} {:>7}",
                    name,
                    b.num_gt,
                    fmt_ap(b.r40),
                    fmt_ap(b.r11),
                    fmt_ap(t.r40),
                    fmt_ap(t.r11)
                )
            };
            row("all", &bev, &d3);
            for (b, r) in &bins {
                row(b.name(), &r.bev, &r.three_d);
            }
            for (level, b, t) in &levels {
                row(level.name(), b, t);
            }
        }
    }
    Ok(())
}
