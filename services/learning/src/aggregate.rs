//! Aggregation rules (FedAvg, coordinate median, trimmed mean), the FedProx proximal term and
//! the per-upload validation that runs before anything is averaged.

use crate::model::{GlobalModel, ModelUpdate};
use std::sync::Arc;

/// How accepted client models are combined into the next global model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Aggregator {
    /// g = Σ n_k w_k / Σ n_k.
    FedAvg,
    /// Coordinate-wise median (mean of the two middle values for an even count); unweighted.
    Median,
    /// Coordinate-wise mean of the values left after dropping ⌊trim_fraction·K⌋ at each end;
    /// unweighted (as Flower's FedTrimmedAvg).
    TrimmedMean { trim_fraction: f32 },
}

/// Why an aggregation call could not run (a caller bug, not a bad client).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum AggregateError {
    #[error("nothing to aggregate")]
    NoInputs,
    #[error("input {index} has {got} values, expected {expected}")]
    LengthMismatch {
        index: usize,
        expected: usize,
        got: usize,
    },
    #[error("{weights} weights for {models} models")]
    WeightCount { models: usize, weights: usize },
    #[error("the sample counts sum to zero")]
    ZeroTotalWeight,
    #[error("trim fraction must be in [0, 0.5)")]
    BadTrimFraction,
}

fn check_lengths(models: &[&[f32]], out: &[f32]) -> Result<(), AggregateError> {
    if models.is_empty() {
        return Err(AggregateError::NoInputs);
    }
    for (index, m) in models.iter().enumerate() {
        if m.len() != out.len() {
            return Err(AggregateError::LengthMismatch {
                index,
                expected: out.len(),
                got: m.len(),
            });
        }
    }
    Ok(())
}

/// FedAvg: `out = Σ n_k w_k / Σ n_k`, summed in input order (callers sort for determinism).
pub fn fedavg_into(
    models: &[&[f32]],
    num_samples: &[u64],
    out: &mut [f32],
) -> Result<(), AggregateError> {
    check_lengths(models, out)?;
    if num_samples.len() != models.len() {
        return Err(AggregateError::WeightCount {
            models: models.len(),
            weights: num_samples.len(),
        });
    }
    let total: f64 = num_samples.iter().map(|&n| n as f64).sum();
    if total <= 0.0 {
        return Err(AggregateError::ZeroTotalWeight);
    }
    // Weights normalised in f64, applied in f32, in blocks that stay in L1 so `out` is written
    // once instead of once per client.
    let a: Vec<f32> = num_samples
        .iter()
        .map(|&n| (n as f64 / total) as f32)
        .collect();
    const BLOCK: usize = 2048;
    for (bi, ob) in out.chunks_mut(BLOCK).enumerate() {
        let lo = bi * BLOCK;
        let hi = lo + ob.len();
        for (o, &x) in ob.iter_mut().zip(&models[0][lo..hi]) {
            *o = a[0] * x;
        }
        for (m, &ak) in models.iter().zip(&a).skip(1) {
            for (o, &x) in ob.iter_mut().zip(&m[lo..hi]) {
                *o += ak * x;
            }
        }
    }
    Ok(())
}

/// f32 → i32 whose integer order is IEEE total order (as `f32::total_cmp`); an involution.
#[inline(always)]
fn ordered_key(bits: i32) -> i32 {
    bits ^ ((((bits >> 31) as u32) >> 1) as i32)
}

/// Column block width for the order statistics: K rows of this many keys stay in L1.
const OS_BLOCK: usize = 256;
/// Above this many clients a per-coordinate sort beats the K-pass network.
const OS_NETWORK_MAX: usize = 64;

