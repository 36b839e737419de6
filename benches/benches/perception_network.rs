//! The detector network, single thread: forward (voxelize → backbone → head)
//! and one training step's forward + backward, on crossroad frames from the
//! simulator (test frames 510–1009, all 5 vehicles) and on synthetic scans.
//!
//! `cargo bench -p invs-benches --bench perception_network` first runs a
//! percentile harness (p50/p90/p99/max, stage split, GEMM efficiency vs faer
//! alone on the same shapes, FLOP rate) and prints it, then the criterion
//! benches. `-- --harness-only` skips criterion.
//!
//! f32 convolutions with `cout` 16/32/64/128 run the fused kernel (AVX-512F, else
//! AVX2 + FMA) where the CPU has one. `INVS_NO_FUSED=1` in the environment (read once, at
//! start) forces the gather → faer → scatter path for the whole run instead;
//! `-- --forward-only --ab [--rounds R] [--passes N]` times both in one process,
//! alternating fused and faer R times (default 2) and printing the median of their p50s;
//! `--bev-dilate N` times another number of dilating BEV convs than the default network's,
//! `--iou-head` the head with the IoU-quality channel; `--gap-ms G` sleeps G ms after each
//! timed forward (a detector at 20 Hz waits ~40 ms between clouds), busy-waiting with
//! `--gap-spin`.

use criterion::Criterion;
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use invs_benches::thread_cpu_ms;
use invs_perception::network::{Network, NetworkConfig};
use invs_perception::sparse::{Timings, fused_kernel_name, set_fused_kernel};
use invs_perception::voxel::synthetic;
use invs_sim::World;
use invs_sim::config::{LidarConfig, ScenarioConfig, TrafficConfig};
use std::hint::black_box;
use std::time::Instant;

/// Core f32 peak of the development Xeon (BENCHMARKS.md): 2 FMA-512 ports × 16 lanes ×
/// 2 FLOP × 2.6 GHz; the reference where this machine's peak cannot be measured.
const XEON_PEAK_GFLOPS: f64 = 166.0;

/// This core's f32 peak, measured once per run (best of 7 runs of 100 ms CPU time of independent
/// FMAs; `invs_benches::peak`) and printed with its ISA.
fn peak_gflops() -> f64 {
    static PEAK: std::sync::OnceLock<f64> = std::sync::OnceLock::new();
    *PEAK.get_or_init(|| match invs_benches::peak::measure(7, 100.0) {
        Some(p) => {
            println!(
                "core f32 peak, measured: {:.1} GFLOP/s ({}, one thread, best of 7 runs of 100 ms CPU time)",
                p.gflops, p.isa
            );
            p.gflops
        }
        None => {
            println!(
                "core f32 peak: no AVX-512F or AVX2 + FMA to measure it with; the Xeon's {XEON_PEAK_GFLOPS} GFLOP/s is the reference"
            );
            XEON_PEAK_GFLOPS
        }
    })
}

#[derive(serde::Deserialize)]
struct WorldSections {
    scenario: ScenarioConfig,
    traffic: TrafficConfig,
    lidar: LidarConfig,
}

/// Clouds of every intelligent vehicle at `frames` of `config/crossroad.toml`.
fn crossroad_clouds(frames: impl Iterator<Item = u32>) -> Vec<Vec<[f32; 4]>> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/crossroad.toml");
    let text = std::fs::read_to_string(path).expect("read config/crossroad.toml");
    let s: WorldSections = toml::from_str(&text).expect("parse config/crossroad.toml");
    let mut world = World::new(&s.scenario, &s.traffic, &s.lidar).expect("crossroad world");
    let k_n = s.traffic.intelligent_vehicles as usize;
    let mut clouds = Vec::new();
    for f in frames {
        while world.frame() < f {
            world.step();
        }
        for k in 0..k_n {
            let mut pts = Vec::new();
            world.scan_into(k, &mut pts);
            clouds.push(pts);
        }
    }
    clouds
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

