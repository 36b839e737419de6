//! The FL client's local round (paper Alg. 2, client side), the one implementation that the
//! offline experiment and the live vehicle both run: load the global model g, anchor FedProx
//! at g, lay a one-cycle schedule peaking at the round's learning rate over the round's steps,
//! train E local epochs in the client's seeded epoch orders, and hand back w_k with n_k and the
//! mean loss. The trainer (its AdamW moments) persists from round to round.
//!
//! Every number here is part of the experiment's results: the epoch index of round r, epoch e
//! is `r·E + e` (it drives the augmentation draw), client k's epoch order is seeded with
//! `seed ^ ((k + 1) << 40)` and its sample i augments with id `(k << 32) | i`.

use crate::config::LearningConfig;
use crate::model::{GlobalModel, ModelError, ModelUpdate};
use crate::perception::{AdapterError, load_global, update_from_params};
use invs_perception::config::TrainConfig;
use invs_perception::dataset::Sample;
use invs_perception::optim::OneCycle;
use invs_perception::train::{StepStats, TrainError, Trainer};
use invs_perception::{Network, NetworkConfig};

/// Why a local round failed.
#[derive(Debug, thiserror::Error)]
pub enum LocalRoundError {
    #[error("the global model does not fit the detector: {0}")]
    Adapter(#[from] AdapterError),
    #[error("local training step: {0}")]
    Train(#[from] TrainError),
    #[error("building the update: {0}")]
    Model(#[from] ModelError),
}

/// What one local round produced.
#[derive(Debug, Clone)]
pub struct LocalUpdate {
    /// w_k, with n_k = the number of samples trained on.
    pub update: ModelUpdate,
    /// Optimiser steps taken.
    pub steps: u64,
    /// Mean training loss over the round's steps (0 without steps).
    pub mean_loss: f64,
    /// Objects in the round's ground-truth sampling bank (`None` without `paste_objects`).
    pub bank_objects: Option<usize>,
}

/// One FL client's trainer: its detector replica, AdamW state and round parameters.
pub struct LocalTrainer {
    client_id: u32,
    local_epochs: u32,
    fedprox_mu: f32,
    trainer: Trainer,
    /// The detector's layout; each round's g is loaded here, then into the trainer.
    scratch: Network,
}

impl std::fmt::Debug for LocalTrainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LocalTrainer")
            .field("client_id", &self.client_id)
            .field("local_epochs", &self.local_epochs)
            .field("fedprox_mu", &self.fedprox_mu)
            .finish_non_exhaustive()
    }
}

impl LocalTrainer {
    /// A client with id `client_id` (0-based vehicle index: it seeds the epoch orders and the
    /// augmentation). `network` gives the layout (its weights are replaced by g every round).
    /// Trains on one thread: clients already train in parallel with each other.
    pub fn new(
        client_id: u32,
        network: Network,
        network_config: &NetworkConfig,
        train: &TrainConfig,
        learning: &LearningConfig,
    ) -> Self {
        let mut tcfg = train.clone();
        tcfg.threads = 1;
        Self {
            client_id,
            local_epochs: learning.local_epochs.max(1),
            fedprox_mu: learning.fedprox_mu,
            trainer: Trainer::new(network_config, &tcfg, 1),
            scratch: network,
        }
    }

    /// Optimiser steps of one round on `n` samples.
    pub fn steps_per_round(&self, n: usize) -> u64 {
        self.trainer.steps_per_epoch(n) * self.local_epochs as u64
    }

    /// Round `round` of local training from `global` on `samples` with peak learning rate
    /// `lr`; `on_step` sees every optimiser step (progress, loss accounting).
    pub fn run_round(
        &mut self,
        global: &GlobalModel,
        round: u32,
        lr: f32,
        samples: &[Sample],
        mut on_step: impl FnMut(&StepStats),
    ) -> Result<LocalUpdate, LocalRoundError> {
        let k = self.client_id as u64;
        let n = samples.len();
        load_global(global, self.scratch.params_mut())?;
        let t = &mut self.trainer;
        t.load_weights_from(&self.scratch);
        t.set_proximal(self.fedprox_mu);
        let steps = t.steps_per_epoch(n) * self.local_epochs as u64;
        t.schedule = OneCycle {
            lr_max: lr,
            ..OneCycle::new(&t.cfg, steps)
        };
        t.state.step = 0;
        // Ground-truth sampling as in pretraining (`[detector.train.augment] paste_objects`),
        // the bank made of this client's own labels of this round: a body the labels hold
        // in a few frames (trucks) is seen in every sample, so E epochs teach it more.
        let bank_objects = t.paste_from(samples).map_err(TrainError::from)?;
        let order_seed = t.cfg.seed ^ ((k + 1) << 40);
        let (mut loss_sum, mut loss_n) = (0.0f64, 0u64);
        for e in 0..self.local_epochs {
            // The epoch drives the augmentation draw: different per round and epoch.
            t.state.epoch = round * self.local_epochs + e;
            t.train_epoch(samples, order_seed, k << 32, |s, _| {
                loss_sum += s.loss.total as f64;
                loss_n += 1;
                on_step(s);
            })?;
        }
        let update = update_from_params(
            self.client_id,
            round,
            n as u64,
            &global.manifest,
            t.network().params(),
        )?;
        Ok(LocalUpdate {
            update,
            steps: loss_n,
            mean_loss: if loss_n == 0 {
                0.0
            } else {
                loss_sum / loss_n as f64
            },
            bank_objects,
        })
    }
}
