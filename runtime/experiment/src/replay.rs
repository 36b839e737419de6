//! Source-data replay (ST3D++ keeps its labelled source data while it self-trains on the
//! target): every FL client trains, besides its own labelled frames, on a fixed share of the
//! pretraining scenario's labelled frames (`[learning] replay_samples`, `replay_config`).
//! Not the replay of a recorded run (invs-replay, `invs-runtime replay`).
//!
//! The shares are pretraining frames, not its held-out ones: the replayed scenario's
//! `[detector.train] frame_stride` and held-out split pick them, spread over the whole scenario
//! (the stride is widened by a whole factor when fewer frames are needed), and they are dealt
//! out round-robin so that no two clients hold the same sample.

use crate::data::simulated_samples;
use anyhow::{Context, bail};
use invs_learning::LearningConfig;
use invs_perception::dataset::Sample;
use invs_perception::train::split_held_out;

/// `shares[k]`: the replayed samples of client k, `replay_samples` each; empty vectors when
/// replay is off. `on_frame(f, last)` reports the simulation's progress.
pub fn replay_shares(
    lcfg: &LearningConfig,
    clients: usize,
    on_frame: impl FnMut(u32, u32),
) -> anyhow::Result<Vec<Vec<Sample>>> {
    let per_client = lcfg.replay_samples as usize;
    if per_client == 0 || clients == 0 {
        return Ok(vec![Vec::new(); clients]);
    }
    let path = &lcfg.replay_config;
    let (src, _) = invs_scenario::Config::load(path)
        .with_context(|| format!("learning.replay_config = {}", path.display()))?;
    let tcfg = &src.detector.train;
    let base_stride = tcfg.frame_stride.max(1);
    let src_vehicles = src.traffic.intelligent_vehicles.max(1) as usize;
    let every = tcfg.held_out_every.max(2) as usize;
    // Frames the pretraining trained on, and the frames the shares need.
    let available =
        (src.scenario.frames as usize).div_ceil(base_stride as usize) * (every - 1) / every;
    let needed = (per_client * clients).div_ceil(src_vehicles);
    let widen = (available / needed.max(1)).max(1) as u32;
    let samples = simulated_samples(
        &src,
        src.detector.min_points,
        base_stride * widen,
        None,
        on_frame,
    )
    .with_context(|| format!("simulating the replayed scenario {}", path.display()))?;
    let (train, _held_out) = split_held_out(samples, tcfg.held_out_every);
    if train.len() < per_client * clients {
        bail!(
            "learning.replay_samples = {per_client} for {clients} vehicles needs {} labelled \
             frames of {}; its training frames give {}",
            per_client * clients,
            path.display(),
            train.len()
        );
    }
    let mut shares: Vec<Vec<Sample>> = vec![Vec::with_capacity(per_client); clients];
    for (j, mut s) in train.into_iter().take(per_client * clients).enumerate() {
        s.id = format!("replay/{}", s.id);
        shares[j % clients].push(s);
    }
    Ok(shares)
}

/// Client k's training set: its own samples, then its replayed share (both moved, not
/// copied: they hold the clouds).
pub fn with_replay(mut own: Vec<Vec<Sample>>, shares: Vec<Vec<Sample>>) -> Vec<Vec<Sample>> {
    for (o, share) in own.iter_mut().zip(shares) {
        o.extend(share);
    }
    own
}

#[cfg(test)]
mod tests {
    use super::*;

    fn replaying(samples: u32, config: &str) -> LearningConfig {
        LearningConfig {
            replay_samples: samples,
            replay_config: config.into(),
            ..LearningConfig::default()
        }
    }

    #[test]
    fn replay_off_gives_empty_shares() {
        let l = LearningConfig::default();
        let s = replay_shares(&l, 3, |_, _| {}).unwrap();
        assert_eq!(s.len(), 3);
        assert!(s.iter().all(Vec::is_empty));
    }

    #[test]
    fn shares_are_disjoint_pretraining_frames() {
        // 60 frames, 2 vehicles, stride 1: 10 samples need 5 frames, so every 10th is simulated.
        let l = replaying(5, "../../config/smoke.toml");
        let s = replay_shares(&l, 2, |_, _| {}).unwrap();
        assert_eq!(s.iter().map(Vec::len).collect::<Vec<_>>(), [5, 5]);
        let mut ids: Vec<&str> = s.iter().flatten().map(|x| x.id.as_str()).collect();
        assert!(
            ids.iter().all(|i| i.starts_with("replay/vehicle_")),
            "{ids:?}"
        );
        assert!(s.iter().flatten().all(|x| x.frame % 10 == 0), "{ids:?}");
        // Real clouds with their truth, not empty frames.
        for x in s.iter().flatten() {
            let invs_perception::dataset::PointSource::Memory(p) = &x.points else {
                panic!("{} is not an in-memory cloud", x.id);
            };
            assert!(p.len() > 1000, "{}: {} points", x.id, p.len());
        }
        assert!(s.iter().flatten().map(|x| x.boxes.len()).sum::<usize>() > 0);
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), 10);
        let too_many = replaying(70, "../../config/smoke.toml");
        let e = format!("{:#}", replay_shares(&too_many, 2, |_, _| {}).unwrap_err());
        assert!(e.contains("learning.replay_samples = 70"), "{e}");
    }

    #[test]
    fn a_missing_replay_file_names_the_field() {
        let l = replaying(2, "no/such/scenario.toml");
        let e = format!("{:#}", replay_shares(&l, 2, |_, _| {}).unwrap_err());
        assert!(e.contains("learning.replay_config"), "{e}");
        assert!(e.contains("no/such/scenario.toml"), "{e}");
    }
}
