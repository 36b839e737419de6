//! Behaviour of the world as a whole: determinism, no overlaps, occlusion, hits on surfaces,
//! detection regions and poses.

mod common;

use glam::{Vec2, Vec3};
use invs_sim::map::rects_overlap;
use invs_sim::shapes::parts;
use invs_sim::{MIN_POINTS_SEEN, World};

#[test]
fn same_config_and_seed_give_identical_frames() {
    let mut a = common::world("smoke");
    let mut b = common::world("smoke");
    let (mut ca, mut cb) = (Vec::new(), Vec::new());
    for _ in 0..15 {
        for k in 0..a.num_intelligent() {
            a.scan_into(k, &mut ca);
            b.scan_into(k, &mut cb);
            let bytes =
                |c: &Vec<[f32; 4]>| c.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bytes(&ca), bytes(&cb));
            assert_eq!(
                serde_json::to_string(&a.vehicle_meta(k)).unwrap(),
                serde_json::to_string(&b.vehicle_meta(k)).unwrap()
            );
        }
        assert_eq!(a.world_truth(), b.world_truth());
        a.step();
        b.step();
    }
    // A different seed gives a different world.
    let c = common::world_with("smoke", |s| s.scenario.seed += 1);
    assert_ne!(common::world("smoke").world_truth(), c.world_truth());
}

fn assert_no_overlaps(name: &str) {
    assert_no_overlaps_in(name, common::world(name));
}

fn assert_no_overlaps_in(name: &str, mut w: World) {
    let frames = w.scenario().frames;
    let mut crossed = vec![false; w.num_intelligent()];
    let start_routes: Vec<u16> = (0..w.num_intelligent())
        .map(|k| w.vehicles()[k].route)
        .collect();
    for f in 0..frames {
        let vs = w.vehicles();
        for i in 0..vs.len() {
            if !vs[i].active {
                continue;
            }
            for j in (i + 1)..vs.len() {
                if !vs[j].active {
                    continue;
                }
                let (a, b) = (&vs[i], &vs[j]);
                assert!(
                    !rects_overlap(
                        a.pos_m,
                        a.yaw_rad,
                        a.half_xy(),
                        b.pos_m,
                        b.yaw_rad,
                        b.half_xy(),
                        0.0
                    ),
                    "{name} frame {f}: vehicles {} and {} overlap at {} / {}",
                    a.id,
                    b.id,
                    a.pos_m,
                    b.pos_m
                );
            }
            // No vehicle inside a building either.
            assert!(
                !w.map().in_building(vs[i].pos_m, 0.0),
                "{name} frame {f}: vehicle in a building"
            );
        }
        for (k, c) in crossed.iter_mut().enumerate() {
            let v = &w.vehicles()[k];
            let r = &w.map().routes[v.route as usize];
            *c |= v.route != start_routes[k] || v.s_m > r.start_s[2];
        }
        w.step();
    }
    assert_eq!(
        w.emergency_stops(),
        0,
        "{name}: the overlap guard had to step in"
    );
    assert!(
        w.respawns() >= 8,
        "{name}: traffic barely flows ({} respawns)",
        w.respawns()
    );
    let n_crossed = crossed.iter().filter(|c| **c).count();
    assert!(
        n_crossed * 2 >= crossed.len(),
        "{name}: only {n_crossed} of {} intelligent vehicles got through the junction",
        crossed.len()
    );
}

#[test]
fn no_two_vehicles_ever_overlap_in_the_crossroad() {
    assert_no_overlaps("crossroad");
}

#[test]
fn sixteen_intelligent_vehicles_fit_on_the_crossroad_and_never_overlap() {
    let w = common::world_with("crossroad", |c| c.traffic.intelligent_vehicles = 16);
    assert_eq!(w.num_intelligent(), 16);
    assert_no_overlaps_in("crossroad with K = 16", w);
}

#[test]
fn no_two_vehicles_ever_overlap_in_pretrain() {
    assert_no_overlaps("pretrain");
}

