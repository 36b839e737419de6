//! `invs-runtime train`: trains the detector on the scenario's data (generated in-process from
//! the simulator, or read from an export with `--data`), prints loss and held-out AP per epoch,
//! checkpoints every epoch and can resume.
//! The command only; the training loop itself is invs-perception's `train`.

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use invs_experiment::data::simulated_samples;
use invs_perception::config::TrainConfig;
use invs_perception::dataset::{Sample, read_export};
use invs_perception::decode::DecodeParams;
use invs_perception::detector::network_from_weights;
use invs_perception::pretrain::{EpochReport, FitObserver, fit};
use invs_perception::train::{EpochStats, StepStats, Trainer, split_held_out};
use invs_perception::weights::WeightsFile;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the trained weights go (safetensors). A checkpoint is kept next to it
    /// (`<out>.ckpt.safetensors`, weights + optimiser state), updated every epoch.
    #[arg(long, required_unless_present = "eval_only")]
    pub out: Option<PathBuf>,
    /// Read the data from a simulator/KITTI export instead of generating it.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Number of epochs (overrides `detector.train.epochs`).
    #[arg(long)]
    pub epochs: Option<u32>,
    /// Continue from a checkpoint written by an earlier run.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Use only frames FIRST-LAST (inclusive) of the scenario or export.
    #[arg(long, value_parser = parse_range)]
    pub frames: Option<(u32, u32)>,
    /// Use every N-th frame (overrides `detector.train.frame_stride`).
    #[arg(long)]
    pub frame_stride: Option<u32>,
    /// Worker threads (overrides `detector.train.threads`).
    #[arg(long)]
    pub threads: Option<u32>,
    /// Do not train: evaluate WEIGHTS on all selected frames and print AP.
    #[arg(long, value_name = "WEIGHTS")]
    pub eval_only: Option<PathBuf>,
    /// With --eval-only: also print per body type the heading and size errors of the
    /// detection nearest each truth box, and why the missed boxes were missed (below the score,
    /// off-centre, nothing near) with their own points.
    #[arg(long, requires = "eval_only")]
    pub errors: bool,
    /// Also write per-epoch statistics as JSON lines here.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// With --data: the LiDAR's height above the road, metres, overriding what the data
    /// declare (a simulator export's `sensor.json`, a KITTI calibration).
    #[arg(long, value_name = "M", requires = "data")]
    pub sensor_height: Option<f64>,
    /// Fine-tune: start from these weights (their layout and their frame) instead of a fresh
    /// network; the schedule is `[detector.train]`'s.
    #[arg(long, value_name = "WEIGHTS", conflicts_with = "resume")]
    pub init: Option<PathBuf>,
}

