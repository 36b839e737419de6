//! Turning detections into the paper's numbers: each scheme's map for vehicle k in k's frame
//! (own detections, or the fused global map brought back with k's pose), made and scored by the
//! one per-vehicle rule ([`invs_eval::map`]: valid, in k's region, not k itself, against k's
//! truth, DESIGN.md §8), then AP per vehicle, pooled ("all"), and per bin.

use super::compare::{LocalMap, global_map};
use super::data::TestFrame;
use invs_eval::{Bin, MapRule, VehicleFrame, VehicleMap, VehicleTruth};
use invs_fusion::{FusedMap, Fuser, Method};
use invs_geometry::{Box3d, Detection, Pose, bev_iou, iou_3d};
use serde::{Deserialize, Serialize};

pub use invs_eval::ApPair;

/// The paper's overlap threshold.
pub const IOU: f32 = 0.7;

/// Vehicle k's truth in test frame `t`.
fn vehicle_truth(t: &TestFrame, k: usize) -> VehicleTruth {
    VehicleTruth::from_meta(&t.metas[k], t.ego[k], t.dense)
}

/// Vehicle-major frames (all frames of vehicle 0, then 1, …) so each vehicle is a slice.
/// Own maps of `model`, under `rule`.
pub fn own_frames(test: &[TestFrame], model: usize, rule: &MapRule) -> Vec<VehicleFrame> {
    let k_n = test.first().map_or(0, |t| t.metas.len());
    let mut out = Vec::with_capacity(k_n * test.len());
    for k in 0..k_n {
        for t in test {
            let own = VehicleMap::Own(&t.dets[model][k]);
            out.push(rule.vehicle_frame(&vehicle_truth(t, k), own));
        }
    }
    out
}

/// [`own_frames`] against the objects the vehicle itself sees (≥
/// [`invs_dataset::MIN_POINTS_SEEN`] own points): the detector alone, as `train --eval-only`
/// scores it, apart from what the fleet could add.
pub fn own_visible_frames(test: &[TestFrame], model: usize, rule: &MapRule) -> Vec<VehicleFrame> {
    let mut frames = own_frames(test, model, rule);
    let n = test.len();
    for (i, f) in frames.iter_mut().enumerate() {
        let meta = &test[i % n].metas[i / n];
        for (t, o) in f.truth.iter_mut().zip(&meta.objects) {
            t.counts &= o.points >= invs_dataset::MIN_POINTS_SEEN;
        }
    }
    frames
}

/// Fused maps of `model`'s detections by `method`, every vehicle reporting `pose(t, k)`, each
/// vehicle's copy brought into its frame with its own reported pose, under `rule`.
/// Vehicle-major.
pub fn fused_frames(
    test: &[TestFrame],
    model: usize,
    method: Method,
    fuser: &mut Fuser,
    pose: impl Fn(&TestFrame, usize) -> Pose,
    rule: &MapRule,
) -> Vec<VehicleFrame> {
    let k_n = test.first().map_or(0, |t| t.metas.len());
    let mut per_vehicle: Vec<Vec<VehicleFrame>> =
        (0..k_n).map(|_| Vec::with_capacity(test.len())).collect();
    let mut map = FusedMap::new();
    for t in test {
        let poses: Vec<Pose> = (0..k_n).map(|k| pose(t, k)).collect();
        let locals: Vec<LocalMap<'_>> = (0..k_n)
            .map(|k| LocalMap {
                vehicle_id: k as u32,
                reported_world_from_vehicle: poses[k],
                objects: &t.dets[model][k],
            })
            .collect();
        let (world_objects, _) = global_map(method, &locals, fuser, &mut map);
        for (k, frames) in per_vehicle.iter_mut().enumerate() {
            let global = VehicleMap::Global {
                world_objects: &world_objects,
                reported_world_from_vehicle: &poses[k],
            };
            frames.push(rule.vehicle_frame(&vehicle_truth(t, k), global));
        }
    }
    per_vehicle.into_iter().flatten().collect()
}

