//! Turning detections into the paper's numbers: each scheme's map for vehicle k in k's frame
//! (own detections, or the fused global map brought back with k's pose), cropped to k's
//! detection region, against k's truth (DESIGN.md §8), then AP per vehicle, pooled ("all"),
//! and per bin.

use super::data::TestFrame;
use invs_eval::{Bin, IouKind, VehicleFrame, evaluate_bin};
use invs_fusion::{FusedMap, Fuser, Method};
use invs_geometry::{Box3d, Detection, Pose, bev_iou};
use serde::{Deserialize, Serialize};

/// The paper's overlap threshold.
pub const IOU: f32 = 0.7;
/// A fused box overlapping the evaluating vehicle's own body more than this is that vehicle
/// (seen by the others), not an object for it.
pub const EGO_IOU: f32 = 0.05;

/// A vehicle's detection region in its own frame (inclusive), on box centres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub x_m: [f64; 2],
    pub y_m: [f64; 2],
}

impl Region {
    pub fn contains(&self, b: &Box3d) -> bool {
        let (x, y) = (b.center_m.x as f64, b.center_m.y as f64);
        x >= self.x_m[0] && x <= self.x_m[1] && y >= self.y_m[0] && y <= self.y_m[1]
    }
}

fn keep(d: &Detection, region: &Region, ego: &Box3d) -> bool {
    region.contains(&d.bbox) && bev_iou(ego, &d.bbox) <= EGO_IOU
}

fn vehicle_frame(t: &TestFrame, k: usize, dets: Vec<Detection>) -> VehicleFrame {
    let mut vf = VehicleFrame::from_meta(&t.metas[k], dets);
    vf.dense = t.dense;
    vf
}

/// Vehicle-major frames (all frames of vehicle 0, then 1, …) so each vehicle is a slice.
/// Own maps of `model`.
pub fn own_frames(test: &[TestFrame], model: usize, region: &Region) -> Vec<VehicleFrame> {
    let k_n = test.first().map_or(0, |t| t.metas.len());
    let mut out = Vec::with_capacity(k_n * test.len());
    for k in 0..k_n {
        for t in test {
            let dets = t.dets[model][k]
                .iter()
                .filter(|d| keep(d, region, &t.ego[k]))
                .copied()
                .collect();
            out.push(vehicle_frame(t, k, dets));
        }
    }
    out
}

/// Fused maps of `model`'s detections by `method`, every vehicle reporting `pose(t, k)`, each
/// vehicle's copy brought into its frame with its own reported pose. Vehicle-major.
pub fn fused_frames(
    test: &[TestFrame],
    model: usize,
    method: Method,
    fuser: &mut Fuser,
    pose: impl Fn(&TestFrame, usize) -> Pose,
    region: &Region,
) -> Vec<VehicleFrame> {
    let k_n = test.first().map_or(0, |t| t.metas.len());
    let mut per_vehicle: Vec<Vec<VehicleFrame>> =
        (0..k_n).map(|_| Vec::with_capacity(test.len())).collect();
    let mut map = FusedMap::new();
    for t in test {
        fuser.begin();
        for k in 0..k_n {
            fuser.add_vehicle(k as u32, &pose(t, k), &t.dets[model][k]);
        }
        fuser.finish(method, &mut map);
        for (k, frames) in per_vehicle.iter_mut().enumerate() {
            let vehicle_from_world = pose(t, k).inverse();
            let dets = map
                .objects()
                .iter()
                .map(|o| {
                    Detection::new(
                        vehicle_from_world.transform_box(&o.detection.bbox),
                        o.detection.score,
                    )
                })
                .filter(|d| keep(d, region, &t.ego[k]))
                .collect();
            frames.push(vehicle_frame(t, k, dets));
        }
    }
    per_vehicle.into_iter().flatten().collect()
}

/// AP_BEV and AP_3D (R40, IoU > 0.7) and the counts behind them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ApPair {
    pub bev_r40: Option<f64>,
    #[serde(rename = "3d_r40")]
    pub three_d_r40: Option<f64>,
    pub num_gt: usize,
    pub num_det: usize,
    pub tp_bev: usize,
    pub tp_3d: usize,
}

