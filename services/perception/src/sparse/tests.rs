//! Sparse convolution vs a dense reference, and gradients vs central finite
//! differences (in f64).

use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_sites(shape: [u32; 3], n: usize, rng: &mut ChaCha8Rng) -> Sites {
    let mut s = Sites::new();
    s.reset(shape, n);
    for _ in 0..n {
        let c = [
            rng.random_range(0..shape[0]),
            rng.random_range(0..shape[1]),
            rng.random_range(0..shape[2]),
        ];
        s.insert(c);
    }
    s
}

fn random_vec<T: Real>(n: usize, rng: &mut ChaCha8Rng) -> Vec<T> {
    (0..n)
        .map(|_| T::from_f64(rng.random_range(-1.0..1.0)))
        .collect()
}

/// Dense convolution of the zero-filled grid, evaluated at `out_coords`.
#[allow(clippy::too_many_arguments)]
fn dense_reference(
    input: &Sites,
    x: &[f64],
    cin: usize,
    geom: &ConvGeom,
    w: &[f64],
    b: &[f64],
    cout: usize,
    relu: bool,
    out_coords: &[[u32; 3]],
) -> Vec<f64> {
    let s = input.shape().map(|v| v as usize);
    let mut grid = vec![0.0; s[0] * s[1] * s[2] * cin];
    for (i, c) in input.coords().iter().enumerate() {
        let g = ((c[0] as usize * s[1] + c[1] as usize) * s[2] + c[2] as usize) * cin;
        grid[g..g + cin].copy_from_slice(&x[i * cin..(i + 1) * cin]);
    }
    let k = geom.kernel;
    let mut y = Vec::with_capacity(out_coords.len() * cout);
    for oc in out_coords {
        let mut acc = b.to_vec();
        for kx in 0..k[0] {
            for ky in 0..k[1] {
                for kz in 0..k[2] {
                    let p = [
                        (oc[0] * geom.stride[0] + kx) as i64 - geom.pad[0] as i64,
                        (oc[1] * geom.stride[1] + ky) as i64 - geom.pad[1] as i64,
                        (oc[2] * geom.stride[2] + kz) as i64 - geom.pad[2] as i64,
                    ];
                    if (0..3).any(|d| p[d] < 0 || p[d] >= s[d] as i64) {
                        continue;
                    }
                    let g = ((p[0] as usize * s[1] + p[1] as usize) * s[2] + p[2] as usize) * cin;
                    let t = ((kx * k[1] + ky) * k[2] + kz) as usize;
                    for ci in 0..cin {
                        for (co, a) in acc.iter_mut().enumerate() {
                            *a += grid[g + ci] * w[(t * cin + ci) * cout + co];
                        }
                    }
                }
            }
        }
        if relu {
            acc.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        y.extend(acc);
    }
    y
}

/// One test case: a conv (subm when `subm`), its input sites and sizes.
struct Case {
    shape: [u32; 3],
    n: usize,
    geom: ConvGeom,
    subm: bool,
    cin: usize,
    cout: usize,
}

fn cases() -> Vec<Case> {
    let k3 = ConvGeom {
        kernel: [3; 3],
        stride: [1; 3],
        pad: [1; 3],
    };
    let k2d = ConvGeom {
        kernel: [3, 3, 1],
        stride: [1; 3],
        pad: [1, 1, 0],
    };
    vec![
        // 3-D submanifold
        Case {
            shape: [10, 9, 8],
            n: 90,
            geom: k3,
            subm: true,
            cin: 5,
            cout: 7,
        },
        // 2-D submanifold
        Case {
            shape: [16, 15, 1],
            n: 70,
            geom: k2d,
            subm: true,
            cin: 6,
            cout: 4,
        },
        // 3-D strided (the backbone's downsampling conv)
        Case {
            shape: [13, 12, 9],
            n: 110,
            geom: ConvGeom {
                kernel: [3; 3],
                stride: [2; 3],
                pad: [1; 3],
            },
            subm: false,
            cin: 4,
            cout: 6,
        },
        // height collapse
        Case {
            shape: [9, 8, 3],
            n: 60,
            geom: ConvGeom {
                kernel: [1, 1, 3],
                stride: [1, 1, 3],
                pad: [0; 3],
            },
            subm: false,
            cin: 5,
            cout: 3,
        },
        // 2-D regular (dilating) conv
        k2d_regular(),
        // 2-D strided
        Case {
            shape: [17, 14, 1],
            n: 60,
            geom: ConvGeom {
                kernel: [3, 3, 1],
                stride: [2, 2, 1],
                pad: [1, 1, 0],
            },
            subm: false,
            cin: 3,
            cout: 5,
        },
    ]
}

fn k2d_regular() -> Case {
    Case {
        shape: [15, 13, 1],
        n: 50,
        geom: ConvGeom {
            kernel: [3, 3, 1],
            stride: [1; 3],
            pad: [1, 1, 0],
        },
        subm: false,
        cin: 4,
        cout: 4,
    }
}

/// Builds the rulebook (and output sites) of a case.
fn build(case: &Case, input: &Sites) -> (Rulebook, Sites) {
    let mut rb = Rulebook::new();
    let mut out = Sites::new();
    if case.subm {
        build_subm(input, case.geom.kernel, &mut rb);
        out = input.clone();
    } else {
        build_strided(input, &case.geom, &mut out, &mut rb);
    }
    (rb, out)
}

#[test]
fn forward_matches_dense_reference_f32() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (ci, case) in cases().iter().enumerate() {
        for relu in [false, true] {
            let input = random_sites(case.shape, case.n, &mut rng);
            let (rb, out) = build(case, &input);
            let x: Vec<f32> = random_vec(input.len() * case.cin, &mut rng);
            let w: Vec<f32> = random_vec(case.geom.taps() * case.cin * case.cout, &mut rng);
            let b: Vec<f32> = random_vec(case.cout, &mut rng);
            let mut y = vec![0.0f32; out.len() * case.cout];
            let mut ws = ConvWorkspace::new();
            let mut tm = Timings::default();
            conv_forward(
                &rb,
                &x,
                case.cin,
                &w,
                &b,
                case.cout,
                relu,
                &mut y,
                &mut ws,
                Some(&mut tm),
            );
            let f = |v: &[f32]| v.iter().map(|&a| a as f64).collect::<Vec<_>>();
            let want = dense_reference(
                &input,
                &f(&x),
                case.cin,
                &case.geom,
                &f(&w),
                &f(&b),
                case.cout,
                relu,
                out.coords(),
            );
            let err = y
                .iter()
                .zip(&want)
                .map(|(&a, &b)| (a as f64 - b).abs())
                .fold(0.0, f64::max);
            assert!(err <= 1e-4, "case {ci} relu {relu}: max abs err {err}");
            assert!(tm.gemm_ns > 0, "timings were not recorded");
        }
    }
}

