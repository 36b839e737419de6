//! Simulator hot paths on the crossroad scenario: the five LiDAR scans of one frame (the
//! target is ≤ 8 ms on one core), one scan, one traffic step (≤ 0.2 ms) and the per-frame truth.
//!
//! `cargo bench -p invs-benches --bench sim_lidar`

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use std::hint::black_box;

fn lidar(c: &mut Criterion) {
    let mut g = c.benchmark_group("sim/lidar");
    for frame in [0u32, 300, 700] {
        let mut w = invs_benches::crossroad_at(frame);
        let k_n = w.num_intelligent();
        let mut buf = vec![[0.0f32; 4]; w.max_points_per_scan()];
        g.throughput(Throughput::Elements((w.max_points_per_scan() * k_n) as u64));
        g.bench_with_input(
            BenchmarkId::new("crossroad_all_clouds", frame),
            &frame,
            |b, _| {
                b.iter(|| {
                    let mut n = 0;
                    for k in 0..k_n {
                        n += w.scan(k, |i, p| buf[i] = p);
                    }
                    black_box(n)
                })
            },
        );
    }
    let mut w = invs_benches::crossroad_at(300);
    let mut buf = vec![[0.0f32; 4]; w.max_points_per_scan()];
    g.throughput(Throughput::Elements(w.max_points_per_scan() as u64));
    g.bench_function("crossroad_one_cloud/300", |b| {
        b.iter(|| black_box(w.scan(0, |i, p| buf[i] = p)))
    });
    g.finish();
}

fn traffic(c: &mut Criterion) {
    let mut w = invs_benches::crossroad_at(300);
    c.bench_function("sim/traffic/crossroad_step", |b| b.iter(|| w.step()));
    let mut w = invs_benches::crossroad_at(300);
    let k_n = w.num_intelligent();
    for k in 0..k_n {
        w.scan(k, |_, _| {});
    }
    c.bench_function("sim/truth/crossroad_meta_all_vehicles", |b| {
        b.iter(|| {
            for k in 0..k_n {
                black_box(w.vehicle_meta(k));
            }
            black_box(w.world_truth())
        })
    });
}

criterion_group!(benches, lidar, traffic);
criterion_main!(benches);
