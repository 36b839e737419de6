//! The fit recovers known errors; sampling is seeded and follows the model; files are checked.

use super::*;
use glam::{Vec2, Vec3};

/// Truth cars spread over 5–95 m in the front 90°, at visible fractions k / 12, at least 6 m
/// apart (so that matching is unambiguous and measures the error itself).
fn truth(rng: &mut ChaCha8Rng, n: usize) -> Vec<SeenTruth> {
    let mut out: Vec<SeenTruth> = Vec::with_capacity(n);
    while out.len() < n {
        let r = 5.0 + 90.0 * rng.random::<f32>();
        let a = (rng.random::<f32>() - 0.5) * 0.5 * PI;
        let c = Vec2::new(r * a.cos(), r * a.sin());
        if out
            .iter()
            .any(|t| (t.box_m.center_m.truncate() - c).length() < 6.0)
        {
            continue;
        }
        out.push(SeenTruth {
            box_m: Box3d::new(
                Vec3::new(c.x, c.y, -1.8),
                Vec3::new(4.6, 1.85, 1.45),
                (rng.random::<f32>() - 0.5) * 2.0 * PI,
            ),
            range_m: r,
            visible_fraction: rng.random_range(1..=12u32) as f32 / 12.0,
        });
    }
    out
}

/// A standard normal draw.
fn normal(rng: &mut ChaCha8Rng) -> f32 {
    rng.sample(rand_distr::StandardNormal)
}

/// The known detector: P(detect) = 0.3 + 0.6 · visible fraction; centre + N(0, 0.3 m) in x
/// and y; yaw + N(0, 0.05 rad), flipped 10 % of the time; score 0.6 + 0.1 s and length
/// × (1 + 0.05 (0.8 s + 0.6 e)) for standard normal s, e (a longer box scores higher:
/// correlation 0.8); and 0.5 false positives per frame at 30–40 m.
fn fake_detections(rng: &mut ChaCha8Rng, seen: &[SeenTruth]) -> Vec<Detection> {
    let pos = |rng: &mut ChaCha8Rng| 0.3 * normal(rng);
    let len = |z: f32| 1.0 + 0.05 * z;
    let yaw = |rng: &mut ChaCha8Rng| 0.05 * normal(rng);
    let mut out = Vec::new();
    for s in seen {
        if rng.random::<f32>() >= 0.3 + 0.6 * s.visible_fraction {
            continue;
        }
        let mut b = s.box_m;
        b.center_m.x += pos(rng);
        b.center_m.y += pos(rng);
        let (sc, e) = (normal(rng), normal(rng));
        b.size_m.x *= len(0.8 * sc + 0.6 * e);
        b.yaw_rad = wrap_angle_rad_f32(
            b.yaw_rad + yaw(rng) + if rng.random::<f32>() < 0.1 { PI } else { 0.0 },
        );
        out.push(Detection::new(b, 0.6 + 0.1 * sc));
    }
    let fps = poisson(0.5, rng);
    let mut placed = 0;
    while placed < fps {
        // On no truth (the fit would take it for a hit), at 30–40 m.
        let r = 30.0 + 10.0 * rng.random::<f32>();
        let a = (rng.random::<f32>() - 0.5) * 0.5 * PI;
        let c = Vec2::new(r * a.cos(), r * a.sin());
        if seen
            .iter()
            .any(|t| (t.box_m.center_m.truncate() - c).length() < 4.0)
        {
            continue;
        }
        out.push(Detection::new(
            Box3d::new(Vec3::new(c.x, c.y, -1.5), Vec3::new(3.0, 1.5, 1.2), 0.0),
            0.2,
        ));
        placed += 1;
    }
    out
}

fn fitted(frames: usize, seed: u64) -> NoiseModel {
    fitted_with(frames, seed, FitOptions::default().max_hits_per_bin)
}

fn fitted_with(frames: usize, seed: u64, max_hits_per_bin: u32) -> NoiseModel {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut fit = NoiseModelFit::new(FitOptions {
        max_hits_per_bin,
        ..FitOptions::default()
    });
    for _ in 0..frames {
        let seen = truth(&mut rng, 12);
        let dets = fake_detections(&mut rng, &seen);
        fit.add_frame(&seen, &[], &dets);
    }
    fit.finish(Provenance::default(), "synthetic load (test)")
}

