//! `invs-runtime experiment` on the smoke scenario, with the robustness figures: the output
//! files exist and hold what the issue specifies, poisoned uploads never reach the global
//! model, and the σ = 0 point of the pose-noise sweep reproduces the main fusion numbers.

use std::path::{Path, PathBuf};
use std::process::Command;

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn png_size(p: &Path) -> (u32, u32) {
    let (w, h, _) = invs_plot::read_rgb_png(p).unwrap();
    (w, h)
}

#[test]
fn smoke_experiment_writes_the_results_and_figures() {
    let out = std::env::temp_dir().join(format!("invs_experiment_smoke_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let status = Command::new(env!("CARGO_BIN_EXE_invs-runtime"))
        .current_dir(workspace_root())
        .args([
            "experiment",
            "--config",
            "config/smoke.toml",
            "--robustness",
            // The ladder's oracle is w⁰ itself: its rung must equal the source's, and the
            // closed gap (a zero denominator) is undefined.
            "--set",
            "learning.oracle_weights=weights/pretrained.safetensors",
            "--save-models",
        ])
        .arg(out.join("models"))
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());

    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    let schemes = v["schemes"].as_object().unwrap();
    let keys = [
        "no_fusion",
        "edfl",
        "perfect_fl",
        "mean_fusion",
        "max_score_fusion",
        "three_stage",
        "perfect_fl_fusion",
        "edfl_fusion",
    ];
    assert_eq!(schemes.len(), keys.len());
    for k in keys {
        let s = &schemes[k];
        for veh in ["1", "2", "all"] {
            for m in ["bev_r40", "3d_r40"] {
                let x = s[veh][m]
                    .as_f64()
                    .unwrap_or_else(|| panic!("{k}/{veh}/{m}"));
                assert!((0.0..=1.0).contains(&x), "{k}/{veh}/{m} = {x}");
            }
        }
        assert!(s.get("3").is_none(), "the smoke scenario has 2 vehicles");
        let bins = s["all"]["bins"].as_object().unwrap();
        let names: Vec<&str> = bins.keys().map(|s| s.as_str()).collect();
        for b in ["SR", "MR", "LR", "NO", "PO", "LO", "LD", "HD"] {
            assert!(names.contains(&b), "{k}: bin {b} missing");
        }
        assert!(s["1"].get("bins").is_none());
    }
    // Own maps and fused maps see the same truth.
    let gt = |k: &str| schemes[k]["all"]["num_gt"].as_u64().unwrap();
    assert!(gt("no_fusion") > 0);
    assert_eq!(gt("no_fusion"), gt("three_stage"));
    assert_eq!(v["run"]["training_frames_per_vehicle"], 10);

    // The oracle's fused map bounds every fused scheme; each detector alone (objects the
    // vehicle itself sees) scores at least what it scores against the fleet's truth.
    let ap = |x: &serde_json::Value| x["bev_r40"].as_f64().unwrap();
    let ceiling = ap(&v["ceiling"]["three_stage"]);
    assert!(ceiling > 0.9, "oracle fused map {ceiling}");
    for k in [
        "mean_fusion",
        "max_score_fusion",
        "three_stage",
        "edfl_fusion",
    ] {
        assert!(ap(&schemes[k]["all"]) <= ceiling, "{k}");
    }
    let alone = &v["detector_own_visible"];
    for (model, scheme) in [
        ("pretrained", "no_fusion"),
        ("perfect_fl", "perfect_fl"),
        ("edfl", "edfl"),
    ] {
        assert!(
            ap(&alone[model]) >= ap(&schemes[scheme]["all"]),
            "{model}: {} vs {}",
            alone[model],
            schemes[scheme]["all"]
        );
    }

    // The ladder: source, EDFL and perfect FL are the schemes' own numbers; centralised
    // fine-tuning trained smoke.toml's 2 epochs on both vehicles' 10 frames pooled.
    let lad = &v["ladder"];
    for (rung, own, fused) in [
        ("source", "no_fusion", "three_stage"),
        ("edfl", "edfl", "edfl_fusion"),
        ("perfect_fl", "perfect_fl", "perfect_fl_fusion"),
    ] {
        for m in ["bev_r40", "3d_r40"] {
            assert_eq!(lad[rung]["alone"][m], schemes[own]["all"][m], "{rung}/{m}");
            assert_eq!(
                lad[rung]["fused"][m], schemes[fused]["all"][m],
                "{rung}/{m}"
            );
        }
    }
    assert_eq!(lad["source"]["own_visible"], alone["pretrained"]);
    assert_eq!(lad["oracle"], lad["source"], "the oracle here is w⁰");
    assert_eq!(lad["oracle_weights"], "weights/pretrained.safetensors");
    for view in ["alone", "own_visible", "fused"] {
        for m in ["bev", "3d"] {
            assert!(
                lad["closed_gap"][view][m].is_null(),
                "closed gap {view}/{m}"
            );
        }
    }
    let c = &lad["centralised_training"];
    assert_eq!(c["epochs"], 2);
    assert_eq!(c["samples"], 20);
    assert_eq!(c["epoch_mean_loss"].as_array().unwrap().len(), 2);
    for m in ["bev_r40", "3d_r40"] {
        let x = lad["centralised"]["fused"][m].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&x), "centralised fused {m} = {x}");
    }
    // A ratio is a number or undefined, never inf or NaN (JSON could not hold them).
    for r in ["closed_gap", "fl_efficiency"] {
        for view in ["alone", "own_visible", "fused"] {
            for m in ["bev", "3d"] {
                let x = &lad[r][view][m];
                assert!(
                    x.is_null() || x.as_f64().is_some_and(f64::is_finite),
                    "{r}/{view}/{m}: {x}"
                );
            }
        }
    }

    // FL: every round of the clean runs aggregated both vehicles.
    for run in ["perfect_fl", "edfl"] {
        let rounds = v["fl"][run]["rounds"].as_array().unwrap();
        assert_eq!(rounds.len(), 2);
        for r in rounds {
            assert_eq!(r["status"], "aggregated", "{run}: {r}");
            assert_eq!(r["accepted"].as_array().unwrap().len(), 2);
        }
    }
    // --save-models: every trained model loads as a detector, in w⁰'s layout and frame, and
    // none is w⁰ itself.
    let decode = invs_perception::DecodeParams::default();
    let w0 = invs_perception::Detector::from_weights(
        &workspace_root().join("weights/pretrained.safetensors"),
        decode,
    )
    .unwrap();
    for name in ["perfect_fl", "edfl", "centralised"] {
        let path = out.join("models").join(format!("{name}.safetensors"));
        let d = invs_perception::Detector::from_weights(&path, decode)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(d.network_config, w0.network_config, "{name}");
        assert_eq!(d.net.sensor_height_m(), w0.net.sensor_height_m(), "{name}");
        let moved = d
            .net
            .params()
            .iter()
            .zip(w0.net.params())
            .any(|(a, b)| a.data != b.data);
        assert!(moved, "{name} is w⁰");
    }

    // Robustness: NaN and ×100 are refused every round, the median run takes the upload in.
    let rob = &v["robustness"];
    let poison = rob["poison"].as_array().unwrap();
    assert_eq!(poison.len(), 3);
    for p in &poison[..2] {
        assert_eq!(p["poisoned_rejected"], 2, "{p}");
    }
    assert!(poison[0]["reason"].as_str().unwrap().contains("NaN"));
    assert_eq!(poison[2]["poisoned_rejected"], 0);
    // σ = 0 of the sweep is the main experiment's fusion.
    assert_eq!(rob["noise"]["sigmas"].as_array().unwrap().len(), 4);
    for k in ["mean_fusion", "max_score_fusion", "three_stage"] {
        let at0 = &rob["noise"]["methods"][k][0];
        assert_eq!(at0["bev_r40"], schemes[k]["all"]["bev_r40"], "{k}");
        assert_eq!(at0["3d_r40"], schemes[k]["all"]["3d_r40"], "{k}");
    }

    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    for needle in [
        "## AP_BEV @ IoU 0.7 (R40), per vehicle",
        "## The ladder: how much of the gap FL closes",
        "| Oracle (`weights/pretrained.safetensors`) |",
        "| Closed gap | undefined | undefined |",
        "## The paper's claims, checked",
        "Three-stage fusion beats mean and max-score",
        "EDFL and perfect FL beat no FL",
        "FL-based fusion beats every other scheme",
        "EDFL fusion comes close to perfect-FL fusion",
        "## Robustness",
    ] {
        assert!(md.contains(needle), "results.md lacks {needle:?}");
    }
    assert_eq!(png_size(&out.join("ap_by_vehicle.png")), (1500, 980));
    assert_eq!(png_size(&out.join("bins_radar.png")), (1440, 900));
    assert_eq!(png_size(&out.join("pose_noise.png")), (1400, 640));

    // --replot redraws from the JSON alone, and leaves the JSON as the run wrote it.
    let json = std::fs::read(out.join("results.json")).unwrap();
    std::fs::remove_file(out.join("results.md")).unwrap();
    let status = Command::new(env!("CARGO_BIN_EXE_invs-runtime"))
        .current_dir(workspace_root())
        .args(["experiment", "--replot", "--out"])
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    assert_eq!(
        std::fs::read_to_string(out.join("results.md"))
            .unwrap()
            .len(),
        md.len()
    );
    assert!(std::fs::read(out.join("results.json")).unwrap() == json);
    // --replot --notes puts notes written after the run into results.md, not into the JSON.
    let notes = out.join("later_notes.md");
    std::fs::write(&notes, "Chosen after the run: nothing yet.\n").unwrap();
    let status = Command::new(env!("CARGO_BIN_EXE_invs-runtime"))
        .current_dir(workspace_root())
        .args(["experiment", "--replot", "--out"])
        .arg(&out)
        .arg("--notes")
        .arg(&notes)
        .status()
        .unwrap();
    assert!(status.success());
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(md.contains("## Choices made on validation\n\nChosen after the run: nothing yet."));
    assert!(std::fs::read(out.join("results.json")).unwrap() == json);
    std::fs::remove_dir_all(&out).unwrap();
}

