//! The training loop: augmentation → forward → targets → loss → backward, gradients of the
//! samples of one batch computed on `threads` network replicas and averaged, then one AdamW
//! step (clipped, one-cycle LR). Checkpoints hold the weights, the AdamW moments and the
//! position in the schedule, so a resumed run continues exactly.
//! Not the `invs-runtime train` command, which runs this loop on a scenario's data.

use crate::augment::{self, GlobalAugment};
use crate::config::{AugmentConfig, TrainConfig};
use crate::dataset::{DatasetError, Sample};
use crate::decode::{DecodeParams, Decoder};
use crate::detector::{network_from_weights, save_network};
use crate::frame;
use crate::loss::{LossError, LossParts, LossWeights, detection_loss};
use crate::metrics::{HELD_OUT_IOU, RECALL_MIN_SCORE, eval_frames, r40, recall};
use crate::network::{Network, NetworkConfig};
use crate::optim::{AdamW, OneCycle, TrainableParam};
use crate::paste::ObjectBank;
use crate::targets::{TargetParams, Targets};
use crate::weights::{OPTIM_PREFIX, TensorRef, WeightsError, WeightsFile};
use invs_geometry::{Box3d, Detection};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// Growth of an ignored box's footprint (m): a cell of 0.8 m whose centre lies just outside
/// still holds the object's points.
const IGNORE_MARGIN_M: f32 = 0.4;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error(transparent)]
    Loss(#[from] LossError),
    #[error(transparent)]
    Weights(#[from] WeightsError),
    #[error("checkpoint {path}: {detail}")]
    Checkpoint { path: String, detail: String },
    /// A progress observer asked to stop (e.g. it could not write its log).
    #[error("{0}")]
    Stopped(String),
}

/// Where a run stands; stored in checkpoints as the `train_state` metadata entry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Epochs completed.
    pub epoch: u32,
    /// Optimiser steps taken.
    pub step: u64,
    /// Steps the schedule was laid out for.
    pub total_steps: u64,
}

/// Mean loss over the samples of one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StepStats {
    pub loss: LossParts,
    pub grad_norm: f32,
    pub lr: f32,
}

/// Sums over the steps of one epoch (f64, in step order).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EpochStats {
    pub steps: u64,
    pub loss_sum: f64,
    pub heatmap_sum: f64,
    pub box_l1_sum: f64,
    pub iou_sum: f64,
}

impl EpochStats {
    /// Mean total loss per step (0 without steps).
    pub fn mean_loss(&self) -> f64 {
        self.loss_sum / self.steps.max(1) as f64
    }

    pub fn mean_heatmap(&self) -> f64 {
        self.heatmap_sum / self.steps.max(1) as f64
    }

    pub fn mean_box_l1(&self) -> f64 {
        self.box_l1_sum / self.steps.max(1) as f64
    }

    /// Mean IoU-quality cross-entropy (0 for a network without the IoU head).
    pub fn mean_iou(&self) -> f64 {
        self.iou_sum / self.steps.max(1) as f64
    }
}

/// Held-out accuracy.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct EvalStats {
    pub frames: usize,
    pub truth: usize,
    pub ap_bev_r40: f32,
    pub ap_3d_r40: f32,
    /// Recall at BEV IoU 0.7 of detections scoring ≥ 0.3.
    pub recall_bev: f32,
}

/// One replica's buffers.
struct Worker {
    net: Network,
    points: Vec<[f32; 4]>,
    boxes: Vec<Box3d>,
    ignore: Vec<Box3d>,
    targets: Targets,
    d_head: Vec<f32>,
    loss: LossParts,
    samples: u32,
    error: Option<TrainError>,
}

impl Worker {
    fn new(net: Network) -> Self {
        Self {
            net,
            points: Vec::new(),
            boxes: Vec::new(),
            ignore: Vec::new(),
            targets: Targets::default(),
            d_head: Vec::new(),
            loss: LossParts::default(),
            samples: 0,
            error: None,
        }
    }

