//! After warm-up, `Detector::detect` (forward + decode + NMS) allocates nothing.
//! Its own test binary because it installs a counting global allocator.

mod common;

use invs_perception::{DecodeParams, Detector, NetworkConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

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
    let mut produced = 0;
    ALLOCS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    for _ in 0..2 {
        for f in &frames {
            det.detect(f, &mut out).unwrap();
            produced += out.len();
        }
    }
    COUNTING.store(false, Ordering::SeqCst);
    assert!(produced > 0);
    assert_eq!(
        ALLOCS.load(Ordering::SeqCst),
        0,
        "allocations during detect"
    );
}
