//! The system across hosts: `invs-runtime multihost` on the smoke scenario, K + 1 network
//! namespaces, zenoh between them, signed messages. Needs root (CI runs as root); without it
//! the test fails saying so, it never passes silently.

use invs_tests::*;
use std::time::Duration;

fn require_root() {
    // SAFETY: geteuid has no preconditions.
    let uid = unsafe { libc::geteuid() };
    assert_eq!(
        uid, 0,
        "the multi-host test needs root (it creates network namespaces and veth pairs); run \
         `cargo test -p invs-tests --test multihost` as root, as CI does"
    );
}

fn our_namespaces() -> Vec<String> {
    let out = std::process::Command::new("ip")
        .args(["netns", "list"])
        .output()
        .expect("ip netns list");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .filter(|n| n.starts_with("invsmh-"))
        .map(str::to_string)
        .collect()
}

/// Starts `multihost` on `cfg` with its output in `out_dir` under a fresh prefix: `before`
/// goes before the command (`--set …`), `extra` after its own `--out`, `--prefix`, `--quiet`.
fn multihost(
    cfg: &std::path::Path,
    tag: &str,
    out_dir: &std::path::Path,
    before: &[&str],
    extra: &[&str],
) -> std::process::Child {
    let prefix = unique_prefix(tag);
    let mut args: Vec<&str> = before.to_vec();
    args.extend([
        "multihost",
        "--out",
        out_dir.to_str().unwrap(),
        "--prefix",
        &prefix,
        "--quiet",
    ]);
    args.extend_from_slice(extra);
    runtime(cfg, &args).spawn().unwrap()
}

