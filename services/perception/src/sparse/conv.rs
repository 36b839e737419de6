//! Forward and backward of one sparse convolution given its rulebook:
//! per tap gather → faer GEMM → scatter-add.

use super::fused;
use super::rulebook::Rulebook;
use super::scalar::Real;
use super::timing::{Stopwatch, Timings};
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use std::any::TypeId;

/// Scratch buffers reused across layers and frames (they only ever grow).
#[derive(Debug, Clone, Default)]
pub struct ConvWorkspace<T> {
    a: Vec<T>,
    b: Vec<T>,
    c: Vec<T>,
}

impl<T: Real> ConvWorkspace<T> {
    pub fn new() -> Self {
        Self {
            a: Vec::new(),
            b: Vec::new(),
            c: Vec::new(),
        }
    }

    fn ensure(buf: &mut Vec<T>, n: usize) {
        if buf.len() < n {
            buf.resize(n, T::ZERO);
        }
    }

    /// Pre-sizes the buffers for `rows` pairs of one tap at `channels` width.
    pub fn reserve(&mut self, rows: usize, channels: usize) {
        Self::ensure(&mut self.a, rows * channels);
        Self::ensure(&mut self.b, rows * channels);
        Self::ensure(&mut self.c, rows * channels);
    }
}

#[inline]
fn rm<T: Real>(s: &[T], rows: usize, cols: usize) -> MatRef<'_, T> {
    MatRef::from_row_major_slice(&s[..rows * cols], rows, cols)
}

#[inline]
fn rm_mut<T: Real>(s: &mut [T], rows: usize, cols: usize) -> MatMut<'_, T> {
    MatMut::from_row_major_slice_mut(&mut s[..rows * cols], rows, cols)
}

/// `s` as `f32` when `T` is `f32` (the fused kernel is `f32`-only).
#[inline]
fn as_f32<T: Real>(s: &[T]) -> Option<&[f32]> {
    (TypeId::of::<T>() == TypeId::of::<f32>()).then(|| {
        // SAFETY: `T` is `f32`, so the slice has the same layout and lifetime.
        unsafe { std::slice::from_raw_parts(s.as_ptr().cast::<f32>(), s.len()) }
    })
}

#[inline]
fn as_f32_mut<T: Real>(s: &mut [T]) -> Option<&mut [f32]> {
    (TypeId::of::<T>() == TypeId::of::<f32>()).then(|| {
        // SAFETY: `T` is `f32`; the borrow of `s` is moved into the result.
        unsafe { std::slice::from_raw_parts_mut(s.as_mut_ptr().cast::<f32>(), s.len()) }
    })
}

/// Row widths with a fully unrolled copy/add (no `memcpy` call per row).
macro_rules! dispatch_width {
    ($c:expr, $f:ident, $($arg:expr),*) => {
        match $c {
            4 => $f::<T, SIDE, 4>($($arg),*),
            7 => $f::<T, SIDE, 7>($($arg),*), // voxel features
            9 => $f::<T, SIDE, 9>($($arg),*), // head channels
            8 => $f::<T, SIDE, 8>($($arg),*),
            16 => $f::<T, SIDE, 16>($($arg),*),
            32 => $f::<T, SIDE, 32>($($arg),*),
            64 => $f::<T, SIDE, 64>($($arg),*),
            128 => $f::<T, SIDE, 128>($($arg),*),
            _ => $f::<T, SIDE, 0>($($arg),*),
        }
    };
}

/// Copies row `pair[SIDE]` of `src` into consecutive rows of `dst`.
#[inline]
fn gather<T: Real, const SIDE: usize>(src: &[T], c: usize, pairs: &[[u32; 2]], dst: &mut [T]) {
    dispatch_width!(c, gather_w, src, c, pairs, dst)
}

/// `W` = row width known at compile time (0: use `c`).
#[inline(always)]
fn gather_w<T: Real, const SIDE: usize, const W: usize>(
    src: &[T],
    c: usize,
    pairs: &[[u32; 2]],
    dst: &mut [T],
) {
    let c = if W == 0 { c } else { W };
    for (d, p) in dst.chunks_exact_mut(c).zip(pairs) {
        let s = p[SIDE] as usize * c;
        let s = &src[s..s + c];
        for (o, &v) in d.iter_mut().zip(s) {
            *o = v;
        }
    }
}

/// Adds consecutive rows of `src` into row `pair[SIDE]` of `dst`.
#[inline]
fn scatter_add<T: Real, const SIDE: usize>(src: &[T], c: usize, pairs: &[[u32; 2]], dst: &mut [T]) {
    dispatch_width!(c, scatter_add_w, src, c, pairs, dst)
}