/// Loss `L = Σ r·y` for a fixed random `r`; returns L.
#[allow(clippy::too_many_arguments)]
fn loss(
    rb: &Rulebook,
    x: &[f64],
    cin: usize,
    w: &[f64],
    b: &[f64],
    cout: usize,
    relu: bool,
    r: &[f64],
) -> f64 {
    let mut y = vec![0.0; rb.n_out() * cout];
    conv_forward(
        rb,
        x,
        cin,
        w,
        b,
        cout,
        relu,
        &mut y,
        &mut ConvWorkspace::new(),
        None,
    );
    y.iter().zip(r).map(|(a, b)| a * b).sum()
}

fn rel_err(a: f64, b: f64) -> f64 {
    (a - b).abs() / (a.abs().max(b.abs()).max(1e-3))
}

#[test]
fn backward_matches_finite_differences_f64() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let eps = 1e-6;
    for (ci, case) in cases().iter().enumerate() {
        for relu in [false, true] {
            let input = random_sites(case.shape, case.n / 2, &mut rng);
            let (rb, out) = build(case, &input);
            let (cin, cout) = (case.cin, case.cout);
            let x: Vec<f64> = random_vec(input.len() * cin, &mut rng);
            let w: Vec<f64> = random_vec(case.geom.taps() * cin * cout, &mut rng);
            let b: Vec<f64> = random_vec(cout, &mut rng);
            let r: Vec<f64> = random_vec(out.len() * cout, &mut rng);
            let mut y = vec![0.0; out.len() * cout];
            let mut ws = ConvWorkspace::new();
            conv_forward(&rb, &x, cin, &w, &b, cout, relu, &mut y, &mut ws, None);
            let mut dy = r.clone();
            // Start from non-zero gradients to check accumulation (+=).
            let mut dx = vec![0.5; x.len()];
            let mut dw = vec![0.25; w.len()];
            let mut db = vec![-1.0; b.len()];
            conv_backward(
                &rb,
                &x,
                cin,
                &w,
                cout,
                relu,
                &y,
                &mut dy,
                Some(&mut dx),
                &mut dw,
                &mut db,
                &mut ws,
                None,
            );
            let mut worst = 0.0f64;
            let mut check = |name: &str, i: usize, analytic: f64, plus: f64, minus: f64| {
                let fd = (plus - minus) / (2.0 * eps);
                let e = rel_err(analytic, fd);
                assert!(
                    e <= 1e-4,
                    "case {ci} relu {relu} {name}[{i}]: {analytic} vs fd {fd}"
                );
                worst = worst.max(e);
            };
            for i in 0..x.len() {
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[i] += eps;
                xm[i] -= eps;
                let lp = loss(&rb, &xp, cin, &w, &b, cout, relu, &r);
                let lm = loss(&rb, &xm, cin, &w, &b, cout, relu, &r);
                check("dx", i, dx[i] - 0.5, lp, lm);
            }
            for i in 0..w.len() {
                let (mut wp, mut wm) = (w.clone(), w.clone());
                wp[i] += eps;
                wm[i] -= eps;
                let lp = loss(&rb, &x, cin, &wp, &b, cout, relu, &r);
                let lm = loss(&rb, &x, cin, &wm, &b, cout, relu, &r);
                check("dw", i, dw[i] - 0.25, lp, lm);
            }
            for i in 0..b.len() {
                let (mut bp, mut bm) = (b.clone(), b.clone());
                bp[i] += eps;
                bm[i] -= eps;
                let lp = loss(&rb, &x, cin, &w, &bp, cout, relu, &r);
                let lm = loss(&rb, &x, cin, &w, &bm, cout, relu, &r);
                check("db", i, db[i] + 1.0, lp, lm);
            }
            assert!(worst.is_finite());
        }
    }
}

