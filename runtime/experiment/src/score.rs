//! Turning detections into the paper's numbers: each scheme's map for vehicle k in k's frame
//! (own detections, or the fused global map brought back with k's pose), made and scored by the
//! one per-vehicle rule ([`invs_eval::map`]: valid, in k's region, not k itself, against k's
//! truth, DESIGN.md §8), then AP per vehicle, pooled ("all"), and per bin.

use super::compare::{LocalMap, global_map};
use super::data::TestFrame;
use invs_dataset::VehicleKind;
use invs_eval::{Bin, MapRule, VehicleFrame, VehicleMap, VehicleTruth};
use invs_fusion::{FusedMap, Fuser, Method};
use invs_geometry::{Box3d, Detection, Pose, bev_iou, iou_3d};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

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

/// How many of one body type's objects a detector's own maps cover.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct KindRecall {
    /// Objects the vehicle itself sees (≥ [`invs_dataset::MIN_POINTS_SEEN`] own points), in its
    /// region, over every vehicle and test frame.
    pub objects: u64,
    /// Of them, covered by some box of the map at BEV IoU > [`IOU`] / 3D IoU > [`IOU`].
    pub bev: u64,
    pub three_d: u64,
}

/// model → body type → [`KindRecall`] (results.json's `detector_recall_by_kind`).
pub type RecallByModel = BTreeMap<String, BTreeMap<String, KindRecall>>;

/// A model's [`own_visible_frames`] of `test` against the objects each vehicle itself sees, by
/// body type: the recall every box of the map reaches (what AP's highest recall level can be),
/// so a body type the detector never finds shows apart from one it finds badly.
pub fn recall_by_kind(test: &[TestFrame], frames: &[VehicleFrame]) -> BTreeMap<String, KindRecall> {
    let n = test.len();
    let mut out: BTreeMap<String, KindRecall> = BTreeMap::new();
    for (i, f) in frames.iter().enumerate() {
        let meta = &test[i % n].metas[i / n];
        for (t, o) in f.truth.iter().zip(&meta.objects) {
            if !t.counts {
                continue;
            }
            let r = out.entry(o.kind.name().to_string()).or_default();
            r.objects += 1;
            r.bev += u64::from(f.dets.iter().any(|d| bev_iou(&d.bbox, &t.bbox) > IOU));
            r.three_d += u64::from(f.dets.iter().any(|d| iou_3d(&d.bbox, &t.bbox) > IOU));
        }
    }
    out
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
    /// The same 3D fits per body type of the truth object the cluster lies on (`sedan`, `suv`,
    /// `van`, `truck`), with how often that body type is truth: scenarios differ in their mix.
    #[serde(default)]
    pub by_kind: BTreeMap<String, KindFit>,
}

/// [`FusionDiagnostics`]' 3D fits for one body type.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct KindFit {
    /// Counting truth objects of this type, summed over the test frames (each once a frame).
    pub truth_objects: u64,
    /// Clusters with ≥ 2 members on a truth object of this type.
    pub multi_on_truth: u64,
    /// Share of them whose box has 3D IoU > 0.7: three-stage, mean, max-score.
    pub share_iou3d_07: [f64; 3],
    /// Share where the best member by 3D IoU exceeds 0.7.
    pub share_best_member_3d_07: f64,
}

/// [`FusionDiagnostics`] of `model`'s maps fused with the reported poses.
pub fn fusion_diagnostics(
    test: &[TestFrame],
    model: usize,
    fuser: &mut Fuser,
) -> FusionDiagnostics {
    let mut tally = Tally::default();
    let mut maps = [FusedMap::new(), FusedMap::new(), FusedMap::new()];
    for t in test {
        fuse_each_method(t, model, fuser, &mut maps);
        let truth = Truth::of(t, &mut tally.kinds);
        let members = cluster_members(t, model, &maps[0]);
        tally.d.clusters += members.len() as u64;
        for (c, mem) in members.iter().enumerate() {
            tally.add_cluster(mem, cluster_boxes(&maps, c as u32), &truth);
        }
    }
    tally.finish()
}

/// The methods of [`FusionDiagnostics`]' triples, in their order.
const METHODS: [Method; 3] = [Method::ThreeStage, Method::Mean, Method::MaxScore];

