//! The simulator (`invs_sim::World`) as the world node's [`WorldSource`].

use super::world::{WorldSource, truth_object};
use anyhow::Context;
use invs_msgs::{
    SEEN_CAPACITY, SeenList, SeenObjectMsg, TRUTH_CAPACITY, TeacherList, TeacherObject, TruthList,
};
use invs_scenario::Config;
use invs_sim::truth::{VehicleKind, WorldObject};

pub struct SimWorld {
    world: invs_sim::World,
    k: usize,
    /// `(object id, region mask, seen mask)` of the current frame, reused between frames.
    masks: Vec<(u32, u32, u32)>,
    /// One vehicle's coarse visibility cast, reused between vehicles and frames.
    seen: Vec<invs_sim::visibility::SeenObject>,
    /// Fleet-hosted vehicles (noise-model, recorded): the truth's masks come from their
    /// visibility casts (per traffic slot, bit k for vehicles k < 32), not from the clouds,
    /// which are never cast.
    fleet_hosted: bool,
    seen_by_slot: Vec<u32>,
    /// `vehicle_from_world` of vehicles 0..32 this frame (reused).
    poses: Vec<invs_geometry::Pose>,
}

/// A fresh world at frame 0 from the config's scenario, traffic and LiDAR sections.
pub fn make(cfg: &Config) -> anyhow::Result<SimWorld> {
    let world = invs_sim::World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)
        .with_context(|| format!("cannot build the world of scenario {:?}", cfg.scenario.name))?;
    Ok(SimWorld {
        world,
        k: cfg.traffic.intelligent_vehicles as usize,
        masks: Vec::with_capacity(TRUTH_CAPACITY),
        seen: Vec::with_capacity(SEEN_CAPACITY),
        fleet_hosted: cfg.runtime.detector.fleet_hosted(),
        seen_by_slot: Vec::new(),
        poses: Vec::with_capacity(32),
    })
}

fn kind_code(k: VehicleKind) -> u32 {
    match k {
        VehicleKind::Sedan => 0,
        VehicleKind::Suv => 1,
        VehicleKind::Van => 2,
        VehicleKind::Truck => 3,
    }
}

impl WorldSource for SimWorld {
    fn num_intelligent(&self) -> usize {
        self.k
    }
    fn max_points_per_scan(&self) -> usize {
        self.world.max_points_per_scan()
    }
    fn frame(&self) -> u32 {
        self.world.frame()
    }
    fn step(&mut self) {
        self.world.step();
        self.seen_by_slot.iter_mut().for_each(|m| *m = 0);
    }
    fn reported_world_from_vehicle(&self, k: usize) -> invs_geometry::Pose {
        self.world.reported_world_from_vehicle(k)
    }
    fn scan<F: FnMut(usize, [f32; 4])>(&mut self, k: usize, sink: F) -> usize {
        self.world.scan(k, sink)
    }
    fn teacher(&mut self, k: usize, out: &mut TeacherList) {
        let cap = out.objects.len();
        let mut n = 0;
        self.world.for_each_view(k, |o| {
            if n < cap {
                let b = &o.vehicle_box;
                out.objects[n] = TeacherObject {
                    center_m: b.center_m.to_array(),
                    size_m: b.size_m.to_array(),
                    yaw_rad: b.yaw_rad,
                    id: o.id,
                    own_points: o.points,
                    fleet_seen: o.fleet_seen() as u32,
                };
                n += 1;
            }
        });
        out.count = n as u32;
    }
    fn seen(&mut self, k: usize, out: &mut SeenList) {
        self.world.seen_by(k, &mut self.seen);
        // The nearest first, so a crowd beyond the capacity loses its farthest objects.
        if self.seen.len() > SEEN_CAPACITY {
            self.seen
                .select_nth_unstable_by(SEEN_CAPACITY, |a, b| a.range_m.total_cmp(&b.range_m));
        }
        let n = self.seen.len().min(SEEN_CAPACITY);
        let slots = self.world.vehicles().len();
        if self.seen_by_slot.len() < slots {
            self.seen_by_slot.resize(slots, 0);
        }
        let bit = 1u32.checked_shl(k as u32).unwrap_or(0);
        for (o, m) in self.seen[..n].iter().zip(out.objects.iter_mut()) {
            if let Some(mask) = self.seen_by_slot.get_mut(o.slot as usize) {
                *mask |= bit;
            }
            let b = &o.box_vehicle;
            *m = SeenObjectMsg {
                center_m: b.center_m.to_array(),
                size_m: b.size_m.to_array(),
                yaw_rad: b.yaw_rad,
                range_m: o.range_m,
                visible_fraction: o.visible_fraction,
                slot: o.slot,
                _reserved: [0; 2],
            };
        }
        out.count = n as u32;
    }
    fn truth(&mut self, out: &mut TruthList) {
        // Which vehicle's region holds each object and whose cloud sees it (≥ 5 points), in
        // reused buffers: this runs in the world's 20 Hz loop and must not allocate.
        self.masks.clear();
        if self.fleet_hosted {
            return self.truth_from_seen(out);
        }
        // Truth masks are u32: vehicles 0..32 (the live AP's per-vehicle view).
        for k in 0..self.k.min(32) {
            let masks = &mut self.masks;
            self.world.for_each_view(k, |o| {
                if let Some(m) = masks.iter_mut().find(|m| m.0 == o.id) {
                    m.1 |= 1 << k;
                    m.2 |= o.seen_by.mask();
                } else if masks.len() < masks.capacity() {
                    masks.push((o.id, 1 << k, o.seen_by.mask()));
                }
            });
        }
        let masks = &self.masks;
        fill_truth(&self.world, out, |o| {
            masks
                .iter()
                .find(|m| m.0 == o.id)
                .map(|m| (m.1, m.2))
                .unwrap_or((0, 0))
        });
    }
}

