//! The world node's per-frame path — step, scan every vehicle, truth list, teacher lists —
//! allocates nothing after warm-up. Its own test binary: it installs a counting allocator.

use invs_msgs::{TRUTH_CAPACITY, TeacherList, TeacherObject, TruthList, TruthObject};
use invs_nodes::sim_world;
use invs_nodes::world::WorldSource;
use invs_scenario::Config;
use std::path::Path;

#[global_allocator]
static GLOBAL: invs_alloc_count::CountingAlloc = invs_alloc_count::CountingAlloc;

#[test]
fn world_frame_path_does_not_allocate_after_warm_up() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let (cfg, _) = Config::load(&root.join("config/crossroad.toml")).unwrap();
    let mut world = sim_world::make(&cfg).unwrap();
    let mut truth = Box::new(TruthList {
        count: 0,
        _reserved: 0,
        objects: [TruthObject::default(); TRUTH_CAPACITY],
    });
    let mut teacher = Box::new(TeacherList {
        count: 0,
        _reserved: 0,
        objects: [TeacherObject::default(); TRUTH_CAPACITY],
    });
    let mut cloud = vec![[0.0f32; 4]; world.max_points_per_scan()];
    let mut frame = |world: &mut sim_world::SimWorld| {
        world.step();
        let mut points = 0;
        for k in 0..world.num_intelligent() {
            points += world.scan(k, |i, p| cloud[i] = p);
        }
        world.truth(&mut truth);
        for k in 0..world.num_intelligent() {
            world.teacher(k, &mut teacher);
        }
        (points, truth.count)
    };
    for _ in 0..5 {
        frame(&mut world);
    }
    let ((points, objects), allocs) = invs_alloc_count::counted(|| {
        let mut last = (0, 0);
        for _ in 0..50 {
            last = frame(&mut world);
        }
        last
    });
    assert!(points > 0 && objects > 0, "the frames had points and truth");
    assert_eq!(allocs, 0, "allocations in 50 world frames");
}
