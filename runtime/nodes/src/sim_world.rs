//! The simulator (`invs_sim::World`) as the world node's [`WorldSource`].

use super::world::{WorldSource, truth_object};
use anyhow::Context;
use invs_msgs::{MAX_VEHICLES, TRUTH_CAPACITY, TeacherList, TeacherObject, TruthList};
use invs_scenario::Config;
use invs_sim::truth::VehicleKind;

pub struct SimWorld {
    world: invs_sim::World,
    k: usize,
    /// `(object id, region mask, seen mask)` of the current frame, reused between frames.
    masks: Vec<(u32, u32, u32)>,
}

/// A fresh world at frame 0 from the config's scenario, traffic and LiDAR sections.
pub fn make(cfg: &Config) -> anyhow::Result<SimWorld> {
    let world = invs_sim::World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)
        .with_context(|| format!("cannot build the world of scenario {:?}", cfg.scenario.name))?;
    Ok(SimWorld {
        world,
        k: cfg.traffic.intelligent_vehicles as usize,
        masks: Vec::with_capacity(TRUTH_CAPACITY),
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
    fn truth(&mut self, out: &mut TruthList) {
        // Which vehicle's region holds each object and whose cloud sees it (≥ 5 points), in
        // reused buffers: this runs in the world's 20 Hz loop and must not allocate.
        self.masks.clear();
        for k in 0..self.k.min(MAX_VEHICLES) {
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
        let cap = out.objects.len().min(TRUTH_CAPACITY);
        let mut n = 0;
        let masks = &self.masks;
        self.world.for_each_object(|o| {
            if n < cap {
                let (region, seen) = masks
                    .iter()
                    .find(|m| m.0 == o.id)
                    .map(|m| (m.1, m.2))
                    .unwrap_or((0, 0));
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
}
