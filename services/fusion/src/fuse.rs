//! Three-stage map fusion (DESIGN.md §6) and the mean / max-score baselines, on reusable
//! buffers so the real-time edge can call it every frame without allocating.
//! Not the `invs-runtime fuse` command (invs-runtime's `commands::fuse`), which calls it offline.

use crate::config::{Association, AverageGate, FusionConfig, ScoreRule};
use crate::dbscan::{Dbscan, NOISE};
use crate::grid::CellGrid;
use glam::Vec3;
use invs_config::{FieldError, Validate};
use invs_geometry::{
    Box3d, BoxError, Detection, Pose, PreparedBox, bev_iou, iou_3d_prepared, wrap_angle_rad,
};
use serde::{Deserialize, Serialize};
use std::f64::consts::{FRAC_PI_2, PI};

/// How the members of one cluster become one global object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Score-weighted least squares (γ = p/Σp), π-aligned weighted circular mean of yaw, score
    /// by [`ScoreRule`] (default q = Σγ·p).
    ThreeStage,
    /// Unweighted mean of centre and size, π-aligned circular mean of yaw, score = max p.
    Mean,
    /// The most confident member as it is.
    MaxScore,
}

impl Method {
    pub const ALL: [Method; 3] = [Method::ThreeStage, Method::Mean, Method::MaxScore];

    pub fn name(self) -> &'static str {
        match self {
            Method::ThreeStage => "three-stage",
            Method::Mean => "mean",
            Method::MaxScore => "max-score",
        }
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Method::ALL
            .into_iter()
            .find(|m| m.name() == s)
            .ok_or_else(|| {
                format!("unknown fusion method '{s}' (expected three-stage, mean or max-score)")
            })
    }
}

/// One vehicle's local object map: objects in its own frame (x fwd, y left, z up, geometric
/// centre) and the pose it reports.
#[derive(Debug, Clone, Copy)]
pub struct VehicleInput<'a> {
    pub vehicle_id: u32,
    pub world_from_vehicle: Pose,
    pub objects: &'a [Detection],
}

/// Why an input object was not fused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    #[error("{0}")]
    Box(BoxError),
    #[error("the sender's pose is NaN or infinite")]
    BadPose,
}

/// What happened to one input object: the association matrices A^[k] in sparse form.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Assignment {
    /// Failed validation.
    Rejected(Rejection),
    /// DBSCAN noise (only with `min_samples > 1`).
    Noise,
    /// Member of DBSCAN cluster `cluster`; `fused` is the index of the global object it became,
    /// `None` when pruning dropped that cluster's box.
    Clustered { cluster: u32, fused: Option<u32> },
}

/// One object of the global map (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FusedObject {
    pub detection: Detection,
    /// The DBSCAN cluster it came from.
    pub cluster: u32,
    /// Local objects in the cluster.
    pub num_members: u32,
    support_start: u32,
    support_len: u32,
}

/// The global map of one frame plus the association of every input object.
#[derive(Debug, Clone, Default)]
pub struct FusedMap {
    objects: Vec<FusedObject>,
    support: Vec<u32>,
    assignments: Vec<Assignment>,
    vehicle_starts: Vec<u32>,
    vehicle_ids: Vec<u32>,
    num_clusters: usize,
}

impl FusedMap {
    pub fn new() -> Self {
        Self::default()
    }

    /// Reserves room for frames of up to `objects` input objects from `vehicles` senders.
    pub fn reserve(&mut self, objects: usize, vehicles: usize) {
        self.objects.reserve(objects);
        self.support.reserve(objects);
        self.assignments.reserve(objects);
        self.vehicle_starts.reserve(vehicles + 1);
        self.vehicle_ids.reserve(vehicles);
    }

    /// Global objects, highest score first.
    pub fn objects(&self) -> &[FusedObject] {
        &self.objects
    }

