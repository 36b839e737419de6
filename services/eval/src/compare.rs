//! Offline comparison of map-fusion schemes on simulator truth: each vehicle's map under no
//! fusion or one of the fusion methods, scored per vehicle and pooled ("all vehicles") in every
//! bin. The `fuse --sim` command writes the same maps to disk.

use crate::bins::{Bin, BinReport, VehicleFrame, evaluate_all_bins};
use crate::dataset::spread_density;
use crate::synthetic::NoiseModel;
use invs_fusion::{FusedMap, Fuser, FusionStats, Method};
use invs_geometry::{Box3d, Detection, Pose};
use invs_sim::truth::VehicleFrameMeta;

/// What map a vehicle ends up with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scheme {
    /// Its own detections only.
    NoFusion,
    /// The global map of this fusion method, in its frame.
    Fusion(Method),
}

impl Scheme {
    pub const ALL: [Scheme; 4] = [
        Scheme::NoFusion,
        Scheme::Fusion(Method::Mean),
        Scheme::Fusion(Method::MaxScore),
        Scheme::Fusion(Method::ThreeStage),
    ];

    pub fn name(self) -> &'static str {
        match self {
            Scheme::NoFusion => "none",
            Scheme::Fusion(m) => m.name(),
        }
    }
}

/// A vehicle's detection region in its own frame (centre inside = relevant to it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub x_m: [f32; 2],
    pub y_m: [f32; 2],
}

impl Region {
    pub fn contains(&self, b: &Box3d) -> bool {
        let c = b.center_m;
        c.x >= self.x_m[0] && c.x <= self.x_m[1] && c.y >= self.y_m[0] && c.y <= self.y_m[1]
    }
}

/// One sender's local map.
#[derive(Debug, Clone, Copy)]
pub struct LocalMap<'a> {
    pub vehicle_id: u32,
    /// The pose it reports (`world_from_vehicle`, with GPS noise if configured).
    pub reported_world_from_vehicle: Pose,
    pub objects: &'a [Detection],
}

/// The map every vehicle ends up with, in its own frame: its own objects, or the global map
/// brought back with its reported pose and cut to its region; with the fusion's counters.
pub fn vehicle_maps(
    scheme: Scheme,
    locals: &[LocalMap<'_>],
    fuser: &mut Fuser,
    map: &mut FusedMap,
    region: &Region,
) -> (Vec<Vec<Detection>>, Option<FusionStats>) {
    match scheme {
        Scheme::NoFusion => (locals.iter().map(|l| l.objects.to_vec()).collect(), None),
        Scheme::Fusion(method) => {
            fuser.begin();
            for l in locals {
                fuser.add_vehicle(l.vehicle_id, &l.reported_world_from_vehicle, l.objects);
            }
            let stats = fuser.finish(method, map);
            let maps = locals
                .iter()
                .map(|l| {
                    let vehicle_from_world = l.reported_world_from_vehicle.inverse();
                    map.objects()
                        .iter()
                        .map(|o| {
                            Detection::new(
                                vehicle_from_world.transform_box(&o.detection.bbox),
                                o.detection.score,
                            )
                        })
                        .filter(|d| region.contains(&d.bbox))
                        .collect()
                })
                .collect();
            (maps, Some(stats))
        }
    }
}

/// Per-scheme results: the pooled bins, and the `All` bin of each vehicle.
#[derive(Debug, Clone)]
pub struct SchemeReport {
    pub scheme: Scheme,
    pub pooled: Vec<(Bin, BinReport)>,
    pub per_vehicle: Vec<(u32, BinReport)>,
}

/// Runs every scheme over `frames` (per frame, the metadata of every vehicle) with local maps
/// drawn from the noise model (TEST DATA).
pub fn compare_with_noise_model(
    frames: &[Vec<VehicleFrameMeta>],
    noise: &NoiseModel,
    fuser: &mut Fuser,
    region: &Region,
    iou_threshold: f32,
) -> Vec<SchemeReport> {
    let mut map = FusedMap::new();
    let mut out = Vec::new();
    for scheme in Scheme::ALL {
        let mut vfs: Vec<VehicleFrame> = Vec::new();
        for metas in frames {
            let dets: Vec<Vec<Detection>> = metas
                .iter()
                .map(|m| noise.detect(m, region.x_m, region.y_m))
                .collect();
            let locals: Vec<LocalMap<'_>> = metas
                .iter()
                .zip(&dets)
                .map(|(m, d)| LocalMap {
                    vehicle_id: m.vehicle_index,
                    reported_world_from_vehicle: m.reported_world_from_vehicle,
                    objects: d,
                })
                .collect();
            let (maps, _) = vehicle_maps(scheme, &locals, fuser, &mut map, region);
            for (m, d) in metas.iter().zip(maps) {
                vfs.push(VehicleFrame::from_meta(m, d));
            }
        }
        spread_density(&mut vfs);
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
            scheme,
            pooled,
            per_vehicle,
        });
    }
    out
}