/// Does the BEV segment a→b cross an axis-aligned rectangle?
fn segment_hits_rect(a: Vec2, b: Vec2, c: Vec2, h: Vec2) -> bool {
    let steps = ((b - a).length() / 0.1).ceil() as usize;
    (0..=steps).any(|i| {
        let p = a + (b - a) * (i as f32 / steps as f32);
        let d = (p - c).abs();
        d.x < h.x && d.y < h.y
    })
}

#[test]
fn objects_behind_buildings_get_no_points_but_would_unoccluded() {
    let mut w = common::world("crossroad");
    let mut found = 0;
    for _ in 0..200 {
        for k in 0..w.num_intelligent() {
            let meta = w.vehicle_meta(k);
            let eye = Vec2::new(
                meta.world_from_vehicle.x_m as f32,
                meta.world_from_vehicle.y_m as f32,
            );
            for o in &meta.objects {
                assert!(
                    o.points <= o.points_unoccluded,
                    "more points than unoccluded"
                );
                assert!((0.0..=1.0).contains(&o.visibility));
                if o.points == 0 && o.points_unoccluded >= 20 {
                    let c = meta
                        .world_from_vehicle
                        .transform_point(o.vehicle_box.center_m)
                        .truncate();
                    if w.buildings()
                        .iter()
                        .any(|b| segment_hits_rect(eye, c, b.center, b.half))
                    {
                        found += 1;
                    }
                }
            }
        }
        for _ in 0..5 {
            w.step();
        }
    }
    assert!(found > 0, "no object hidden by a building in 1000 frames");
}

#[test]
fn objects_are_seen_by_several_vehicles() {
    let mut w = common::world("crossroad");
    let (mut multi, mut hd_frames) = (0, 0);
    for _ in 0..100 {
        let metas: Vec<_> = (0..w.num_intelligent())
            .map(|k| w.vehicle_meta(k))
            .collect();
        multi += metas
            .iter()
            .flat_map(|m| &m.objects)
            .filter(|o| o.seen_by.len() >= 2)
            .count();
        hd_frames += metas
            .iter()
            .any(|m| m.objects.iter().any(|o| o.seen_by.len() >= 3)) as usize;
        for m in &metas {
            for o in &m.objects {
                let me_sees = o.points >= MIN_POINTS_SEEN;
                assert_eq!(me_sees, o.seen_by.contains(&m.vehicle_index));
                assert!(w.in_region(&o.vehicle_box));
            }
        }
        for _ in 0..10 {
            w.step();
        }
    }
    assert!(
        multi > 100,
        "only {multi} object views seen by ≥ 2 vehicles"
    );
    assert!(
        hd_frames >= 10,
        "only {hd_frames} of 100 frames have an object seen by ≥ 3 vehicles"
    );
}

/// Distance from `p` (world) to the surface of an upright box, or +∞ when clearly away.
fn box_surface_distance(p: Vec3, c: Vec2, yaw: f32, half: Vec2, z: [f32; 2]) -> f32 {
    let d = p.truncate() - c;
    let (s, co) = yaw.sin_cos();
    let l = Vec2::new(d.x * co + d.y * s, -d.x * s + d.y * co);
    let (ex, ey) = (l.x.abs() - half.x, l.y.abs() - half.y);
    let zc = 0.5 * (z[0] + z[1]);
    let ez = (p.z - zc).abs() - 0.5 * (z[1] - z[0]);
    // Signed distance of a box: outside part + inside part.
    let out = Vec3::new(ex.max(0.0), ey.max(0.0), ez.max(0.0)).length();
    let inside = ex.max(ey).max(ez).min(0.0);
    (out + inside).abs()
}

