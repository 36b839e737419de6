//! After warm-up, `NoiseModel::sample` allocates nothing (a noise-model vehicle calls it every
//! frame). Its own test binary because it installs a counting global allocator.

use glam::Vec3;
use invs_geometry::{Box3d, Detection};
use invs_perception::noise_model::{FitOptions, NoiseModelFit, Provenance, SeenTruth};

#[global_allocator]
static GLOBAL: invs_alloc_count::CountingAlloc = invs_alloc_count::CountingAlloc;

#[test]
fn sample_allocates_nothing_after_warm_up() {
    let seen: Vec<SeenTruth> = (0..20)
        .map(|i| {
            let r = 6.0 + 4.5 * i as f32;
            SeenTruth {
                box_m: Box3d::new(Vec3::new(r, 0.0, -1.8), Vec3::new(4.6, 1.85, 1.45), 0.1),
                range_m: r,
                visible_fraction: 1.0 - 0.04 * i as f32,
            }
        })
        .collect();
    // A model with hits and false positives at every range: every detection its own FP too.
    let mut fit = NoiseModelFit::new(FitOptions::default());
    for f in 0..50 {
        let mut dets: Vec<Detection> = seen
            .iter()
            .filter(|_| f % 3 != 0)
            .map(|s| Detection::new(s.box_m, 0.7))
            .collect();
        dets.extend(seen.iter().map(|s| {
            let mut b = s.box_m;
            b.center_m.y += 10.0;
            Detection::new(b, 0.2)
        }));
        fit.add_frame(&seen, &[], &dets);
    }
    let model = fit.finish(Provenance::default(), "test");
    let mut out = Vec::with_capacity(256);
    model.sample(&seen, 1, &mut out);
    let mut total = 0;
    let (_, n) = invs_alloc_count::counted(|| {
        for seed in 0..200 {
            model.sample(&seen, seed, &mut out);
            total += out.len();
        }
    });
    assert!(total > 200 * 20, "{total}");
    assert_eq!(n, 0, "sample allocated {n} times");
}
