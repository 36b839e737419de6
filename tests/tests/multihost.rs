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

#[test]
fn multihost_smoke_runs_across_namespaces_with_signed_object_lists_and_no_clouds_crossing() {
    require_root();
    let _g = serial();
    let dir = temp_dir("mh");
    let cfg = smoke_config(&dir, TestDetector::LearnedUntrained, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("mh");
    // A stale set of a killed run (a pid that does not exist) is removed at the start.
    let stale = "invsmh-999999999-edge";
    let _ = std::process::Command::new("ip")
        .args(["netns", "add", stale])
        .status();
    let child = runtime(
        &cfg,
        &[
            "multihost",
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--duration",
            "6s",
            "--quiet",
            // Vehicle 0's bridge also sends every 10th list forged, replayed and unsigned.
            "--inject-bad-every",
            "10",
        ],
    )
    .spawn()
    .unwrap();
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
    let prefix = unique_prefix("mhkill");
    let child = runtime(
        &cfg,
        &[
            "--set",
            "scenario.frames=240",
            "multihost",
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--duration",
            "10s",
            "--quiet",
        ],
    )
    .spawn()
    .unwrap();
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
    let bridge = r["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["node"] == "bridge_vehicle_1")
        .unwrap();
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
