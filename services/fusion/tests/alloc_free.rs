//! After warm-up, `Fuser::fuse` must not touch the heap: the edge calls it every 50 ms.

use glam::Vec3;
use invs_fusion::{FusedMap, Fuser, FusionConfig, Method, VehicleInput};
use invs_geometry::{Box3d, Detection, Pose};
use rand::{Rng, SeedableRng};

#[global_allocator]
static GLOBAL: invs_alloc_count::CountingAlloc = invs_alloc_count::CountingAlloc;

fn frame(rng: &mut rand_chacha::ChaCha8Rng, vehicles: usize, per: usize) -> Vec<Vec<Detection>> {
    (0..vehicles)
        .map(|_| {
            (0..per)
                .map(|_| {
                    Detection::new(
                        Box3d::new(
                            Vec3::new(
                                rng.random_range(0.0..80.0),
                                rng.random_range(-40.0..40.0),
                                0.8,
                            ),
                            Vec3::new(4.2, 1.8, 1.6),
                            rng.random_range(-3.1..3.1),
                        ),
                        rng.random_range(0.05..1.0),
                    )
                })
                .collect()
        })
        .collect()
}

#[test]
fn fuse_does_not_allocate_after_warm_up() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut fuser = Fuser::new(&FusionConfig::default()).unwrap();
    let mut out = FusedMap::new();
    fuser.reserve(400, 8);
    out.reserve(400, 8);
    let frames: Vec<_> = (0..20).map(|_| frame(&mut rng, 5, 40)).collect();
    let poses: Vec<Pose> = (0..5)
        .map(|k| Pose::new(k as f64 * 7.0, -3.0, 0.0, k as f64 * 0.4))
        .collect();
    for method in Method::ALL {
        for f in &frames {
            let inputs: [VehicleInput<'_>; 5] = std::array::from_fn(|k| VehicleInput {
                vehicle_id: k as u32,
                world_from_vehicle: poses[k],
                objects: &f[k],
            });
            let before = invs_alloc_count::allocations();
            let s = fuser.fuse(&inputs, method, &mut out);
            let after = invs_alloc_count::allocations();
            assert_eq!(after - before, 0, "{method}: fuse allocated");
            assert!(s.output_objects > 0);
        }
    }
}
