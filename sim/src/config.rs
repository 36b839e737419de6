//! The simulator's configuration sections: `[scenario]` (map, length, rate, detection region),
//! `[traffic]` (vehicle counts, mix, driving behaviour, GPS noise) and `[lidar]` (the sensor of
//! every intelligent vehicle). Every field has a default (the paper's crossroad), so a section
//! may list only what differs.

use crate::layout;
use crate::layout::JunctionGrid;
pub use crate::layout::{Layout, MAX_INTELLIGENT_VEHICLES};
use crate::truth::VehicleKind;
use invs_config::{FieldError, Validate, check_positive, check_range, join};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScenarioConfig {
    pub name: String,
    pub seed: u64,
    pub frames: u32,
    pub rate_hz: f64,
    pub layout: Layout,
    /// `layout = "grid"`: junctions in rows (south to north) and columns (west to east),
    /// `block_m` apart centre to centre; the outer arms are `arm_length_m` long. Not written
    /// out when they hold their defaults, so other layouts' files read as before.
    #[serde(skip_serializing_if = "is_default_grid_rows")]
    pub grid_rows: u32,
    #[serde(skip_serializing_if = "is_default_grid_cols")]
    pub grid_cols: u32,
    #[serde(skip_serializing_if = "is_default_block_m")]
    pub block_m: f64,
    /// Lanes per direction on every arm.
    pub lanes_per_direction: u32,
    pub lane_width_m: f64,
    /// Distance from the junction centre to the end of every arm (where vehicles appear/leave).
    pub arm_length_m: f64,
    /// Gap between the road edge and the buildings.
    pub building_setback_m: f64,
    /// Building heights are drawn uniformly from this range.
    pub building_height_m: [f64; 2],
    /// Static roadside objects (poles, hedges and low walls, kiosks and bins) per 100 m of every
    /// road side, placed between the kerb and the buildings (`sim/src/clutter.rs`). 0 (the
    /// default, not written out) leaves a scene of roads, buildings and vehicles only, where
    /// anything between car and building height is a car. A KITTI cloud trained with 10 did
    /// worse on the real KITTI frame: `results/kitti_cloud_clutter/README.md`.
    #[serde(skip_serializing_if = "is_zero")]
    pub roadside_clutter_per_100m: f64,
    /// Detection region of every vehicle, in its LiDAR frame: objects whose centre lies inside
    /// are labelled and listed in its metadata.
    pub region_x_m: [f64; 2],
    pub region_y_m: [f64; 2],
}

impl Default for ScenarioConfig {
    fn default() -> Self {
        Self {
            name: "crossroad".into(),
            seed: 2021,
            frames: 1010,
            rate_hz: 20.0,
            layout: Layout::Crossroad,
            grid_rows: DEFAULT_GRID_ROWS,
            grid_cols: DEFAULT_GRID_COLS,
            block_m: DEFAULT_BLOCK_M,
            lanes_per_direction: 2,
            lane_width_m: 3.5,
            arm_length_m: 120.0,
            building_setback_m: 3.0,
            building_height_m: [10.0, 25.0],
            roadside_clutter_per_100m: 0.0,
            region_x_m: [0.0, 80.0],
            region_y_m: [-40.0, 40.0],
        }
    }
}

const DEFAULT_GRID_ROWS: u32 = 3;
const DEFAULT_GRID_COLS: u32 = 3;
const DEFAULT_BLOCK_M: f64 = 250.0;
/// Most rows or columns a grid may have.
pub const MAX_GRID_SIDE: u32 = 12;

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

fn is_default_grid_rows(v: &u32) -> bool {
    *v == DEFAULT_GRID_ROWS
}

fn is_default_grid_cols(v: &u32) -> bool {
    *v == DEFAULT_GRID_COLS
}

fn is_default_block_m(v: &f64) -> bool {
    *v == DEFAULT_BLOCK_M
}

impl ScenarioConfig {
    /// Where this layout's junctions stand (one at the origin but for a grid).
    pub fn junction_grid(&self) -> JunctionGrid {
        JunctionGrid::new(
            self.layout,
            (self.grid_rows, self.grid_cols),
            self.block_m,
            self.lanes_per_direction,
            self.lane_width_m,
            self.arm_length_m,
        )
    }
}

