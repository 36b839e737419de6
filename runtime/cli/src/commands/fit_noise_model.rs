//! `invs-runtime fit-noise-model --config config/crossroad_val.toml --out models/noise_model.json
//! [--frames N] [--stride S] [--report DIR]`: fits the shipped detector's error model
//! (invs-perception's `noise_model`) for synthetic-load vehicles on the validation scenario.
//!
//! Steps the scenario's world, casts every intelligent vehicle's cloud, runs the detector the
//! config names on it (as the vehicle node does: its decode settings, the clouds moved into the
//! network's frame), computes the coarse visibility of every object (`World::seen_by`) and
//! fits the model on the first half of the frames. With `--report DIR`, scores it on the
//! second half against the real detector: AP (BEV / 3D, the one per-vehicle rule of
//! invs-eval) of both lists and their error histograms side by side (`report.json`,
//! `noise_model.png`). Refuses a scenario whose seed is a test seed of
//! config/suites/test_suite.toml: the model is fitted on validation data only.

mod plot;
mod report;

use anyhow::{Context, bail};
use invs_dataset::VehicleFrameMeta;
use invs_experiment::data::{DetectorPool, ego_boxes, scan_frame};
use invs_geometry::{Box3d, Detection};
use invs_perception::decode::DecodeParams;
use invs_perception::detector::network_from_weights;
use invs_perception::noise_model::{FitOptions, NoiseModelFit, Provenance, SeenTruth};
use invs_perception::weights::WeightsFile;
use invs_sim::{SeenObject, World};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Where the fitted model goes (JSON).
    #[arg(long)]
    pub out: PathBuf,
    /// Use frames 0..N of the scenario (default: all of them).
    #[arg(long)]
    pub frames: Option<u32>,
    /// Use every S-th frame (neighbouring frames at 20 Hz are near copies).
    #[arg(long, default_value_t = 2)]
    pub stride: u32,
    /// Also score the model on the held-out half against the real detector: DIR/report.json
    /// and DIR/noise_model.png.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Detector threads.
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// The suite whose test seeds the scenario must not use.
    #[arg(long, default_value = "config/suites/test_suite.toml")]
    pub suite: PathBuf,
}

/// The note every fitted file carries.
pub const NOTE: &str = "Synthetic load: the measured error model of the shipped detector, for \
    vehicles that publish object lists without running it (invs-runtime fit-noise-model). Its \
    lists imitate the detector's errors on the validation scenario; they are not its output.";

/// One vehicle frame of the run: truth, the coarse visibility, the real detector's boxes.
#[derive(Debug, Clone)]
pub struct Record {
    pub frame: u32,
    pub vehicle: usize,
    pub meta: VehicleFrameMeta,
    pub ego: Box3d,
    pub dense: bool,
    /// The objects `seen_by` found, and the other truth of the region (hidden to the cast).
    pub seen: Vec<SeenTruth>,
    pub unseen: Vec<Box3d>,
    pub dets: Vec<Detection>,
}

/// The truth of `meta` split by the coarse cast: (seen with its visibility, the rest).
fn split_truth(
    world: &World,
    meta: &VehicleFrameMeta,
    cast: &[SeenObject],
) -> (Vec<SeenTruth>, Vec<Box3d>) {
    let seen: Vec<SeenTruth> = cast
        .iter()
        .map(|o| SeenTruth {
            box_m: o.box_vehicle,
            range_m: o.range_m,
            visible_fraction: o.visible_fraction,
        })
        .collect();
    let ids: Vec<u32> = cast
        .iter()
        .map(|o| world.vehicles()[o.slot as usize].id)
        .collect();
    let unseen = meta
        .objects
        .iter()
        .filter(|o| !ids.contains(&o.id))
        .map(|o| o.vehicle_box)
        .collect();
    (seen, unseen)
}

fn check_not_a_test_seed(suite: &Path, seed: u64) -> anyhow::Result<()> {
    if !suite.exists() {
        tracing::warn!(
            "{} not found: the test seeds are not checked",
            suite.display()
        );
        return Ok(());
    }
    let s = invs_suite::Suite::load(suite)?;
    if s.seeds.contains(&seed) {
        bail!(
            "scenario.seed = {seed} is a test seed of {} (seeds {:?}): fit the noise model on \
             validation data only (config/crossroad_val.toml)",
            suite.display(),
            s.seeds
        );
    }
    Ok(())
}

