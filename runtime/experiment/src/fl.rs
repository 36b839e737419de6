//! Federated fine-tuning (paper Alg. 2): every round each vehicle starts from the global model
//! g, trains E local epochs on its own samples with the pretraining optimiser (AdamW, clip,
//! augmentation, one-cycle schedule peaking at the round's learning rate; its AdamW moments
//! persist across rounds), uploads w_k, and the edge's [`FlServer`] validates and aggregates.
//! A poisoned client can be injected for the robustness figures.
//! Offline, one process: not live FL (invs-nodes' `fl_edge`, `vehicle_fl`) nor across hosts.

use anyhow::Context;
use indicatif::ProgressBar;
use invs_learning::local::LocalTrainer;
use invs_learning::perception::{global_from_params, load_global};
use invs_learning::{
    Aggregator, FlServer, LearningConfig, ModelUpdate, RoundStatus, ValidationConfig,
};
use invs_perception::config::TrainConfig;
use invs_perception::dataset::Sample;
use invs_perception::{Network, NetworkConfig};
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use std::time::Instant;

/// What a poisoned client uploads instead of its trained model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Poison {
    /// The global model with every 1000th value NaN.
    Nan,
    /// The global model scaled by this factor.
    Scale(f32),
}

/// Makes the clients' training sets anew from the current global model (EDFL with
/// `kd_relabel = "every_round"`): `samples[k]` and how good the new labels are.
pub type RelabelFn =
    dyn Fn(&Network) -> anyhow::Result<(Vec<Vec<Sample>>, RoundLabels)> + Send + Sync;

/// A shared [`RelabelFn`] (a newtype so that [`FlSpec`] stays `Debug`).
#[derive(Clone)]
pub struct Relabeller(pub Arc<RelabelFn>);

impl std::fmt::Debug for Relabeller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Relabeller")
    }
}

/// The labels a relabelled round trained on, against the perfect ones.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct RoundLabels {
    pub labels: u64,
    /// Share of the labels matching a perfect label at BEV IoU > 0.7 / 3D IoU > 0.7.
    pub precision_07: f64,
    pub precision_3d_07: f64,
    /// Share of the perfect labels covered by a label at BEV IoU > 0.7 / 3D IoU > 0.7.
    pub recall_07: f64,
    pub recall_3d_07: f64,
    /// Making them: detecting the training frames with g, fusing, distilling (s).
    pub seconds: f64,
}

/// One FL run.
#[derive(Debug, Clone)]
pub struct FlSpec {
    pub name: String,
    /// `samples[k]`: vehicle k's training set (of the first round, when relabelled).
    pub samples: Arc<Vec<Vec<Sample>>>,
    /// Before every round after the first: new training sets from the current g.
    pub relabel: Option<Relabeller>,
    /// (vehicle, poison): that vehicle does not train and uploads the poison every round.
    pub poison: Option<(usize, Poison)>,
    pub aggregator: Aggregator,
    pub validation: ValidationConfig,
}

/// What the fixed inputs of every run are.
#[derive(Debug, Clone, Copy)]
pub struct FlContext<'a> {
    pub pretrained: &'a Network,
    pub network_config: &'a NetworkConfig,
    pub train: &'a TrainConfig,
    pub learning: &'a LearningConfig,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RoundSummary {
    pub round: u32,
    /// Peak learning rate of the round's local training.
    pub lr: f32,
    /// "aggregated" or why the previous model was kept.
    pub status: String,
    /// (vehicle 1-based, ‖w_k − g‖₂) of the averaged uploads.
    pub accepted: Vec<(u32, f32)>,
    /// (vehicle 1-based, reason) of the refused uploads.
    pub rejected: Vec<(u32, String)>,
    pub global_delta_norm: f32,
    /// Mean training loss over the round's local steps of all vehicles.
    pub mean_loss: f64,
    /// (vehicle 1-based, objects) of the clients' ground-truth sampling banks; empty without
    /// `[detector.train.augment] paste_objects`.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub bank_objects: Vec<(u32, u64)>,
    /// The round's labels when they were made anew from g (`kd_relabel = "every_round"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labels: Option<RoundLabels>,
}

