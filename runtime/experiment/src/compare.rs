//! Offline comparison of map-fusion schemes on simulator truth: each vehicle's map under no
//! fusion or one of the fusion methods, made by the one per-vehicle rule ([`invs_eval::map`]),
//! scored per vehicle and pooled ("all vehicles") in every bin. The `fuse --sim` command writes
//! the same maps to disk; the experiment's fused schemes fuse through [`global_map`] too.

use crate::scheme::Fusion;
use invs_dataset::SimFrame;
use invs_eval::synthetic::NoiseModel;
use invs_eval::{
    Bin, BinReport, MapRule, VehicleFrame, VehicleMap, VehicleTruth, evaluate_all_bins,
    frame_is_dense,
};
use invs_fusion::{FusedMap, Fuser, FusionStats, Method};
use invs_geometry::{Box3d, Detection, Pose};

/// One sender's local map.
#[derive(Debug, Clone, Copy)]
pub struct LocalMap<'a> {
    pub vehicle_id: u32,
    /// The pose it reports (`world_from_vehicle`, with GPS noise if configured).
    pub reported_world_from_vehicle: Pose,
    pub objects: &'a [Detection],
}

/// The global map (world frame, in the fuser's output order) of `locals` fused by `method`,
/// with the fusion's counters.
pub fn global_map(
    method: Method,
    locals: &[LocalMap<'_>],
    fuser: &mut Fuser,
    map: &mut FusedMap,
) -> (Vec<Detection>, FusionStats) {
    fuser.begin();
    for l in locals {
        fuser.add_vehicle(l.vehicle_id, &l.reported_world_from_vehicle, l.objects);
    }
    let stats = fuser.finish(method, map);
    (map.objects().iter().map(|o| o.detection).collect(), stats)
}

/// The map every vehicle ends up with under `fusion`, in its own frame and under `rule`: its
/// own objects, or the global map brought back with its reported pose; `egos[i]` is
/// `locals[i]`'s body in its frame. With the fusion's counters.
pub fn vehicle_maps(
    fusion: Fusion,
    locals: &[LocalMap<'_>],
    egos: &[Box3d],
    fuser: &mut Fuser,
    map: &mut FusedMap,
    rule: &MapRule,
) -> (Vec<Vec<Detection>>, Option<FusionStats>) {
    match fusion {
        Fusion::None => (
            locals
                .iter()
                .zip(egos)
                .map(|(l, ego)| rule.vehicle_map(VehicleMap::Own(l.objects), ego))
                .collect(),
            None,
        ),
        Fusion::Method(method) => {
            let (world_objects, stats) = global_map(method, locals, fuser, map);
            let maps = locals
                .iter()
                .zip(egos)
                .map(|(l, ego)| {
                    let global = VehicleMap::Global {
                        world_objects: &world_objects,
                        reported_world_from_vehicle: &l.reported_world_from_vehicle,
                    };
                    rule.vehicle_map(global, ego)
                })
                .collect();
            (maps, Some(stats))
        }
    }
}

/// Per-scheme results: the pooled bins, and the `All` bin of each vehicle.
#[derive(Debug, Clone)]
pub struct SchemeReport {
    pub fusion: Fusion,
    pub pooled: Vec<(Bin, BinReport)>,
    pub per_vehicle: Vec<(u32, BinReport)>,
}

/// Runs no fusion and every fusion method over `frames` of a simulator export with local maps
/// drawn from the noise model (TEST DATA).
pub fn compare_with_noise_model(
    frames: &[SimFrame],
    noise: &NoiseModel,
    fuser: &mut Fuser,
    rule: &MapRule,
    iou_threshold: f32,
) -> Vec<SchemeReport> {
    let mut map = FusedMap::new();
    let mut out = Vec::new();
    let (rx, ry) = (
        rule.region.x_m.map(|v| v as f32),
        rule.region.y_m.map(|v| v as f32),
    );
    for fusion in Fusion::ALL {
        let mut vfs: Vec<VehicleFrame> = Vec::new();
        for f in frames {
            let dets: Vec<Vec<Detection>> =
                f.metas.iter().map(|m| noise.detect(m, rx, ry)).collect();
            let locals: Vec<LocalMap<'_>> = f
                .metas
                .iter()
                .zip(&dets)
                .map(|(m, d)| LocalMap {
                    vehicle_id: m.vehicle_index,
                    reported_world_from_vehicle: m.reported_world_from_vehicle,
                    objects: d,
                })
                .collect();
            let egos = f.ego_boxes();
            let (maps, _) = vehicle_maps(fusion, &locals, &egos, fuser, &mut map, rule);
            let dense = frame_is_dense(&f.metas);
            for ((m, ego), d) in f.metas.iter().zip(egos).zip(maps) {
                vfs.push(VehicleTruth::from_meta(m, ego, dense).into_frame(d));
            }
        }
        let pooled = evaluate_all_bins(&vfs, iou_threshold);
        let mut ids: Vec<u32> = vfs.iter().map(|f| f.vehicle).collect();
        ids.sort_unstable();
        ids.dedup();
        let per_vehicle = ids
            .into_iter()
            .map(|k| {
                let mine: Vec<VehicleFrame> =
                    vfs.iter().filter(|f| f.vehicle == k).cloned().collect();
                let r = evaluate_all_bins(&mine, iou_threshold)
                    .into_iter()
                    .find(|(b, _)| *b == Bin::All)
                    .map(|(_, r)| r)
                    .expect("All is always evaluated");
                (k, r)
            })
            .collect();
        out.push(SchemeReport {
            fusion,
            pooled,
            per_vehicle,
        });
    }
    out
}