    /// Forward + loss + backward of one sample; gradients accumulate in the replica.
    fn accumulate(
        &mut self,
        s: &Sample,
        paste: Option<(&ObjectBank, [u64; 2], u32)>,
        object_scale: Option<(&AugmentConfig, u64, u32, u64)>,
        aug: GlobalAugment,
        tp: &TargetParams,
        weights: LossWeights,
    ) -> Result<(), TrainError> {
        // Into the network's frame first (crate::frame): the bank's objects are kept there.
        let dz = frame::z_shift_m(s.sensor_height_m, self.net.sensor_height_m());
        s.points_into(&mut self.points)?;
        frame::shift_points(&mut self.points, dz);
        self.boxes.clear();
        self.boxes.extend_from_slice(&s.boxes);
        frame::shift_boxes(&mut self.boxes, dz);
        if let Some((bank, [seed, id], epoch)) = paste {
            bank.paste(seed, epoch, id, &mut self.points, &mut self.boxes);
        }
        if let Some((cfg, seed, epoch, id)) = object_scale {
            augment::scale_objects(cfg, seed, epoch, id, &mut self.points, &mut self.boxes);
        }
        self.ignore.clear();
        self.ignore.extend_from_slice(&s.ignore);
        frame::shift_boxes(&mut self.ignore, dz);
        aug.apply_points(&mut self.points);
        aug.apply_boxes(&mut self.boxes);
        aug.apply_boxes(&mut self.ignore);
        let head = self.net.forward(&self.points);
        let grid = head.grid();
        self.targets.build(&grid, head.cells, &self.boxes, tp);
        self.targets
            .ignore_boxes(&grid, head.cells, &self.ignore, IGNORE_MARGIN_M);
        self.d_head.resize(head.values.len(), 0.0);
        let l = detection_loss(
            head.values,
            head.channels,
            &self.targets,
            &grid,
            weights,
            &mut self.d_head,
        )?;
        self.net.backward(&self.d_head);
        self.loss.heatmap += l.heatmap;
        self.loss.box_l1 += l.box_l1;
        self.loss.iou += l.iou;
        self.loss.total += l.total;
        self.loss.positives += l.positives;
        self.samples += 1;
        Ok(())
    }
}

/// Trainer over `threads` network replicas (replica 0 holds the master weights).
pub struct Trainer {
    workers: Vec<Worker>,
    pub network_config: NetworkConfig,
    pub cfg: TrainConfig,
    pub opt: AdamW,
    pub schedule: OneCycle,
    pub state: TrainState,
    pub target_params: TargetParams,
    /// Ground-truth sampling ([`Trainer::paste_from`], [`Trainer::set_object_bank`]).
    object_bank: Option<std::sync::Arc<ObjectBank>>,
    /// FedProx: `(μ, anchor weights per parameter)`; each step adds μ(w − anchor) to the
    /// averaged gradient before the optimiser update. `None` = plain local training.
    proximal: Option<(f32, Vec<Vec<f32>>)>,
}

impl std::fmt::Debug for Trainer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("state", &self.state)
            .finish()
    }
}

impl Trainer {
    /// A fresh run laid out for `total_steps` optimiser steps.
    pub fn new(network_config: &NetworkConfig, cfg: &TrainConfig, total_steps: u64) -> Self {
        let master = Network::new(network_config, cfg.seed);
        Self::from_network(master, network_config, cfg, total_steps)
    }

    fn from_network(
        master: Network,
        network_config: &NetworkConfig,
        cfg: &TrainConfig,
        total_steps: u64,
    ) -> Self {
        let opt = AdamW::new(cfg, master.params());
        let height = master.sensor_height_m();
        let mut workers = vec![Worker::new(master)];
        for _ in 1..cfg.threads.max(1) {
            let mut net = Network::new(network_config, cfg.seed);
            copy_values(workers[0].net.params(), net.params_mut());
            net.set_sensor_height_m(height);
            workers.push(Worker::new(net));
        }
        Self {
            workers,
            network_config: network_config.clone(),
            cfg: cfg.clone(),
            opt,
            schedule: OneCycle::new(cfg, total_steps),
            state: TrainState {
                epoch: 0,
                step: 0,
                total_steps,
            },
            target_params: TargetParams {
                gaussian_overlap: cfg.gaussian_overlap,
                min_radius_cells: cfg.min_radius_cells,
                max_assign_distance_cells: cfg.max_assign_distance_cells,
            },
            proximal: None,
            object_bank: None,
        }
    }

    /// From now on every training sample gets objects pasted from `bank` (before the global
    /// augmentation); `None` stops it.
    pub fn set_object_bank(&mut self, bank: Option<ObjectBank>) {
        self.object_bank = bank.filter(|b| !b.is_empty()).map(std::sync::Arc::new);
    }

