//! `invs-runtime fuse`: fuse local object maps into a global map (DESIGN.md §6), offline.
//! The command only; the fusion itself is invs-fusion's `fuse` (the edge's three stages).
//!
//! Two modes:
//! - `--input local.json --output global.json`: object lists per vehicle and frame in JSON
//!   (objects in the sender's frame: x forward, y left, z up, geometric centre; pose =
//!   `world_from_vehicle`); the global map is written in the world frame with, per object, the
//!   ids of the vehicles that supported it.
//! - `--sim DIR --out DIR2`: the local maps of a simulator export — from `--det DIR` (KITTI
//!   lines with scores in `DIR/vehicle_<k>/<frame>.txt`) or, without it, from the
//!   detector-noise model (TEST DATA, seeded by `--seed`) — are fused per frame, and the global
//!   map is written for each vehicle `k` in its own frame, restricted to its detection region, as
//!   `DIR2/vehicle_<k>/<frame>.txt` KITTI lines with scores, ready for `eval`. `--method none`
//!   writes each vehicle's own local map instead (the no-fusion baseline). Either map follows
//!   the one per-vehicle rule of the experiment and the live monitor (`invs_eval::map`: valid
//!   boxes, centre in the region, not the vehicle itself), so `eval --meta` on these files
//!   scores what the experiment scores.
//!
//! Thresholds come from the config's `[fusion]` section. The JSON format and its parser live in
//! `invs_fusion::local_maps`.

use anyhow::{Context, bail};
use invs_dataset::{SimExport, layout, read_detections};
use invs_eval::MapRule;
use invs_eval::synthetic::NoiseModel;
use invs_experiment::compare::{LocalMap, vehicle_maps};
use invs_experiment::scheme::Fusion;
use invs_fusion::local_maps::{LocalFile, fuse_local_file};
use invs_fusion::{FusedMap, Fuser, FusionStats, Method};
use invs_geometry::Detection;
use invs_kitti::{
    Calib, VIRTUAL_IMAGE_HEIGHT_PX, VIRTUAL_IMAGE_WIDTH_PX, label_from_box, write_labels,
};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// `three-stage` (score-weighted, the paper's method), `mean` (unweighted mean of each
    /// cluster), `max-score` (the most confident member), or `none` (each vehicle's own map;
    /// only with --sim).
    #[arg(long, default_value_t = Fusion::Method(Method::ThreeStage))]
    pub method: Fusion,
    /// DBSCAN's distance: `box` (7-D box distance with axial heading) or `centre` (BEV centres);
    /// default: `[fusion] association` of the config.
    #[arg(long, value_name = "box|centre")]
    pub association: Option<invs_fusion::Association>,
    /// Local maps as JSON (`{"frames":[{"frame":0,"vehicles":[{"id":1,"pose":{..},"objects":[..]}]}]}`).
    #[arg(long, value_name = "FILE", requires = "output", conflicts_with = "sim")]
    pub input: Option<PathBuf>,
    /// Where the global maps go (JSON, world frame).
    #[arg(long, value_name = "FILE", requires = "input")]
    pub output: Option<PathBuf>,
    /// A simulator export (`DIR/vehicle_<k>/meta/<frame>.json`, …).
    #[arg(long, value_name = "DIR", requires = "out")]
    pub sim: Option<PathBuf>,
    /// Output directory for --sim: `OUT/vehicle_<k>/<frame>.txt`.
    #[arg(long, value_name = "DIR", requires = "sim")]
    pub out: Option<PathBuf>,
    /// Detections to fuse instead of the noise model: `DET/vehicle_<k>/<frame>.txt`.
    #[arg(long, value_name = "DIR", requires = "sim")]
    pub det: Option<PathBuf>,
    /// Seed of the detector-noise model (test data) used when --det is not given.
    #[arg(long, default_value_t = NoiseModel::default().seed)]
    pub seed: u64,
}