/// Coordinate-wise order statistics: for every coordinate, sorts the K client values (total
/// order) and writes the mean of sorted positions `keep.0 .. keep.1`.
/// Small K: a branchless odd-even transposition network over blocks of coordinates (integer
/// min/max on ordered keys, vectorised), instead of one branchy sort per coordinate.
fn order_statistic_into(models: &[&[f32]], out: &mut [f32], keep: (usize, usize)) {
    let k = models.len();
    if k > OS_NETWORK_MAX {
        let mut col = vec![0i32; k];
        for (i, o) in out.iter_mut().enumerate() {
            for (c, m) in col.iter_mut().zip(models) {
                *c = ordered_key(m[i].to_bits() as i32);
            }
            col.sort_unstable();
            *o = col[keep.0..keep.1]
                .iter()
                .map(|&c| key_value(c))
                .sum::<f32>()
                / (keep.1 - keep.0) as f32;
        }
        return;
    }
    let mut rows = vec![0i32; k * OS_BLOCK];
    for (bi, ob) in out.chunks_mut(OS_BLOCK).enumerate() {
        let lo = bi * OS_BLOCK;
        let n = ob.len();
        for (r, m) in rows.chunks_exact_mut(OS_BLOCK).zip(models) {
            for (d, &x) in r[..n].iter_mut().zip(&m[lo..lo + n]) {
                *d = ordered_key(x.to_bits() as i32);
            }
        }
        // K passes of compare-exchange between neighbouring rows sort every column.
        for pass in 0..k {
            let mut i = pass % 2;
            while i + 1 < k {
                let (a, b) = rows.split_at_mut((i + 1) * OS_BLOCK);
                let ra = &mut a[i * OS_BLOCK..i * OS_BLOCK + n];
                let rb = &mut b[..n];
                for (x, y) in ra.iter_mut().zip(rb.iter_mut()) {
                    let (mn, mx) = ((*x).min(*y), (*x).max(*y));
                    *x = mn;
                    *y = mx;
                }
                i += 2;
            }
        }
        // Rows are now sorted columns: reduce the kept rows element-wise.
        let (first, last) = keep;
        let count = (last - first) as f32;
        for (r, row) in rows
            .chunks_exact(OS_BLOCK)
            .enumerate()
            .take(last)
            .skip(first)
        {
            if r == first {
                for (o, &c) in ob.iter_mut().zip(&row[..n]) {
                    *o = key_value(c);
                }
            } else {
                for (o, &c) in ob.iter_mut().zip(&row[..n]) {
                    *o += key_value(c);
                }
            }
        }
        if last - first > 1 {
            ob.iter_mut().for_each(|o| *o /= count);
        }
    }
}

#[inline(always)]
fn key_value(k: i32) -> f32 {
    f32::from_bits(ordered_key(k) as u32)
}

/// Coordinate-wise median.
pub fn median_into(models: &[&[f32]], out: &mut [f32]) -> Result<(), AggregateError> {
    check_lengths(models, out)?;
    let k = models.len();
    let keep = if k % 2 == 1 {
        (k / 2, k / 2 + 1)
    } else {
        (k / 2 - 1, k / 2 + 1)
    };
    order_statistic_into(models, out, keep);
    Ok(())
}

/// Number of values dropped at each end for `k` inputs.
pub fn trim_count(k: usize, trim_fraction: f32) -> usize {
    ((trim_fraction as f64) * k as f64).floor() as usize
}

/// Coordinate-wise trimmed mean.
pub fn trimmed_mean_into(
    models: &[&[f32]],
    trim_fraction: f32,
    out: &mut [f32],
) -> Result<(), AggregateError> {
    check_lengths(models, out)?;
    if !(0.0..0.5).contains(&trim_fraction) {
        return Err(AggregateError::BadTrimFraction);
    }
    let k = models.len();
    let t = trim_count(k, trim_fraction);
    if t == 0 {
        // Nothing trimmed: the plain mean, without sorting.
        let w = vec![1u64; k];
        return fedavg_into(models, &w, out);
    }
    order_statistic_into(models, out, (t, k - t));
    Ok(())
}

impl Aggregator {
    /// Combines `models` (with their sample counts, used by FedAvg only) into `out`.
    pub fn aggregate_into(
        &self,
        models: &[&[f32]],
        num_samples: &[u64],
        out: &mut [f32],
    ) -> Result<(), AggregateError> {
        match *self {
            Aggregator::FedAvg => fedavg_into(models, num_samples, out),
            Aggregator::Median => median_into(models, out),
            Aggregator::TrimmedMean { trim_fraction } => {
                trimmed_mean_into(models, trim_fraction, out)
            }
        }
    }
}

/// FedProx: adds the gradient of (μ/2)·‖w − g‖², i.e. μ(w − g), to `grad`. Call it on every
/// tensor after the backward pass and before the optimiser step (`g` is the round's global
/// model, sliced with [`crate::Manifest::range`]). Does not allocate.
pub fn add_proximal_grad(
    grad: &mut [f32],
    w: &[f32],
    g: &[f32],
    mu: f32,
) -> Result<(), AggregateError> {
    if w.len() != grad.len() || g.len() != grad.len() {
        return Err(AggregateError::LengthMismatch {
            index: if w.len() != grad.len() { 0 } else { 1 },
            expected: grad.len(),
            got: if w.len() != grad.len() {
                w.len()
            } else {
                g.len()
            },
        });
    }
    if mu == 0.0 {
        return Ok(());
    }
    for ((d, &wi), &gi) in grad.iter_mut().zip(w).zip(g) {
        *d += mu * (wi - gi);
    }
    Ok(())
}

