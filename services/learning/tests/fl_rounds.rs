//! Round protocol: FedAvg by sample counts, robust aggregation against poisoned clients,
//! validation rejects, minimum clients, accept_failures, determinism.

use invs_learning::{
    Aggregator, FlServer, GlobalModel, Manifest, ModelUpdate, RejectKind, RejectReason,
    RoundPolicy, RoundStatus, SkipReason, TensorSpec, ValidationConfig,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;
use std::time::Duration;

fn manifest() -> Arc<Manifest> {
    Arc::new(
        Manifest::new(vec![
            TensorSpec {
                name: "conv1.weight".into(),
                shape: vec![4, 3],
            },
            TensorSpec {
                name: "conv1.bias".into(),
                shape: vec![4],
            },
            TensorSpec {
                name: "head.weight".into(),
                shape: vec![2, 2, 2],
            },
        ])
        .unwrap(),
    )
}

fn global(m: &Arc<Manifest>, rng: &mut ChaCha8Rng) -> GlobalModel {
    let p = (0..m.total_len())
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    GlobalModel::new(Arc::clone(m), p).unwrap()
}

/// A client that moved every parameter of g by a small random step.
fn honest(id: u32, n: u64, g: &GlobalModel, rng: &mut ChaCha8Rng) -> ModelUpdate {
    let p = g
        .params
        .iter()
        .map(|v| v + rng.random_range(-0.05f32..0.05))
        .collect();
    ModelUpdate::from_flat(id, g.round, n, Arc::clone(&g.manifest), p).unwrap()
}

fn server(g: GlobalModel, agg: Aggregator, validation: ValidationConfig) -> FlServer {
    FlServer::new(
        g,
        agg,
        validation,
        RoundPolicy {
            min_clients: 3,
            accept_failures: true,
            round_timeout: Duration::from_secs(5),
        },
    )
}

fn no_bounds() -> ValidationConfig {
    ValidationConfig {
        max_update_norm: f32::MAX,
        max_update_norm_ratio: 0.0,
    }
}

#[test]
fn fedavg_round_weights_by_sample_count() {
    let m = manifest();
    let g = GlobalModel::new(Arc::clone(&m), vec![0.0; m.total_len()]).unwrap();
    let mut s = server(g, Aggregator::FedAvg, no_bounds());
    s.open_round(&[0, 1, 2]).unwrap();
    let len = m.total_len();
    for (id, v, n) in [(0u32, 1.0f32, 10u64), (1, 2.0, 20), (2, 4.0, 70)] {
        let u = ModelUpdate::from_flat(id, 0, n, Arc::clone(&m), vec![v; len]).unwrap();
        s.submit(u).unwrap();
    }
    assert!(s.should_close(Duration::ZERO));
    let st = s.close_round().unwrap();
    assert_eq!(st.status, RoundStatus::Aggregated);
    // (10·1 + 20·2 + 70·4) / 100 = 3.3
    for v in &s.global().params {
        assert!((v - 3.3).abs() < 1e-6, "{v}");
    }
    assert_eq!(s.global().round, 1);
    assert!((st.global_delta_norm - 3.3 * (len as f32).sqrt()).abs() < 1e-4);
}

#[test]
fn aggregation_does_not_depend_on_arrival_order() {
    let m = manifest();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let g = global(&m, &mut rng);
    let ups: Vec<ModelUpdate> = (0..5)
        .map(|i| honest(i, 3 + i as u64, &g, &mut rng))
        .collect();
    let mut results = Vec::new();
    for order in [[0usize, 1, 2, 3, 4], [4, 2, 0, 3, 1], [3, 4, 1, 0, 2]] {
        let mut s = server(g.clone(), Aggregator::FedAvg, ValidationConfig::default());
        s.open_round(&[0, 1, 2, 3, 4]).unwrap();
        for i in order {
            s.submit(ups[i].clone()).unwrap();
        }
        let st = s.close_round().unwrap();
        assert_eq!(
            st.accepted.iter().map(|a| a.0).collect::<Vec<_>>(),
            [0, 1, 2, 3, 4]
        );
        results.push(s.global().params.clone());
    }
    // Bit-identical, not merely close.
    assert_eq!(results[0], results[1]);
    assert_eq!(results[0], results[2]);
}

/// The clean reference: the same round without the bad client.
fn clean_result(g: &GlobalModel, good: &[ModelUpdate], agg: Aggregator) -> Vec<f32> {
    let mut s = FlServer::new(
        g.clone(),
        agg,
        ValidationConfig::default(),
        RoundPolicy {
            min_clients: 1,
            ..RoundPolicy::default()
        },
    );
    let ids: Vec<u32> = good.iter().map(|u| u.client_id).collect();
    s.open_round(&ids).unwrap();
    for u in good {
        s.submit(u.clone()).unwrap();
    }
    s.close_round().unwrap();
    s.global().params.clone()
}

#[test]
fn nan_upload_is_rejected_and_never_reaches_the_global_model() {
    let m = manifest();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let g = global(&m, &mut rng);
    let good: Vec<ModelUpdate> = (0..4).map(|i| honest(i, 10, &g, &mut rng)).collect();
    let mut bad = honest(4, 10, &g, &mut rng);
    bad.params[7] = f32::NAN;
    let mut s = server(g.clone(), Aggregator::FedAvg, ValidationConfig::default());
    s.open_round(&[0, 1, 2, 3, 4]).unwrap();
    for u in &good[..2] {
        s.submit(u.clone()).unwrap();
    }
    assert_eq!(s.submit(bad), Err(RejectReason::NonFinite { index: 7 }));
    for u in &good[2..] {
        s.submit(u.clone()).unwrap();
    }
    let st = s.close_round().unwrap();
    assert_eq!(st.status, RoundStatus::Aggregated);
    assert_eq!(st.rejected_count(RejectKind::NonFinite), 1);
    assert_eq!(st.missing, vec![4]);
    assert_eq!(
        s.global().params,
        clean_result(&g, &good, Aggregator::FedAvg)
    );
    assert!(s.global().params.iter().all(|v| v.is_finite()));
}

#[test]
fn scaled_upload_is_rejected_by_the_norm_bound() {
    let m = manifest();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let g = global(&m, &mut rng);
    let good: Vec<ModelUpdate> = (0..4).map(|i| honest(i, 10, &g, &mut rng)).collect();
    let mut bad = honest(4, 10, &g, &mut rng);
    bad.params.iter_mut().for_each(|v| *v *= 100.0);
    let cfg = ValidationConfig {
        max_update_norm: 10.0,
        max_update_norm_ratio: 0.0,
    };
    let mut s = server(g.clone(), Aggregator::FedAvg, cfg);
    s.open_round(&[0, 1, 2, 3, 4]).unwrap();
    let r = s.submit(bad).unwrap_err();
    assert!(
        matches!(r, RejectReason::NormTooLarge { bound: 10.0, .. }),
        "{r}"
    );
    for u in &good {
        s.submit(u.clone()).unwrap();
    }
    let st = s.close_round().unwrap();
    assert_eq!(st.rejected_count(RejectKind::NormTooLarge), 1);
    assert_eq!(
        s.global().params,
        clean_result(&g, &good, Aggregator::FedAvg)
    );
}

#[test]
fn scaled_upload_is_caught_by_the_relative_bound() {
    let m = manifest();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let g = global(&m, &mut rng);
    let good: Vec<ModelUpdate> = (0..4).map(|i| honest(i, 10, &g, &mut rng)).collect();
    let mut bad = honest(4, 10, &g, &mut rng);
    bad.params.iter_mut().for_each(|v| *v *= 100.0);
    let cfg = ValidationConfig {
        max_update_norm: f32::MAX,
        max_update_norm_ratio: 4.0,
    };
    let mut s = server(g.clone(), Aggregator::FedAvg, cfg);
    s.open_round(&[0, 1, 2, 3, 4]).unwrap();
    s.submit(bad).unwrap(); // passes the absolute bound…
    for u in &good {
        s.submit(u.clone()).unwrap();
    }
    let st = s.close_round().unwrap(); // …but not the round's median
    assert_eq!(st.rejected_count(RejectKind::NormOutlier), 1);
    assert_eq!(st.rejected[0].0, 4);
    assert_eq!(st.accepted.len(), 4);
    assert_eq!(
        s.global().params,
        clean_result(&g, &good, Aggregator::FedAvg)
    );
}

#[test]
fn median_and_trimmed_mean_outvote_a_scaled_client() {
    let m = manifest();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let g = global(&m, &mut rng);
    let good: Vec<ModelUpdate> = (0..4).map(|i| honest(i, 10, &g, &mut rng)).collect();
    let mut bad = honest(4, 10, &g, &mut rng);
    bad.params.iter_mut().for_each(|v| *v *= 100.0);
    for agg in [
        Aggregator::Median,
        Aggregator::TrimmedMean { trim_fraction: 0.2 },
    ] {
        let mut s = server(g.clone(), agg, no_bounds());
        s.open_round(&[0, 1, 2, 3, 4]).unwrap();
        s.submit(bad.clone()).unwrap();
        for u in &good {
            s.submit(u.clone()).unwrap();
        }
        let st = s.close_round().unwrap();
        assert_eq!(
            st.accepted.len(),
            5,
            "the bad client is averaged in, and outvoted"
        );
        // Every coordinate stays within the honest clients' range.
        for (i, v) in s.global().params.iter().enumerate() {
            let lo = good.iter().map(|u| u.params[i]).fold(f32::MAX, f32::min);
            let hi = good.iter().map(|u| u.params[i]).fold(f32::MIN, f32::max);
            assert!(
                *v >= lo && *v <= hi,
                "{agg:?} coordinate {i}: {v} not in [{lo}, {hi}]"
            );
        }
        let drift = invs_learning::l2_distance(&s.global().params, &g.params);
        assert!(drift < 1.0, "{agg:?}: drift {drift}");
    }
    // FedAvg without bounds is pulled far away: the test above is not vacuous.
    let mut s = server(g.clone(), Aggregator::FedAvg, no_bounds());
    s.open_round(&[0, 1, 2, 3, 4]).unwrap();
    s.submit(bad).unwrap();
    for u in &good {
        s.submit(u.clone()).unwrap();
    }
    s.close_round().unwrap();
    assert!(invs_learning::l2_distance(&s.global().params, &g.params) > 10.0);
}

#[test]
fn too_few_clients_keep_the_previous_model() {
    let m = manifest();
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let g = global(&m, &mut rng);
    let mut s = server(g.clone(), Aggregator::FedAvg, ValidationConfig::default());
    s.open_round(&[0, 1, 2, 3, 4]).unwrap();
    s.submit(honest(0, 5, &g, &mut rng)).unwrap();
    s.submit(honest(3, 5, &g, &mut rng)).unwrap();
    assert!(!s.should_close(Duration::from_secs(1)));
    assert!(
        s.should_close(Duration::from_secs(5)),
        "timeout closes the round"
    );
    let st = s.close_round().unwrap();
    assert_eq!(
        st.status,
        RoundStatus::KeptPrevious(SkipReason::TooFewClients {
            accepted: 2,
            required: 3
        })
    );
    assert_eq!(st.missing, vec![1, 2, 4]);
    assert_eq!(s.global().params, g.params);
    assert_eq!(s.global().round, 1, "the round index advances anyway");
    // Next round: an update trained for round 0 is stale.
    s.open_round(&[0, 1, 2]).unwrap();
    let stale = honest(0, 5, &g, &mut rng);
    assert_eq!(
        s.submit(stale),
        Err(RejectReason::WrongRound {
            expected: 1,
            got: 0
        })
    );
}

#[test]
fn accept_failures_off_keeps_the_previous_model_on_any_failure() {
    let m = manifest();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let g = global(&m, &mut rng);
    let mut s = FlServer::new(
        g.clone(),
        Aggregator::FedAvg,
        ValidationConfig::default(),
        RoundPolicy {
            min_clients: 2,
            accept_failures: false,
            round_timeout: Duration::from_secs(1),
        },
    );
    s.open_round(&[0, 1, 2]).unwrap();
    s.submit(honest(0, 5, &g, &mut rng)).unwrap();
    s.submit(honest(1, 5, &g, &mut rng)).unwrap();
    let st = s.close_round().unwrap();
    assert_eq!(
        st.status,
        RoundStatus::KeptPrevious(SkipReason::FailuresNotAccepted { failures: 1 })
    );
    assert_eq!(s.global().params, g.params);
}

#[test]
fn protocol_rejects_are_typed_and_counted() {
    let m = manifest();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let g = global(&m, &mut rng);
    let mut s = server(g.clone(), Aggregator::FedAvg, ValidationConfig::default());
    assert_eq!(
        s.submit(honest(0, 1, &g, &mut rng)),
        Err(RejectReason::NoOpenRound)
    );
    s.open_round(&[0, 1, 2]).unwrap();
    assert!(s.open_round(&[0]).is_err());
    // Different architecture: same value count, other shapes.
    let other = Arc::new(
        Manifest::new(vec![
            TensorSpec {
                name: "conv1.weight".into(),
                shape: vec![3, 4],
            },
            TensorSpec {
                name: "conv1.bias".into(),
                shape: vec![4],
            },
            TensorSpec {
                name: "head.weight".into(),
                shape: vec![8],
            },
        ])
        .unwrap(),
    );
    let u = ModelUpdate::from_flat(0, 0, 1, other, g.params.clone()).unwrap();
    assert!(matches!(
        s.submit(u),
        Err(RejectReason::ManifestMismatch { .. })
    ));
    let u = ModelUpdate::from_flat(1, 0, 0, Arc::clone(&m), g.params.clone()).unwrap();
    assert_eq!(s.submit(u), Err(RejectReason::NoSamples));
    assert_eq!(
        s.submit(honest(7, 1, &g, &mut rng)),
        Err(RejectReason::UnexpectedClient { client_id: 7 })
    );
    s.submit(honest(2, 1, &g, &mut rng)).unwrap();
    assert_eq!(
        s.submit(honest(2, 1, &g, &mut rng)),
        Err(RejectReason::DuplicateClient { client_id: 2 })
    );
    assert!(s.all_answered());
    let st = s.close_round().unwrap();
    assert_eq!(st.received, 5);
    assert_eq!(st.rejected.len(), 4);
    assert_eq!(st.accepted.len(), 1);
    assert_eq!(
        st.status,
        RoundStatus::KeptPrevious(SkipReason::TooFewClients {
            accepted: 1,
            required: 3
        })
    );
}

#[test]
fn config_builds_the_server_parts() {
    let mut c = invs_learning::LearningConfig {
        aggregator: invs_learning::AggregatorKind::TrimmedMean,
        trim_fraction: 0.25,
        ..Default::default()
    };
    assert_eq!(
        c.aggregator(),
        Aggregator::TrimmedMean {
            trim_fraction: 0.25
        }
    );
    c.min_clients = 4;
    c.round_timeout_s = 2.5;
    let p = c.round_policy();
    assert_eq!(p.min_clients, 4);
    assert_eq!(p.round_timeout, Duration::from_millis(2500));
    assert_eq!(c.validation().max_update_norm, 100.0);
}
