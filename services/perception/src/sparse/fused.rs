//! Fused forward kernel for `f32`: per tap, `y[out] += x[in] · W_tap` for
//! every `(in, out)` pair, reading the input rows where they are (no gather
//! copy) and adding the result rows straight into the output (no scatter
//! pass). Two register-blocked micro-kernels:
//!
//! * AVX-512F: `MR` pairs × `cout` columns of accumulators, one broadcast of
//!   `x[in_r][k]` and `cout / 16` weight vectors per `k`.
//! * AVX2 + FMA (16 ymm registers, too few for whole rows of 32–128
//!   columns): panels of 16 columns × 6 pairs, i.e. 12 accumulators, 2 weight
//!   vectors and 1 broadcast; `cout / 16` panels per block of pairs, each
//!   re-reading the block's input rows (by then in L1).
//!
//! Why not faer per tap: the per-tap GEMMs are tiny (`k`, `n` ≤ 64) and the
//! gather copy, GEMM output buffer and scatter-add each cost a pass over
//! memory; here each pair's input row is read once and its output row read and
//! written once. Summation order over `cin` is plain `k = 0, 1, …` (faer blocks
//! differently), so results equal the faer path up to f32 rounding.
//!
//! Used when `cout` is 16, 32, 64 or 128 and the CPU has AVX-512F (preferred)
//! or AVX2 + FMA, detected at run time (the workspace does not build with
//! `target-cpu=native`); otherwise [`super::conv_forward`] keeps the
//! gather → faer → scatter path. [`set_enabled`] forces that path (benchmarks).

use super::rulebook::Rulebook;
use std::sync::atomic::{AtomicBool, Ordering};

static ENABLED: AtomicBool = AtomicBool::new(true);

/// Process-wide switch for the fused kernel (on by default): off, every
/// convolution takes the gather → faer → scatter path, so the two can be timed
/// side by side on one machine.
pub fn set_enabled(on: bool) {
    ENABLED.store(on, Ordering::Relaxed);
}

/// Name of the kernel [`super::conv_forward`] uses for `cout` 16/32/64/128
/// (`None`: the faer path), for benchmark output.
pub fn kernel_name() -> Option<&'static str> {
    ENABLED
        .load(Ordering::Relaxed)
        .then(Isa::best)
        .flatten()
        .map(|isa| match isa {
            Isa::Avx512 => "AVX-512F",
            Isa::Avx2Fma => "AVX2 + FMA",
        })
}

/// Instruction set of a micro-kernel.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) enum Isa {
    Avx512,
    Avx2Fma,
}

impl Isa {
    /// Whether this CPU runs the kernel.
    pub(crate) fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            // std caches the CPUID result; this is a load and a test.
            match self {
                Isa::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
                Isa::Avx2Fma => {
                    std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma")
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = self;
            false
        }
    }

    /// The widest kernel this CPU runs.
    fn best() -> Option<Isa> {
        [Isa::Avx512, Isa::Avx2Fma]
            .into_iter()
            .find(|isa| isa.available())
    }
}

#[inline]
fn cout_ok(cout: usize) -> bool {
    matches!(cout, 16 | 32 | 64 | 128)
}

/// Whether [`tap_forward`] can run `cout` on this machine (and is enabled).
#[inline]
pub(crate) fn supported(cout: usize) -> bool {
    ENABLED.load(Ordering::Relaxed) && cout_ok(cout) && Isa::best().is_some()
}

/// `y[out_p] += x[in_p] · W` over `pairs` (`None`: the identity tap, rows
/// `0..rb.n_out()` map to themselves). `w` is `cin × cout` row-major.
///
/// Panics unless `cout` is 16/32/64/128 and the CPU has one of the kernels'
/// instruction sets; indices are checked against the buffer sizes before the
/// unchecked kernel runs.
pub(crate) fn tap_forward(
    rb: &Rulebook,
    pairs: Option<&[[u32; 2]]>,
    x: &[f32],
    cin: usize,
    w: &[f32],
    cout: usize,
    y: &mut [f32],
) {
    let isa = Isa::best().expect("fused kernel: no AVX-512F or AVX2 + FMA here");
    tap_forward_isa(isa, rb, pairs, x, cin, w, cout, y);
}

