//! `World::seen_by` must not allocate once warm: noise-model vehicles call it for every
//! vehicle every frame. Its own test binary, so no other test allocates meanwhile.

mod common;

#[global_allocator]
static GLOBAL: invs_alloc_count::CountingAlloc = invs_alloc_count::CountingAlloc;

#[test]
fn seen_by_does_not_allocate_after_warm_up() {
    let mut w = common::world("crossroad");
    let mut out = Vec::with_capacity(w.vehicles().len());
    for k in 0..w.num_intelligent() {
        w.seen_by(k, &mut out);
    }
    w.step();
    let mut seen = 0;
    let (_, n) = invs_alloc_count::counted(|| {
        for _ in 0..20 {
            for k in 0..w.num_intelligent() {
                w.seen_by(k, &mut out);
                seen += out.len();
            }
            w.step();
        }
    });
    assert!(seen > 0);
    assert_eq!(n, 0, "seen_by/step allocated {n} times");
}
