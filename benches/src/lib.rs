//! invs-benches: shared helpers of the benchmarks.

pub mod peak;

/// CPU time of the calling thread in ms: what a run cost on a shared machine, where wall time
/// also counts the time other processes had the core.
pub fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_THREAD_CPUTIME_ID exists on Linux.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_THREAD_CPUTIME_ID)");
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 * 1e-6
}

/// What a vehicle could see (the world's coarse visibility cast) as the noise model's input.
pub fn seen_truths(
    seen: &[invs_sim::visibility::SeenObject],
) -> Vec<invs_perception::noise_model::SeenTruth> {
    seen.iter()
        .map(|o| invs_perception::noise_model::SeenTruth {
            box_m: o.box_vehicle,
            range_m: o.range_m,
            visible_fraction: o.visible_fraction,
        })
        .collect()
}

/// config/crossroad.toml's world stepped to `frame`.
pub fn crossroad_at(frame: u32) -> invs_sim::World {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/crossroad.toml");
    let (cfg, _) = invs_scenario::Config::load(&path).expect("config/crossroad.toml");
    let mut w = invs_sim::World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar).expect("world");
    for _ in 0..frame {
        w.step();
    }
    w
}
