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
        ("foxglove.FrameTransform", 2),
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

    // The Python `mcap` package (`.ci/run` installs it).
    require_tool(
        "python3",
        &["-c", "import mcap; print('mcap ok')"],
        "mcap ok",
        "python3 -m pip install mcap",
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
    assert_eq!(t["/tf/vehicle_1"]["schema"], "foxglove.FrameTransform");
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
    for f in 20..=22 {
        let p = frames_dir.join(format!("frame_{f:06}.png"));
        let (_, _, rgb) = invs_plot::read_rgb_png(&p).unwrap();
        let px = |c: [u8; 3]| rgb.chunks_exact(3).filter(|p| *p == c).count();
        assert!(px([0, 0, 0]) > 20, "{}: truth boxes (black)", p.display());
        assert!(px([220, 0, 0]) > 20, "{}: fused boxes (red)", p.display());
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
    let rec_path = dir.join("R.mcap");
    let run = runtime(
        &smoke(),
        &[
            "--record",
            rec_path.to_str().unwrap(),
            "--record-clouds",
            "0",
            "--out",
            dir.join("out").to_str().unwrap(),
            "--prefix",
            &unique_prefix("recbus"),
            "--quiet",
        ],
    )
    .spawn()
    .unwrap();
    let out = wait_with_limit(run, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));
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
            use invs_realtime::transport;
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

fn invs_msgs_layout() -> u64 {
    invs_realtime::transport::my_layout_hash()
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
