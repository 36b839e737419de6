//! Quick single-thread forward/backward timing on synthetic frames
//! (`cargo test --release -p invs-perception --test network_timing -- --ignored --nocapture`).
//! The criterion bench and percentile harness live in `benches/benches/perception_network.rs`.

use invs_perception::network::{Network, NetworkConfig};
use invs_perception::voxel::synthetic;
use std::time::Instant;

#[test]
#[ignore = "timing, run by hand"]
fn forward_backward_timing() {
    let cfg = NetworkConfig::default();
    let mut net = Network::new(&cfg, 1);
    net.set_timing(true);
    let frames: Vec<_> = (0..8).map(|s| synthetic::scan(s, 14).0).collect();
    for f in &frames {
        net.forward(f);
    }
    let mut fwd = Vec::new();
    let mut bwd = Vec::new();
    for _ in 0..3 {
        for f in &frames {
            let t0 = Instant::now();
            let n = net.forward(f).values.len();
            fwd.push(t0.elapsed().as_secs_f64() * 1e3);
            let tm = *net.last_timings();
            let d = vec![0.01f32; n];
            let t1 = Instant::now();
            net.backward(&d);
            bwd.push(t1.elapsed().as_secs_f64() * 1e3);
            println!(
                "pts {} vox {} sites {:?} flops {:.3}G fwd {:.2} ms [vox {:.2} rb {:.2} gather {:.2} gemm {:.2} scatter {:.2} head {:.2}] bwd {:.2} ms",
                f.len(),
                net.last_voxel_stats().voxels,
                net.last_site_counts().collect::<Vec<_>>(),
                net.last_forward_flops() as f64 * 1e-9,
                fwd.last().unwrap(),
                tm.voxelize_ns as f64 * 1e-6,
                tm.rulebook_ns as f64 * 1e-6,
                tm.gather_ns as f64 * 1e-6,
                tm.gemm_ns as f64 * 1e-6,
                tm.scatter_ns as f64 * 1e-6,
                tm.head_ns as f64 * 1e-6,
                bwd.last().unwrap()
            );
        }
    }
    fwd.sort_by(f64::total_cmp);
    bwd.sort_by(f64::total_cmp);
    println!(
        "fwd median {:.2} ms, bwd median {:.2} ms, params {}",
        fwd[fwd.len() / 2],
        bwd[bwd.len() / 2],
        net.num_parameters()
    );
}
