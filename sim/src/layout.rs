//! The road layout's shape, which the configuration's checks and the map both need: the kind
//! of junction, its arms, the intelligent vehicles' spawn points, an entry lane's length and how
//! many vehicles the lanes hold; the map (segments, routes, conflicts, buildings: `map.rs`) is
//! built from these.
//! Not the export's folder layout (invs-dataset's `layout`).

use serde::{Deserialize, Serialize};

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
}

/// Where an intelligent vehicle starts: arm, lane, distance of its front before the stop line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpawnPoint {
    pub arm: u8,
    pub lane: u8,
    pub before_stop_m: f32,
}

/// The fixed starting places of the intelligent vehicles (vehicle k takes point k).
pub fn intelligent_spawn_points(layout: Layout, lanes: u32) -> Vec<SpawnPoint> {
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
    };
    let lanes = lanes.max(1) as u8;
    raw.iter()
        .map(|&(arm, lane, d)| SpawnPoint {
            arm,
            lane: lane % lanes,
            before_stop_m: d,
        })
        .collect()
}

/// The arms a layout has (0 west, 1 south, 2 east, 3 north).
pub fn arms_of(layout: Layout) -> Vec<u8> {
    match layout {
        Layout::Crossroad => vec![0, 1, 2, 3],
        Layout::Tjunction => vec![0, 1, 2],
    }
}

/// Length of an entry lane, arm end to stop line (where the spawn points lie).
pub fn entry_length_m(arm_length_m: f64, lanes_per_direction: u32, lane_width_m: f64) -> f64 {
    arm_length_m - lanes_per_direction.max(1) as f64 * lane_width_m - CORNER_RADIUS_M as f64
}

/// Upper bound on the vehicles the lanes hold at the start (one per 12 m of lane).
pub fn vehicle_capacity(
    layout: Layout,
    arm_length_m: f64,
    lanes_per_direction: u32,
    lane_width_m: f64,
) -> usize {
    let w = lanes_per_direction as f64 * lane_width_m;
    let lane_len = (arm_length_m - w - CORNER_RADIUS_M as f64).max(0.0);
    let lanes = 2.0 * lanes_per_direction as f64 * arms_of(layout).len() as f64;
    (lanes * lane_len / 12.0) as usize
}
