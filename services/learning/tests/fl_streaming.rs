//! Streaming FedAvg against the batch server as oracle: the same uploads accepted and refused
//! (relative norm check included), the same stats, the same model up to float rounding, and
//! no upload kept whole unless the relative check could still refuse it.

use invs_learning::{
    Aggregator, FlServer, GlobalModel, Manifest, ModelUpdate, RejectKind, RoundPolicy, RoundStats,
    TensorSpec, ValidationConfig,
};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::Duration;

fn manifest(len: usize) -> Arc<Manifest> {
    Arc::new(
        Manifest::new(vec![
            TensorSpec {
                name: "w".into(),
                shape: vec![len - 3],
            },
            TensorSpec {
                name: "b".into(),
                shape: vec![3],
            },
        ])
        .unwrap(),
    )
}

/// One round's uploads: honest ones with random steps and counts, some scaled (relative-check
/// outliers), one NaN, one past the absolute bound, a duplicate, a stranger, a stale round, and
/// some clients that never answer; shuffled.
fn uploads(g: &GlobalModel, k: u32, rng: &mut ChaCha8Rng) -> Vec<ModelUpdate> {
    let mut out = Vec::new();
    for id in 0..k {
        let step = rng.random_range(0.01f32..0.1);
        let mut p: Vec<f32> = g
            .params
            .iter()
            .map(|v| v + rng.random_range(-step..step))
            .collect();
        let n = rng.random_range(1..2000u64);
        match rng.random_range(0..20) {
            0 => continue, // missing
            1 | 2 => p
                .iter_mut()
                .zip(&g.params)
                .for_each(|(v, gv)| *v = gv + (*v - gv) * 30.0),
            3 => p[7] = f32::NAN,
            4 => p[0] += 1e4,
            _ => {}
        }
        let mut round = g.round;
        if rng.random_range(0..30) == 0 {
            round += 1;
        }
        let u = ModelUpdate::from_flat(id, round, n, Arc::clone(&g.manifest), p).unwrap();
        if rng.random_range(0..15) == 0 {
            out.push(u.clone());
        }
        out.push(u);
    }
    let mut stranger = out[0].clone();
    stranger.client_id = k + 5;
    out.push(stranger);
    out.shuffle(rng);
    out
}

fn server(g: GlobalModel, ratio: f32, accept_failures: bool, streaming: bool) -> FlServer {
    FlServer::new(
        g,
        Aggregator::FedAvg,
        ValidationConfig {
            max_update_norm: 500.0,
            max_update_norm_ratio: ratio,
        },
        RoundPolicy {
            min_clients: 1,
            accept_failures,
            round_timeout: Duration::from_secs(5),
        },
    )
    .streaming(streaming)
}

fn same_stats(a: &RoundStats, b: &RoundStats) {
    assert_eq!(a.round, b.round);
    assert_eq!(a.status, b.status);
    assert_eq!(a.expected, b.expected);
    assert_eq!(a.received, b.received);
    assert_eq!(a.accepted, b.accepted);
    assert_eq!(a.rejected, b.rejected);
    assert_eq!(a.missing, b.missing);
    let tol = 1e-5 * a.global_delta_norm.max(1e-3);
    assert!(
        (a.global_delta_norm - b.global_delta_norm).abs() <= tol,
        "delta {} vs {}",
        a.global_delta_norm,
        b.global_delta_norm
    );
}

