//! The live view with the real binary and an independent client: a smoke run with `--view`
//! (and `--record`), the Python Foxglove WebSocket client examples/python/live_view.py
//! (`websockets`, subprotocol `foxglove.websocket.v1`, protobuf decoded with the schemas the
//! server advertises) checking what it was served against the recording of the same run; and
//! `invs-runtime view --prefix P` attached to a running system, killed mid-run without
//! costing the run anything.

use invs_msgs::{FrameHeader, GlobalMap, ObjectList, TruthList};
use invs_record::reader::Recording;
use invs_record::view::{self, ViewKind, Views};
use invs_record::{Stream, read_pod};
use invs_tests::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

const VEHICLES: u32 = 2;

fn smoke() -> PathBuf {
    workspace_root().join("config/smoke.toml")
}

/// `python3` with `websockets` and `protobuf` (tests/run.sh installs them).
fn require_python_client() {
    require_tool(
        "python3",
        &["-c", "import websockets, google.protobuf; print('ok')"],
        "ok",
        "python3 -m pip install websockets==17.4 protobuf==7.37.1",
    );
}

/// The live-view client on `url`, writing its JSON to `json` (and message bytes to `dump`).
fn client(url: &str, json: &Path, dump: Option<&Path>, per_channel: u32) -> std::process::Child {
    let mut c = Command::new("python3");
    c.arg(workspace_root().join("examples/python/live_view.py"))
        .arg(url)
        .args(["--per-channel", &per_channel.to_string(), "--timeout", "60"])
        .arg("--out")
        .arg(json);
    if let Some(d) = dump {
        c.arg("--dump").arg(d);
    }
    c.stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c.spawn().unwrap()
}

/// Every view channel of the run: topic → (the raw stream it is made from, its kind).
fn view_channels() -> BTreeMap<String, (Stream, ViewKind)> {
    let mut streams: Vec<Stream> = (0..VEHICLES)
        .flat_map(|k| [Stream::Points(k), Stream::Objects(k)])
        .collect();
    streams.extend([Stream::GlobalMap, Stream::Truth]);
    let mut m = BTreeMap::new();
    for s in streams {
        for (t, k) in view::channels_of(s) {
            m.insert(t, (s, k));
        }
    }
    m
}

/// A decoded number equals `want` (the JSON between Python and here may round its last bit;
/// the bytes themselves are compared exactly).
fn close(got: &serde_json::Value, want: f64) {
    let g = got
        .as_f64()
        .unwrap_or_else(|| panic!("{got} is not a number"));
    assert!(
        (g - want).abs() <= 1e-9 * want.abs().max(1.0),
        "{g} != {want}"
    );
}

