//! Record → read back → replay, with the real binary: a smoke run recorded with `--record` (and
//! at the same time by `invs-runtime record` attached from outside), read back by the Rust
//! reader and the Python `mcap` package, the edge and a vehicle replayed `--verify` (N/N), a
//! tampered, a truncated and an other-layout recording refused, and a recording that cannot be
//! written stopping without stopping the run.

use invs_record::reader::Recording;
use invs_record::{RecordingMeta, Stream, writer};
use invs_tests::*;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

fn smoke() -> std::path::PathBuf {
    workspace_root().join("config/smoke.toml")
}

fn replay(rec: &Path, args: &[&str]) -> std::process::Output {
    let mut c = Command::new(runtime_bin());
    c.arg("replay").arg(rec).args(args);
    c.current_dir(workspace_root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    wait_with_limit(c.spawn().unwrap(), Duration::from_secs(120))
}

/// A smoke run recorded with `--record` into `dir`/R.mcap (more run flags in `extra`).
fn record_smoke(dir: &Path, name: &str, extra: &[&str]) -> std::path::PathBuf {
    let rec_path = dir.join("R.mcap");
    let out_dir = dir.join("out");
    let prefix = unique_prefix(name);
    let mut args = vec![
        "--record",
        rec_path.to_str().unwrap(),
        "--out",
        out_dir.to_str().unwrap(),
        "--prefix",
        &prefix,
        "--quiet",
    ];
    args.extend(extra);
    let run = runtime(&smoke(), &args).spawn().unwrap();
    let out = wait_with_limit(run, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));
    rec_path
}

