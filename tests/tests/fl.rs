//! Federated learning live inside the runtime: the real binary, real child processes, FL rounds
//! over iceoryx2 (uploads by request-response, the global model broadcast with history), each
//! run in its own iceoryx2 prefix. Tiny learning sections keep them fast: smoke.toml's first
//! 30 frames train (every 3rd: 10 samples per vehicle), one round of one local epoch.

use invs_tests::*;
use std::time::Duration;

const LEARNING: &str = "enabled = true\nrounds = 1\nlocal_epochs = 1\nmin_clients = 1\n\
    train_every_nth_frame = 3\ntrain_frames_end = 30\nstudents_only = false\n\
    round_timeout_s = 60.0\nlr = 2e-4\nlr_final = 2e-4";

fn start(
    tag: &str,
    learning: &str,
    subst: &[(&str, &str)],
    extra: &[&str],
) -> (std::path::PathBuf, std::process::Child) {
    let dir = temp_dir(tag);
    let cfg = smoke_config(&dir, TestDetector::LearnedUntrained, "");
    with_learning(&cfg, learning, subst);
    let out_dir = dir.join("out");
    let prefix = unique_prefix(tag);
    let child = system(&cfg, &out_dir, &prefix, extra).spawn().unwrap();
    (dir, child)
}

/// How often the report says `node` was restarted.
fn restarts(r: &serde_json::Value, node: &str) -> u64 {
    report_node(r, node)["restarts"].as_u64().unwrap()
}

fn versions(r: &serde_json::Value, phase: &str) -> Vec<(u64, u64)> {
    r["learning"]["lists_by_model_version"][phase]
        .as_object()
        .unwrap_or_else(|| panic!("no {phase} lists: {r:#}"))
        .iter()
        .map(|(v, n)| (v.parse().unwrap(), n.as_u64().unwrap()))
        .collect()
}

