//! The core's f32 FMA peak, measured: "% of peak" figures are relative to the machine the
//! benchmark runs on, not to a constant of another CPU.
//!
//! A loop of independent fused multiply-adds on as many vector accumulators as it takes to
//! cover the FMA latency on every port (Zen 3 and Sapphire Rapids have 2 FMA ports of 4-cycle
//! latency, so 8 chains in flight suffice: 12 with AVX2, which leaves room in its 16 registers
//! for the two operands, 16 with AVX-512's 32 registers), at the widest width the
//! CPU has (AVX-512F, else AVX2 + FMA, else none). Each run is timed in thread CPU time, so
//! time the core spent on other processes does not count, and the best of several runs is the
//! peak: what disturbance is left (caches, frequency) only slows a run down.

use crate::thread_cpu_ms;

/// A measured peak.
#[derive(Debug, Clone, Copy)]
pub struct Peak {
    /// Best f32 GFLOP/s of one thread.
    pub gflops: f64,
    /// "avx512f", "avx2+fma" or "none".
    pub isa: &'static str,
}

/// Runs `runs` timed runs of about `run_ms` of CPU time each and returns the best; `None` on a CPU with
/// neither AVX-512F nor AVX2 + FMA.
pub fn measure(runs: usize, run_ms: f64) -> Option<Peak> {
    let (isa, kernel): (&'static str, fn(u64) -> f32) = pick()?;
    // Calibrate the iteration count on a short run, then time.
    let mut iters = 1u64 << 14;
    loop {
        let t = thread_cpu_ms();
        std::hint::black_box(kernel(iters));
        let ms = thread_cpu_ms() - t;
        if ms > run_ms / 4.0 || iters > 1 << 40 {
            iters = ((iters as f64) * run_ms / ms.max(1e-3)) as u64;
            break;
        }
        iters *= 4;
    }
    let flops_per_iter = match isa {
        "avx512f" => 16 * 16 * 2,
        _ => 12 * 8 * 2,
    } as f64;
    let best = (0..runs.max(1))
        .map(|_| {
            let t = thread_cpu_ms();
            std::hint::black_box(kernel(iters));
            iters as f64 * flops_per_iter / ((thread_cpu_ms() - t) * 1e-3) * 1e-9
        })
        .fold(0.0, f64::max);
    Some(Peak { gflops: best, isa })
}

/// An FMA loop of `n` iterations, named by the ISA it needs.
type Kernel = (&'static str, fn(u64) -> f32);

#[cfg(target_arch = "x86_64")]
fn pick() -> Option<Kernel> {
    if std::arch::is_x86_feature_detected!("avx512f") {
        // SAFETY: the feature was detected just above.
        return Some(("avx512f", |n| unsafe { x86::fma_avx512(n) }));
    }
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the features were detected just above.
        return Some(("avx2+fma", |n| unsafe { x86::fma_avx2(n) }));
    }
    None
}

#[cfg(not(target_arch = "x86_64"))]
fn pick() -> Option<Kernel> {
    None
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    /// `n` iterations of 12 independent 8-lane FMAs; the sum keeps them alive.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn fma_avx2(n: u64) -> f32 {
        let a = _mm256_set1_ps(0.999_999);
        let b = _mm256_set1_ps(1e-7);
        let mut acc = [_mm256_set1_ps(1.0); 12];
        for _ in 0..n {
            for x in acc.iter_mut() {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        let mut s = _mm256_setzero_ps();
        for x in acc {
            s = _mm256_add_ps(s, x);
        }
        let mut out = [0f32; 8];
        // SAFETY: `out` holds 8 f32.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), s) };
        out.iter().sum()
    }

    /// `n` iterations of 16 independent 16-lane FMAs.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn fma_avx512(n: u64) -> f32 {
        let a = _mm512_set1_ps(0.999_999);
        let b = _mm512_set1_ps(1e-7);
        let mut acc = [_mm512_set1_ps(1.0); 16];
        for _ in 0..n {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        let mut s = _mm512_setzero_ps();
        for x in acc {
            s = _mm512_add_ps(s, x);
        }
        _mm512_reduce_add_ps(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_is_positive_where_measured() {
        if let Some(p) = measure(2, 5.0) {
            assert!(p.gflops > 1.0, "{p:?}");
        }
    }
}