/// Column `c` of a bin's hits.
fn col(b: &TruthBin, c: usize) -> Vec<f64> {
    b.hits.iter().map(|h| h[c] as f64).collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn std(v: &[f64]) -> f64 {
    let m = mean(v);
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
}

fn corr(a: &[f64], b: &[f64]) -> f64 {
    let (ma, mb) = (mean(a), mean(b));
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    cov / (a.len() as f64 * std(a) * std(b))
}

#[test]
fn the_fit_recovers_a_known_error() {
    // Enough frames that the smallest bin (0–10 m, barely visible) has ~600 matches, all kept:
    // σ's standard error there is ~0.009 m.
    let m = fitted_with(20_000, 7, 100_000);
    m.validate().unwrap();
    assert_eq!(m.provenance.vehicle_frames, 20_000);
    let nv = m.visibility_bins();
    for (i, b) in m.detections.iter().enumerate() {
        let v = i % nv;
        // The bin's visible fractions k / 12 and the detector's mean probability over them.
        let ks: Vec<f32> = (1..=12)
            .map(|k| k as f32 / 12.0)
            .filter(|f| bin_of(&m.visibility_edges, *f) == v)
            .collect();
        let want = ks.iter().map(|f| 0.3 + 0.6 * f).sum::<f32>() / ks.len() as f32;
        assert!(b.truth > 300, "bin {i}: {} truths", b.truth);
        assert!(
            (b.p_detect - want).abs() < 0.05,
            "bin {i}: {} vs {want}",
            b.p_detect
        );
        assert!(!b.pooled && b.hits.len() == b.detected as usize, "bin {i}");
        for (name, c) in [("along", 0), ("across", 1)] {
            let (mu, s) = (mean(&col(b, c)), std(&col(b, c)));
            assert!((s - 0.3).abs() < 0.04, "bin {i} {name}: σ {s}");
            assert!(mu.abs() < 0.05, "bin {i} {name}: mean {mu}");
        }
        let s = std(&col(b, 3));
        assert!((s - 0.05).abs() < 0.008, "bin {i} length: σ {s}");
        // Exact but for a false positive that lands on a missed truth now and then.
        let exact = col(b, 4)
            .iter()
            .filter(|w| (**w - 1.0).abs() < 1e-3)
            .count();
        assert!(
            exact as f64 > 0.97 * b.hits.len() as f64,
            "bin {i}: width is exact"
        );
        let s = std(&col(b, 6));
        assert!((s - 0.05).abs() < 0.008, "bin {i} yaw: σ {s}");
        assert!((b.p_flip - 0.1).abs() < 0.04, "bin {i} flips {}", b.p_flip);
        assert!((mean(&col(b, 7)) - 0.6).abs() < 0.02);
        let r = corr(&col(b, 3), &col(b, 7));
        assert!(
            (r - 0.8).abs() < 0.06,
            "bin {i}: length-score correlation {r}"
        );
        let r = corr(&col(b, 0), &col(b, 7));
        assert!(r.abs() < 0.15, "bin {i}: along-score correlation {r}");
    }
    let fp = &m.false_positives;
    for (r, rate) in fp.per_frame_by_range.iter().enumerate() {
        let want = if m.range_edges_m[r] == 30.0 { 0.5 } else { 0.0 };
        assert!(
            (rate - want).abs() < 0.05,
            "range bin {r}: {rate} false positives per frame"
        );
    }
    assert!((fp.l_m.at(&m.quantile_probs, 0.5) - 3.0).abs() < 1e-4);
}

#[test]
fn sampling_is_seeded_and_its_recall_matches_the_model() {
    let m = fitted(1500, 11);
    // Truth far apart so that matching is unambiguous.
    let seen: Vec<SeenTruth> = (0..8)
        .map(|i| {
            let r = 8.0 + 11.0 * i as f32;
            SeenTruth {
                box_m: Box3d::new(Vec3::new(r, 0.0, -1.8), Vec3::new(4.6, 1.85, 1.45), 0.2),
                range_m: r,
                visible_fraction: [1.0, 0.5, 0.25, 1.0 / 12.0][i % 4],
            }
        })
        .collect();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    m.sample(&seen, 42, &mut a);
    m.sample(&seen, 42, &mut b);
    assert_eq!(a, b);
    m.sample(&seen, 43, &mut b);
    assert_ne!(a, b);
    let draws = 4000;
    let mut hits = vec![0u32; seen.len()];
    let boxes: Vec<Box3d> = seen.iter().map(|s| s.box_m).collect();
    let (mut order, mut matched) = (Vec::new(), Vec::new());
    for seed in 0..draws {
        m.sample(&seen, seed, &mut a);
        for d in &a {
            assert!(d.score > 0.0 && d.score <= 1.0);
            assert!(d.bbox.size_m.min_element() > 0.0);
        }
        // Only the model's own hits, not a false positive that lands on a truth.
        let tps: Vec<Detection> = a.iter().copied().filter(|d| d.score != 0.2).collect();
        match_detections(&boxes, &tps, MATCH_DISTANCE_M, &mut order, &mut matched);
        for (h, mt) in hits.iter_mut().zip(&matched) {
            *h += u32::from(mt.is_some());
        }
    }
    for (s, h) in seen.iter().zip(&hits) {
        let p = m.bin(s.range_m, s.visible_fraction).p_detect;
        let recall = *h as f32 / draws as f32;
        // Binomial σ ≤ 0.008 at 4000 draws; a sampled centre may leave the 2 m gate rarely.
        assert!(
            (recall - p).abs() < 0.035,
            "recall {recall} vs p {p} at {s:?}"
        );
    }
}

#[test]
fn sampled_hits_keep_the_errors_dependence() {
    let m = fitted(5000, 13);
    // The file keeps a capped sample of the hits.
    assert!(m.detections.iter().all(|b| b.hits.len() <= 64));
    let seen: Vec<SeenTruth> = (0..8)
        .map(|i| {
            let r = 12.0 + 11.0 * i as f32;
            SeenTruth {
                box_m: Box3d::new(Vec3::new(r, 0.0, -1.8), Vec3::new(4.6, 1.85, 1.45), 0.2),
                range_m: r,
                visible_fraction: 1.0,
            }
        })
        .collect();
    let (mut l, mut sc) = (Vec::new(), Vec::new());
    let mut out = Vec::new();
    for seed in 0..3000 {
        m.sample(&seen, seed, &mut out);
        for d in out.iter().filter(|d| d.score != 0.2) {
            l.push(d.bbox.size_m.x as f64);
            sc.push(d.score as f64);
        }
    }
    let n = l.len() as f64;
    let (ml, ms) = (l.iter().sum::<f64>() / n, sc.iter().sum::<f64>() / n);
    let cov: f64 = l
        .iter()
        .zip(&sc)
        .map(|(a, b)| (a - ml) * (b - ms))
        .sum::<f64>();
    let vl: f64 = l.iter().map(|a| (a - ml).powi(2)).sum::<f64>();
    let vs: f64 = sc.iter().map(|b| (b - ms).powi(2)).sum::<f64>();
    let r = cov / (vl * vs).sqrt();
    assert!(
        (r - 0.8).abs() < 0.06,
        "length-score correlation of the samples {r}"
    );
}

#[test]
fn files_round_trip_and_bad_ones_name_the_file_and_the_field() {
    let m = fitted(300, 3);
    let dir = std::env::temp_dir().join(format!("invs-noise-{}", std::process::id()));
    let path = dir.join("m.json");
    m.save(&path).unwrap();
    assert_eq!(NoiseModel::load(&path).unwrap(), m);
    // One hit per line.
    let text = std::fs::read_to_string(&path).unwrap();
    let hits: usize = m.detections.iter().map(|b| b.hits.len()).sum();
    assert!(
        text.lines().count() < hits + 400,
        "{} lines",
        text.lines().count()
    );

    let text = std::fs::read_to_string(&path).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["detections"][3]["p_detect"] = serde_json::json!(1.5);
    let e = NoiseModel::from_json(&v.to_string(), &path)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("m.json") && e.contains("detections[3].p_detect"),
        "{e}"
    );

    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["false_positives"]
        .as_object_mut()
        .unwrap()
        .remove("score");
    let e = NoiseModel::from_json(&v.to_string(), &path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("m.json") && e.contains("score"), "{e}");

    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["version"] = serde_json::json!(99);
    let e = NoiseModel::from_json(&v.to_string(), &path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("m.json") && e.contains("version 99"), "{e}");

    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["range_edges_m"] = serde_json::json!([0.0, 50.0, 40.0]);
    let e = NoiseModel::from_json(&v.to_string(), &path)
        .unwrap_err()
        .to_string();
    assert!(e.contains("range_edges_m"), "{e}");

    let e = NoiseModel::load(&dir.join("none.json"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("none.json"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn poisson_draws_have_the_mean_and_variance_asked_for() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for lambda in [0.05f32, 0.5, 3.0] {
        let n = 20_000;
        let draws: Vec<f32> = (0..n).map(|_| poisson(lambda, &mut rng) as f32).collect();
        let mean = draws.iter().sum::<f32>() / n as f32;
        let var = draws.iter().map(|d| (d - mean).powi(2)).sum::<f32>() / n as f32;
        assert!(
            (mean - lambda).abs() < 0.05 * lambda.max(0.5),
            "{lambda}: mean {mean}"
        );
        assert!(
            (var - lambda).abs() < 0.1 * lambda.max(0.5),
            "{lambda}: var {var}"
        );
    }
    assert_eq!(poisson(0.0, &mut rng), 0);
}

#[test]
fn quantiles_interpolate_and_clamp() {
    let p = [0.0, 0.5, 1.0];
    let q = Quantiles(vec![-1.0, 0.0, 3.0]);
    assert_eq!(q.at(&p, 0.0), -1.0);
    assert!((q.at(&p, 0.25) + 0.5).abs() < 1e-6);
    assert!((q.at(&p, 0.75) - 1.5).abs() < 1e-6);
    assert_eq!(q.at(&p, 1.0), 3.0);
    assert_eq!(bin_of(&[0.0, 10.0, 20.0], 25.0), 1);
    assert_eq!(bin_of(&[0.0, 10.0, 20.0], 10.0), 1);
    assert_eq!(bin_of(&[0.0, 10.0, 20.0], 0.0), 0);
}