#[derive(Debug, Clone)]
pub struct FlOutcome {
    pub name: String,
    pub network: Network,
    pub rounds: Vec<RoundSummary>,
    pub samples_per_client: Vec<u64>,
    pub train_s: f64,
}

/// Optimiser steps one client takes in the whole run.
pub fn client_steps(spec: &FlSpec, k: usize, ctx: &FlContext<'_>) -> u64 {
    if spec.poison.is_some_and(|(p, _)| p == k) {
        return 0;
    }
    let batch = ctx.train.batch_size.max(1) as usize;
    let per_epoch = spec.samples[k].len().div_ceil(batch) as u64;
    per_epoch * ctx.learning.local_epochs as u64 * ctx.learning.rounds as u64
}

fn poison_params(p: Poison, params: &mut [f32]) {
    match p {
        Poison::Nan => params.iter_mut().step_by(1000).for_each(|v| *v = f32::NAN),
        Poison::Scale(s) => params.iter_mut().for_each(|v| *v *= s),
    }
}

pub fn run_fl(spec: &FlSpec, ctx: &FlContext<'_>, pb: &ProgressBar) -> anyhow::Result<FlOutcome> {
    let t0 = Instant::now();
    let lcfg = ctx.learning;
    let k_n = spec.samples.len();
    let global0 = global_from_params(ctx.pretrained.params()).context("pretrained model")?;
    let manifest = Arc::clone(&global0.manifest);
    let mut server = FlServer::new(
        global0,
        spec.aggregator,
        spec.validation,
        lcfg.round_policy(),
    );
    let poisoned = |k: usize| spec.poison.is_some_and(|(p, _)| p == k);
    // One trainer per client for the whole run: its AdamW moments persist across rounds.
    let mut clients: Vec<Option<LocalTrainer>> = (0..k_n)
        .map(|k| {
            (!poisoned(k) && !spec.samples[k].is_empty()).then(|| {
                LocalTrainer::new(
                    k as u32,
                    ctx.pretrained.clone(),
                    ctx.network_config,
                    ctx.train,
                    lcfg,
                )
            })
        })
        .collect();
    let samples_per_client: Vec<u64> = (0..k_n).map(|k| spec.samples[k].len() as u64).collect();
    let ids: Vec<u32> = (0..k_n as u32).collect();
    let mut rounds = Vec::new();
    let mut samples = Arc::clone(&spec.samples);
    for r in 0..lcfg.rounds {
        let labels = match &spec.relabel {
            Some(Relabeller(relabel)) if r > 0 => {
                pb.set_message(format!(
                    "round {}/{} relabelling with g",
                    r + 1,
                    lcfg.rounds
                ));
                let mut g = ctx.pretrained.clone();
                load_global(server.global(), g.params_mut())?;
                let (fresh, quality) =
                    relabel(&g).with_context(|| format!("{}: relabelling round {r}", spec.name))?;
                tracing::info!(run = %spec.name, round = r, ?quality, "relabelled with g");
                samples = Arc::new(fresh);
                Some(quality)
            }
            _ => None,
        };
        server.open_round(&ids)?;
        let lr = lcfg.lr_for_round(r);
        let (mut loss_sum, mut loss_n) = (0.0f64, 0u64);
        let mut bank_objects = Vec::new();
        for (k, client) in clients.iter_mut().enumerate() {
            pb.set_message(format!("round {}/{} vehicle {}", r + 1, lcfg.rounds, k + 1));
            let update = if let Some((_, p)) = spec.poison.filter(|(v, _)| *v == k) {
                let mut params = server.global().params.clone();
                poison_params(p, &mut params);
                let n = samples[k].len().max(1) as u64;
                ModelUpdate::from_flat(k as u32, r, n, Arc::clone(&manifest), params)?
            } else if let Some(c) = client.as_mut().filter(|_| !samples[k].is_empty()) {
                let local = c
                    .run_round(server.global(), r, lr, &samples[k], |s| {
                        loss_sum += s.loss.total as f64;
                        loss_n += 1;
                        pb.inc(1);
                    })
                    .with_context(|| format!("{}: vehicle {} round {r}", spec.name, k + 1))?;
                if let Some(n) = local.bank_objects {
                    bank_objects.push((k as u32 + 1, n as u64));
                }
                local.update
            } else {
                // No samples: this vehicle sits the round out (counted as missing).
                continue;
            };
            // A refusal is recorded in the round's stats; it never reaches g.
            let _ = server.submit(update);
        }
        let stats = server.close_round()?;
        let status = match stats.status {
            RoundStatus::Aggregated => "aggregated".to_string(),
            RoundStatus::KeptPrevious(why) => format!("kept previous: {why}"),
        };
        tracing::info!(run = %spec.name, round = r, %status, delta = stats.global_delta_norm, "FL round");
        rounds.push(RoundSummary {
            round: r,
            lr,
            status,
            accepted: stats.accepted.iter().map(|&(c, n)| (c + 1, n)).collect(),
            rejected: stats
                .rejected
                .iter()
                .map(|(c, why)| (c + 1, why.to_string()))
                .collect(),
            global_delta_norm: stats.global_delta_norm,
            mean_loss: if loss_n == 0 {
                0.0
            } else {
                loss_sum / loss_n as f64
            },
            bank_objects,
            labels,
        });
    }
    let mut network = ctx.pretrained.clone();
    load_global(server.global(), network.params_mut())?;
    Ok(FlOutcome {
        name: spec.name.clone(),
        network,
        rounds,
        samples_per_client,
        train_s: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_perception::dataset::PointSource;
    use invs_perception::voxel::synthetic;

    fn samples(k: usize, n: usize) -> Vec<Sample> {
        (0..n)
            .map(|i| {
                let (points, boxes) = synthetic::scan(40 + 10 * k as u64 + i as u64, 6);
                Sample {
                    id: format!("vehicle_{k}/{i:06}"),
                    frame: 3 * i as u32,
                    points: PointSource::Memory(points),
                    sensor_height_m: invs_perception::frame::DEFAULT_SENSOR_HEIGHT_M,
                    boxes,
                    ignore: Vec::new(),
                }
            })
            .collect()
    }

    fn fnv(h: u64, bits: u64) -> u64 {
        bits.to_le_bytes()
            .iter()
            .fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
    }

    /// Pins the numbers of a small FL run (weights, losses, norms) so that moving the local
    /// round into a library cannot change them: results.json depends on every bit. (Re-pinned
    /// when the tiny network's heading encoding became axial.)
    #[test]
    fn a_small_fl_run_gives_pinned_numbers() {
        let ncfg = NetworkConfig::tiny();
        let pretrained = Network::new(&ncfg, 3);
        let train = TrainConfig {
            batch_size: 2,
            ..TrainConfig::default()
        };
        let mut got = Vec::new();
        for (mu, expected) in [
            (0.0f32, 12809030997516432616u64),
            (0.01, 16551994041817193416),
        ] {
            let learning = LearningConfig {
                rounds: 2,
                local_epochs: 2,
                min_clients: 1,
                fedprox_mu: mu,
                lr: 3e-3,
                lr_final: 3e-4,
                ..LearningConfig::default()
            };
            let spec = FlSpec {
                name: "pin".into(),
                samples: Arc::new(vec![samples(0, 3), samples(1, 2)]),
                relabel: None,
                poison: None,
                aggregator: learning.aggregator(),
                validation: learning.validation(),
            };
            let ctx = FlContext {
                pretrained: &pretrained,
                network_config: &ncfg,
                train: &train,
                learning: &learning,
            };
            let out = run_fl(&spec, &ctx, &ProgressBar::hidden()).unwrap();
            let mut h = 0xcbf2_9ce4_8422_2325u64;
            for p in out.network.params() {
                for v in &p.data {
                    h = fnv(h, v.to_bits() as u64);
                }
            }
            for r in &out.rounds {
                assert_eq!(r.status, "aggregated");
                h = fnv(h, r.mean_loss.to_bits());
                h = fnv(h, r.global_delta_norm.to_bits() as u64);
                for &(c, n) in &r.accepted {
                    h = fnv(h, ((c as u64) << 32) | n.to_bits() as u64);
                }
            }
            got.push((mu, h, expected, format!("{:?}", out.rounds)));
        }
        assert!(
            got.iter().all(|g| g.1 == g.2),
            "(mu, got, expected, rounds): {got:#?}"
        );
    }

    /// Relabelling runs before every round but the first, on the current g (not w⁰), and the
    /// rounds train on what it returns: a relabeller that returns no boxes at all changes the
    /// outcome, and its quality figures land in the round summaries.
    #[test]
    fn relabelling_runs_on_g_before_every_later_round() {
        use std::sync::Mutex;
        let ncfg = NetworkConfig::tiny();
        let pretrained = Network::new(&ncfg, 3);
        let train = TrainConfig {
            batch_size: 2,
            ..TrainConfig::default()
        };
        let learning = LearningConfig {
            rounds: 3,
            local_epochs: 1,
            min_clients: 1,
            lr: 3e-3,
            lr_final: 3e-4,
            ..LearningConfig::default()
        };
        let ctx = FlContext {
            pretrained: &pretrained,
            network_config: &ncfg,
            train: &train,
            learning: &learning,
        };
        let first = Arc::new(vec![samples(0, 3), samples(1, 2)]);
        let seen: Arc<Mutex<Vec<f32>>> = Arc::default();
        let seen_in = Arc::clone(&seen);
        let relabel = move |g: &Network| {
            // The first parameter's first value tells the models apart.
            seen_in.lock().unwrap().push(g.params()[0].data[0]);
            let mut fresh = vec![samples(0, 3), samples(1, 2)];
            fresh.iter_mut().flatten().for_each(|s| s.boxes.clear());
            Ok((
                fresh,
                RoundLabels {
                    labels: 0,
                    ..RoundLabels::default()
                },
            ))
        };
        let spec = |relabel: Option<Relabeller>| FlSpec {
            name: "relabel".into(),
            samples: Arc::clone(&first),
            relabel,
            poison: None,
            aggregator: learning.aggregator(),
            validation: learning.validation(),
        };
        let plain = run_fl(&spec(None), &ctx, &ProgressBar::hidden()).unwrap();
        let relabelled = run_fl(
            &spec(Some(Relabeller(Arc::new(relabel)))),
            &ctx,
            &ProgressBar::hidden(),
        )
        .unwrap();
        let seen = seen.lock().unwrap().clone();
        assert_eq!(seen.len(), 2, "once before rounds 2 and 3");
        let w0 = pretrained.params()[0].data[0];
        assert!(
            seen.iter().all(|&v| v != w0),
            "relabelled with w0: {seen:?}"
        );
        assert_ne!(seen[0], seen[1], "the same g twice");
        assert!(relabelled.rounds[0].labels.is_none());
        assert!(relabelled.rounds[1..].iter().all(|r| r.labels.is_some()));
        assert!(plain.rounds.iter().all(|r| r.labels.is_none()));
        // Round 1 is the same; later rounds trained on other labels.
        assert_eq!(plain.rounds[0].mean_loss, relabelled.rounds[0].mean_loss);
        assert_ne!(plain.rounds[2].mean_loss, relabelled.rounds[2].mean_loss);
    }
}
