//! A few hundred steps on a small fixed set drive the loss down and the set's AP up; a
//! checkpoint resumes to the same weights; the pretrained detector round-trips through a file.

#![allow(clippy::needless_range_loop)]

mod common;

use invs_perception::config::{DetectorConfig, TrainConfig};
use invs_perception::decode::DecodeParams;
use invs_perception::train::Trainer;
use invs_perception::{Detector, NetworkConfig};

fn set() -> Vec<invs_perception::dataset::Sample> {
    (0..4).map(|s| common::scene(100 + s, 4)).collect()
}

fn cfg(threads: u32) -> TrainConfig {
    let mut c = DetectorConfig::default().train;
    c.threads = threads;
    c.batch_size = 1;
    c.augment.enabled = false;
    c.lr_max = 3e-3;
    c
}

#[test]
fn training_drives_loss_down_and_ap_up() {
    let samples = set();
    let steps = 300u64;
    let net_cfg = NetworkConfig::default();
    let mut t = Trainer::new(&net_cfg, &cfg(2), steps);
    let decode = DecodeParams::default();
    let before = t.evaluate(&samples, decode).unwrap();
    let t0 = std::time::Instant::now();
    let (mut first, mut last) = (0.0f32, 0.0f32);
    for step in 0..steps {
        let i = (step % samples.len() as u64) as usize;
        let s = t.step(&[&samples[i]], &[i as u64]).unwrap();
        assert!(s.loss.total.is_finite());
        if step < 8 {
            first += s.loss.total / 8.0;
        }
        if step >= steps - 8 {
            last += s.loss.total / 8.0;
        }
    }
    let after = t.evaluate(&samples, decode).unwrap();
    eprintln!(
        "{steps} steps in {:.1} s: loss {first:.3} -> {last:.3}; AP_BEV {:.3} -> {:.3}, AP_3D {:.3} -> {:.3}, recall {:.3}",
        t0.elapsed().as_secs_f32(),
        before.ap_bev_r40,
        after.ap_bev_r40,
        before.ap_3d_r40,
        after.ap_3d_r40,
        after.recall_bev
    );
    assert!(last < 0.5 * first, "loss {first} -> {last}");
    assert!(before.ap_bev_r40 < 0.05, "{before:?}");
    assert!(after.ap_bev_r40 > 0.5, "{after:?}");
}

#[test]
fn checkpoint_resume_continues_exactly() {
    let samples = set();
    let net_cfg = NetworkConfig::default();
    let c = cfg(1);
    let mut a = Trainer::new(&net_cfg, &c, 10);
    for i in 0..3 {
        a.step(&[&samples[i]], &[i as u64]).unwrap();
    }
    let dir = std::env::temp_dir().join(format!("invs-train-{}", std::process::id()));
    let ckpt = dir.join("ckpt.safetensors");
    a.save_checkpoint(&ckpt).unwrap();
    let mut b = Trainer::resume(&ckpt, &c).unwrap();
    assert_eq!(b.state, a.state);
    for i in 3..5 {
        let sa = a.step(&[&samples[i % 4]], &[i as u64]).unwrap();
        let sb = b.step(&[&samples[i % 4]], &[i as u64]).unwrap();
        assert_eq!(sa, sb);
    }
    for (pa, pb) in a.network().params().iter().zip(b.network().params()) {
        assert_eq!(pa.data, pb.data, "{}", pa.name);
    }
    // The checkpoint also loads as plain weights (optimiser tensors ignored).
    let d = Detector::from_weights(&ckpt, DecodeParams::default()).unwrap();
    assert_eq!(d.net.params().len(), a.network().params().len());
}

#[test]
fn detector_weights_round_trip_and_detect_identically() {
    let samples = set();
    let mut pts = Vec::new();
    samples[0].points_into(&mut pts).unwrap();
    let mut d = Detector::new(
        &NetworkConfig::default(),
        9,
        DecodeParams {
            score_threshold: 0.05,
            ..DecodeParams::default()
        },
    );
    let path = std::env::temp_dir().join(format!("invs-det-{}.safetensors", std::process::id()));
    d.save(&path).unwrap();
    let mut e = Detector::from_weights(&path, d.decoder.params).unwrap();
    let (mut oa, mut ob) = (Vec::new(), Vec::new());
    d.detect(&pts, &mut oa).unwrap();
    e.detect(&pts, &mut ob).unwrap();
    assert_eq!(oa, ob);
}

