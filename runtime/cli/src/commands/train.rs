//! `invs-runtime train`: trains the detector on the scenario's data (generated in-process from
//! the simulator, or read from an export with `--data`), prints loss and held-out AP per epoch,
//! checkpoints every epoch and can resume.

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use invs_perception::dataset::{PointSource, Sample, read_export};
use invs_perception::decode::DecodeParams;
use invs_perception::detector::network_from_weights;
use invs_perception::train::{EvalStats, Trainer, epoch_order, split_held_out};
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
    /// Also write per-epoch statistics as JSON lines here.
    #[arg(long)]
    pub log: Option<PathBuf>,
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
    let range = args.frames.map(|(a, b)| a..=b);

    let t_data = Instant::now();
    let samples = match &args.data {
        Some(dir) => read_export(dir, det.min_points, tcfg.frame_stride, range.clone())
            .with_context(|| format!("reading training data from {}", dir.display()))?,
        None => generate(&cfg, det.min_points, tcfg.frame_stride, range.clone())?,
    };
    if samples.is_empty() {
        bail!("no frames selected (check --frames / --frame-stride / --data)");
    }
    let n_boxes: usize = samples.iter().map(|s| s.boxes.len()).sum();
    println!(
        "data: {} samples, {} boxes with >= {} points ({}, {:.1} s)",
        samples.len(),
        n_boxes,
        det.min_points,
        args.data.as_ref().map_or_else(
            || format!("generated from {}", cfg_path.display()),
            |d| d.display().to_string()
        ),
        t_data.elapsed().as_secs_f32()
    );

    if let Some(w) = &args.eval_only {
        let file = WeightsFile::read(w)?;
        let (net, ncfg) = network_from_weights(&file)?;
        let mut t = Trainer::new(&ncfg, &tcfg, 1);
        t.load_weights_from(&net);
        let t0 = Instant::now();
        let s = t.evaluate(&samples, decode)?;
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
        return Ok(());
    }

    let out = args.out.clone().context("--out is required")?;
    let ckpt = checkpoint_path(&out);
    let (train, held) = split_held_out(samples, tcfg.held_out_every);
    if train.is_empty() {
        bail!("every selected frame is held out; select more frames");
    }
    let batch = tcfg.batch_size.max(1) as usize;
    let steps_per_epoch = train.len().div_ceil(batch) as u64;
    let total_steps = steps_per_epoch * tcfg.epochs as u64;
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
        None => Trainer::new(&det.network, &tcfg, total_steps),
    };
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
    let mut log = match &args.log {
        Some(p) => {
            Some(std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?)
        }
        None => None,
    };
    let t_run = Instant::now();
    let mut last_eval: Option<EvalStats> = None;
    while trainer.state.epoch < tcfg.epochs {
        let epoch = trainer.state.epoch;
        let order = epoch_order(train.len(), tcfg.seed, epoch);
        let pb = ProgressBar::new(steps_per_epoch);
        pb.set_style(
            ProgressStyle::with_template(
                "epoch {prefix} [{bar:30}] {pos}/{len} {msg} ({elapsed}<{eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
        );
        pb.set_prefix(format!("{}/{}", epoch + 1, tcfg.epochs));
        let t_epoch = Instant::now();
        let (mut sum, mut sum_hm, mut sum_box, mut n) = (0.0f64, 0.0f64, 0.0f64, 0u64);
        for chunk in order.chunks(batch) {
            let refs: Vec<&Sample> = chunk.iter().map(|&i| &train[i]).collect();
            let ids: Vec<u64> = chunk.iter().map(|&i| i as u64).collect();
            let s = trainer.step(&refs, &ids)?;
            sum += s.loss.total as f64;
            sum_hm += s.loss.heatmap as f64;
            sum_box += s.loss.box_l1 as f64;
            n += 1;
            pb.set_message(format!("loss {:.3} lr {:.2e}", sum / n as f64, s.lr));
            pb.inc(1);
        }
        pb.finish_and_clear();
        let train_s = t_epoch.elapsed().as_secs_f64();
        trainer.state.epoch += 1;
        let eval = if held.is_empty() {
            None
        } else {
            Some(trainer.evaluate(&held, decode)?)
        };
        trainer
            .save_checkpoint(&ckpt)
            .with_context(|| format!("writing checkpoint {}", ckpt.display()))?;
        let nf = n.max(1) as f64;
        let ms_per_sample = 1e3 * train_s / train.len() as f64;
        match &eval {
            Some(e) => println!(
                "epoch {}/{}: loss {:.4} (heatmap {:.4}, box L1 {:.4}); held-out AP_BEV@0.7 {:.4} AP_3D@0.7 {:.4} recall {:.4}; {:.0} s ({:.1} ms/sample)",
                epoch + 1,
                tcfg.epochs,
                sum / nf,
                sum_hm / nf,
                sum_box / nf,
                e.ap_bev_r40,
                e.ap_3d_r40,
                e.recall_bev,
                train_s,
                ms_per_sample
            ),
            None => println!(
                "epoch {}/{}: loss {:.4} (heatmap {:.4}, box L1 {:.4}); {:.0} s",
                epoch + 1,
                tcfg.epochs,
                sum / nf,
                sum_hm / nf,
                sum_box / nf,
                train_s
            ),
        }
        if let Some(f) = log.as_mut() {
            use std::io::Write;
            let line = serde_json::json!({
                "epoch": epoch + 1, "loss": sum / nf, "heatmap": sum_hm / nf, "box_l1": sum_box / nf,
                "train_s": train_s, "eval": eval,
            });
            writeln!(f, "{line}").context("writing the log")?;
        }
        last_eval = eval;
    }
    trainer
        .network()
        .params()
        .iter()
        .for_each(|p| debug_assert!(p.data.iter().all(|v| v.is_finite()), "{}", p.name));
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

/// `<out>.ckpt.safetensors` next to the output.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    let mut s = out.with_extension("").into_os_string();
    s.push(".ckpt.safetensors");
    PathBuf::from(s)
}

/// Runs the scenario in-process and keeps every `stride`-th frame of every intelligent vehicle:
/// its cloud and the boxes of objects with ≥ `min_points` points in that cloud.
fn generate(
    cfg: &invs_scenario::Config,
    min_points: u32,
    stride: u32,
    range: Option<std::ops::RangeInclusive<u32>>,
) -> anyhow::Result<Vec<Sample>> {
    let mut world = invs_sim::World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)
        .context("building the simulated world")?;
    let frames = cfg.scenario.frames;
    let last = range
        .as_ref()
        .map_or(frames - 1, |r| (*r.end()).min(frames - 1));
    let pb = ProgressBar::new(last as u64 + 1);
    pb.set_style(
        ProgressStyle::with_template("simulating [{bar:30}] {pos}/{len} frames ({elapsed}<{eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let mut out = Vec::new();
    loop {
        let f = world.frame();
        if f > last {
            break;
        }
        let wanted = f % stride.max(1) == 0 && range.as_ref().is_none_or(|r| r.contains(&f));
        if wanted {
            let clouds = world.scan_all();
            for (k, cloud) in clouds.into_iter().enumerate() {
                let meta = world.vehicle_meta(k);
                let boxes = meta
                    .objects
                    .iter()
                    .filter(|o| o.points >= min_points)
                    .map(|o| o.vehicle_box)
                    .collect();
                out.push(Sample {
                    id: format!("vehicle_{k}/{f:06}"),
                    frame: f,
                    points: PointSource::Memory(cloud),
                    boxes,
                });
            }
        }
        pb.inc(1);
        world.step();
    }
    pb.finish_and_clear();
    Ok(out)
}
