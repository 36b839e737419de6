//! The dependence between a hit's errors (and its score): a Gaussian copula. Each error keeps
//! its own measured distribution (its quantiles); their joint behaviour is that of correlated
//! normal scores, so a detection that is off in one way tends to be off in the others and to
//! score lower, as the detector's are — independent draws would spread the bad boxes over all
//! of them and rank them by a score that knows nothing of their quality, which changes AP.

/// The dimensions, in order: along, across, dz, l, w, h, yaw residual, score.
pub const DIMS: usize = 8;
/// Entries of a packed lower-triangular DIMS × DIMS matrix (row-major).
pub const PACKED: usize = DIMS * (DIMS + 1) / 2;

/// Index of (i, j), j ≤ i, in the packed lower triangle.
pub fn at(i: usize, j: usize) -> usize {
    i * (i + 1) / 2 + j
}

/// The identity's Cholesky factor: independent errors.
pub fn identity() -> Vec<f32> {
    let mut l = vec![0.0; PACKED];
    for i in 0..DIMS {
        l[at(i, i)] = 1.0;
    }
    l
}

/// The standard normal CDF (Abramowitz & Stegun 7.1.26 for erf, |error| < 1.5e-7).
pub fn phi(x: f32) -> f32 {
    let z = (x as f64).abs() / std::f64::consts::SQRT_2;
    let t = 1.0 / (1.0 + 0.327_591_1 * z);
    let poly = t
        * (0.254_829_592
            + t * (-0.284_496_736
                + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let erf = 1.0 - poly * (-z * z).exp();
    let p = 0.5 * (1.0 + erf);
    (if x >= 0.0 { p } else { 1.0 - p }) as f32
}

/// The standard normal quantile (Acklam's rational approximation, relative error < 1.2e-9),
/// for p in (0, 1).
pub fn phi_inv(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let p = p.clamp(1e-12, 1.0 - 1e-12);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.024_25 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.024_25 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Normal scores of `v`: Φ⁻¹((rank + ½) / n), ties by position.
fn normal_scores(v: &[f32]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let n = v.len() as f64;
    let mut z = vec![0.0; v.len()];
    for (rank, &i) in idx.iter().enumerate() {
        z[i] = phi_inv((rank as f64 + 0.5) / n);
    }
    z
}

/// The packed Cholesky factor of the normal-scores correlation of `dims` (equal lengths, one
/// entry per hit); the identity with fewer than `min_n` hits or a matrix that is not positive
/// definite.
pub fn fit(dims: [&[f32]; DIMS], min_n: usize) -> Vec<f32> {
    let n = dims[0].len();
    if n < min_n.max(DIMS + 2) || dims.iter().any(|d| d.len() != n) {
        return identity();
    }
    let z: Vec<Vec<f64>> = dims.iter().map(|d| normal_scores(d)).collect();
    let mut c = [[0.0f64; DIMS]; DIMS];
    for i in 0..DIMS {
        for j in 0..=i {
            let s: f64 = z[i].iter().zip(&z[j]).map(|(a, b)| a * b).sum();
            c[i][j] = s;
        }
    }
    let mut corr = [[0.0f64; DIMS]; DIMS];
    for i in 0..DIMS {
        for j in 0..=i {
            let d = (c[i][i] * c[j][j]).sqrt();
            // A constant dimension (an exact width, say) has no dependence to keep.
            corr[i][j] = if i == j {
                1.0
            } else if d > 0.0 {
                (c[i][j] / d).clamp(-0.999, 0.999)
            } else {
                0.0
            };
        }
    }
    // Cholesky, shrunk a little towards the identity so it stays positive definite.
    let mut l = [[0.0f64; DIMS]; DIMS];
    for i in 0..DIMS {
        for j in 0..=i {
            let target = if i == j { 1.0 } else { 0.99 * corr[i][j] };
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                let d = target - s;
                if d <= 1e-9 {
                    return identity();
                }
                l[i][i] = d.sqrt();
            } else {
                l[i][j] = (target - s) / l[j][j];
            }
        }
    }
    let mut out = vec![0.0f32; PACKED];
    for i in 0..DIMS {
        for j in 0..=i {
            out[at(i, j)] = l[i][j] as f32;
        }
    }
    out
}

/// The correlation of dimensions i and j that a packed factor implies.
pub fn correlation(l: &[f32], i: usize, j: usize) -> f32 {
    let (i, j) = if j <= i { (i, j) } else { (j, i) };
    (0..=j).map(|k| l[at(i, k)] * l[at(j, k)]).sum()
}

/// Checks a packed factor: its size, finite entries, a positive diagonal and unit rows (a
/// correlation matrix's factor).
pub fn check(l: &[f32]) -> Result<(), String> {
    if l.len() != PACKED {
        return Err(format!(
            "has {} entries, a {DIMS} x {DIMS} factor {PACKED}",
            l.len()
        ));
    }
    if l.iter().any(|x| !x.is_finite()) {
        return Err("entries must be finite".into());
    }
    for i in 0..DIMS {
        if l[at(i, i)] <= 0.0 {
            return Err(format!("diagonal entry {i} must be > 0"));
        }
        let norm = correlation(l, i, i);
        if (norm - 1.0).abs() > 1e-3 {
            return Err(format!(
                "row {i} has norm² {norm}, a correlation factor's rows 1"
            ));
        }
    }
    Ok(())
}

/// `u[i] = Φ((L n)_i)` for standard normal draws `n`: correlated uniforms.
pub fn uniforms(l: &[f32], n: &[f32; DIMS]) -> [f32; DIMS] {
    let mut u = [0.0f32; DIMS];
    for (i, ui) in u.iter_mut().enumerate() {
        let z: f32 = (0..=i).map(|k| l[at(i, k)] * n[k]).sum();
        *ui = phi(z);
    }
    u
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phi_and_its_inverse_agree() {
        for p in [1e-6, 0.001, 0.02, 0.2, 0.5, 0.7, 0.99, 0.999_9] {
            let x = phi_inv(p);
            assert!(
                (phi(x as f32) as f64 - p).abs() < 1e-6 + 1e-4 * p,
                "{p}: {x}"
            );
        }
        assert!((phi_inv(0.975) - 1.959_964).abs() < 1e-5);
        assert!(phi(0.0) == 0.5);
    }

    #[test]
    fn a_known_correlation_is_recovered_and_the_factor_checks() {
        // x and y = 0.8 x + 0.6 e have correlation 0.8; the other dims independent.
        let n = 4000;
        let mut rng = 12345u64;
        let mut next = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((rng >> 40) as f64 + 0.5) / (1u64 << 24) as f64
        };
        let mut d: Vec<Vec<f32>> = (0..DIMS).map(|_| Vec::with_capacity(n)).collect();
        for _ in 0..n {
            let x = phi_inv(next());
            let e = phi_inv(next());
            d[0].push(x as f32);
            d[3].push((0.8 * x + 0.6 * e).exp() as f32); // monotone: rank correlation kept
            for (k, dk) in d.iter_mut().enumerate() {
                if k != 0 && k != 3 {
                    dk.push(phi_inv(next()) as f32);
                }
            }
        }
        let dims: [&[f32]; DIMS] = std::array::from_fn(|k| &d[k][..]);
        let l = fit(dims, 50);
        check(&l).unwrap();
        assert!(
            (correlation(&l, 3, 0) - 0.8 * 0.99).abs() < 0.03,
            "{}",
            correlation(&l, 3, 0)
        );
        assert!(correlation(&l, 5, 1).abs() < 0.06);
        assert_eq!(fit(dims.map(|x| &x[..5]), 50), identity());
        check(&identity()).unwrap();
        assert!(check(&[1.0; 3]).is_err());
    }
}
