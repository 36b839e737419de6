//! In-process micro-benchmarks of the transport: a 28 000-point cloud (448 KB) published
//! through the project's iceoryx2 points service and received, vs the same bytes through a Unix
//! domain socket pair (write + read), both in one thread (no wake-up cost: the copy and the
//! bookkeeping only). Cross-process latency: `cargo run --release -p invs-benches --bin
//! transport_latency -- cloud`.

use criterion::{Criterion, criterion_group, criterion_main};
use invs_msgs::{FrameHeader, Point};
use invs_transport::{self as transport, Domain};
use std::io::{Read, Write};
use std::os::unix::net::UnixStream;

const N: usize = 28_000;

fn bench(c: &mut Criterion) {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let prefix = format!("invscrit_{}_", std::process::id());
    let d = Domain::new(&prefix).unwrap();
    let node = d.node("crit", false).unwrap();
    let out = transport::points_outlet(&node, 0, N).unwrap();
    let inp = transport::points_inlet(&node, 0).unwrap();
    let mut g = c.benchmark_group("transport_28k_cloud");
    g.bench_function("iceoryx2_loan_fill_send_receive", |b| {
        b.iter(|| {
            let s = out.raw_publisher().loan_slice_uninit(N).unwrap();
            let mut s = s.write_from_fn(|i| Point::new(i as f32, 0.0, 0.5, 1.0));
            *s.user_header_mut() = FrameHeader::new(1, 0, 0);
            s.send().unwrap();
            let r = inp.raw_subscriber().receive().unwrap().unwrap();
            std::hint::black_box(r.payload()[N - 1].x_m)
        })
    });
    let (mut a, mut bsock) = UnixStream::pair().unwrap();
    let mut src = vec![0u8; N * 16];
    let mut dst = vec![0u8; N * 16];
    g.bench_function("uds_fill_write_read", |b| {
        b.iter(|| {
            for (i, ch) in src.chunks_exact_mut(16).enumerate() {
                ch[..4].copy_from_slice(&(i as f32).to_le_bytes());
            }
            // 448 KB exceeds the socket buffer: write from a helper thread, read here.
            std::thread::scope(|sc| {
                sc.spawn(|| a.write_all(&src).unwrap());
                bsock.read_exact(&mut dst).unwrap();
            });
            std::hint::black_box(dst[N * 16 - 16])
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
