//! parry3d as the oracle of the simulator's hand-written scene queries, which stay on the hot
//! path because they are faster (BENCHMARKS.md): every ray of the angular-grid caster against
//! a parry3d ray cast on the same scene, and the separating-axis overlap test against parry3d's
//! cuboid intersection.

mod common;

use glam::{Vec2, Vec3};
use invs_sim::building::Building;
use invs_sim::config::LidarConfig;
use invs_sim::lidar::Caster;
use invs_sim::map::rects_overlap;
use invs_sim::scene::{Scene, rects_overlap_parry};
use invs_sim::traffic::Vehicle;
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

/// What one scan's comparison found.
#[derive(Debug, Default)]
struct Tally {
    rays: usize,
    hits: usize,
    grazing: usize,
    max_dt_m: f32,
}

/// Casts the LiDAR of `vehicles[ego]` with `caster` and compares each ray's nearest hit
/// (range and owner) with parry3d on the same scene. `Err` names the first ray that differs
/// away from an edge.
fn compare_scan(
    caster: &mut Caster,
    vehicles: &[Vehicle],
    ego: usize,
    buildings: &[Building],
    mount_m: f32,
    tally: &mut Tally,
) -> Result<(), String> {
    let slots = vehicles.len();
    let (mut on, mut alone) = (vec![0u32; slots], vec![0u32; slots]);
    caster.scan(vehicles, ego, buildings, 1, &mut on, &mut alone, |_, _| {});
    let scene = Scene::new(vehicles, ego, buildings);
    let me = &vehicles[ego];
    let origin = Vec3::new(me.pos_m.x, me.pos_m.y, mount_m);
    let (sy, cy) = me.yaw_rad.sin_cos();
    for ray in 0..caster.rays() {
        let d = caster.ray_direction(ray);
        let dir = Vec3::new(d.x * cy - d.y * sy, d.x * sy + d.y * cy, d.z);
        let hand = caster.last_hit(ray);
        let oracle = scene.cast(origin, dir, caster.range_m());
        tally.rays += 1;
        tally.hits += hand.is_some() as usize;
        match (hand, oracle) {
            (None, None) => continue,
            (Some((t0, h0)), Some((t1, h1))) if h0 == h1 && (t0 - t1).abs() <= 1e-3 => {
                tally.max_dt_m = tally.max_dt_m.max((t0 - t1).abs());
                continue;
            }
            _ => {}
        }
        // Only a ray that grazes an edge may differ, and only there.
        let t = [hand, oracle]
            .iter()
            .flatten()
            .map(|h| h.0)
            .fold(f32::INFINITY, f32::min);
        if !on_an_edge(&scene, origin + dir * t, 2e-3) {
            return Err(format!("ray {ray}: caster {hand:?}, parry {oracle:?}"));
        }
        tally.grazing += 1;
    }
    Ok(())
}

/// Casts every LiDAR of the crossroad at several frames with noise and dropout off and
/// compares each ray with parry3d.
#[test]
fn caster_agrees_with_parry_ray_by_ray_on_the_crossroad() {
    let mut s = common::sections("crossroad");
    s.lidar.range_noise_sigma_m = 0.0;
    s.lidar.dropout = 0.0;
    let mut w = invs_sim::World::new(&s.scenario, &s.traffic, &s.lidar).unwrap();
    let mut caster = Caster::new(&s.lidar, 7);
    let mount = s.lidar.mount_height_m as f32;
    let mut tally = Tally::default();
    for target in [0u32, 120, 300, 520] {
        while w.frame() < target {
            w.step();
        }
        let vehicles = w.vehicles().to_vec();
        for k in 0..w.num_intelligent() as u32 {
            let ego = vehicles
                .iter()
                .position(|v| v.intelligent == Some(k))
                .unwrap();
            compare_scan(
                &mut caster,
                &vehicles,
                ego,
                w.buildings(),
                mount,
                &mut tally,
            )
            .unwrap_or_else(|e| panic!("frame {target}, vehicle {k}, {e}"));
        }
    }
    assert!(tally.hits > tally.rays / 2, "{tally:?}");
    // Grazing rays are rare: a handful per scan at most.
    assert!(tally.grazing * 1000 < tally.rays, "{tally:?}");
    eprintln!("crossroad: {tally:?}");
}

/// A random scene around a 360° sensor: vehicles of the smoke scenario moved to random places
/// and headings, axis-aligned buildings of random size, none covering the sensor.
fn random_scene() -> impl Strategy<Value = (Vec<Vehicle>, Vec<Building>, f32)> {
    let place = (-40.0f32..40.0, -40.0f32..40.0, -3.2f32..3.2);
    let block = (
        -60.0f32..60.0,
        -60.0f32..60.0,
        1.0f32..15.0,
        1.0f32..15.0,
        2.0f32..25.0,
    );
    (
        proptest::collection::vec(place, 1..12),
        proptest::collection::vec(block, 0..8),
        -3.2f32..3.2,
    )
        .prop_map(|(places, blocks, ego_yaw)| {
            let w = common::world("smoke");
            let mut vehicles: Vec<Vehicle> = w.vehicles().to_vec();
            // Only the ego and the vehicles placed below take part.
            vehicles.iter_mut().for_each(|v| v.active = false);
            vehicles[0].pos_m = Vec2::ZERO;
            vehicles[0].yaw_rad = ego_yaw;
            vehicles[0].active = true;
            for (v, (x, y, yaw)) in vehicles.iter_mut().skip(1).zip(places) {
                v.active = Vec2::new(x, y).length() > 6.0;
                v.pos_m = Vec2::new(x, y);
                v.yaw_rad = yaw;
            }
            let buildings = blocks
                .into_iter()
                .map(|(x, y, hx, hy, h)| Building {
                    center: Vec2::new(x, y),
                    half: Vec2::new(hx, hy),
                    height_m: h,
                })
                .filter(|b| b.center.x.abs() > b.half.x + 1.0 || b.center.y.abs() > b.half.y + 1.0)
                .collect();
            (vehicles, buildings, ego_yaw)
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    /// The caster's angular windows, the wrap-around at the back and the z slabs, on scenes
    /// the crossroad never makes: parry3d, ray by ray.
    #[test]
    fn caster_agrees_with_parry_on_random_scenes((vehicles, buildings, _) in random_scene()) {
        let lidar = LidarConfig {
            channels: 24,
            horizontal_fov_deg: 360.0,
            azimuth_step_deg: 1.0,
            range_noise_sigma_m: 0.0,
            dropout: 0.0,
            ..LidarConfig::default()
        };
        let mut caster = Caster::new(&lidar, 3);
        let mut tally = Tally::default();
        let r = compare_scan(&mut caster, &vehicles, 0, &buildings, 2.5, &mut tally);
        prop_assert!(r.is_ok(), "{:?}", r);
        prop_assert!(tally.grazing * 100 <= tally.rays, "{:?}", tally);
    }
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