/// FedProx: the proximal term μ(w − anchor) keeps local training near the round's global model;
/// μ = 0 is plain training, bit for bit.
#[test]
fn fedprox_pulls_towards_the_anchor() {
    let samples = set();
    let net_cfg = NetworkConfig::default();
    let c = cfg(1);
    let run = |mu: Option<f32>| {
        let mut t = Trainer::new(&net_cfg, &c, 40);
        if let Some(mu) = mu {
            t.set_proximal(mu);
        }
        let start: Vec<Vec<f32>> = t
            .network()
            .params()
            .iter()
            .map(|p| p.data.clone())
            .collect();
        for i in 0..20 {
            t.step(&[&samples[i % 4]], &[i as u64]).unwrap();
        }
        let drift: f64 = t
            .network()
            .params()
            .iter()
            .zip(&start)
            .flat_map(|(p, s)| p.data.iter().zip(s).map(|(a, b)| ((a - b) as f64).powi(2)))
            .sum::<f64>()
            .sqrt();
        let weights: Vec<Vec<f32>> = t
            .network()
            .params()
            .iter()
            .map(|p| p.data.clone())
            .collect();
        (drift, weights)
    };
    let (plain, w_plain) = run(None);
    let (_, w_zero) = run(Some(0.0));
    let (prox, _) = run(Some(50.0));
    assert_eq!(w_plain, w_zero, "mu = 0 is plain training");
    assert!(plain > 0.0);
    assert!(
        prox < 0.8 * plain,
        "drift with FedProx {prox} vs plain {plain}"
    );
}

/// `pretrain::fit`: an interrupted run (the observer stops it after epoch 1, its checkpoint
/// written) resumed to the end gives the uninterrupted run's weights bit for bit; the observer
/// sees every epoch and step.
#[test]
fn fit_stops_and_resumes_to_the_same_weights() {
    use invs_perception::pretrain::{EpochReport, FitObserver, fit};
    use invs_perception::train::{EpochStats, StepStats, TrainError};

    #[derive(Default)]
    struct Seen {
        epochs: Vec<(u32, u32, u64)>,
        steps: u64,
        done: Vec<EpochReport>,
        stop_after: Option<u32>,
    }
    impl FitObserver for Seen {
        fn epoch_started(&mut self, epoch: u32, epochs: u32, steps: u64) {
            self.epochs.push((epoch, epochs, steps));
        }
        fn step_done(&mut self, _: &StepStats, sums: &EpochStats) {
            self.steps += 1;
            assert!(sums.steps >= 1 && sums.loss_sum.is_finite());
        }
        fn epoch_done(&mut self, r: &EpochReport) -> Result<(), String> {
            self.done.push(*r);
            match self.stop_after {
                Some(e) if e == r.epoch => Err("stop".into()),
                _ => Ok(()),
            }
        }
    }

    let samples = set();
    let (train, held) = (&samples[..3], &samples[3..]);
    let net_cfg = NetworkConfig::tiny();
    let mut c = cfg(1);
    c.epochs = 2;
    c.batch_size = 2;
    c.augment.enabled = true;
    let dir = std::env::temp_dir().join(format!("invs-fit-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let decode = DecodeParams::default();

    let mut whole = Trainer::new(&net_cfg, &c, 4);
    let mut seen = Seen::default();
    let last = fit(
        &mut whole,
        train,
        held,
        decode,
        &dir.join("a.ckpt"),
        &mut seen,
    )
    .unwrap();
    assert_eq!(seen.epochs, [(0, 2, 2), (1, 2, 2)]);
    assert_eq!(seen.steps, 4);
    assert_eq!(seen.done.len(), 2);
    assert_eq!(seen.done[1].stats.steps, 2);
    assert_eq!(last, seen.done[1].eval);
    assert_eq!(whole.state.epoch, 2);

    let ckpt = dir.join("b.ckpt");
    let mut first = Trainer::new(&net_cfg, &c, 4);
    let mut stop = Seen {
        stop_after: Some(0),
        ..Seen::default()
    };
    let e = fit(&mut first, train, held, decode, &ckpt, &mut stop).unwrap_err();
    assert!(matches!(e, TrainError::Stopped(_)), "{e}");
    let mut resumed = Trainer::resume(&ckpt, &c).unwrap();
    assert_eq!(resumed.state.epoch, 1);
    fit(&mut resumed, train, held, decode, &ckpt, &mut ()).unwrap();
    for (pa, pb) in whole
        .network()
        .params()
        .iter()
        .zip(resumed.network().params())
    {
        assert_eq!(pa.data, pb.data, "{}", pa.name);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