    /// Ids of the vehicles that contributed to `o` (in input order, each once).
    pub fn support(&self, o: &FusedObject) -> &[u32] {
        let s = o.support_start as usize;
        &self.support[s..s + o.support_len as usize]
    }

    /// Number of DBSCAN clusters (M, the columns of the association matrices), pruned or not.
    pub fn num_clusters(&self) -> usize {
        self.num_clusters
    }

    /// Senders in input order.
    pub fn num_vehicles(&self) -> usize {
        self.vehicle_ids.len()
    }

    pub fn vehicle_id(&self, k: usize) -> u32 {
        self.vehicle_ids[k]
    }

    /// What became of each local object of the `k`-th sender (input order).
    pub fn assignments(&self, k: usize) -> &[Assignment] {
        let (a, b) = (
            self.vehicle_starts[k] as usize,
            self.vehicle_starts[k + 1] as usize,
        );
        &self.assignments[a..b]
    }

    /// The dense association matrix A^[k] (rows: local objects of sender k, columns: clusters),
    /// `true` where the object went into the cluster. Allocates; for offline use.
    pub fn association_matrix(&self, k: usize) -> Vec<Vec<bool>> {
        self.assignments(k)
            .iter()
            .map(|a| {
                let mut row = vec![false; self.num_clusters];
                if let Assignment::Clustered { cluster, .. } = a {
                    row[*cluster as usize] = true;
                }
                row
            })
            .collect()
    }

    fn clear(&mut self) {
        self.objects.clear();
        self.support.clear();
        self.assignments.clear();
        self.vehicle_starts.clear();
        self.vehicle_ids.clear();
        self.num_clusters = 0;
    }
}

/// Counters of one fusion call.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FusionStats {
    pub input_objects: u32,
    pub rejected_non_finite: u32,
    pub rejected_non_positive_size: u32,
    pub rejected_size_too_large: u32,
    pub rejected_out_of_range: u32,
    pub rejected_score: u32,
    pub rejected_bad_pose: u32,
    pub noise: u32,
    pub clusters: u32,
    pub pruned: u32,
    pub output_objects: u32,
}

impl FusionStats {
    /// Adds `s`'s counters to these (totals over frames).
    pub fn add(&mut self, s: &FusionStats) {
        self.input_objects += s.input_objects;
        self.rejected_non_finite += s.rejected_non_finite;
        self.rejected_non_positive_size += s.rejected_non_positive_size;
        self.rejected_size_too_large += s.rejected_size_too_large;
        self.rejected_out_of_range += s.rejected_out_of_range;
        self.rejected_score += s.rejected_score;
        self.rejected_bad_pose += s.rejected_bad_pose;
        self.noise += s.noise;
        self.clusters += s.clusters;
        self.pruned += s.pruned;
        self.output_objects += s.output_objects;
    }

    pub fn rejected(&self) -> u32 {
        self.rejected_non_finite
            + self.rejected_non_positive_size
            + self.rejected_size_too_large
            + self.rejected_out_of_range
            + self.rejected_score
            + self.rejected_bad_pose
    }

