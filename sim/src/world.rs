//! The world: map, traffic and one LiDAR per intelligent vehicle, advanced frame by frame.
//! Not the world node (invs-nodes' `world`), the process that steps it on the frame clock.

use crate::SimError;
use crate::building::Building;
use crate::config::{LidarConfig, ScenarioConfig, TrafficConfig, validate_world};
use crate::lidar::{Caster, splitmix64};
use crate::map::Map;
use crate::noise::PoseNoise;
use crate::traffic::{Traffic, Vehicle};
use crate::truth::{ObjectView, VehicleFrameMeta, Viewers, WorldFrameTruth, WorldObject};
use glam::Vec3;
use invs_config::Validate;
use invs_geometry::{Box3d, Pose};

/// Points an object needs in a vehicle's own cloud to count as seen by it.
pub use crate::truth::MIN_POINTS_SEEN;

/// Deterministic from its configuration and seed: the same sections give the same frames,
/// point for point.
#[derive(Debug, Clone)]
pub struct World {
    scenario: ScenarioConfig,
    traffic_cfg: TrafficConfig,
    lidar_cfg: LidarConfig,
    map: Map,
    traffic: Traffic,
    caster: Caster,
    frame: u32,
    dt_s: f32,
    k_n: usize,
    /// `points[k * slots + slot]`: points of vehicle `slot` in intelligent vehicle k's cloud.
    points: Vec<u32>,
    unoccluded: Vec<u32>,
    scanned: Vec<bool>,
    /// The reported poses' GPS error; `None` when both σ are zero.
    gps_noise: Option<PoseNoise>,
}

/// Noise stream of the reported poses' GPS error.
const GPS_NOISE_STREAM: u64 = 0x6790_5000;

impl World {
    pub fn new(
        scenario: &ScenarioConfig,
        traffic: &TrafficConfig,
        lidar: &LidarConfig,
    ) -> Result<World, SimError> {
        scenario.validate("scenario")?;
        traffic.validate("traffic")?;
        lidar.validate("lidar")?;
        validate_world(scenario, traffic, lidar)?;
        let map = Map::new(scenario);
        let t = Traffic::new(&map, traffic, scenario.seed)?;
        let k_n = traffic.intelligent_vehicles as usize;
        let slots = t.vehicles.len();
        let gps = PoseNoise::new(traffic.gps_sigma_m, traffic.gps_sigma_deg, GPS_NOISE_STREAM)?;
        Ok(World {
            caster: Caster::new(lidar, scenario.seed),
            scenario: scenario.clone(),
            traffic_cfg: traffic.clone(),
            lidar_cfg: lidar.clone(),
            map,
            traffic: t,
            frame: 0,
            dt_s: (1.0 / scenario.rate_hz) as f32,
            k_n,
            points: vec![0; k_n * slots],
            unoccluded: vec![0; k_n * slots],
            scanned: vec![false; k_n],
            gps_noise: (!gps.is_zero()).then_some(gps),
        })
    }

    /// Frame index of the current state (0 after `new`).
    pub fn frame(&self) -> u32 {
        self.frame
    }

    pub fn time_s(&self) -> f64 {
        self.frame as f64 / self.scenario.rate_hz
    }

    /// Advances traffic by one frame period.
    pub fn step(&mut self) {
        self.traffic.step(&self.map, self.dt_s);
        self.frame += 1;
        self.scanned.fill(false);
    }

    pub fn num_intelligent(&self) -> usize {
        self.k_n
    }

    pub fn scenario(&self) -> &ScenarioConfig {
        &self.scenario
    }

    pub fn traffic_config(&self) -> &TrafficConfig {
        &self.traffic_cfg
    }

    pub fn lidar_config(&self) -> &LidarConfig {
        &self.lidar_cfg
    }

    pub fn map(&self) -> &Map {
        &self.map
    }

    pub fn buildings(&self) -> &[Building] {
        &self.map.buildings
    }

    /// All vehicle slots (inactive ones are off the map, waiting to re-enter).
    pub fn vehicles(&self) -> &[Vehicle] {
        &self.traffic.vehicles
    }

    /// Moves the traffic guard had to cancel so far (a healthy scenario keeps this near 0).
    pub fn emergency_stops(&self) -> u64 {
        self.traffic.emergency_stops
    }

    pub fn respawns(&self) -> u64 {
        self.traffic.respawns
    }

    fn slot_of(&self, k: usize) -> usize {
        // Intelligent vehicles are created first and keep their slot.
        assert!(
            k < self.k_n,
            "intelligent vehicle {k} out of range 0..{}",
            self.k_n
        );
        k
    }

    /// True LiDAR pose of intelligent vehicle k.
    pub fn world_from_vehicle(&self, k: usize) -> Pose {
        let v = &self.traffic.vehicles[self.slot_of(k)];
        Pose::new(
            v.pos_m.x as f64,
            v.pos_m.y as f64,
            self.lidar_cfg.mount_height_m,
            v.yaw_rad as f64,
        )
    }

    /// The pose vehicle k reports: the truth plus the configured GPS noise (seeded per frame
    /// and vehicle, so it does not depend on call order).
    pub fn reported_world_from_vehicle(&self, k: usize) -> Pose {
        let p = self.world_from_vehicle(k);
        match &self.gps_noise {
            Some(n) => n.apply(&p, self.scenario.seed, self.frame, k),
            None => p,
        }
    }

    /// Upper bound on the points of one scan (= rays).
    pub fn max_points_per_scan(&self) -> usize {
        self.caster.rays()
    }