/// The world's objects into `out` (at most its capacity), `masks` giving each one's region
/// and seen masks: the truth of both the cloud and the fleet-hosted runs.
fn fill_truth(
    world: &invs_sim::World,
    out: &mut TruthList,
    mut masks: impl FnMut(&WorldObject) -> (u32, u32),
) {
    let cap = out.objects.len().min(TRUTH_CAPACITY);
    let mut n = 0;
    world.for_each_object(|o| {
        if n < cap {
            let (region, seen) = masks(&o);
            out.objects[n] = truth_object(
                &o.world_box,
                o.id,
                kind_code(o.kind),
                o.intelligent_index,
                region,
                seen,
            );
            n += 1;
        }
    });
    out.count = n as u32;
}

impl SimWorld {
    /// The truth of a fleet-hosted (noise-model or recorded) run, without casting a cloud: region mask bit k when the
    /// object's centre lies in vehicle k's detection region (as for clouds), seen mask bit k
    /// when k's visibility cast this frame reached it; vehicles k < 32 (the masks are u32).
    fn truth_from_seen(&mut self, out: &mut TruthList) {
        // `for_each_object` visits the active traffic slots in order.
        let mut slots = self
            .world
            .vehicles()
            .iter()
            .enumerate()
            .filter(|(_, v)| v.active)
            .map(|(slot, _)| slot);
        let seen_by_slot = &self.seen_by_slot;
        let world = &self.world;
        let k_masked = self.k.min(32);
        self.poses.clear();
        self.poses
            .extend((0..k_masked).map(|k| world.world_from_vehicle(k).inverse()));
        let poses = &self.poses;
        // Called for the objects in order up to the capacity: the slots stay in step.
        fill_truth(world, out, |o| {
            let seen = slots
                .next()
                .and_then(|slot| seen_by_slot.get(slot).copied())
                .unwrap_or(0);
            let mut region = 0u32;
            for (k, vehicle_from_world) in poses.iter().enumerate() {
                let own = o.intelligent_index == Some(k as u32);
                if !own && world.in_region(&vehicle_from_world.transform_box(&o.world_box)) {
                    region |= 1 << k;
                }
            }
            (region, seen)
        });
    }
}