fn check_interval(s: &str, f: &str, v: [f64; 2], lo: f64, hi: f64) -> Result<(), FieldError> {
    if !(v[0].is_finite() && v[1].is_finite() && v[0] < v[1] && v[0] >= lo && v[1] <= hi) {
        return Err(FieldError::new(
            join(s, f),
            format!(
                "[{}, {}] must be an interval [lo, hi] with lo < hi inside [{lo}, {hi}]",
                v[0], v[1]
            ),
        ));
    }
    Ok(())
}

impl Validate for ScenarioConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        if self.name.trim().is_empty() {
            return Err(FieldError::new(join(s, "name"), "must not be empty"));
        }
        check_positive(s, "rate_hz", self.rate_hz)?;
        check_range(s, "rate_hz", self.rate_hz, 0.1, 1000.0)?;
        check_range(s, "frames", self.frames, 1, 1_000_000)?;
        check_range(s, "lanes_per_direction", self.lanes_per_direction, 1, 3)?;
        check_range(s, "lane_width_m", self.lane_width_m, 2.5, 5.0)?;
        check_range(s, "arm_length_m", self.arm_length_m, 40.0, 1000.0)?;
        check_range(s, "building_setback_m", self.building_setback_m, 0.5, 50.0)?;
        check_interval(s, "building_height_m", self.building_height_m, 1.0, 300.0)?;
        check_range(
            s,
            "roadside_clutter_per_100m",
            self.roadside_clutter_per_100m,
            0.0,
            100.0,
        )?;
        check_interval(s, "region_x_m", self.region_x_m, -500.0, 500.0)?;
        check_interval(s, "region_y_m", self.region_y_m, -500.0, 500.0)?;
        if self.layout == Layout::Grid {
            check_range(s, "grid_rows", self.grid_rows, 1, MAX_GRID_SIDE)?;
            check_range(s, "grid_cols", self.grid_cols, 1, MAX_GRID_SIDE)?;
            // Two junctions and room for a row of buildings and a queue between them.
            let min_block_m = layout::min_block_m(self.lanes_per_direction, self.lane_width_m);
            if !(self.block_m >= min_block_m && self.block_m <= 2000.0) {
                return Err(FieldError::new(
                    join(s, "block_m"),
                    format!(
                        "{} is out of range (expected {min_block_m} ..= 2000 with {} lanes of \
                         {} m: two junctions and a block of buildings between them)",
                        self.block_m, self.lanes_per_direction, self.lane_width_m
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Relative weights of the vehicle kinds among ordinary vehicles (need not sum to 1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KindMix {
    pub sedan: f64,
    pub suv: f64,
    pub van: f64,
    pub truck: f64,
}

impl Default for KindMix {
    fn default() -> Self {
        Self {
            sedan: 0.4,
            suv: 0.25,
            van: 0.2,
            truck: 0.15,
        }
    }
}

impl KindMix {
    pub fn weights(&self) -> [(VehicleKind, f64); 4] {
        [
            (VehicleKind::Sedan, self.sedan),
            (VehicleKind::Suv, self.suv),
            (VehicleKind::Van, self.van),
            (VehicleKind::Truck, self.truck),
        ]
    }
}

/// Sizes of one body kind, drawn per vehicle: l, w and h each normal, truncated at
/// ±[`SIZE_TRUNCATION_SIGMA`] σ (a dataset's size statistics, e.g. KITTI's Car class).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SizeDistribution {
    /// Mean (l, w, h).
    pub mean_m: [f64; 3],
    /// σ of (l, w, h); 0 gives every vehicle the mean.
    pub sigma_m: [f64; 3],
}

/// Draws beyond this many σ are redrawn.
pub const SIZE_TRUNCATION_SIGMA: f64 = 2.5;

/// `[traffic.sizes]`: per-kind size distributions. A kind not listed keeps its nominal size
/// (`shapes::nominal_size_m`) with the ±4 % jitter, drawn exactly as without the table.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KindSizes {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sedan: Option<SizeDistribution>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub suv: Option<SizeDistribution>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub van: Option<SizeDistribution>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truck: Option<SizeDistribution>,
}

impl KindSizes {
    /// The distribution of `kind`, if the table lists it.
    pub fn of(&self, kind: VehicleKind) -> Option<&SizeDistribution> {
        match kind {
            VehicleKind::Sedan => self.sedan.as_ref(),
            VehicleKind::Suv => self.suv.as_ref(),
            VehicleKind::Van => self.van.as_ref(),
            VehicleKind::Truck => self.truck.as_ref(),
        }
    }

    pub fn is_empty(&self) -> bool {
        VehicleKind::ALL.iter().all(|k| self.of(*k).is_none())
    }
}

impl Validate for KindSizes {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        // The truncated extremes must stay inside what the map's conservative checks (spawn
        // points, junction classes, building clearance) assume of any body, and above zero.
        let max_m = [
            crate::shapes::MAX_LENGTH_M as f64,
            crate::shapes::MAX_WIDTH_M as f64,
            crate::shapes::MAX_HEIGHT_M as f64,
        ];
        for kind in VehicleKind::ALL {
            let Some(d) = self.of(kind) else { continue };
            let at = join(s, kind.name());
            for (i, dim) in ["l", "w", "h"].into_iter().enumerate() {
                let (mean, sigma) = (d.mean_m[i], d.sigma_m[i]);
                if !(mean > 0.0 && mean <= max_m[i]) {
                    return Err(FieldError::new(
                        join(&at, "mean_m"),
                        format!("{dim} = {mean} must be a length in (0, {:.3}] m", max_m[i]),
                    ));
                }
                if !(sigma >= 0.0 && sigma.is_finite()) {
                    return Err(FieldError::new(
                        join(&at, "sigma_m"),
                        format!("{dim} = {sigma} must be ≥ 0"),
                    ));
                }
                let (lo, hi) = (
                    mean - SIZE_TRUNCATION_SIGMA * sigma,
                    mean + SIZE_TRUNCATION_SIGMA * sigma,
                );
                if lo <= 0.0 || hi > max_m[i] {
                    return Err(FieldError::new(
                        join(&at, "sigma_m"),
                        format!(
                            "{dim}: mean {mean} ± {SIZE_TRUNCATION_SIGMA} σ ({sigma}) spans \
                             [{lo:.3}, {hi:.3}] m, which must lie in (0, {:.3}] m",
                            max_m[i]
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrafficConfig {
    pub intelligent_vehicles: u32,
    pub ordinary_vehicles: u32,
    /// Body type of the intelligent vehicles.
    pub intelligent_kind: VehicleKind,
    pub kind_mix: KindMix,
    /// Desired speeds of ordinary vehicles are drawn uniformly from this range.
    pub speed_mps: [f64; 2],
    /// Desired speed of the intelligent vehicles.
    pub intelligent_speed_mps: f64,
    /// Probability of turning left / right where the lane allows it (else straight on).
    pub turn_left_prob: f64,
    pub turn_right_prob: f64,
    /// Car following (IDM): standstill gap, time headway, acceleration, comfortable braking.
    pub min_gap_m: f64,
    pub time_headway_s: f64,
    pub max_accel_mps2: f64,
    pub comfort_decel_mps2: f64,
    /// Lateral acceleration allowed in turns (sets the turning speed).
    pub max_lateral_accel_mps2: f64,
    /// Traffic-light phases: green for straight-on and right turns of one road, then for its
    /// left turns, then the same for the crossing road (seconds each).
    pub signal_green_s: f64,
    pub signal_left_green_s: f64,
    /// GPS error of the reported poses: σ of x and y (m) and of yaw (degrees).
    pub gps_sigma_m: f64,
    pub gps_sigma_deg: f64,
    /// Per-kind size distributions (`[traffic.sizes]`); empty by default.
    #[serde(skip_serializing_if = "KindSizes::is_empty")]
    pub sizes: KindSizes,
}

impl Default for TrafficConfig {
    fn default() -> Self {
        Self {
            intelligent_vehicles: 5,
            ordinary_vehicles: 32,
            intelligent_kind: VehicleKind::Sedan,
            kind_mix: KindMix::default(),
            speed_mps: [7.0, 11.0],
            intelligent_speed_mps: 7.0,
            turn_left_prob: 0.25,
            turn_right_prob: 0.25,
            min_gap_m: 2.0,
            time_headway_s: 1.2,
            max_accel_mps2: 2.0,
            comfort_decel_mps2: 2.5,
            max_lateral_accel_mps2: 2.5,
            signal_green_s: 9.0,
            signal_left_green_s: 5.0,
            gps_sigma_m: 0.0,
            gps_sigma_deg: 0.0,
            sizes: KindSizes::default(),
        }
    }
}

impl Validate for TrafficConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        // The lower bound and the layout's own limit (its spawn points) are
        // `validate_world`'s, which names the layout.
        if self.intelligent_vehicles > MAX_INTELLIGENT_VEHICLES {
            return Err(FieldError::new(
                join(s, "intelligent_vehicles"),
                format!(
                    "{} is out of range (expected 1 ..= {MAX_INTELLIGENT_VEHICLES}, the most \
                     any layout has)",
                    self.intelligent_vehicles
                ),
            ));
        }
        check_range(s, "ordinary_vehicles", self.ordinary_vehicles, 0, 4096)?;
        // The mix's fields are named as the kinds are.
        let weights = self.kind_mix.weights();
        for (kind, v) in weights {
            check_range(&join(s, "kind_mix"), kind.name(), v, 0.0, 1e6)?;
        }
        if weights.iter().map(|(_, w)| w).sum::<f64>() <= 0.0 {
            return Err(FieldError::new(
                join(s, "kind_mix"),
                "at least one kind needs a positive weight",
            ));
        }
        check_interval(s, "speed_mps", self.speed_mps, 0.5, 40.0)?;
        check_range(
            s,
            "intelligent_speed_mps",
            self.intelligent_speed_mps,
            0.5,
            40.0,
        )?;
        check_range(s, "turn_left_prob", self.turn_left_prob, 0.0, 1.0)?;
        check_range(s, "turn_right_prob", self.turn_right_prob, 0.0, 1.0)?;
        if self.turn_left_prob + self.turn_right_prob > 1.0 {
            return Err(FieldError::new(
                join(s, "turn_right_prob"),
                format!(
                    "turn_left_prob + turn_right_prob = {:.3} must not exceed 1",
                    self.turn_left_prob + self.turn_right_prob
                ),
            ));
        }
        check_range(s, "min_gap_m", self.min_gap_m, 0.5, 20.0)?;
        check_range(s, "time_headway_s", self.time_headway_s, 0.1, 5.0)?;
        check_range(s, "max_accel_mps2", self.max_accel_mps2, 0.1, 10.0)?;
        check_range(s, "comfort_decel_mps2", self.comfort_decel_mps2, 0.1, 10.0)?;
        check_range(
            s,
            "max_lateral_accel_mps2",
            self.max_lateral_accel_mps2,
            0.5,
            10.0,
        )?;
        check_range(s, "signal_green_s", self.signal_green_s, 2.0, 300.0)?;
        check_range(
            s,
            "signal_left_green_s",
            self.signal_left_green_s,
            2.0,
            300.0,
        )?;
        check_range(s, "gps_sigma_m", self.gps_sigma_m, 0.0, 100.0)?;
        check_range(s, "gps_sigma_deg", self.gps_sigma_deg, 0.0, 180.0)?;
        self.sizes.validate(&join(s, "sizes"))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LidarConfig {
    pub channels: u32,
    /// Elevation of the top and bottom channel (degrees).
    pub upper_fov_deg: f64,
    pub lower_fov_deg: f64,
    /// How the channels are spread between the two: evenly (the default, not written out), or
    /// in two blocks as the HDL-64E's (`two_blocks`).
    #[serde(skip_serializing_if = "ChannelLayout::is_even")]
    pub channel_layout: ChannelLayout,
    /// Horizontal field of view and the azimuth of its centre (0 = forward, + = left).
    pub horizontal_fov_deg: f64,
    pub horizontal_center_deg: f64,
    pub azimuth_step_deg: f64,
    pub range_m: f64,
    /// Scans per second; one scan per simulator frame, so it must equal `scenario.rate_hz`.
    pub rate_hz: f64,
    /// Height of the sensor above the road.
    pub mount_height_m: f64,
    /// σ of the Gaussian range noise (m).
    pub range_noise_sigma_m: f64,
    /// Probability that a return is lost.
    pub dropout: f64,
}

/// `[lidar] channel_layout`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChannelLayout {
    /// Evenly spaced from `upper_fov_deg` to `lower_fov_deg`.
    #[default]
    Even,
    /// The Velodyne HDL-64E's two laser blocks: the upper half of the channels evenly spaced,
    /// the lower half 1.5 times as far apart, and one lower step between the blocks (KITTI's
    /// sensor: about 1/3° from +2° to −8.3°, 1/2° from −8.8° to −24.3°).
    TwoBlocks,
}

impl ChannelLayout {
    fn is_even(&self) -> bool {
        *self == ChannelLayout::Even
    }
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            channels: 64,
            upper_fov_deg: 10.0,
            lower_fov_deg: -30.0,
            channel_layout: ChannelLayout::Even,
            horizontal_fov_deg: 90.0,
            horizontal_center_deg: 0.0,
            azimuth_step_deg: 0.2,
            range_m: 100.0,
            rate_hz: 20.0,
            mount_height_m: 2.5,
            range_noise_sigma_m: 0.02,
            dropout: 0.0,
        }
    }
}

impl LidarConfig {
    /// Azimuth columns of one scan.
    pub fn columns(&self) -> usize {
        (self.horizontal_fov_deg / self.azimuth_step_deg)
            .round()
            .max(1.0) as usize
    }

    /// Each channel's elevation (degrees), top channel first. In `f32`, as the caster uses
    /// them (the even layout's values are the caster's since the first release, bit for bit).
    pub fn elevations_deg(&self) -> Vec<f32> {
        let n = self.channels as usize;
        let (up, lo) = (self.upper_fov_deg as f32, self.lower_fov_deg as f32);
        if n == 1 {
            return vec![up];
        }
        match self.channel_layout {
            ChannelLayout::Even => (0..n)
                .map(|c| up - (up - lo) * c as f32 / (n - 1) as f32)
                .collect(),
            ChannelLayout::TwoBlocks => {
                // Upper block: `upper` channels `a` apart; then `lower` channels, each a step
                // of 1.5 a below the one above, the first one step below the upper block.
                let upper = n / 2;
                let lower = n - upper;
                let a = (up - lo) / ((upper - 1) as f32 + 1.5 * lower as f32);
                (0..n)
                    .map(|c| {
                        if c < upper {
                            up - a * c as f32
                        } else {
                            up - a * (upper - 1) as f32 - 1.5 * a * (c - upper + 1) as f32
                        }
                    })
                    .collect()
            }
        }
    }

    /// Rays of one scan (an upper bound on its points).
    pub fn rays(&self) -> usize {
        self.columns() * self.channels as usize
    }
}

/// Most rays one scan may have (keeps the buffers and the shared-memory samples bounded).
pub const MAX_RAYS: usize = 1 << 21;

impl Validate for LidarConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_range(s, "channels", self.channels, 1, 256)?;
        check_range(s, "upper_fov_deg", self.upper_fov_deg, -89.0, 89.0)?;
        check_range(s, "lower_fov_deg", self.lower_fov_deg, -89.0, 89.0)?;
        if self.channels > 1 && self.lower_fov_deg >= self.upper_fov_deg {
            return Err(FieldError::new(
                join(s, "lower_fov_deg"),
                format!(
                    "{} must be below upper_fov_deg = {}",
                    self.lower_fov_deg, self.upper_fov_deg
                ),
            ));
        }
        if !(self.horizontal_fov_deg > 0.0 && self.horizontal_fov_deg <= 360.0) {
            return Err(FieldError::new(
                join(s, "horizontal_fov_deg"),
                format!(
                    "{} is out of range (expected a field of view in (0, 360] degrees)",
                    self.horizontal_fov_deg
                ),
            ));
        }
        check_range(
            s,
            "horizontal_center_deg",
            self.horizontal_center_deg,
            -180.0,
            180.0,
        )?;
        check_positive(s, "azimuth_step_deg", self.azimuth_step_deg)?;
        check_range(
            s,
            "azimuth_step_deg",
            self.azimuth_step_deg,
            0.01,
            self.horizontal_fov_deg,
        )?;
        check_positive(s, "range_m", self.range_m)?;
        check_range(s, "range_m", self.range_m, 1.0, 1000.0)?;
        check_positive(s, "rate_hz", self.rate_hz)?;
        check_range(s, "mount_height_m", self.mount_height_m, 0.2, 20.0)?;
        check_range(s, "range_noise_sigma_m", self.range_noise_sigma_m, 0.0, 1.0)?;
        check_range(s, "dropout", self.dropout, 0.0, 0.99)?;
        if self.rays() > MAX_RAYS {
            return Err(FieldError::new(
                join(s, "azimuth_step_deg"),
                format!(
                    "{} channels × {} columns = {} rays per scan exceeds the limit {MAX_RAYS}",
                    self.channels,
                    self.columns(),
                    self.rays()
                ),
            ));
        }
        Ok(())
    }
}

/// Rules that span the world's sections: the LiDAR scans once per frame, the intelligent
/// vehicles need distinct spawn points, and all vehicles must fit on the roads.
pub fn validate_world(
    scenario: &ScenarioConfig,
    traffic: &TrafficConfig,
    lidar: &LidarConfig,
) -> Result<(), FieldError> {
    if (lidar.rate_hz - scenario.rate_hz).abs() > 1e-9 {
        return Err(FieldError::new(
            "lidar.rate_hz",
            format!(
                "{} Hz must equal scenario.rate_hz = {} Hz (one scan per frame)",
                lidar.rate_hz, scenario.rate_hz
            ),
        ));
    }
    let grid = scenario.junction_grid();
    let spawns = layout::spawn_points(&grid);
    let k = traffic.intelligent_vehicles;
    if k == 0 || k as usize > spawns.len() {
        return Err(FieldError::new(
            "traffic.intelligent_vehicles",
            format!(
                "{k} is out of range (expected 1 ..= {n}): the {:?} layout has only {n} spawn \
                 points",
                scenario.layout,
                n = spawns.len()
            ),
        ));
    }
    // Every spawn point in use must lie on its entry lane with room for the longest body (a
    // grid's points are made to fit their lanes).
    let entry_m = layout::entry_length_m(
        scenario.arm_length_m,
        scenario.lanes_per_direction,
        scenario.lane_width_m,
    );
    if scenario.layout != Layout::Grid
        && let Some(far) = spawns
            .iter()
            .take(k as usize)
            .map(|p| p.before_stop_m as f64)
            .reduce(f64::max)
        && far + crate::shapes::MAX_LENGTH_M as f64 > entry_m
    {
        return Err(FieldError::new(
            "scenario.arm_length_m",
            format!(
                "{k} intelligent vehicles need entry lanes of at least {:.0} m (spawn points up \
                 to {far} m before the stop line), the arms give {entry_m:.0} m",
                far + crate::shapes::MAX_LENGTH_M as f64
            ),
        ));
    }
    let capacity = layout::vehicle_capacity(&grid);
    let total = (traffic.intelligent_vehicles + traffic.ordinary_vehicles) as usize;
    if total > capacity {
        return Err(FieldError::new(
            "traffic.ordinary_vehicles",
            format!(
                "{total} vehicles in all do not fit on the roads of this map (at most {capacity}; \
                 lengthen scenario.arm_length_m or add lanes)"
            ),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        let (s, t, l) = (
            ScenarioConfig::default(),
            TrafficConfig::default(),
            LidarConfig::default(),
        );
        s.validate("scenario").unwrap();
        t.validate("traffic").unwrap();
        l.validate("lidar").unwrap();
        validate_world(&s, &t, &l).unwrap();
        assert_eq!(l.columns(), 450);
        assert_eq!(l.rays(), 28_800);
    }

    #[test]
    fn bad_values_name_their_field() {
        let l = LidarConfig {
            horizontal_fov_deg: 400.0,
            ..Default::default()
        };
        assert_eq!(
            l.validate("lidar").unwrap_err().path,
            "lidar.horizontal_fov_deg"
        );
        let l = LidarConfig {
            channels: 0,
            ..Default::default()
        };
        assert_eq!(l.validate("lidar").unwrap_err().path, "lidar.channels");
        // The crossroad has 16 spawn points, the T-junction 6.
        let t = TrafficConfig {
            intelligent_vehicles: 16,
            ..Default::default()
        };
        validate_world(&ScenarioConfig::default(), &t, &LidarConfig::default()).unwrap();
        t.validate("traffic").unwrap();
        let t17 = TrafficConfig {
            intelligent_vehicles: 17,
            ..Default::default()
        };
        let e = validate_world(&ScenarioConfig::default(), &t17, &LidarConfig::default());
        let e = e.unwrap_err();
        assert_eq!(e.path, "traffic.intelligent_vehicles");
        assert!(e.message.contains("only 16 spawn points"), "{}", e.message);
        assert!(e.message.contains("1 ..= 16"), "{}", e.message);
        let t0 = TrafficConfig {
            intelligent_vehicles: 0,
            ..Default::default()
        };
        t0.validate("traffic").unwrap();
        let e = validate_world(&ScenarioConfig::default(), &t0, &LidarConfig::default());
        assert!(e.unwrap_err().message.contains("1 ..= 16"));
        let t_max = TrafficConfig {
            intelligent_vehicles: MAX_INTELLIGENT_VEHICLES + 1,
            ..Default::default()
        };
        assert_eq!(
            t_max.validate("traffic").unwrap_err().path,
            "traffic.intelligent_vehicles"
        );
        let tj = ScenarioConfig {
            layout: Layout::Tjunction,
            ..Default::default()
        };
        let t7 = TrafficConfig {
            intelligent_vehicles: 7,
            ordinary_vehicles: 10,
            ..Default::default()
        };
        let e = validate_world(&tj, &t7, &LidarConfig::default());
        assert_eq!(e.unwrap_err().path, "traffic.intelligent_vehicles");
        // Short arms: the far spawn points of a large K do not fit.
        let short = ScenarioConfig {
            arm_length_m: 60.0,
            ..Default::default()
        };
        let few = TrafficConfig {
            ordinary_vehicles: 2,
            intelligent_vehicles: 1,
            ..Default::default()
        };
        validate_world(&short, &few, &LidarConfig::default()).unwrap();
        let many = TrafficConfig {
            intelligent_vehicles: 16,
            ..few
        };
        let e = validate_world(&short, &many, &LidarConfig::default());
        assert_eq!(e.unwrap_err().path, "scenario.arm_length_m");
        let t = TrafficConfig {
            ordinary_vehicles: 200,
            ..Default::default()
        };
        let e = validate_world(&ScenarioConfig::default(), &t, &LidarConfig::default());
        assert_eq!(e.unwrap_err().path, "traffic.ordinary_vehicles");
    }

    #[test]
    fn grid_fields_are_checked_and_only_written_when_set() {
        let grid = ScenarioConfig {
            layout: Layout::Grid,
            ..Default::default()
        };
        grid.validate("scenario").unwrap();
        let bad = |f: fn(&mut ScenarioConfig), path: &str| {
            let mut c = grid.clone();
            f(&mut c);
            assert_eq!(c.validate("scenario").unwrap_err().path, path);
        };
        bad(|c| c.grid_rows = 0, "scenario.grid_rows");
        bad(|c| c.grid_cols = MAX_GRID_SIDE + 1, "scenario.grid_cols");
        // Two junctions of 2 · (2 · 3.5 + 5) m need 40 m of road between them.
        bad(|c| c.block_m = 63.0, "scenario.block_m");
        let mut ok = grid.clone();
        ok.block_m = 64.0;
        ok.validate("scenario").unwrap();
        // Other layouts ignore them, and files without them serialize as before.
        let mut cross = ScenarioConfig {
            grid_rows: 0,
            ..Default::default()
        };
        cross.validate("scenario").unwrap();
        cross.grid_rows = DEFAULT_GRID_ROWS;
        let text = toml::to_string(&cross).unwrap();
        assert!(
            !text.contains("grid") && !text.contains("block_m"),
            "{text}"
        );
        let text = toml::to_string(&ScenarioConfig {
            grid_rows: 4,
            ..grid
        })
        .unwrap();
        assert!(
            text.contains("grid_rows = 4") && !text.contains("grid_cols"),
            "{text}"
        );
        assert_eq!(
            toml::from_str::<ScenarioConfig>(&text).unwrap().grid_rows,
            4
        );
    }

    #[test]
    fn a_grid_holds_its_spawn_points_and_its_vehicles() {
        let grid = ScenarioConfig {
            layout: Layout::Grid,
            ..Default::default()
        };
        let n = layout::spawn_points(&grid.junction_grid()).len();
        assert!(n >= 100, "{n}");
        let lidar = LidarConfig::default();
        let fits = |k: u32, o: u32| {
            validate_world(
                &grid,
                &TrafficConfig {
                    intelligent_vehicles: k,
                    ordinary_vehicles: o,
                    ..Default::default()
                },
                &lidar,
            )
        };
        fits(n as u32, 0).unwrap();
        let e = fits(n as u32 + 1, 0).unwrap_err();
        assert!(e.message.contains(&format!("1 ..= {n}")), "{}", e.message);
        let cap = layout::vehicle_capacity(&grid.junction_grid()) as u32;
        assert_eq!(fits(1, cap).unwrap_err().path, "traffic.ordinary_vehicles");
        fits(1, cap - 1).unwrap();
    }

    fn traffic_toml(sizes: &str) -> Result<TrafficConfig, String> {
        toml::from_str::<TrafficConfig>(&format!("[sizes]\n{sizes}")).map_err(|e| e.to_string())
    }

    #[test]
    fn size_table_parses_and_defaults_to_empty() {
        let t = traffic_toml("sedan = { mean_m = [3.9, 1.6, 1.55], sigma_m = [0.4, 0.1, 0.15] }")
            .unwrap();
        t.validate("traffic").unwrap();
        let d = t.sizes.of(VehicleKind::Sedan).unwrap();
        assert_eq!((d.mean_m, d.sigma_m), ([3.9, 1.6, 1.55], [0.4, 0.1, 0.15]));
        assert!(t.sizes.of(VehicleKind::Truck).is_none());
        assert!(TrafficConfig::default().sizes.is_empty());
        // Without the table a config serializes as before it existed.
        let text = toml::to_string(&TrafficConfig::default()).unwrap();
        assert!(!text.contains("sizes"), "{text}");
        // Unknown kinds and fields are refused.
        let e = traffic_toml("bus = { mean_m = [9, 2.5, 3], sigma_m = [0, 0, 0] }").unwrap_err();
        assert!(e.contains("bus"), "{e}");
        let e = traffic_toml("van = { mean_m = [5, 2, 2] }").unwrap_err();
        assert!(e.contains("sigma_m"), "{e}");
    }

    #[test]
    fn bad_size_distributions_name_their_field() {
        let check = |sizes: &str, path: &str, part: &str| {
            let e = traffic_toml(sizes)
                .unwrap()
                .validate("traffic")
                .unwrap_err();
            assert_eq!(e.path, path, "{sizes}: {e:?}");
            assert!(e.message.contains(part), "{sizes}: {}", e.message);
        };
        check(
            "suv = { mean_m = [4.8, -1.0, 1.7], sigma_m = [0, 0, 0] }",
            "traffic.sizes.suv.mean_m",
            "w = -1",
        );
        check(
            "sedan = { mean_m = [3.9, 1.6, 1.55], sigma_m = [0.4, 0.1, -0.1] }",
            "traffic.sizes.sedan.sigma_m",
            "h = -0.1",
        );
        // 7.6 + 2.5 · 0.2 = 8.1 m is longer than the longest body the checks allow.
        check(
            "truck = { mean_m = [7.6, 2.4, 3.2], sigma_m = [0.2, 0.0, 0.0] }",
            "traffic.sizes.truck.sigma_m",
            "l: mean 7.6",
        );
        check(
            "truck = { mean_m = [8.0, 2.4, 3.2], sigma_m = [0.0, 0.0, 0.0] }",
            "traffic.sizes.truck.mean_m",
            "l = 8 must be a length in (0, 7.904] m",
        );
        check(
            "van = { mean_m = [5.0, 2.0, 2.0], sigma_m = [0.1, 0.3, 0.1] }",
            "traffic.sizes.van.sigma_m",
            "w: mean 2",
        );
        // The truncated minimum must stay above zero.
        check(
            "sedan = { mean_m = [3.9, 1.6, 1.0], sigma_m = [0.4, 0.1, 0.5] }",
            "traffic.sizes.sedan.sigma_m",
            "h: mean 1",
        );
    }
}
