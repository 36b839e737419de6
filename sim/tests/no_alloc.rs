//! `World::scan` must not allocate once warm: the runtime writes points straight into shared
//! memory through the sink. Its own test binary, so no other test allocates meanwhile.

mod common;

#[global_allocator]
static GLOBAL: invs_alloc_count::CountingAlloc = invs_alloc_count::CountingAlloc;

#[test]
fn scan_does_not_allocate_after_warm_up() {
    let mut w = common::world("crossroad");
    let mut buf = vec![[0.0f32; 4]; w.max_points_per_scan()];
    for k in 0..w.num_intelligent() {
        w.scan(k, |i, p| buf[i] = p);
    }
    w.step();
    let before = invs_alloc_count::allocations();
    let mut total = 0;
    for _ in 0..3 {
        for k in 0..w.num_intelligent() {
            total += w.scan(k, |i, p| buf[i] = p);
        }
        w.step();
    }
    let after = invs_alloc_count::allocations();
    assert!(total > 0);
    assert_eq!(
        after - before,
        0,
        "scan/step allocated {} times",
        after - before
    );
}
