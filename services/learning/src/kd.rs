//! Knowledge-distillation labels (paper Alg. 3): what vehicle k trains on when no human labels
//! exist.
//!
//! - Teacher-student ("perfect FL"): a teacher that knows the truth labels the objects vehicle k
//!   could see ([`teacher_labels`] from the simulator's per-vehicle truth, or
//!   [`teacher_labels_world`] from world-frame truth boxes, e.g. connected vehicles reporting
//!   their own pose, counted against k's own cloud).
//! - Ensemble distillation (EDFL): the fused global map brought into k's frame, kept where k's
//!   own cloud has more than `min_points` points inside the box grown by `margin_m`
//!   ([`edfl_labels`]).

use invs_geometry::{Box3d, Detection, Pose};
use serde::{Deserialize, Serialize};

/// Which truth objects the perfect-FL teacher labels for vehicle k.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TeacherScope {
    /// Objects with ≥ `teacher_min_points` points in vehicle k's own cloud.
    #[default]
    Own,
    /// Objects with ≥ `teacher_min_points` points in the cloud of any intelligent vehicle.
    Fleet,
}

/// Vehicle k's detection region in its own frame (inclusive ranges), tested on box centres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectionRegion {
    pub x_m: [f32; 2],
    pub y_m: [f32; 2],
}

impl Default for DetectionRegion {
    fn default() -> Self {
        Self {
            x_m: [0.0, 80.0],
            y_m: [-40.0, 40.0],
        }
    }
}

impl DetectionRegion {
    pub fn contains(&self, b: &Box3d) -> bool {
        let c = b.center_m;
        c.x >= self.x_m[0] && c.x <= self.x_m[1] && c.y >= self.y_m[0] && c.y <= self.y_m[1]
    }
}

/// EDFL label parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdflParams {
    /// Keep a box when strictly more than this many points lie inside it (grown).
    pub min_points: u32,
    /// Growth of the box on every side for the point count (m).
    pub margin_m: f32,
    pub region: DetectionRegion,
    /// Global-map boxes scoring less are dropped (background for k).
    pub min_score: f32,
    /// Boxes scoring in [`min_score`, this) are uncertain (see `ignore_uncertain`).
    pub confident_score: f32,
    /// Uncertain boxes, and boxes with too few (but some) of k's points, go to the ignore
    /// list instead of being labels or background.
    pub ignore_uncertain: bool,
}

impl Default for EdflParams {
    fn default() -> Self {
        Self {
            min_points: 5,
            margin_m: 0.2,
            region: DetectionRegion::default(),
            min_score: 0.3,
            confident_score: 0.3,
            ignore_uncertain: false,
        }
    }
}

/// Perfect-FL teacher parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeacherParams {
    pub scope: TeacherScope,
    /// Keep an object with at least this many points.
    pub min_points: u32,
    pub region: DetectionRegion,
    /// Objects in the region with fewer than `min_points` own points but at least one go to
    /// the ignore list instead of being background.
    pub ignore_few_points: bool,
}

impl Default for TeacherParams {
    fn default() -> Self {
        Self {
            scope: TeacherScope::Own,
            min_points: 5,
            region: DetectionRegion::default(),
            ignore_few_points: false,
        }
    }
}

/// What happened to the candidate boxes of one label call.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LabelStats {
    pub candidates: u32,
    pub kept: u32,
    /// Scoring under the label threshold (EDFL).
    pub low_score: u32,
    pub outside_region: u32,
    pub too_few_points: u32,
    /// Sent to the ignore list (uncertain score, or too few points with the ignore rule on).
    pub ignored: u32,
    /// Non-finite or non-positive boxes, skipped.
    pub invalid: u32,
}

/// A box prepared for many point-in-box tests: trig and the BEV culling radius computed once.
#[derive(Debug, Clone, Copy)]
pub struct PointCounter {
    cx: f32,
    cy: f32,
    cz: f32,
    cos: f32,
    sin: f32,
    half_l: f32,
    half_w: f32,
    half_h: f32,
    radius_sq: f32,
}

impl PointCounter {
    /// `b` grown by `margin_m` on every side.
    pub fn new(b: &Box3d, margin_m: f32) -> Self {
        let half_l = 0.5 * b.size_m.x + margin_m;
        let half_w = 0.5 * b.size_m.y + margin_m;
        let (sin, cos) = b.yaw_rad.sin_cos();
        Self {
            cx: b.center_m.x,
            cy: b.center_m.y,
            cz: b.center_m.z,
            cos,
            sin,
            half_l,
            half_w,
            half_h: 0.5 * b.size_m.z + margin_m,
            radius_sq: half_l * half_l + half_w * half_w,
        }
    }

    #[inline]
    pub fn contains(&self, p: &[f32; 4]) -> bool {
        let dx = p[0] - self.cx;
        let dy = p[1] - self.cy;
        // Cheap BEV circle first: most points of a cloud are far from any one box.
        if dx * dx + dy * dy > self.radius_sq || (p[2] - self.cz).abs() > self.half_h {
            return false;
        }
        let lx = self.cos * dx + self.sin * dy;
        let ly = -self.sin * dx + self.cos * dy;
        lx.abs() <= self.half_l && ly.abs() <= self.half_w
    }

