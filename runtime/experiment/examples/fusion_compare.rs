//! Compares no fusion, mean, max-score and three-stage fusion on a simulator export with the
//! detector-noise model (TEST DATA), pooled over all vehicles, in every bin.
//!
//! ```text
//! cargo run --release -p invs-experiment --example fusion_compare -- DIR [--iou 0.7] [--seed N]
//!     [--frames FIRST END] [--region X0 X1 Y0 Y1] [--score-sigma-gain G] [--score-noise S] [--score-error-gain E]
//! ```

use invs_dataset::SimExport;
use invs_eval::synthetic::NoiseModel;
use invs_eval::{Bin, BoxLimits, MapRule, Region};
use invs_experiment::compare::compare_with_noise_model;
use invs_fusion::{Fuser, FusionConfig};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(dir) = args.first() else {
        eprintln!(
            "usage: fusion_compare DIR [--iou T] [--seed N] [--region X0 X1 Y0 Y1] [--score-* V]"
        );
        std::process::exit(2);
    };
    let mut noise = NoiseModel::default();
    let mut iou = 0.7f32;
    let mut region = Region {
        x_m: [0.0, 80.0],
        y_m: [-40.0, 40.0],
    };
    let mut range = (0usize, usize::MAX);
    let mut i = 1;
    let num = |i: usize| -> f64 {
        args[i]
            .parse()
            .unwrap_or_else(|_| panic!("{} is not a number", args[i]))
    };
    while i < args.len() {
        match args[i].as_str() {
            "--iou" => iou = num(i + 1) as f32,
            "--seed" => noise.seed = args[i + 1].parse().expect("seed"),
            "--score-sigma-gain" => noise.score_sigma_gain = num(i + 1) as f32,
            "--score-noise" => noise.score_noise = num(i + 1) as f32,
            "--score-error-gain" => noise.score_error_gain = num(i + 1) as f32,
            "--frames" => {
                range = (num(i + 1) as usize, num(i + 2) as usize);
                i += 1;
            }
            "--region" => {
                region = Region {
                    x_m: [num(i + 1), num(i + 2)],
                    y_m: [num(i + 3), num(i + 4)],
                };
                i += 3;
            }
            a => panic!("unknown argument {a}"),
        }
        i += 2;
    }
    let frames: Vec<_> = SimExport::open(std::path::Path::new(dir))
        .and_then(|e| e.frames())
        .expect("reading the export")
        .into_iter()
        .filter(|f| {
            f.metas
                .first()
                .is_some_and(|m| (range.0..range.1).contains(&(m.frame as usize)))
        })
        .collect();
    let mut fuser = Fuser::new(&FusionConfig::default()).expect("default fusion config");
    let rule = MapRule::new(region, BoxLimits::default());
    let reports = compare_with_noise_model(&frames, &noise, &mut fuser, &rule, iou);
    println!(
        "{} frames × {} vehicles, IoU > {iou}, AP_R40 pooled over all vehicles (3D / BEV)",
        frames.len(),
        frames.first().map_or(0, |f| f.metas.len())
    );
    print!("{:<12}", "scheme");
    for b in Bin::ALL {
        print!(" {:>13}", b.name());
    }
    println!();
    for r in &reports {
        print!("{:<12}", r.fusion.name());
        for (_, br) in &r.pooled {
            match (br.three_d.r40, br.bev.r40) {
                (Some(a), Some(b)) => print!(" {:>6.4}/{:.4}", a, b),
                _ => print!(" {:>13}", "-"),
            }
        }
        println!();
    }
    println!(
        "truth per bin: {}",
        reports[0]
            .pooled
            .iter()
            .map(|(b, r)| format!("{}={}", b.name(), r.three_d.num_gt))
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!("per vehicle (all bins, 3D R40):");
    for r in &reports {
        print!("{:<12}", r.fusion.name());
        for (k, br) in &r.per_vehicle {
            print!("  v{k} {:.4}", br.three_d.r40.unwrap_or(f64::NAN));
        }
        println!();
    }
}