#[inline(always)]
fn scatter_add_w<T: Real, const SIDE: usize, const W: usize>(
    src: &[T],
    c: usize,
    pairs: &[[u32; 2]],
    dst: &mut [T],
) {
    let c = if W == 0 { c } else { W };
    for (s, p) in src.chunks_exact(c).zip(pairs) {
        let o = p[SIDE] as usize * c;
        for (d, &v) in dst[o..o + c].iter_mut().zip(s) {
            *d += v;
        }
    }
}

fn check_shapes(rb: &Rulebook, x: usize, cin: usize, w: usize, cout: usize, y: usize) {
    assert_eq!(
        x,
        rb.n_in() * cin,
        "input features: {} rows × {cin} expected",
        rb.n_in()
    );
    assert_eq!(
        w,
        rb.taps() * cin * cout,
        "weight: [{}, {cin}, {cout}] expected",
        rb.taps()
    );
    assert_eq!(
        y,
        rb.n_out() * cout,
        "output: {} rows × {cout} expected",
        rb.n_out()
    );
}

/// `y = act(bias + Σ_tap scatter(gather(x)·W_tap))`, `y` of `n_out × cout`.
///
/// `weight` is `[taps, cin, cout]` row-major, `bias` is `[cout]`. When
/// `timings` is given, gather/GEMM/scatter time is added to it.
#[allow(clippy::too_many_arguments)]
pub fn conv_forward<T: Real>(
    rb: &Rulebook,
    x: &[T],
    cin: usize,
    weight: &[T],
    bias: &[T],
    cout: usize,
    relu: bool,
    y: &mut [T],
    ws: &mut ConvWorkspace<T>,
    timings: Option<&mut Timings>,
) {
    check_shapes(rb, x.len(), cin, weight.len(), cout, y.len());
    assert_eq!(bias.len(), cout, "bias: [{cout}] expected");
    let mut t = Timings::default();
    let mut sw = Stopwatch::start(timings.is_some());
    for row in y.chunks_exact_mut(cout) {
        row.copy_from_slice(bias);
    }
    sw.lap(&mut t.scatter_ns);
    let wsz = cin * cout;
    if let (Some(x32), Some(w32), Some(y32)) = (as_f32(x), as_f32(weight), as_f32_mut(y))
        && fused::supported(cout)
    {
        // Same tap order as below (identity first), so only the order of the
        // `cin` sum inside one tap differs from the faer path.
        if let Some(c) = rb.identity_tap() {
            fused::tap_forward(rb, None, x32, cin, &w32[c * wsz..], cout, y32);
        }
        for tap in 0..rb.taps() {
            let pairs = rb.pairs(tap);
            if !pairs.is_empty() {
                fused::tap_forward(rb, Some(pairs), x32, cin, &w32[tap * wsz..], cout, y32);
            }
        }
        sw.lap(&mut t.gemm_ns);
        if relu {
            for v in y32.iter_mut() {
                *v = v.max(0.0);
            }
            sw.lap(&mut t.scatter_ns);
        }
        if let Some(acc) = timings {
            acc.gemm_ns += t.gemm_ns;
            acc.scatter_ns += t.scatter_ns;
        }
        return;
    }
    if let Some(c) = rb.identity_tap() {
        let n = rb.n_out();
        matmul(
            rm_mut(y, n, cout),
            Accum::Add,
            rm(x, n, cin),
            rm(&weight[c * wsz..], cin, cout),
            T::ONE,
            Par::Seq,
        );
        sw.lap(&mut t.gemm_ns);
    }
    for tap in 0..rb.taps() {
        let pairs = rb.pairs(tap);
        let n = pairs.len();
        if n == 0 {
            continue;
        }
        ConvWorkspace::ensure(&mut ws.a, n * cin);
        ConvWorkspace::ensure(&mut ws.b, n * cout);
        gather::<T, 0>(x, cin, pairs, &mut ws.a[..n * cin]);
        sw.lap(&mut t.gather_ns);
        matmul(
            rm_mut(&mut ws.b, n, cout),
            Accum::Replace,
            rm(&ws.a, n, cin),
            rm(&weight[tap * wsz..], cin, cout),
            T::ONE,
            Par::Seq,
        );
        sw.lap(&mut t.gemm_ns);
        scatter_add::<T, 1>(&ws.b[..n * cout], cout, pairs, y);
        sw.lap(&mut t.scatter_ns);
    }
    if relu {
        for v in y.iter_mut() {
            *v = v.relu();
        }
        sw.lap(&mut t.scatter_ns);
    }
    if let Some(acc) = timings {
        acc.gather_ns += t.gather_ns;
        acc.gemm_ns += t.gemm_ns;
        acc.scatter_ns += t.scatter_ns;
    }
}

