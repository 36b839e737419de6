//! The road layout's shape, which the configuration's checks and the map both need: the kind
//! of junction, its arms, where the junctions of a grid stand and which arms join them, the
//! intelligent vehicles' spawn points, an entry lane's length and how many vehicles the lanes
//! hold; the map (segments, routes, conflicts, buildings: `map.rs`) is built from these.
//! Not the export's folder layout (invs-dataset's `layout`).

use crate::shapes::{MAX_LENGTH_M, MAX_WIDTH_M, rects_overlap};
use glam::Vec2;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::f32::consts::FRAC_PI_2;

/// Most intelligent vehicles any layout holds (a large grid's spawn points).
pub const MAX_INTELLIGENT_VEHICLES: u32 = 1024;

/// Radius added to the road's half width to get the junction's half size (corner rounding).
pub const CORNER_RADIUS_M: f32 = 5.0;

/// Road layout of a scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// Four-way junction (arms west, south, east, north).
    #[default]
    Crossroad,
    /// Three-way junction: the north arm is missing.
    Tjunction,
    /// Four-way junctions in `grid_rows` × `grid_cols`, `block_m` apart, joined by roads;
    /// the outer arms lead off the map.
    Grid,
}

/// Where an intelligent vehicle starts: junction, arm, lane, distance of its front before the
/// stop line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpawnPoint {
    pub junction: u16,
    pub arm: u8,
    pub lane: u8,
    pub before_stop_m: f32,
}

/// The starting places of the intelligent vehicles (vehicle k takes point k): the single
/// junctions' fixed lists, or a grid's points spread over all its junctions.
pub fn spawn_points(g: &JunctionGrid) -> Vec<SpawnPoint> {
    match g.layout {
        Layout::Crossroad | Layout::Tjunction => junction_spawn_points(g.layout, g.lanes),
        Layout::Grid => grid_spawn_points(g),
    }
}

/// The fixed starting places on a single junction.
fn junction_spawn_points(layout: Layout, lanes: u32) -> Vec<SpawnPoint> {
    let raw: &[(u8, u8, f32)] = match layout {
        Layout::Crossroad => &[
            (0, 0, 30.0),
            (2, 1, 45.0),
            (1, 0, 60.0),
            (3, 1, 25.0),
            (0, 1, 75.0),
            (2, 0, 18.0),
            (1, 1, 35.0),
            (3, 0, 55.0),
            // 8..16 (issue 14, scaling to K = 16): a second vehicle on every lane, behind or
            // ahead of the first one by ≥ 15 m on the same arm whatever the lane count, so
            // the first eight (and every result made with them) are unchanged.
            (0, 1, 50.0),
            (2, 0, 70.0),
            (1, 0, 85.0),
            (3, 1, 40.0),
            (0, 0, 90.0),
            (2, 1, 95.0),
            (1, 1, 10.0),
            (3, 0, 80.0),
        ],
        Layout::Tjunction => &[
            (0, 0, 30.0),
            (2, 1, 40.0),
            (1, 0, 25.0),
            (0, 1, 62.0),
            (2, 0, 55.0),
            (1, 1, 48.0),
        ],
        Layout::Grid => &[],
    };
    let lanes = lanes.max(1) as u8;
    raw.iter()
        .map(|&(arm, lane, d)| SpawnPoint {
            junction: 0,
            arm,
            lane: lane % lanes,
            before_stop_m: d,
        })
        .collect()
}

/// The arms a layout has (0 west, 1 south, 2 east, 3 north).
pub fn arms_of(layout: Layout) -> Vec<u8> {
    match layout {
        Layout::Crossroad | Layout::Grid => vec![0, 1, 2, 3],
        Layout::Tjunction => vec![0, 1, 2],
    }
}

/// Half size of the square junction: the road's half width plus the corner rounding.
pub fn junction_half_m(lanes_per_direction: u32, lane_width_m: f64) -> f64 {
    lanes_per_direction.max(1) as f64 * lane_width_m + CORNER_RADIUS_M as f64
}

/// Shortest `block_m` a grid may have: two junctions and 40 m of road between them (a queue
/// and a row of buildings).
pub fn min_block_m(lanes_per_direction: u32, lane_width_m: f64) -> f64 {
    2.0 * junction_half_m(lanes_per_direction, lane_width_m) + 40.0
}

