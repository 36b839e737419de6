//! parry3d as the oracle of the simulator's hand-written scene queries, which stay on the hot
//! path because they are faster (BENCHMARKS.md): every ray of the angular-grid caster against
//! a parry3d ray cast on the same scene, and the separating-axis overlap test against parry3d's
//! cuboid intersection.

mod common;

use glam::{Vec2, Vec3};
use invs_sim::lidar::Caster;
use invs_sim::map::rects_overlap;
use invs_sim::scene::{Scene, rects_overlap_parry};
use proptest::prelude::*;

/// `p` (world frame) lies within `eps` of an edge of some shape of `scene`: a ray through it
/// grazes that shape, where two exact casters may rightly disagree about hit or miss.
fn on_an_edge(scene: &Scene, p: Vec3, eps: f32) -> bool {
    scene.shapes().iter().any(|(pose, c, _)| {
        let q = pose.inverse_transform_point(p);
        let h = c.half_extents;
        let d = (q.abs() - h).to_array();
        let near = d.iter().filter(|x| x.abs() <= eps).count();
        d.iter().all(|&x| x <= eps) && near >= 2
    })
}

/// Casts every LiDAR of the crossroad at several frames with noise and dropout off and
/// compares each ray's nearest hit (range and owner) with parry3d.
#[test]
fn caster_agrees_with_parry_ray_by_ray_on_the_crossroad() {
    let mut s = common::sections("crossroad");
    s.lidar.range_noise_sigma_m = 0.0;
    s.lidar.dropout = 0.0;
    let mut w = invs_sim::World::new(&s.scenario, &s.traffic, &s.lidar).unwrap();
    let mut caster = Caster::new(&s.lidar, 7);
    let mount = s.lidar.mount_height_m as f32;
    let (mut rays, mut hits, mut grazing) = (0usize, 0usize, 0usize);
    let mut max_dt = 0.0f32;
    for target in [0u32, 120, 300, 520] {
        while w.frame() < target {
            w.step();
        }
        let vehicles = w.vehicles().to_vec();
        let slots = vehicles.len();
        for k in 0..w.num_intelligent() as u32 {
            let ego = vehicles
                .iter()
                .position(|v| v.intelligent == Some(k))
                .unwrap();
            let (mut on, mut alone) = (vec![0u32; slots], vec![0u32; slots]);
            caster.scan(
                &vehicles,
                ego,
                w.buildings(),
                1,
                &mut on,
                &mut alone,
                |_, _| {},
            );
            let scene = Scene::new(&vehicles, ego, w.buildings());
            let me = &vehicles[ego];
            let origin = Vec3::new(me.pos_m.x, me.pos_m.y, mount);
            let (sy, cy) = me.yaw_rad.sin_cos();
            for ray in 0..caster.rays() {
                let d = caster.ray_direction(ray);
                let dir = Vec3::new(d.x * cy - d.y * sy, d.x * sy + d.y * cy, d.z);
                let hand = caster.last_hit(ray);
                let oracle = scene.cast(origin, dir, caster.range_m());
                rays += 1;
                hits += hand.is_some() as usize;
                let agree = match (hand, oracle) {
                    (None, None) => true,
                    (Some((t0, h0)), Some((t1, h1))) if h0 == h1 && (t0 - t1).abs() <= 1e-3 => {
                        max_dt = max_dt.max((t0 - t1).abs());
                        true
                    }
                    _ => false,
                };
                if agree {
                    continue;
                }
                // Only a ray that grazes an edge may differ, and only there.
                let t = [hand, oracle]
                    .iter()
                    .flatten()
                    .map(|h| h.0)
                    .fold(f32::INFINITY, f32::min);
                let p = origin + dir * t;
                assert!(
                    on_an_edge(&scene, p, 2e-3),
                    "frame {target}, vehicle {k}, ray {ray}: caster {hand:?}, parry {oracle:?}"
                );
                grazing += 1;
            }
        }
    }
    assert!(hits > rays / 2, "{hits} hits of {rays} rays");
    // Grazing rays are rare: a handful per scan at most.
    assert!(grazing * 1000 < rays, "{grazing} grazing rays of {rays}");
    eprintln!(
        "{rays} rays, {hits} hits, {grazing} grazing an edge, max range difference {max_dt:e} m"
    );
}

/// `true` when the hand test's verdict is clear: the largest separation over the four axes
/// is not within `eps` of zero (touching rectangles may go either way in floating point).
fn clear_verdict(c1: Vec2, y1: f32, h1: Vec2, c2: Vec2, y2: f32, h2: Vec2, m: f32) -> bool {
    let (h1, h2) = (h1 + Vec2::splat(m * 0.5), h2 + Vec2::splat(m * 0.5));
    let (a1, a2) = (Vec2::from_angle(y1), Vec2::from_angle(y2));
    let d = c2 - c1;
    let sep = [a1, a1.perp(), a2, a2.perp()]
        .into_iter()
        .map(|ax| {
            let p1 = h1.x * a1.dot(ax).abs() + h1.y * a1.perp().dot(ax).abs();
            let p2 = h2.x * a2.dot(ax).abs() + h2.y * a2.perp().dot(ax).abs();
            d.dot(ax).abs() - p1 - p2
        })
        .fold(f32::NEG_INFINITY, f32::max);
    sep.abs() > 1e-3
}

proptest! {
    #[test]
    fn rects_overlap_agrees_with_parry(
        x in -12.0f32..12.0, y in -12.0f32..12.0,
        y1 in -3.2f32..3.2, y2 in -3.2f32..3.2,
        l1 in 0.5f32..8.0, w1 in 0.5f32..3.0, l2 in 0.5f32..8.0, w2 in 0.5f32..3.0,
        m in 0.0f32..1.0,
    ) {
        let (c1, c2) = (Vec2::ZERO, Vec2::new(x, y));
        let (h1, h2) = (Vec2::new(l1, w1) * 0.5, Vec2::new(l2, w2) * 0.5);
        prop_assume!(clear_verdict(c1, y1, h1, c2, y2, h2, m));
        prop_assert_eq!(
            rects_overlap(c1, y1, h1, c2, y2, h2, m),
            rects_overlap_parry(c1, y1, h1, c2, y2, h2, m)
        );
    }
}