/// The FedProx proximal loss (μ/2)·‖w − g‖² (for logging next to the detection loss).
pub fn proximal_loss(w: &[f32], g: &[f32], mu: f32) -> f32 {
    0.5 * mu * sq_dist(w, g) as f32
}

/// ‖a − b‖² accumulated in f64 over f32 lanes (vectorises; precise enough for 10⁷ values).
fn sq_dist(a: &[f32], b: &[f32]) -> f64 {
    const L: usize = 16;
    let mut total = 0.0f64;
    let ca = a.chunks_exact(L);
    let cb = b.chunks_exact(L);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    // Flush the f32 lanes every 4096 values so their rounding error stays small.
    let mut lanes = [0.0f32; L];
    for (n, (x, y)) in ca.zip(cb).enumerate() {
        for j in 0..L {
            let d = x[j] - y[j];
            lanes[j] += d * d;
        }
        if n % 256 == 255 {
            total += lanes.iter().map(|&v| v as f64).sum::<f64>();
            lanes = [0.0; L];
        }
    }
    total += lanes.iter().map(|&v| v as f64).sum::<f64>();
    for (x, y) in ra.iter().zip(rb) {
        let d = (x - y) as f64;
        total += d * d;
    }
    total
}

/// Bounds on an upload, checked before it may be averaged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ValidationConfig {
    /// Reject when ‖w_k − g‖₂ exceeds this.
    pub max_update_norm: f32,
    /// Reject when ‖w_k − g‖₂ exceeds this multiple of the round's median norm (0 = off).
    pub max_update_norm_ratio: f32,
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self {
            max_update_norm: 100.0,
            max_update_norm_ratio: 4.0,
        }
    }
}

/// Why an upload was refused. `Copy`, so rounds count it without allocating.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RejectReason {
    #[error(
        "tensor names/shapes differ from the global model (manifest hash {got:#018x}, expected {expected:#018x})"
    )]
    ManifestMismatch { expected: u64, got: u64 },
    #[error("{got} parameters, the global model has {expected}")]
    LengthMismatch { expected: usize, got: usize },
    #[error("trained for round {got}, the open round is {expected}")]
    WrongRound { expected: u32, got: u32 },
    #[error("no round is open")]
    NoOpenRound,
    #[error("client {client_id} is not expected in this round")]
    UnexpectedClient { client_id: u32 },
    #[error("client {client_id} already uploaded in this round")]
    DuplicateClient { client_id: u32 },
    #[error("the update reports zero training samples")]
    NoSamples,
    #[error("parameter {index} is NaN or infinite")]
    NonFinite { index: usize },
    #[error("update norm {norm} exceeds the bound {bound}")]
    NormTooLarge { norm: f32, bound: f32 },
    #[error("update norm {norm} exceeds {ratio} × the round's median norm {median}")]
    NormOutlier { norm: f32, median: f32, ratio: f32 },
}

/// Field-less kind of a [`RejectReason`], for counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum RejectKind {
    ManifestMismatch,
    LengthMismatch,
    WrongRound,
    NoOpenRound,
    UnexpectedClient,
    DuplicateClient,
    NoSamples,
    NonFinite,
    NormTooLarge,
    NormOutlier,
}

impl RejectKind {
    pub const COUNT: usize = 10;
    pub const ALL: [RejectKind; Self::COUNT] = [
        RejectKind::ManifestMismatch,
        RejectKind::LengthMismatch,
        RejectKind::WrongRound,
        RejectKind::NoOpenRound,
        RejectKind::UnexpectedClient,
        RejectKind::DuplicateClient,
        RejectKind::NoSamples,
        RejectKind::NonFinite,
        RejectKind::NormTooLarge,
        RejectKind::NormOutlier,
    ];
    /// Stable snake_case name (for stats files).
    pub fn as_str(&self) -> &'static str {
        match self {
            RejectKind::ManifestMismatch => "manifest_mismatch",
            RejectKind::LengthMismatch => "length_mismatch",
            RejectKind::WrongRound => "wrong_round",
            RejectKind::NoOpenRound => "no_open_round",
            RejectKind::UnexpectedClient => "unexpected_client",
            RejectKind::DuplicateClient => "duplicate_client",
            RejectKind::NoSamples => "no_samples",
            RejectKind::NonFinite => "non_finite",
            RejectKind::NormTooLarge => "norm_too_large",
            RejectKind::NormOutlier => "norm_outlier",
        }
    }
}

