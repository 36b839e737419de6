//! Hand-written scene queries against parry, side by side in one run (issue 9, item 7): the
//! same inputs through both, so the ratio holds on a noisy machine.
//!
//! - `lidar_one_cloud`: one crossroad scan (frame 300, vehicle 0, 28 800 rays): the
//!   angular-grid caster vs parry3d (cuboids under a BVH + ground half-space, built per scan
//!   because the traffic moves; `parry3d_cast_only` reuses a built scene).
//! - `rects_overlap`: the traffic's separating-axis test vs parry3d's cuboid-cuboid test, on
//!   every vehicle pair of a crossroad frame (mostly far apart) and on near pairs.
//! - `bev_intersection_area`: the Sutherland–Hodgman clipper (f64) vs parry2d's convex-polygon
//!   intersection, on detection-like pairs (a truth box and a perturbed copy).
//!
//! `cargo bench -p invs-benches --bench parry_vs_hand -- --warm-up-time 1 --measurement-time 4`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use glam::{Vec2, Vec3};
use invs_geometry::{Box3d, bev_intersection_area, bev_intersection_area_parry};
use invs_scenario::Config;
use invs_sim::World;
use invs_sim::lidar::Caster;
use invs_sim::map::rects_overlap;
use invs_sim::scene::{Scene, rects_overlap_parry};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::path::Path;

fn crossroad_at(frame: u32) -> (Config, World) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/crossroad.toml");
    let (cfg, _) = Config::load(&path).expect("config/crossroad.toml");
    let mut w = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar).expect("world");
    for _ in 0..frame {
        w.step();
    }
    (cfg, w)
}

fn lidar(c: &mut Criterion) {
    let (cfg, w) = crossroad_at(300);
    let vehicles = w.vehicles().to_vec();
    let ego = vehicles
        .iter()
        .position(|v| v.intelligent == Some(0))
        .unwrap();
    let mut caster = Caster::new(&cfg.lidar, cfg.scenario.seed);
    let rays = caster.rays();
    let (mut on, mut alone) = (vec![0u32; vehicles.len()], vec![0u32; vehicles.len()]);
    let mut buf = vec![[0.0f32; 4]; rays];
    let me = &vehicles[ego];
    let origin = Vec3::new(me.pos_m.x, me.pos_m.y, cfg.lidar.mount_height_m as f32);
    let (sy, cy) = me.yaw_rad.sin_cos();
    let dirs: Vec<Vec3> = (0..rays)
        .map(|r| {
            let d = caster.ray_direction(r);
            Vec3::new(d.x * cy - d.y * sy, d.x * sy + d.y * cy, d.z)
        })
        .collect();
    let range = caster.range_m();
    let mut g = c.benchmark_group("parry_vs_hand/lidar_one_cloud");
    g.throughput(Throughput::Elements(rays as u64));
    g.bench_function("hand_caster", |b| {
        b.iter(|| {
            on.fill(0);
            alone.fill(0);
            black_box(caster.scan(
                &vehicles,
                ego,
                w.buildings(),
                1,
                &mut on,
                &mut alone,
                |i, p| buf[i] = p,
            ))
        })
    });
    let cast_all = |scene: &Scene, buf: &mut [[f32; 4]]| {
        let mut n = 0;
        for d in &dirs {
            if let Some((t, _)) = scene.cast(origin, *d, range) {
                let p = *d * t;
                buf[n] = [p.x, p.y, p.z, 0.0];
                n += 1;
            }
        }
        n
    };
    g.bench_function("parry3d_bvh", |b| {
        b.iter(|| {
            let scene = Scene::new(&vehicles, ego, w.buildings());
            black_box(cast_all(&scene, &mut buf))
        })
    });
    let scene = Scene::new(&vehicles, ego, w.buildings());
    g.bench_function("parry3d_cast_only", |b| {
        b.iter(|| black_box(cast_all(&scene, &mut buf)))
    });
    g.finish();
}

type Rect = (Vec2, f32, Vec2);

fn overlap_sets() -> [(&'static str, Vec<(Rect, Rect)>); 2] {
    let (_, w) = crossroad_at(300);
    let vs: Vec<Rect> = w
        .vehicles()
        .iter()
        .filter(|v| v.active)
        .map(|v| (v.pos_m, v.yaw_rad, v.half_xy()))
        .collect();
    let mut all = Vec::new();
    for i in 0..vs.len() {
        for j in i + 1..vs.len() {
            all.push((vs[i], vs[j]));
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let near = (0..666)
        .map(|_| {
            let a = (
                Vec2::ZERO,
                rng.random_range(-3.2..3.2),
                Vec2::new(2.4, 0.95),
            );
            let c = Vec2::new(rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0));
            (a, (c, rng.random_range(-3.2..3.2), Vec2::new(2.3, 0.9)))
        })
        .collect();
    [("crossroad_all_pairs", all), ("near_pairs", near)]
}

fn overlap(c: &mut Criterion) {
    let mut g = c.benchmark_group("parry_vs_hand/rects_overlap");
    for (name, pairs) in overlap_sets() {
        g.throughput(Throughput::Elements(pairs.len() as u64));
        let run = |f: fn(Vec2, f32, Vec2, Vec2, f32, Vec2, f32) -> bool| {
            pairs
                .iter()
                .filter(|((c1, y1, h1), (c2, y2, h2))| f(*c1, *y1, *h1, *c2, *y2, *h2, 0.3))
                .count()
        };
        assert_eq!(run(rects_overlap), run(rects_overlap_parry), "{name}");
        g.bench_function(format!("hand_sat/{name}"), |b| {
            b.iter(|| black_box(run(rects_overlap)))
        });
        g.bench_function(format!("parry3d/{name}"), |b| {
            b.iter(|| black_box(run(rects_overlap_parry)))
        });
    }
    g.finish();
}

fn iou_pairs() -> Vec<(Box3d, Box3d)> {
    let (_, w) = crossroad_at(300);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut out = Vec::new();
    for v in w.vehicles().iter().filter(|v| v.active) {
        let truth = Box3d::new(
            Vec3::new(v.pos_m.x, v.pos_m.y, 0.5 * v.size_m.z),
            v.size_m,
            v.yaw_rad,
        );
        for _ in 0..20 {
            let mut d = truth;
            d.center_m += Vec3::new(
                rng.random_range(-0.8..0.8),
                rng.random_range(-0.8..0.8),
                0.0,
            );
            d.size_m *= rng.random_range(0.9..1.1);
            d.yaw_rad += rng.random_range(-0.2..0.2);
            out.push((truth, d));
        }
    }
    out
}

fn bev_area(c: &mut Criterion) {
    let pairs = iou_pairs();
    let sum = |f: fn(&Box3d, &Box3d) -> f64| pairs.iter().map(|(a, b)| f(a, b)).sum::<f64>();
    let (h, p) = (sum(bev_intersection_area), sum(bev_intersection_area_parry));
    assert!((h - p).abs() < 1e-3 * h, "hand {h} parry {p}");
    let mut g = c.benchmark_group("parry_vs_hand/bev_intersection_area");
    g.throughput(Throughput::Elements(pairs.len() as u64));
    g.bench_function("hand_clip_f64", |b| {
        b.iter(|| black_box(sum(bev_intersection_area)))
    });
    g.bench_function("parry2d", |b| {
        b.iter(|| black_box(sum(bev_intersection_area_parry)))
    });
    g.finish();
}

criterion_group!(benches, lidar, overlap, bev_area);
criterion_main!(benches);
