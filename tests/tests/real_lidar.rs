//! Real LiDAR in, with the real binary: the KITTI frame in tests/data/kitti/ written as a ROS 2
//! bag by an independent writer from PyPI (`rosbags`, MCAP storage, its own CDR serializer),
//! run through vehicle 0's node by `invs-runtime replay --points BAG --topic /points
//! --sensor-height M` (M from the frame's calibration): one object list per cloud, each
//! object finite, and the boxes those of `invs-runtime detect` on the same KITTI folder (and of
//! `replay --points KITTI_DIR`). A FLOAT64 layout with padding gives the same boxes; a cloud
//! without `z`, and a bag without --sensor-height, are refused naming what is missing.

use invs_tests::*;
use serde_json::Value;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

/// Writes `OUT` (a rosbag2 folder, MCAP storage) with `N` copies of the KITTI cloud `BIN` on
/// /points in layout `L`: `xyzi32` (x, y, z, intensity FLOAT32, point_step 16), `xyz64`
/// (intensity FLOAT32 at 0, x, y, z FLOAT64 at 8, 16, 24, point_step 40: 8 bytes of padding),
/// `no_z` (x, y, intensity FLOAT32).
const WRITE_BAG: &str = r#"
import sys
import numpy as np
from rosbags.rosbag2 import Writer, StoragePlugin
from rosbags.typesys import Stores, get_typestore

bin_path, out, layout, n = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
ts = get_typestore(Stores.ROS2_HUMBLE)
PointCloud2 = ts.types['sensor_msgs/msg/PointCloud2']
PointField = ts.types['sensor_msgs/msg/PointField']
Header = ts.types['std_msgs/msg/Header']
Time = ts.types['builtin_interfaces/msg/Time']
pts = np.fromfile(bin_path, dtype='<f4').reshape(-1, 4)
F32, F64 = PointField.FLOAT32, PointField.FLOAT64
if layout == 'xyzi32':
    fields = [('x', 0, F32), ('y', 4, F32), ('z', 8, F32), ('intensity', 12, F32)]
    step = 16
    data = pts.astype('<f4').tobytes()
elif layout == 'xyz64':
    fields = [('intensity', 0, F32), ('x', 8, F64), ('y', 16, F64), ('z', 24, F64)]
    step = 40
    rec = np.zeros(len(pts), dtype=np.dtype({'names': ['i', 'x', 'y', 'z'],
        'formats': ['<f4', '<f8', '<f8', '<f8'], 'offsets': [0, 8, 16, 24], 'itemsize': 40}))
    rec['i'], rec['x'], rec['y'], rec['z'] = pts[:, 3], pts[:, 0], pts[:, 1], pts[:, 2]
    data = rec.tobytes()
elif layout == 'no_z':
    fields = [('x', 0, F32), ('y', 4, F32), ('intensity', 8, F32)]
    step = 12
    data = pts[:, [0, 1, 3]].astype('<f4').tobytes()
else:
    raise SystemExit('unknown layout ' + layout)
with Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
    conn = w.add_connection('/points', PointCloud2.__msgtype__, typestore=ts)
    for i in range(n):
        t_ns = 1_700_000_000_000_000_000 + i * 100_000_000
        msg = PointCloud2(
            header=Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id='velodyne'),
            height=1, width=len(pts),
            fields=[PointField(name=a, offset=o, datatype=d, count=1) for a, o, d in fields],
            is_bigendian=False, point_step=step, row_step=step * len(pts),
            data=np.frombuffer(data, dtype=np.uint8), is_dense=True)
        w.write(conn, t_ns, ts.serialize_cdr(msg, PointCloud2.__msgtype__))
"#;

/// `rosbags` (and its numpy) (see [`python_imports_or_skip`]).
fn rosbags_present() -> bool {
    python_imports_or_skip(
        "numpy, rosbags.rosbag2, rosbags.typesys",
        "rosbags is",
        "python3 -m pip install rosbags==0.11.9",
    )
}

