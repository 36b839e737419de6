//! The edge's fusion at K vehicles on the city grid, with the lists the noise-model fleet
//! publishes: the world is stepped to `--start`, then for `--frames` frames every one of the K
//! intelligent vehicles' seen objects (`World::seen_by`) are sampled through the shipped
//! `models/noise_model.json`, and each frame is fused `--reps` times with the config's
//! `[fusion]` section.
//! Prints, per method, the per-frame medians' p50 / p99 / max over the frames, the input
//! objects per frame and the clusters, so the curve can be compared side by side in one run.
//!
//! `fusion_city [--k 64,128,256] [--frames 40] [--start 200] [--reps 5]`

use clap::Parser;
use invs_fusion::{FusedMap, Fuser, FusionConfig, Method, VehicleInput};
use invs_geometry::{Detection, Pose};
use invs_perception::noise_model::NoiseModel;
use invs_scenario::Config;
use invs_sim::World;
use std::path::Path;
use std::time::Instant;

#[derive(Parser)]
struct Args {
    /// Intelligent vehicles (comma-separated list).
    #[arg(long, value_delimiter = ',', default_value = "64,128,256")]
    k: Vec<usize>,
    /// Frames fused per K.
    #[arg(long, default_value_t = 40)]
    frames: usize,
    /// Frames the world runs before the first fused one (traffic spreads out).
    #[arg(long, default_value_t = 200)]
    start: usize,
    /// Fusions of each frame (the frame's time is their median).
    #[arg(long, default_value_t = 5)]
    reps: usize,
}

struct Frame {
    poses: Vec<Pose>,
    lists: Vec<Vec<Detection>>,
}

fn frames(k: usize, args: &Args, model: &NoiseModel) -> anyhow::Result<(Vec<Frame>, FusionConfig)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let over: invs_scenario::Override = format!("traffic.intelligent_vehicles={k}").parse()?;
    let (cfg, _) = Config::load_with(&root.join("config/city_grid.toml"), &[over])?;
    let mut w = World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar)?;
    for _ in 0..args.start {
        w.step();
    }
    let mut seen = Vec::new();
    let mut out = Vec::with_capacity(args.frames);
    for f in 0..args.frames {
        let mut frame = Frame {
            poses: Vec::with_capacity(k),
            lists: Vec::with_capacity(k),
        };
        for v in 0..k {
            w.seen_by(v, &mut seen);
            let truth = invs_benches::seen_truths(&seen);
            let mut dets = Vec::new();
            let seed = (cfg.scenario.seed << 32) ^ ((args.start + f) as u64) << 12 ^ v as u64;
            model.sample(&truth, seed, &mut dets);
            frame.poses.push(w.reported_world_from_vehicle(v));
            frame.lists.push(dets);
        }
        out.push(frame);
        w.step();
    }
    Ok((out, cfg.fusion))
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let model = NoiseModel::load(&root.join("models/noise_model.json"))?;
    println!("| K | method | objects / frame | clusters / frame | fusion p50 (ms) | p99 | max |");
    println!("|---:|---|---:|---:|---:|---:|---:|");
    for &k in &args.k {
        let (fr, fusion) = frames(k, &args, &model)?;
        for method in [Method::ThreeStage] {
            let mut fuser = Fuser::new(&fusion)?;
            let mut map = FusedMap::new();
            let (mut times, mut objects, mut clusters) = (Vec::new(), 0u64, 0u64);
            for f in &fr {
                let inputs: Vec<VehicleInput<'_>> = (0..k)
                    .map(|v| VehicleInput {
                        vehicle_id: v as u32,
                        world_from_vehicle: f.poses[v],
                        objects: &f.lists[v],
                    })
                    .collect();
                let mut reps: Vec<f64> = (0..args.reps.max(1))
                    .map(|_| {
                        let t = Instant::now();
                        let s = fuser.fuse(&inputs, method, &mut map);
                        std::hint::black_box(s);
                        t.elapsed().as_secs_f64() * 1e3
                    })
                    .collect();
                let s = fuser.fuse(&inputs, method, &mut map);
                objects += s.input_objects as u64;
                clusters += s.clusters as u64;
                reps.sort_by(f64::total_cmp);
                times.push(reps[reps.len() / 2]);
            }
            times.sort_by(f64::total_cmp);
            let n = fr.len() as u64;
            println!(
                "| {k} | {method} | {} | {} | {:.3} | {:.3} | {:.3} |",
                objects / n,
                clusters / n,
                pct(&times, 0.5),
                pct(&times, 0.99),
                times[times.len() - 1]
            );
        }
    }
    Ok(())
}