/// `experiment` on the smoke scenario with 4 replayed frames of `replay_config` per client.
fn smoke_with_replay(replay_config: &str, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_invs-runtime"))
        .current_dir(workspace_root())
        .args(["experiment", "--config", "config/smoke.toml", "--set"])
        .arg("learning.replay_samples=4")
        .arg("--set")
        .arg(format!("learning.replay_config={replay_config}"))
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn a_missing_replay_scenario_fails_before_any_frame_is_simulated() {
    let out = std::env::temp_dir().join(format!("invs_experiment_replay_{}", std::process::id()));
    let o = smoke_with_replay("config/no_such_scenario.toml", &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{stderr}");
    assert!(
        stderr.contains("learning.replay_config = config/no_such_scenario.toml"),
        "{stderr}"
    );
    assert!(!out.join("results.json").exists());
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn replayed_frames_reach_every_client() {
    let out =
        std::env::temp_dir().join(format!("invs_experiment_replay_ok_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let o = smoke_with_replay("config/smoke.toml", &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    // smoke.toml trains on every 3rd of frames 0-29: 10 own frames, plus the 4 replayed.
    for run in ["edfl", "perfect_fl"] {
        assert_eq!(
            v["fl"][run]["samples_per_client"],
            serde_json::json!([14, 14]),
            "{run}"
        );
    }
    assert_eq!(v["run"]["replay_samples"], 4);
    // No learning.oracle_weights here: the oracle rung is absent, not an error; the centralised
    // rung pools the same samples as perfect FL (with the replayed ones).
    let lad = &v["ladder"];
    assert!(lad["oracle"].is_null(), "{lad}");
    assert_eq!(lad["oracle_absent"], "no learning.oracle_weights");
    assert_eq!(lad["centralised_training"]["samples"], 28);
    assert!(lad["centralised"]["alone"]["bev_r40"].is_f64(), "{lad}");
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    assert!(
        md.contains(
            "every vehicle also trains on 4 labelled pretraining frames of `config/smoke.toml`"
        ),
        "{md}"
    );
    std::fs::remove_dir_all(&out).unwrap();
}

/// `experiment --labels-only` stops after the labels: labels.json and no results; the label
/// refinement changes EDFL boxes, never the perfect labels, and the recall by body type covers
/// every perfect label.
#[test]
fn labels_only_reports_the_labels_with_and_without_refinement() {
    let run = |name: &str, sets: &[&str]| {
        let out = std::env::temp_dir().join(format!(
            "invs_experiment_labels_{name}_{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&out);
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_invs-runtime"));
        cmd.current_dir(workspace_root()).args([
            "experiment",
            "--config",
            "config/smoke.toml",
            "--labels-only",
        ]);
        for s in sets {
            cmd.args(["--set", s]);
        }
        let o = cmd.arg("--out").arg(&out).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stdout).contains("precision / recall"));
        assert!(!out.join("results.json").exists());
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("labels.json")).unwrap())
                .unwrap();
        // One line per perfect label, its best EDFL label beside it.
        let pairs: Vec<serde_json::Value> = std::fs::read_to_string(out.join("label_pairs.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(pairs.len() as u64, v["perfect_labels"].as_u64().unwrap());
        let covered_07 = pairs
            .iter()
            .filter(|p| p["bev_iou"].as_f64().unwrap() > 0.7)
            .count() as u64;
        let by_kind_07: u64 = v["edfl_recall_by_kind"]
            .as_object()
            .unwrap()
            .values()
            .map(|k| k["covered_07"].as_u64().unwrap())
            .sum();
        assert_eq!(
            covered_07, by_kind_07,
            "the pairs are the per-type counts' labels"
        );
        assert!(
            pairs
                .iter()
                .all(|p| p["edfl"].is_null() == (p["bev_iou"].as_f64() == Some(0.0)))
        );
        // A perfect label is an object with at least kd_min_points (5) of the vehicle's points.
        assert!(
            pairs.iter().all(|p| p["own_points"].as_u64() >= Some(5)),
            "{:?}",
            pairs.iter().find(|p| p["own_points"].as_u64() < Some(5))
        );
        let _ = std::fs::remove_dir_all(&out);
        v
    };
    let plain = run("plain", &[]);
    let refined = run(
        "refined",
        &["learning.kd_refine=true", "learning.kd_discover=true"],
    );
    let n = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap();
    assert!(n(&plain, "perfect_labels") > 0);
    assert_eq!(n(&plain, "perfect_labels"), n(&refined, "perfect_labels"));
    assert_eq!(n(&plain, "edfl_refined"), 0);
    assert!(n(&refined, "edfl_refined") > 0, "{refined}");
    let by_kind = plain["edfl_recall_by_kind"].as_object().unwrap();
    let total: u64 = by_kind
        .values()
        .map(|k| k["perfect"].as_u64().unwrap())
        .sum();
    assert_eq!(total, n(&plain, "perfect_labels"));
}