/// `model`'s maps of frame `t` fused by each of [`METHODS`] into `maps`.
fn fuse_each_method(t: &TestFrame, model: usize, fuser: &mut Fuser, maps: &mut [FusedMap; 3]) {
    for (m, map) in METHODS.iter().zip(maps.iter_mut()) {
        fuser.begin();
        for (k, meta) in t.metas.iter().enumerate() {
            fuser.add_vehicle(
                k as u32,
                &meta.reported_world_from_vehicle,
                &t.dets[model][k],
            );
        }
        fuser.finish(*m, map);
    }
}

/// Members per cluster (world frame, reported poses), from the three-stage map's associations.
fn cluster_members(t: &TestFrame, model: usize, three_stage: &FusedMap) -> Vec<Vec<Detection>> {
    use invs_fusion::Assignment;
    let mut members: Vec<Vec<Detection>> = vec![Vec::new(); three_stage.num_clusters()];
    for (k, meta) in t.metas.iter().enumerate() {
        let pose = meta.reported_world_from_vehicle;
        for (n, a) in three_stage.assignments(k).iter().enumerate() {
            if let Assignment::Clustered { cluster, .. } = a {
                let det = t.dets[model][k][n];
                members[*cluster as usize]
                    .push(Detection::new(pose.transform_box(&det.bbox), det.score));
            }
        }
    }
    members
}

/// Cluster `c`'s box under each method (absent when pruned).
fn cluster_boxes(maps: &[FusedMap; 3], c: u32) -> [Option<Box3d>; 3] {
    maps.each_ref().map(|mp| {
        mp.objects()
            .iter()
            .find(|o| o.cluster == c)
            .map(|o| o.detection.bbox)
    })
}

/// A frame's counting truth in the world frame, each object once.
struct Truth(Vec<(u32, Box3d, VehicleKind)>);

impl Truth {
    /// Also counts each object under its body type in `kinds`.
    fn of(t: &TestFrame, kinds: &mut BTreeMap<&'static str, (KindFit, [u64; 4])>) -> Self {
        let mut truth: Vec<(u32, Box3d, VehicleKind)> = Vec::new();
        for m in &t.metas {
            for o in m.objects.iter().filter(|o| !o.seen_by.is_empty()) {
                if !truth.iter().any(|(id, ..)| *id == o.id) {
                    let b = m.world_from_vehicle.transform_box(&o.vehicle_box);
                    truth.push((o.id, b, o.kind));
                    kinds.entry(o.kind.name()).or_default().0.truth_objects += 1;
                }
            }
        }
        Self(truth)
    }

    /// The truth object `b` overlaps most in BEV: that IoU and its body type.
    fn nearest(&self, b: &Box3d) -> Option<(f32, VehicleKind)> {
        self.0
            .iter()
            .map(|(_, g, k)| (bev_iou(b, g), *k))
            .max_by(|a, b| a.0.total_cmp(&b.0))
    }

    fn best_bev(&self, b: &Box3d) -> f32 {
        self.nearest(b).map_or(0.0, |(iou, _)| iou)
    }

    fn best_3d(&self, b: &Box3d) -> f32 {
        self.0
            .iter()
            .map(|(_, g, _)| iou_3d(b, g))
            .fold(0.0f32, f32::max)
    }
}

/// The largest yaw difference (π-aligned, so a box turned round counts as agreeing) of any
/// member from `mem[from]`.
fn yaw_spread_rad(mem: &[Detection], from: usize) -> f64 {
    let y0 = mem[from].bbox.yaw_rad as f64;
    mem.iter()
        .map(|m| {
            let dy = invs_geometry::wrap_angle_rad(m.bbox.yaw_rad as f64 - y0).abs();
            dy.min(std::f64::consts::PI - dy)
        })
        .fold(0.0f64, f64::max)
}

/// The counts and sums behind [`FusionDiagnostics`], cluster by cluster; triples are
/// three-stage, mean, max-score.
#[derive(Default)]
struct Tally {
    /// The plain counts (clusters, single members, clusters on truth).
    d: FusionDiagnostics,
    iou_sum: [f64; 3],
    hit: [u64; 3],
    best_hit: u64,
    spread: u64,
    ms_best: u64,
    hit_agree: [u64; 3],
    hit_disagree: [u64; 3],
    all_scores: Vec<f32>,
    all_ious: Vec<f32>,
    within_sum: f64,
    within_n: u64,
    /// Per body type: the fits being counted, and 3D hits (three-stage, mean, max-score, best
    /// member); the totals over all types are their sums.
    kinds: BTreeMap<&'static str, (KindFit, [u64; 4])>,
}

