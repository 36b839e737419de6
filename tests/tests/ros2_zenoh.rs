//! The global map as a ROS 2 topic over zenoh (`[network.ros2]`, `node bridge --ros2`): a smoke
//! run with the real binaries (world, vehicles, edge; recorded), the bridge publishing by
//! rmw_zenoh's conventions, and a Python zenoh subscriber (`eclipse-zenoh`) as the ROS 2 side
//! (examples/python/ros2_zenoh_sub.py): it computes the RIHS01 type hash itself from rosbags'
//! ROS 2 Jazzy definition, subscribes to exactly the key expression an rmw_zenoh node would,
//! reads the liveliness tokens, checks every attachment (sequence, timestamp, GID = XXH3-128 of
//! the publisher's token) and decodes the CDR with rosbags. Here every MarkerArray received is
//! compared with the map (and the lists) the edge published, as the recording holds them.

use invs_msgs::{FrameHeader, GlobalMap, ObjectList};
use invs_record::reader::Recording;
use invs_record::{Stream, read_pod};
use invs_tests::*;
use serde_json::Value;
use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::Duration;

/// What ROS 2 Kilted's (and Jazzy's) rosidl generates for visualization_msgs/msg/MarkerArray.
const MARKER_ARRAY_HASH: &str =
    "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf";
const DDS_TYPE: &str = "visualization_msgs::msg::dds_::MarkerArray_";

/// The Python packages of the ROS 2 side (see [`python_imports_or_skip`]).
fn python_side_present() -> bool {
    python_imports_or_skip(
        "zenoh, xxhash, rosbags.typesys",
        "the ROS 2 side's Python packages are",
        "python3 -m pip install eclipse-zenoh==1.10.2 xxhash==3.5.0 rosbags==0.11.9",
    )
}