pub fn ap_pair(frames: &[VehicleFrame], bin: Bin) -> ApPair {
    ApPair::of(frames, bin, IOU)
}

/// One scheme's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct SchemeScore {
    /// `per_vehicle[k]`.
    pub per_vehicle: Vec<ApPair>,
    pub all: ApPair,
    /// In [`Bin::BREAKDOWN`] order.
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
            Bin::BREAKDOWN.iter().map(|&b| ap_pair(frames, b)).collect()
        } else {
            Vec::new()
        },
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
    /// Spearman's ρ between a member's score and its BEV IoU with the truth, over all members
    /// of those clusters: whether a higher score means a better box (what the score-weighted
    /// average assumes).
    #[serde(default)]
    pub score_iou_spearman: f64,
    /// The same within each cluster, averaged over the clusters whose scores and IoUs are not
    /// all tied.
    #[serde(default)]
    pub score_iou_spearman_within: f64,
    /// Share of those clusters whose box has 3D IoU > 0.7 with the truth: three-stage, mean,
    /// max-score (BEV fits do not see a wrong ground level or height).
    #[serde(default)]
    pub share_iou3d_07: [f64; 3],
    /// Share where the best member by 3D IoU exceeds 0.7.
    #[serde(default)]
    pub share_best_member_3d_07: f64,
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
    let (mut hit3d, mut best_hit3d) = ([0u64; 3], 0u64);
    let (mut all_scores, mut all_ious) = (Vec::new(), Vec::new());
    let (mut within_sum, mut within_n) = (0.0f64, 0u64);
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
        let best_truth_3d = |b: &Box3d| {
            truth
                .iter()
                .map(|(_, g)| iou_3d(b, g))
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
                hit3d[i] += b.is_some_and(|b| best_truth_3d(&b) > 0.7) as u64;
            }
            best_hit3d += mem.iter().any(|m| best_truth_3d(&m.bbox) > 0.7) as u64;
            let ious: Vec<f32> = mem.iter().map(|m| best_truth(&m.bbox)).collect();
            let scores: Vec<f32> = mem.iter().map(|m| m.score).collect();
            if let Some(rho) = spearman(&scores, &ious) {
                within_sum += rho;
                within_n += 1;
            }
            all_scores.extend_from_slice(&scores);
            all_ious.extend_from_slice(&ious);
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
    d.score_iou_spearman = spearman(&all_scores, &all_ious).unwrap_or(0.0);
    d.score_iou_spearman_within = within_sum / within_n.max(1) as f64;
    d.share_iou3d_07 = hit3d.map(|h| h as f64 / n);
    d.share_best_member_3d_07 = best_hit3d as f64 / n;
    d
}

/// Ranks of `v` from 1, ties sharing their mean rank.
fn ranks(v: &[f32]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let mean_rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = mean_rank;
        }
        i = j + 1;
    }
    r
}

/// Spearman's ρ (Pearson's r of the ranks); `None` when either side is constant.
fn spearman(a: &[f32], b: &[f32]) -> Option<f64> {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    (saa > 0.0 && sbb > 0.0).then(|| sab / (saa * sbb).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_matches_hand_computed_values() {
        // Monotone → 1, reversed → −1, constant → undefined.
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[0.1, 0.5, 0.9]), Some(1.0));
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[0.9, 0.5, 0.1]), Some(-1.0));
        assert_eq!(spearman(&[1.0, 1.0], &[0.1, 0.2]), None);
        // Ties: ranks a = [1.5, 1.5, 3], b = [1, 2, 3] → r = 1.5 / √3.
        let rho = spearman(&[0.5, 0.5, 0.9], &[0.1, 0.2, 0.3]).unwrap();
        assert!((rho - 0.866_025_403_8).abs() < 1e-9, "{rho}");
        assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), vec![3.5, 1.0, 3.5, 2.0]);
    }
}
