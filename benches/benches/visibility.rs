//! The coarse visibility cast that feeds noise-model vehicles (`World::seen_by`) against the
//! LiDAR scan it stands in for (`World::scan_into`), on the crossroad (5 intelligent + 32 other
//! vehicles), and the noise model's sampling of one vehicle's list.
//!
//! `cargo bench -p invs-benches --bench visibility`

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use invs_perception::noise_model::NoiseModel;
use std::hint::black_box;
use std::path::Path;

fn seen_by_vs_scan(c: &mut Criterion) {
    let mut g = c.benchmark_group("sim/visibility");
    for frame in [0u32, 300, 700] {
        let mut w = invs_benches::crossroad_at(frame);
        let mut seen = Vec::with_capacity(w.vehicles().len());
        g.bench_with_input(
            BenchmarkId::new("seen_by_one_vehicle", frame),
            &frame,
            |b, _| {
                b.iter(|| {
                    w.seen_by(0, &mut seen);
                    black_box(seen.len())
                })
            },
        );
        let mut cloud = Vec::with_capacity(w.max_points_per_scan());
        g.bench_with_input(
            BenchmarkId::new("scan_into_one_vehicle", frame),
            &frame,
            |b, _| b.iter(|| black_box(w.scan_into(0, &mut cloud))),
        );
    }
    g.finish();
}

fn sample(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/noise_model.json");
    let model = NoiseModel::load(&path).expect("models/noise_model.json");
    let w = invs_benches::crossroad_at(300);
    let mut seen = Vec::new();
    w.seen_by(0, &mut seen);
    let truth = invs_benches::seen_truths(&seen);
    let mut out = Vec::with_capacity(64);
    let mut seed = 0u64;
    c.bench_function("perception/noise_model_sample_one_vehicle/300", |b| {
        b.iter(|| {
            seed += 1;
            model.sample(&truth, seed, &mut out);
            black_box(out.len())
        })
    });
}

criterion_group!(benches, seen_by_vs_scan, sample);
criterion_main!(benches);
