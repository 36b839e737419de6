//! One FedAvg round over K uploads of the shipped detector's size (283,545 parameters): time
//! per round and the heap the round adds beyond the uploads themselves, batch path against
//! the streaming path (`FlServer::streaming`), with the relative norm check off and at the
//! shipped 4 × median.
//!
//! The uploads are synthetic (g plus uniform noise of ±0.01, n_k uniform in 50..500, shuffled
//! arrival) and built before the round: they stand for the uploads' own (shared) memory.
//! A counting allocator reports the peak heap between open_round and close_round minus the
//! heap at open_round; the server is built fresh each repetition, so buffers it sizes on first
//! use count. Round time: wall and thread CPU of open + K submits (validation, fold) + close.
//!
//! `fedavg_round [--reps N] [--k 16,64,256]`

use invs_benches::thread_cpu_ms;
use invs_learning::perception::global_from_params;
use invs_learning::{
    Aggregator, FlServer, GlobalModel, ModelUpdate, RoundPolicy, ValidationConfig,
};
use invs_perception::network::{Network, NetworkConfig};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// The system allocator, counting bytes in use and their peak.
struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

fn grow(n: usize) {
    let now = CURRENT.fetch_add(n, Ordering::Relaxed) + n;
    PEAK.fetch_max(now, Ordering::Relaxed);
}

// SAFETY: forwards to `System` unchanged; only counts.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        // SAFETY: the caller's contract, passed on.
        let p = unsafe { System.alloc(l) };
        if !p.is_null() {
            grow(l.size());
        }
        p
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        // SAFETY: the caller's contract, passed on.
        let p = unsafe { System.alloc_zeroed(l) };
        if !p.is_null() {
            grow(l.size());
        }
        p
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: the caller's contract, passed on.
        unsafe { System.dealloc(p, l) };
        CURRENT.fetch_sub(l.size(), Ordering::Relaxed);
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        // SAFETY: the caller's contract, passed on.
        let q = unsafe { System.realloc(p, l, new) };
        if !q.is_null() {
            CURRENT.fetch_sub(l.size(), Ordering::Relaxed);
            grow(new);
        }
        q
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// splitmix64: cheap enough to make 256 × 283 k values per repetition.
struct Mix(u64);
impl Mix {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in [-1, 1).
    fn unit(&mut self) -> f32 {
        ((self.next() >> 40) as f32 / (1u64 << 23) as f32) - 1.0
    }
}

fn uploads(g: &GlobalModel, k: usize, seed: u64) -> Vec<ModelUpdate> {
    let mut rng = Mix(seed);
    let mut ups: Vec<ModelUpdate> = (0..k)
        .map(|id| {
            let p = g.params.iter().map(|v| v + 0.01 * rng.unit()).collect();
            let n = 50 + rng.next() % 450;
            ModelUpdate::from_flat(id as u32, 0, n, Arc::clone(&g.manifest), p).unwrap()
        })
        .collect();
    // Fisher–Yates: arrival order is not client order.
    for i in (1..ups.len()).rev() {
        ups.swap(i, (rng.next() % (i as u64 + 1)) as usize);
    }
    ups
}

struct Rep {
    wall_ms: f64,
    cpu_ms: f64,
    extra_bytes: usize,
    max_kept: usize,
}

fn one_round(g: &GlobalModel, k: usize, ratio: f32, streaming: bool, seed: u64) -> Rep {
    let ups = uploads(g, k, seed);
    let mut s = FlServer::new(
        g.clone(),
        Aggregator::FedAvg,
        ValidationConfig {
            max_update_norm: 100.0,
            max_update_norm_ratio: ratio,
        },
        RoundPolicy {
            min_clients: 1,
            accept_failures: true,
            round_timeout: Duration::from_secs(60),
        },
    )
    .streaming(streaming);
    let ids: Vec<u32> = (0..k as u32).collect();
    let base = CURRENT.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let (t0, c0) = (Instant::now(), thread_cpu_ms());
    s.open_round(&ids).unwrap();
    let mut max_kept = 0;
    for u in ups {
        s.submit(u).expect("synthetic upload accepted");
        max_kept = max_kept.max(s.kept_uploads());
    }
    let st = s.close_round().unwrap();
    let (wall_ms, cpu_ms) = (t0.elapsed().as_secs_f64() * 1e3, thread_cpu_ms() - c0);
    let extra_bytes = PEAK.load(Ordering::Relaxed).saturating_sub(base);
    assert_eq!(st.accepted.len(), k);
    std::hint::black_box(&s.global().params);
    Rep {
        wall_ms,
        cpu_ms,
        extra_bytes,
        max_kept,
    }
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn main() -> anyhow::Result<()> {
    let mut reps = 5usize;
    let mut ks = vec![16usize, 64, 256];
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--reps" => reps = args.next().unwrap_or_default().parse()?,
            "--k" => {
                ks = args
                    .next()
                    .unwrap_or_default()
                    .split(',')
                    .map(str::parse)
                    .collect::<Result<_, _>>()?
            }
            other => anyhow::bail!("unknown argument {other:?}; fedavg_round [--reps N] [--k A,B]"),
        }
    }
    // The shipped detector: the default network with two dilating BEV convolutions.
    let net = Network::new(
        &NetworkConfig {
            bev_dilate: 2,
            ..NetworkConfig::default()
        },
        1,
    );
    let g = global_from_params(net.params())?;
    drop(net);
    let model_bytes = g.params.len() * 4;
    println!(
        "model: {} parameters, {:.1} KiB; {} repetitions per row",
        g.params.len(),
        model_bytes as f64 / 1024.0,
        reps
    );
    println!(
        "| path | norm ratio | K | wall p50 ms | wall min–max ms | CPU p50 ms | extra heap KiB (max) | extra / model | uploads kept whole (max) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for &k in &ks {
        for (streaming, ratio) in [(false, 0.0f32), (true, 0.0), (false, 4.0), (true, 4.0)] {
            let runs: Vec<Rep> = (0..reps)
                .map(|r| one_round(&g, k, ratio, streaming, 1000 * k as u64 + r as u64))
                .collect();
            let mut wall: Vec<f64> = runs.iter().map(|r| r.wall_ms).collect();
            let mut cpu: Vec<f64> = runs.iter().map(|r| r.cpu_ms).collect();
            let extra = runs.iter().map(|r| r.extra_bytes).max().unwrap_or(0);
            let kept = runs.iter().map(|r| r.max_kept).max().unwrap_or(0);
            println!(
                "| {} | {} | {k} | {:.1} | {:.1}–{:.1} | {:.1} | {:.1} | {:.4} | {kept} |",
                if streaming { "streaming" } else { "batch" },
                if ratio > 0.0 {
                    format!("{ratio}")
                } else {
                    "off".into()
                },
                pct(&mut wall, 0.5),
                pct(&mut wall, 0.0),
                pct(&mut wall, 1.0),
                pct(&mut cpu, 0.5),
                extra as f64 / 1024.0,
                extra as f64 / model_bytes as f64,
            );
        }
    }
    Ok(())
}