/// CLOCK_REALTIME − CLOCK_MONOTONIC now (ns): the bridge stamps ROS messages with the capture
/// time on CLOCK_REALTIME; the recording keeps it on CLOCK_MONOTONIC.
fn realtime_minus_monotonic_ns() -> i128 {
    let real = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i128;
    real - invs_msgs::mono_now_ns() as i128
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// A recorded box as the MarkerArray carries it (f32 → f64, exact) and its yaw.
type Box3 = ([f64; 3], [f64; 3], f64);

/// Checks one received MarkerArray against the boxes it should hold.
fn assert_markers(got: &Value, want: &[Box3], frame: &str, ns: &str, what: &str) {
    let markers = got["markers"].as_array().unwrap();
    assert_eq!(markers.len(), want.len(), "{what}: marker count");
    for (i, (m, (c, s, yaw))) in markers.iter().zip(want).enumerate() {
        assert_eq!(m["frame_id"], frame, "{what}");
        assert_eq!(m["ns"], ns, "{what}");
        assert_eq!(
            (m["id"].as_i64(), m["type"].as_i64(), m["action"].as_i64()),
            (Some(i as i64), Some(1), Some(0)),
            "{what}: marker {i} is CUBE {i}, ADD"
        );
        let p = f64s(&m["position"]);
        let sc = f64s(&m["scale"]);
        for a in 0..3 {
            // serde_json's float parsing may be 1 ulp off the double Python printed.
            assert!(
                (p[a] - c[a]).abs() <= 1e-9,
                "{what}: position {p:?} vs {c:?}"
            );
            assert!(
                (sc[a] - s[a]).abs() <= 1e-9,
                "{what}: scale {sc:?} vs {s:?}"
            );
        }
        let dy = (m["yaw_rad"].as_f64().unwrap() - yaw).rem_euclid(std::f64::consts::TAU);
        assert!(
            dy.min(std::f64::consts::TAU - dy) < 1e-5,
            "{what}: yaw {} vs {yaw}",
            m["yaw_rad"]
        );
    }
}

/// A vehicle's object, from its sensor frame into the world by its header's pose (yaw about
/// +z, then the offset), in f32 as the bridge computes it.
fn to_world(h: &FrameHeader, c: [f32; 3], yaw: f32) -> ([f64; 3], f64) {
    let p = &h.world_from_vehicle;
    let (s, co) = p.yaw_rad.sin_cos();
    let [x, y, z] = c.map(f64::from);
    let w = [
        (p.x_m + co * x - s * y) as f32,
        (p.y_m + s * x + co * y) as f32,
        (p.z_m + z) as f32,
    ];
    (
        w.map(f64::from),
        ((f64::from(yaw) + p.yaw_rad) as f32) as f64,
    )
}

#[test]
fn a_python_zenoh_subscriber_takes_the_global_map_by_rmw_zenohs_conventions() {
    if !python_side_present() {
        return;
    }
    let _g = serial();
    let dir = temp_dir("ros2z");
    let smoke = workspace_root().join("config/smoke.toml");
    let rec_path = dir.join("R.mcap");
    let prefix = unique_prefix("ros2z");
    let out_dir = dir.join("out");
    // 10 s of frames: the bridge and the subscriber start while it runs.
    let system = invs_tests::system(
        &smoke,
        &out_dir,
        &prefix,
        &[
            "--set",
            "scenario.frames=200",
            "--record",
            rec_path.to_str().unwrap(),
        ],
    )
    .spawn()
    .unwrap();
    node_pid(&out_dir, "edge", Duration::from_secs(60));

    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let stats = dir.join("ros2_stats.json");
    let listen = format!("network.ros2.listen=[\"{endpoint}\"]");
    let bridge = runtime(
        &smoke,
        &[
            "--set",
            &listen,
            "--set",
            "network.ros2.connect=[]",
            "--set",
            "network.ros2.vehicle_lists=true",
            "node",
            "--prefix",
            &prefix,
            "bridge",
            "--ros2",
            "--stats",
            stats.to_str().unwrap(),
        ],
    )
    .spawn()
    .unwrap();
    let bridge_pid = bridge.id();
    wait_for_text(&stats, "\"topics\"", Duration::from_secs(30));

    let topics = [
        "/invs/global_map",
        "/invs/vehicle_0/local_map",
        "/invs/vehicle_1/local_map",
    ];
    let mut py = Command::new("python3");
    py.arg(workspace_root().join("examples/python/ros2_zenoh_sub.py"))
        .args(["--connect", &endpoint, "--seconds", "4"]);
    for t in topics {
        py.args(["--topic", t]);
    }
    let py = py.stdin(Stdio::null()).output().unwrap();
    assert!(py.status.success(), "{}", text(&py));
    signal(bridge_pid, libc::SIGTERM);
    let b = wait_with_limit(bridge, Duration::from_secs(20));
    assert!(b.status.success(), "{}", text(&b));
    let out = wait_with_limit(system, Duration::from_secs(120));
    assert!(out.status.success(), "{}", text(&out));
    let v: Value =
        serde_json::from_slice(&py.stdout).unwrap_or_else(|e| panic!("{e}: {}", text(&py)));
    assert_eq!(v["errors"], serde_json::json!([]), "{}", v["errors"]);

    // The hash the subscriber computed from rosbags' definitions is rosidl's, and the bridge's.
    assert_eq!(v["type_hash"], MARKER_ARRAY_HASH);
    let s = read_json(&stats);
    assert_eq!(s["type_hash"], MARKER_ARRAY_HASH, "{s:#}");

    // The liveliness tokens: one node, /invs_bridge in the root namespace, and a publisher per
    // topic with the type, hash and QoS (reliable, volatile, keep last 10), same session.
    let nodes = v["tokens"]["NN"].as_array().unwrap();
    assert_eq!(nodes.len(), 1, "{nodes:?}");
    assert_eq!(
        (nodes[0]["node"].as_str(), nodes[0]["namespace"].as_str()),
        (Some("invs_bridge"), Some("/"))
    );
    assert_eq!(nodes[0]["domain"], "0");
    let zid = nodes[0]["zid"].as_str().unwrap();
    assert_eq!(zid, s["zid"], "{s:#}");
    let pubs = v["tokens"]["MP"].as_array().unwrap();
    let mut pub_topics: Vec<&str> = pubs.iter().map(|p| p["topic"].as_str().unwrap()).collect();
    pub_topics.sort();
    let mut want_topics = topics.to_vec();
    want_topics.sort();
    assert_eq!(pub_topics, want_topics);
    for p in pubs {
        assert_eq!(p["zid"], zid, "{p}");
        assert_eq!(p["node"], "invs_bridge", "{p}");
        assert_eq!(p["type"], DDS_TYPE, "{p}");
        assert_eq!(p["hash"], MARKER_ARRAY_HASH, "{p}");
        assert_eq!(p["qos"], "::,10:,:,:,,", "{p}");
    }

    // What the edge published, from the recording, by capture time.
    let rec = Recording::read(&rec_path).unwrap();
    let maps: BTreeMap<u64, Vec<Box3>> = rec
        .of(Stream::GlobalMap)
        .map(|m| {
            let g = read_pod::<GlobalMap>(&m.payload).unwrap();
            let boxes = g.objects[..g.count as usize]
                .iter()
                .map(|o| {
                    (
                        o.center_m.map(f64::from),
                        o.size_m.map(f64::from),
                        f64::from(o.yaw_rad),
                    )
                })
                .collect();
            (m.log_time_ns, boxes)
        })
        .collect();
    let offset = realtime_minus_monotonic_ns();
    // The recorded item whose capture time, on CLOCK_REALTIME, is the message's stamp (the
    // clocks are read at different instants: within 5 ms, a tenth of a frame).
    let find = |recorded: &BTreeMap<u64, Vec<Box3>>, m: &Value| -> Option<u64> {
        let stamp = m["stamp_ns"].as_u64()? as i128;
        recorded
            .keys()
            .copied()
            .find(|&t| (t as i128 + offset - stamp).abs() < 5_000_000)
    };

    let got = v["topics"]["/invs/global_map"].as_array().unwrap();
    assert!(got.len() >= 40, "4 s at 20 Hz, got {} maps", got.len());
    let seqs: Vec<i64> = got
        .iter()
        .map(|m| m["sequence"].as_i64().unwrap())
        .collect();
    assert!(
        seqs.windows(2).all(|w| w[1] == w[0] + 1),
        "no map lost on the way: {seqs:?}"
    );
    let mut matched = 0;
    let mut boxes = 0;
    for m in got {
        let Some(t) = find(&maps, m) else {
            assert_eq!(
                m["markers"],
                serde_json::json!([]),
                "a map with boxes matches a frame"
            );
            continue;
        };
        assert_markers(m, &maps[&t], "world", "global_map", &format!("map at {t}"));
        matched += 1;
        boxes += maps[&t].len();
    }
    assert!(
        matched * 10 >= got.len() * 9,
        "{matched} of {} maps matched",
        got.len()
    );
    assert!(boxes > 0, "the smoke run's maps hold objects");

    // Each vehicle's list, in the world frame through its header's pose.
    for k in 0..2u32 {
        let lists: BTreeMap<u64, Vec<Box3>> = rec
            .of(Stream::Objects(k))
            .map(|m| {
                let h = read_pod::<FrameHeader>(&m.header).unwrap();
                let l = read_pod::<ObjectList>(&m.payload).unwrap();
                let boxes = l.objects[..l.count as usize]
                    .iter()
                    .map(|o| {
                        let (c, yaw) = to_world(&h, o.center_m, o.yaw_rad);
                        (c, o.size_m.map(f64::from), yaw)
                    })
                    .collect();
                (m.log_time_ns, boxes)
            })
            .collect();
        let topic = format!("/invs/vehicle_{k}/local_map");
        let got = v["topics"][&topic].as_array().unwrap();
        assert!(got.len() >= 40, "{topic}: {} lists", got.len());
        let mut matched = 0;
        for m in got {
            let Some(t) = find(&lists, m) else {
                assert_eq!(m["markers"], serde_json::json!([]), "{topic}");
                continue;
            };
            let ns = format!("vehicle_{k}");
            assert_markers(m, &lists[&t], "world", &ns, &format!("{topic} at {t}"));
            matched += 1;
        }
        assert!(matched > 0, "{topic}: no list with objects matched");
    }

    // The bridge counted what it put.
    for t in topics {
        let n = s["topics"][t]["messages"].as_u64().unwrap();
        assert!(n >= got.len() as u64 / 2, "{t}: {n} put");
        assert_eq!(s["topics"][t]["send_failures"], 0, "{s:#}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_ros2_side_is_refused_with_a_bad_topic_name_or_domain() {
    let dir = temp_dir("ros2zbad");
    let smoke = workspace_root().join("config/smoke.toml");
    for (set, field) in [
        (
            "network.ros2.global_map_topic=invs/map",
            "network.ros2.global_map_topic",
        ),
        ("network.ros2.domain_id=300", "network.ros2.domain_id"),
    ] {
        let out = runtime(
            &smoke,
            &[
                "--set",
                set,
                "node",
                "--prefix",
                &unique_prefix("ros2zbad"),
                "bridge",
                "--ros2",
            ],
        )
        .output()
        .unwrap();
        assert!(!out.status.success(), "{}", text(&out));
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(field),
            "{field}: {}",
            text(&out)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
