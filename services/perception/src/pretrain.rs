//! A pretraining run (what `invs-runtime train` does with its samples): epochs of
//! [`Trainer::train_epoch`] over the training set in the seeded order of `cfg.seed`, the
//! held-out AP after every epoch and a checkpoint after every epoch, so a run can resume where
//! it stopped. Progress goes to a [`FitObserver`]; the library prints nothing.

use crate::dataset::Sample;
use crate::decode::DecodeParams;
use crate::train::{EpochStats, EvalStats, StepStats, TrainError, Trainer};
use std::path::Path;
use std::time::Instant;

/// What one finished epoch did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochReport {
    /// 0-based index of the epoch just finished.
    pub epoch: u32,
    /// Epochs of the whole run.
    pub epochs: u32,
    pub stats: EpochStats,
    /// Training samples of the epoch.
    pub samples: usize,
    /// Time spent in the epoch's steps (not in evaluation or the checkpoint).
    pub train_s: f64,
    /// Held-out accuracy after the epoch (`None` without held-out samples).
    pub eval: Option<EvalStats>,
}

/// Sees a [`fit`] run as it goes. Every method has a default that does nothing.
pub trait FitObserver {
    /// The ground-truth sampling bank holds `objects` objects (called once, before the first
    /// epoch, when `augment.paste_objects` > 0).
    fn object_bank(&mut self, _objects: usize) {}
    /// Epoch `epoch` (0-based) of `epochs` starts; it takes `steps` optimiser steps.
    fn epoch_started(&mut self, _epoch: u32, _epochs: u32, _steps: u64) {}
    /// One optimiser step is done; `sums` covers the epoch's steps so far.
    fn step_done(&mut self, _step: &StepStats, _sums: &EpochStats) {}
    /// An epoch is done and checkpointed. An error stops the run with
    /// [`TrainError::Stopped`].
    fn epoch_done(&mut self, _report: &EpochReport) -> Result<(), String> {
        Ok(())
    }
}

/// A [`FitObserver`] that ignores everything.
impl FitObserver for () {}

/// Trains `trainer` until it has completed `trainer.cfg.epochs` epochs (a resumed trainer
/// continues at `trainer.state.epoch`), evaluating on `held` and writing `checkpoint` after
/// every epoch; with `augment.paste_objects` > 0 the training samples get objects pasted from a
/// bank of `train`'s long bodies ([`crate::paste::ObjectBank`]). Returns the last held-out evaluation.
pub fn fit(
    trainer: &mut Trainer,
    train: &[Sample],
    held: &[Sample],
    decode: DecodeParams,
    checkpoint: &Path,
    observer: &mut impl FitObserver,
) -> Result<Option<EvalStats>, TrainError> {
    let epochs = trainer.cfg.epochs;
    let seed = trainer.cfg.seed;
    let steps = trainer.steps_per_epoch(train.len());
    let mut last_eval = None;
    if let Some(objects) = trainer.paste_from(train)? {
        observer.object_bank(objects);
    }
    while trainer.state.epoch < epochs {
        let epoch = trainer.state.epoch;
        observer.epoch_started(epoch, epochs, steps);
        let t_epoch = Instant::now();
        let stats = trainer.train_epoch(train, seed, 0, |s, sums| observer.step_done(s, sums))?;
        let train_s = t_epoch.elapsed().as_secs_f64();
        trainer.state.epoch += 1;
        let eval = if held.is_empty() {
            None
        } else {
            Some(trainer.evaluate(held, decode)?)
        };
        trainer
            .save_checkpoint(checkpoint)
            .map_err(|e| TrainError::Checkpoint {
                path: checkpoint.display().to_string(),
                detail: e.to_string(),
            })?;
        observer
            .epoch_done(&EpochReport {
                epoch,
                epochs,
                stats,
                samples: train.len(),
                train_s,
                eval,
            })
            .map_err(TrainError::Stopped)?;
        last_eval = eval;
    }
    Ok(last_eval)
}
