//! The KITTI export: layout, byte-identical re-runs, and a round trip through invs-kitti.

mod common;

use invs_kitti::{Calib, read_labels, read_velodyne};
use invs_sim::MIN_POINTS_SEEN;
use invs_sim::export::export;
use invs_sim::truth::{VehicleFrameMeta, WorldFrameTruth};
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("invs-sim-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

#[test]
fn export_is_byte_identical_for_the_same_seed() {
    let (a, b) = (tmp("det-a"), tmp("det-b"));
    export(&mut common::world("smoke"), &a, 6, |_| {}).unwrap();
    export(&mut common::world("smoke"), &b, 6, |_| {}).unwrap();
    let (fa, fb) = (files(&a), files(&b));
    assert_eq!(
        fa.len(),
        1 + 6 + 2 * 4 * 6,
        "sensor.json + world × 6 + 2 vehicles × 4 kinds × 6"
    );
    // The export declares its clouds' frame (invs_perception::frame reads it).
    let sensor: invs_dataset::read::SensorInfo =
        serde_json::from_slice(&std::fs::read(a.join("sensor.json")).unwrap()).unwrap();
    assert_eq!(sensor.sensor_height_m, 2.5);
    assert_eq!(fa.len(), fb.len());
    for (x, y) in fa.iter().zip(&fb) {
        assert_eq!(x.strip_prefix(&a).unwrap(), y.strip_prefix(&b).unwrap());
        assert!(
            std::fs::read(x).unwrap() == std::fs::read(y).unwrap(),
            "{} differs",
            x.display()
        );
    }
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn kitti_reader_reads_back_the_export() {
    let out = tmp("roundtrip");
    let mut w = common::world("crossroad");
    let frames = 4;
    let summary = export(&mut w, &out, frames, |_| {}).unwrap();
    assert_eq!(summary.frames, frames);
    assert!(summary.labels > 0);
    // Re-create the clouds of the last frame and compare them with the files.
    let mut w2 = common::world("crossroad");
    for _ in 1..frames {
        w2.step();
    }
    let last = format!("{:06}", frames - 1);
    let world_bytes = std::fs::read(out.join("world").join(format!("{last}.json"))).unwrap();
    assert_eq!(world_bytes, serde_json::to_vec(&w2.world_truth()).unwrap());
    let world: WorldFrameTruth = serde_json::from_slice(&world_bytes).unwrap();
    assert_eq!(world.frame, frames - 1);
    let mut n_labels = 0;
    for k in 0..w2.num_intelligent() {
        let dir = out.join(format!("vehicle_{k}"));
        let mut cloud = Vec::new();
        w2.scan_into(k, &mut cloud);
        let read = read_velodyne(&dir.join("velodyne").join(format!("{last}.bin"))).unwrap();
        assert_eq!(
            read, cloud,
            "vehicle {k}: velodyne file differs from the scan"
        );
        let calib = Calib::read(&dir.join("calib").join(format!("{last}.txt"))).unwrap();
        let meta_bytes = std::fs::read(dir.join("meta").join(format!("{last}.json"))).unwrap();
        assert_eq!(meta_bytes, serde_json::to_vec(&w2.vehicle_meta(k)).unwrap());
        let meta: VehicleFrameMeta = serde_json::from_slice(&meta_bytes).unwrap();
        let labels = read_labels(&dir.join("label_2").join(format!("{last}.txt"))).unwrap();
        let expected: Vec<_> = meta
            .objects
            .iter()
            .filter(|o| o.points >= MIN_POINTS_SEEN)
            .collect();
        assert_eq!(
            labels.len(),
            expected.len(),
            "vehicle {k}: one label per object with ≥ 5 points"
        );
        for (l, o) in labels.iter().zip(&expected) {
            assert_eq!(l.kind, "Car");
            let b = l.to_lidar_box(&calib).unwrap();
            let t = &o.vehicle_box;
            assert!(
                (b.center_m - t.center_m).abs().max_element() <= 1e-3,
                "{b:?} vs {t:?}"
            );
            assert!((b.size_m - t.size_m).abs().max_element() <= 1e-3);
            let dyaw = invs_geometry::wrap_angle_rad((b.yaw_rad - t.yaw_rad) as f64).abs();
            assert!(dyaw <= 1e-3, "yaw {} vs {}", b.yaw_rad, t.yaw_rad);
        }
        n_labels += labels.len();
    }
    assert!(n_labels > 0);
    let _ = std::fs::remove_dir_all(&out);
}
