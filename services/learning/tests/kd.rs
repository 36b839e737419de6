//! KD labels: the world → vehicle transform round trip, EDFL point and region rules, the
//! perfect-FL teacher.

use glam::Vec3;
use invs_geometry::{Box3d, Detection, Pose};
use invs_learning::{
    DetectionRegion, EdflParams, PointCounter, TeacherParams, TeacherScope, TruthView, edfl_labels,
    teacher_labels, teacher_labels_world,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// `n` points spread inside `b` (vehicle frame), deterministic.
fn points_in(b: &Box3d, n: usize, rng: &mut ChaCha8Rng) -> Vec<[f32; 4]> {
    let (s, c) = b.yaw_rad.sin_cos();
    (0..n)
        .map(|_| {
            let lx = rng.random_range(-0.45..0.45) * b.size_m.x;
            let ly = rng.random_range(-0.45..0.45) * b.size_m.y;
            let lz = rng.random_range(-0.45..0.45) * b.size_m.z;
            [
                b.center_m.x + c * lx - s * ly,
                b.center_m.y + s * lx + c * ly,
                b.center_m.z + lz,
                0.5,
            ]
        })
        .collect()
}

fn car(x: f32, y: f32, yaw: f32) -> Box3d {
    Box3d::new(Vec3::new(x, y, -1.6), Vec3::new(4.5, 1.9, 1.6), yaw)
}

#[test]
fn world_vehicle_round_trip() {
    let world_from_vehicle = Pose::new(103.5, -42.25, 2.5, 2.4);
    let b = car(20.0, -3.0, 0.7);
    let w = world_from_vehicle.transform_box(&b);
    let back = world_from_vehicle.inverse().transform_box(&w);
    assert!((back.center_m - b.center_m).length() < 1e-4, "{back:?}");
    assert!((back.yaw_rad - b.yaw_rad).abs() < 1e-5);
    assert_eq!(back.size_m, b.size_m);
}

#[test]
fn edfl_keeps_boxes_with_enough_points_and_drops_others() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let world_from_vehicle = Pose::new(50.0, 20.0, 2.5, -1.1);
    // Vehicle-frame truth: six points, exactly five, four-but-inside-margin, none, outside region.
    let six = car(15.0, 2.0, 0.3);
    let five = car(30.0, -6.0, 1.2);
    let margin = car(22.0, 9.0, -0.4);
    let empty = car(40.0, 0.0, 0.0);
    let behind = car(-12.0, 0.0, 0.0);
    let mut cloud = points_in(&six, 6, &mut rng);
    cloud.extend(points_in(&five, 5, &mut rng));
    cloud.extend(points_in(&behind, 50, &mut rng));
    // Six points just outside `margin`'s box along its length, within the 0.2 m growth.
    let (s, c) = margin.yaw_rad.sin_cos();
    for i in 0..6 {
        let lx = 0.5 * margin.size_m.x + 0.1;
        let ly = -0.5 + 0.2 * i as f32;
        cloud.push([
            margin.center_m.x + c * lx - s * ly,
            margin.center_m.y + s * lx + c * ly,
            margin.center_m.z,
            0.1,
        ]);
    }
    // Background clutter far from every box.
    for _ in 0..2000 {
        cloud.push([
            rng.random_range(0.0..80.0),
            rng.random_range(25.0..40.0),
            rng.random_range(-2.5..0.0),
            0.0,
        ]);
    }
    let boxes = [six, five, margin, empty, behind];
    let global_map: Vec<Detection> = boxes
        .iter()
        .enumerate()
        .map(|(i, b)| Detection::new(world_from_vehicle.transform_box(b), 0.5 + 0.1 * i as f32))
        .collect();
    let mut out = Vec::new();
    let st = edfl_labels(
        &global_map,
        &world_from_vehicle,
        &cloud,
        &EdflParams::default(),
        &mut out,
        &mut Vec::new(),
    );
    assert_eq!(st.candidates, 5);
    assert_eq!(st.kept, 2, "{st:?}");
    assert_eq!(
        st.too_few_points, 2,
        "exactly 5 points is not > 5; no points"
    );
    assert_eq!(st.outside_region, 1);
    assert_eq!(out.len(), 2);
    for (label, (truth, score)) in out.iter().zip([(six, 0.5f32), (margin, 0.7)]) {
        assert!(
            (label.bbox.center_m - truth.center_m).length() < 1e-3,
            "{label:?}"
        );
        assert!((label.bbox.yaw_rad - truth.yaw_rad).abs() < 1e-4);
        assert_eq!(label.score, score, "the fused score is kept");
    }
    // Without the margin the margin box loses its points.
    let mut out = Vec::new();
    let p = EdflParams {
        margin_m: 0.0,
        ..EdflParams::default()
    };
    let st = edfl_labels(
        &global_map,
        &world_from_vehicle,
        &cloud,
        &p,
        &mut out,
        &mut Vec::new(),
    );
    assert_eq!(st.kept, 1);
    // min_points = 4 keeps "five" too.
    let mut out = Vec::new();
    let p = EdflParams {
        min_points: 4,
        ..EdflParams::default()
    };
    let mut ignore = Vec::new();
    let st = edfl_labels(
        &global_map,
        &world_from_vehicle,
        &cloud,
        &p,
        &mut out,
        &mut ignore,
    );
    assert_eq!(st.kept, 3);
    assert!(ignore.is_empty(), "no ignore list without the rule");

    // Confidence bands: "six" (0.5) is uncertain under 0.65 and "five" has too few but some
    // points: both ignored; "margin" (0.7) stays a label; "empty" (no points) is background.
    let p = EdflParams {
        confident_score: 0.65,
        ignore_uncertain: true,
        ..EdflParams::default()
    };
    let (mut out, mut ignore) = (Vec::new(), Vec::new());
    let st = edfl_labels(
        &global_map,
        &world_from_vehicle,
        &cloud,
        &p,
        &mut out,
        &mut ignore,
    );
    assert_eq!(
        (st.kept, st.ignored, st.too_few_points),
        (1, 2, 2),
        "{st:?}"
    );
    assert!((out[0].bbox.center_m - margin.center_m).length() < 1e-3);
    assert!((ignore[0].center_m - six.center_m).length() < 1e-3);
    assert!((ignore[1].center_m - five.center_m).length() < 1e-3);
    // Under the label threshold a box is background, not ignored.
    let p = EdflParams {
        min_score: 0.55,
        ..p
    };
    let (mut out, mut ignore) = (Vec::new(), Vec::new());
    let st = edfl_labels(
        &global_map,
        &world_from_vehicle,
        &cloud,
        &p,
        &mut out,
        &mut ignore,
    );
    assert_eq!((st.low_score, st.kept, st.ignored), (1, 1, 1), "{st:?}");
}