impl Tally {
    /// One cluster with its members and its box under each method.
    fn add_cluster(&mut self, mem: &[Detection], boxes: [Option<Box3d>; 3], truth: &Truth) {
        if mem.len() < 2 {
            self.d.single_member += mem.len().min(1) as u64;
            return;
        }
        let Some((_, kind)) = boxes[0]
            .and_then(|ts| truth.nearest(&ts))
            .filter(|&(iou, _)| iou > 0.1)
        else {
            return;
        };
        self.d.multi_on_truth += 1;
        let (by_kind, kind_hits) = &mut *self.kinds.entry(kind.name()).or_default();
        by_kind.multi_on_truth += 1;
        let mut hits = [0u64; 3];
        for (i, b) in boxes.iter().enumerate() {
            let iou = b.map_or(0.0, |b| truth.best_bev(&b)) as f64;
            self.iou_sum[i] += iou;
            hits[i] = (iou > 0.7) as u64;
            self.hit[i] += hits[i];
            kind_hits[i] += b.is_some_and(|b| truth.best_3d(&b) > 0.7) as u64;
        }
        kind_hits[3] += mem.iter().any(|m| truth.best_3d(&m.bbox) > 0.7) as u64;
        let ious: Vec<f32> = mem.iter().map(|m| truth.best_bev(&m.bbox)).collect();
        let scores: Vec<f32> = mem.iter().map(|m| m.score).collect();
        if let Some(rho) = spearman(&scores, &ious) {
            self.within_sum += rho;
            self.within_n += 1;
        }
        self.all_scores.extend_from_slice(&scores);
        self.all_ious.extend_from_slice(&ious);
        let best = ious.iter().copied().fold(0.0f32, f32::max);
        self.best_hit += (best > 0.7) as u64;
        let conf = mem
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.score.total_cmp(&b.1.score))
            .map_or(0, |(i, _)| i);
        self.ms_best += (ious[conf] >= best) as u64;
        let disagree = yaw_spread_rad(mem, conf) > 20f64.to_radians();
        self.spread += disagree as u64;
        let acc = if disagree {
            &mut self.hit_disagree
        } else {
            &mut self.hit_agree
        };
        for i in 0..3 {
            acc[i] += hits[i];
        }
    }

    /// The shares and means over the clusters counted.
    fn finish(self) -> FusionDiagnostics {
        let mut d = self.d;
        let n = d.multi_on_truth.max(1) as f64;
        d.mean_iou = self.iou_sum.map(|s| s / n);
        d.share_iou_07 = self.hit.map(|h| h as f64 / n);
        d.share_best_member_07 = self.best_hit as f64 / n;
        d.share_yaw_spread_20deg = self.spread as f64 / n;
        d.share_max_score_is_best = self.ms_best as f64 / n;
        d.yaw_agree = d.multi_on_truth - self.spread;
        let na = d.yaw_agree.max(1) as f64;
        let nd = self.spread.max(1) as f64;
        d.share_iou_07_yaw_agree = self.hit_agree.map(|h| h as f64 / na);
        d.share_iou_07_yaw_disagree = self.hit_disagree.map(|h| h as f64 / nd);
        d.score_iou_spearman = spearman(&self.all_scores, &self.all_ious).unwrap_or(0.0);
        d.score_iou_spearman_within = self.within_sum / self.within_n.max(1) as f64;
        let hit3d = self.kinds.values().fold([0u64; 4], |acc, (_, h)| {
            std::array::from_fn(|i| acc[i] + h[i])
        });
        d.share_iou3d_07 = [hit3d[0], hit3d[1], hit3d[2]].map(|h| h as f64 / n);
        d.share_best_member_3d_07 = hit3d[3] as f64 / n;
        d.by_kind = self
            .kinds
            .into_iter()
            .map(|(name, (mut f, h))| {
                let n = f.multi_on_truth.max(1) as f64;
                f.share_iou3d_07 = [h[0], h[1], h[2]].map(|x| x as f64 / n);
                f.share_best_member_3d_07 = h[3] as f64 / n;
                (name.to_string(), f)
            })
            .collect();
        d
    }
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
    use glam::Vec3;
    use invs_dataset::{ObjectView, VehicleFrameMeta, Viewers};

    fn view(id: u32, kind: VehicleKind, b: Box3d, seen_by: Vec<u32>) -> ObjectView {
        ObjectView {
            id,
            kind,
            vehicle_box: b,
            points: 50,
            points_unoccluded: 100,
            distance_m: b.center_m.x,
            visibility: 0.5,
            seen_by: seen_by.into_iter().collect::<Viewers>(),
        }
    }

    /// Vehicle k's view of frame 0, at the origin, seeing `objects`.
    fn meta(k: u32, objects: &[ObjectView]) -> VehicleFrameMeta {
        VehicleFrameMeta {
            frame: 0,
            vehicle_index: k,
            object_id: 90 + k,
            world_from_vehicle: Pose::IDENTITY,
            reported_world_from_vehicle: Pose::IDENTITY,
            objects: objects.to_vec(),
        }
    }

    /// A truck seen by both vehicles (one two-member cluster, the second member 0.3 m off) and a
    /// sedan seen by one: the truck's cluster is counted for trucks, the sedan only as truth.
    #[test]
    fn fusion_diagnostics_count_fits_by_body_type() {
        let truck = Box3d::new(Vec3::new(20.0, 0.0, 1.5), Vec3::new(9.0, 2.5, 3.0), 0.0);
        let sedan = Box3d::new(Vec3::new(30.0, 8.0, 0.8), Vec3::new(4.6, 1.85, 1.45), 0.0);
        let objects = vec![
            view(1, VehicleKind::Truck, truck, vec![0, 1]),
            view(2, VehicleKind::Sedan, sedan, vec![0]),
        ];
        let mut off = truck;
        off.center_m.x += 0.3;
        let test = vec![TestFrame {
            frame: 0,
            metas: vec![meta(0, &objects), meta(1, &objects)],
            ego: vec![],
            dense: false,
            dets: vec![vec![
                vec![Detection::new(truck, 0.9), Detection::new(sedan, 0.8)],
                vec![Detection::new(off, 0.6)],
            ]],
        }];
        let mut fuser = Fuser::new(&invs_fusion::FusionConfig::default()).unwrap();
        let d = fusion_diagnostics(&test, 0, &mut fuser);
        assert_eq!((d.clusters, d.single_member, d.multi_on_truth), (2, 1, 1));
        let t = &d.by_kind["truck"];
        assert_eq!((t.truth_objects, t.multi_on_truth), (1, 1));
        assert_eq!(t.share_iou3d_07, [1.0; 3]);
        assert_eq!(t.share_best_member_3d_07, 1.0);
        let s = &d.by_kind["sedan"];
        assert_eq!((s.truth_objects, s.multi_on_truth), (1, 0));
        assert_eq!(d.by_kind.len(), 2, "{:?}", d.by_kind);
    }

    /// Two vehicles see a truck and a sedan; vehicle 0's map covers the truck in BEV only (its
    /// box is 1 m too low) and the sedan fully, vehicle 1's has nothing; a van with too few own
    /// points is not counted.
    #[test]
    fn recall_by_kind_counts_the_objects_each_vehicle_sees() {
        let truck = Box3d::new(Vec3::new(20.0, 0.0, 1.5), Vec3::new(7.6, 2.45, 3.3), 0.0);
        let sedan = Box3d::new(Vec3::new(30.0, 8.0, 0.7), Vec3::new(4.6, 1.85, 1.45), 0.0);
        let mut hidden = view(4, VehicleKind::Van, sedan, vec![0]);
        hidden.vehicle_box.center_m.y = -10.0;
        hidden.points = 2;
        let objects = vec![
            view(1, VehicleKind::Truck, truck, vec![0, 1]),
            view(2, VehicleKind::Sedan, sedan, vec![0, 1]),
            hidden,
        ];
        let mut low = truck;
        low.center_m.z -= 1.0;
        let ego = Box3d::new(Vec3::new(-1.0, 0.0, 0.7), Vec3::new(4.6, 1.85, 1.45), 0.0);
        let test = vec![TestFrame {
            frame: 0,
            metas: vec![meta(0, &objects), meta(1, &objects)],
            ego: vec![ego, ego],
            dense: false,
            dets: vec![vec![
                vec![Detection::new(low, 0.9), Detection::new(sedan, 0.8)],
                vec![],
            ]],
        }];
        let region = invs_eval::Region {
            x_m: [0.0, 80.0],
            y_m: [-40.0, 40.0],
        };
        let rule = MapRule::new(region, invs_eval::BoxLimits::default());
        let r = recall_by_kind(&test, &own_visible_frames(&test, 0, &rule));
        let kr = |objects, bev, three_d| KindRecall {
            objects,
            bev,
            three_d,
        };
        assert_eq!(r["truck"], kr(2, 1, 0));
        assert_eq!(r["sedan"], kr(2, 1, 1));
        assert!(!r.contains_key("van"), "{r:?}");
    }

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
