//! `invs-runtime fuse`: fuse local object maps into a global map (DESIGN.md §6), offline.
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
//! Thresholds come from the config's `[fusion]` section.

use anyhow::{Context, bail};
use glam::Vec3;
use invs_dataset::{SimExport, layout, read_detections};
use invs_eval::MapRule;
use invs_eval::synthetic::NoiseModel;
use invs_experiment::compare::{LocalMap, vehicle_maps};
use invs_experiment::scheme::Fusion;
use invs_fusion::{FusedMap, Fuser, FusionStats, Method};
use invs_geometry::{Box3d, Detection, Pose};
use invs_kitti::{
    Calib, VIRTUAL_IMAGE_HEIGHT_PX, VIRTUAL_IMAGE_WIDTH_PX, label_from_box, write_labels,
};
use serde::{Deserialize, Serialize};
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

#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq)]
pub struct PoseJson {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
}

#[derive(Debug, Deserialize, Clone, Copy)]
pub struct LocalObject {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub l: f32,
    pub w: f32,
    pub h: f32,
    pub yaw: f32,
    pub score: f32,
}

#[derive(Debug, Deserialize)]
pub struct LocalVehicle {
    pub id: u32,
    pub pose: PoseJson,
    #[serde(default)]
    pub objects: Vec<LocalObject>,
}

#[derive(Debug, Deserialize)]
pub struct LocalFrame {
    pub frame: u32,
    #[serde(default)]
    pub vehicles: Vec<LocalVehicle>,
}

#[derive(Debug, Deserialize)]
pub struct LocalFile {
    pub frames: Vec<LocalFrame>,
}

#[derive(Debug, Serialize, Deserialize, PartialEq)]
pub struct GlobalObject {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub l: f32,
    pub w: f32,
    pub h: f32,
    pub yaw: f32,
    pub score: f32,
    pub support: Vec<u32>,
}

#[derive(Debug, Serialize, Deserialize, PartialEq)]
pub struct GlobalFrame {
    pub frame: u32,
    pub objects: Vec<GlobalObject>,
}

#[derive(Debug, Serialize, Deserialize, PartialEq)]
pub struct GlobalFile {
    pub frames: Vec<GlobalFrame>,
}

fn add_stats(total: &mut FusionStats, s: &FusionStats) {
    total.input_objects += s.input_objects;
    total.rejected_non_finite += s.rejected_non_finite;
    total.rejected_non_positive_size += s.rejected_non_positive_size;
    total.rejected_size_too_large += s.rejected_size_too_large;
    total.rejected_out_of_range += s.rejected_out_of_range;
    total.rejected_score += s.rejected_score;
    total.rejected_bad_pose += s.rejected_bad_pose;
    total.noise += s.noise;
    total.clusters += s.clusters;
    total.pruned += s.pruned;
    total.output_objects += s.output_objects;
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
    let local: LocalFile = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a local-map file", input.display()))?;
    let mut map = FusedMap::new();
    let mut total = FusionStats::default();
    let mut frames = Vec::with_capacity(local.frames.len());
    let mut dets: Vec<Detection> = Vec::new();
    for f in &local.frames {
        fuser.begin();
        for v in &f.vehicles {
            dets.clear();
            dets.extend(v.objects.iter().map(|o| {
                Detection::new(
                    Box3d::new(Vec3::new(o.x, o.y, o.z), Vec3::new(o.l, o.w, o.h), o.yaw),
                    o.score,
                )
            }));
            let pose = Pose::new(v.pose.x, v.pose.y, v.pose.z, v.pose.yaw);
            fuser.add_vehicle(v.id, &pose, &dets);
        }
        let s = fuser.finish(method, &mut map);
        add_stats(&mut total, &s);
        frames.push(GlobalFrame {
            frame: f.frame,
            objects: map
                .objects()
                .iter()
                .map(|o| {
                    let b = o.detection.bbox;
                    GlobalObject {
                        x: b.center_m.x,
                        y: b.center_m.y,
                        z: b.center_m.z,
                        l: b.size_m.x,
                        w: b.size_m.y,
                        h: b.size_m.z,
                        yaw: b.yaw_rad,
                        score: o.detection.score,
                        support: map.support(o).to_vec(),
                    }
                })
                .collect(),
        });
    }
    let n = frames.len();
    let text = serde_json::to_string(&GlobalFile { frames })?;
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
            add_stats(&mut total, &s);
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
