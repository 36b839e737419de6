//! After warm-up, `Detector::detect` (forward + decode + NMS) allocates nothing.
//! Its own test binary because it installs a counting global allocator.

mod common;

use invs_perception::{DecodeParams, Detector, NetworkConfig};

#[global_allocator]
static GLOBAL: invs_alloc_count::CountingAlloc = invs_alloc_count::CountingAlloc;

#[test]
fn detect_allocates_nothing_after_warm_up() {
    let frames: Vec<Vec<[f32; 4]>> = (0..3)
        .map(|s| {
            let mut p = Vec::new();
            common::scene(200 + s, 5).points_into(&mut p).unwrap();
            p
        })
        .collect();
    // Untrained: the heatmap prior (0.1) puts almost every cell above a 0.05 threshold, the
    // worst case for candidates and NMS.
    let mut det = Detector::new(
        &NetworkConfig::default(),
        4,
        DecodeParams {
            score_threshold: 0.05,
            ..DecodeParams::default()
        },
    );
    let mut out = Vec::with_capacity(64);
    for f in &frames {
        det.detect(f, &mut out).unwrap();
    }
    let (produced, allocs) = invs_alloc_count::counted(|| {
        let mut produced = 0;
        for _ in 0..2 {
            for f in &frames {
                det.detect(f, &mut out).unwrap();
                produced += out.len();
            }
        }
        produced
    });
    assert!(produced > 0);
    assert_eq!(allocs, 0, "allocations during detect");
}