#[test]
fn point_counter_matches_the_geometry_crate() {
    let mut rng = ChaCha8Rng::seed_from_u64(10);
    for _ in 0..200 {
        let b = Box3d::new(
            Vec3::new(
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                rng.random_range(-1.0..1.0),
            ),
            Vec3::new(
                rng.random_range(0.5..8.0),
                rng.random_range(0.5..3.0),
                rng.random_range(0.5..3.0),
            ),
            rng.random_range(-3.2..3.2),
        );
        let pc = PointCounter::new(&b, 0.2);
        for _ in 0..200 {
            let p = [
                rng.random_range(-10.0..10.0),
                rng.random_range(-10.0..10.0),
                rng.random_range(-3.0..3.0),
                0.0f32,
            ];
            assert_eq!(
                pc.contains(&p),
                b.contains_point(Vec3::new(p[0], p[1], p[2]), 0.2),
                "{b:?} {p:?}"
            );
        }
    }
}

#[test]
fn teacher_labels_own_and_fleet_scope() {
    let views = [
        TruthView {
            vehicle_box: car(10.0, 0.0, 0.0),
            own_points: 5,
            fleet_seen: true,
        },
        TruthView {
            vehicle_box: car(20.0, 5.0, 0.0),
            own_points: 4,
            fleet_seen: true,
        },
        TruthView {
            vehicle_box: car(25.0, -5.0, 0.0),
            own_points: 0,
            fleet_seen: false,
        },
        TruthView {
            vehicle_box: car(85.0, 0.0, 0.0),
            own_points: 100,
            fleet_seen: true,
        },
    ];
    let mut out = Vec::new();
    let mut ignore = Vec::new();
    let st = teacher_labels(views, &TeacherParams::default(), &mut out, &mut ignore);
    assert_eq!((st.kept, st.too_few_points, st.outside_region), (1, 2, 1));
    assert!(ignore.is_empty());
    // With the ignore rule the 4-point object is ignored; the unseen one stays background.
    let p = TeacherParams {
        ignore_few_points: true,
        ..TeacherParams::default()
    };
    let st = teacher_labels(views, &p, &mut Vec::new(), &mut ignore);
    assert_eq!((st.kept, st.ignored), (1, 1));
    assert_eq!(ignore, vec![views[1].vehicle_box]);
    assert_eq!(out[0].score, 1.0);
    let mut out = Vec::new();
    let p = TeacherParams {
        scope: TeacherScope::Fleet,
        ..TeacherParams::default()
    };
    assert_eq!(teacher_labels(views, &p, &mut out, &mut Vec::new()).kept, 2);

    // World-frame truth counted against the own cloud: ≥ 5 (inclusive).
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let pose = Pose::new(-30.0, 12.0, 2.5, 0.4);
    let a = car(12.0, 3.0, 0.2);
    let b = car(18.0, -4.0, 0.2);
    let mut cloud = points_in(&a, 5, &mut rng);
    cloud.extend(points_in(&b, 4, &mut rng));
    let world = [pose.transform_box(&a), pose.transform_box(&b)];
    let mut out = Vec::new();
    let st = teacher_labels_world(
        &world,
        &pose,
        &cloud,
        5,
        0.2,
        &DetectionRegion::default(),
        &mut out,
    );
    assert_eq!((st.kept, st.too_few_points), (1, 1));
    assert!((out[0].bbox.center_m - a.center_m).length() < 1e-3);
}