/// The widths the fused `f32` kernel serves (`cout` 16/32/64/128, any `cin`), on the
/// network's layer kinds: its output must match the dense f64 oracle within f32 rounding
/// of a `taps·cin`-term sum (the faer path's tolerance scaled by the term count).
#[test]
fn wide_channel_forward_matches_dense_reference_f32() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let k2s2 = ConvGeom {
        kernel: [2; 3],
        stride: [2; 3],
        pad: [0; 3],
    };
    let collapse = ConvGeom {
        kernel: [1, 1, 3],
        stride: [1, 1, 3],
        pad: [0; 3],
    };
    let subm3 = ConvGeom {
        kernel: [3; 3],
        stride: [1; 3],
        pad: [1; 3],
    };
    let k2d = k2d_regular().geom;
    let subm2d = ConvGeom { ..k2d };
    let layers = [
        ([16, 14, 12], k2s2, false, 7, 16),
        ([16, 14, 12], k2s2, false, 16, 32),
        ([10, 9, 8], subm3, true, 32, 32),
        ([10, 9, 8], subm3, true, 64, 64),
        ([12, 10, 6], k2s2, false, 32, 64),
        ([9, 8, 3], collapse, false, 64, 64),
        ([15, 13, 1], k2d, false, 64, 64),
        ([15, 13, 1], subm2d, true, 64, 64),
        ([15, 13, 1], subm2d, true, 33, 128),
        ([15, 13, 1], subm2d, true, 64, 9),
    ];
    for (li, &(shape, geom, subm, cin, cout)) in layers.iter().enumerate() {
        let case = Case {
            shape,
            n: 150,
            geom,
            subm,
            cin,
            cout,
        };
        for relu in [false, true] {
            let input = random_sites(case.shape, case.n, &mut rng);
            let (rb, out) = build(&case, &input);
            let x: Vec<f32> = random_vec(input.len() * cin, &mut rng);
            let w: Vec<f32> = random_vec(geom.taps() * cin * cout, &mut rng);
            let b: Vec<f32> = random_vec(cout, &mut rng);
            // Garbage in the output buffer must not leak into the result.
            let mut y = vec![f32::NAN; out.len() * cout];
            let mut tm = Timings::default();
            conv_forward(
                &rb,
                &x,
                cin,
                &w,
                &b,
                cout,
                relu,
                &mut y,
                &mut ConvWorkspace::new(),
                Some(&mut tm),
            );
            // The fused kernel does no separate gather.
            assert_eq!(
                tm.gather_ns == 0,
                super::fused::supported(cout),
                "layer {li}: wrong kernel chosen"
            );
            let f = |v: &[f32]| v.iter().map(|&a| a as f64).collect::<Vec<_>>();
            let want = dense_reference(
                &input,
                &f(&x),
                cin,
                &geom,
                &f(&w),
                &f(&b),
                cout,
                relu,
                out.coords(),
            );
            let err = y
                .iter()
                .zip(&want)
                .map(|(&a, &b)| (a as f64 - b).abs())
                .fold(0.0, f64::max);
            let tol = 1e-4 * ((geom.taps() * cin) as f64 / 16.0).sqrt().max(1.0);
            assert!(
                err <= tol,
                "layer {li} relu {relu}: max abs err {err} > {tol}"
            );
        }
    }
}

