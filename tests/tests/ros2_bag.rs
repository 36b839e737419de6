//! `--record-profile ros2` with the real binary: a smoke run recorded as a rosbag2 folder,
//! decoded by two independent readers from PyPI (mcap-ros2-support's CDR decoder over the MCAP
//! file, and rosbags over the folder and its metadata.yaml) into PointCloud2 / MarkerArray /
//! TFMessage with the counts and values of the raw channels in the same file; the raw channels
//! still replay N/N; an unknown profile is refused naming the flag and the allowed values.

use invs_msgs::{FrameHeader, GlobalMap, MapHeader, ObjectList, TruthList};
use invs_record::reader::Recording;
use invs_record::{Stream, read_pod};
use invs_tests::*;
use serde_json::Value;
use std::process::{Command, Stdio};
use std::time::Duration;

/// The Python packages the test reads the bag with (see [`python_imports_or_skip`]).
fn python_readers_present() -> bool {
    python_imports_or_skip(
        "mcap, mcap_ros2.decoder, rosbags.highlevel",
        "the ROS 2 bag readers are",
        "python3 -m pip install mcap-ros2-support==0.6.0 rosbags==0.11.9",
    )
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Equal within serde_json's float parsing (not always the nearest double, 1 ulp off).
fn assert_close(got: &[f64], want: &[f64], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: {got:?} vs {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g - w).abs() <= 1e-12 * w.abs().max(1.0),
            "{what}: {got:?} vs {want:?}"
        );
    }
}

fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect()
}

fn stamp(ns: u64) -> Vec<u64> {
    vec![ns / 1_000_000_000, ns % 1_000_000_000]
}