#[test]
fn a_live_view_serves_the_recordings_view_channels() {
    let _g = serial();
    require_python_client();
    let dir = temp_dir("live_view");
    let addr = format!("127.0.0.1:{}", free_port());
    let rec_path = dir.join("R.mcap");
    let out_dir = dir.join("out");
    let (json, dump) = (dir.join("client.json"), dir.join("dump"));
    let prefix = unique_prefix("live_view");
    // 200 frames (10 s): time for the client to connect, subscribe and get its messages.
    let run = system(
        &smoke(),
        &out_dir,
        &prefix,
        &[
            "--view",
            &addr,
            "--record",
            rec_path.to_str().unwrap(),
            "--set",
            "scenario.frames=200",
        ],
    )
    .spawn()
    .unwrap();
    let c = wait_with_limit(
        client(&format!("ws://{addr}"), &json, Some(&dump), 4),
        Duration::from_secs(90),
    );
    let out = wait_with_limit(run, Duration::from_secs(120));
    assert!(c.status.success(), "client: {}", text(&c));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    assert_normal_deadlines(&r);

    let v = read_json(&json);
    assert_eq!(v["subprotocol"], "foxglove.websocket.v1", "{v:#}");
    // Every view channel advertised, with the schema and encoding the recording uses.
    let want = view_channels();
    let advertised: BTreeMap<String, (String, String)> = v["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            (
                c["topic"].as_str().unwrap().to_string(),
                (
                    c["schemaName"].as_str().unwrap().to_string(),
                    c["encoding"].as_str().unwrap().to_string(),
                ),
            )
        })
        .collect();
    let want_ads: BTreeMap<String, (String, String)> = want
        .iter()
        .map(|(t, (_, k))| {
            let enc = k.message_encoding().to_string();
            (t.clone(), (k.schema().name, enc))
        })
        .collect();
    assert_eq!(advertised, want_ads);

    // Each message the client got is what the recording's view encoder makes of the raw
    // sample of the same stream and log time, byte for byte; its decoded values are the raw
    // sample's.
    let rec = Recording::read(&rec_path).unwrap();
    let mut views = Views::new(20.0);
    let mut per_schema: BTreeMap<String, u64> = BTreeMap::new();
    for m in v["messages"].as_array().unwrap() {
        let topic = m["topic"].as_str().unwrap();
        let (stream, kind) = want[topic];
        let log = m["log_time_ns"].as_u64().unwrap();
        let raw = rec
            .of(stream)
            .find(|r| r.log_time_ns == log)
            .unwrap_or_else(|| panic!("{topic} at {log}: no recorded {stream:?} sample"));
        let mine = views
            .encode(stream, &raw.header, &raw.payload)
            .into_iter()
            .find(|e| e.topic == topic)
            .unwrap();
        let served = std::fs::read(dump.join(m["file"].as_str().unwrap())).unwrap();
        assert_eq!(served, mine.data, "{topic} at {log}: served bytes differ");
        assert_eq!(m["schema"], kind.schema().name);
        *per_schema.entry(kind.schema().name).or_default() += 1;
        let d = &m["decoded"];
        match stream {
            Stream::Points(k) if kind == ViewKind::PointCloud => {
                let h = read_pod::<FrameHeader>(&raw.header).unwrap();
                assert!(h.count > 1000, "{topic}: a cloud of {} points", h.count);
                assert_eq!(d["points"].as_u64(), Some(h.count as u64), "{topic}");
                assert_eq!(d["point_stride"], 16);
                assert_eq!(d["frame_id"], format!("vehicle_{k}"));
                assert_eq!(d["stamp_ns"].as_u64(), Some(h.capture_ns));
                let names: Vec<&str> = d["fields"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|f| f[0].as_str().unwrap())
                    .collect();
                assert_eq!(names, ["x", "y", "z", "intensity"]);
                let p0 = read_pod::<invs_msgs::Point>(&raw.payload).unwrap();
                close(&d["first_point"][0], p0.x_m as f64);
            }
            Stream::Points(k) => {
                let h = read_pod::<FrameHeader>(&raw.header).unwrap();
                let t = &d["transforms"][0];
                assert_eq!(
                    (&t["parent"], &t["child"]),
                    (&"world".into(), &format!("vehicle_{k}").into())
                );
                close(&t["translation"][0], h.world_from_vehicle.x_m);
                close(&t["translation"][2], h.world_from_vehicle.z_m);
            }
            Stream::Objects(k) => {
                let l = read_pod::<ObjectList>(&raw.payload).unwrap();
                let e = &d["entities"][0];
                assert_eq!(e["cubes"].as_u64(), Some(l.count as u64), "{topic}");
                assert_eq!(e["frame_id"], format!("vehicle_{k}"));
            }
            Stream::GlobalMap if kind == ViewKind::SceneUpdate => {
                let g = read_pod::<GlobalMap>(&raw.payload).unwrap();
                assert!(g.count > 0, "an empty global map at {log}");
                let e = &d["entities"][0];
                assert_eq!(e["cubes"].as_u64(), Some(g.count as u64), "{topic}");
                assert_eq!(e["frame_id"], "world");
                let c0 = &e["first_cube"];
                close(&c0[0], g.objects[0].center_m[0] as f64);
            }
            Stream::GlobalMap => {
                let g = read_pod::<GlobalMap>(&raw.payload).unwrap();
                assert_eq!(d["objects"].as_u64(), Some(g.count as u64));
                close(&d["deadline_ms"], 50.0);
            }
            Stream::Truth => {
                let t = read_pod::<TruthList>(&raw.payload).unwrap();
                let e = &d["entities"][0];
                assert_eq!(e["cubes"].as_u64(), Some(t.count as u64), "{topic}");
            }
            other => panic!("{topic}: unexpected stream {other:?}"),
        }
    }
    // Both schemas the issue names were served and decoded: 4 clouds per vehicle, 4 scenes
    // per scene channel (2 local maps, the global map, the truth).
    assert!(
        per_schema["foxglove.PointCloud"] >= 4 * VEHICLES as u64,
        "{per_schema:?}"
    );
    assert!(
        per_schema["foxglove.SceneUpdate"] >= 4 * 4,
        "{per_schema:?}"
    );
    let log = std::fs::read_to_string(out_dir.join("logs/viewer.log")).unwrap();
    assert!(log.contains("live view ended: 1 clients"), "{log}");
}

#[test]
fn an_attached_view_killed_mid_run_costs_the_run_nothing() {
    let _g = serial();
    require_python_client();
    let dir = temp_dir("live_view_attach");
    let addr = format!("127.0.0.1:{}", free_port());
    let out_dir = dir.join("out");
    let json = dir.join("client.json");
    let prefix = unique_prefix("live_attach");
    let run = system(
        &smoke(),
        &out_dir,
        &prefix,
        &["--set", "scenario.frames=200"],
    )
    .spawn()
    .unwrap();
    // Attached from outside once the run's services exist (the world's node is up).
    node_pid(&out_dir, "world", Duration::from_secs(30));
    let mut viewer = runtime(&smoke(), &["view", "--prefix", &prefix, "--addr", &addr])
        .spawn()
        .unwrap();
    let c = wait_with_limit(
        client(&format!("ws://{addr}"), &json, None, 2),
        Duration::from_secs(90),
    );
    assert!(c.status.success(), "client: {}", text(&c));
    let v = read_json(&json);
    let got = |schema: &str| {
        v["messages"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|m| m["schema"] == schema)
            .count()
    };
    assert!(got("foxglove.PointCloud") >= 2 * VEHICLES as usize, "{v:#}");
    assert!(got("foxglove.SceneUpdate") >= 2 * 4, "{v:#}");
    // The viewer vanishes without a word; the run goes on to its end on time.
    viewer.kill().unwrap();
    let _ = viewer.wait();
    let out = wait_with_limit(run, Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));
    let r = read_json(&out_dir.join("report.json"));
    assert_eq!(r["ended"], "scenario complete", "{r:#}");
    assert_normal_deadlines(&r);
}