    fn count(&mut self, r: Rejection) {
        match r {
            Rejection::BadPose => self.rejected_bad_pose += 1,
            Rejection::Box(BoxError::NonFinite) => self.rejected_non_finite += 1,
            Rejection::Box(BoxError::NonPositiveSize) => self.rejected_non_positive_size += 1,
            Rejection::Box(BoxError::SizeTooLarge) => self.rejected_size_too_large += 1,
            Rejection::Box(BoxError::CenterOutOfRange) => self.rejected_out_of_range += 1,
            Rejection::Box(BoxError::ScoreOutOfRange) => self.rejected_score += 1,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Item {
    /// World-frame detection (centre rounded to f32).
    det: Detection,
    /// World-frame centre in f64: clustering and averaging keep full precision.
    center: [f64; 3],
    vehicle: u32,
    /// Index into the flat assignment list.
    input: u32,
}

/// |wrap(a − b)| folded into [0, π/2]: the heading difference of two undirected boxes.
pub fn axial_heading_diff_rad(a_rad: f64, b_rad: f64) -> f64 {
    let d = wrap_fast(a_rad - b_rad).abs();
    if d > FRAC_PI_2 { PI - d } else { d }
}

/// The association distance² of two world-frame boxes (DESIGN §6): Δx² + Δy² + Δz² + Δl² +
/// Δw² + Δh² + δ², with δ = [`axial_heading_diff_rad`].
pub fn association_distance_sq(a: &Box3d, b: &Box3d) -> f64 {
    let c = |x: Vec3| [x.x as f64, x.y as f64, x.z as f64];
    box7_sq(
        c(a.center_m),
        c(a.size_m),
        a.yaw_rad as f64,
        c(b.center_m),
        c(b.size_m),
        b.yaw_rad as f64,
    )
}

fn box_distance_sq(a: &Item, b: &Item) -> f64 {
    let s = |x: Vec3| [x.x as f64, x.y as f64, x.z as f64];
    box7_sq(
        a.center,
        s(a.det.bbox.size_m),
        a.det.bbox.yaw_rad as f64,
        b.center,
        s(b.det.bbox.size_m),
        b.det.bbox.yaw_rad as f64,
    )
}

#[inline]
fn box7_sq(ca: [f64; 3], sa: [f64; 3], ya: f64, cb: [f64; 3], sb: [f64; 3], yb: f64) -> f64 {
    let mut d2 = 0.0;
    for i in 0..3 {
        d2 += (ca[i] - cb[i]).powi(2) + (sa[i] - sb[i]).powi(2);
    }
    d2 + axial_heading_diff_rad(ya, yb).powi(2)
}

/// Reusable fusion state. Buffers grow to the largest frame seen and are then reused: after
/// warm-up (or [`Fuser::reserve`]) a call does not allocate.
#[derive(Debug, Clone)]
pub struct Fuser {
    eps_m: f64,
    association: Association,
    min_samples: usize,
    prune_iou: f32,
    score_rule: ScoreRule,
    average_min_iou: f32,
    average_gate: AverageGate,
    max_box_size_m: f32,
    max_abs_coord_m: f32,
    dbscan: Dbscan,
    items: Vec<Item>,
    xy: Vec<[f64; 2]>,
    labels: Vec<i32>,
    cluster_starts: Vec<u32>,
    members: Vec<u32>,
    /// The current cluster's member weights (stage 3), parallel to its slice of `members`.
    member_weights: Vec<f64>,
    cand: Vec<Detection>,
    order: Vec<u32>,
    prune_grid: CellGrid,
    /// Each candidate prepared for IoUs (stage 4).
    prepared: Vec<PreparedBox>,
    kept: Vec<bool>,
    fused_of_cluster: Vec<u32>,
    // Per frame, filled by `add_vehicle`.
    assignments: Vec<Assignment>,
    vehicle_starts: Vec<u32>,
    vehicle_ids: Vec<u32>,
    stats: FusionStats,
}

const NOT_KEPT: u32 = u32::MAX;

impl Fuser {
    /// Validates the config (errors name `fusion.<field>`).
    pub fn new(cfg: &FusionConfig) -> Result<Self, FieldError> {
        cfg.validate("fusion")?;
        Ok(Self {
            eps_m: cfg.eps_m,
            association: cfg.association,
            min_samples: cfg.min_samples as usize,
            prune_iou: cfg.prune_iou as f32,
            score_rule: cfg.score_rule,
            average_min_iou: cfg.average_min_iou as f32,
            average_gate: cfg.average_gate,
            max_box_size_m: cfg.max_box_size_m as f32,
            max_abs_coord_m: cfg.max_abs_coord_m as f32,
            dbscan: Dbscan::new(),
            items: Vec::new(),
            xy: Vec::new(),
            labels: Vec::new(),
            cluster_starts: Vec::new(),
            members: Vec::new(),
            member_weights: Vec::new(),
            cand: Vec::new(),
            order: Vec::new(),
            prune_grid: CellGrid::default(),
            prepared: Vec::new(),
            kept: Vec::new(),
            fused_of_cluster: Vec::new(),
            assignments: Vec::new(),
            vehicle_starts: Vec::new(),
            vehicle_ids: Vec::new(),
            stats: FusionStats::default(),
        })
    }

    /// Sizes every buffer for frames of up to `objects` input objects from `vehicles` senders,
    /// so that the real-time loop never allocates (pair with [`FusedMap::reserve`]).
    pub fn reserve(&mut self, objects: usize, vehicles: usize) {
        self.items.reserve(objects);
        self.xy.reserve(objects);
        self.labels.reserve(objects);
        self.cluster_starts.reserve(objects + 2);
        self.members.reserve(objects);
        self.member_weights.reserve(objects);
        self.cand.reserve(objects);
        self.order.reserve(objects);
        self.prune_grid.reserve(objects);
        self.prepared.reserve(objects);
        self.kept.reserve(objects);
        self.fused_of_cluster.reserve(objects);
        self.assignments.reserve(objects);
        self.vehicle_starts.reserve(vehicles + 1);
        self.vehicle_ids.reserve(vehicles);
        self.dbscan.reserve(objects);
    }

    /// Starts a frame.
    pub fn begin(&mut self) {
        self.items.clear();
        self.assignments.clear();
        self.vehicle_starts.clear();
        self.vehicle_starts.push(0);
        self.vehicle_ids.clear();
        self.stats = FusionStats::default();
    }

    /// Adds one sender's local map (objects in its frame): stage 1, F_L→G, with validation.
    pub fn add_vehicle(
        &mut self,
        vehicle_id: u32,
        world_from_vehicle: &Pose,
        objects: &[Detection],
    ) {
        let k = self.vehicle_ids.len() as u32;
        self.vehicle_ids.push(vehicle_id);
        let pose_ok = world_from_vehicle.is_finite()
            && world_from_vehicle.x_m.abs() <= self.max_abs_coord_m as f64
            && world_from_vehicle.y_m.abs() <= self.max_abs_coord_m as f64
            && world_from_vehicle.z_m.abs() <= self.max_abs_coord_m as f64;
        // Once per sender rather than per object (what `Pose::transform_point_f64` computes).
        let (sin_yaw, cos_yaw) = world_from_vehicle.yaw_rad.sin_cos();
        for d in objects {
            self.stats.input_objects += 1;
            let input = self.assignments.len() as u32;
            let verdict = if !pose_ok {
                Err(Rejection::BadPose)
            } else {
                d.validate(self.max_box_size_m, self.max_abs_coord_m)
                    .map_err(Rejection::Box)
                    .and_then(|()| {
                        let c = d.bbox.center_m;
                        let (cx, cy) = (c.x as f64, c.y as f64);
                        let w = [
                            world_from_vehicle.x_m + cos_yaw * cx - sin_yaw * cy,
                            world_from_vehicle.y_m + sin_yaw * cx + cos_yaw * cy,
                            world_from_vehicle.z_m + c.z as f64,
                        ];
                        let lim = self.max_abs_coord_m as f64;
                        if w.iter().all(|v| v.abs() <= lim) {
                            Ok(w)
                        } else {
                            Err(Rejection::Box(BoxError::CenterOutOfRange))
                        }
                    })
            };
            match verdict {
                Err(r) => {
                    self.stats.count(r);
                    self.assignments.push(Assignment::Rejected(r));
                }
                Ok(center) => {
                    let bbox = Box3d {
                        center_m: Vec3::new(center[0] as f32, center[1] as f32, center[2] as f32),
                        size_m: d.bbox.size_m,
                        yaw_rad: wrap_fast(d.bbox.yaw_rad as f64 + world_from_vehicle.yaw_rad)
                            as f32,
                    };
                    self.items.push(Item {
                        det: Detection::new(bbox, d.score),
                        center,
                        vehicle: k,
                        input,
                    });
                    // Placeholder until clustering decides.
                    self.assignments.push(Assignment::Noise);
                }
            }
        }
        self.vehicle_starts.push(self.assignments.len() as u32);
    }

    /// Stages 2–4 on the objects added since [`Fuser::begin`]; writes the global map to `out`.
    /// Each phase works in the fuser's own buffers (sized by [`Fuser::reserve`]): no allocation.
    pub fn finish(&mut self, method: Method, out: &mut FusedMap) -> FusionStats {
        out.clear();
        let nc = self.cluster();
        self.stats.clusters = nc as u32;
        self.group_members(nc);
        self.fuse_clusters(nc, method);
        self.rank_and_prune(nc);
        self.write_map(nc, out);
        out.num_clusters = nc;
        self.stats
    }

    /// Stage 2: DBSCAN into `labels`, returning the cluster count; the grid works on BEV
    /// centres, which no association distance is shorter than.
    fn cluster(&mut self) -> usize {
        self.xy.clear();
        self.xy
            .extend(self.items.iter().map(|it| [it.center[0], it.center[1]]));
        let items = &self.items;
        let eps2 = self.eps_m * self.eps_m;
        match self.association {
            Association::Centre => {
                self.dbscan
                    .run(&self.xy, self.eps_m, self.min_samples, &mut self.labels)
            }
            Association::Box => self.dbscan.run_with(
                &self.xy,
                self.eps_m,
                self.min_samples,
                &mut self.labels,
                |i, j| box_distance_sq(&items[i], &items[j]) <= eps2,
            ),
        }
    }

    /// Groups the members by cluster into `members` (cluster c's slice starts at
    /// `cluster_starts[c]`), keeping input order inside each (a counting sort); counts noise.
    fn group_members(&mut self, nc: usize) {
        self.cluster_starts.clear();
        self.cluster_starts.resize(nc + 1, 0);
        for &l in &self.labels {
            if l != NOISE {
                self.cluster_starts[l as usize + 1] += 1;
            }
        }
        for c in 0..nc {
            self.cluster_starts[c + 1] += self.cluster_starts[c];
        }
        let total = self.cluster_starts[nc] as usize;
        self.members.clear();
        self.members.resize(total, 0);
        // `fused_of_cluster` doubles as the fill cursor per cluster here.
        self.fused_of_cluster.clear();
        self.fused_of_cluster
            .extend_from_slice(&self.cluster_starts[..nc]);
        for (i, &l) in self.labels.iter().enumerate() {
            if l == NOISE {
                self.stats.noise += 1;
                continue;
            }
            let slot = &mut self.fused_of_cluster[l as usize];
            self.members[*slot as usize] = i as u32;
            *slot += 1;
        }
    }

    /// Stage 3: one box per cluster into `cand`.
    fn fuse_clusters(&mut self, nc: usize, method: Method) {
        self.cand.clear();
        for c in 0..nc {
            let m =
                &self.members[self.cluster_starts[c] as usize..self.cluster_starts[c + 1] as usize];
            self.cand.push(fuse_cluster(
                &self.items,
                m,
                &mut self.member_weights,
                method,
                self.score_rule,
                (self.average_gate, self.average_min_iou),
            ));
        }
    }

    /// Stage 4: greedy pruning by score (ties: cluster order = input order) into `kept`.
    fn rank_and_prune(&mut self, nc: usize) {
        self.order.clear();
        self.order.extend(0..nc as u32);
        let cand = &self.cand;
        self.order.sort_unstable_by(|&a, &b| {
            cand[b as usize]
                .score
                .total_cmp(&cand[a as usize].score)
                .then(a.cmp(&b))
        });
        self.prune();
    }

    /// The kept boxes into `out` in score order, with support and associations.
    fn write_map(&mut self, nc: usize, out: &mut FusedMap) {
        self.fused_of_cluster.clear();
        self.fused_of_cluster.resize(nc, NOT_KEPT);
        for &c in &self.order {
            let c = c as usize;
            if !self.kept[c] {
                continue;
            }
            let idx = out.objects.len() as u32;
            self.fused_of_cluster[c] = idx;
            let m =
                &self.members[self.cluster_starts[c] as usize..self.cluster_starts[c + 1] as usize];
            let start = out.support.len();
            for &i in m {
                let id = self.vehicle_ids[self.items[i as usize].vehicle as usize];
                if !out.support[start..].contains(&id) {
                    out.support.push(id);
                }
            }
            out.objects.push(FusedObject {
                detection: self.cand[c],
                cluster: c as u32,
                num_members: m.len() as u32,
                support_start: start as u32,
                support_len: (out.support.len() - start) as u32,
            });
        }
        self.stats.output_objects = out.objects.len() as u32;
        self.stats.pruned = nc as u32 - self.stats.output_objects;

        for (it, &l) in self.items.iter().zip(&self.labels) {
            if l != NOISE {
                let f = self.fused_of_cluster[l as usize];
                self.assignments[it.input as usize] = Assignment::Clustered {
                    cluster: l as u32,
                    fused: (f != NOT_KEPT).then_some(f),
                };
            }
        }
        out.assignments.extend_from_slice(&self.assignments);
        out.vehicle_starts.extend_from_slice(&self.vehicle_starts);
        out.vehicle_ids.extend_from_slice(&self.vehicle_ids);
    }

    /// Greedy suppression in `self.order`: a box is dropped when its 3D IoU with a kept box
    /// exceeds δ. Kept boxes are looked up in a grid of cells two circumradii wide (boxes
    /// further apart cannot overlap), so this is O(n log n) for a map of bounded density.
    fn prune(&mut self) {
        let n = self.cand.len();
        self.kept.clear();
        self.kept.resize(n, false);
        // Each box's corners and circumradius once, not once per pair.
        self.prepared.clear();
        self.prepared
            .extend(self.cand.iter().map(|d| PreparedBox::new(&d.bbox)));
        let r_max = self
            .prepared
            .iter()
            .map(PreparedBox::radius_m)
            .fold(0.0, f64::max);
        // Boxes overlap only if their centres are closer than the sum of their circumradii.
        let reach = (2.0 * r_max).max(1e-3) * (1.0 + 1e-6);
        self.prune_grid.build(
            self.cand
                .iter()
                .map(|d| [d.bbox.center_m.x as f64, d.bbox.center_m.y as f64]),
            reach,
        );
        for &i in &self.order {
            let i = i as usize;
            let b = &self.cand[i].bbox;
            let mut suppressed = false;
            let (kept, prepared, thr) = (&self.kept, &self.prepared, self.prune_iou);
            self.prune_grid
                .for_each_candidate([b.center_m.x as f64, b.center_m.y as f64], |j| {
                    // Footprints whose circumcircles are apart cannot overlap: most kept boxes
                    // in the 2 × 2 cells are, and the IoU's polygon clipping is the cost.
                    if !suppressed
                        && kept[j]
                        && !prepared[i].footprints_apart(&prepared[j])
                        && iou_3d_prepared(&prepared[i], &prepared[j]) > thr
                    {
                        suppressed = true;
                    }
                });
            self.kept[i] = !suppressed;
        }
    }

    /// `begin` + `add_vehicle` for each input + `finish`.
    pub fn fuse(
        &mut self,
        inputs: &[VehicleInput<'_>],
        method: Method,
        out: &mut FusedMap,
    ) -> FusionStats {
        self.begin();
        for v in inputs {
            self.add_vehicle(v.vehicle_id, &v.world_from_vehicle, v.objects);
        }
        self.finish(method, out)
    }
}

/// Allocating convenience: validate `cfg`, fuse one frame.
pub fn fuse_frame(
    inputs: &[VehicleInput<'_>],
    method: Method,
    cfg: &FusionConfig,
) -> Result<(FusedMap, FusionStats), FieldError> {
    let mut f = Fuser::new(cfg)?;
    let mut out = FusedMap::new();
    let stats = f.fuse(inputs, method, &mut out);
    Ok((out, stats))
}

/// [`wrap_angle_rad`] without `fmod` for the common case of angles within (−3π, 3π].
#[inline]
fn wrap_fast(a: f64) -> f64 {
    use std::f64::consts::TAU;
    if a > -PI && a <= PI {
        a
    } else if a > PI && a <= 3.0 * PI {
        a - TAU
    } else if a > -3.0 * PI && a <= -PI {
        a + TAU
    } else {
        wrap_angle_rad(a)
    }
}

/// The most confident member; ties go to the first in input order.
fn most_confident(items: &[Item], members: &[u32]) -> usize {
    let mut best = members[0] as usize;
    for &m in &members[1..] {
        if items[m as usize].det.score > items[best].det.score {
            best = m as usize;
        }
    }
    best
}

/// Weighted circular mean of the members' yaws after turning each by π where it differs from
/// `ref_yaw` by more than π/2 (opposite heading estimates of the same car).
fn aligned_circular_mean(items: &[Item], members: &[u32], weights: &[f64], ref_yaw: f64) -> f64 {
    let (mut s, mut c) = (0.0f64, 0.0f64);
    for (&m, &w) in members.iter().zip(weights) {
        let it = &items[m as usize];
        let mut y = it.det.bbox.yaw_rad as f64;
        if wrap_fast(y - ref_yaw).abs() > FRAC_PI_2 {
            y += PI;
        }
        // f32 trigonometry: the yaws are f32 already, and sinf/cosf cost half of sin/cos.
        let (sy, cy) = (y as f32).sin_cos();
        s += w * sy as f64;
        c += w * cy as f64;
    }
    // All aligned yaws lie within π/2 of the reference, so the resultant only vanishes in the
    // degenerate case of members exactly ±π/2 off with equal weight: fall back to the reference.
    if s.hypot(c) < 1e-12 {
        wrap_angle_rad(ref_yaw)
    } else {
        wrap_angle_rad(s.atan2(c))
    }
}

/// One fused box of a cluster; `weights` is scratch (reused, so no allocation after warm-up).
fn fuse_cluster(
    items: &[Item],
    members: &[u32],
    weights: &mut Vec<f64>,
    method: Method,
    rule: ScoreRule,
    (gate, average_min_iou): (AverageGate, f32),
) -> Detection {
    let best = most_confident(items, members);
    let best_det = items[best].det;
    if method == Method::MaxScore {
        return best_det;
    }
    // Each member's weight, once (the gate's IoU is the costly part). The gate keeps the most
    // confident member itself (IoU 1), so the weights never sum to 0; a three-stage weight is 0
    // exactly when the member is gated out (valid scores are > 0). The noisy-or and agreement
    // scores' products over the members that enter run along: 1 − Π(1 − p), 1 − Π(1 − p·o).
    weights.clear();
    // Prepared only where a second member needs it (most clusters at a busy junction are one
    // vehicle's box).
    let best_prepared = std::cell::OnceCell::new();
    let overlap = |a: &Box3d, b: &Box3d| match gate {
        AverageGate::Bev => bev_iou(a, b),
        AverageGate::ThreeD => iou_3d_prepared(
            &PreparedBox::new(a),
            best_prepared.get_or_init(|| PreparedBox::new(b)),
        ),
    };
    let need_overlap =
        method == Method::ThreeStage && (average_min_iou > 0.0 || rule == ScoreRule::Agreement);
    let (mut miss_noisy_or, mut miss_agreement) = (1.0f64, 1.0f64);
    for &m in members {
        let it = &items[m as usize];
        let o = if !need_overlap || m as usize == best {
            1.0
        } else {
            overlap(&it.det.bbox, &best_det.bbox)
        };
        let w = match method {
            Method::ThreeStage if average_min_iou <= 0.0 || o >= average_min_iou => {
                it.det.score as f64
            }
            Method::ThreeStage => 0.0,
            _ => 1.0,
        };
        if method == Method::ThreeStage && w > 0.0 {
            miss_noisy_or *= 1.0 - w;
            miss_agreement *= 1.0 - w * o as f64;
        }
        weights.push(w);
    }
    let weights = &weights[..];
    let wsum: f64 = weights.iter().sum();
    let (mut ctr, mut size) = ([0.0f64; 3], [0.0f64; 3]);
    for (&m, &w) in members.iter().zip(weights) {
        let it = &items[m as usize];
        let g = w / wsum;
        for k in 0..3 {
            ctr[k] += g * it.center[k];
            size[k] += g * it.det.bbox.size_m[k] as f64;
        }
    }
    let yaw = aligned_circular_mean(items, members, weights, best_det.bbox.yaw_rad as f64);
    let score = match method {
        Method::ThreeStage => match rule {
            // q = Σγ·p over the members that entered the average.
            ScoreRule::WeightedMean => {
                members
                    .iter()
                    .zip(weights)
                    .map(|(&m, &w)| w * items[m as usize].det.score as f64)
                    .sum::<f64>()
                    / wsum
            }
            ScoreRule::Max => best_det.score as f64,
            ScoreRule::NoisyOr => 1.0 - miss_noisy_or,
            ScoreRule::Agreement => 1.0 - miss_agreement,
        },
        _ => best_det.score as f64,
    };
    Detection::new(
        Box3d {
            center_m: Vec3::new(ctr[0] as f32, ctr[1] as f32, ctr[2] as f32),
            size_m: Vec3::new(size[0] as f32, size[1] as f32, size[2] as f32),
            yaw_rad: yaw as f32,
        },
        score as f32,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_geometry::iou_3d;
    use proptest::prelude::*;

    /// Greedy suppression over every pair: the oracle of [`Fuser::prune`]'s grid and its
    /// circumcircle pre-test.
    fn prune_brute_force(cand: &[Detection], order: &[u32], thr: f32) -> Vec<bool> {
        let mut kept = vec![false; cand.len()];
        for &i in order {
            let i = i as usize;
            kept[i] =
                !(0..cand.len()).any(|j| kept[j] && iou_3d(&cand[i].bbox, &cand[j].bbox) > thr);
        }
        kept
    }

    proptest! {
        #[test]
        fn pruning_equals_brute_force(
            boxes in prop::collection::vec(
                (0.0f32..30.0, 0.0f32..30.0, -0.5f32..0.5, 0.5f32..14.0, 0.5f32..3.0,
                 1.0f32..4.0, -3.1f32..3.1, 0.05f32..1.0, 0u32..3),
                0..80,
            ),
            prune_iou in prop::sample::select(vec![0.0, 0.1, 0.5]),
        ) {
            // Sizes from a car to a bus, in a 30 m square, so boxes of every size overlap.
            let mut lists = vec![Vec::new(); 3];
            for &(x, y, z, l, w, h, yaw, score, k) in &boxes {
                lists[k as usize].push(Detection::new(
                    Box3d::new(Vec3::new(x, y, z), Vec3::new(l, w, h), yaw),
                    score,
                ));
            }
            let cfg = FusionConfig { prune_iou, ..FusionConfig::default() };
            let mut f = Fuser::new(&cfg).unwrap();
            let inputs: Vec<VehicleInput<'_>> = lists
                .iter()
                .enumerate()
                .map(|(k, l)| VehicleInput {
                    vehicle_id: k as u32,
                    world_from_vehicle: Pose::new(0.0, 0.0, 0.0, 0.0),
                    objects: l,
                })
                .collect();
            let mut out = FusedMap::new();
            f.fuse(&inputs, Method::ThreeStage, &mut out);
            prop_assert_eq!(&f.kept, &prune_brute_force(&f.cand, &f.order, prune_iou as f32));
        }
    }
}
