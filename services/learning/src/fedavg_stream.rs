//! Streaming FedAvg: one f64 accumulator of Σ n_k w_k and Σ n_k that uploads are folded into as
//! they arrive, so a round holds the accumulator (2 models' worth of bytes) instead of K uploads.
//!
//! Each product n_k·w_k is exact in f64 (a 24-bit mantissa times a count below 2²⁹) and the sum
//! of K terms is off by at most K·2⁻⁵³ of Σ n_k |w_k|, so [`FedAvgAccumulator::finish_into`] is
//! the correctly rounded mean up to that: at least as close to Σ n_k w_k / Σ n_k as the batch
//! [`crate::fedavg_into`] (f32 weights, f32 sums). The f64 sum follows the fold order, so two
//! fold orders can differ by one f32 ulp in the rare coordinate whose mean lies that close to a
//! rounding boundary; the batch path, summed in client-id order, is bit-identical for any
//! arrival order. Median and trimmed mean need every upload at once and have no streaming form.

use crate::aggregate::AggregateError;

/// Σ n_k w_k (f64 per coordinate) and Σ n_k of the uploads folded in so far.
#[derive(Debug, Clone, PartialEq)]
pub struct FedAvgAccumulator {
    sum: Vec<f64>,
    total_samples: u64,
    count: usize,
}

impl FedAvgAccumulator {
    /// An empty accumulator for models of `len` parameters.
    pub fn new(len: usize) -> Self {
        Self {
            sum: vec![0.0; len],
            total_samples: 0,
            count: 0,
        }
    }

    /// Parameters per model.
    pub fn len(&self) -> usize {
        self.sum.len()
    }

    pub fn is_empty(&self) -> bool {
        self.sum.is_empty()
    }

    /// Uploads folded in.
    pub fn count(&self) -> usize {
        self.count
    }

    /// Σ n_k of the uploads folded in.
    pub fn total_samples(&self) -> u64 {
        self.total_samples
    }

    /// Bytes the accumulator holds (for memory reports).
    pub fn heap_bytes(&self) -> usize {
        self.sum.capacity() * std::mem::size_of::<f64>()
    }

    /// Folds `w` with weight `n` in: one pass, no allocation. A zero weight adds nothing.
    pub fn add(&mut self, w: &[f32], n: u64) -> Result<(), AggregateError> {
        if w.len() != self.sum.len() {
            return Err(AggregateError::LengthMismatch {
                index: self.count,
                expected: self.sum.len(),
                got: w.len(),
            });
        }
        let nf = n as f64;
        for (s, &x) in self.sum.iter_mut().zip(w) {
            *s += nf * x as f64;
        }
        self.total_samples += n;
        self.count += 1;
        Ok(())
    }

    /// Writes Σ n_k w_k / Σ n_k into `out`.
    pub fn finish_into(&self, out: &mut [f32]) -> Result<(), AggregateError> {
        self.finish_with(out, |o, v| *o = v)?;
        Ok(())
    }

    /// Replaces `g` by the mean in place and returns ‖g_new − g_old‖₂ (f64 accumulation), so
    /// a round needs no second model-sized buffer.
    pub fn finish_replace(&self, g: &mut [f32]) -> Result<f32, AggregateError> {
        let mut sq = 0.0f64;
        self.finish_with(g, |o, v| {
            let d = (v - *o) as f64;
            sq += d * d;
            *o = v;
        })?;
        Ok(sq.sqrt() as f32)
    }