fn parse_range(s: &str) -> Result<(u32, u32), String> {
    let (a, b) = s
        .split_once(['-', ':'])
        .ok_or_else(|| format!("`{s}`: expected FIRST-LAST, e.g. 510-1009"))?;
    let a: u32 = a.trim().parse().map_err(|e| format!("`{a}`: {e}"))?;
    let b: u32 = b.trim().parse().map_err(|e| format!("`{b}`: {e}"))?;
    if a > b {
        return Err(format!("`{s}`: FIRST is after LAST"));
    }
    Ok((a, b))
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, cfg_path) = super::load_config(config)?;
    let det = &cfg.detector;
    let mut tcfg = det.train.clone();
    if let Some(e) = args.epochs {
        tcfg.epochs = e;
    }
    if let Some(s) = args.frame_stride {
        tcfg.frame_stride = s.max(1);
    }
    if let Some(t) = args.threads {
        tcfg.threads = t.max(1);
    }
    let decode = DecodeParams::from_config(det);
    let samples = load_samples(&cfg, &cfg_path, &args, &tcfg)?;
    if let Some(w) = &args.eval_only {
        return eval_only(w, &tcfg, &samples, decode, args.errors);
    }

    let out = args.out.clone().context("--out is required")?;
    let ckpt = checkpoint_path(&out);
    let (train, held) = split_held_out(samples, tcfg.held_out_every);
    if train.is_empty() {
        bail!("every selected frame is held out; select more frames");
    }
    let batch = tcfg.batch_size.max(1) as usize;
    let steps_per_epoch = train.len().div_ceil(batch) as u64;
    let mut trainer = match &args.resume {
        Some(p) => {
            let t = Trainer::resume(p, &tcfg)
                .with_context(|| format!("resuming from {}", p.display()))?;
            println!(
                "resumed {} at epoch {}, step {}",
                p.display(),
                t.state.epoch,
                t.state.step
            );
            t
        }
        None => {
            let steps = steps_per_epoch * tcfg.epochs as u64;
            match &args.init {
                Some(w) => {
                    let file = WeightsFile::read(w)?;
                    let (net, ncfg) = network_from_weights(&file)
                        .with_context(|| format!("loading --init {}", w.display()))?;
                    let mut t = Trainer::new(&ncfg, &tcfg, steps);
                    t.load_weights_from(&net);
                    t
                }
                None => {
                    let mut t = Trainer::new(&det.network, &tcfg, steps);
                    // A fresh network learns in its data's frame (invs_perception::frame).
                    t.set_sensor_height_m(train[0].sensor_height_m);
                    t
                }
            }
        }
    };
    println!(
        "frame: the network sees a sensor {:.3} m above the road; the data's sensor is {:.3} m",
        trainer.network().sensor_height_m(),
        train[0].sensor_height_m
    );
    println!(
        "train: {} samples, held out: {} samples; {} epochs x {} steps (batch {}, {} threads); {} parameters",
        train.len(),
        held.len(),
        tcfg.epochs,
        steps_per_epoch,
        batch,
        tcfg.threads,
        trainer.network().num_parameters()
    );
    let log = match &args.log {
        Some(p) => {
            Some(std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?)
        }
        None => None,
    };
    let t_run = Instant::now();
    let mut progress = Progress {
        bar: None,
        log,
        iou_head: trainer.network_config.iou_head,
    };
    let last_eval = fit(&mut trainer, &train, &held, decode, &ckpt, &mut progress)?;
    invs_perception::detector::save_network(
        &out,
        trainer.network(),
        &trainer.network_config,
        &[],
        std::collections::HashMap::from([(
            "trained_on".to_string(),
            format!(
                "{} ({} samples, {} epochs)",
                args.data
                    .as_ref()
                    .map_or_else(|| cfg.scenario.name.clone(), |d| d.display().to_string()),
                train.len(),
                tcfg.epochs
            ),
        )]),
    )
    .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "wrote {} ({:.0} s of training){}",
        out.display(),
        t_run.elapsed().as_secs_f64(),
        last_eval.map_or(String::new(), |e| format!(
            "; held-out AP_BEV@0.7 {:.4}, AP_3D@0.7 {:.4}",
            e.ap_bev_r40, e.ap_3d_r40
        ))
    );
    Ok(())
}