#[test]
fn a_learning_run_broadcasts_a_new_model_that_the_test_phase_uses() {
    let _g = serial();
    let (dir, child) = start("fl", LEARNING, &[], &[]);
    let out = wait_with_limit(child, Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("federated learning"), "{stdout}");
    assert!(stdout.contains("frames after FL (test phase)"), "{stdout}");

    let r = read_json(&dir.join("out/report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    let l = &r["learning"];
    assert_eq!(l["final_model_version"], 1, "{l:#}");
    let rounds = l["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 1);
    assert_eq!(rounds[0]["status"], "aggregated");
    let accepted: Vec<u64> = rounds[0]["accepted"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["vehicle"].as_u64().unwrap())
        .collect();
    assert_eq!(
        accepted,
        [0, 1],
        "both vehicles trained and uploaded: {l:#}"
    );
    for a in rounds[0]["accepted"].as_array().unwrap() {
        assert_eq!(a["samples"], 10, "every 3rd of frames 0-29: {a}");
        assert!(
            a["update_norm"].as_f64().unwrap() > 0.0,
            "training moved w_k: {a}"
        );
    }
    assert_capture_complete(l);
    assert!(rounds[0]["global_delta_norm"].as_f64().unwrap() > 0.0);
    assert!(rounds[0]["round_ms"].as_f64().unwrap() > 0.0);
    assert!(l["fl_phase_s"].as_f64().unwrap() > 0.0, "{l:#}");
    assert_eq!(l["uploads_rejected"], 0);
    // Lists carry the version of the model that made them: the pretrained one before the
    // pause, the broadcast g after it, and nothing else.
    // (How many lists a phase has depends on the detector keeping up, which is not what this
    // test is about: a vehicle that skips a stale cloud publishes one list fewer.)
    let train = versions(&r, "train_phase");
    assert_eq!(train.len(), 1, "{l:#}");
    assert_eq!(train[0].0, 0);
    assert!((1..=60).contains(&train[0].1), "{l:#}");
    let test = versions(&r, "test_phase");
    assert_eq!(test.len(), 1, "{l:#}");
    assert_eq!(test[0].0, 1);
    assert!((1..=60).contains(&test[0].1), "{l:#}");
    // AP before and after, each over its own frames.
    let p = &r["ap_by_phase"];
    assert_eq!(p["train_phase"]["frames"], 30, "{p:#}");
    assert_eq!(p["test_phase"]["frames"], 30, "{p:#}");
    assert!(p["test_phase"]["global_map"]["num_gt"].as_u64().unwrap() > 0);
    // The pause is not a frame: no deadline misses came from it.
    assert_eq!(r["frames"], 60);
    assert_eq!(r["unpublished_frames"], 0, "{r:#}");
    // The shadow pass scored the same test-phase frames with w⁰ beside g.
    let s = &r["shadow_w0"];
    assert_eq!(s["status"], "scored", "{s:#}");
    assert_eq!(s["frames"], p["test_phase"]["frames"], "{s:#}");
    assert_eq!(
        s["with_g"], p["test_phase"],
        "g's side is the live test phase"
    );
    assert_eq!(s["scenario_frames"], serde_json::json!([30, 59]), "{s:#}");
    assert_eq!(
        s["with_w0"]["global_map"]["num_gt"], p["test_phase"]["global_map"]["num_gt"],
        "the same truth: {s:#}"
    );
    assert_eq!(
        s["reproduction"]["w0_lists"], 0,
        "every test list came from g"
    );
    assert!(s["own_maps_gain"].get("bev").is_some(), "{s:#}");
    assert!(stdout.contains("learned g against w⁰"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// No round aggregates (every upload is over the norm bound), so the test phase runs w⁰ and
/// the shadow pass, re-creating its clouds from the seeded simulator, must reproduce every
/// list and map of the real nodes bit for bit: the difference is exactly 0.
#[test]
fn without_a_learned_model_the_shadow_pass_reproduces_the_test_phase_exactly() {
    let _g = serial();
    let learning = format!("{LEARNING}\nmax_update_norm = 1e-9");
    let (dir, child) = start("flshadow", &learning, &[], &[]);
    let out = wait_with_limit(child, Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&dir.join("out/report.json"));
    assert_eq!(
        r["learning"]["rounds"][0]["status"], "kept_previous",
        "{r:#}"
    );
    // The version counts closed rounds: g of version 1 is w⁰ kept.
    assert_eq!(versions(&r, "test_phase").len(), 1, "{:#}", r["learning"]);
    let s = &r["shadow_w0"];
    assert_eq!(s["status"], "no_learned_model", "{s:#}");
    assert_eq!(s["frames"], r["ap_by_phase"]["test_phase"]["frames"]);
    let repro = &s["reproduction"];
    let n = repro["w0_lists"].as_u64().unwrap();
    assert!(n > 0, "{s:#}");
    assert_eq!(repro["w0_lists_identical"], n, "{s:#}");
    let maps = repro["w0_maps"].as_u64().unwrap();
    assert!(maps > 0, "{s:#}");
    assert_eq!(repro["w0_maps_identical"], maps, "{s:#}");
    assert!(
        s["with_w0"]["own_maps"]["num_det"].as_u64().unwrap() > 0,
        "w⁰ detects something, so equal lists mean equal clouds: {s:#}"
    );
    assert_eq!(s["with_w0"], s["with_g"], "{s:#}");
    for side in ["own_maps_gain", "global_map_gain"] {
        for ap in ["bev", "3d"] {
            let g = &s[side][ap];
            assert!(g.is_null() || g == 0.0, "{side}.{ap}: {s:#}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every vehicle kept and labelled all 10 training frames of the schedule.
fn assert_capture_complete(l: &serde_json::Value) {
    let capture = l["capture"].as_array().unwrap_or_else(|| panic!("{l:#}"));
    assert_eq!(capture.len(), 2, "{l:#}");
    for (v, c) in capture.iter().enumerate() {
        assert_eq!(c["vehicle"], v as u64, "{c}");
        for (field, want) in [
            ("scheduled", 10),
            ("kept", 10),
            ("lost", 0),
            ("labelled", 10),
            ("unlabelled", 0),
        ] {
            assert_eq!(c[field], want, "{field} of vehicle {v}: {l:#}");
        }
    }
    assert_eq!(l["capture_unreported"], serde_json::json!([]), "{l:#}");
}

/// A detector three frames slow overflows vehicle 1's 2-deep cloud queue on most frames; its
/// training frames travel on their own queue and all 10 still reach its training set.
#[test]
fn a_slow_detector_loses_no_training_frame() {
    let _g = serial();
    let (dir, child) = start("flslow", LEARNING, &[], &["--inject-slow-detector", "1"]);
    let out = wait_with_limit(child, Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&dir.join("out/report.json"));
    let l = &r["learning"];
    assert_capture_complete(l);
    let accepted = l["rounds"][0]["accepted"].as_array().unwrap();
    assert_eq!(accepted.len(), 2, "{l:#}");
    for a in accepted {
        assert_eq!(a["samples"], 10, "{a}");
    }
    // The fault is real: vehicle 1 answered fewer than half of the clouds.
    let lists = |v: usize| r["lists_received"][v].as_u64().unwrap();
    assert!(
        2 * lists(1) < lists(0),
        "vehicle 1 kept up after all: {:?}",
        r["lists_received"]
    );
    assert!(r["vehicle_skipped_clouds"].as_u64().unwrap() > 10, "{r:#}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_nan_upload_is_rejected_and_counted_and_the_round_still_completes() {
    let _g = serial();
    let (dir, child) = start("flnan", LEARNING, &[], &["--inject-nan-upload", "1"]);
    let out = wait_with_limit(child, Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&dir.join("out/report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    let l = &r["learning"];
    let round = &l["rounds"][0];
    assert_eq!(round["status"], "aggregated", "{l:#}");
    assert_eq!(round["accepted"].as_array().unwrap().len(), 1, "{l:#}");
    assert_eq!(round["accepted"][0]["vehicle"], 0);
    assert_eq!(
        round["rejected"],
        serde_json::json!([[1, "non_finite"]]),
        "{l:#}"
    );
    assert_eq!(round["missing"], serde_json::json!([1]));
    assert_eq!(l["uploads_rejected"], 1);
    assert_eq!(l["rejected_by_reason"]["non_finite"], 1);
    assert_eq!(l["final_model_version"], 1);
    // The refused model never reached g: the test phase ran a finite model that detects.
    assert_eq!(versions(&r, "test_phase").len(), 1);
    assert_eq!(
        r["rejected_objects"], 0,
        "no NaN boxes from a NaN model: {r:#}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("non_finite"), "{stdout}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// SIGKILL a vehicle in the test phase: the restarted one gets the latest g from the
/// broadcast's history before its first frame, so no test-phase list comes from the old model.
#[test]
fn a_restarted_vehicle_gets_the_latest_global_model_at_once() {
    let _g = serial();
    let (dir, child) = start("flrst", LEARNING, &[("frames = 60", "frames = 110")], &[]);
    let out_dir = dir.join("out");
    wait_for_text(
        &out_dir.join("logs/world.log"),
        "frame clock resumes",
        Duration::from_secs(60),
    );
    std::thread::sleep(Duration::from_millis(300));
    let pid = node_pid(&out_dir, "vehicle_0", Duration::from_secs(5));
    signal(pid, libc::SIGKILL);
    let out = wait_with_limit(child, Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    assert!(restarts(&r, "vehicle_0") >= 1, "{r:#}");
    let rec = r["recoveries"]
        .as_array()
        .unwrap()
        .iter()
        .find(|x| x["node"] == "vehicle_0")
        .unwrap_or_else(|| panic!("vehicle_0 never came back: {r:#}"))
        .clone();
    assert!(rec["recovered_ms"].as_f64().unwrap() < 1000.0, "{rec}");
    let test = versions(&r, "test_phase");
    assert_eq!(
        test.len(),
        1,
        "a test-phase list came from another model: {:#}",
        r["learning"]
    );
    assert_eq!(test[0].0, 1);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The edge is killed after the rounds, then a vehicle: the restarted edge offers the final g it
/// kept, so the restarted vehicle runs it too (before, it ran the pretrained model).
#[test]
fn a_vehicle_restarted_after_an_edge_restart_still_gets_the_final_model() {
    let _g = serial();
    let (dir, child) = start("flerst", LEARNING, &[("frames = 60", "frames = 200")], &[]);
    let out_dir = dir.join("out");
    wait_for_text(
        &out_dir.join("logs/world.log"),
        "frame clock resumes",
        Duration::from_secs(60),
    );
    std::thread::sleep(Duration::from_millis(300));
    signal(
        node_pid(&out_dir, "edge", Duration::from_secs(5)),
        libc::SIGKILL,
    );
    wait_for_text(
        &out_dir.join("logs/edge.log"),
        "final global model restored",
        Duration::from_secs(20),
    );
    signal(
        node_pid(&out_dir, "vehicle_0", Duration::from_secs(5)),
        libc::SIGKILL,
    );
    let out = wait_with_limit(child, Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    for node in ["edge", "vehicle_0"] {
        assert!(restarts(&r, node) >= 1, "{node}: {r:#}");
    }
    let test = versions(&r, "test_phase");
    assert_eq!(
        test.len(),
        1,
        "a test-phase list came from another model: {:#}",
        r["learning"]
    );
    assert_eq!(test[0].0, 1);
    let _ = std::fs::remove_dir_all(&dir);
}
