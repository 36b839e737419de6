//! `invs-runtime detect`: runs the detector over an export's clouds and writes KITTI label files
//! with the 16th (score) column, ready for `invs-runtime eval --gt DATA/.../label_2 --det OUT/...`.
//!
//! Layout: `DATA/velodyne/*.bin` → `OUT/<frame>.txt`; `DATA/vehicle_<k>/velodyne/*.bin` →
//! `OUT/vehicle_<k>/<frame>.txt`. Boxes go through each frame's `calib/<frame>.txt`, or the
//! simulator's virtual camera when there is none.
//!
//! The clouds' sensor height (what moves them into the network's frame, `invs_perception::frame`)
//! is `--sensor-height` when given, else what the data declare (a simulator export's
//! `sensor.json`, a real KITTI calibration: 1.73 m), else the network's own.
//!
//! `--local-ground` seats every box on the road measured around it (`invs_perception::ground`):
//! for real streets, which are not the plane the sensor height implies.

use anyhow::Context;
use invs_dataset::{frame_stems, layout, read_calib_or_virtual, sequence_dirs};
use invs_kitti::{VIRTUAL_IMAGE_HEIGHT_PX, VIRTUAL_IMAGE_WIDTH_PX, label_from_box};
use invs_perception::{DecodeParams, Detector};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Weights file (safetensors); defaults to `detector.weights` of the config.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Export to run on: `DIR/velodyne/*.bin` or `DIR/vehicle_<k>/velodyne/*.bin`.
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder for the detection label files.
    #[arg(long)]
    pub out: PathBuf,
    /// Write `{"frames":N,"forward_ms":{"p50","p90","p99","max"}}` here (single-thread forward,
    /// voxelization to decoded boxes).
    #[arg(long)]
    pub stats: Option<PathBuf>,
    /// Override `detector.score_threshold`.
    #[arg(long)]
    pub score_threshold: Option<f32>,
    /// Height of the LiDAR above the road, metres (default: what the data declare — a
    /// simulator export's `sensor.json`, a KITTI calibration — else the weights' own frame).
    #[arg(long, value_name = "M")]
    pub sensor_height: Option<f64>,
    /// Seat each box on the road around it (the median of the lowest third of the points in a
    /// 2 m ring): the road of a real street is not the plane the sensor height implies. Only
    /// the boxes' heights (z) change.
    #[arg(long)]
    pub local_ground: bool,
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    // The config supplies the decode thresholds and the default weights; a missing config file
    // is fine when --weights is given (e.g. on a plain KITTI folder).
    let det_cfg = match super::load_config(config) {
        Ok((c, _)) => c.detector,
        Err(e) if args.weights.is_some() => {
            tracing::info!("using default detector settings ({e:#})");
            invs_perception::config::DetectorConfig::default()
        }
        Err(e) => return Err(e),
    };
    let weights = args
        .weights
        .clone()
        .unwrap_or_else(|| det_cfg.weights.clone());
    let mut decode = DecodeParams::from_config(&det_cfg);
    if let Some(t) = args.score_threshold {
        anyhow::ensure!(
            (0.0..1.0).contains(&t),
            "--score-threshold {t} is outside [0, 1)"
        );
        decode.score_threshold = t;
    }
    let mut det = Detector::from_weights(&weights, decode)
        .with_context(|| format!("loading detector weights {}", weights.display()))?;
    let forced_height = args
        .sensor_height
        .map(invs_perception::frame::check_sensor_height_m)
        .transpose()
        .map_err(|e| anyhow::anyhow!("--sensor-height: {e}"))?;
    let plain = args.data.join(layout::VELODYNE_DIR).is_dir();
    let seqs = sequence_dirs(&args.data)?;
    let mut points = Vec::new();
    let mut dets = Vec::new();
    let mut forward_ns: Vec<u64> = Vec::new();
    let mut n_boxes = 0usize;
    let mut text = String::new();
    let ground = invs_perception::ground::LocalGround::default();
    let mut seat_stats = invs_perception::ground::SeatStats::default();
    let mut heights = Vec::new();
    for seq in &seqs {
        let out_dir = if plain {
            args.out.clone()
        } else {
            args.out.join(seq.file_name().unwrap_or_default())
        };
        std::fs::create_dir_all(&out_dir)
            .with_context(|| format!("creating {}", out_dir.display()))?;
        let declared = match forced_height {
            Some(h) => Some(h),
            None => invs_dataset::read::declared_sensor_height_m(seq)?.map(|h| h as f32),
        };
        let height = declared.unwrap_or(det.net.sensor_height_m());
        det.set_source_sensor_height_m(height);
        println!(
            "{}: sensor {height:.3} m above the road ({}); the weights' frame {:.3} m",
            seq.display(),
            match (forced_height, declared) {
                (Some(_), _) => "--sensor-height",
                (None, Some(_)) => "declared by the data",
                (None, None) => "undeclared: the weights' own",
            },
            det.net.sensor_height_m()
        );
        for (_, stem) in frame_stems(seq)? {
            let bin = layout::velodyne_path(seq, &stem);
            invs_kitti::read_velodyne_into(&bin, &mut points)?;
            let t0 = Instant::now();
            det.detect(&points, &mut dets)
                .with_context(|| format!("decoding {}", bin.display()))?;
            forward_ns.push(t0.elapsed().as_nanos() as u64);
            if args.local_ground {
                seat_stats.add(invs_perception::ground::seat_on_local_ground(
                    &mut dets,
                    &points,
                    &ground,
                    &mut heights,
                ));
            }
            let calib = read_calib_or_virtual(seq, &stem)?;
            text.clear();
            for d in &dets {
                let l = label_from_box(
                    &d.bbox,
                    Some(d.score),
                    &calib,
                    VIRTUAL_IMAGE_WIDTH_PX,
                    VIRTUAL_IMAGE_HEIGHT_PX,
                );
                l.write_line(&mut text);
                text.push('\n');
            }
            n_boxes += dets.len();
            let path = out_dir.join(format!("{stem}.txt"));
            std::fs::write(&path, &text).with_context(|| format!("writing {}", path.display()))?;
        }
    }
    let frames = forward_ns.len();
    anyhow::ensure!(
        frames > 0,
        "no velodyne/*.bin files under {}",
        args.data.display()
    );
    forward_ns.sort_unstable();
    let q = |p: f64| {
        let i = ((p * frames as f64).ceil() as usize).clamp(1, frames) - 1;
        forward_ns[i] as f64 / 1e6
    };
    let stats = serde_json::json!({
        "frames": frames,
        "forward_ms": {"p50": q(0.5), "p90": q(0.9), "p99": q(0.99), "max": q(1.0)},
    });
    println!(
        "{frames} frames, {n_boxes} boxes (score >= {}) -> {}; forward ms p50 {:.2} p90 {:.2} p99 {:.2} max {:.2}",
        decode.score_threshold,
        args.out.display(),
        q(0.5),
        q(0.9),
        q(0.99),
        q(1.0)
    );
    if args.local_ground {
        println!(
            "local ground: {} boxes seated on the road around them, {} left (too few ring points), {} left (road more than {} m off)",
            seat_stats.seated, seat_stats.few_points, seat_stats.too_far, ground.max_shift_m
        );
    }
    if let Some(p) = &args.stats {
        std::fs::write(p, format!("{stats}\n"))
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
