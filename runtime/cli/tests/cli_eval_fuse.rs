//! End-to-end contract of `invs-runtime eval` and `invs-runtime fuse` (issue 3).

use std::path::{Path, PathBuf};
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_invs-runtime"))
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("invs-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write(p: &Path, text: &str) {
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    std::fs::write(p, text).unwrap();
}

const CAR_A: &str = "Car 0 0 0 100 100 200 200 1.6 1.8 4.5 2.0 1.6 15.0 0.3";
const CAR_B: &str = "Car 0 0 0 300 100 400 200 1.5 1.9 4.2 -5.0 1.6 30.0 -1.2";
const CAR_C: &str = "Car 0 0 0 500 100 600 200 1.6 1.8 4.5 6.0 1.6 22.0 1.0";

fn run_json(args: &[&str]) -> serde_json::Value {
    let out = bin().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

#[test]
fn eval_json_contract_and_missing_detection_files() {
    let d = tmp("eval");
    let (gt, det) = (d.join("gt"), d.join("det"));
    write(
        &gt.join("000000.txt"),
        &format!("{CAR_A}\n{CAR_B}\nDontCare -1 -1 -10 1 1 2 2 -1 -1 -1 -1000 -1000 -1000 -10\n"),
    );
    write(
        &gt.join("000001.txt"),
        &format!("{CAR_C}\nPedestrian 0 0 0 1 1 2 2 1.7 0.6 0.8 1 1.6 8 0\n"),
    );
    // Frame 0: both cars found exactly (plus a pedestrian detection that must be skipped);
    // frame 1 has no detection file.
    write(
        &det.join("000000.txt"),
        &format!("{CAR_A} 0.9\n{CAR_B} 0.8\nPedestrian 0 0 0 1 1 2 2 1.7 0.6 0.8 1 1.6 8 0 0.99\n"),
    );
    let v = run_json(&[
        "eval",
        "--gt",
        gt.to_str().unwrap(),
        "--det",
        det.to_str().unwrap(),
        "--format",
        "json",
    ]);
    assert_eq!(v["class"], "Car");
    assert!((v["iou"].as_f64().unwrap() - 0.7).abs() < 1e-6);
    assert_eq!(v["num_gt"], 3);
    assert_eq!(v["num_det"], 2);
    // Recall reaches 2/3 at precision 1: R40 = 26/40, R11 = 7/11.
    for k in ["bev", "3d"] {
        assert!(
            (v[k]["r40"].as_f64().unwrap() - 26.0 / 40.0).abs() < 1e-9,
            "{v}"
        );
        assert!(
            (v[k]["r11"].as_f64().unwrap() - 7.0 / 11.0).abs() < 1e-9,
            "{v}"
        );
    }
    // A detection 0.5 m off in depth passes BEV and 3D at 0.5 but not at 0.9.
    write(
        &det.join("000001.txt"),
        "Car 0 0 0 500 100 600 200 1.6 1.8 4.5 6.0 1.6 22.5 1.0 0.5\n",
    );
    let at = |iou: &str| {
        run_json(&[
            "eval",
            "--gt",
            gt.to_str().unwrap(),
            "--det",
            det.to_str().unwrap(),
            "--iou",
            iou,
            "--format",
            "json",
        ])
    };
    assert_eq!(at("0.5")["3d"]["r40"].as_f64().unwrap(), 1.0);
    assert!(at("0.9")["3d"]["r40"].as_f64().unwrap() < 0.7);
    // Text format prints a table.
    let out = bin()
        .args([
            "eval",
            "--gt",
            gt.to_str().unwrap(),
            "--det",
            det.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stdout).contains("BEV R40"));
}

#[test]
fn eval_errors_name_the_file_and_line() {
    let d = tmp("eval-bad");
    let (gt, det) = (d.join("gt"), d.join("det"));
    write(
        &gt.join("000000.txt"),
        &format!("{CAR_A}\nCar 0 0 0 1 2 3\n"),
    );
    write(&det.join("000000.txt"), &format!("{CAR_A} 0.9\n"));
    let out = bin()
        .args([
            "eval",
            "--gt",
            gt.to_str().unwrap(),
            "--det",
            det.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("000000.txt:2") && err.contains("15 columns"),
        "{err}"
    );
    // A detection without a score.
    write(&gt.join("000000.txt"), &format!("{CAR_A}\n"));
    write(&det.join("000000.txt"), &format!("{CAR_B} 0.3\n{CAR_A}\n"));
    let out = bin()
        .args([
            "eval",
            "--gt",
            gt.to_str().unwrap(),
            "--det",
            det.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("000000.txt:2") && err.contains("score"),
        "{err}"
    );
    // A missing directory.
    let out = bin()
        .args([
            "eval",
            "--gt",
            "/nonexistent/gt",
            "--det",
            det.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/gt"));
}

const LOCAL: &str = r#"{"frames":[
 {"frame":0,"vehicles":[
   {"id":1,"pose":{"x":0,"y":0,"z":0,"yaw":0},"objects":[
      {"x":10,"y":0,"z":0.8,"l":4,"w":1.8,"h":1.6,"yaw":0,"score":0.8},
      {"x":40,"y":0,"z":0.8,"l":4,"w":1.8,"h":1.6,"yaw":0,"score":0.4},
      {"x":10,"y":5,"z":0.8,"l":-4,"w":1.8,"h":1.6,"yaw":0,"score":0.9}]},
   {"id":3,"pose":{"x":20,"y":0,"z":0,"yaw":3.141592653589793},"objects":[
      {"x":10,"y":0.5,"z":0.8,"l":5,"w":1.8,"h":1.6,"yaw":3.141592653589793,"score":0.2}]}]},
 {"frame":7,"vehicles":[]}]}"#;

#[test]
fn fuse_json_contract() {
    let d = tmp("fuse");
    let input = d.join("local.json");
    write(&input, LOCAL);
    let cfg = root().join("config/smoke.toml");
    let fuse = |method: &str| -> serde_json::Value {
        let output = d.join(format!("global-{method}.json"));
        let out = bin()
            .args([
                "--config",
                cfg.to_str().unwrap(),
                "fuse",
                "--method",
                method,
            ])
            .args([
                "--input",
                input.to_str().unwrap(),
                "--output",
                output.to_str().unwrap(),
            ])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(String::from_utf8_lossy(&out.stdout).contains("1 rejected"));
        serde_json::from_str(&std::fs::read_to_string(output).unwrap()).unwrap()
    };
    let g = fuse("three-stage");
    let frames = g["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2);
    assert_eq!(frames[1]["frame"], 7);
    assert_eq!(frames[1]["objects"].as_array().unwrap().len(), 0);
    let objs = frames[0]["objects"].as_array().unwrap();
    assert_eq!(objs.len(), 2);
    let o = &objs[0];
    let f = |k: &str| o[k].as_f64().unwrap();
    // γ = (0.8, 0.2): y = 0.2 · (−0.5), l = 0.8·4 + 0.2·5, q = 0.68.
    assert!(
        (f("x") - 10.0).abs() < 1e-4 && (f("y") + 0.1).abs() < 1e-4,
        "{o}"
    );
    assert!((f("l") - 4.2).abs() < 1e-4 && f("yaw").abs() < 1e-4);
    assert!((f("score") - 0.68).abs() < 1e-6);
    assert_eq!(o["support"], serde_json::json!([1, 3]));
    assert_eq!(objs[1]["support"], serde_json::json!([1]));
    let m = fuse("mean");
    let o = &m["frames"][0]["objects"][0];
    assert!(
        (o["y"].as_f64().unwrap() + 0.25).abs() < 1e-4
            && (o["score"].as_f64().unwrap() - 0.8).abs() < 1e-6
    );
    let x = fuse("max-score");
    let o = &x["frames"][0]["objects"][0];
    assert!(o["y"].as_f64().unwrap().abs() < 1e-6 && (o["l"].as_f64().unwrap() - 4.0).abs() < 1e-6);

    // Bad method / bad file.
    let out = bin()
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "fuse",
            "--method",
            "average",
            "--input",
            "a",
            "--output",
            "b",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    write(
        &d.join("bad.json"),
        r#"{"frames":[{"frame":0,"vehicles":[{"id":1}]}]}"#,
    );
    let out = bin()
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "fuse",
            "--input",
            d.join("bad.json").to_str().unwrap(),
        ])
        .args(["--output", d.join("o.json").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.json") && err.contains("pose"), "{err}");
}

/// `count` frames starting at `first` as an export holds them, captured in-process (nothing on
/// disk).
fn capture_frames(config: &str, first: u32, count: u32) -> Vec<invs_dataset::SimFrame> {
    let (cfg, _) = invs_scenario::Config::load(&root().join("config").join(config)).unwrap();
    let mut world = invs_sim::World::new(&cfg.scenario, &cfg.traffic, &cfg.lidar).unwrap();
    for _ in 0..first {
        world.step();
    }
    (0..count)
        .map(|_| {
            let b = invs_sim::export::capture(&mut world);
            world.step();
            invs_dataset::SimFrame {
                stem: invs_dataset::layout::frame_stem(b.frame),
                metas: b.vehicles.into_iter().map(|(_, m)| m).collect(),
                world: b.world,
            }
        })
        .collect()
}

fn r40s(config: &str, first: u32, count: u32) -> Vec<(&'static str, f64, f64)> {
    use invs_eval::{Bin, BoxLimits, MapRule, Region};
    use invs_experiment::compare::compare_with_noise_model;
    let frames = capture_frames(config, first, count);
    let mut fuser = invs_fusion::Fuser::new(&invs_fusion::FusionConfig::default()).unwrap();
    let rule = MapRule::new(
        Region {
            x_m: [0.0, 80.0],
            y_m: [-40.0, 40.0],
        },
        BoxLimits::default(),
    );
    let noise = invs_eval::synthetic::NoiseModel::default();
    compare_with_noise_model(&frames, &noise, &mut fuser, &rule, 0.7)
        .into_iter()
        .map(|r| {
            let all = r.pooled.iter().find(|(b, _)| *b == Bin::All).unwrap().1;
            (
                r.fusion.name(),
                all.three_d.r40.unwrap(),
                all.bev.r40.unwrap(),
            )
        })
        .collect()
}

/// The whole crossroad (1010 frames, 5 vehicles) with the detector-noise model (TEST DATA), at
/// IoU 0.7 pooled over all vehicles: fusion beats no fusion by far, and three-stage fusion beats
/// max-score fusion in 3D and BEV AP_R40. Three-stage vs mean is within a few thousandths here
/// and flips on sub-ranges of frames (benches/results/fusion.md), so it is reported, not pinned.
#[test]
fn three_stage_beats_no_fusion_and_max_score_on_crossroad_with_the_noise_model() {
    let r = r40s("crossroad.toml", 0, 1010);
    eprintln!("crossroad frames 0..1010 (scheme, 3D R40, BEV R40): {r:?}");
    let get = |n: &str| *r.iter().find(|x| x.0 == n).unwrap();
    let ts = get("three-stage");
    let none = get("none");
    assert!(
        ts.1 > none.1 + 0.1 && ts.2 > none.2 + 0.1,
        "three-stage {ts:?} vs none {none:?}"
    );
    let max = get("max-score");
    assert!(
        ts.1 > max.1 && ts.2 > max.2,
        "three-stage {ts:?} vs max-score {max:?}"
    );
    let mean = get("mean");
    assert!(mean.1 > none.1 + 0.1, "mean {mean:?} vs none {none:?}");
}

/// On the 2-vehicle smoke scenario every fusion method clearly beats no fusion; there max-score
/// fusion beats three-stage (one near and one far view per object: γ = p/Σp does not discount
/// the far view enough — benches/results/fusion.md), so only the no-fusion margin is pinned.
#[test]
fn fusion_beats_no_fusion_on_smoke_with_the_noise_model() {
    let r = r40s("smoke.toml", 0, 60);
    eprintln!("smoke (scheme, 3D R40, BEV R40): {r:?}");
    let get = |n: &str| *r.iter().find(|x| x.0 == n).unwrap();
    let none = get("none");
    for m in ["three-stage", "mean", "max-score"] {
        let f = get(m);
        assert!(
            f.1 > none.1 + 0.03 && f.2 > none.2 + 0.03,
            "{m} {f:?} vs none {none:?}"
        );
    }
}

#[test]
fn fuse_sim_writes_per_vehicle_maps_that_eval_scores() {
    let d = tmp("fuse-sim");
    let cfg = root().join("config/smoke.toml");
    let sim = d.join("sim");
    let st = bin()
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "sim",
            "--out",
            sim.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let fuse = |method: &str, out: &Path, det: Option<&Path>| {
        let mut c = bin();
        c.args([
            "--config",
            cfg.to_str().unwrap(),
            "fuse",
            "--sim",
            sim.to_str().unwrap(),
        ]);
        c.args(["--method", method, "--out", out.to_str().unwrap()]);
        if let Some(det) = det {
            c.args(["--det", det.to_str().unwrap()]);
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    let (none, ts, ts_det) = (d.join("none"), d.join("ts"), d.join("ts-det"));
    fuse("none", &none, None);
    fuse("three-stage", &ts, None);
    // Fusing the written local maps gives the same files as fusing the noise model directly.
    fuse("three-stage", &ts_det, Some(&none));
    for k in 0..2 {
        for f in 0..60 {
            let name = format!("vehicle_{k}/{f:06}.txt");
            let a = std::fs::read_to_string(ts.join(&name)).unwrap();
            let b = std::fs::read_to_string(ts_det.join(&name)).unwrap();
            assert_eq!(a.lines().count(), b.lines().count(), "{name}");
        }
    }
    let eval = |det: &Path| {
        let mut args: Vec<String> = vec!["eval".into(), "--format".into(), "json".into()];
        for k in 0..2 {
            let v = sim.join(format!("vehicle_{k}"));
            for (flag, p) in [
                ("--gt", v.join("label_2")),
                ("--det", det.join(format!("vehicle_{k}"))),
                ("--meta", v.join("meta")),
            ] {
                args.push(flag.into());
                args.push(p.to_str().unwrap().into());
            }
        }
        let a: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        run_json(&a)
    };
    let e_none = eval(&none);
    let e_ts = eval(&ts);
    assert_eq!(e_none["num_gt"], e_ts["num_gt"]);
    assert!(e_ts["num_det"].as_u64() > e_none["num_det"].as_u64());
    for b in ["SR", "MR", "LR", "NO", "PO", "LO", "LD", "HD"] {
        assert!(e_ts["bins"][b].is_object(), "bin {b} missing: {e_ts}");
    }
    assert!(
        e_ts["3d"]["r40"].as_f64().unwrap() > e_none["3d"]["r40"].as_f64().unwrap(),
        "{e_ts} vs {e_none}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn kitti_levels_follow_the_devkit_on_the_real_frame() {
    // The real KITTI frame's labels, and as detections its six cars (score 0.5) behind two boxes
    // the benchmark does not score: one 20 px tall, one inside the first DontCare region.
    let gt = root().join("tests/data/kitti/training/label_2");
    let labels = std::fs::read_to_string(gt.join("000008.txt")).unwrap();
    let d = tmp("kitti-levels");
    let mut dets: String = labels
        .lines()
        .filter(|l| l.starts_with("Car "))
        .map(|l| format!("{l} 0.5\n"))
        .collect();
    dets.push_str("Car 0 0 0 600 180 640 200 1.5 1.6 3.9 1.0 1.7 50.0 0.0 0.9\n");
    // 30 px tall, so only the DontCare rule drops it at moderate.
    dets.push_str("Car 0 0 0 801 160 825 190 1.5 1.6 3.9 9.0 1.65 60.0 0.0 0.8\n");
    write(&d.join("000008.txt"), &dets);
    let v = run_json(&[
        "eval",
        "--gt",
        gt.to_str().unwrap(),
        "--det",
        d.to_str().unwrap(),
        "--kitti-levels",
        "--format",
        "json",
    ]);
    // §8's rule: six of eight boxes right at every recall.
    assert_eq!(v["num_gt"], 6);
    assert!(
        (v["bev"]["r40"].as_f64().unwrap() - 0.75).abs() < 1e-9,
        "{v}"
    );
    // Easy counts the one unoccluded car over 40 px; moderate and hard the four cars with
    // occlusion ≤ 1 over 25 px (the other two have occlusion 3, unknown).
    let levels = &v["kitti_levels"];
    for (level, n) in [("easy", 1), ("moderate", 4), ("hard", 4)] {
        assert_eq!(levels[level]["num_gt"], n, "{level}: {v}");
        for k in ["bev", "3d"] {
            assert_eq!(
                levels[level][k]["r40"].as_f64(),
                Some(1.0),
                "{level} {k}: {v}"
            );
        }
    }
}

/// `invs-runtime detect` on the real KITTI frame with the KITTI cloud: each label line's
/// fields (KITTI columns: type, truncated, occluded, alpha, 2D box ×4, h w l, x y z, ry, score).
fn detect_kitti(out: &Path, extra: &[&str]) -> (Vec<Vec<f64>>, String) {
    let o = bin()
        .args(["detect", "--weights"])
        .arg(root().join("weights/pretrained_kitti.safetensors"))
        .arg("--data")
        .arg(root().join("tests/data/kitti/training"))
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines = std::fs::read_to_string(out.join("000008.txt"))
        .unwrap()
        .lines()
        .map(|l| l.split(' ').skip(1).map(|x| x.parse().unwrap()).collect())
        .collect();
    (lines, String::from_utf8_lossy(&o.stdout).into_owned())
}

#[test]
fn local_ground_moves_the_real_frames_boxes_up_or_down_and_nothing_else() {
    let d = tmp("local-ground");
    let (plain, _) = detect_kitti(&d.join("plain"), &[]);
    let (seated, stdout) = detect_kitti(&d.join("seated"), &["--local-ground"]);
    assert!(stdout.contains("boxes seated"), "{stdout}");
    assert_eq!(plain.len(), seated.len());
    assert!(!plain.is_empty());
    let mut moved = 0;
    for (a, b) in plain.iter().zip(&seated) {
        // Camera y (down) is about the velodyne's -z: the box's bottom. The image box moves
        // with it, so only the 3D fields are compared: size, heading and score stay; x and z
        // move by the calibration's small tilt only; y moves by at most 0.5 m.
        for i in [7, 8, 9, 13, 14] {
            assert_eq!(a[i], b[i], "column {i}: {a:?} vs {b:?}");
        }
        let dy = (a[11] - b[11]).abs();
        for i in [10, 12] {
            assert!(
                (a[i] - b[i]).abs() <= 0.02 * dy + 1e-5,
                "column {i}: {a:?} vs {b:?}"
            );
        }
        assert!(dy <= 0.5 + 1e-6, "{a:?} vs {b:?}");
        moved += (dy > 1e-3) as usize;
    }
    // This street rises ahead: most boxes the ring can measure move.
    assert!(moved >= plain.len() / 4, "{moved} of {} moved", plain.len());
    let _ = std::fs::remove_dir_all(&d);
}