/// The AVX2 + FMA micro-kernel called directly (also on AVX-512 machines, where
/// `conv_forward` prefers the AVX-512 one) against `y += x·W` summed in f64 over the same
/// pairs: every `cout` it serves, `cin` off the 8-lane width, pair counts off its 6-row
/// block, the identity tap, an empty list, and output rows repeated inside one block.
#[test]
fn avx2_kernel_matches_scalar_f32() {
    use super::fused::{Isa, tap_forward_isa};
    if !Isa::Avx2Fma.available() {
        eprintln!("avx2_kernel_matches_scalar_f32: skipped, no AVX2 + FMA here");
        return;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    let input = random_sites([6, 6, 5], 140, &mut rng);
    let mut rb = Rulebook::new();
    build_subm(&input, [3; 3], &mut rb);
    let n = rb.n_in();
    let longest = (0..rb.taps())
        .map(|t| rb.pairs(t))
        .max_by_key(|p| p.len())
        .unwrap()
        .to_vec();
    assert!(longest.len() > 13, "too few pairs: {}", longest.len());
    let mut lists: Vec<Option<Vec<[u32; 2]>>> = vec![None, Some(Vec::new())];
    for len in [1, 5, 6, 7, 12, 13, longest.len()] {
        lists.push(Some(longest[..len].to_vec()));
    }
    // 17 pairs onto 3 output rows: repeats inside one block must accumulate.
    lists.push(Some(
        (0..17u32).map(|j| [(j * 5) % n as u32, j % 3]).collect(),
    ));
    for cout in [16, 32, 64, 128] {
        for cin in [7, 13, 64] {
            let x: Vec<f32> = random_vec(n * cin, &mut rng);
            let w: Vec<f32> = random_vec(cin * cout, &mut rng);
            let y0: Vec<f32> = random_vec(n * cout, &mut rng);
            for (li, list) in lists.iter().enumerate() {
                let mut y = y0.clone();
                tap_forward_isa(
                    Isa::Avx2Fma,
                    &rb,
                    list.as_deref(),
                    &x,
                    cin,
                    &w,
                    cout,
                    &mut y,
                );
                let pairs: Vec<[u32; 2]> = match list {
                    Some(p) => p.clone(),
                    None => (0..n as u32).map(|i| [i, i]).collect(),
                };
                let mut want: Vec<f64> = y0.iter().map(|&v| v as f64).collect();
                let mut hits = vec![0usize; n];
                for &[i, o] in &pairs {
                    let (i, o) = (i as usize, o as usize);
                    hits[o] += 1;
                    for co in 0..cout {
                        let s: f64 = (0..cin)
                            .map(|ci| x[i * cin + ci] as f64 * w[ci * cout + co] as f64)
                            .sum();
                        want[o * cout + co] += s;
                    }
                }
                let err = y
                    .iter()
                    .zip(&want)
                    .map(|(&a, &b)| (a as f64 - b).abs())
                    .fold(0.0, f64::max);
                // As the wide-channel test: f32 rounding of the terms summed per value.
                let terms = cin * hits.iter().copied().max().unwrap_or(0);
                let tol = 1e-4 * (terms as f64 / 16.0).sqrt().max(1.0);
                assert!(
                    err <= tol,
                    "cout {cout} cin {cin} list {li} ({} pairs): max abs err {err} > {tol}",
                    pairs.len()
                );
            }
        }
    }
}
