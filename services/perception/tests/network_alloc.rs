//! After warm-up, a forward pass (and a backward pass) allocates nothing.
//! Its own test binary because it installs a counting global allocator.

use invs_perception::network::{Network, NetworkConfig};
use invs_perception::voxel::synthetic;

#[global_allocator]
static GLOBAL: invs_alloc_count::CountingAlloc = invs_alloc_count::CountingAlloc;

use invs_alloc_count::counted;

#[test]
fn forward_and_backward_allocate_nothing_after_warm_up() {
    let cfg = NetworkConfig::default();
    let mut net = Network::new(&cfg, 1);
    net.set_timing(true);
    let frames: Vec<Vec<[f32; 4]>> = (0..4).map(|s| synthetic::scan(s, 12).0).collect();
    let d_heads: Vec<Vec<f32>> = frames
        .iter()
        .map(|f| vec![0.01; net.forward(f).values.len()])
        .collect();
    // Warm-up: every frame once forward and backward, so buffers reach their size.
    for (f, d) in frames.iter().zip(&d_heads) {
        net.forward(f);
        net.backward(d);
    }
    let (_, first) = counted(|| net.forward(&frames[0]).cells.len());
    assert!(first == 0, "warm forward allocated {first} times");
    for (f, d) in frames.iter().zip(&d_heads).rev() {
        let (cells, n) = counted(|| net.forward(f).cells.len());
        assert_eq!(n, 0, "forward allocated {n} times ({cells} cells)");
        let (_, n) = counted(|| net.backward(d));
        assert_eq!(n, 0, "backward allocated {n} times");
    }
    // The counter itself works.
    let (_, n) = counted(|| std::hint::black_box(vec![1u8; 64]));
    assert!(n >= 1);
}