fn report(frames: usize, t: &FusionStats) {
    println!(
        "fused {frames} frames: {} local objects in, {} rejected, {} clusters, {} pruned, {} global objects out",
        t.input_objects,
        t.rejected(),
        t.clusters,
        t.pruned,
        t.output_objects
    );
    if t.rejected() > 0 {
        tracing::warn!(
            non_finite = t.rejected_non_finite,
            non_positive_size = t.rejected_non_positive_size,
            size_too_large = t.rejected_size_too_large,
            out_of_range = t.rejected_out_of_range,
            bad_score = t.rejected_score,
            bad_pose = t.rejected_bad_pose,
            "objects rejected"
        );
    }
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (mut cfg, cfg_path) = super::load_config(config)?;
    if let Some(a) = args.association {
        cfg.fusion.association = a;
    }
    let mut fuser =
        Fuser::new(&cfg.fusion).map_err(|e| anyhow::anyhow!("{}: {e}", cfg_path.display()))?;
    match (&args.input, &args.output, &args.sim, &args.out) {
        (Some(input), Some(output), None, _) => {
            let Fusion::Method(method) = args.method else {
                bail!("--method none only applies to --sim (there is nothing to fuse)");
            };
            fuse_json(&mut fuser, method, input, output)
        }
        (None, _, Some(sim), Some(out)) => fuse_sim(&mut fuser, &args, sim, out, &cfg.map_rule()),
        _ => bail!("give either --input FILE --output FILE, or --sim DIR --out DIR"),
    }
}

fn fuse_json(fuser: &mut Fuser, method: Method, input: &Path, output: &Path) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(input).with_context(|| format!("reading {}", input.display()))?;
    let local = LocalFile::from_json(&text).with_context(|| input.display().to_string())?;
    let (global, total) = fuse_local_file(fuser, method, &local);
    let n = global.frames.len();
    let text = serde_json::to_string(&global)?;
    std::fs::write(output, text).with_context(|| format!("writing {}", output.display()))?;
    report(n, &total);
    Ok(())
}

fn fuse_sim(
    fuser: &mut Fuser,
    args: &Args,
    sim: &Path,
    out: &Path,
    rule: &MapRule,
) -> anyhow::Result<()> {
    let export = SimExport::open(sim)
        .with_context(|| format!("reading simulator export {}", sim.display()))?;
    if export.vehicles.is_empty() {
        bail!(
            "{}: no vehicle_<k> directories (is it a simulator export?)",
            sim.display()
        );
    }
    if export.stems.is_empty() {
        bail!(
            "{}: no metadata files",
            export.vehicles[0].1.join(layout::META_DIR).display()
        );
    }
    let noise = NoiseModel {
        seed: args.seed,
        ..NoiseModel::default()
    };
    let (rx, ry) = (
        rule.region.x_m.map(|v| v as f32),
        rule.region.y_m.map(|v| v as f32),
    );
    let calib = Calib::virtual_camera();
    for (k, _) in &export.vehicles {
        let d = layout::vehicle_dir(out, *k);
        std::fs::create_dir_all(&d).with_context(|| format!("creating {}", d.display()))?;
    }
    let mut map = FusedMap::new();
    let mut total = FusionStats::default();
    for stem in &export.stems {
        let frame = export.frame(stem)?;
        let mut dets: Vec<Vec<Detection>> = Vec::with_capacity(frame.metas.len());
        for ((k, _), meta) in export.vehicles.iter().zip(&frame.metas) {
            dets.push(match &args.det {
                Some(det) => {
                    let p = layout::vehicle_dir(det, *k).join(format!("{stem}.txt"));
                    if p.exists() {
                        read_detections(&p)?
                    } else {
                        Vec::new()
                    }
                }
                None => noise.detect(meta, rx, ry),
            });
        }
        let local_maps: Vec<LocalMap<'_>> = export
            .vehicles
            .iter()
            .zip(&frame.metas)
            .zip(&dets)
            .map(|(((k, _), meta), d)| LocalMap {
                vehicle_id: *k,
                reported_world_from_vehicle: meta.reported_world_from_vehicle,
                objects: d,
            })
            .collect();
        let egos = frame.ego_boxes();
        let (maps, stats) = vehicle_maps(args.method, &local_maps, &egos, fuser, &mut map, rule);
        if let Some(s) = stats {
            total.add(&s);
        }
        for ((k, _), dets) in export.vehicles.iter().zip(maps) {
            let labels: Vec<_> = dets
                .iter()
                .map(|d| {
                    label_from_box(
                        &d.bbox,
                        Some(d.score),
                        &calib,
                        VIRTUAL_IMAGE_WIDTH_PX,
                        VIRTUAL_IMAGE_HEIGHT_PX,
                    )
                })
                .collect();
            let p = layout::vehicle_dir(out, *k).join(format!("{stem}.txt"));
            write_labels(&p, &labels)?;
        }
    }
    if matches!(args.method, Fusion::Method(_)) {
        report(export.stems.len(), &total);
    } else {
        println!(
            "wrote the local maps of {} vehicles for {} frames",
            export.vehicles.len(),
            export.stems.len()
        );
    }
    Ok(())
}