/// `rec`'s raw messages written into a new recording at `to`, each passed through `edit`,
/// with `meta` (the Rust writer, as the recorder writes).
fn rewrite(
    rec: &Recording,
    to: &Path,
    meta: RecordingMeta,
    mut edit: impl FnMut(usize, &mut invs_record::reader::RawMessage),
) {
    let mut o = writer::Options::new(to, meta);
    o.views = false;
    let (mut cap, w) = writer::start(o).unwrap();
    for (i, m) in rec.raw.iter().enumerate() {
        let mut m = m.clone();
        edit(i, &mut m);
        while !cap.push(
            m.stream,
            m.log_time_ns,
            m.publish_time_ns,
            &m.header,
            &m.payload,
        ) {
            assert!(cap.stopped().is_none(), "{:?}", cap.stopped());
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    drop(cap);
    let s = w.finish();
    assert!(s.error.is_none(), "{:?}", s.error);
}

#[test]
fn a_recorded_smoke_run_reads_back_and_replays_identically() {
    let _g = serial();
    let dir = temp_dir("rec");
    let rec_path = dir.join("R.mcap");
    let attached_path = dir.join("attached.mcap");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("rec");
    // An outside recorder attached before the run starts (it is no runtime node).
    let attached = runtime(
        &smoke(),
        &[
            "record",
            "--prefix",
            &prefix,
            "--out",
            attached_path.to_str().unwrap(),
        ],
    )
    .spawn()
    .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let run = runtime(
        &smoke(),
        &[
            "--record",
            rec_path.to_str().unwrap(),
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
        ],
    )
    .spawn()
    .unwrap();
    let out = wait_with_limit(run, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));
    signal(attached.id(), libc::SIGINT);
    let att = wait_with_limit(attached, Duration::from_secs(30));
    assert!(att.status.success(), "{}", text(&att));

    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    let frames = r["frames"].as_u64().unwrap();
    let maps = r["maps_published"].as_u64().unwrap();
    let recording = &r["recording"];
    assert!(recording["error"].is_null(), "{recording:#}");
    assert_eq!(recording["dropped"], 0, "{recording:#}");
    let counts = &recording["messages"];
    // Message counts match the report's frames: one tick, one truth, one cloud per vehicle
    // and frame, one map per published map.
    assert_eq!(
        counts["invs/world/tick"].as_u64(),
        Some(frames),
        "{counts:#}"
    );
    assert_eq!(
        counts["invs/world/truth"].as_u64(),
        Some(frames),
        "{counts:#}"
    );
    assert_eq!(
        counts["invs/edge/global_map"].as_u64(),
        Some(maps),
        "{counts:#}"
    );
    for k in 0..2 {
        assert_eq!(
            counts[format!("invs/world/vehicle_{k}/points")].as_u64(),
            Some(frames),
            "{counts:#}"
        );
        assert_eq!(
            counts[format!("/view/vehicle_{k}/points")].as_u64(),
            Some(frames),
            "{counts:#}"
        );
    }
    assert_eq!(counts["/view/global_map"].as_u64(), Some(maps));

    // The Rust reader.
    let rec = Recording::read(&rec_path).unwrap();
    assert!(rec.damage.is_none(), "{:?}", rec.damage);
    assert_eq!(rec.of(Stream::GlobalMap).count() as u64, maps);
    for (schema, n) in [
        ("foxglove.PointCloud", 2),
        ("foxglove.SceneUpdate", 2 + 2),
        ("foxglove.FrameTransforms", 2),
    ] {
        let got = rec.channels.iter().filter(|c| c.schema == schema).count();
        assert_eq!(got, n, "{schema} channels: {:?}", rec.channels);
    }
    let raw = rec
        .channels
        .iter()
        .find(|c| c.topic == "invs/vehicle_0/objects")
        .unwrap();
    assert_eq!(raw.metadata["invs.type"], "invs::ObjectList");
    assert_eq!(
        raw.metadata["invs.layout"],
        format!("{:016x}", invs_msgs_layout())
    );

    // The attached recorder saw the same maps.
    let att = Recording::read(&attached_path).unwrap();
    assert!(att.damage.is_none(), "{:?}", att.damage);
    assert_eq!(att.of(Stream::GlobalMap).count() as u64, maps);

    // The Python `mcap` and `protobuf` packages (tests/run.sh installs them).
    require_tool(
        "python3",
        &["-c", "import mcap, google.protobuf; print('mcap ok')"],
        "mcap ok",
        "python3 -m pip install mcap protobuf==7.37.1",
    );
    let py = Command::new("python3")
        .arg(workspace_root().join("examples/python/read_recording.py"))
        .arg(&rec_path)
        .output()
        .unwrap();
    assert!(py.status.success(), "{}", text(&py));
    let py = String::from_utf8_lossy(&py.stdout).into_owned();
    let v: serde_json::Value = serde_json::from_str(&py).unwrap();
    let t = &v["topics"];
    assert_eq!(
        t["invs/edge/global_map"]["count"].as_u64(),
        Some(maps),
        "{t:#}"
    );
    assert_eq!(
        t["invs/world/tick"]["count"].as_u64(),
        Some(frames),
        "{t:#}"
    );
    assert_eq!(t["/view/vehicle_0/points"]["schema"], "foxglove.PointCloud");
    assert_eq!(t["/view/global_map"]["schema"], "foxglove.SceneUpdate");
    assert_eq!(t["/view/truth"]["schema"], "foxglove.SceneUpdate");
    assert_eq!(t["/tf/vehicle_1"]["schema"], "foxglove.FrameTransforms");
    assert_eq!(v["clouds_checked"].as_u64(), Some(2 * frames));
    let py_frames: Vec<u64> = v["map_frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_u64().unwrap())
        .collect();
    assert!(py_frames.windows(2).all(|w| w[0] < w[1]), "{py_frames:?}");

    // Replay: the edge and a vehicle, N/N.
    let o = replay(&rec_path, &["--only", "edge", "--verify", "--rate", "max"]);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        s.contains(&format!(
            "replayed {maps} frames, {maps}/{maps} global maps identical"
        )),
        "{s}"
    );
    let o = replay(
        &rec_path,
        &["--only", "vehicle_1", "--verify", "--rate", "max"],
    );
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", text(&o));
    // Every list the live vehicle sent (a loaded machine may make it shed a cloud, so that can
    // be fewer than the frames).
    let lists = rec.of(Stream::Objects(1)).count();
    assert!(
        lists as u64 >= frames * 9 / 10,
        "{lists} lists of {frames} frames"
    );
    assert!(
        s.contains(&format!(
            "replayed {lists} frames, {lists}/{lists} object lists identical"
        )),
        "{s}"
    );

    // Pictures from the recording: one PNG per frame, truth black and the fused map red.
    let frames_dir = dir.join("frames");
    let mut c = Command::new(runtime_bin());
    c.args(["render", "--recording"])
        .arg(&rec_path)
        .args(["--frames", "20-22", "--px-per-m", "4", "--out"])
        .arg(&frames_dir)
        .current_dir(workspace_root())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let o = wait_with_limit(c.spawn().unwrap(), Duration::from_secs(60));
    assert!(o.status.success(), "{}", text(&o));
    let printed = String::from_utf8_lossy(&o.stdout);
    let recorded = rec.frames();
    for f in 20..=22 {
        let p = frames_dir.join(format!("frame_{f:06}.png"));
        let (w, h, rgb) = invs_plot::read_rgb_png(&p).unwrap();
        // The 160 m × 4 px/m map, a title above it and the legend beside it.
        assert!(w > 640 && h > 640, "{}: {w}×{h}", p.display());
        let px = |c: [u8; 3]| rgb.chunks_exact(3).filter(|p| *p == c).count();
        assert!(px([0, 0, 0]) > 20, "{}: truth boxes (black)", p.display());
        assert!(px([220, 0, 0]) > 20, "{}: fused boxes (red)", p.display());
        // Each vehicle's colour on the map, left of the legend (its ego filled, its local map
        // outlined).
        for c in invs_sim_palette() {
            let on_map = rgb
                .chunks_exact(3)
                .enumerate()
                .filter(|(i, p)| (i % w as usize) < 640 && **p == c)
                .count();
            assert!(on_map > 20, "{}: colour {c:?} on the map", p.display());
        }
        // The printout counts what the frame holds.
        let d = &recorded[&f];
        let local: usize = d.local_maps.iter().map(|l| l.2.len()).sum();
        let line = printed
            .lines()
            .find(|l| l.contains(&format!("frame {f}: ")))
            .unwrap_or_else(|| panic!("{printed}"));
        assert!(
            line.contains(&format!("truth {} (", d.truth.len()))
                && line.contains(&format!("local maps {local} ("))
                && line.contains(&format!("fused {} (", d.global_map.len())),
            "{line}"
        );
    }

    // One fused object's score changed by one ulp: the verify sees it and fails.
    let meta = rec.meta.clone().unwrap();
    let tampered = dir.join("tampered.mcap");
    let nth_map = rec
        .raw
        .iter()
        .enumerate()
        .filter(|(_, m)| m.stream == Stream::GlobalMap)
        .find(|(_, m)| u32::from_le_bytes(m.payload[..4].try_into().unwrap()) > 0)
        .map(|(i, _)| i)
        .expect("a map with objects");
    rewrite(&rec, &tampered, meta.clone(), |i, m| {
        if i == nth_map {
            // objects[0].score: payload offset 8 (count, _reserved) + 28.
            let at = 8 + 28;
            let s = f32::from_le_bytes(m.payload[at..at + 4].try_into().unwrap());
            m.payload[at..at + 4].copy_from_slice(&f32::from_bits(s.to_bits() + 1).to_le_bytes());
        }
    });
    let o = replay(&tampered, &["--only", "edge", "--verify", "--rate", "max"]);
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        s.contains(&format!("{}/{maps} global maps identical", maps - 1)),
        "{s}"
    );

    // Another message layout: refused, naming both hashes.
    let foreign = dir.join("foreign.mcap");
    let other = invs_msgs_layout() ^ 0xff;
    rewrite(
        &rec,
        &foreign,
        RecordingMeta {
            layout: format!("{other:016x}"),
            ..meta
        },
        |_, _| {},
    );
    let o = replay(&foreign, &["--verify", "--rate", "max"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(e.contains(&format!("{other:016x}")), "{e}");
    assert!(e.contains(&format!("{:016x}", invs_msgs_layout())), "{e}");

    // Truncated: refused with a clear error; what was readable is the start of the whole.
    let bytes = std::fs::read(&rec_path).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 3 / 5]).unwrap();
    let o = replay(&cut, &["--only", "edge", "--verify", "--rate", "max"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(e.contains("truncated") && e.contains("readable"), "{e}");
    let part = Recording::read(&cut).unwrap();
    assert!(part.damage.is_some());
    assert!(!part.raw.is_empty() && part.raw.len() < rec.raw.len());
    assert_eq!(part.raw[..], rec.raw[..part.raw.len()]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The replay goes through the real transport: an outside subscriber under the replay's
/// prefix, connected before the replay starts, sees every recorded list of both vehicles
/// published into iceoryx2 and every global map the replayed edge process published, and the
/// edge's own stats line counts the maps; the verify is N/N at the recorded pace.
#[test]
fn a_replay_publishes_the_recorded_lists_into_iceoryx2_and_the_edge_process_fuses_them() {
    let _g = serial();
    let dir = temp_dir("recbus");
    let rec_path = record_smoke(&dir, "recbus", &["--record-clouds", "0"]);
    let rec = Recording::read(&rec_path).unwrap();
    let recorded_lists: Vec<usize> = (0..2).map(|k| rec.of(Stream::Objects(k)).count()).collect();
    let recorded_maps: Vec<u64> = rec
        .of(Stream::GlobalMap)
        .map(|m| u64::from_le_bytes(m.header[16..24].try_into().unwrap()))
        .collect();
    assert!(recorded_lists.iter().all(|&n| n > 0) && !recorded_maps.is_empty());

    // The outside subscriber: its own thread (iceoryx2 ports are !Send), ports opened before
    // the replay starts, so no sample is sent before it listens.
    let prefix = unique_prefix("replaybus");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let observer = {
        let (prefix, stop) = (prefix.clone(), stop.clone());
        std::thread::spawn(move || {
            use invs_transport as transport;
            let domain = transport::Domain::new(&prefix).unwrap();
            let node = domain.node("observer", false).unwrap();
            let lists: Vec<_> = (0..2)
                .map(|k| transport::objects_inlet(&node, k).unwrap())
                .collect();
            let maps = transport::map_label_inlet(&node).unwrap();
            ready_tx.send(()).unwrap();
            let mut seen_lists = [0usize; 2];
            let mut seen_maps = Vec::new();
            loop {
                let done = stop.load(std::sync::atomic::Ordering::SeqCst);
                for (k, l) in lists.iter().enumerate() {
                    seen_lists[k] += l.for_each(|_| {}).unwrap();
                }
                maps.for_each(|m| seen_maps.push(m.user_header().frame))
                    .unwrap();
                if done {
                    return (seen_lists, seen_maps);
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        })
    };
    ready_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    // At the recorded pace (the subscriber's 2-sample queue keeps up with it).
    let o = replay(
        &rec_path,
        &["--only", "edge", "--verify", "--prefix", &prefix],
    );
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let (seen_lists, seen_maps) = observer.join().unwrap();
    let s = String::from_utf8_lossy(&o.stdout);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{}", text(&o));
    let n = recorded_maps.len();
    assert!(
        s.contains(&format!(
            "replayed {n} frames, {n}/{n} global maps identical"
        )),
        "{s}"
    );
    assert_eq!(
        seen_lists.to_vec(),
        recorded_lists,
        "lists the replay published"
    );
    assert_eq!(seen_maps, recorded_maps, "maps the replayed edge published");
    // The edge process's own count, printed when the replay stopped it.
    assert!(e.contains(&format!("edge: {n} maps")), "{e}");
    assert!(
        s.contains(&format!("ran on iceoryx2 prefix {prefix}")),
        "{s}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `replay --only edge` honours `--set fusion.*` (and `--config`'s [fusion] section) on top of
/// the recording's config and says so; what it cannot honour (an unknown field, another
/// section, a vehicle replay, `render --recording`) is refused, naming the flag.
#[test]
fn replay_honours_fusion_overrides_and_refuses_flags_it_cannot_honour() {
    let _g = serial();
    let dir = temp_dir("recset");
    let rec_path = record_smoke(&dir, "recset", &["--record-clouds", "0"]);
    let maps = Recording::read(&rec_path)
        .unwrap()
        .of(Stream::GlobalMap)
        .count();
    let edge = |set: &[&str]| {
        let mut a = vec!["--only", "edge", "--rate", "max", "--verify"];
        a.extend(set);
        replay(&rec_path, &a)
    };

    // An unknown field: the config error, naming it.
    let o = edge(&["--set", "fusion.bogus=1"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(e.contains("unknown field") && e.contains("bogus"), "{e}");

    // Another pruning threshold: the edge fuses with it, the maps differ and the verify fails.
    let o = edge(&["--set", "fusion.prune_iou=0.9"]);
    let (s, e) = (
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr),
    );
    assert!(!o.status.success(), "{}", text(&o));
    let line = s
        .lines()
        .find(|l| l.starts_with(&format!("replayed {maps} frames, ")))
        .unwrap_or_else(|| panic!("{s}"));
    assert!(
        line.ends_with(&format!(
            "/{maps} global maps identical (fusion overridden: prune_iou=0.9)"
        )),
        "{line}"
    );
    let identical: usize = line
        .trim_start_matches(&format!("replayed {maps} frames, "))
        .split('/')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(identical < maps, "{line}");
    assert!(
        e.contains("replay differs from the recording") && e.contains("prune_iou=0.9"),
        "{e}"
    );

    // --config with the recorded [fusion] section: honoured, nothing changed, N/N.
    let o = replay(
        &rec_path,
        &[
            "--config",
            smoke().to_str().unwrap(),
            "--only",
            "edge",
            "--rate",
            "max",
            "--verify",
        ],
    );
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        s.contains("its [fusion] section replaced the recording's")
            && s.contains("nothing overridden"),
        "{s}"
    );
    assert!(
        s.contains(&format!(
            "replayed {maps} frames, {maps}/{maps} global maps identical\n"
        )),
        "{s}"
    );

    // What cannot be honoured is refused, saying why.
    let o = edge(&["--set", "runtime.fusion_bound_ms=30"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        e.contains("--set runtime.fusion_bound_ms") && e.contains("fusion.* settings only"),
        "{e}"
    );
    let o = replay(
        &rec_path,
        &["--only", "vehicle_0", "--set", "fusion.prune_iou=0.9"],
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(
        e.contains("cannot be honoured with --only vehicle_0"),
        "{e}"
    );
    for (flags, named) in [
        (
            &["--set", "fusion.prune_iou=0.9"][..],
            "--set fusion.prune_iou ",
        ),
        (&["--config", "smoke"][..], "--config smoke "),
    ] {
        let png = dir.join("f.png");
        let mut c = Command::new(runtime_bin());
        c.args(["render", "--recording"])
            .arg(&rec_path)
            .args(flags)
            .args(["--frame", "20", "--out"])
            .arg(&png)
            .current_dir(workspace_root())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let o = wait_with_limit(c.spawn().unwrap(), Duration::from_secs(60));
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{}", text(&o));
        assert!(
            e.contains(named) && e.contains("cannot be honoured with --recording"),
            "{e}"
        );
        assert!(!png.exists(), "refused, yet drew {}", png.display());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The vehicle colours of `render --recording` (invs_sim::render::PALETTE).
fn invs_sim_palette() -> [[u8; 3]; 2] {
    [[66, 160, 255], [255, 170, 40]]
}

fn invs_msgs_layout() -> u64 {
    invs_transport::my_layout_hash()
}

#[test]
fn a_recording_that_cannot_be_written_stops_and_the_run_goes_on() {
    let _g = serial();
    let dir = temp_dir("recfull");
    let out_dir = dir.join("out");
    let prefix = unique_prefix("recfull");
    // /dev/full fails every write with ENOSPC, as a full disk does.
    let run = runtime(
        &smoke(),
        &[
            "--record",
            "/dev/full",
            "--out",
            out_dir.to_str().unwrap(),
            "--prefix",
            &prefix,
            "--quiet",
        ],
    )
    .spawn()
    .unwrap();
    let out = wait_with_limit(run, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("recording stopped: cannot write /dev/full: No space left on device"),
        "{err}"
    );
    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    assert_normal_deadlines(&r);
    assert!(
        r["recording"]["error"]
            .as_str()
            .is_some_and(|e| e.contains("No space left")),
        "{r:#}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
