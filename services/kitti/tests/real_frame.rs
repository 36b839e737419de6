//! The real KITTI frame 000008 (tests/data/kitti/README.md): the reader must read it, and
//! the labels converted to the LiDAR frame through its calibration must enclose their points.

use glam::Vec3;
use invs_kitti::{Calib, label_from_box, read_labels, read_velodyne};
use std::path::PathBuf;

fn data_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/kitti/training")
}

#[test]
fn real_frame_labels_enclose_their_points() {
    let dir = data_dir();
    let points = read_velodyne(&dir.join("velodyne/000008.bin")).unwrap();
    assert_eq!(points.len(), 17_238);
    let labels = read_labels(&dir.join("label_2/000008.txt")).unwrap();
    assert_eq!(labels.len(), 10);
    let cars: Vec<_> = labels.iter().filter(|l| l.is_car()).collect();
    assert_eq!(cars.len(), 6);
    let calib = Calib::read(&dir.join("calib/000008.txt")).unwrap();

    let mut counts = Vec::new();
    for car in &cars {
        let b = car.to_lidar_box(&calib).unwrap();
        let inside = points
            .iter()
            .filter(|p| b.contains_point(Vec3::new(p[0], p[1], p[2]), 0.0))
            .count();
        // The same box grown by 1 m may gain ground and clutter points but must not multiply
        // them: a box shifted off its car would find most of its points only in the margin.
        let grown = points
            .iter()
            .filter(|p| b.contains_point(Vec3::new(p[0], p[1], p[2]), 0.3))
            .count();
        counts.push((inside, grown, b));
    }
    eprintln!(
        "points inside each car box (exact, +0.3 m): {:?}",
        counts.iter().map(|c| (c.0, c.1)).collect::<Vec<_>>()
    );
    // Every car has points; the five unoccluded-enough ones have many.
    assert!(counts.iter().all(|c| c.0 >= 10), "{counts:?}");
    assert!(
        counts.iter().filter(|c| c.0 >= 50).count() >= 5,
        "{counts:?}"
    );
    for (inside, grown, _) in &counts {
        assert!(*inside as f32 >= 0.5 * *grown as f32, "{inside} vs {grown}");
    }
    // A box moved by its own length finds far fewer points: the test can fail.
    let (inside, _, b) = counts[1];
    let mut moved = b;
    moved.center_m.x += b.size_m.x;
    let n = points
        .iter()
        .filter(|p| moved.contains_point(Vec3::new(p[0], p[1], p[2]), 0.0))
        .count();
    assert!(n * 3 < inside, "moved box still has {n} of {inside} points");
}

#[test]
fn real_frame_projection_matches_labelled_2d_boxes() {
    let dir = data_dir();
    let labels = read_labels(&dir.join("label_2/000008.txt")).unwrap();
    let calib = Calib::read(&dir.join("calib/000008.txt")).unwrap();
    for car in labels.iter().filter(|l| l.is_car() && l.truncated == 0.0) {
        let b = car.to_lidar_box(&calib).unwrap();
        let ours = label_from_box(&b, None, &calib, 1242, 375);
        // KITTI's 2D boxes are drawn by annotators, the 3D boxes fitted to LiDAR: they agree to a
        // few pixels, not exactly.
        for k in 0..4 {
            let d = (ours.bbox_px[k] - car.bbox_px[k]).abs();
            assert!(d < 12.0, "{:?} vs {:?}", ours.bbox_px, car.bbox_px);
        }
        assert!(
            (ours.alpha_rad - car.alpha_rad).abs() < 0.05,
            "{} vs {}",
            ours.alpha_rad,
            car.alpha_rad
        );
        // Camera box round-trips to the label's own numbers.
        for k in 0..3 {
            assert!((ours.location_cam_m[k] - car.location_cam_m[k]).abs() < 1e-4);
        }
        assert!((ours.rotation_y_rad - car.rotation_y_rad).abs() < 1e-5);
    }
}

#[test]
fn calib_written_and_read_back_is_identical() {
    let dir = data_dir();
    let calib = Calib::read(&dir.join("calib/000008.txt")).unwrap();
    let back = Calib::parse(&calib.to_text(), "mem").unwrap();
    assert_eq!(back, calib);
}