#[test]
fn multihost_smoke_runs_across_namespaces_with_signed_object_lists_and_no_clouds_crossing() {
    require_root();
    let _g = serial();
    let dir = temp_dir("mh");
    let cfg = smoke_config(&dir, TestDetector::LearnedUntrained, "");
    let out_dir = dir.join("out");
    // A stale set of a killed run (a pid that does not exist) is removed at the start.
    let stale = "invsmh-999999999-edge";
    let _ = std::process::Command::new("ip")
        .args(["netns", "add", stale])
        .status();
    // Vehicle 0's bridge also sends every 10th list forged, replayed and unsigned.
    let child = multihost(
        &cfg,
        "mh",
        &out_dir,
        &[],
        &["--duration", "6s", "--inject-bad-every", "10"],
    );
    let pid = child.id();
    let out = wait_with_limit(child, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(stale),
        "the stale namespace was named as removed: {stderr}"
    );
    let left = our_namespaces();
    assert!(
        left.iter()
            .all(|n| !n.starts_with(&format!("invsmh-{pid}-")) && n != stale),
        "namespaces left behind: {left:?}"
    );

    let r = read_json(&out_dir.join("report.json"));
    let frames = r["frames"].as_u64().unwrap();
    assert!(frames >= 40, "frames {frames} in 6 s at 20 Hz: {r:#}");
    let maps = r["maps_published"].as_u64().unwrap();
    assert!(maps * 10 >= frames * 9, "maps {maps} of {frames} frames");
    assert_normal_deadlines(&r);
    let n = &r["network"];
    assert_eq!(n["transport"], "zenoh", "{n:#}");
    assert_eq!(n["hosts"].as_array().unwrap().len(), 3, "edge + 2 vehicles");
    for h in n["hosts"].as_array().unwrap() {
        assert!(
            h["namespace"].as_str().unwrap().starts_with("invsmh-"),
            "{h}"
        );
    }
    assert_eq!(n["point_cloud_bytes_crossing_hosts"], 0, "{n:#}");
    assert!(n["missing_stats"].as_array().unwrap().is_empty(), "{n:#}");
    for v in ["vehicle_0", "vehicle_1"] {
        let b = &n["bytes_per_frame"][v];
        let sent = b["sent_bytes_per_frame"].as_f64().unwrap();
        let raw = b["raw_cloud_bytes_per_frame"].as_f64().unwrap();
        assert!(sent > 0.0 && raw > 0.0, "{v}: {b}");
        assert!(
            sent * 20.0 < raw,
            "{v}: object lists ({sent} B) ≪ the cloud ({raw} B)"
        );
        let l = &n["latency"][format!("{v}->edge")];
        assert!(l["messages"].as_u64().unwrap() > 0, "{n:#}");
        assert!(l["p50_us"].as_f64().unwrap() <= l["p99_us"].as_f64().unwrap());
        assert!(
            n["latency"][format!("edge->{v}")]["messages"]
                .as_u64()
                .unwrap()
                > 0
        );
    }
    // The injected bad lists were refused and counted at the edge, and the run went on.
    let rej = &n["rejected_by_host"]["edge"];
    for kind in ["forged", "replayed", "unsigned"] {
        assert!(rej[kind].as_u64().unwrap() > 0, "{kind}: {rej}");
    }
    // Every vehicle's lists reached the edge's fusion: both vehicles' list transit recorded.
    assert!(r["stages"]["list_transit"]["count"].as_f64().unwrap() >= (2 * frames / 2) as f64);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_vehicle_hosts_bridge_is_restarted_and_its_lists_come_back() {
    require_root();
    let _g = serial();
    let dir = temp_dir("mhkill");
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let out_dir = dir.join("out");
    let child = multihost(
        &cfg,
        "mhkill",
        &out_dir,
        &["--set", "scenario.frames=240"],
        &["--duration", "10s"],
    );
    // Once frames flow, SIGKILL vehicle 1's bridge (its host's only link to the edge).
    let pid = node_pid(&out_dir, "bridge_vehicle_1", Duration::from_secs(30));
    wait_for_text(
        &out_dir.join("logs/bridge_vehicle_1.log"),
        "bridge ready",
        Duration::from_secs(30),
    );
    std::thread::sleep(Duration::from_secs(3));
    signal(pid, libc::SIGKILL);
    let out = wait_with_limit(child, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    let bridge = report_node(&r, "bridge_vehicle_1");
    assert_eq!(bridge["restarts"], 1, "{bridge}");
    // The restarted bridge's lists reached the edge (its counters start above its
    // predecessor's, so none was taken for a replay).
    let n = &r["network"];
    assert!(
        n["bytes_per_frame"]["vehicle_1"]["sent"]["invs/vehicle_1/objects"]["messages"]
            .as_u64()
            .unwrap()
            > 20,
        "{n:#}"
    );
    assert_eq!(n["rejected"]["replayed"], 0, "{n:#}");
    let frames = r["frames"].as_u64().unwrap();
    let maps = r["maps_published"].as_u64().unwrap();
    assert!(
        frames >= 150 && maps * 10 >= frames * 9,
        "{frames} frames, {maps} maps"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Live FL across hosts: g goes down to every vehicle host, each vehicle trains on the clouds
/// its own host cast and the global maps that crossed (EDFL labels), its upload w_k goes up
/// through the bridges and the edge's ack comes back, and the test phase runs the new g.
#[test]
fn federated_learning_runs_across_hosts_with_the_model_and_uploads_signed() {
    require_root();
    let _g = serial();
    let dir = temp_dir("mhfl");
    let cfg = smoke_config(&dir, TestDetector::LearnedUntrained, "");
    with_learning(
        &cfg,
        "enabled = true\nrounds = 1\nlocal_epochs = 1\nmin_clients = 1\n\
         train_every_nth_frame = 3\ntrain_frames_end = 30\nstudents_only = false\n\
         round_timeout_s = 60.0\nlr = 2e-4\nlr_final = 2e-4",
        &[],
    );
    let out_dir = dir.join("out");
    let child = multihost(&cfg, "mhfl", &out_dir, &[], &[]);
    let out = wait_with_limit(child, Duration::from_secs(150));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    let l = &r["learning"];
    assert_eq!(l["final_model_version"], 1, "{l:#}");
    let rounds = l["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 1, "{l:#}");
    assert_eq!(rounds[0]["status"], "aggregated", "{l:#}");
    let accepted: Vec<u64> = rounds[0]["accepted"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["vehicle"].as_u64().unwrap())
        .collect();
    assert_eq!(accepted, [0, 1], "both remote vehicles uploaded: {l:#}");
    for a in rounds[0]["accepted"].as_array().unwrap() {
        assert_eq!(
            a["samples"], 10,
            "every 3rd of frames 0-29, cast on its own host: {a}"
        );
        assert!(a["update_norm"].as_f64().unwrap() > 0.0, "{a}");
    }
    // Every training frame was kept on its vehicle's host and got its label from a global
    // map that crossed.
    for c in l["capture"].as_array().unwrap() {
        for (field, want) in [("scheduled", 10), ("kept", 10), ("labelled", 10)] {
            assert_eq!(c[field], want, "{field}: {c}");
        }
    }
    // The test phase ran the new g (its first lists may still come from the old model while
    // g crosses: the model and the frame ticks travel on different zenoh channels).
    let test: std::collections::BTreeMap<String, u64> =
        serde_json::from_value(l["lists_by_model_version"]["test_phase"].clone()).unwrap();
    let new = test.get("1").copied().unwrap_or(0);
    let all: u64 = test.values().sum();
    assert!(
        all > 0 && new * 10 >= all * 9,
        "test-phase lists by version {test:?}"
    );
    assert!(test.keys().all(|v| v == "0" || v == "1"), "{test:?}");

    let n = &r["network"];
    assert_eq!(n["point_cloud_bytes_crossing_hosts"], 0, "{n:#}");
    assert_eq!(n["rejected"]["forged"], 0, "{n:#}");
    let fl = &n["fl_traffic"];
    let model = |host: &str, dir: &str| {
        fl[host][dir]["invs/edge/global_model"]["messages"]
            .as_u64()
            .unwrap_or(0)
    };
    // Two broadcasts (round 0 and the final g), put once by the edge, received by each host.
    assert_eq!(model("edge", "sent"), 2, "{fl:#}");
    for v in 0..2 {
        let host = format!("vehicle_{v}");
        assert_eq!(model(&host, "received"), 2, "{fl:#}");
        let up = &fl[&host]["sent"][format!("invs/edge/fl_upload/vehicle_{v}")];
        assert_eq!(up["messages"], 1, "{fl:#}");
        assert!(
            up["bytes"].as_u64().unwrap() > 100_000,
            "w_k is the whole model: {up}"
        );
        assert_eq!(
            fl["edge"]["sent"][format!("invs/edge/fl_upload/vehicle_{v}/ack")]["messages"],
            1,
            "{fl:#}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A link 50 ms slow for the first 5 s of the run, then healed: the lists of that time are
/// late or shed (counted), the maps still go out on time, and once the link heals the lists
/// reach the fusion again.
#[test]
fn a_slow_link_that_heals_costs_lists_only_while_it_is_slow() {
    require_root();
    let _g = serial();
    let dir = temp_dir("mhheal");
    let cfg = smoke_config(&dir, TestDetector::LearnedUntrained, "");
    let out_dir = dir.join("out");
    let child = multihost(
        &cfg,
        "mhheal",
        &out_dir,
        &["--set", "scenario.frames=240"],
        &[
            "--duration",
            "12s",
            "--delay-ms",
            "50",
            "--impair-for",
            "5s",
            "--no-eval",
        ],
    );
    let out = wait_with_limit(child, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("link healed 5 s after the start"),
        "{}",
        text(&out)
    );
    let r = read_json(&out_dir.join("report.json"));
    assert_normal_deadlines(&r);
    let w = r["lists_by_window"].as_array().unwrap();
    assert!(w.len() >= 2, "{w:?}");
    let lost = |i: usize| {
        w[i]["lists_late_or_missing"].as_f64().unwrap() / w[i]["lists_expected"].as_f64().unwrap()
    };
    // The first window (frames from ~1.5 s after the command's start) is mostly slow link;
    // the second is all healed.
    assert!(lost(0) > 0.5, "lists lost while the link was slow: {w:?}");
    assert!(lost(1) < 0.1, "lists lost after it healed: {w:?}");
    let inj = &r["network"]["injected"]["vehicle_0"];
    assert!(inj["delayed"].as_u64().unwrap() > 0, "{inj}");
    assert!(inj["until_realtime_ns"].as_u64().unwrap() > 0, "{inj}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Many edges and a cloud: three edges, each with its own fleet (its own scenario seed) and
/// its own FL rounds, and a cloud host that averages the edges' models (by samples) after
/// every edge round. Every edge round and every cloud round aggregates and the vehicles' test
/// phase runs on the cloud's model; edge 2's link to the cloud goes down after the first cloud
/// round: the second closes without it (gone: no heartbeat) and averages the other two, and
/// edge 2 keeps its own g once its wait for the cloud times out. No cloud crosses a host.
#[test]
fn three_edges_and_a_cloud_average_every_round_and_a_missing_edge_does_not_stop_the_cloud() {
    require_root();
    let _g = serial();
    let dir = temp_dir("mhedges");
    let cfg = smoke_config(&dir, TestDetector::LearnedUntrained, "");
    with_learning(
        &cfg,
        "enabled = true\nrounds = 2\nlocal_epochs = 1\nmin_clients = 1\n\
         train_every_nth_frame = 3\ntrain_frames_end = 30\nstudents_only = false\n\
         round_timeout_s = 60.0\nlr = 2e-4\nlr_final = 2e-4\nshadow_w0 = false\n\
         cloud_every_rounds = 1\ncloud_timeout_s = 15.0",
        &[],
    );
    let out_dir = dir.join("out");
    let child = multihost(
        &cfg,
        "mhedges",
        &out_dir,
        &[],
        // Edge 2's host takes its link to the cloud down (`ip link set … down`) once the
        // first cloud model reached it: before its second upload.
        &[
            "--edges",
            "3",
            "--vehicles",
            "1",
            "--no-eval",
            "--inject-cloud-link-down-after",
            "2:1",
        ],
    );
    let pid = child.id();
    let out = wait_with_limit(child, Duration::from_secs(240));
    assert!(out.status.success(), "{}", text(&out));
    let left = our_namespaces();
    assert!(
        left.iter()
            .all(|n| !n.starts_with(&format!("invsmh-{pid}-"))),
        "namespaces left behind: {left:?}"
    );

    let r = read_json(&out_dir.join("multi_edge.json"));
    let rounds = r["cloud_rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2, "{r:#}");
    let edges_of = |round: &serde_json::Value, field: &str| -> Vec<u64> {
        round[field]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a.get("edge").unwrap_or(a).as_u64().unwrap())
            .collect()
    };
    for c in rounds {
        assert_eq!(c["status"], "aggregated", "{c:#}");
        assert!(c["rejected"].as_array().unwrap().is_empty(), "{c:#}");
    }
    assert_eq!(edges_of(&rounds[0], "accepted"), [0, 1, 2], "{r:#}");
    assert_eq!(edges_of(&rounds[1], "accepted"), [0, 1], "{r:#}");
    assert_eq!(edges_of(&rounds[1], "missing"), [2], "{r:#}");
    assert_eq!(
        edges_of(&rounds[1], "gone"),
        [2],
        "edge 2 gone, not waited for: {r:#}"
    );
    assert!(
        rounds[1]["round_s"].as_f64().unwrap() < 15.0,
        "the round did not wait for edge 2 until the timeout: {r:#}"
    );
    for a in rounds[0]["accepted"].as_array().unwrap() {
        assert_eq!(a["samples"], 10, "one vehicle's 10 training frames: {a}");
    }

    let edges = r["per_edge"].as_array().unwrap();
    assert_eq!(edges.len(), 3);
    let mut seeds = Vec::new();
    for e in edges {
        assert_eq!(e["ended"], "scenario complete", "{e:#}");
        seeds.push(e["scenario_seed"].as_u64().unwrap());
        // Every edge round aggregated its vehicle's upload.
        let er = e["rounds"].as_array().unwrap();
        assert_eq!(er.len(), 2, "{e:#}");
        assert!(er.iter().all(|x| x["status"] == "aggregated"), "{e:#}");
        assert_eq!(e["point_cloud_bytes_crossing_hosts"], 0, "{e:#}");
    }
    seeds.dedup();
    assert_eq!(seeds.len(), 3, "each edge its own fleet: {seeds:?}");
    // Edges 0 and 1 end on the second cloud model; their test phase ran on it.
    for e in &edges[..2] {
        assert_eq!(e["final_model_version"], 100_002, "{e:#}");
        assert_eq!(e["final_model_from_cloud"], true, "{e:#}");
        let test: std::collections::BTreeMap<String, u64> =
            serde_json::from_value(e["test_lists_by_model_version"].clone()).unwrap();
        let cloud = test.get("100002").copied().unwrap_or(0);
        let all: u64 = test.values().sum();
        assert!(
            all > 0 && cloud * 10 >= all * 9,
            "test-phase lists by version {test:?}"
        );
    }
    // Edge 2 got the first cloud model, then kept its own g after the timeout.
    assert_eq!(edges[2]["final_model_version"], 2, "{:#}", edges[2]);

    assert_eq!(r["point_cloud_bytes_crossing_hosts"], 0, "{r:#}");
    assert_eq!(r["cloud_rejected"]["forged"], 0, "{r:#}");
    let links = &r["links"];
    for e in 0..3 {
        let l = &links[format!("edge_{e}<->cloud")];
        assert!(
            l["up_bytes_per_round"].as_f64().unwrap() > 100_000.0,
            "an edge's model is the whole model: {l}"
        );
        let v = &links[format!("edge_{e}/vehicle_0<->edge_{e}")];
        assert!(v["up_bytes_per_round"].as_f64().unwrap() > 100_000.0, "{v}");
        assert!(
            v["down_bytes_per_round"].as_f64().unwrap() > 100_000.0,
            "{v}"
        );
    }
    assert!(
        links["edge_0<->cloud"]["down_bytes_per_round"]
            .as_f64()
            .unwrap()
            > 100_000.0,
        "{links:#}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
