//! Federated learning at the edge and KD labels on a vehicle.
//!
//! Models: 0.3 M parameters (the detector's size, DESIGN.md §5), K = 5 clients whose weights are
//! g plus uniform noise of ±0.01. EDFL: one 28 k-point cloud (40 cars × 30 points plus clutter,
//! shuffled) and a 40-box global map. `round_fedavg` = open, 5 × validate + keep, FedAvg, delta.

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use glam::Vec3;
use invs_geometry::{Box3d, Detection, Pose};
use invs_learning::wire::{decode_update, encode_update_into};
use invs_learning::{
    Aggregator, EdflParams, FlServer, GlobalModel, Manifest, ModelUpdate, RoundPolicy, TensorSpec,
    ValidationConfig, edfl_labels, fedavg_into, median_into, trimmed_mean_into, validate_update,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;
use std::sync::Arc;

const PARAMS: usize = 300_000;
const CLIENTS: usize = 5;

fn setup() -> (GlobalModel, Vec<ModelUpdate>) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    // A few tensors, like a detector, summing to 0.3 M values.
    let shapes: [&[usize]; 4] = [&[27, 64, 64], &[27, 64, 64], &[27, 64, 32], &[23_520]];
    let specs = shapes
        .iter()
        .enumerate()
        .map(|(i, s)| TensorSpec {
            name: format!("layer{i}.weight"),
            shape: s.to_vec(),
        })
        .collect();
    let m = Arc::new(Manifest::new(specs).unwrap());
    assert_eq!(m.total_len(), PARAMS);
    let g: Vec<f32> = (0..PARAMS).map(|_| rng.random_range(-0.1..0.1)).collect();
    let ups = (0..CLIENTS)
        .map(|k| {
            let p = g
                .iter()
                .map(|v| v + rng.random_range(-0.01..0.01))
                .collect();
            ModelUpdate::from_flat(k as u32, 0, 170, Arc::clone(&m), p).unwrap()
        })
        .collect();
    (GlobalModel::new(m, g).unwrap(), ups)
}

fn bench_aggregation(c: &mut Criterion) {
    let (g, ups) = setup();
    let models: Vec<&[f32]> = ups.iter().map(|u| u.params.as_slice()).collect();
    let n = vec![170u64; CLIENTS];
    let mut out = vec![0.0f32; PARAMS];
    let mut grp = c.benchmark_group("learning");
    grp.throughput(Throughput::Elements((PARAMS * CLIENTS) as u64));
    grp.bench_function("fedavg_5x0.3M", |b| {
        b.iter(|| fedavg_into(black_box(&models), &n, &mut out).unwrap())
    });
    grp.bench_function("median_5x0.3M", |b| {
        b.iter(|| median_into(black_box(&models), &mut out).unwrap())
    });
    grp.bench_function("trimmed_mean_0.2_5x0.3M", |b| {
        b.iter(|| trimmed_mean_into(black_box(&models), 0.2, &mut out).unwrap())
    });
    grp.throughput(Throughput::Elements(PARAMS as u64));
    let cfg = ValidationConfig::default();
    grp.bench_function("validate_update_0.3M", |b| {
        b.iter(|| validate_update(black_box(&ups[0]), &g, &cfg).unwrap())
    });
    let mut buf = Vec::new();
    grp.bench_function("encode_update_0.3M", |b| {
        b.iter(|| encode_update_into(black_box(&ups[0]), &mut buf))
    });
    encode_update_into(&ups[0], &mut buf);
    grp.bench_function("decode_update_0.3M", |b| {
        b.iter(|| decode_update(black_box(&buf), &g.manifest).unwrap())
    });
    grp.throughput(Throughput::Elements((PARAMS * CLIENTS) as u64));
    grp.bench_function("round_fedavg_5x0.3M", |b| {
        b.iter_batched(
            || {
                let s = FlServer::new(g.clone(), Aggregator::FedAvg, cfg, RoundPolicy::default());
                (s, ups.clone())
            },
            |(mut s, ups)| {
                s.open_round(&[0, 1, 2, 3, 4]).unwrap();
                for u in ups {
                    s.submit(u).unwrap();
                }
                s.close_round().unwrap()
            },
            BatchSize::LargeInput,
        )
    });
    grp.finish();
}

fn bench_edfl(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let pose = Pose::new(40.0, -10.0, 2.5, 0.6);
    // 28 k points: ground and clutter over the front region, plus ~30 points on each box.
    let boxes: Vec<Box3d> = (0..40)
        .map(|_| {
            Box3d::new(
                Vec3::new(
                    rng.random_range(3.0..78.0),
                    rng.random_range(-38.0..38.0),
                    -1.7,
                ),
                Vec3::new(4.5, 1.9, 1.6),
                rng.random_range(-3.1..3.1),
            )
        })
        .collect();
    let mut cloud: Vec<[f32; 4]> = Vec::with_capacity(28_000);
    for b in &boxes {
        for _ in 0..30 {
            cloud.push([
                b.center_m.x + rng.random_range(-1.0..1.0),
                b.center_m.y + rng.random_range(-0.6..0.6),
                b.center_m.z + rng.random_range(-0.5..0.5),
                0.3,
            ]);
        }
    }
    while cloud.len() < 28_000 {
        cloud.push([
            rng.random_range(0.0..80.0),
            rng.random_range(-40.0..40.0),
            rng.random_range(-2.5..1.0),
            0.1,
        ]);
    }
    // Scan order, not box order: a box's points are spread through the cloud.
    for i in (1..cloud.len()).rev() {
        cloud.swap(i, rng.random_range(0..=i));
    }
    let map: Vec<Detection> = boxes
        .iter()
        .map(|b| Detection::new(pose.transform_box(b), 0.8))
        .collect();
    let p = EdflParams::default();
    let mut out = Vec::with_capacity(64);
    let mut ignore = Vec::with_capacity(64);
    let mut grp = c.benchmark_group("learning");
    grp.bench_function("edfl_labels_40boxes_28kpts", |b| {
        b.iter(|| {
            out.clear();
            ignore.clear();
            edfl_labels(black_box(&map), &pose, &cloud, &p, &mut out, &mut ignore)
        })
    });
    grp.finish();
}

criterion_group!(benches, bench_aggregation, bench_edfl);
criterion_main!(benches);