    /// Ground-truth sampling as `[detector.train.augment]` asks (`paste_objects` > 0, augmentation
    /// on): a bank of `samples`' long bodies, in this trainer's network frame, pasted from now
    /// on. Returns the bank's size, or `None` (and changes nothing) when the config asks for none.
    pub fn paste_from<'a>(
        &mut self,
        samples: impl IntoIterator<Item = &'a Sample>,
    ) -> Result<Option<usize>, DatasetError> {
        let aug = &self.cfg.augment;
        if !aug.enabled || aug.paste_objects == 0 {
            return Ok(None);
        }
        let bank = ObjectBank::build(samples, aug, self.network().sensor_height_m())?;
        let n = bank.len();
        self.set_object_bank(Some(bank));
        Ok(Some(n))
    }

    /// FedProx local training: from now on every step pulls the weights towards the current
    /// master weights (the round's global model, loaded just before) with strength `mu`;
    /// `mu = 0` turns it off. Reuses the anchor buffers from round to round.
    pub fn set_proximal(&mut self, mu: f32) {
        if mu == 0.0 {
            self.proximal = None;
            return;
        }
        let mut anchor = self.proximal.take().map(|(_, a)| a).unwrap_or_default();
        anchor.resize(self.workers[0].net.params().len(), Vec::new());
        for (a, p) in anchor.iter_mut().zip(self.workers[0].net.params()) {
            a.clear();
            a.extend_from_slice(&p.data);
        }
        self.proximal = Some((mu, anchor));
    }

    /// Trains in the frame of a sensor `h` metres above the road ([`crate::frame`]): before
    /// training from scratch, the training data's sensor height. Samples from other heights
    /// are moved into it.
    pub fn set_sensor_height_m(&mut self, h: f32) {
        for w in &mut self.workers {
            w.net.set_sensor_height_m(h);
        }
    }

    /// The master network (for detection or saving).
    pub fn network(&self) -> &Network {
        &self.workers[0].net
    }

    /// Sets every replica's weights to `net`'s (same layout).
    pub fn load_weights_from(&mut self, net: &Network) {
        for w in &mut self.workers {
            w.net.copy_weights_from(net);
        }
    }

    /// One optimiser step on `batch`; `ids[i]` seeds the augmentation of `batch[i]`.
    pub fn step(&mut self, batch: &[&Sample], ids: &[u64]) -> Result<StepStats, TrainError> {
        assert_eq!(batch.len(), ids.len());
        let aug_cfg = self.cfg.augment.clone();
        let (seed, epoch) = (self.cfg.seed, self.state.epoch);
        let tp = self.target_params;
        let weights = LossWeights {
            box_weight: self.cfg.box_weight,
            iou_weight: self.cfg.iou_weight,
        };
        let nw = self.workers.len();
        for w in &mut self.workers {
            w.net.zero_grad();
            w.loss = LossParts::default();
            w.samples = 0;
            w.error = None;
        }
        let bank = self.object_bank.as_deref();
        let run = |wi: usize, w: &mut Worker| {
            for i in (wi..batch.len()).step_by(nw) {
                let aug = GlobalAugment::draw(&aug_cfg, seed, epoch, ids[i]);
                let paste = bank.map(|b| (b, [seed, ids[i]], epoch));
                let scale = Some((&aug_cfg, seed, epoch, ids[i]));
                if let Err(e) = w.accumulate(batch[i], paste, scale, aug, &tp, weights) {
                    w.error = Some(e);
                    return;
                }
            }
        };
        let (first, rest) = self.workers.split_at_mut(1);
        if rest.is_empty() || batch.len() == 1 {
            run(0, &mut first[0]);
        } else {
            std::thread::scope(|sc| {
                for (k, w) in rest.iter_mut().enumerate() {
                    sc.spawn(move || run(k + 1, w));
                }
                run(0, &mut first[0]);
            });
        }
        for w in &mut self.workers {
            if let Some(e) = w.error.take() {
                return Err(e);
            }
        }
        // Average gradients into the master replica.
        let n = batch.len().max(1) as f32;
        let (master, others) = self.workers.split_at_mut(1);
        let mut loss = master[0].loss;
        for w in others.iter() {
            for (pm, pw) in master[0].net.params_mut().iter_mut().zip(w.net.params()) {
                for (g, h) in pm.grad.iter_mut().zip(&pw.grad) {
                    *g += *h;
                }
            }
            loss.heatmap += w.loss.heatmap;
            loss.box_l1 += w.loss.box_l1;
            loss.iou += w.loss.iou;
            loss.total += w.loss.total;
            loss.positives += w.loss.positives;
        }
        for p in master[0].net.params_mut() {
            for g in &mut p.grad {
                *g /= n;
            }
        }
        if let Some((mu, anchor)) = &self.proximal {
            for (p, a) in master[0].net.params_mut().iter_mut().zip(anchor) {
                for ((g, w), w0) in p.grad.iter_mut().zip(&p.data).zip(a) {
                    *g += mu * (w - w0);
                }
            }
        }
        let lr = self.schedule.lr(self.state.step);
        let info = self.opt.update(master[0].net.params_mut(), lr);
        for w in others.iter_mut() {
            copy_values(master[0].net.params(), w.net.params_mut());
        }
        self.state.step += 1;
        Ok(StepStats {
            loss: LossParts {
                heatmap: loss.heatmap / n,
                box_l1: loss.box_l1 / n,
                iou: loss.iou / n,
                total: loss.total / n,
                positives: loss.positives,
            },
            grad_norm: info.grad_norm,
            lr,
        })
    }

    /// One epoch over `samples`: the seeded order of epoch `state.epoch` ([`epoch_order`] with
    /// `order_seed`), batches of `cfg.batch_size` in that order, one [`Trainer::step`] each;
    /// sample i's augmentation id is `id_base | i`. `on_step` sees every step and the sums so
    /// far. Does not advance `state.epoch` (callers number epochs their own way).
    pub fn train_epoch(
        &mut self,
        samples: &[Sample],
        order_seed: u64,
        id_base: u64,
        mut on_step: impl FnMut(&StepStats, &EpochStats),
    ) -> Result<EpochStats, TrainError> {
        let batch = self.cfg.batch_size.max(1) as usize;
        let order = epoch_order(samples.len(), order_seed, self.state.epoch);
        let mut sums = EpochStats::default();
        for chunk in order.chunks(batch) {
            let refs: Vec<&Sample> = chunk.iter().map(|&i| &samples[i]).collect();
            let ids: Vec<u64> = chunk.iter().map(|&i| id_base | i as u64).collect();
            let s = self.step(&refs, &ids)?;
            sums.loss_sum += s.loss.total as f64;
            sums.heatmap_sum += s.loss.heatmap as f64;
            sums.box_l1_sum += s.loss.box_l1 as f64;
            sums.iou_sum += s.loss.iou as f64;
            sums.steps += 1;
            on_step(&s, &sums);
        }
        Ok(sums)
    }

    /// Optimiser steps of one epoch over `n` samples.
    pub fn steps_per_epoch(&self, n: usize) -> u64 {
        n.div_ceil(self.cfg.batch_size.max(1) as usize) as u64
    }

    /// Detections of the master network on `samples` (no augmentation), split over the replicas.
    pub fn detect_all(
        &mut self,
        samples: &[Sample],
        decode: DecodeParams,
    ) -> Result<Vec<Vec<Detection>>, TrainError> {
        let nw = self.workers.len();
        let mut results: Vec<Vec<Detection>> = vec![Vec::new(); samples.len()];
        let mut chunks: Vec<Vec<(usize, &mut Vec<Detection>)>> =
            (0..nw).map(|_| Vec::new()).collect();
        for (i, r) in results.iter_mut().enumerate() {
            chunks[i % nw].push((i, r));
        }
        let errors: Vec<Option<TrainError>> = std::thread::scope(|sc| {
            let handles: Vec<_> = self
                .workers
                .iter_mut()
                .zip(chunks)
                .map(|(w, chunk)| {
                    sc.spawn(move || {
                        let mut dec = Decoder::new(decode);
                        for (i, out) in chunk {
                            if let Err(e) = samples[i].points_into(&mut w.points) {
                                return Some(TrainError::from(e));
                            }
                            let dz = frame::z_shift_m(
                                samples[i].sensor_height_m,
                                w.net.sensor_height_m(),
                            );
                            frame::shift_points(&mut w.points, dz);
                            let head = w.net.forward(&w.points);
                            let grid = head.grid();
                            // Shapes come from the network itself; a mismatch is a bug there.
                            if let Err(e) =
                                dec.decode(&grid, head.cells, head.values, head.channels, out)
                            {
                                return Some(TrainError::Checkpoint {
                                    path: String::new(),
                                    detail: format!("decode failed: {e}"),
                                });
                            }
                            // Back in the sample's frame, where its boxes are.
                            frame::shift_detections(out, -dz);
                        }
                        None
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().ok().flatten())
                .collect()
        });
        if let Some(e) = errors.into_iter().flatten().next() {
            return Err(e);
        }
        Ok(results)
    }

    /// AP_BEV / AP_3D (R40, IoU 0.7) and recall of the master network on `samples`.
    pub fn evaluate(
        &mut self,
        samples: &[Sample],
        decode: DecodeParams,
    ) -> Result<EvalStats, TrainError> {
        let dets = self.detect_all(samples, decode)?;
        Ok(eval_stats(samples, dets))
    }

    /// Writes a checkpoint: weights, AdamW moments (`optim.m.*`, `optim.v.*`), `train_state`.
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), TrainError> {
        let net = self.network();
        let names: Vec<(String, String)> = net
            .params()
            .iter()
            .map(|p| {
                (
                    format!("{OPTIM_PREFIX}m.{}", p.name()),
                    format!("{OPTIM_PREFIX}v.{}", p.name()),
                )
            })
            .collect();
        let mut extra = Vec::with_capacity(2 * names.len());
        for (k, p) in net.params().iter().enumerate() {
            extra.push(TensorRef {
                name: &names[k].0,
                shape: p.shape(),
                data: &self.opt.m[k],
            });
            extra.push(TensorRef {
                name: &names[k].1,
                shape: p.shape(),
                data: &self.opt.v[k],
            });
        }
        let state = serde_json::to_string(&self.state).unwrap_or_default();
        let meta = HashMap::from([
            ("train_state".to_string(), state),
            ("adam_step".to_string(), self.opt.step.to_string()),
        ]);
        Ok(save_network(path, net, &self.network_config, &extra, meta)?)
    }

    /// Continues a run from a checkpoint written by [`Trainer::save_checkpoint`].
    pub fn resume(path: &Path, cfg: &TrainConfig) -> Result<Self, TrainError> {
        let file = WeightsFile::read(path)?;
        let (net, network_config) = network_from_weights(&file)?;
        let bad = |detail: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            detail,
        };
        let state: TrainState = serde_json::from_str(file.meta("train_state")?)
            .map_err(|e| bad(format!("train_state: {e}")))?;
        let adam_step: u64 = file
            .meta("adam_step")?
            .parse()
            .map_err(|e| bad(format!("adam_step: {e}")))?;
        let mut t = Self::from_network(net, &network_config, cfg, state.total_steps);
        t.state = state;
        t.opt.step = adam_step;
        for (k, p) in t.workers[0].net.params().iter().enumerate() {
            let (_, m) = file.expect(&format!("{OPTIM_PREFIX}m.{}", p.name()), p.shape())?;
            let (_, v) = file.expect(&format!("{OPTIM_PREFIX}v.{}", p.name()), p.shape())?;
            t.opt.m[k].copy_from_slice(m);
            t.opt.v[k].copy_from_slice(v);
        }
        Ok(t)
    }
}

