//! Fused forward kernel for `f32`: per tap, `y[out] += x[in] · W_tap` for
//! every `(in, out)` pair, reading the input rows where they are (no gather
//! copy) and adding the result rows straight into the output (no scatter
//! pass). An AVX-512 register-blocked micro-kernel: `MR` pairs × `cout`
//! columns of accumulators, one broadcast of `x[in_r][k]` and `cout / 16`
//! weight vectors per `k`.
//!
//! Why not faer per tap: the per-tap GEMMs are tiny (`k`, `n` ≤ 64) and the
//! gather copy, GEMM output buffer and scatter-add each cost a pass over
//! memory; here each pair's input row is read once and its output row read and
//! written once. Summation order over `cin` is plain `k = 0, 1, …` (faer blocks
//! differently), so results equal the faer path up to f32 rounding.
//!
//! Used when the CPU has AVX-512F (detected at run time: the workspace does
//! not build with `target-cpu=native`) and `cout` is 16, 32, 64 or 128;
//! otherwise [`super::conv_forward`] keeps the gather → faer → scatter path.

use super::rulebook::Rulebook;

/// Whether [`tap_forward`] can run `cout` on this machine.
#[inline]
pub(crate) fn supported(cout: usize) -> bool {
    matches!(cout, 16 | 32 | 64 | 128) && has_avx512()
}

#[inline]
fn has_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        // std caches the CPUID result; this is a load and a test.
        std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `y[out_p] += x[in_p] · W` over `pairs` (`None`: the identity tap, rows
/// `0..rb.n_out()` map to themselves). `w` is `cin × cout` row-major.
///
/// Panics unless [`supported`]`(cout)`; indices are checked against the
/// buffer sizes before the unchecked kernel runs.
pub(crate) fn tap_forward(
    rb: &Rulebook,
    pairs: Option<&[[u32; 2]]>,
    x: &[f32],
    cin: usize,
    w: &[f32],
    cout: usize,
    y: &mut [f32],
) {
    assert!(
        supported(cout),
        "fused kernel: cout {cout} unsupported here"
    );
    assert!(w.len() >= cin * cout, "fused kernel: weight too short");
    assert!(x.len() >= rb.n_in() * cin && y.len() >= rb.n_out() * cout);
    if let Some(p) = pairs {
        // The rulebook builders only emit in-range rows; this guards the
        // unchecked loads below against a corrupted rulebook (one pass, cheap).
        let (n_in, n_out) = (rb.n_in() as u32, rb.n_out() as u32);
        assert!(
            p.iter().all(|&[i, o]| i < n_in && o < n_out),
            "rulebook pair out of range"
        );
    } else {
        assert!(rb.n_in() == rb.n_out(), "identity tap needs n_in == n_out");
    }
    #[cfg(target_arch = "x86_64")]
    {
        let rows = match pairs {
            Some(p) => Rows::Pairs(p),
            None => Rows::Identity(rb.n_out()),
        };
        // SAFETY: AVX-512F is present (`supported`); every row index is in
        // range of `x` (`n_in × cin`) and `y` (`n_out × cout`), checked above,
        // and `w` holds `cin × cout` values.
        unsafe {
            match cout {
                16 => avx512::run::<1, 16>(rows, x.as_ptr(), cin, w.as_ptr(), y.as_mut_ptr()),
                32 => avx512::run::<2, 12>(rows, x.as_ptr(), cin, w.as_ptr(), y.as_mut_ptr()),
                64 => avx512::run::<4, 6>(rows, x.as_ptr(), cin, w.as_ptr(), y.as_mut_ptr()),
                128 => avx512::run::<8, 3>(rows, x.as_ptr(), cin, w.as_ptr(), y.as_mut_ptr()),
                _ => unreachable!("checked by supported()"),
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("supported() is false off x86_64");
}

#[derive(Clone, Copy)]
enum Rows<'a> {
    Pairs(&'a [[u32; 2]]),
    Identity(usize),
}

impl Rows<'_> {
    #[inline(always)]
    fn len(&self) -> usize {
        match self {
            Rows::Pairs(p) => p.len(),
            Rows::Identity(n) => *n,
        }
    }

    /// `(input row, output row)` of pair `i` (`i < len`).
    #[inline(always)]
    fn get(&self, i: usize) -> (usize, usize) {
        match self {
            Rows::Pairs(p) => {
                let [a, b] = p[i];
                (a as usize, b as usize)
            }
            Rows::Identity(_) => (i, i),
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Rows;
    use std::arch::x86_64::*;

    /// Whole blocks of `MR` rows, then the rest one row at a time.
    ///
    /// # Safety
    /// AVX-512F must be available; every input row `r` must satisfy
    /// `(r + 1) · cin ≤ len(x)`, every output row `(r + 1) · 16·NV ≤ len(y)`,
    /// `w` must hold `cin · 16·NV` values.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn run<const NV: usize, const MR: usize>(
        rows: Rows<'_>,
        x: *const f32,
        cin: usize,
        w: *const f32,
        y: *mut f32,
    ) {
        let n = rows.len();
        let mut i = 0;
        while i + MR <= n {
            // SAFETY: forwarded contract.
            unsafe { block::<NV, MR>(rows, i, x, cin, w, y) };
            i += MR;
        }
        while i < n {
            // SAFETY: forwarded contract.
            unsafe { block::<NV, 1>(rows, i, x, cin, w, y) };
            i += 1;
        }
    }

    /// Rows `i .. i + MR`: accumulators `MR × NV` zmm, `k` outermost.
    // Index loops over the const-size register arrays: one pattern for the
    // FMA grid and the stores, fully unrolled either way.
    #[allow(clippy::needless_range_loop)]
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn block<const NV: usize, const MR: usize>(
        rows: Rows<'_>,
        i: usize,
        x: *const f32,
        cin: usize,
        w: *const f32,
        y: *mut f32,
    ) {
        let cout = 16 * NV;
        let mut xr = [x; MR];
        let mut yr = [y; MR];
        for r in 0..MR {
            let (a, b) = rows.get(i + r);
            // SAFETY: rows are in range (caller's contract).
            unsafe {
                xr[r] = x.add(a * cin);
                yr[r] = y.add(b * cout);
            }
        }
        let mut acc = [[_mm512_setzero_ps(); NV]; MR];
        for k in 0..cin {
            let mut wv = [_mm512_setzero_ps(); NV];
            for (v, wv) in wv.iter_mut().enumerate() {
                // SAFETY: `k < cin`, `v < NV`: inside `w` (cin × cout).
                *wv = unsafe { _mm512_loadu_ps(w.add(k * cout + 16 * v)) };
            }
            for r in 0..MR {
                // SAFETY: `k < cin` inside input row `r`.
                let b = _mm512_set1_ps(unsafe { *xr[r].add(k) });
                for v in 0..NV {
                    acc[r][v] = _mm512_fmadd_ps(b, wv[v], acc[r][v]);
                }
            }
        }
        for r in 0..MR {
            for v in 0..NV {
                // SAFETY: output row `r` holds `cout` values.
                unsafe {
                    let p = yr[r].add(16 * v);
                    _mm512_storeu_ps(p, _mm512_add_ps(_mm512_loadu_ps(p), acc[r][v]));
                }
            }
        }
    }
}