#[test]
fn invalid_boxes_are_skipped_not_labelled() {
    let mut bad = car(10.0, 0.0, 0.0);
    bad.center_m.x = f32::NAN;
    let mut out = Vec::new();
    let st = edfl_labels(
        &[Detection::new(bad, 0.9)],
        &Pose::IDENTITY,
        &[[10.0, 0.0, -1.6, 0.0]; 10],
        &EdflParams::default(),
        &mut out,
        &mut Vec::new(),
    );
    assert_eq!((st.invalid, st.kept), (1, 0));
    assert!(out.is_empty());
}

/// Regression (fuzzing, issue 13, `msg_learner`): a training cloud whose header carried a NaN
/// pose z made every EDFL label NaN in z (the map box was checked in the world frame only, and
/// a NaN z passes the region's x/y test and the point count), so NaN boxes reached training.
#[test]
fn edfl_labels_of_a_non_finite_pose_are_dropped() {
    let world_box = Box3d::new(Vec3::new(20.0, 0.0, 0.8), Vec3::new(4.0, 1.8, 1.6), 0.0);
    let cloud: Vec<[f32; 4]> = (0..50)
        .map(|i| [19.0 + 0.04 * i as f32, 0.1, 0.8, 0.5])
        .collect();
    let map = [Detection::new(world_box, 0.9)];
    for pose in [
        Pose::new(0.0, 0.0, f64::NAN, 0.0),
        Pose::new(f64::NAN, 0.0, 0.0, 0.0),
        Pose::new(0.0, 0.0, 0.0, f64::INFINITY),
    ] {
        let mut out = Vec::new();
        let st = edfl_labels(
            &map,
            &pose,
            &cloud,
            &EdflParams::default(),
            &mut out,
            &mut Vec::new(),
        );
        assert!(out.is_empty(), "{pose:?}: {out:?}");
        assert_eq!((st.candidates, st.invalid), (1, 1), "{pose:?}: {st:?}");
    }
    // The same map and cloud with a finite pose give the label.
    let mut out = Vec::new();
    edfl_labels(
        &map,
        &Pose::IDENTITY,
        &cloud,
        &EdflParams::default(),
        &mut out,
        &mut Vec::new(),
    );
    assert_eq!(out.len(), 1);
}