fn kitti() -> std::path::PathBuf {
    workspace_root().join("tests/data/kitti/training")
}

fn write_bag(out: &Path, layout: &str, n: usize) {
    let bin = kitti().join("velodyne/000008.bin");
    let o = Command::new("python3")
        .args(["-c", WRITE_BAG])
        .arg(&bin)
        .arg(out)
        .args([layout, &n.to_string()])
        .output()
        .unwrap();
    assert!(o.status.success(), "writing the bag: {}", text(&o));
    assert!(out.join("metadata.yaml").is_file());
}

/// `invs-runtime --config smoke replay ARGS` under a fresh prefix, with its output.
fn replay(args: &[&str]) -> std::process::Output {
    let prefix = unique_prefix("lidar");
    let mut all: Vec<&str> = vec!["replay", "--prefix", &prefix];
    all.extend_from_slice(args);
    let child = runtime(&workspace_root().join("config/smoke.toml"), &all)
        .spawn()
        .unwrap();
    wait_with_limit(child, Duration::from_secs(120))
}

/// The lines of `DIR/objects.jsonl`.
fn lists(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("objects.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// Each object as (score, [l, w, h]), by falling score.
fn boxes(list: &Value) -> Vec<(f64, [f64; 3])> {
    let objs = list["objects"]
        .as_array()
        .unwrap_or_else(|| panic!("no list for this cloud: {list}"));
    let mut v: Vec<(f64, [f64; 3])> = objs
        .iter()
        .map(|o| {
            let num = |x: &Value| x.as_f64().unwrap_or_else(|| panic!("not a number: {o}"));
            let arr = |k: &str| -> Vec<f64> { o[k].as_array().unwrap().iter().map(num).collect() };
            let (c, s) = (arr("center_m"), arr("size_m"));
            assert_eq!((c.len(), s.len()), (3, 3), "{o}");
            let (yaw, score) = (num(&o["yaw_rad"]), num(&o["score"]));
            assert!(
                c.iter()
                    .chain(&s)
                    .chain([&yaw, &score])
                    .all(|x| x.is_finite()),
                "a non-finite field: {o}"
            );
            assert!(
                s.iter().all(|&x| x > 0.0) && score > 0.0 && score <= 1.0,
                "{o}"
            );
            (score, [s[0], s[1], s[2]])
        })
        .collect();
    v.sort_by(|a, b| b.0.total_cmp(&a.0));
    v
}

/// `invs-runtime detect` on the KITTI folder: each label line as (score, [l, w, h]).
fn detect_boxes(dir: &Path) -> Vec<(f64, [f64; 3])> {
    let child = runtime(
        &workspace_root().join("config/smoke.toml"),
        &[
            "detect",
            "--data",
            kitti().to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
        ],
    )
    .spawn()
    .unwrap();
    let o = wait_with_limit(child, Duration::from_secs(60));
    assert!(o.status.success(), "{}", text(&o));
    let labels = std::fs::read_to_string(dir.join("000008.txt")).unwrap();
    let mut v: Vec<(f64, [f64; 3])> = labels
        .lines()
        .map(|l| {
            let f: Vec<f64> = l.split(' ').skip(1).map(|x| x.parse().unwrap()).collect();
            // type, truncated, occluded, alpha, 2D box ×4, h w l, x y z, ry, score.
            (f[14], [f[9], f[8], f[7]])
        })
        .collect();
    v.sort_by(|a, b| b.0.total_cmp(&a.0));
    v
}

fn assert_same_boxes(got: &[(f64, [f64; 3])], want: &[(f64, [f64; 3])], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: {got:?}\nvs {want:?}");
    for (g, w) in got.iter().zip(want) {
        let close =
            (g.0 - w.0).abs() <= 1e-4 && g.1.iter().zip(&w.1).all(|(a, b)| (a - b).abs() <= 1e-4);
        assert!(close, "{what}: {g:?} vs {w:?}");
    }
}

#[test]
fn a_kitti_frame_as_a_ros2_bag_runs_through_a_vehicle_node() {
    if !rosbags_present() {
        return;
    }
    let _g = serial();
    let dir = temp_dir("real_lidar");
    let bag = dir.join("kitti_bag");
    write_bag(&bag, "xyzi32", 2);
    // The height the frame's calibration declares (Velodyne 1.73 m above the road).
    let height = invs_dataset::read::declared_sensor_height_m(&kitti())
        .unwrap()
        .expect("the KITTI frame has a calibration");
    assert!((height - 1.73).abs() < 0.02, "{height}");
    let h = height.to_string();

    let out_bag = dir.join("from_bag");
    let o = replay(&[
        "--points",
        bag.to_str().unwrap(),
        "--topic",
        "/points",
        "--vehicle",
        "0",
        "--sensor-height",
        &h,
        "--out",
        out_bag.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("2 clouds read, 2 object lists made, objects per list:"),
        "{stdout}"
    );
    let from_bag = lists(&out_bag);
    assert_eq!(from_bag.len(), 2, "one list per cloud");
    for (i, l) in from_bag.iter().enumerate() {
        assert_eq!(l["cloud"], i);
        assert_eq!(l["points"], 17_238, "{l}");
        assert_eq!(l["frame_id"], "velodyne");
        assert_eq!(
            l["source"]["stamp_ns"].as_u64().unwrap(),
            1_700_000_000_000_000_000 + i as u64 * 100_000_000
        );
    }
    let b0 = boxes(&from_bag[0]);
    // The same cloud twice: the same list twice.
    assert_eq!(b0, boxes(&from_bag[1]));

    // The same frame from the KITTI folder (height from its calib), and `detect` on it.
    let out_kitti = dir.join("from_kitti");
    let o = replay(&[
        "--points",
        kitti().to_str().unwrap(),
        "--out",
        out_kitti.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let from_kitti = lists(&out_kitti);
    assert_eq!(from_kitti.len(), 1);
    assert_eq!(
        boxes(&from_kitti[0]),
        b0,
        "bag and KITTI folder: the same boxes"
    );
    assert_same_boxes(
        &b0,
        &detect_boxes(&dir.join("detect")),
        "replay --points vs detect",
    );

    // FLOAT64 coordinates at other offsets, with padding, read from the plain .mcap file.
    let bag64 = dir.join("kitti_bag64");
    write_bag(&bag64, "xyz64", 1);
    let out64 = dir.join("from_bag64");
    let file64 = std::fs::read_dir(&bag64)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .expect("the bag's .mcap file");
    let o = replay(&[
        "--points",
        file64.to_str().unwrap(),
        "--topic",
        "/points",
        "--sensor-height",
        &h,
        "--out",
        out64.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert_eq!(
        boxes(&lists(&out64)[0]),
        b0,
        "FLOAT64 layout: the same boxes"
    );
}

#[test]
fn a_bad_layout_or_a_missing_height_is_refused_clearly() {
    if !rosbags_present() {
        return;
    }
    let _g = serial();
    let dir = temp_dir("real_lidar_bad");
    let bag = dir.join("no_z");
    write_bag(&bag, "no_z", 1);
    let out = dir.join("out");
    let o = replay(&[
        "--points",
        bag.to_str().unwrap(),
        "--topic",
        "/points",
        "--sensor-height",
        "1.73",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = text(&o);
    assert!(
        err.contains(
            "the cloud has no `z` field (fields: x FLOAT32, y FLOAT32, intensity FLOAT32)"
        ),
        "{err}"
    );
    // A bag says nothing of its sensor's height.
    let o = replay(&[
        "--points",
        bag.to_str().unwrap(),
        "--topic",
        "/points",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("give --sensor-height M"), "{}", text(&o));
    // A topic the bag does not have is named with the ones it has.
    let o = replay(&[
        "--points",
        bag.to_str().unwrap(),
        "--topic",
        "/velodyne_points",
        "--sensor-height",
        "1.73",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("no channel on topic /velodyne_points (topics: /points)"),
        "{}",
        text(&o)
    );
}