impl RejectReason {
    pub fn kind(&self) -> RejectKind {
        match self {
            RejectReason::ManifestMismatch { .. } => RejectKind::ManifestMismatch,
            RejectReason::LengthMismatch { .. } => RejectKind::LengthMismatch,
            RejectReason::WrongRound { .. } => RejectKind::WrongRound,
            RejectReason::NoOpenRound => RejectKind::NoOpenRound,
            RejectReason::UnexpectedClient { .. } => RejectKind::UnexpectedClient,
            RejectReason::DuplicateClient { .. } => RejectKind::DuplicateClient,
            RejectReason::NoSamples => RejectKind::NoSamples,
            RejectReason::NonFinite { .. } => RejectKind::NonFinite,
            RejectReason::NormTooLarge { .. } => RejectKind::NormTooLarge,
            RejectReason::NormOutlier { .. } => RejectKind::NormOutlier,
        }
    }
}

/// Checks one upload against the global model: same manifest, every value finite, sample count
/// positive, ‖w_k − g‖₂ ≤ `max_update_norm`. Returns the update norm. One pass over the data;
/// does not allocate. (The relative-to-median check needs the whole round; see
/// [`crate::FlServer::close_round`].)
pub fn validate_update(
    update: &ModelUpdate,
    global: &GlobalModel,
    cfg: &ValidationConfig,
) -> Result<f32, RejectReason> {
    if !Arc::ptr_eq(&update.manifest, &global.manifest) && *update.manifest != *global.manifest {
        return Err(RejectReason::ManifestMismatch {
            expected: global.manifest.hash(),
            got: update.manifest.hash(),
        });
    }
    if update.params.len() != global.params.len() {
        return Err(RejectReason::LengthMismatch {
            expected: global.params.len(),
            got: update.params.len(),
        });
    }
    if update.num_samples == 0 {
        return Err(RejectReason::NoSamples);
    }
    let sq = sq_dist(&update.params, &global.params);
    if !sq.is_finite() {
        // Slow path only for bad uploads: find the first non-finite value to report it.
        if let Some(index) = update.params.iter().position(|v| !v.is_finite()) {
            return Err(RejectReason::NonFinite { index });
        }
    }
    let norm = sq.sqrt() as f32;
    // NaN-safe: a NaN norm (inf − inf) is refused too.
    if norm.is_nan() || norm > cfg.max_update_norm {
        return Err(RejectReason::NormTooLarge {
            norm,
            bound: cfg.max_update_norm,
        });
    }
    Ok(norm)
}