/// Where a layout's junctions stand and which arms join them. Junction `r · cols + c` is in
/// row r (south to north) and column c (west to east), centred on the origin; a single
/// junction is a 1 × 1 grid at the origin. (`ScenarioConfig::junction_grid` makes one.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JunctionGrid {
    pub layout: Layout,
    pub rows: u32,
    pub cols: u32,
    pub block_m: f32,
    pub junction_half_m: f32,
    /// Outer arms: junction centre to the map's edge.
    pub arm_length_m: f32,
    pub lanes: u32,
    pub lane_width_m: f32,
    /// The configuration's own arm length and lane width, for the single junction's capacity
    /// (computed in f64, as it always was).
    arm_length_f64: f64,
    lane_width_f64: f64,
}

impl JunctionGrid {
    /// A layout's junctions: `rows` × `cols` of them for a grid, one for the others.
    pub fn new(
        layout: Layout,
        (rows, cols): (u32, u32),
        block_m: f64,
        lanes_per_direction: u32,
        lane_width_m: f64,
        arm_length_m: f64,
    ) -> JunctionGrid {
        let (rows, cols) = match layout {
            Layout::Grid => (rows.max(1), cols.max(1)),
            _ => (1, 1),
        };
        JunctionGrid {
            layout,
            rows,
            cols,
            block_m: block_m as f32,
            junction_half_m: junction_half_m(lanes_per_direction, lane_width_m) as f32,
            arm_length_m: arm_length_m as f32,
            lanes: lanes_per_direction.max(1),
            lane_width_m: lane_width_m as f32,
            arm_length_f64: arm_length_m,
            lane_width_f64: lane_width_m,
        }
    }

    pub fn junctions(&self) -> usize {
        (self.rows * self.cols) as usize
    }

    pub fn center(&self, j: usize) -> Vec2 {
        let (r, c) = ((j as u32 / self.cols) as f32, (j as u32 % self.cols) as f32);
        Vec2::new(
            (c - 0.5 * (self.cols - 1) as f32) * self.block_m,
            (r - 0.5 * (self.rows - 1) as f32) * self.block_m,
        )
    }

    /// The junction at the far end of junction `j`'s arm `arm` (0 west, 1 south, 2 east,
    /// 3 north); `None` for an outer arm.
    pub fn neighbour(&self, j: usize, arm: u8) -> Option<usize> {
        let (r, c) = ((j as u32 / self.cols) as i64, (j as u32 % self.cols) as i64);
        let (r, c) = match arm {
            0 => (r, c - 1),
            1 => (r - 1, c),
            2 => (r, c + 1),
            _ => (r + 1, c),
        };
        (r >= 0 && c >= 0 && r < self.rows as i64 && c < self.cols as i64)
            .then(|| (r as u32 * self.cols + c as u32) as usize)
    }

    /// Length of the lanes on junction `j`'s arm `arm`, from the junction's edge to the next
    /// junction's edge or to the map's edge.
    pub fn arm_lane_length_m(&self, j: usize, arm: u8) -> f32 {
        match self.neighbour(j, arm) {
            Some(_) => self.block_m - 2.0 * self.junction_half_m,
            None => self.arm_length_m - self.junction_half_m,
        }
    }

    /// Footprint centre and heading of a body of length `length_m` on junction `j`'s entry
    /// lane (arm, lane) with its front `before_stop_m` before the stop line.
    pub fn entry_pose(
        &self,
        j: usize,
        arm: u8,
        lane: u8,
        before_stop_m: f32,
        length_m: f32,
    ) -> (Vec2, f32) {
        let ang = arm as f32 * FRAC_PI_2;
        let local = Vec2::new(
            -self.junction_half_m - before_stop_m - 0.5 * length_m,
            -(lane as f32 + 0.5) * self.lane_width_m,
        );
        (self.center(j) + Vec2::from_angle(ang).rotate(local), ang)
    }
}