pub fn ap_pair(frames: &[VehicleFrame], bin: Bin) -> ApPair {
    let b = evaluate_bin(frames, bin, IouKind::Bev, IOU);
    let t = evaluate_bin(frames, bin, IouKind::ThreeD, IOU);
    ApPair {
        bev_r40: b.r40,
        three_d_r40: t.r40,
        num_gt: b.num_gt,
        num_det: b.num_det,
        tp_bev: b.tp,
        tp_3d: t.tp,
    }
}

/// The eight bins of the paper's radar, in its order.
pub const BINS: [Bin; 8] = [
    Bin::Sr,
    Bin::Mr,
    Bin::Lr,
    Bin::No,
    Bin::Po,
    Bin::Lo,
    Bin::Ld,
    Bin::Hd,
];

/// One scheme's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct SchemeScore {
    /// `per_vehicle[k]`.
    pub per_vehicle: Vec<ApPair>,
    pub all: ApPair,
    /// In [`BINS`] order.
    pub bins: Vec<ApPair>,
}

/// Scores vehicle-major `frames` of `k_n` vehicles; `with_bins` adds the eight bins.
pub fn score(frames: &[VehicleFrame], k_n: usize, with_bins: bool) -> SchemeScore {
    let per = frames.len() / k_n.max(1);
    let per_vehicle = (0..k_n)
        .map(|k| ap_pair(&frames[k * per..(k + 1) * per], Bin::All))
        .collect();
    SchemeScore {
        per_vehicle,
        all: ap_pair(frames, Bin::All),
        bins: if with_bins {
            BINS.iter().map(|&b| ap_pair(frames, b)).collect()
        } else {
            Vec::new()
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn region_is_inclusive() {
        let r = Region {
            x_m: [0.0, 80.0],
            y_m: [-40.0, 40.0],
        };
        let b = |x: f32, y: f32| Box3d::new(glam::Vec3::new(x, y, 0.0), glam::Vec3::ONE, 0.0);
        assert!(r.contains(&b(0.0, 40.0)));
        assert!(!r.contains(&b(-0.1, 0.0)));
        assert!(!r.contains(&b(10.0, 40.5)));
    }
}

/// Why the fusion methods differ: over the clusters with ≥ 2 members that lie on a truth
/// object (world frame, BEV IoU > 0.1 with some counting truth box), how well each method's
/// box of that cluster fits the truth, and how much the members disagree in yaw.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FusionDiagnostics {
    pub clusters: u64,
    pub single_member: u64,
    /// Clusters with ≥ 2 members on a truth object.
    pub multi_on_truth: u64,
    /// Mean BEV IoU with the truth of the cluster's box: three-stage, mean, max-score.
    pub mean_iou: [f64; 3],
    /// Share of those clusters whose box has BEV IoU > 0.7: three-stage, mean, max-score.
    pub share_iou_07: [f64; 3],
    /// Share where the best member (by IoU, an oracle) exceeds 0.7.
    pub share_best_member_07: f64,
    /// Share whose members' yaws (π-aligned) spread more than 20°.
    pub share_yaw_spread_20deg: f64,
    /// Share in which the most confident member is also the best-fitting one.
    pub share_max_score_is_best: f64,
    /// Clusters whose members agree in yaw within 20°, and their share with BEV IoU > 0.7:
    /// three-stage, mean, max-score.
    pub yaw_agree: u64,
    pub share_iou_07_yaw_agree: [f64; 3],
    /// The same for the clusters that disagree by more than 20°.
    pub share_iou_07_yaw_disagree: [f64; 3],
}

/// [`FusionDiagnostics`] of `model`'s maps fused with the reported poses.
pub fn fusion_diagnostics(
    test: &[TestFrame],
    model: usize,
    fuser: &mut Fuser,
) -> FusionDiagnostics {
    use invs_fusion::Assignment;
    let mut d = FusionDiagnostics::default();
    let mut maps = [FusedMap::new(), FusedMap::new(), FusedMap::new()];
    let methods = [Method::ThreeStage, Method::Mean, Method::MaxScore];
    let (mut iou_sum, mut hit, mut best_hit, mut spread, mut ms_best) =
        ([0.0f64; 3], [0u64; 3], 0u64, 0u64, 0u64);
    let (mut hit_agree, mut hit_disagree) = ([0u64; 3], [0u64; 3]);
    for t in test {
        let k_n = t.metas.len();
        for (m, map) in methods.iter().zip(maps.iter_mut()) {
            fuser.begin();
            for k in 0..k_n {
                fuser.add_vehicle(
                    k as u32,
                    &t.metas[k].reported_world_from_vehicle,
                    &t.dets[model][k],
                );
            }
            fuser.finish(*m, map);
        }
        // Counting truth in the world frame, each object once.
        let mut truth: Vec<(u32, Box3d)> = Vec::new();
        for m in &t.metas {
            for o in m.objects.iter().filter(|o| !o.seen_by.is_empty()) {
                if !truth.iter().any(|(id, _)| *id == o.id) {
                    truth.push((o.id, m.world_from_vehicle.transform_box(&o.vehicle_box)));
                }
            }
        }
        // Members per cluster (world frame), from the three-stage map's associations.
        let nc = maps[0].num_clusters();
        d.clusters += nc as u64;
        let mut members: Vec<Vec<Detection>> = vec![Vec::new(); nc];
        for k in 0..k_n {
            let pose = t.metas[k].reported_world_from_vehicle;
            for (n, a) in maps[0].assignments(k).iter().enumerate() {
                if let Assignment::Clustered { cluster, .. } = a {
                    let det = t.dets[model][k][n];
                    members[*cluster as usize]
                        .push(Detection::new(pose.transform_box(&det.bbox), det.score));
                }
            }
        }
        let best_truth = |b: &Box3d| {
            truth
                .iter()
                .map(|(_, g)| bev_iou(b, g))
                .fold(0.0f32, f32::max)
        };
        for (c, mem) in members.iter().enumerate() {
            if mem.len() < 2 {
                d.single_member += mem.len().min(1) as u64;
                continue;
            }
            // The cluster's box under each method (absent when pruned).
            let boxes: Vec<Option<Box3d>> = maps
                .iter()
                .map(|mp| {
                    mp.objects()
                        .iter()
                        .find(|o| o.cluster == c as u32)
                        .map(|o| o.detection.bbox)
                })
                .collect();
            let Some(ts) = boxes[0] else { continue };
            if best_truth(&ts) <= 0.1 {
                continue;
            }
            d.multi_on_truth += 1;
            let mut hits = [0u64; 3];
            for (i, b) in boxes.iter().enumerate() {
                let iou = b.map_or(0.0, |b| best_truth(&b)) as f64;
                iou_sum[i] += iou;
                hits[i] = (iou > 0.7) as u64;
                hit[i] += hits[i];
            }
            let ious: Vec<f32> = mem.iter().map(|m| best_truth(&m.bbox)).collect();
            let best = ious.iter().copied().fold(0.0f32, f32::max);
            best_hit += (best > 0.7) as u64;
            let conf = mem
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.score.total_cmp(&b.1.score))
                .map_or(0, |(i, _)| i);
            ms_best += (ious[conf] >= best) as u64;
            let y0 = mem[conf].bbox.yaw_rad as f64;
            let max_dev = mem
                .iter()
                .map(|m| {
                    let dy = invs_geometry::wrap_angle_rad(m.bbox.yaw_rad as f64 - y0).abs();
                    dy.min(std::f64::consts::PI - dy)
                })
                .fold(0.0f64, f64::max);
            let disagree = max_dev > 20f64.to_radians();
            spread += disagree as u64;
            let acc = if disagree {
                &mut hit_disagree
            } else {
                &mut hit_agree
            };
            for i in 0..3 {
                acc[i] += hits[i];
            }
        }
    }
    let n = d.multi_on_truth.max(1) as f64;
    d.mean_iou = iou_sum.map(|s| s / n);
    d.share_iou_07 = hit.map(|h| h as f64 / n);
    d.share_best_member_07 = best_hit as f64 / n;
    d.share_yaw_spread_20deg = spread as f64 / n;
    d.share_max_score_is_best = ms_best as f64 / n;
    d.yaw_agree = d.multi_on_truth - spread;
    let na = d.yaw_agree.max(1) as f64;
    let nd = spread.max(1) as f64;
    d.share_iou_07_yaw_agree = hit_agree.map(|h| h as f64 / na);
    d.share_iou_07_yaw_disagree = hit_disagree.map(|h| h as f64 / nd);
    d
}