    fn finish_with(
        &self,
        out: &mut [f32],
        mut put: impl FnMut(&mut f32, f32),
    ) -> Result<(), AggregateError> {
        if self.count == 0 {
            return Err(AggregateError::NoInputs);
        }
        if out.len() != self.sum.len() {
            return Err(AggregateError::LengthMismatch {
                index: 0,
                expected: self.sum.len(),
                got: out.len(),
            });
        }
        if self.total_samples == 0 {
            return Err(AggregateError::ZeroTotalWeight);
        }
        let total = self.total_samples as f64;
        for (o, &s) in out.iter_mut().zip(&self.sum) {
            put(o, (s / total) as f32);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aggregate::fedavg_into;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The mean in f64, summed in input order (the reference both paths are judged against).
    fn exact(models: &[Vec<f32>], n: &[u64]) -> Vec<f64> {
        let total: f64 = n.iter().map(|&v| v as f64).sum();
        (0..models[0].len())
            .map(|i| {
                models
                    .iter()
                    .zip(n)
                    .map(|(m, &k)| k as f64 * m[i] as f64)
                    .sum::<f64>()
                    / total
            })
            .collect()
    }

    #[test]
    fn matches_batch_fedavg_on_random_uploads() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        for k in [1usize, 2, 3, 7, 16, 64, 257] {
            let len = 1000 + k;
            let g: Vec<f32> = (0..len).map(|_| rng.random_range(-2.0f32..2.0)).collect();
            let models: Vec<Vec<f32>> = (0..k)
                .map(|_| {
                    g.iter()
                        .map(|&x| x + rng.random_range(-0.1f32..0.1))
                        .collect()
                })
                .collect();
            let n: Vec<u64> = (0..k).map(|_| rng.random_range(1..5000)).collect();
            let refs: Vec<&[f32]> = models.iter().map(|m| m.as_slice()).collect();
            let mut batch = vec![0.0f32; len];
            fedavg_into(&refs, &n, &mut batch).unwrap();
            // Fold in reverse order: the bound holds whatever the order.
            let mut acc = FedAvgAccumulator::new(len);
            for (m, &w) in models.iter().zip(&n).rev() {
                acc.add(m, w).unwrap();
            }
            assert_eq!((acc.count(), acc.total_samples()), (k, n.iter().sum()));
            let mut stream = vec![0.0f32; len];
            acc.finish_into(&mut stream).unwrap();
            let want = exact(&models, &n);
            let total: f64 = n.iter().map(|&v| v as f64).sum();
            for i in 0..len {
                let mag: f64 = models
                    .iter()
                    .zip(&n)
                    .map(|(m, &w)| w as f64 * (m[i] as f64).abs())
                    .sum::<f64>()
                    / total;
                // Streaming: the f64 mean rounded once (half an ulp), plus the f64 sum's error.
                let half_ulp = f64::from(f32::EPSILON) * 0.5 * want[i].abs();
                let e_s = (stream[i] as f64 - want[i]).abs();
                assert!(
                    e_s <= half_ulp + mag * 1e-12,
                    "K={k} i={i}: streamed {} want {}",
                    stream[i],
                    want[i]
                );
                // Batch: K f32 products and sums, plus the f32 weights.
                let e_b = (batch[i] as f64 - want[i]).abs();
                assert!(
                    e_b <= (k as f64 + 2.0) * f64::from(f32::EPSILON) * mag,
                    "K={k} i={i}: batch {} want {}",
                    batch[i],
                    want[i]
                );
            }
        }
    }

    #[test]
    fn exact_where_the_batch_is_exact() {
        let a = [1.0f32, 2.0, 3.0];
        let b = [3.0f32, 6.0, -3.0];
        for (n, want) in [([1u64, 1], [2.0f32, 4.0, 0.0]), ([3, 1], [1.5, 3.0, 1.5])] {
            let mut acc = FedAvgAccumulator::new(3);
            acc.add(&a, n[0]).unwrap();
            acc.add(&b, n[1]).unwrap();
            let mut out = [0.0f32; 3];
            acc.finish_into(&mut out).unwrap();
            let mut batch = [0.0f32; 3];
            fedavg_into(&[&a, &b], &n, &mut batch).unwrap();
            assert_eq!(out, want);
            assert_eq!(out, batch);
        }
        // One upload, or K identical ones with any counts: the model itself, bit for bit.
        let w: Vec<f32> = (0..100).map(|i| (i as f32 * 0.731).sin() * 1e3).collect();
        let mut acc = FedAvgAccumulator::new(100);
        for n in [7u64, 1, 123_456, 3] {
            acc.add(&w, n).unwrap();
        }
        let mut out = vec![0.0f32; 100];
        acc.finish_into(&mut out).unwrap();
        assert_eq!(out, w);
        let mut one = FedAvgAccumulator::new(100);
        one.add(&w, 9).unwrap();
        let mut g = vec![1.0f32; 100];
        let delta = one.finish_replace(&mut g).unwrap();
        assert_eq!(g, w);
        let want: f64 = w.iter().map(|&x| ((x - 1.0) as f64).powi(2)).sum();
        assert!((delta as f64 - want.sqrt()).abs() <= 1e-6 * want.sqrt());
    }

    #[test]
    fn misuse_is_reported() {
        let mut acc = FedAvgAccumulator::new(3);
        let mut out = [0.0f32; 3];
        assert_eq!(acc.finish_into(&mut out), Err(AggregateError::NoInputs));
        assert_eq!(
            acc.add(&[1.0, 2.0], 1),
            Err(AggregateError::LengthMismatch {
                index: 0,
                expected: 3,
                got: 2
            })
        );
        acc.add(&[1.0, 2.0, 3.0], 0).unwrap();
        assert_eq!(
            acc.finish_into(&mut out),
            Err(AggregateError::ZeroTotalWeight)
        );
        acc.add(&[1.0, 2.0, 3.0], 2).unwrap();
        assert_eq!(
            acc.finish_into(&mut out[..2]),
            Err(AggregateError::LengthMismatch {
                index: 0,
                expected: 3,
                got: 2
            })
        );
        assert_eq!(acc.heap_bytes(), 24);
    }
}