/// Runs the scenario's first `frames` frames, every `stride`-th, through the detector.
fn collect(
    cfg: &invs_scenario::Config,
    frames: u32,
    stride: u32,
    threads: usize,
) -> anyhow::Result<Vec<Record>> {
    let weights = &cfg.detector.weights;
    let file = WeightsFile::read(weights)
        .with_context(|| format!("reading the detector weights {}", weights.display()))?;
    let (net, ncfg) = network_from_weights(&file)?;
    let mut pool = DetectorPool::new(
        &[&net],
        &ncfg,
        DecodeParams::from_config(&cfg.detector),
        threads,
        cfg.lidar.mount_height_m as f32,
    );
    let mut world = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)?;
    let mut records = Vec::new();
    let mut cast = Vec::new();
    let t0 = Instant::now();
    let wanted = frames.div_ceil(stride);
    for f in 0..frames {
        if f.is_multiple_of(stride) {
            let (clouds, metas) = scan_frame(&mut world);
            let ego = ego_boxes(&world, &metas);
            let dense = invs_eval::frame_is_dense(&metas);
            let mut dets = pool.detect(&clouds)?.swap_remove(0);
            for (k, meta) in metas.into_iter().enumerate() {
                world.seen_by(k, &mut cast);
                let (seen, unseen) = split_truth(&world, &meta, &cast);
                records.push(Record {
                    frame: f,
                    vehicle: k,
                    meta,
                    ego: ego[k],
                    dense,
                    seen,
                    unseen,
                    dets: std::mem::take(&mut dets[k]),
                });
            }
            let done = f / stride + 1;
            if done.is_multiple_of(20) || done == wanted {
                let el = t0.elapsed().as_secs_f64();
                eprintln!(
                    "fit-noise-model: frame {f} ({done}/{wanted} used), {el:.0} s, ~{:.0} s left",
                    el / done as f64 * (wanted - done) as f64
                );
            }
        }
        world.step();
    }
    Ok(records)
}

pub fn run(config: &Path, a: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    anyhow::ensure!(a.stride >= 1, "--stride must be at least 1");
    check_not_a_test_seed(&a.suite, cfg.scenario.seed)?;
    let frames = a
        .frames
        .unwrap_or(cfg.scenario.frames)
        .min(cfg.scenario.frames);
    anyhow::ensure!(
        frames >= 2 * a.stride,
        "--frames {frames}: too few to split in halves"
    );
    let records = collect(&cfg, frames, a.stride, a.threads)?;
    // Fit on the first half of the frames, score on the second: traffic differs more between
    // halves than between neighbouring frames.
    let split = frames / 2;
    let lidar = &cfg.lidar;
    let opts = FitOptions {
        fov_deg: lidar.horizontal_fov_deg as f32,
        fov_center_deg: lidar.horizontal_center_deg as f32,
        ..FitOptions::default()
    };
    anyhow::ensure!(
        opts.range_edges_m.last().copied().unwrap_or(0.0) >= lidar.range_m as f32,
        "the noise model's range bins end below lidar.range_m = {}",
        lidar.range_m
    );
    let mut fit = NoiseModelFit::new(opts);
    for r in records.iter().filter(|r| r.frame < split) {
        fit.add_frame(&r.seen, &r.unseen, &r.dets);
    }
    let provenance = Provenance {
        config: path.display().to_string(),
        weights: cfg.detector.weights.display().to_string(),
        scenario_seed: cfg.scenario.seed,
        frames: format!("0-{} every {}", split - 1, a.stride),
        vehicle_frames: 0,
    };
    let model = fit.finish(provenance, NOTE);
    model.save(&a.out)?;
    let held_out: Vec<&Record> = records.iter().filter(|r| r.frame >= split).collect();
    println!(
        "fit-noise-model: {} vehicle frames fitted (frames 0-{}), {} seen truths, {} false \
         positives; wrote {} (synthetic load)",
        fit.vehicle_frames(),
        split - 1,
        model.detections.iter().map(|b| b.truth).sum::<u32>(),
        model.false_positives.count,
        a.out.display()
    );
    if let Some(dir) = &a.report {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut in_fit = NoiseModelFit::new(fit.options().clone());
        for r in &held_out {
            in_fit.add_frame(&r.seen, &r.unseen, &r.dets);
        }
        let in_sample = in_fit.finish(model.provenance.clone(), NOTE);
        let rep = report::score(
            &cfg,
            &model,
            &in_sample,
            &held_out,
            fit.detections_on_unseen(),
        );
        let json = dir.join("report.json");
        std::fs::write(&json, serde_json::to_string_pretty(&rep)? + "\n")
            .with_context(|| format!("writing {}", json.display()))?;
        plot::write_png(&dir.join("noise_model.png"), &rep)?;
        report::print(&rep);
        println!("wrote {} and noise_model.png", json.display());
    }
    Ok(())
}

/// The seed of vehicle k's sampled list in `frame`: one stream per (frame, vehicle).
pub fn sample_seed(run_seed: u64, frame: u32, vehicle: usize) -> u64 {
    invs_sim::lidar::splitmix64(run_seed ^ ((frame as u64) << 20) ^ vehicle as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_test_seed_is_refused_and_a_validation_seed_is_not() {
        let suite =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/suites/test_suite.toml");
        let e = check_not_a_test_seed(&suite, 2021).unwrap_err().to_string();
        assert!(e.contains("test seed") && e.contains("2021"), "{e}");
        check_not_a_test_seed(&suite, 7717).unwrap();
    }

    #[test]
    fn sample_seeds_differ_per_frame_and_vehicle() {
        let a = sample_seed(1, 10, 0);
        assert_ne!(a, sample_seed(1, 10, 1));
        assert_ne!(a, sample_seed(1, 11, 0));
        assert_ne!(a, sample_seed(2, 10, 0));
        assert_eq!(a, sample_seed(1, 10, 0));
    }
}