/// [`tap_forward`] on a chosen kernel (tests run the AVX2 one on AVX-512
/// machines too). Panics unless `isa` is available and `cout` is served.
#[allow(clippy::too_many_arguments)]
pub(crate) fn tap_forward_isa(
    isa: Isa,
    rb: &Rulebook,
    pairs: Option<&[[u32; 2]]>,
    x: &[f32],
    cin: usize,
    w: &[f32],
    cout: usize,
    y: &mut [f32],
) {
    assert!(
        cout_ok(cout) && isa.available(),
        "fused kernel: cout {cout} on {isa:?} unsupported here"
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
        let (xp, wp, yp) = (x.as_ptr(), w.as_ptr(), y.as_mut_ptr());
        match isa {
            // SAFETY: AVX-512F is present (`isa.available()`); every row index
            // is in range of `x` (`n_in × cin`) and `y` (`n_out × cout`),
            // checked above, and `w` holds `cin × cout` values.
            Isa::Avx512 => unsafe {
                match cout {
                    16 => avx512::run::<1, 16>(rows, xp, cin, wp, yp),
                    32 => avx512::run::<2, 12>(rows, xp, cin, wp, yp),
                    64 => avx512::run::<4, 6>(rows, xp, cin, wp, yp),
                    128 => avx512::run::<8, 3>(rows, xp, cin, wp, yp),
                    _ => unreachable!("checked by cout_ok()"),
                }
            },
            // SAFETY: AVX2 and FMA are present (`isa.available()`); row
            // indices and `w` as above.
            Isa::Avx2Fma => unsafe {
                match cout {
                    16 => avx2::run::<1>(rows, xp, cin, wp, yp),
                    32 => avx2::run::<2>(rows, xp, cin, wp, yp),
                    64 => avx2::run::<4>(rows, xp, cin, wp, yp),
                    128 => avx2::run::<8>(rows, xp, cin, wp, yp),
                    _ => unreachable!("checked by cout_ok()"),
                }
            },
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("no kernel is available off x86_64");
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

    /// The input and output row pointers of pairs `i .. i + R` (both kernels' blocks).
    ///
    /// # Safety
    /// Every pair's input row must lie inside `x` (`cin` values a row) and its output row
    /// inside `y` (`cout` values a row), and `i + R ≤ len`.
    #[inline(always)]
    unsafe fn pointers<const R: usize>(
        &self,
        i: usize,
        x: *const f32,
        cin: usize,
        y: *mut f32,
        cout: usize,
    ) -> ([*const f32; R], [*mut f32; R]) {
        let mut xr = [x; R];
        let mut yr = [y; R];
        for r in 0..R {
            let (a, b) = self.get(i + r);
            // SAFETY: in range (the caller's contract).
            unsafe {
                xr[r] = x.add(a * cin);
                yr[r] = y.add(b * cout);
            }
        }
        (xr, yr)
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
        // SAFETY: rows are in range (caller's contract).
        let (xr, yr) = unsafe { rows.pointers::<MR>(i, x, cin, y, cout) };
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

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Rows;
    use std::arch::x86_64::*;

    /// Pairs per block: 6 × 2 accumulators + 2 weight vectors + 1 broadcast
    /// = 15 of the 16 ymm registers.
    const MR: usize = 6;

    /// Whole blocks of `MR` rows, then one block of the `n % MR` left (each
    /// tail size its own unrolled kernel: tails are frequent, taps are short).
    ///
    /// # Safety
    /// AVX2 and FMA must be available; every input row `r` must satisfy
    /// `(r + 1) · cin ≤ len(x)`, every output row `(r + 1) · 16·NP ≤ len(y)`,
    /// `w` must hold `cin · 16·NP` values.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn run<const NP: usize>(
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
            unsafe { block::<NP, MR>(rows, i, x, cin, w, y) };
            i += MR;
        }
        // SAFETY: forwarded contract; `i + (n - i) = n` rows.
        unsafe {
            match n - i {
                0 => {}
                1 => block::<NP, 1>(rows, i, x, cin, w, y),
                2 => block::<NP, 2>(rows, i, x, cin, w, y),
                3 => block::<NP, 3>(rows, i, x, cin, w, y),
                4 => block::<NP, 4>(rows, i, x, cin, w, y),
                5 => block::<NP, 5>(rows, i, x, cin, w, y),
                _ => unreachable!("n - i < MR"),
            }
        }
    }

    /// Rows `i .. i + R`, one panel of 16 columns after another: `R × 2`
    /// ymm accumulators per panel, `k` innermost but for the panel loop.
    // Index loops over the const-size register arrays: one pattern for the
    // FMA grid and the stores, fully unrolled either way.
    #[allow(clippy::needless_range_loop)]
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn block<const NP: usize, const R: usize>(
        rows: Rows<'_>,
        i: usize,
        x: *const f32,
        cin: usize,
        w: *const f32,
        y: *mut f32,
    ) {
        let cout = 16 * NP;
        // SAFETY: rows are in range (caller's contract).
        let (xr, yr) = unsafe { rows.pointers::<R>(i, x, cin, y, cout) };
        for p in 0..NP {
            // SAFETY: `p < NP`: column `16·p` of `w` (cin × cout).
            let wp = unsafe { w.add(16 * p) };
            let mut acc = [[_mm256_setzero_ps(); 2]; R];
            for k in 0..cin {
                // SAFETY: `k < cin`, columns `16·p .. 16·p + 16` inside `w`.
                let (w0, w1) = unsafe {
                    let q = wp.add(k * cout);
                    (_mm256_loadu_ps(q), _mm256_loadu_ps(q.add(8)))
                };
                for r in 0..R {
                    // SAFETY: `k < cin` inside input row `r`.
                    let b = _mm256_set1_ps(unsafe { *xr[r].add(k) });
                    acc[r][0] = _mm256_fmadd_ps(b, w0, acc[r][0]);
                    acc[r][1] = _mm256_fmadd_ps(b, w1, acc[r][1]);
                }
            }
            // Row by row, so pairs of one block sharing an output row add up.
            for r in 0..R {
                // SAFETY: output row `r` holds `cout` values; `16·p + 16 ≤ cout`.
                unsafe {
                    let q = yr[r].add(16 * p);
                    _mm256_storeu_ps(q, _mm256_add_ps(_mm256_loadu_ps(q), acc[r][0]));
                    let q = q.add(8);
                    _mm256_storeu_ps(q, _mm256_add_ps(_mm256_loadu_ps(q), acc[r][1]));
                }
            }
        }
    }
}
