//! A long fuzz run on stable Rust, for a machine without cargo-fuzz and nightly: `N` inputs
//! of one harness, half raw random bytes, half its seeds with random byte edits, from a fixed
//! seed, under the bounded allocator. Progress every 100 000 inputs; a broken contract panics
//! with the input's index (rerun with the same arguments to reproduce).
//!
//! `cargo run --release -p invs-fuzz --example stable_run -- bridge_envelope 1000000 [SEED]`

use rand::{Rng, SeedableRng};

#[global_allocator]
static A: invs_fuzz::alloc::BoundedAlloc = invs_fuzz::alloc::BoundedAlloc;

fn main() {
    let mut args = std::env::args().skip(1);
    let usage = "usage: stable_run TARGET N [SEED]";
    let target = args.next().expect(usage);
    let n: u64 = args.next().expect(usage).parse().expect("N: a count");
    let seed: u64 = args
        .next()
        .map_or(1, |s| s.parse().expect("SEED: a number"));
    let harness = invs_fuzz::TARGETS
        .iter()
        .find(|t| t.0 == target)
        .unwrap_or_else(|| panic!("no target {target:?}"))
        .1;
    let seeds = invs_fuzz::seeds::seeds(&target);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let t0 = std::time::Instant::now();
    let (mut accepted, mut rejected) = (0u64, 0u64);
    let mut buf = Vec::with_capacity(4096);
    for i in 0..n {
        buf.clear();
        if i % 2 == 0 || seeds.is_empty() {
            let len = rng.random_range(0..2048);
            buf.extend((0..len).map(|_| rng.random::<u8>()));
        } else {
            buf.extend_from_slice(&seeds[rng.random_range(0..seeds.len())]);
            for _ in 0..rng.random_range(1..6) {
                let at = rng.random_range(0..=buf.len());
                match rng.random_range(0..3) {
                    0 if at < buf.len() => buf[at] ^= rng.random_range(1..=255u8),
                    1 => buf.insert(at, rng.random()),
                    _ => buf.truncate(at),
                }
            }
        }
        match harness(&buf) {
            invs_fuzz::Verdict::Accepted => accepted += 1,
            invs_fuzz::Verdict::Rejected => rejected += 1,
        }
        if (i + 1) % 100_000 == 0 {
            eprintln!(
                "{target}: {} inputs, {:.0} s",
                i + 1,
                t0.elapsed().as_secs_f64()
            );
        }
    }
    let s = t0.elapsed().as_secs_f64();
    println!(
        "{target}: {n} inputs in {s:.0} s ({:.0}/s), seed {seed}: {accepted} accepted, {rejected} rejected, no broken contract",
        n as f64 / s
    );
}