#[test]
fn without_noise_every_point_lies_on_a_surface() {
    let mut w = common::world_with("crossroad", |s| {
        s.lidar.range_noise_sigma_m = 0.0;
        s.lidar.dropout = 0.0;
    });
    let mut cloud = Vec::new();
    let (mut ground, mut walls, mut cars) = (0usize, 0usize, 0usize);
    for _ in 0..4 {
        for k in 0..w.num_intelligent() {
            w.scan_into(k, &mut cloud);
            let pose = w.world_from_vehicle(k);
            for p in &cloud {
                let q = pose.transform_point(Vec3::new(p[0], p[1], p[2]));
                let tol = 2e-3 + 2e-5 * Vec3::new(p[0], p[1], p[2]).length();
                assert!((0.0..=1.0).contains(&p[3]), "intensity {}", p[3]);
                if q.z.abs() < tol {
                    ground += 1;
                    continue;
                }
                if w.buildings().iter().any(|b| {
                    box_surface_distance(q, b.center, 0.0, b.half, [0.0, b.height_m]) < tol
                }) {
                    walls += 1;
                    continue;
                }
                let on_car = w.vehicles().iter().enumerate().any(|(slot, v)| {
                    slot != k
                        && v.active
                        && parts(v.kind, v.size_m).iter().any(|part| {
                            let c = v.pos_m + Vec2::from_angle(v.yaw_rad) * part.center_xy_m[0];
                            box_surface_distance(
                                q,
                                c,
                                v.yaw_rad,
                                Vec2::from(part.half_xy_m),
                                part.z_m,
                            ) < tol
                        })
                });
                assert!(on_car, "point {q} of vehicle {k} lies on no surface");
                cars += 1;
            }
        }
        for _ in 0..50 {
            w.step();
        }
    }
    assert!(
        ground > 0 && walls > 0 && cars > 0,
        "ground {ground} walls {walls} cars {cars}"
    );
}

#[test]
fn points_are_inside_the_field_of_view_and_range() {
    let mut w = common::world("smoke");
    let lc = w.lidar_config().clone();
    let mut cloud = Vec::new();
    let n = w.scan_into(0, &mut cloud);
    assert_eq!(n, cloud.len());
    assert!(n > 1000 && n <= w.max_points_per_scan());
    for p in &cloud {
        let az = p[1].atan2(p[0]).to_degrees() as f64;
        assert!(
            az.abs() <= lc.horizontal_fov_deg / 2.0 + 1e-3,
            "azimuth {az}"
        );
        let r = Vec3::new(p[0], p[1], p[2]).length() as f64;
        assert!(r <= lc.range_m + 0.2, "range {r}");
        let el = (p[2] as f64 / r).asin().to_degrees();
        assert!(
            el <= lc.upper_fov_deg + 1e-2 && el >= lc.lower_fov_deg - 1e-2,
            "elevation {el}"
        );
    }
}

#[test]
fn a_full_circle_kitti_like_sensor_works() {
    let mut w = common::world_with("smoke", |s| {
        s.lidar.horizontal_fov_deg = 360.0;
        s.lidar.upper_fov_deg = 2.0;
        s.lidar.lower_fov_deg = -24.9;
        s.lidar.mount_height_m = 1.73;
        s.lidar.azimuth_step_deg = 0.17;
    });
    let mut cloud = Vec::new();
    let n = w.scan_into(0, &mut cloud);
    assert!(n > 60_000, "{n} points");
    // Points behind the sensor exist.
    assert!(cloud.iter().any(|p| p[0] < -5.0));
    let m = w.vehicle_meta(0);
    assert_eq!(m.frame, 0);
}

#[test]
fn dropout_removes_about_its_share_of_points() {
    let mut a = common::world("smoke");
    let mut b = common::world_with("smoke", |s| s.lidar.dropout = 0.2);
    let na = a.scan(0, |_, _| {}) as f64;
    let nb = b.scan(0, |_, _| {}) as f64;
    let kept = nb / na;
    assert!((kept - 0.8).abs() < 0.02, "kept {kept}");
    // Visibility stays 1 for an unoccluded object: dropout hits both counts alike.
    let m = b.vehicle_meta(0);
    for o in m.objects.iter().filter(|o| o.points_unoccluded > 0) {
        assert!(o.points <= o.points_unoccluded);
    }
}