/// Gradients of [`conv_forward`].
///
/// `y` is the forward output (after ReLU when `relu`), `dy` the loss gradient
/// with respect to it; `dy` is overwritten with the gradient with respect to
/// the pre-activation. Accumulates (`+=`) into `dx` (when given; `n_in × cin`),
/// `dw` (`[taps, cin, cout]`) and `db` (`[cout]`):
/// `dX[in_k] += dY[out_k]·W_kᵀ`, `dW_k += X[in_k]ᵀ·dY[out_k]`, `db += Σ dY`.
#[allow(clippy::too_many_arguments)]
pub fn conv_backward<T: Real>(
    rb: &Rulebook,
    x: &[T],
    cin: usize,
    weight: &[T],
    cout: usize,
    relu: bool,
    y: &[T],
    dy: &mut [T],
    mut dx: Option<&mut [T]>,
    dw: &mut [T],
    db: &mut [T],
    ws: &mut ConvWorkspace<T>,
    timings: Option<&mut Timings>,
) {
    check_shapes(rb, x.len(), cin, weight.len(), cout, y.len());
    assert_eq!(
        dy.len(),
        y.len(),
        "output gradient: same shape as the output expected"
    );
    assert_eq!(
        dw.len(),
        weight.len(),
        "weight gradient: same shape as the weight expected"
    );
    assert_eq!(db.len(), cout, "bias gradient: [{cout}] expected");
    if let Some(dx) = dx.as_deref() {
        assert_eq!(
            dx.len(),
            x.len(),
            "input gradient: same shape as the input expected"
        );
    }
    let mut t = Timings::default();
    let mut sw = Stopwatch::start(timings.is_some());
    if relu {
        for (g, &v) in dy.iter_mut().zip(y) {
            // Branch-free mask (vectorises): y > 0 exactly where the unit was active.
            *g = if v > T::ZERO { *g } else { T::ZERO };
        }
    }
    for row in dy.chunks_exact(cout) {
        for (b, &g) in db.iter_mut().zip(row) {
            *b += g;
        }
    }
    sw.lap(&mut t.scatter_ns);
    let wsz = cin * cout;
    if let Some(c) = rb.identity_tap() {
        let n = rb.n_out();
        let w_c = &weight[c * wsz..(c + 1) * wsz];
        matmul(
            rm_mut(&mut dw[c * wsz..], cin, cout),
            Accum::Add,
            rm(x, n, cin).transpose(),
            rm(dy, n, cout),
            T::ONE,
            Par::Seq,
        );
        if let Some(dx) = dx.as_deref_mut() {
            matmul(
                rm_mut(dx, n, cin),
                Accum::Add,
                rm(dy, n, cout),
                rm(w_c, cin, cout).transpose(),
                T::ONE,
                Par::Seq,
            );
        }
        sw.lap(&mut t.gemm_ns);
    }
    for tap in 0..rb.taps() {
        let pairs = rb.pairs(tap);
        let n = pairs.len();
        if n == 0 {
            continue;
        }
        ConvWorkspace::ensure(&mut ws.a, n * cin);
        ConvWorkspace::ensure(&mut ws.b, n * cout);
        gather::<T, 0>(x, cin, pairs, &mut ws.a[..n * cin]);
        gather::<T, 1>(dy, cout, pairs, &mut ws.b[..n * cout]);
        sw.lap(&mut t.gather_ns);
        matmul(
            rm_mut(&mut dw[tap * wsz..], cin, cout),
            Accum::Add,
            rm(&ws.a, n, cin).transpose(),
            rm(&ws.b, n, cout),
            T::ONE,
            Par::Seq,
        );
        sw.lap(&mut t.gemm_ns);
        if let Some(dx) = dx.as_deref_mut() {
            ConvWorkspace::ensure(&mut ws.c, n * cin);
            matmul(
                rm_mut(&mut ws.c, n, cin),
                Accum::Replace,
                rm(&ws.b, n, cout),
                rm(&weight[tap * wsz..], cin, cout).transpose(),
                T::ONE,
                Par::Seq,
            );
            sw.lap(&mut t.gemm_ns);
            scatter_add::<T, 0>(&ws.c[..n * cin], cin, pairs, dx);
            sw.lap(&mut t.scatter_ns);
        }
    }
    if let Some(acc) = timings {
        acc.gather_ns += t.gather_ns;
        acc.gemm_ns += t.gemm_ns;
        acc.scatter_ns += t.scatter_ns;
    }
}
