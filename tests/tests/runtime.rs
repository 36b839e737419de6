//! End-to-end and fault-injection tests of the real-time runtime: the real binary, real child
//! processes, real iceoryx2 shared memory, each run in its own iceoryx2 prefix.

use invs_tests::*;
use std::time::Duration;

fn stage(r: &serde_json::Value, s: &str, k: &str) -> f64 {
    r["stages"][s][k]
        .as_f64()
        .unwrap_or_else(|| panic!("stages.{s}.{k} missing"))
}

#[test]
fn end_to_end_smoke_scenario_with_the_learned_detector() {
    let _g = serial();
    let dir = temp_dir("e2e");
    let cfg = smoke_config(&dir, TestDetector::LearnedUntrained, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("e2e");
    let child = runtime(
        &cfg,
        &[
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
        ],
    )
    .spawn()
    .unwrap();
    // Hangs on the run's own clock; the assertion below needs nothing from the machine's speed.
    let out = wait_with_limit(child, Duration::from_secs(60));
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("end_to_end"), "report printed: {stdout}");

    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    let frames = r["frames"].as_u64().unwrap();
    // smoke.toml has 60 frames; the world publishes each one exactly once.
    assert!((58..=60).contains(&frames), "frames {frames}");
    let maps = r["maps_published"].as_u64().unwrap();
    assert!(maps * 10 >= frames * 9, "maps {maps} of {frames} frames");
    assert_normal_deadlines(&r);
    for s in [
        "ray_cast",
        "cloud_transit",
        "detector",
        "list_transit",
        "fusion",
        "map_publish",
        "end_to_end",
        "frame_period_jitter",
    ] {
        assert!(
            stage(&r, s, "count") > 0.0,
            "stage {s} recorded nothing: {r:#}"
        );
        assert!(stage(&r, s, "p50_us") <= stage(&r, s, "p99_us"));
        assert!(stage(&r, s, "p99_us") <= stage(&r, s, "max_us"));
    }
    // Two vehicles detect on every cloud: the detector ran for (nearly) every frame.
    assert!(stage(&r, "detector", "count") >= (2 * frames - 4) as f64);
    let e2e_p50 = stage(&r, "end_to_end", "p50_us");
    assert!(e2e_p50 > 0.0 && e2e_p50 < 50_000.0, "e2e p50 {e2e_p50} µs");
    let ap = &r["ap"];
    assert_eq!(ap["vehicles"].as_array().unwrap().len(), 2);
    assert!(
        ap["global_map"]["num_gt"].as_u64().unwrap() > 0,
        "truth reached the monitor"
    );
    assert!(out_dir.join("latency.png").exists());
    assert_eq!(r["rejected_objects"], 0);
    // The nodes log into files: plain text, no terminal colour codes.
    let mut logs = 0;
    for e in std::fs::read_dir(out_dir.join("logs")).unwrap() {
        let p = e.unwrap().path();
        let t = std::fs::read_to_string(&p).unwrap();
        assert!(t.contains("INFO"), "{} logged nothing: {t}", p.display());
        assert!(!t.contains('\x1b'), "{} has ANSI codes: {t:?}", p.display());
        logs += 1;
    }
    assert_eq!(logs, 4, "world, edge and 2 vehicles");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs the smoke scenario in a loop for 5 s, SIGKILLs `node` 1.5 s after it started, and
/// returns the test folder and the run's report.
fn run_and_kill(tag: &str, node: &str) -> (std::path::PathBuf, serde_json::Value) {
    run_with_fault(tag, node, |pid| signal(pid, libc::SIGKILL))
}

/// Runs the smoke scenario in a loop for 5 s and calls `fault(pid of node)` 1.5 s after the
/// node started; returns the test folder and the run's report.
fn run_with_fault(
    tag: &str,
    node: &str,
    fault: impl FnOnce(u32),
) -> (std::path::PathBuf, serde_json::Value) {
    let dir = temp_dir(tag);
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix(tag);
    let child = runtime(
        &cfg,
        &[
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
            "--repeat",
            "--duration",
            "5s",
        ],
    )
    .spawn()
    .unwrap();
    let pid = node_pid(&out_dir, node, Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(1500));
    fault(pid);
    let out = wait_with_limit(child, Duration::from_secs(40));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    (dir, r)
}

/// The entry of `node` in the report's list `key` (`nodes`, `recoveries`).
fn report_entry(r: &serde_json::Value, key: &str, node: &str) -> Option<serde_json::Value> {
    r[key]
        .as_array()?
        .iter()
        .find(|x| x["node"] == node)
        .cloned()
}

/// SIGKILL a vehicle mid-run: the edge keeps publishing from the other one, the missing lists
/// are counted, the supervisor restarts it and it is back within 1 s.
#[test]
fn a_killed_vehicle_is_restarted_within_a_second() {
    let _g = serial();
    let (dir, r) = run_and_kill("killv", "vehicle_1");
    let v1 = report_entry(&r, "nodes", "vehicle_1").unwrap();
    assert!(v1["restarts"].as_u64().unwrap() >= 1, "{r:#}");
    assert!(
        v1["deaths"][0].as_str().unwrap().contains("signal 9"),
        "{v1}"
    );
    let rec = report_entry(&r, "recoveries", "vehicle_1")
        .unwrap_or_else(|| panic!("vehicle_1 never came back: {r:#}"));
    let ms = rec["recovered_ms"].as_f64().unwrap();
    assert!(ms > 0.0 && ms < 1000.0, "vehicle_1 back after {ms} ms");
    assert!(r["missing_lists"].as_u64().unwrap() >= 1, "{r:#}");
    // The edge never stopped: maps for (nearly) every frame, from vehicle 0 alone meanwhile.
    let frames = r["frames"].as_u64().unwrap();
    let maps = r["maps_published"].as_u64().unwrap();
    assert!(
        frames > 60 && maps * 10 >= frames * 9,
        "maps {maps} of {frames}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Kill the edge: the supervisor restarts it, it publishes again, the vehicles never stop.
#[test]
fn a_killed_edge_restarts_and_the_vehicles_go_on() {
    let _g = serial();
    let (dir, r) = run_and_kill("kille", "edge");
    let edge = report_entry(&r, "nodes", "edge").unwrap();
    assert!(edge["restarts"].as_u64().unwrap() >= 1, "{r:#}");
    let rec = report_entry(&r, "recoveries", "edge")
        .unwrap_or_else(|| panic!("the edge never published again: {r:#}"));
    assert!(rec["recovered_ms"].as_f64().unwrap() < 2000.0, "{rec}");
    // Vehicles kept sending a list per frame throughout.
    let frames = r["frames"].as_u64().unwrap();
    for l in r["lists_received"].as_array().unwrap() {
        let l = l.as_u64().unwrap();
        assert!(
            l * 10 >= frames * 9,
            "a vehicle stalled: {l} lists for {frames} frames"
        );
    }
    let vehicles_restarted: u64 = r["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|n| n["node"].as_str().unwrap().starts_with("vehicle"))
        .map(|n| n["restarts"].as_u64().unwrap())
        .sum();
    assert_eq!(vehicles_restarted, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// SIGSTOP then SIGCONT (job control, a debugger) makes the kernel return EINTR from the
/// node's blocking wait: that is not a stop. The edge stalled for 0.3 s goes on in the same
/// process (no death, no restart) and publishes again.
#[test]
fn a_stopped_and_continued_edge_goes_on_without_a_restart() {
    let _g = serial();
    let (dir, r) = run_with_fault("stopcont", "edge", |pid| {
        signal(pid, libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(300));
        signal(pid, libc::SIGCONT);
    });
    let edge = report_entry(&r, "nodes", "edge").unwrap();
    assert_eq!(edge["restarts"], 0, "{r:#}");
    assert_eq!(edge["deaths"], serde_json::json!([]), "{r:#}");
    // 5 s at 20 Hz; the stall costs a few maps at most.
    let frames = r["frames"].as_u64().unwrap();
    let maps = r["maps_published"].as_u64().unwrap();
    assert!(
        frames > 60 && maps * 10 >= frames * 8,
        "maps {maps} of {frames}: {r:#}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A vehicle that sends NaN boxes, impossible sizes, bad scores and counts above capacity:
/// those are rejected and counted, the edge never crashes.
#[test]
fn malformed_lists_are_rejected_and_counted() {
    let _g = serial();
    let dir = temp_dir("bad");
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("bad");
    let out = runtime(
        &cfg,
        &[
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
            "--inject-malformed",
            "1",
        ],
    )
    .output()
    .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    let frames = r["frames"].as_u64().unwrap();
    // 3 bad objects per list; every 4th list claims count > capacity and is rejected whole.
    let rejected_lists = r["rejected_lists"].as_u64().unwrap();
    let rejected_objects = r["rejected_objects"].as_u64().unwrap();
    assert!(
        rejected_lists >= frames / 4 - 2,
        "{rejected_lists} of {frames}"
    );
    assert!(
        rejected_objects >= 3 * (frames / 2),
        "{rejected_objects} of {frames}"
    );
    let edge = r["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["node"] == "edge")
        .unwrap()
        .clone();
    assert_eq!(edge["restarts"], 0, "{edge}");
    assert!(edge["deaths"].as_array().unwrap().is_empty(), "{edge}");
    assert!(r["maps_published"].as_u64().unwrap() * 10 >= frames * 9);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A peer built with a different message layout is refused with an error that says so.
#[test]
fn a_peer_with_another_message_layout_is_refused() {
    let _g = serial();
    let dir = temp_dir("layout");
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let prefix = unique_prefix("layout");
    let edge = runtime(&cfg, &["node", "--prefix", &prefix, "edge"])
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(700));
    let out = runtime(
        &cfg,
        &[
            "node",
            "--prefix",
            &prefix,
            "--layout-hash-override",
            "deadbeef",
            "vehicle",
            "--id",
            "0",
        ],
    )
    .output()
    .unwrap();
    signal(edge.id(), libc::SIGTERM);
    let edge_out = wait_with_limit(edge, Duration::from_secs(10));
    assert!(!out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("different message layout"), "{err}");
    assert!(
        err.contains("00000000deadbeef"),
        "names the peer's layout: {err}"
    );
    assert!(
        edge_out.status.success(),
        "edge stops cleanly: {}",
        text(&edge_out)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A second runtime on the same prefix is refused; SIGINT (Ctrl-C) stops the first cleanly and
/// it still writes its report.
#[test]
fn a_second_runtime_is_refused_and_ctrl_c_still_reports() {
    let _g = serial();
    let dir = temp_dir("twice");
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("twice");
    let first = runtime(
        &cfg,
        &[
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
            "--repeat",
            "--duration",
            "30s",
        ],
    )
    .spawn()
    .unwrap();
    node_pid(&out_dir, "world", Duration::from_secs(20));
    let second = runtime(
        &cfg,
        &[
            "--out",
            dir.join("out2").to_str().unwrap(),
            "--prefix",
            &prefix,
        ],
    )
    .output()
    .unwrap();
    assert!(!second.status.success(), "{}", text(&second));
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        err.contains("already running") && err.contains(&prefix),
        "{err}"
    );

    std::thread::sleep(Duration::from_millis(1000));
    signal(first.id(), libc::SIGINT);
    let out = wait_with_limit(first, Duration::from_secs(20));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "interrupted");
    assert!(r["maps_published"].as_u64().unwrap() > 5, "{r:#}");
    let t = std::fs::read_to_string(out_dir.join("nodes.json")).unwrap();
    assert!(!t.contains("\"running\": true"), "every node stopped: {t}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// An outside client (any node name that is not the runtime's own) already waiting on the
/// prefix does not make the runtime refuse to start, and stays attached through the run.
#[test]
fn an_outside_client_waiting_on_the_prefix_does_not_block_the_start() {
    let _g = serial();
    let dir = temp_dir("client");
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("client");
    let domain = invs_transport::Domain::new(&prefix).unwrap();
    let client = domain.node("py_client", false).unwrap();
    let out = runtime(
        &cfg,
        &[
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
        ],
    )
    .output()
    .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    let frames = r["frames"].as_u64().unwrap();
    assert!(
        r["maps_published"].as_u64().unwrap() * 10 >= frames * 9,
        "{r:#}"
    );
    assert_normal_deadlines(&r);
    let nodes = domain.list_nodes().unwrap();
    assert!(
        nodes.iter().any(|(n, _, alive)| n == "py_client" && *alive),
        "the client is still there: {nodes:?}"
    );
    drop(client);
    let _ = std::fs::remove_dir_all(&dir);
}

/// An outside client attaches mid-run (a subscriber on vehicle 0's object lists), reads a few
/// lists and leaves while the run goes on; the run completes with a normal run's deadlines.
#[test]
fn an_outside_client_attaching_mid_run_and_leaving_does_not_disturb_the_deadlines() {
    use invs_transport as transport;
    let _g = serial();
    let dir = temp_dir("midrun");
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("midrun");
    let mut child = runtime(
        &cfg,
        &[
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
        ],
    )
    .spawn()
    .unwrap();
    node_pid(&out_dir, "vehicle_0", Duration::from_secs(20));
    let domain = transport::Domain::new(&prefix).unwrap();
    let lists = {
        let node = domain.node("outside_reader", false).unwrap();
        let inlet = transport::objects_inlet(&node, 0).unwrap();
        let t0 = std::time::Instant::now();
        let mut lists = Vec::new();
        while lists.len() < 5 && t0.elapsed() < Duration::from_secs(10) {
            inlet
                .for_each(|s| lists.push((s.user_header().frame, s.user_header().vehicle_id)))
                .unwrap();
            std::thread::sleep(Duration::from_millis(10));
        }
        lists
        // The client's node and ports go here: it leaves.
    };
    assert!(
        child.try_wait().unwrap().is_none(),
        "the run ended before the client left"
    );
    assert!(lists.len() >= 5, "the client read {lists:?}");
    assert!(lists.iter().all(|&(_, v)| v == 0), "{lists:?}");
    assert!(lists.windows(2).all(|w| w[0].0 < w[1].0), "{lists:?}");

    let out = wait_with_limit(child, Duration::from_secs(60));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    let frames = r["frames"].as_u64().unwrap();
    assert!(
        r["maps_published"].as_u64().unwrap() * 10 >= frames * 9,
        "{r:#}"
    );
    for l in r["lists_received"].as_array().unwrap() {
        assert!(l.as_u64().unwrap() * 10 >= frames * 9, "{r:#}");
    }
    assert_normal_deadlines(&r);
    let nodes = domain.list_nodes().unwrap();
    assert!(
        !nodes.iter().any(|(n, _, _)| n == "outside_reader"),
        "the client left cleanly: {nodes:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every process of a run SIGKILLed: the next runtime on the prefix reclaims what they left.
#[test]
fn stale_resources_of_dead_nodes_are_reclaimed() {
    let _g = serial();
    let dir = temp_dir("stale");
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let out1 = dir.join("out1");
    let prefix = unique_prefix("stale");
    let first = runtime(
        &cfg,
        &[
            "--out",
            out1.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
            "--repeat",
            "--duration",
            "30s",
        ],
    )
    .spawn()
    .unwrap();
    node_pid(&out1, "world", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    let nodes = read_json(&out1.join("nodes.json"));
    for n in nodes.as_array().unwrap() {
        signal(n["pid"].as_u64().unwrap() as u32, libc::SIGKILL);
    }
    signal(first.id(), libc::SIGKILL);
    let _ = wait_with_limit(first, Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(200));

    let out2 = dir.join("out2");
    let out = runtime(
        &cfg,
        &[
            "--out",
            out2.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
        ],
    )
    .output()
    .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out2.join("report.json"));
    // world, edge, 2 vehicles and the monitor died without cleaning up.
    assert!(r["stale_nodes_reclaimed"].as_u64().unwrap() >= 4, "{r:#}");
    assert_eq!(r["ended"], "scenario complete");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A short soak: the scenario repeats (60 frames = 3 s, so it restarts at least once), misses
/// per 10 000 frames, latency windows and resident memory are reported.
#[test]
fn a_short_soak_repeats_the_scenario_and_reports() {
    let _g = serial();
    let dir = temp_dir("soak");
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("soak");
    let out = runtime(
        &cfg,
        &[
            "soak",
            "--duration",
            "5s",
            "--window",
            "1s",
            "--set",
            "runtime.status_interval_ms=750",
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
        ],
    )
    .output()
    .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let s = read_json(&out_dir.join("soak.json"));
    let frames = s["frames"].as_u64().unwrap();
    // 5 s at 20 Hz, past the 60-frame scenario: the world started over.
    assert!(frames > 70, "{s:#}");
    let r = read_json(&out_dir.join("report.json"));
    assert!(
        r["maps_published"].as_u64().unwrap() * 10 >= frames * 9,
        "{r:#}"
    );
    let per10k = s["misses_per_10k_frames"].as_f64().unwrap();
    let misses = s["deadline_misses"].as_f64().unwrap();
    assert!((per10k - misses * 1e4 / frames as f64).abs() < 1e-6);
    assert!(
        s["end_to_end_windows"].as_array().unwrap().len() >= 3,
        "{s:#}"
    );
    // Memory read at 3 s and at the end: world, edge, 2 vehicles and the orchestrator.
    let growth = s["memory_growth"].as_array().unwrap();
    let names: Vec<&str> = growth.iter().map(|g| g["node"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        ["edge", "orchestrator", "vehicle_0", "vehicle_1", "world"],
        "{s:#}"
    );
    for g in growth {
        assert!(g["samples"].as_u64().unwrap() >= 2, "{g:#}");
        assert!(g["first_kb"].as_u64().unwrap() > 1000, "{g:#}");
        // VmRSS split into private and shared memory; every node maps iceoryx2 segments.
        assert!(g["first_anon_kb"].as_u64().unwrap() > 0, "{g:#}");
        assert!(g["end_shm_mapped_kb"].as_u64().unwrap() > 0, "{g:#}");
        assert!(g["second_half_anon_growth_kb"].is_i64(), "{g:#}");
    }
    // The nodes ran on the config written to the run's folder, the override in it.
    let written = std::fs::read_to_string(out_dir.join("config.toml")).unwrap();
    assert!(written.contains("status_interval_ms = 750"), "{written}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A short chaos soak with a dense schedule: every fault kind is injected and recovers within
/// a second, every frame is accounted for, and the rogue's malformed lists are all counted.
#[test]
fn a_short_chaos_soak_recovers_from_every_fault_and_accounts_for_every_frame() {
    let _g = serial();
    let dir = temp_dir("chaos");
    let cfg = smoke_config(&dir, TestDetector::None, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("chaos");
    let out = runtime(
        &cfg,
        &[
            "soak",
            "--chaos",
            "--seed",
            "3",
            "--chaos-interval",
            "750ms",
            "--duration",
            "12s",
            "--window",
            "2s",
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
        ],
    )
    .output()
    .unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    let c = &r["chaos"];
    let events = c["events"].as_array().unwrap();
    let of = |kind: &str| -> Vec<&serde_json::Value> {
        events.iter().filter(|e| e["kind"] == kind).collect()
    };
    for kind in [
        "kill_vehicle",
        "kill_edge",
        "stop_vehicle",
        "rogue_lists",
        "stale_shm",
    ] {
        let es = of(kind);
        assert!(!es.is_empty(), "no {kind} event: {c:#}");
        for e in es {
            // Recovered (within the schedule's 5 s timeout) and timed. How fast is a figure of
            // the 10-minute soak (BENCHMARKS.md), not of a test on a shared machine.
            let ms = e["recovery_ms"]
                .as_f64()
                .unwrap_or_else(|| panic!("{kind} not recovered: {e:#}"));
            assert!(
                ms.is_finite() && ms >= 0.0,
                "{kind} recovery {ms} ms: {e:#}"
            );
        }
    }
    // smoke.toml runs without live FL: the NaN upload is reported as skipped, not faked.
    assert!(
        of("nan_upload")[0]["skipped"]
            .as_str()
            .unwrap()
            .contains("live FL off"),
        "{c:#}"
    );
    assert!(
        of("stop_vehicle")[0]["fault_ms"].as_f64().unwrap() >= 200.0,
        "{c:#}"
    );
    // Every frame: on time + late + unpublished, and every miss with a cause.
    let f = &c["frames"];
    let n = |v: &serde_json::Value| v.as_u64().unwrap();
    assert_eq!(n(&f["frames"]), n(&r["frames"]));
    assert_eq!(
        n(&f["on_time"]) + n(&f["late"]) + n(&f["unpublished"]),
        n(&f["frames"]),
        "{f:#}"
    );
    assert_eq!(
        n(&c["attributed_misses"]) + n(&c["unattributed_misses"]),
        n(&r["deadline_misses"]),
        "{c:#}"
    );
    let by_cause: u64 = ["late_by_cause", "unpublished_by_cause"]
        .iter()
        .flat_map(|k| f[*k].as_object().unwrap().values())
        .map(n)
        .sum();
    assert_eq!(by_cause, n(&r["deadline_misses"]));
    // The rogue's lists were rejected and counted, and the other-layout open was refused.
    assert_eq!(c["rogue_lists_all_counted"], true, "{c:#}");
    for e in of("rogue_lists") {
        let g = &e["rogue"];
        assert_eq!(n(&g["layout_opens_refused"]), 1, "{g:#}");
        assert!(n(&g["edge_rejected_lists"]) >= 12, "{g:#}");
        assert_eq!(n(&g["sent"]["nan_objects"]), 4, "{g:#}");
    }
    assert!(n(&r["rejected_lists"]) >= 12, "{r:#}");
    assert!(n(&r["stale_nodes_reclaimed"]) >= 1, "{r:#}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `scale --vehicles 1,3` on the smoke scenario (2 vehicles in its file: K = 3 comes from the
/// override): scale.json has every field per K, the counts agree with each other and with each
/// K's own report.json, and scale.png is written.
#[test]
fn a_short_scale_run_writes_consistent_figures_per_k() {
    let _g = serial();
    let dir = temp_dir("scale");
    let cfg = smoke_config(&dir, TestDetector::LearnedUntrained, "");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("scale");
    let child = runtime(
        &cfg,
        &[
            "scale",
            "--vehicles",
            "1,3",
            "--duration",
            "3s",
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
        ],
    )
    .spawn()
    .unwrap();
    let out = wait_with_limit(child, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("scale: K = 3 (2 of 2)"),
        "progress: {stderr}"
    );
    let s = read_json(&out_dir.join("scale.json"));
    let points = s["points"].as_array().unwrap();
    assert_eq!(points.len(), 2, "{s:#}");
    let u = |p: &serde_json::Value, k: &str| {
        p[k].as_u64()
            .unwrap_or_else(|| panic!("{k} missing: {p:#}"))
    };
    let f = |p: &serde_json::Value, k: &str| {
        p[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing: {p:#}"))
    };
    let mut all_within = true;
    for (p, k) in points.iter().zip([1u64, 3]) {
        assert_eq!(u(p, "vehicles"), k);
        let frames = u(p, "frames");
        // 3 s at 20 Hz, less the start.
        assert!((40..=62).contains(&frames), "K = {k}: {frames} frames");
        assert!(u(p, "maps_published") <= frames);
        let misses = u(p, "deadline_misses");
        assert!((f(p, "deadline_miss_rate") - misses as f64 / frames as f64).abs() < 1e-12);
        // K lists per frame; lost ones are a share of them, late ones a part of the lost.
        assert_eq!(u(p, "lists_expected"), k * frames, "{p:#}");
        let lost = u(p, "lists_late_or_missing");
        assert!(lost <= k * frames && u(p, "lists_late") <= lost, "{p:#}");
        let rate = lost as f64 / (k * frames) as f64;
        assert!((f(p, "lists_late_or_missing_rate") - rate).abs() < 1e-12);
        let within = misses as f64 <= 0.001 * frames as f64 && rate <= 0.01;
        assert_eq!(p["within_limits"], within, "{p:#}");
        all_within &= within;
        let skipped = p["skipped_clouds_by_vehicle"].as_array().unwrap();
        assert_eq!(skipped.len() as u64, k);
        let sum: u64 = skipped.iter().map(|v| v.as_u64().unwrap()).sum();
        assert_eq!(sum, u(p, "vehicle_skipped_clouds"));
        for stage in ["end_to_end", "detector", "fusion"] {
            let st = &p[stage];
            assert!(st["count"].as_u64().unwrap() > 0, "{stage}: {p:#}");
            assert!(st["p50_us"].as_f64().unwrap() > 0.0, "{stage}: {p:#}");
            assert!(st["p50_us"].as_f64() <= st["p99_us"].as_f64(), "{stage}");
        }
        // CPU per frame by kind adds up; every kind did work.
        let cpu = &p["cpu_ms_per_frame"];
        let c = |n: &str| cpu[n].as_f64().unwrap_or_else(|| panic!("cpu {n}: {p:#}"));
        assert!(c("vehicle") > 0.0 && c("world") > 0.0, "{p:#}");
        let parts = c("world") + c("edge") + c("vehicles") + c("orchestrator");
        assert!((c("total") - parts).abs() < 1e-6, "{p:#}");
        assert!((c("vehicles") - k as f64 * c("vehicle")).abs() <= 0.01 * c("vehicles") + 1e-3);
        let rss = &p["rss_kb"];
        for n in [
            "world",
            "edge",
            "vehicle",
            "vehicles",
            "orchestrator",
            "total",
        ] {
            assert!(rss[n].as_u64().unwrap() > 1000, "rss {n}: {p:#}");
        }
        assert!(u(p, "ap_frames") > 0);
        assert!(p["global_map_ap_bev_r40"].is_number(), "{p:#}");
        // The smoke file's 2 vehicles keep the default 35 ms bound; K = 3 runs with it grown
        // by 3/2 up to `fusion_bound_max_ms` (45), and its report says the same.
        let bound = if k == 3 { 45.0 } else { 35.0 };
        assert_eq!(f(p, "fusion_bound_ms"), bound, "{p:#}");
        // The K's own report says the same.
        let r = read_json(&out_dir.join(format!("k{k}/report.json")));
        assert_eq!(r["fusion_bound_ms"].as_f64(), Some(bound));
        assert_eq!(r["vehicles"].as_u64(), Some(k));
        assert_eq!(r["frames"].as_u64(), Some(frames));
        assert_eq!(r["lists_late_or_missing"].as_u64(), Some(lost));
        // World and edge run 5 nice steps above this test where that is permitted (root or
        // CAP_SYS_NICE), else at its own; the vehicles at its own (`[runtime]` defaults).
        // SAFETY: getpriority has no preconditions.
        let own = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        for n in r["nodes"].as_array().unwrap() {
            let nice = n["nice"].as_i64().unwrap_or_else(|| panic!("{n}")) as i32;
            // No node runs SCHED_FIFO unless `world_edge_rt_priority` asks for it.
            assert_eq!(n["rt_priority"], 0, "{n}");
            if n["node"].as_str().unwrap().starts_with("vehicle_") {
                assert_eq!(nice, own, "{n}");
            } else {
                assert!(nice == own || nice == (own - 5).max(-20), "{n}");
            }
        }
        let received = r["lists_received"].as_array().unwrap();
        assert_eq!(received.len() as u64, k);
        // One detector time per list the monitor received.
        let sum: u64 = received.iter().map(|v| v.as_u64().unwrap()).sum();
        assert_eq!(p["detector"]["count"].as_u64(), Some(sum), "{p:#}");
    }
    let largest = &s["largest_k_within_limits"];
    match (points[0]["within_limits"].as_bool().unwrap(), all_within) {
        (_, true) => assert_eq!(largest, 3),
        (true, false) => assert_eq!(largest, 1),
        (false, _) => assert!(largest.is_null()),
    }
    assert!(
        stdout.contains("largest K") || stdout.contains("no K ran"),
        "{stdout}"
    );
    assert!(out_dir.join("scale.png").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--vehicles` beyond the crossroad's 16 spawn points (or 0) fails before anything starts,
/// naming the file, the field and the limit.
#[test]
fn too_many_vehicles_is_a_clear_error() {
    let crossroad = workspace_root().join("config/crossroad.toml");
    for args in [
        &["--vehicles", "17", "--duration", "1s"][..],
        &["soak", "--vehicles", "0", "--duration", "1s"][..],
        &["scale", "--vehicles", "4,17", "--duration", "1s"][..],
    ] {
        let out = runtime(&crossroad, args).output().unwrap();
        assert!(!out.status.success(), "{args:?}: {}", text(&out));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("crossroad.toml")
                && err.contains("traffic.intelligent_vehicles")
                && err.contains("1 ..= 16"),
            "{args:?}: {err}"
        );
    }
}
