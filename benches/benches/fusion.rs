//! Fusion at the edge: one frame of 5 vehicles × 40 objects (the real-time case), and how the
//! time grows from 10 to 10 000 objects per frame at constant object density.
//!
//! Frames: M = n/5 true cars scattered at one car per 150 m², each seen by all 5 vehicles with
//! 0.3 m centre noise, 5 % size noise and 0.05 rad yaw noise, so clusters have ~5 members.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec3;
use invs_fusion::{FusedMap, Fuser, FusionConfig, Method, VehicleInput};
use invs_geometry::{Box3d, Detection, Pose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

const VEHICLES: usize = 5;

struct Frame {
    poses: [Pose; VEHICLES],
    objects: Vec<Vec<Detection>>,
}

fn frame(total_objects: usize, seed: u64) -> Frame {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cars = (total_objects / VEHICLES).max(1);
    let side_m = (cars as f64 * 150.0).sqrt();
    let truth: Vec<(f64, f64, f64)> = (0..cars)
        .map(|_| {
            (
                rng.random_range(0.0..side_m),
                rng.random_range(0.0..side_m),
                rng.random_range(-3.1..3.1),
            )
        })
        .collect();
    let poses: [Pose; VEHICLES] = std::array::from_fn(|k| {
        Pose::new(side_m * k as f64 / 4.0, side_m * 0.5, 0.0, k as f64 * 1.2)
    });
    let objects = poses
        .iter()
        .map(|pose| {
            let vehicle_from_world = pose.inverse();
            truth
                .iter()
                .map(|&(x, y, yaw)| {
                    let nx = x + rng.random_range(-0.3..0.3);
                    let ny = y + rng.random_range(-0.3..0.3);
                    let p = vehicle_from_world.transform_point_f64([nx, ny, 0.8]);
                    let s = 1.0 + rng.random_range(-0.05f32..0.05);
                    Detection::new(
                        Box3d::new(
                            Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32),
                            Vec3::new(4.4 * s, 1.85 * s, 1.6 * s),
                            (yaw - pose.yaw_rad + rng.random_range(-0.05..0.05)) as f32,
                        ),
                        rng.random_range(0.2..0.99),
                    )
                })
                .collect()
        })
        .collect();
    Frame { poses, objects }
}

fn inputs(f: &Frame) -> [VehicleInput<'_>; VEHICLES] {
    std::array::from_fn(|k| VehicleInput {
        vehicle_id: k as u32,
        world_from_vehicle: f.poses[k],
        objects: &f.objects[k],
    })
}

fn bench_realtime(c: &mut Criterion) {
    let f = frame(200, 1);
    let inp = inputs(&f);
    let mut g = c.benchmark_group("fusion_5x40");
    for method in Method::ALL {
        let mut fuser = Fuser::new(&FusionConfig::default()).unwrap();
        let mut out = FusedMap::new();
        g.bench_function(method.name(), |b| {
            b.iter(|| black_box(fuser.fuse(black_box(&inp), method, &mut out)))
        });
    }
    g.finish();
}

fn bench_scaling(c: &mut Criterion) {
    let mut g = c.benchmark_group("fusion_scaling_three_stage");
    g.sample_size(20);
    for n in [10usize, 100, 1000, 10_000] {
        let f = frame(n, 2);
        let inp = inputs(&f);
        let mut fuser = Fuser::new(&FusionConfig::default()).unwrap();
        let mut out = FusedMap::new();
        g.throughput(Throughput::Elements(n as u64));
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, _| {
            b.iter(|| black_box(fuser.fuse(black_box(&inp), Method::ThreeStage, &mut out)))
        });
    }
    g.finish();
}

criterion_group!(benches, bench_realtime, bench_scaling);
criterion_main!(benches);