#[test]
fn gps_noise_is_seeded_and_only_on_the_reported_pose() {
    let w = common::world("smoke");
    assert_eq!(w.world_from_vehicle(0), w.reported_world_from_vehicle(0));
    let mut n = common::world_with("smoke", |s| {
        s.traffic.gps_sigma_m = 0.5;
        s.traffic.gps_sigma_deg = 1.0;
    });
    let mut sum_sq = 0.0;
    let frames = 400;
    for _ in 0..frames {
        let (t, r) = (n.world_from_vehicle(0), n.reported_world_from_vehicle(0));
        assert_eq!(
            r,
            n.reported_world_from_vehicle(0),
            "same frame, same noise"
        );
        sum_sq += (r.x_m - t.x_m).powi(2);
        n.step();
    }
    let sigma = (sum_sq / frames as f64).sqrt();
    assert!((sigma - 0.5).abs() < 0.1, "measured σ {sigma}");
    assert_eq!(
        w.world_from_vehicle(0).x_m,
        common::world("smoke").world_from_vehicle(0).x_m
    );
}

#[test]
fn truth_boxes_are_consistent() {
    let mut w = common::world("crossroad");
    for _ in 0..30 {
        w.step();
    }
    let truth = w.world_truth();
    assert_eq!(truth.frame, 30);
    assert!((truth.time_s - 1.5).abs() < 1e-9);
    assert_eq!(
        truth
            .objects
            .iter()
            .filter(|o| o.intelligent_index.is_some())
            .count(),
        5
    );
    let mut ids: Vec<u32> = truth.objects.iter().map(|o| o.id).collect();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), truth.objects.len(), "ids are unique");
    for k in 0..w.num_intelligent() {
        let m = w.vehicle_meta(k);
        let me = truth.objects.iter().find(|o| o.id == m.object_id).unwrap();
        assert_eq!(me.intelligent_index, Some(k as u32));
        // The LiDAR is above the vehicle's centre.
        assert!((m.world_from_vehicle.x_m as f32 - me.world_box.center_m.x).abs() < 1e-4);
        for o in &m.objects {
            let wo = truth.objects.iter().find(|t| t.id == o.id).unwrap();
            let back = m.world_from_vehicle.transform_box(&o.vehicle_box);
            assert!((back.center_m - wo.world_box.center_m).length() < 1e-3);
            assert!((o.distance_m - o.vehicle_box.center_m.truncate().length()).abs() < 1e-4);
        }
    }
    let _ = World::new(
        &w.scenario().clone(),
        &w.traffic_config().clone(),
        &w.lidar_config().clone(),
    )
    .unwrap();
}

#[test]
fn world_is_send_and_clone() {
    fn assert_send<T: Send + Clone>() {}
    assert_send::<World>();
}

#[test]
fn two_block_channels_are_denser_above_as_the_hdl64e() {
    use invs_sim::config::ChannelLayout;
    let mut w = common::world_with("smoke", |s| {
        s.lidar.upper_fov_deg = 2.0;
        s.lidar.lower_fov_deg = -24.9;
        s.lidar.mount_height_m = 1.73;
        s.lidar.channel_layout = ChannelLayout::TwoBlocks;
    });
    let e = w.lidar_config().elevations_deg();
    assert_eq!(e.len(), 64);
    assert_eq!(e[0], 2.0);
    assert!((e[63] + 24.9).abs() < 1e-4, "{}", e[63]);
    let step = |i: usize| e[i] - e[i + 1];
    // KITTI's sensor: about 1/3° apart in the upper block, 1/2° in the lower, and one lower
    // step between them.
    assert!((step(0) - 0.3405).abs() < 1e-3 && (step(30) - step(0)).abs() < 1e-4);
    assert!((step(31) - 1.5 * step(0)).abs() < 1e-4 && (step(62) - step(31)).abs() < 1e-4);
    let mut cloud = Vec::new();
    assert!(w.scan_into(0, &mut cloud) > 10_000);
    for p in &cloud {
        let el = (p[2] / (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt())
            .asin()
            .to_degrees();
        assert!((-24.92..=2.02).contains(&el), "elevation {el}");
    }
    // The even layout keeps its spacing.
    let even = invs_sim::config::LidarConfig {
        upper_fov_deg: 2.0,
        lower_fov_deg: -24.9,
        ..Default::default()
    }
    .elevations_deg();
    assert!((even[0] - even[1] - 26.9 / 63.0).abs() < 1e-4);
}