/// Euclidean distance ‖a − b‖₂ (f64 accumulation).
pub fn l2_distance(a: &[f32], b: &[f32]) -> f32 {
    sq_dist(a, b).sqrt() as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fedavg_weights_by_samples() {
        let a = [1.0f32, 2.0, 3.0];
        let b = [3.0f32, 6.0, -3.0];
        let mut out = [0.0f32; 3];
        fedavg_into(&[&a, &b], &[1, 1], &mut out).unwrap();
        assert_eq!(out, [2.0, 4.0, 0.0]);
        // n = (3, 1): g = (3a + b) / 4.
        fedavg_into(&[&a, &b], &[3, 1], &mut out).unwrap();
        assert_eq!(out, [1.5, 3.0, 1.5]);
        assert_eq!(
            fedavg_into(&[&a, &b], &[0, 0], &mut out),
            Err(AggregateError::ZeroTotalWeight)
        );
        assert_eq!(
            fedavg_into(&[&a, &b[..2]], &[1, 1], &mut out),
            Err(AggregateError::LengthMismatch {
                index: 1,
                expected: 3,
                got: 2
            })
        );
        assert_eq!(
            fedavg_into(&[], &[], &mut out),
            Err(AggregateError::NoInputs)
        );
    }

    #[test]
    fn median_and_trimmed_mean_of_known_vectors() {
        let m: Vec<[f32; 2]> = vec![
            [1.0, 10.0],
            [5.0, -2.0],
            [2.0, 0.0],
            [100.0, 4.0],
            [3.0, 3.0],
        ];
        let refs: Vec<&[f32]> = m.iter().map(|v| v.as_slice()).collect();
        let mut out = [0.0f32; 2];
        median_into(&refs, &mut out).unwrap();
        assert_eq!(out, [3.0, 3.0]);
        median_into(&refs[..4], &mut out).unwrap();
        assert_eq!(out, [3.5, 2.0]);
        // K = 5, trim 0.2 → drop one at each end: mean of {2,3,5} and {0,3,4}.
        trimmed_mean_into(&refs, 0.2, &mut out).unwrap();
        assert!((out[0] - 10.0 / 3.0).abs() < 1e-6 && (out[1] - 7.0 / 3.0).abs() < 1e-6);
        // trim 0.1 of 5 drops nothing: the plain mean.
        trimmed_mean_into(&refs, 0.1, &mut out).unwrap();
        assert!((out[0] - 22.2).abs() < 1e-5 && (out[1] - 3.0).abs() < 1e-6);
        assert_eq!(
            trimmed_mean_into(&refs, 0.5, &mut out),
            Err(AggregateError::BadTrimFraction)
        );
    }

    /// The block network and the sort fallback agree with a naive per-coordinate sort, for
    /// K = 1 … 70 and awkward values (±0, ±inf, NaN, subnormals).
    #[test]
    fn order_statistics_match_a_naive_sort() {
        let mut state = 0x1234_5678_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let special = [
            0.0f32,
            -0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            1e-40,
            -1e-40,
            f32::NAN,
            -f32::NAN,
        ];
        for k in (1..=12).chain([33, 64, 65, 70]) {
            let len = 300 + k; // not a multiple of the block width
            let models: Vec<Vec<f32>> = (0..k)
                .map(|_| {
                    (0..len)
                        .map(|_| {
                            let r = next();
                            if r % 17 == 0 {
                                special[(r >> 8) as usize % special.len()]
                            } else {
                                ((r >> 11) as f64 / (1u64 << 53) as f64 * 4.0 - 2.0) as f32
                            }
                        })
                        .collect()
                })
                .collect();
            let refs: Vec<&[f32]> = models.iter().map(|m| m.as_slice()).collect();
            let mut med = vec![0.0f32; len];
            let mut tri = vec![0.0f32; len];
            median_into(&refs, &mut med).unwrap();
            trimmed_mean_into(&refs, 0.25, &mut tri).unwrap();
            let t = trim_count(k, 0.25);
            for i in 0..len {
                let mut col: Vec<f32> = refs.iter().map(|m| m[i]).collect();
                col.sort_by(f32::total_cmp);
                let want = if k % 2 == 1 {
                    col[k / 2]
                } else {
                    0.5 * (col[k / 2 - 1] + col[k / 2])
                };
                assert!(
                    want.to_bits() == med[i].to_bits() || (want.is_nan() && med[i].is_nan()),
                    "K={k} i={i}: median {} want {want}",
                    med[i]
                );
                let want_t = if t == 0 {
                    None
                } else {
                    Some(col[t..k - t].iter().sum::<f32>() / (k - 2 * t) as f32)
                };
                if let Some(w) = want_t {
                    assert!(
                        w.to_bits() == tri[i].to_bits() || (w.is_nan() && tri[i].is_nan()),
                        "K={k} i={i}: trimmed {} want {w}",
                        tri[i]
                    );
                }
            }
        }
    }

    #[test]
    fn proximal_term_pulls_towards_global() {
        let w = [1.0f32, -2.0, 0.5];
        let g = [0.0f32, 0.0, 0.5];
        let mut grad = [0.1f32, 0.1, 0.1];
        add_proximal_grad(&mut grad, &w, &g, 0.5).unwrap();
        assert_eq!(grad, [0.6, -0.9, 0.1]);
        assert!((proximal_loss(&w, &g, 0.5) - 0.25 * 5.0).abs() < 1e-6);
        assert!(add_proximal_grad(&mut grad, &w[..2], &g, 0.5).is_err());
        // Numerical check: the term is the gradient of the loss.
        let eps = 1e-3;
        let mut wp = w;
        wp[1] += eps;
        let num = (proximal_loss(&wp, &g, 0.5) - proximal_loss(&w, &g, 0.5)) / eps;
        assert!((num - 0.5 * (w[1] - g[1])).abs() < 1e-2, "{num}");
    }

    #[test]
    fn sq_dist_matches_naive_sum() {
        let a: Vec<f32> = (0..10_007).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..10_007).map(|i| (i as f32 * 0.11).cos()).collect();
        let naive: f64 = a
            .iter()
            .zip(&b)
            .map(|(x, y)| ((x - y) as f64).powi(2))
            .sum();
        assert!((sq_dist(&a, &b) - naive).abs() / naive < 1e-6);
    }
}