/// A grid's spawn points nearest its stop lines first, the first ones spread over every
/// junction and arm: candidates every [`GRID_SPAWN_STEP_M`] along every entry lane, each
/// kept if the longest body there stays clear (by the traffic's spawn margin) of every point
/// kept before it, on its own lane and the lanes beside it, either way.
fn grid_spawn_points(g: &JunctionGrid) -> Vec<SpawnPoint> {
    // The first point's front before the stop line, and the room kept behind the last one.
    const FIRST_M: f32 = 8.0;
    const REAR_CLEAR_M: f32 = 3.0;
    // The traffic's check (2 · min_gap_m at its default) and a little more; lanes two apart
    // (7 m at 3.5 m lanes) stay clear of each other under it.
    const MARGIN_M: f32 = 4.05;
    let cell_m = 2.0 * (MAX_LENGTH_M + MARGIN_M);
    let half = Vec2::new(0.5 * MAX_LENGTH_M, 0.5 * MAX_WIDTH_M);
    let key = |p: Vec2| ((p.x / cell_m).floor() as i32, (p.y / cell_m).floor() as i32);
    let longest = (0..g.junctions())
        .flat_map(|j| (0..4).map(move |a| g.arm_lane_length_m(j, a)))
        .fold(0.0f32, f32::max);
    let steps = ((longest - FIRST_M) / GRID_SPAWN_STEP_M).ceil().max(0.0) as usize + 1;
    let mut out = Vec::new();
    let mut kept: HashMap<(i32, i32), Vec<(Vec2, f32)>> = HashMap::new();
    for q in 0..steps {
        let d = FIRST_M + q as f32 * GRID_SPAWN_STEP_M;
        for lane in 0..g.lanes as u8 {
            for arm in 0..4u8 {
                for j in 0..g.junctions() {
                    if d + MAX_LENGTH_M + REAR_CLEAR_M > g.arm_lane_length_m(j, arm) {
                        continue;
                    }
                    let (p, yaw) = g.entry_pose(j, arm, lane, d, MAX_LENGTH_M);
                    let (cx, cy) = key(p);
                    let clear = (cx - 1..=cx + 1)
                        .flat_map(|x| (cy - 1..=cy + 1).map(move |y| (x, y)))
                        .filter_map(|c| kept.get(&c))
                        .flatten()
                        .all(|&(o, oy)| !rects_overlap(p, yaw, half, o, oy, half, MARGIN_M));
                    if !clear {
                        continue;
                    }
                    kept.entry((cx, cy)).or_default().push((p, yaw));
                    out.push(SpawnPoint {
                        junction: j as u16,
                        arm,
                        lane,
                        before_stop_m: d,
                    });
                    if out.len() == MAX_INTELLIGENT_VEHICLES as usize {
                        return out;
                    }
                }
            }
        }
    }
    out
}

/// Spacing of a grid's spawn candidates along a lane: the longest body and the spawn margin.
pub const GRID_SPAWN_STEP_M: f32 = 12.0;

/// Length of an entry lane, arm end to stop line (where the spawn points lie).
pub fn entry_length_m(arm_length_m: f64, lanes_per_direction: u32, lane_width_m: f64) -> f64 {
    arm_length_m - lanes_per_direction.max(1) as f64 * lane_width_m - CORNER_RADIUS_M as f64
}

/// Upper bound on the vehicles the lanes hold at the start (one per 12 m of lane).
pub fn vehicle_capacity(g: &JunctionGrid) -> usize {
    let lanes_per_direction = g.lanes;
    if g.layout == Layout::Grid {
        // Every arm's lanes both ways; a road between two junctions is counted at each end,
        // so once per direction.
        let metres: f64 = (0..g.junctions())
            .flat_map(|j| (0..4u8).map(move |a| (j, a)))
            .map(|(j, a)| {
                let both_ways = if g.neighbour(j, a).is_some() {
                    1.0
                } else {
                    2.0
                };
                both_ways * g.arm_lane_length_m(j, a).max(0.0) as f64
            })
            .sum();
        return (metres * lanes_per_direction as f64 / 12.0) as usize;
    }
    let w = lanes_per_direction as f64 * g.lane_width_f64;
    let lane_len = (g.arm_length_f64 - w - CORNER_RADIUS_M as f64).max(0.0);
    let lanes = 2.0 * lanes_per_direction as f64 * arms_of(g.layout).len() as f64;
    (lanes * lane_len / 12.0) as usize
}