/// The selected frames, generated from the scenario or read from `--data`.
fn load_samples(
    cfg: &invs_scenario::Config,
    cfg_path: &Path,
    args: &Args,
    tcfg: &TrainConfig,
) -> anyhow::Result<Vec<Sample>> {
    let min_points = cfg.detector.min_points;
    let range = args.frames.map(|(a, b)| a..=b);
    let t_data = Instant::now();
    let samples = match &args.data {
        Some(dir) => read_export(
            dir,
            min_points,
            tcfg.frame_stride,
            range,
            args.sensor_height
                .map(invs_perception::frame::check_sensor_height_m)
                .transpose()
                .map_err(|e| anyhow::anyhow!("--sensor-height: {e}"))?,
        )
        .with_context(|| format!("reading training data from {}", dir.display()))?,
        None => {
            let pb = ProgressBar::new(0);
            pb.set_style(
                ProgressStyle::with_template(
                    "simulating [{bar:30}] {pos}/{len} frames ({elapsed}<{eta})",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            let s = simulated_samples(cfg, min_points, tcfg.frame_stride, range, |_, last| {
                pb.set_length(last as u64 + 1);
                pb.inc(1);
            })
            .context("building the simulated world")?;
            pb.finish_and_clear();
            s
        }
    };
    if samples.is_empty() {
        bail!("no frames selected (check --frames / --frame-stride / --data)");
    }
    let n_boxes: usize = samples.iter().map(|s| s.boxes.len()).sum();
    println!(
        "data: {} samples, {} boxes with >= {} points ({}, {:.1} s)",
        samples.len(),
        n_boxes,
        min_points,
        args.data.as_ref().map_or_else(
            || format!("generated from {}", cfg_path.display()),
            |d| d.display().to_string()
        ),
        t_data.elapsed().as_secs_f32()
    );
    Ok(samples)
}

/// `--eval-only WEIGHTS`: AP of the weights on all selected frames.
fn eval_only(
    w: &Path,
    tcfg: &TrainConfig,
    samples: &[Sample],
    decode: DecodeParams,
    errors: bool,
) -> anyhow::Result<()> {
    let file = WeightsFile::read(w)?;
    let (net, ncfg) = network_from_weights(&file)?;
    let mut t = Trainer::new(&ncfg, tcfg, 1);
    t.load_weights_from(&net);
    let t0 = Instant::now();
    // One detection pass serves the AP and the error table.
    let dets = t.detect_all(samples, decode)?;
    let dets_for_errors = errors.then(|| dets.clone());
    let s = invs_perception::train::eval_stats(samples, dets);
    println!(
        "eval {}: {} frames, {} objects: AP_BEV@0.7(R40) {:.4}  AP_3D@0.7(R40) {:.4}  recall_BEV@0.7 {:.4}  ({:.1} s)",
        w.display(),
        s.frames,
        s.truth,
        s.ap_bev_r40,
        s.ap_3d_r40,
        s.recall_bev,
        t0.elapsed().as_secs_f32()
    );
    if let Some(dets) = dets_for_errors {
        super::detector_errors::print(samples, &dets, invs_perception::metrics::RECALL_MIN_SCORE)
            .context("reading the evaluation clouds for the error table")?;
    }
    Ok(())
}

/// The terminal side of a run: a progress bar per epoch, one line per epoch, the JSON log.
struct Progress {
    bar: Option<ProgressBar>,
    log: Option<std::fs::File>,
    /// The network has the IoU-quality channel (its loss term is printed and logged).
    iou_head: bool,
}

impl FitObserver for Progress {
    fn object_bank(&mut self, objects: usize) {
        println!("ground-truth sampling: {objects} long bodies in the bank");
    }

    fn epoch_started(&mut self, epoch: u32, epochs: u32, steps: u64) {
        let pb = ProgressBar::new(steps);
        pb.set_style(
            ProgressStyle::with_template(
                "epoch {prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed}<{eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        pb.set_prefix(format!("{}/{}", epoch + 1, epochs));
        self.bar = Some(pb);
    }

    fn step_done(&mut self, step: &StepStats, sums: &EpochStats) {
        if let Some(pb) = &self.bar {
            pb.set_message(format!("loss {:.3} lr {:.2e}", sums.mean_loss(), step.lr));
            pb.inc(1);
        }
    }

    fn epoch_done(&mut self, r: &EpochReport) -> Result<(), String> {
        if let Some(pb) = self.bar.take() {
            pb.finish_and_clear();
        }
        let s = &r.stats;
        let (loss, hm, box_l1) = (s.mean_loss(), s.mean_heatmap(), s.mean_box_l1());
        let iou = self.iou_head.then(|| s.mean_iou());
        let iou_part = iou.map_or(String::new(), |v| format!(", IoU {v:.4}"));
        match &r.eval {
            Some(e) => println!(
                "epoch {}/{}: loss {loss:.4} (heatmap {hm:.4}, box L1 {box_l1:.4}{iou_part}); held-out AP_BEV@0.7 {:.4} AP_3D@0.7 {:.4} recall {:.4}; {:.0} s ({:.1} ms/sample)",
                r.epoch + 1,
                r.epochs,
                e.ap_bev_r40,
                e.ap_3d_r40,
                e.recall_bev,
                r.train_s,
                1e3 * r.train_s / r.samples.max(1) as f64
            ),
            None => println!(
                "epoch {}/{}: loss {loss:.4} (heatmap {hm:.4}, box L1 {box_l1:.4}{iou_part}); {:.0} s",
                r.epoch + 1,
                r.epochs,
                r.train_s
            ),
        }
        if let Some(f) = self.log.as_mut() {
            use std::io::Write;
            let line = serde_json::json!({
                "epoch": r.epoch + 1, "loss": loss, "heatmap": hm, "box_l1": box_l1,
                "iou": iou, "train_s": r.train_s, "eval": r.eval,
            });
            writeln!(f, "{line}").map_err(|e| format!("writing the log: {e}"))?;
        }
        Ok(())
    }
}

/// `<out>.ckpt.safetensors` next to the output.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    let mut s = out.with_extension("").into_os_string();
    s.push(".ckpt.safetensors");
    PathBuf::from(s)
}