    fn scan_seed(&self, k: usize) -> u64 {
        splitmix64(
            self.scenario.seed ^ 0x5CA7_0000 ^ ((self.frame as u64) << 24) ^ ((k as u64) << 4),
        )
    }

    /// Casts vehicle k's LiDAR for the current frame; calls `sink(i, [x, y, z, intensity])` for
    /// i = 0..n in order, points in the vehicle frame (x forward, y left, z up, origin at the
    /// LiDAR). Returns n. Allocates nothing after the first call.
    pub fn scan<F: FnMut(usize, [f32; 4])>(&mut self, k: usize, sink: F) -> usize {
        let slot = self.slot_of(k);
        let slots = self.traffic.vehicles.len();
        let seed = self.scan_seed(k);
        let pts = &mut self.points[k * slots..(k + 1) * slots];
        let unocc = &mut self.unoccluded[k * slots..(k + 1) * slots];
        pts.fill(0);
        unocc.fill(0);
        let n = self.caster.scan(
            &self.traffic.vehicles,
            slot,
            &self.map.buildings,
            seed,
            pts,
            unocc,
            sink,
        );
        self.scanned[k] = true;
        n
    }

    /// [`World::scan`] into `out` (cleared first).
    pub fn scan_into(&mut self, k: usize, out: &mut Vec<[f32; 4]>) -> usize {
        out.clear();
        self.scan(k, |_, p| out.push(p))
    }

    /// Every intelligent vehicle's cloud of the current frame, in fresh buffers (for offline
    /// tools; the real-time world writes through [`World::scan`] instead).
    pub fn scan_all(&mut self) -> Vec<Vec<[f32; 4]>> {
        (0..self.k_n)
            .map(|k| {
                let mut c = Vec::with_capacity(self.max_points_per_scan());
                self.scan_into(k, &mut c);
                c
            })
            .collect()
    }

    fn ensure_scanned(&mut self) {
        for k in 0..self.k_n {
            if !self.scanned[k] {
                self.scan(k, |_, _| {});
            }
        }
    }

    fn world_box(v: &Vehicle) -> Box3d {
        Box3d::new(
            Vec3::new(v.pos_m.x, v.pos_m.y, 0.5 * v.size_m.z),
            v.size_m,
            v.yaw_rad,
        )
    }

    /// Every object on the map, in the world frame.
    pub fn world_truth(&self) -> WorldFrameTruth {
        let mut objects = Vec::new();
        self.for_each_object(|o| objects.push(o));
        WorldFrameTruth {
            frame: self.frame,
            time_s: self.time_s(),
            objects,
        }
    }

    /// Points of object slot `slot` in intelligent vehicle k's cloud of this frame (after scans).
    pub fn points_on(&self, k: usize, slot: usize) -> (u32, u32) {
        let i = k * self.traffic.vehicles.len() + slot;
        (self.points[i], self.unoccluded[i])
    }

    /// `true` when the box centre (vehicle frame) lies in the detection region.
    pub fn in_region(&self, b: &Box3d) -> bool {
        let (rx, ry) = (self.scenario.region_x_m, self.scenario.region_y_m);
        let (x, y) = (b.center_m.x as f64, b.center_m.y as f64);
        x >= rx[0] && x <= rx[1] && y >= ry[0] && y <= ry[1]
    }

    /// Calls `f` for every object in vehicle k's detection region this frame, as k sees it, with
    /// the intelligent vehicles whose cloud has ≥ [`MIN_POINTS_SEEN`] points on it. Casts the
    /// frame's scans that were not cast yet; allocates nothing, so the real-time world node can
    /// publish truth every frame.
    pub fn for_each_view(&mut self, k: usize, mut f: impl FnMut(ObjectView)) {
        self.ensure_scanned();
        let slot = self.slot_of(k);
        let vehicle_from_world = self.world_from_vehicle(k).inverse();
        let slots = self.traffic.vehicles.len();
        for (j, v) in self.traffic.vehicles.iter().enumerate() {
            if j == slot || !v.active {
                continue;
            }
            let b = vehicle_from_world.transform_box(&Self::world_box(v));
            if !self.in_region(&b) {
                continue;
            }
            let seen_mask = (0..self.k_n.min(32))
                .filter(|&q| self.points[q * slots + j] >= MIN_POINTS_SEEN)
                .fold(0u32, |m, q| m | (1 << q));
            f(ObjectView::new(
                v.id,
                v.kind,
                b,
                self.points[k * slots + j],
                self.unoccluded[k * slots + j],
                Viewers::from_mask(seen_mask),
            ));
        }
    }

    /// Calls `f` for every object of the world (world frame); allocates nothing.
    pub fn for_each_object(&self, mut f: impl FnMut(WorldObject)) {
        for v in self.traffic.vehicles.iter().filter(|v| v.active) {
            f(WorldObject {
                id: v.id,
                kind: v.kind,
                world_box: Self::world_box(v),
                intelligent_index: v.intelligent,
                speed_mps: v.v_mps,
            });
        }
    }

    /// Truth as vehicle k sees it this frame; casts the frame's scans that were not cast yet.
    pub fn vehicle_meta(&mut self, k: usize) -> VehicleFrameMeta {
        let mut objects = Vec::new();
        self.for_each_view(k, |v| objects.push(v));
        VehicleFrameMeta {
            frame: self.frame,
            vehicle_index: k as u32,
            object_id: self.traffic.vehicles[self.slot_of(k)].id,
            world_from_vehicle: self.world_from_vehicle(k),
            reported_world_from_vehicle: self.reported_world_from_vehicle(k),
            objects,
        }
    }
}