#[test]
fn streamed_rounds_match_the_batch_rounds() {
    let mut rng = ChaCha8Rng::seed_from_u64(2031);
    let mut outliers_seen = 0;
    for (case, &(k, ratio, accept_failures)) in [
        (1u32, 0.0f32, true),
        (5, 0.0, true),
        (5, 4.0, true),
        (16, 4.0, true),
        (16, 1.5, true),
        (40, 0.0, true),
        (40, 4.0, true),
        (40, 4.0, false),
        (64, 2.0, true),
    ]
    .iter()
    .enumerate()
    {
        let len = 203 + case;
        let m = manifest(len);
        let p = (0..len).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let mut g = GlobalModel::new(Arc::clone(&m), p).unwrap();
        let ids: Vec<u32> = (0..k).collect();
        for _ in 0..3 {
            // Fresh servers on the same g: after a round the two models differ in the last
            // bits, and so would the next round's norms.
            let mut batch = server(g.clone(), ratio, accept_failures, false);
            let mut stream = server(g.clone(), ratio, accept_failures, true);
            assert!(stream.is_streaming() && !batch.is_streaming());
            let ups = uploads(batch.global(), k, &mut rng);
            batch.open_round(&ids).unwrap();
            stream.open_round(&ids).unwrap();
            for u in ups {
                let want = batch.submit(u.clone());
                assert_eq!(stream.submit(u), want);
                assert_eq!(stream.all_answered(), batch.all_answered());
                if ratio == 0.0 {
                    assert_eq!(stream.kept_uploads(), 0, "nothing to wait for");
                }
            }
            let kept = stream.kept_uploads();
            let (b, s) = (batch.close_round().unwrap(), stream.close_round().unwrap());
            same_stats(&b, &s);
            let outliers = b.rejected_count(RejectKind::NormOutlier);
            outliers_seen += outliers;
            // Outliers are never folded: they are still kept whole at the close.
            assert!(kept >= outliers, "{kept} kept, {outliers} outliers");
            let mag = 2.0f32;
            for (i, (x, y)) in batch
                .global()
                .params
                .iter()
                .zip(&stream.global().params)
                .enumerate()
            {
                assert!(
                    (x - y).abs() <= (k as f32 + 3.0) * f32::EPSILON * mag,
                    "case {case} i={i}: batch {x} streamed {y}"
                );
            }
            assert_eq!(batch.global().round, stream.global().round);
            // The next round starts from the batch model (as a later round would).
            g = batch.global().clone();
            g.round = 0;
        }
    }
    assert!(outliers_seen > 0, "the relative check was exercised");
}

/// With every client answered, a round kept whole only the uploads the relative check refuses.
#[test]
fn streaming_keeps_only_what_the_relative_check_may_refuse() {
    let len = 500;
    let m = manifest(len);
    let g = GlobalModel::new(Arc::clone(&m), vec![0.5; len]).unwrap();
    let mut s = server(g.clone(), 4.0, true, true);
    let ids: Vec<u32> = (0..8).collect();
    s.open_round(&ids).unwrap();
    let up = |id: u32, step: f32| {
        let p = g.params.iter().map(|v| v + step).collect();
        ModelUpdate::from_flat(id, 0, 10, Arc::clone(&m), p).unwrap()
    };
    // Until four of eight answered, the other four may still answer 0: the bound is 0.
    for id in 0..3 {
        s.submit(up(id, 0.01)).unwrap();
        assert_eq!(s.kept_uploads(), id as usize + 1);
    }
    // The fourth lifts the median's floor to half their norm: all four are safe.
    s.submit(up(3, 0.01)).unwrap();
    assert_eq!(s.kept_uploads(), 0);
    s.submit(up(4, 0.01)).unwrap();
    assert_eq!(s.kept_uploads(), 0);
    s.submit(up(5, 1.0)).unwrap(); // 100 × the others: kept until the round's median is known
    assert_eq!(s.kept_uploads(), 1);
    s.submit(up(6, 0.01)).unwrap();
    s.submit(up(7, 0.01)).unwrap();
    assert_eq!(s.kept_uploads(), 1);
    let st = s.close_round().unwrap();
    assert_eq!(st.rejected_count(RejectKind::NormOutlier), 1);
    assert_eq!(st.rejected[0].0, 5);
    assert_eq!(st.accepted.len(), 7);
    for v in &s.global().params {
        assert!((v - 0.51).abs() < 1e-6, "{v}");
    }
}
