//! The simulator's scene in parry3d: every building and every vehicle part as a cuboid under a
//! BVH, the road as a half-space. It answers ray casts ray by ray and overlap tests shape by
//! shape, with no knowledge of the sensor's angular grid.
//!
//! The hot paths keep their hand-written twins, because those are faster (measured side by side
//! in `benches/benches/parry_vs_hand.rs`, figures in BENCHMARKS.md): the angular-grid caster of
//! [`crate::lidar`] and the separating-axis test [`crate::map::rects_overlap`]. This module is
//! their oracle in the property tests and their opponent in the benchmark.

use crate::building::Building;
use crate::lidar::Hit;
use crate::shapes;
use crate::traffic::Vehicle;
use glam::{Vec2, Vec3};
use parry3d::bounding_volume::Aabb;
use parry3d::math::Pose;
use parry3d::partitioning::{Bvh, BvhBuildStrategy};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::{Cuboid, HalfSpace};

/// The buildings and the active vehicles (but one: the sensor's own) as parry shapes.
#[derive(Debug, Clone)]
pub struct Scene {
    shapes: Vec<(Pose, Cuboid, Hit)>,
    bvh: Bvh,
    ground: HalfSpace,
}

/// An upright box: footprint centre, heading, half extents in the plane, z range.
fn upright(center: Vec2, yaw: f32, half: Vec2, z: [f32; 2]) -> (Pose, Cuboid) {
    let pose = Pose::new(
        Vec3::new(center.x, center.y, 0.5 * (z[0] + z[1])),
        Vec3::new(0.0, 0.0, yaw),
    );
    (
        pose,
        Cuboid::new(Vec3::new(half.x, half.y, 0.5 * (z[1] - z[0]))),
    )
}

impl Scene {
    /// The scene as the LiDAR of `vehicles[skip]` sees it (it does not see its own vehicle);
    /// `skip = usize::MAX` keeps every vehicle.
    pub fn new(vehicles: &[Vehicle], skip: usize, buildings: &[Building]) -> Scene {
        let mut shapes = Vec::with_capacity(buildings.len() + 2 * vehicles.len());
        for b in buildings {
            let (p, c) = upright(b.center, 0.0, b.half, [0.0, b.height_m]);
            shapes.push((p, c, Hit::Building));
        }
        for (slot, v) in vehicles.iter().enumerate() {
            if slot == skip || !v.active {
                continue;
            }
            let fwd = Vec2::from_angle(v.yaw_rad);
            for part in shapes::parts(v.kind, v.size_m) {
                let c = v.pos_m + fwd * part.center_xy_m[0];
                let (p, cu) = upright(c, v.yaw_rad, Vec2::from(part.half_xy_m), part.z_m);
                shapes.push((p, cu, Hit::Vehicle(slot as u32)));
            }
        }
        let aabbs: Vec<Aabb> = shapes.iter().map(|(p, c, _)| c.aabb(p)).collect();
        Scene {
            bvh: Bvh::from_leaves(BvhBuildStrategy::Binned, &aabbs),
            shapes,
            ground: HalfSpace::new(Vec3::Z),
        }
    }

    /// The nearest surface along the ray from `origin` with unit direction `dir` within
    /// `max_m`: range (m) and what it is.
    pub fn cast(&self, origin: Vec3, dir: Vec3, max_m: f32) -> Option<(f32, Hit)> {
        let ray = Ray::new(origin, dir);
        let ground = self
            .ground
            .cast_ray(&Pose::IDENTITY, &ray, max_m, true)
            .map(|t| (t, Hit::Ground));
        let best = ground.map_or(max_m, |g| g.0);
        let obj = self.bvh.cast_ray(&ray, best, |i, best| {
            let (p, c, _) = &self.shapes[i as usize];
            c.cast_ray(p, &ray, best, true)
        });
        match obj {
            Some((i, t)) if ground.is_none_or(|g| t < g.0) => Some((t, self.shapes[i as usize].2)),
            _ => ground,
        }
    }

    /// The shapes, as (pose, cuboid, owner): for oracles that need the geometry itself.
    pub fn shapes(&self) -> &[(Pose, Cuboid, Hit)] {
        &self.shapes
    }
}

/// [`crate::map::rects_overlap`] by parry3d: the two rectangles grown by `margin` as 1 m high
/// cuboids on the road, intersection-tested.
pub fn rects_overlap_parry(
    c1: Vec2,
    yaw1: f32,
    h1: Vec2,
    c2: Vec2,
    yaw2: f32,
    h2: Vec2,
    margin: f32,
) -> bool {
    let grow = Vec2::splat(margin * 0.5);
    let (p1, s1) = upright(c1, yaw1, h1 + grow, [0.0, 1.0]);
    let (p2, s2) = upright(c2, yaw2, h2 + grow, [0.0, 1.0]);
    // The cuboid-cuboid test itself, not the shape dispatcher: parry at its fastest.
    parry3d::query::details::intersection_test_cuboid_cuboid(&p1.inv_mul(&p2), &s1, &s2)
}
