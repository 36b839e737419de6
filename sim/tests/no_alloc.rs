//! `World::scan` must not allocate once warm: the runtime writes points straight into shared
//! memory through the sink. Its own test binary, so no other test allocates meanwhile.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static A: Counting = Counting;

#[test]
fn scan_does_not_allocate_after_warm_up() {
    let mut w = common::world("crossroad");
    let mut buf = vec![[0.0f32; 4]; w.max_points_per_scan()];
    for k in 0..w.num_intelligent() {
        w.scan(k, |i, p| buf[i] = p);
    }
    w.step();
    let before = ALLOCS.load(Ordering::Relaxed);
    let mut total = 0;
    for _ in 0..3 {
        for k in 0..w.num_intelligent() {
            total += w.scan(k, |i, p| buf[i] = p);
        }
        w.step();
    }
    let after = ALLOCS.load(Ordering::Relaxed);
    assert!(total > 0);
    assert_eq!(
        after - before,
        0,
        "scan/step allocated {} times",
        after - before
    );
}