#[test]
fn a_ros2_profile_recording_decodes_with_mcap_ros2_and_rosbags() {
    if !python_readers_present() {
        return;
    }
    let _g = serial();
    let dir = temp_dir("ros2bag");
    let asked = dir.join("R.mcap");
    let prefix = unique_prefix("ros2bag");
    let out_dir = dir.join("out");
    let run = system(
        &workspace_root().join("config/smoke.toml"),
        &out_dir,
        &prefix,
        &[
            "--record",
            asked.to_str().unwrap(),
            "--record-profile",
            "ros2",
        ],
    )
    .spawn()
    .unwrap();
    let out = wait_with_limit(run, Duration::from_secs(90));
    assert!(out.status.success(), "{}", text(&out));

    // The rosbag2 folder `ros2 bag record -s mcap -o R` makes: R/R_0.mcap and R/metadata.yaml.
    let bag = dir.join("R");
    let file = bag.join("R_0.mcap");
    assert!(!asked.exists(), "R.mcap itself is not written");
    assert!(bag.join("metadata.yaml").is_file());
    let rec = Recording::read(&file).unwrap();
    assert!(rec.damage.is_none(), "{:?}", rec.damage);
    let k_n = rec.meta.as_ref().unwrap().vehicles;
    assert_eq!(k_n, 2);

    // What the raw channels say, to compare the ROS 2 messages with.
    let clouds: Vec<Vec<Box<FrameHeader>>> = (0..k_n)
        .map(|k| {
            rec.of(Stream::Points(k))
                .map(|m| read_pod::<FrameHeader>(&m.header).unwrap())
                .collect()
        })
        .collect();
    let lists: Vec<usize> = (0..k_n)
        .map(|k| rec.of(Stream::Objects(k)).count())
        .collect();
    let map_counts: Vec<u64> = rec
        .of(Stream::GlobalMap)
        .map(|m| read_pod::<GlobalMap>(&m.payload).unwrap().count as u64)
        .collect();
    // The readers report the first marker of the first map that has one: an empty first map
    // (its lists missed the bound on a loaded machine) has none.
    let first_map = rec
        .of(Stream::GlobalMap)
        .find(|m| read_pod::<GlobalMap>(&m.payload).unwrap().count > 0)
        .expect("a global map with an object");
    let first_map_h = read_pod::<MapHeader>(&first_map.header).unwrap();
    let first_map_obj = read_pod::<GlobalMap>(&first_map.payload).unwrap().objects[0];
    let truth_counts: Vec<u64> = rec
        .of(Stream::Truth)
        .map(|m| read_pod::<TruthList>(&m.payload).unwrap().count as u64)
        .collect();
    let list_counts: Vec<Vec<u64>> = (0..k_n)
        .map(|k| {
            rec.of(Stream::Objects(k))
                .map(|m| read_pod::<ObjectList>(&m.payload).unwrap().count as u64)
                .collect()
        })
        .collect();
    assert!(map_counts.len() >= 50, "{}", map_counts.len());
    assert!(
        map_counts.iter().any(|&n| n > 0),
        "the smoke run's maps hold objects"
    );

    let py = Command::new("python3")
        .arg(workspace_root().join("examples/python/read_ros2_bag.py"))
        .arg(&bag)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(py.status.success(), "{}", text(&py));
    let v: Value = serde_json::from_slice(&py.stdout).unwrap();
    assert_eq!(v["mcap_ros2"]["profile"], "ros2");

    for reader in ["mcap_ros2", "rosbags"] {
        let r = &v[reader];
        let topics = &r["topics"];
        let count = |t: &str| topics[t]["count"].as_u64().unwrap_or(0) as usize;
        let ty = |t: &str| topics[t]["type"].as_str().unwrap_or("").to_string();
        assert_eq!(
            topics.as_object().unwrap().len(),
            3 + 2 * k_n as usize,
            "{reader}: {topics}"
        );
        assert_eq!(ty("/tf"), "tf2_msgs/msg/TFMessage", "{reader}");
        assert_eq!(
            count("/tf"),
            clouds.iter().map(Vec::len).sum::<usize>(),
            "{reader}"
        );
        for (topic, n) in [
            ("/invs/global_map", map_counts.len()),
            ("/invs/truth", truth_counts.len()),
        ] {
            assert_eq!(ty(topic), "visualization_msgs/msg/MarkerArray", "{reader}");
            assert_eq!(count(topic), n, "{reader} {topic}");
        }
        // Every MarkerArray holds one marker per object of its map, in order.
        let markers = &r["markers"];
        assert_eq!(
            u64s(&markers["/invs/global_map"]["counts"]),
            map_counts,
            "{reader}"
        );
        assert_eq!(
            u64s(&markers["/invs/truth"]["counts"]),
            truth_counts,
            "{reader}"
        );
        // The first global-map marker: a CUBE added in world, the object's box and time.
        let m = &markers["/invs/global_map"]["first"];
        assert_eq!(
            (m["type"].as_i64(), m["action"].as_i64()),
            (Some(1), Some(0))
        );
        assert_eq!(m["frame_id"], "world", "{reader}");
        assert_eq!(u64s(&m["stamp"]), stamp(first_map_h.capture_ns), "{reader}");
        let want: Vec<f64> = first_map_obj.center_m.iter().map(|&x| x as f64).collect();
        assert_close(&f64s(&m["position"]), &want, reader);
        let want: Vec<f64> = first_map_obj.size_m.iter().map(|&x| x as f64).collect();
        assert_close(&f64s(&m["scale"]), &want, reader);
        let q = f64s(&m["orientation"]);
        let yaw = 2.0 * q[2].atan2(q[3]);
        let d = (yaw - first_map_obj.yaw_rad as f64).rem_euclid(std::f64::consts::TAU);
        assert!(d.min(std::f64::consts::TAU - d) < 1e-6, "{reader}: {q:?}");
        assert_eq!(f64s(&m["color"]).len(), 4);
        // Two frame periods of the smoke run's 20 Hz.
        assert_eq!(u64s(&m["lifetime"]), vec![0, 100_000_000], "{reader}");

        for k in 0..k_n as usize {
            let pts = format!("/invs/vehicle_{k}/points");
            let map = format!("/invs/vehicle_{k}/local_map");
            assert_eq!(ty(&pts), "sensor_msgs/msg/PointCloud2", "{reader}");
            assert_eq!(count(&pts), clouds[k].len(), "{reader} {pts}");
            assert_eq!(count(&map), lists[k], "{reader} {map}");
            assert_eq!(
                u64s(&markers[&map]["counts"]),
                list_counts[k],
                "{reader} {map}"
            );
            // Point count and fields of each cloud.
            let c = &r["clouds"][&pts];
            let widths = u64s(&c["widths"]);
            let want: Vec<u64> = clouds[k].iter().map(|h| h.count as u64).collect();
            assert_eq!(widths, want, "{reader} {pts}");
            assert!(widths[0] > 1000, "{reader}: {}", widths[0]);
            assert_eq!(
                c["fields"],
                serde_json::json!([
                    ["x", 0, 7, 1],
                    ["y", 4, 7, 1],
                    ["z", 8, 7, 1],
                    ["intensity", 12, 7, 1]
                ]),
                "{reader}"
            );
            assert_eq!(c["frame_id"], format!("vehicle_{k}"), "{reader}");
            assert_eq!(c["height"], 1);
            assert_eq!(c["point_step"], 16);
            assert_eq!(c["row_step"].as_u64(), Some(16 * widths[0]));
            assert_eq!(c["data_len"].as_u64(), Some(16 * widths[0]));
            assert_eq!(c["is_bigendian"], false);
            assert_eq!(u64s(&c["stamp"]), stamp(clouds[k][0].capture_ns));
            // Each transform world ← vehicle_k is the pose its cloud was sent with.
            let tfs: Vec<&Value> = r["tf"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|t| t["child"] == format!("vehicle_{k}"))
                .collect();
            assert_eq!(tfs.len(), clouds[k].len(), "{reader}");
            for (t, h) in tfs.iter().zip(&clouds[k]) {
                let p = &h.world_from_vehicle;
                assert_eq!(t["parent"], "world");
                assert_close(&f64s(&t["translation"]), &[p.x_m, p.y_m, p.z_m], reader);
                let q = f64s(&t["rotation"]);
                assert!((q[2] - (p.yaw_rad / 2.0).sin()).abs() < 1e-12, "{reader}");
                assert!((q[3] - (p.yaw_rad / 2.0).cos()).abs() < 1e-12, "{reader}");
                assert_eq!(u64s(&t["stamp"]), stamp(h.capture_ns), "{reader}");
            }
        }
    }

    // The raw channels are in the same file: the edge replays N/N from it.
    let mut c = Command::new(runtime_bin());
    c.arg("replay")
        .arg(&file)
        .args(["--only", "edge", "--verify", "--rate", "max"])
        .current_dir(workspace_root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    let o = wait_with_limit(c.spawn().unwrap(), Duration::from_secs(120));
    assert!(o.status.success(), "{}", text(&o));
    let maps = map_counts.len();
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains(&format!(
            "replayed {maps} frames, {maps}/{maps} global maps identical"
        )),
        "{s}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_unknown_recording_profile_is_refused_naming_the_flag_and_the_profiles() {
    let dir = temp_dir("ros2bad");
    let rec = dir.join("R.mcap");
    let out = runtime(
        &workspace_root().join("config/smoke.toml"),
        &[
            "--record",
            rec.to_str().unwrap(),
            "--record-profile",
            "ros1",
        ],
    )
    .output()
    .unwrap();
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("--record-profile"), "{e}");
    assert!(e.contains("\"ros1\"") && e.contains("invs, ros2"), "{e}");
    assert!(!rec.exists() && !dir.join("R").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