    /// Points inside, counting stops at `stop_at` (pass `u32::MAX` for the full count).
    pub fn count(&self, points: &[[f32; 4]], stop_at: u32) -> u32 {
        let mut n = 0;
        for p in points {
            if self.contains(p) {
                n += 1;
                if n >= stop_at {
                    break;
                }
            }
        }
        n
    }
}

fn box_is_usable(b: &Box3d) -> bool {
    let v = [
        b.center_m.x,
        b.center_m.y,
        b.center_m.z,
        b.size_m.x,
        b.size_m.y,
        b.size_m.z,
        b.yaw_rad,
    ];
    v.iter().all(|x| x.is_finite()) && b.size_m.min_element() > 0.0
}

/// EDFL labels for vehicle k: each global-map box (world frame) scoring at least `min_score`
/// is brought into k's frame with `world_from_vehicle.inverse()` and kept when its centre lies
/// in k's detection region and k's own cloud (`points`, k's frame, x y z intensity) has more
/// than `min_points` points inside the box grown by `margin_m`. The fused score is kept.
/// Appends labels to `out`; with `ignore_uncertain`, the boxes of the uncertain band and those
/// with too few (but some) of k's points to `ignore`.
pub fn edfl_labels(
    global_map: &[Detection],
    world_from_vehicle: &Pose,
    points: &[[f32; 4]],
    p: &EdflParams,
    out: &mut Vec<Detection>,
    ignore: &mut Vec<Box3d>,
) -> LabelStats {
    let vehicle_from_world = world_from_vehicle.inverse();
    let mut s = LabelStats::default();
    for d in global_map {
        s.candidates += 1;
        // NaN scores fail this test too: a box of unknown confidence is no label.
        if d.score.is_nan() || d.score < p.min_score {
            s.low_score += 1;
            continue;
        }
        if !box_is_usable(&d.bbox) {
            s.invalid += 1;
            continue;
        }
        let b = vehicle_from_world.transform_box(&d.bbox);
        // The pose comes with the cloud: a non-finite one makes a usable world box unusable.
        if !box_is_usable(&b) {
            s.invalid += 1;
            continue;
        }
        if !p.region.contains(&b) {
            s.outside_region += 1;
            continue;
        }
        let need = p.min_points.saturating_add(1);
        let n = PointCounter::new(&b, p.margin_m).count(points, need);
        if n < need {
            s.too_few_points += 1;
            if p.ignore_uncertain && n > 0 {
                s.ignored += 1;
                ignore.push(b);
            }
            continue;
        }
        if p.ignore_uncertain && d.score < p.confident_score {
            s.ignored += 1;
            ignore.push(b);
            continue;
        }
        s.kept += 1;
        out.push(Detection::new(b, d.score));
    }
    s
}

/// One truth object as vehicle k sees it (e.g. from the simulator's `ObjectView`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthView {
    /// The object's box in vehicle k's frame.
    pub vehicle_box: Box3d,
    /// Points of k's own cloud on the object.
    pub own_points: u32,
    /// Some intelligent vehicle of the fleet sees it (the simulator's `seen_by` is non-empty).
    pub fleet_seen: bool,
}

/// Perfect-FL labels from per-vehicle truth: objects in the detection region with at least
/// `min_points` own points (scope `own`), or also those some other intelligent vehicle sees
/// (scope `fleet`). Score 1 (the teacher is certain). Appends to `out`; with
/// `ignore_few_points`, the objects with too few (but some) own points to `ignore`.
pub fn teacher_labels(
    truth: impl IntoIterator<Item = TruthView>,
    p: &TeacherParams,
    out: &mut Vec<Detection>,
    ignore: &mut Vec<Box3d>,
) -> LabelStats {
    let mut s = LabelStats::default();
    for t in truth {
        s.candidates += 1;
        if !box_is_usable(&t.vehicle_box) {
            s.invalid += 1;
            continue;
        }
        if !p.region.contains(&t.vehicle_box) {
            s.outside_region += 1;
            continue;
        }
        let visible =
            t.own_points >= p.min_points || (p.scope == TeacherScope::Fleet && t.fleet_seen);
        if !visible {
            s.too_few_points += 1;
            if p.ignore_few_points && t.own_points > 0 {
                s.ignored += 1;
                ignore.push(t.vehicle_box);
            }
            continue;
        }
        s.kept += 1;
        out.push(Detection::new(t.vehicle_box, 1.0));
    }
    s
}

/// Perfect-FL labels from world-frame truth boxes (e.g. connected vehicles reporting their
/// pose): brought into k's frame, kept in the region with at least `min_points` points of k's
/// own cloud inside the box grown by `margin_m`. Score 1. Appends to `out`.
pub fn teacher_labels_world(
    world_boxes: &[Box3d],
    world_from_vehicle: &Pose,
    points: &[[f32; 4]],
    min_points: u32,
    margin_m: f32,
    region: &DetectionRegion,
    out: &mut Vec<Detection>,
) -> LabelStats {
    let vehicle_from_world = world_from_vehicle.inverse();
    let mut s = LabelStats::default();
    for wb in world_boxes {
        s.candidates += 1;
        if !box_is_usable(wb) {
            s.invalid += 1;
            continue;
        }
        let b = vehicle_from_world.transform_box(wb);
        if !region.contains(&b) {
            s.outside_region += 1;
            continue;
        }
        if PointCounter::new(&b, margin_m).count(points, min_points) < min_points {
            s.too_few_points += 1;
            continue;
        }
        s.kept += 1;
        out.push(Detection::new(b, 1.0));
    }
    s
}