/// AP and recall of `dets` (one list per sample) against the samples' boxes.
pub fn eval_stats(samples: &[Sample], dets: Vec<Vec<Detection>>) -> EvalStats {
    use invs_eval::IouKind::{Bev, ThreeD};
    let frames = eval_frames(samples, dets);
    EvalStats {
        frames: frames.len(),
        truth: frames.iter().map(|f| f.gt.len()).sum(),
        ap_bev_r40: r40(&frames, Bev, HELD_OUT_IOU),
        ap_3d_r40: r40(&frames, ThreeD, HELD_OUT_IOU),
        recall_bev: recall(&frames, Bev, HELD_OUT_IOU, RECALL_MIN_SCORE),
    }
}

fn copy_values<P: TrainableParam, Q: TrainableParam>(from: &[P], to: &mut [Q]) {
    for (a, b) in from.iter().zip(to.iter_mut()) {
        b.value_and_grad().0.copy_from_slice(a.value());
    }
}

/// Splits samples into (train, held-out): frames in every `every`-th block of 50 frames are
/// held out, so held-out frames are not 50 ms neighbours of training frames.
pub fn split_held_out(samples: Vec<Sample>, every: u32) -> (Vec<Sample>, Vec<Sample>) {
    samples
        .into_iter()
        .partition(|s| (s.frame / 50) % every.max(2) != every.max(2) - 1)
}

/// The seeded sample order of one epoch.
pub fn epoch_order(n: usize, seed: u64, epoch: u32) -> Vec<usize> {
    use rand::SeedableRng;
    use rand::seq::SliceRandom;
    let mut order: Vec<usize> = (0..n).collect();
    let mut rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_0000_0000 ^ ((epoch as u64) << 8));
    order.shuffle(&mut rng);
    order
}