fn summary(name: &str, mut ms: Vec<f64>) -> f64 {
    ms.sort_by(f64::total_cmp);
    let p50 = pct(&ms, 0.5);
    println!(
        "{name:<44} n={:<4} p50 {p50:6.2} ms  p90 {:6.2}  p99 {:6.2}  max {:6.2}",
        ms.len(),
        pct(&ms, 0.9),
        pct(&ms, 0.99),
        ms[ms.len() - 1]
    );
    p50
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Forward and train-step percentiles plus the stage split over `clouds`.
fn harness(label: &str, cfg: &NetworkConfig, clouds: &[Vec<[f32; 4]>], passes: usize) {
    let mut net = Network::new(cfg, 1);
    let d_heads: Vec<Vec<f32>> = clouds
        .iter()
        .map(|c| {
            let n = net.forward(c).values.len();
            (0..n).map(|i| ((i % 7) as f32 - 3.0) * 1e-3).collect()
        })
        .collect();
    for (c, d) in clouds.iter().zip(&d_heads) {
        net.forward(c);
        net.backward(d);
    }
    let (mut fwd, mut step, mut fwd_cpu) = (Vec::new(), Vec::new(), Vec::new());
    let mut flops = 0u64;
    let mut fwd_total_ms = 0.0;
    for _ in 0..passes {
        for (c, d) in clouds.iter().zip(&d_heads) {
            let cpu0 = thread_cpu_ms();
            let t = Instant::now();
            black_box(net.forward(c).values.len());
            let f = ms_since(t);
            fwd_cpu.push(thread_cpu_ms() - cpu0);
            fwd.push(f);
            fwd_total_ms += f;
            flops += net.last_forward_flops();
            let t = Instant::now();
            net.forward(c);
            net.backward(d);
            step.push(ms_since(t));
        }
    }
    let p50 = summary(&format!("{label}: forward"), fwd);
    let cpu_total: f64 = fwd_cpu.iter().sum();
    summary(&format!("{label}: forward, thread CPU time"), fwd_cpu);
    summary(&format!("{label}: train step (fwd + bwd)"), step);
    let gflops = flops as f64 / (fwd_total_ms * 1e-3) * 1e-9;
    let gflops_cpu = flops as f64 / (cpu_total * 1e-3) * 1e-9;
    println!(
        "{label}: {:.3} GFLOP per forward (mean), {gflops:.1} GFLOP/s = {:.0}% of the {:.1} GFLOP/s core peak (per thread CPU second: {gflops_cpu:.1} = {:.0}%); {} parameters; p50 {p50:.2} ms",
        flops as f64 / (passes * clouds.len()) as f64 * 1e-9,
        100.0 * gflops / peak_gflops(),
        peak_gflops(),
        100.0 * gflops_cpu / peak_gflops(),
        net.num_parameters()
    );
    // Stage split (timing on), forward and backward, mean per frame.
    net.set_timing(true);
    let (mut f_acc, mut b_acc) = (Timings::default(), Timings::default());
    let add = |a: &mut Timings, t: &Timings| {
        a.voxelize_ns += t.voxelize_ns;
        a.rulebook_ns += t.rulebook_ns;
        a.gather_ns += t.gather_ns;
        a.gemm_ns += t.gemm_ns;
        a.scatter_ns += t.scatter_ns;
        a.head_ns += t.head_ns;
        a.total_ns += t.total_ns;
    };
    let mut sites = vec![0usize; 0];
    for (c, d) in clouds.iter().zip(&d_heads) {
        net.forward(c);
        add(&mut f_acc, net.last_timings());
        net.backward(d);
        add(&mut b_acc, net.last_backward_timings());
        let s: Vec<usize> = net.last_site_counts().collect();
        if sites.is_empty() {
            sites = vec![0; s.len()];
        }
        sites.iter_mut().zip(&s).for_each(|(a, b)| *a += b);
    }
    let n = clouds.len() as f64;
    let m = |v: u64| v as f64 / n * 1e-6;
    println!(
        "{label}: forward split (mean ms, timing on): total {:.2} = voxelize {:.2} + rulebooks {:.2} + gather {:.2} + GEMM {:.2} + scatter/bias/ReLU {:.2} + head {:.2}; GEMM share {:.0}% ({})",
        m(f_acc.total_ns),
        m(f_acc.voxelize_ns),
        m(f_acc.rulebook_ns),
        m(f_acc.gather_ns),
        m(f_acc.gemm_ns),
        m(f_acc.scatter_ns),
        m(f_acc.head_ns),
        100.0 * f_acc.gemm_ns as f64 / f_acc.total_ns as f64,
        match fused_kernel_name() {
            Some(_) =>
                "f32 convs with cout 16/32/64/128 run the fused kernel: their gather and scatter-add are inside GEMM",
            None => "every conv on the faer path",
        }
    );
    println!(
        "{label}: backward split (mean ms): total {:.2} = gather {:.2} + GEMM {:.2} + scatter/mask {:.2}",
        m(b_acc.total_ns),
        m(b_acc.gather_ns),
        m(b_acc.gemm_ns),
        m(b_acc.scatter_ns)
    );
    println!(
        "{label}: mean active sites per set (voxels, stages…, BEV): {:?}",
        sites
            .iter()
            .map(|&s| (s as f64 / n).round() as usize)
            .collect::<Vec<_>>()
    );
}

/// The forward's GEMMs: time inside the network (from the stage timer) vs
/// the same `[m, k, n]` shapes replayed through faer alone on contiguous
/// buffers, and vs one batched GEMM per distinct `[k, n]` (Σm rows).
fn gemm_efficiency(cfg: &NetworkConfig, clouds: &[Vec<[f32; 4]>]) {
    let mut net = Network::new(cfg, 1);
    net.set_timing(true);
    let mut shapes = Vec::new();
    for c in clouds {
        net.forward(c);
    }
    let (mut in_net_ns, mut replay_ns, mut batched_ns, mut fl) = (0u64, 0u64, 0u64, 0u64);
    let reps = 3;
    for _ in 0..reps {
        for c in clouds {
            net.forward(c);
            // The head GEMM is timed under `head_ns`; exclude it from both sides.
            in_net_ns += net.last_timings().gemm_ns;
            shapes.clear();
            net.last_gemm_shapes(&mut shapes);
            shapes.pop(); // head (1×1 identity tap, last)
            let max_a = shapes.iter().map(|s| s[0] * s[1]).max().unwrap_or(0);
            let max_b = shapes.iter().map(|s| s[1] * s[2]).max().unwrap_or(0);
            let max_c = shapes.iter().map(|s| s[0] * s[2]).max().unwrap_or(0);
            let a = vec![0.5f32; max_a];
            let b = vec![0.25f32; max_b];
            let mut cbuf = vec![0.0f32; max_c];
            let t = Instant::now();
            for &[m, k, n] in &shapes {
                matmul(
                    MatMut::from_row_major_slice_mut(&mut cbuf[..m * n], m, n),
                    Accum::Replace,
                    MatRef::from_row_major_slice(&a[..m * k], m, k),
                    MatRef::from_row_major_slice(&b[..k * n], k, n),
                    1.0f32,
                    Par::Seq,
                );
            }
            replay_ns += t.elapsed().as_nanos() as u64;
            black_box(&cbuf);
            fl += shapes
                .iter()
                .map(|s| 2 * (s[0] * s[1] * s[2]) as u64)
                .sum::<u64>();
            // Batched: one GEMM per consecutive run of equal [k, n] (a layer).
            let mut runs: Vec<[usize; 3]> = Vec::new();
            for &[m, k, n] in &shapes {
                match runs.last_mut() {
                    Some(r) if r[1] == k && r[2] == n => r[0] += m,
                    _ => runs.push([m, k, n]),
                }
            }
            let max_a = runs.iter().map(|s| s[0] * s[1]).max().unwrap_or(0);
            let max_c = runs.iter().map(|s| s[0] * s[2]).max().unwrap_or(0);
            let a = vec![0.5f32; max_a];
            let mut cbuf = vec![0.0f32; max_c];
            // Touch once so page faults are not timed.
            black_box(&mut cbuf).fill(0.0);
            let t = Instant::now();
            for &[m, k, n] in &runs {
                matmul(
                    MatMut::from_row_major_slice_mut(&mut cbuf[..m * n], m, n),
                    Accum::Replace,
                    MatRef::from_row_major_slice(&a[..m * k], m, k),
                    MatRef::from_row_major_slice(&b[..k * n], k, n),
                    1.0f32,
                    Par::Seq,
                );
            }
            batched_ns += t.elapsed().as_nanos() as u64;
            black_box(&cbuf);
        }
    }
    let g = |ns: u64| fl as f64 / ns as f64;
    println!(
        "GEMM efficiency ({} forward GEMMs per frame): in network {:.1} GFLOP/s; faer alone, same per-tap shapes {:.1} GFLOP/s; faer batched per layer {:.1} GFLOP/s; network / faer same shapes = {:.0}%, / batched = {:.0}%",
        shapes.len(),
        g(in_net_ns),
        g(replay_ns),
        g(batched_ns),
        100.0 * replay_ns as f64 / in_net_ns as f64,
        100.0 * batched_ns as f64 / in_net_ns as f64
    );
}

/// The wait after each timed forward (`--gap-ms`): none, a sleep, or a busy-wait
/// (`--gap-spin`: the vCPU never idles, caches are left alone), which tells a cold cache from a
/// core that slowed down while idle.
#[derive(Clone, Copy)]
enum Gap {
    None,
    Sleep(std::time::Duration),
    Spin(std::time::Duration),
}

impl Gap {
    fn wait(self) {
        match self {
            Gap::None => {}
            Gap::Sleep(d) => std::thread::sleep(d),
            Gap::Spin(d) => {
                let t = Instant::now();
                while t.elapsed() < d {
                    std::hint::spin_loop();
                }
            }
        }
    }
}

/// Wall and thread CPU times (ms) of `passes` forwards over `clouds`, and their FLOPs.
struct ForwardTimes {
    wall: Vec<f64>,
    cpu: Vec<f64>,
    flops: u64,
}

fn time_forwards(
    net: &mut Network,
    clouds: &[Vec<[f32; 4]>],
    passes: usize,
    gap: Gap,
) -> ForwardTimes {
    let mut t = ForwardTimes {
        wall: Vec::new(),
        cpu: Vec::new(),
        flops: 0,
    };
    for _ in 0..passes {
        for c in clouds {
            let cpu0 = thread_cpu_ms();
            let t0 = Instant::now();
            black_box(net.forward(c).values.len());
            t.wall.push(ms_since(t0));
            t.cpu.push(thread_cpu_ms() - cpu0);
            t.flops += net.last_forward_flops();
            gap.wait();
        }
    }
    t
}

/// `--forward-only [--passes N]`: crossroad forwards only (untimed p50, then one timed
/// pass for the split) — quick A/B runs, and a short target for
/// `valgrind --tool=callgrind --toggle-collect='*Network*forward*'`.
fn forward_only(cfg: &NetworkConfig, clouds: &[Vec<[f32; 4]>], passes: usize, gap: Gap) {
    let mut net = Network::new(cfg, 1);
    for c in clouds {
        net.forward(c);
    }
    let ForwardTimes {
        wall: fwd,
        cpu: fwd_cpu,
        flops,
    } = time_forwards(&mut net, clouds, passes, gap);
    let (total_ms, cpu_ms): (f64, f64) = (fwd.iter().sum(), fwd_cpu.iter().sum());
    let p50 = summary("crossroad default: forward", fwd);
    let p50_cpu = summary("crossroad default: forward, thread CPU time", fwd_cpu);
    let g = |ms: f64| flops as f64 / (ms * 1e-3) * 1e-9;
    println!(
        "crossroad default: {:.1} GFLOP/s = {:.0}% of peak (wall), {:.1} GFLOP/s = {:.0}% per thread CPU second; p50 {p50:.2} ms wall, {p50_cpu:.2} ms CPU",
        g(total_ms),
        100.0 * g(total_ms) / peak_gflops(),
        g(cpu_ms),
        100.0 * g(cpu_ms) / peak_gflops()
    );
    net.set_timing(true);
    let mut a = Timings::default();
    for c in clouds {
        net.forward(c);
        let t = net.last_timings();
        a.voxelize_ns += t.voxelize_ns;
        a.rulebook_ns += t.rulebook_ns;
        a.gather_ns += t.gather_ns;
        a.gemm_ns += t.gemm_ns;
        a.scatter_ns += t.scatter_ns;
        a.head_ns += t.head_ns;
        a.total_ns += t.total_ns;
    }
    let m = |v: u64| v as f64 / clouds.len() as f64 * 1e-6;
    println!(
        "crossroad default: split (mean ms, timing on): total {:.2} = voxelize {:.2} + rulebooks {:.2} + gather {:.2} + GEMM {:.2} + scatter/bias/ReLU {:.2} + head {:.2}; GEMM share {:.0}%",
        m(a.total_ns),
        m(a.voxelize_ns),
        m(a.rulebook_ns),
        m(a.gather_ns),
        m(a.gemm_ns),
        m(a.scatter_ns),
        m(a.head_ns),
        100.0 * a.gemm_ns as f64 / a.total_ns as f64
    );
}

/// `--forward-only --ab`: fused kernel and faer path alternately, `rounds` times each,
/// `passes` over `clouds` per turn, on one network (same weights, same frames).
fn forward_ab(cfg: &NetworkConfig, clouds: &[Vec<[f32; 4]>], passes: usize, rounds: usize) {
    let Some(kernel) = fused_kernel_name() else {
        println!("--ab: no fused kernel on this machine (or INVS_NO_FUSED=1); nothing to compare");
        return;
    };
    let mut net = Network::new(cfg, 1);
    // Warm both paths (the faer one sizes its gather/GEMM buffers on first use).
    for fused in [false, true] {
        set_fused_kernel(fused);
        for c in clouds {
            net.forward(c);
        }
    }
    // [fused, faer]: per-turn p50 wall, p50 CPU, GFLOP/s (wall).
    let mut turns: [Vec<[f64; 3]>; 2] = [Vec::new(), Vec::new()];
    for round in 0..rounds {
        for (mode, fused) in [true, false].into_iter().enumerate() {
            set_fused_kernel(fused);
            let name = if fused { kernel } else { "faer" };
            let t = time_forwards(&mut net, clouds, passes, Gap::None);
            let gflops = t.flops as f64 / (t.wall.iter().sum::<f64>() * 1e-3) * 1e-9;
            let p50 = summary(&format!("round {round} {name}: forward"), t.wall);
            let p50_cpu = summary(&format!("round {round} {name}: forward, thread CPU"), t.cpu);
            turns[mode].push([p50, p50_cpu, gflops]);
        }
    }
    set_fused_kernel(true);
    let median = |v: &[[f64; 3]], j: usize| {
        let mut c: Vec<f64> = v.iter().map(|t| t[j]).collect();
        c.sort_by(f64::total_cmp);
        c[c.len() / 2]
    };
    for (mode, name) in [kernel, "faer"].into_iter().enumerate() {
        println!(
            "A/B {name:<10} median of {rounds} turns: p50 {:.2} ms wall, {:.2} ms CPU; {:.1} GFLOP/s wall",
            median(&turns[mode], 0),
            median(&turns[mode], 1),
            median(&turns[mode], 2)
        );
    }
    println!(
        "A/B faer / fused p50 (medians): {:.2}× wall, {:.2}× CPU",
        median(&turns[1], 0) / median(&turns[0], 0),
        median(&turns[1], 1) / median(&turns[0], 1)
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let harness_only = args.iter().any(|a| a == "--harness-only");
    if std::env::var_os("INVS_NO_FUSED").is_some_and(|v| v == "1") {
        set_fused_kernel(false);
    }
    println!(
        "conv kernel for f32 cout 16/32/64/128: {}",
        fused_kernel_name().map_or("faer (gather → GEMM → scatter)".into(), |k| format!(
            "fused, {k}"
        ))
    );
    peak_gflops();
    let arg = |name: &str, default: usize| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .map_or(default, |v| {
                v.parse().unwrap_or_else(|_| panic!("{name} N"))
            })
    };
    if args.iter().any(|a| a == "--forward-only") {
        let passes = arg("--passes", 5);
        let crossroad = crossroad_clouds((510..1010).step_by(25));
        // `--bev-dilate N`: another number of dilating BEV convs than the default network's.
        let cfg = NetworkConfig {
            bev_dilate: arg("--bev-dilate", NetworkConfig::default().bev_dilate),
            iou_head: args.iter().any(|a| a == "--iou-head"),
            ..Default::default()
        };
        if args.iter().any(|a| a == "--ab") {
            forward_ab(&cfg, &crossroad, passes, arg("--rounds", 2));
        } else {
            let gap = match std::time::Duration::from_millis(arg("--gap-ms", 0) as u64) {
                d if d.is_zero() => Gap::None,
                d if args.iter().any(|a| a == "--gap-spin") => Gap::Spin(d),
                d => Gap::Sleep(d),
            };
            forward_only(&cfg, &crossroad, passes, gap);
        }
        return;
    }
    let t = Instant::now();
    // Test frames 510–1009: every 25th frame, all 5 vehicles → 100 clouds.
    let crossroad = crossroad_clouds((510..1010).step_by(25));
    let npts: usize = crossroad.iter().map(Vec::len).sum();
    println!(
        "crossroad: {} clouds, mean {} points (simulated in {:.1} s)",
        crossroad.len(),
        npts / crossroad.len(),
        t.elapsed().as_secs_f64()
    );
    let synth: Vec<_> = (0..20).map(|s| synthetic::scan(s, 14).0).collect();
    let cfg = NetworkConfig::default();
    harness("crossroad default (k2 stages)", &cfg, &crossroad, 3);
    gemm_efficiency(&cfg, &crossroad);
    harness("synthetic default (k2 stages)", &cfg, &synth, 3);
    let k3 = NetworkConfig {
        stage_kernel: 3,
        ..Default::default()
    };
    harness("crossroad k3 s2 stages (SECOND-like)", &k3, &crossroad, 2);
    if harness_only {
        return;
    }
    let mut c = Criterion::default()
        .sample_size(30)
        .measurement_time(std::time::Duration::from_secs(4))
        .configure_from_args();
    let cloud = &crossroad[crossroad.len() / 2];
    let mut net = Network::new(&cfg, 1);
    let d: Vec<f32> = vec![1e-3; net.forward(cloud).values.len()];
    c.bench_function("perception_network/forward_crossroad", |b| {
        b.iter(|| black_box(net.forward(black_box(cloud)).values.len()))
    });
    c.bench_function("perception_network/train_step_fwd_bwd_crossroad", |b| {
        b.iter(|| {
            net.forward(black_box(cloud));
            net.backward(black_box(&d));
        })
    });
    c.final_summary();
}
