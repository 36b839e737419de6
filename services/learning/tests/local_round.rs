//! The FL client's local round on a tiny detector: pinned bit for bit (the offline experiment's
//! results depend on every bit; the same figure is pinned through the live learner's worker in
//! `invs-realtime`), n_k and step counts, and rounds that differ only in their index train
//! differently (the round drives the epoch numbers, hence the augmentation).

#![cfg(feature = "perception")]

use invs_learning::local::LocalTrainer;
use invs_learning::perception::global_from_params;
use invs_learning::{GlobalModel, LearningConfig, wire};
use invs_perception::config::{AugmentConfig, TrainConfig};
use invs_perception::dataset::{PointSource, Sample};
use invs_perception::voxel::synthetic;
use invs_perception::{Network, NetworkConfig};

fn samples(n: u64) -> Vec<Sample> {
    (0..n)
        .map(|i| {
            let (points, boxes) = synthetic::scan(60 + i, 6);
            Sample {
                id: format!("vehicle_2/{i:06}"),
                frame: 3 * i as u32,
                points: PointSource::Memory(points),
                sensor_height_m: invs_perception::frame::DEFAULT_SENSOR_HEIGHT_M,
                boxes,
                ignore: Vec::new(),
            }
        })
        .collect()
}

fn client(net: &Network, mu: f32) -> LocalTrainer {
    LocalTrainer::new(
        2,
        net.clone(),
        &NetworkConfig::tiny(),
        &TrainConfig {
            batch_size: 2,
            ..TrainConfig::default()
        },
        &LearningConfig {
            local_epochs: 2,
            fedprox_mu: mu,
            ..LearningConfig::default()
        },
    )
}

fn fnv(h: u64, bits: u64) -> u64 {
    bits.to_le_bytes()
        .iter()
        .fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
}

#[test]
fn two_local_rounds_give_the_pinned_uploads() {
    let net = Network::new(&NetworkConfig::tiny(), 3);
    let g0 = global_from_params(net.params()).unwrap();
    let data = samples(3);
    let mut got = Vec::new();
    // The same figures as `invs-realtime`'s `local_training_gives_pinned_uploads`.
    for (mu, expected) in [
        (0.0f32, 8630657691795193783u64),
        (0.01, 4114893479621571182),
    ] {
        let mut c = client(&net, mu);
        assert_eq!(c.steps_per_round(3), 4, "2 batches x 2 epochs");
        let mut g = g0.clone();
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for round in 0..2 {
            let mut seen = 0;
            let lr = 3e-3 / (round + 1) as f32;
            let out = c.run_round(&g, round, lr, &data, |_| seen += 1).unwrap();
            assert_eq!((out.steps, seen), (4, 4));
            assert_eq!((out.update.client_id, out.update.round), (2, round));
            assert_eq!(out.update.num_samples, 3);
            for b in wire::encode_update(&out.update) {
                h = fnv(h, b as u64);
            }
            h = fnv(h, out.mean_loss.to_bits());
            g = GlobalModel::new(g.manifest.clone(), out.update.params).unwrap();
        }
        got.push((mu, h, expected));
    }
    assert!(
        got.iter().all(|&(_, h, e)| h == e),
        "(mu, got, expected): {got:?}"
    );
}

#[test]
fn the_round_index_drives_the_augmentation() {
    let net = Network::new(&NetworkConfig::tiny(), 3);
    let g = global_from_params(net.params()).unwrap();
    let data = samples(2);
    let a = client(&net, 0.0)
        .run_round(&g, 0, 1e-3, &data, |_| {})
        .unwrap();
    let b = client(&net, 0.0)
        .run_round(&g, 0, 1e-3, &data, |_| {})
        .unwrap();
    let c = client(&net, 0.0)
        .run_round(&g, 1, 1e-3, &data, |_| {})
        .unwrap();
    assert_eq!(a.update.params, b.update.params, "deterministic");
    assert_ne!(a.update.params, c.update.params);
    assert!(a.mean_loss.is_finite() && a.mean_loss > 0.0);
}

/// `[detector.train.augment] paste_objects` reaches FL's local round: the client's bank is made
/// of its own labels long enough for it, and pasting changes what it uploads.
#[test]
fn ground_truth_sampling_pastes_from_the_clients_own_labels() {
    let net = Network::new(&NetworkConfig::tiny(), 3);
    let g0 = global_from_params(net.params()).unwrap();
    let data = samples(3);
    let round = |paste_objects: u32, paste_min_length_m: f32| {
        let train = TrainConfig {
            batch_size: 2,
            augment: AugmentConfig {
                paste_objects,
                paste_min_length_m,
                paste_min_points: 5,
                ..AugmentConfig::default()
            },
            ..TrainConfig::default()
        };
        let learning = LearningConfig {
            local_epochs: 1,
            ..LearningConfig::default()
        };
        let mut c = LocalTrainer::new(2, net.clone(), &NetworkConfig::tiny(), &train, &learning);
        c.run_round(&g0, 0, 3e-3, &data, |_| {}).unwrap()
    };
    let off = round(0, 3.0);
    assert_eq!(off.bank_objects, None);
    // The synthetic cars are 3.8-4.8 m long: all of them qualify at 3 m, none at 20 m.
    let on = round(1, 3.0);
    assert!(
        on.bank_objects >= Some(3),
        "bank of {:?} objects",
        on.bank_objects
    );
    assert_ne!(on.update.params, off.update.params);
    let none_long = round(1, 20.0);
    assert_eq!(none_long.bank_objects, Some(0));
    assert_eq!(none_long.update.params, off.update.params);
}
