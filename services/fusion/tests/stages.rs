//! Each stage pinned on hand-made frames with known answers.

use glam::Vec3;
use invs_fusion::{
    Assignment, FusedMap, Fuser, FusionConfig, Method, Rejection, ScoreRule, VehicleInput,
    fuse_frame,
};
use invs_geometry::{Box3d, BoxError, Detection, Pose};
use std::f32::consts::PI;

fn det(x: f32, y: f32, yaw: f32, score: f32) -> Detection {
    Detection::new(
        Box3d::new(Vec3::new(x, y, 0.8), Vec3::new(4.0, 1.8, 1.6), yaw),
        score,
    )
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

/// Vehicles 1, 2, … all at the world origin, each sending one list.
fn at_identity<'a>(lists: &[&'a [Detection]]) -> Vec<VehicleInput<'a>> {
    lists
        .iter()
        .enumerate()
        .map(|(i, o)| VehicleInput {
            vehicle_id: i as u32 + 1,
            world_from_vehicle: Pose::IDENTITY,
            objects: o,
        })
        .collect()
}

fn run(inputs: &[VehicleInput<'_>], m: Method) -> FusedMap {
    fuse_frame(inputs, m, &FusionConfig::default()).unwrap().0
}

#[test]
fn weighted_mean_across_two_poses() {
    // Vehicle 7 at the origin; vehicle 9 at (20, 0) facing back (yaw π) sees the same car.
    let a = [det(10.0, 0.0, 0.0, 0.8)];
    let mut b0 = det(10.0, 0.5, PI, 0.2);
    b0.bbox.size_m = Vec3::new(5.0, 2.0, 2.0);
    let b = [b0];
    let inputs = [
        VehicleInput {
            vehicle_id: 7,
            world_from_vehicle: Pose::IDENTITY,
            objects: &a,
        },
        VehicleInput {
            vehicle_id: 9,
            world_from_vehicle: Pose::new(20.0, 0.0, 0.0, std::f64::consts::PI),
            objects: &b,
        },
    ];
    // In the world: (10, 0) p 0.8 and (10, −0.5) p 0.2 → γ = (0.8, 0.2).
    let m = run(&inputs, Method::ThreeStage);
    assert_eq!(m.objects().len(), 1);
    let o = m.objects()[0];
    let d = o.detection;
    assert!(close(d.bbox.center_m.x, 10.0, 1e-5));
    assert!(close(d.bbox.center_m.y, -0.1, 1e-5), "{:?}", d.bbox);
    assert!(close(d.bbox.size_m.x, 0.8 * 4.0 + 0.2 * 5.0, 1e-5));
    assert!(close(d.bbox.size_m.z, 0.8 * 1.6 + 0.2 * 2.0, 1e-5));
    // Yaws 0 and π + π = 0 in the world: no turn needed.
    assert!(close(d.bbox.yaw_rad, 0.0, 1e-5));
    // q = Σγp = (0.64 + 0.04) / 1.0
    assert!(close(d.score, 0.68, 1e-6));
    assert_eq!(m.support(&o), &[7, 9]);
    assert_eq!(o.num_members, 2);

    let mean = run(&inputs, Method::Mean).objects()[0].detection;
    assert!(close(mean.bbox.center_m.y, -0.25, 1e-5));
    assert!(close(mean.bbox.size_m.x, 4.5, 1e-5));
    assert!(close(mean.score, 0.8, 1e-6));

    let max = run(&inputs, Method::MaxScore).objects()[0].detection;
    assert_eq!(max, a[0]);
}

#[test]
fn score_rules() {
    let a = [det(0.0, 0.0, 0.0, 0.5)];
    let b = [det(0.5, 0.0, 0.0, 0.6)];
    let inputs = [
        VehicleInput {
            vehicle_id: 1,
            world_from_vehicle: Pose::IDENTITY,
            objects: &a,
        },
        VehicleInput {
            vehicle_id: 2,
            world_from_vehicle: Pose::IDENTITY,
            objects: &b,
        },
    ];
    let with = |rule| {
        let cfg = FusionConfig {
            score_rule: rule,
            ..Default::default()
        };
        fuse_frame(&inputs, Method::ThreeStage, &cfg)
            .unwrap()
            .0
            .objects()[0]
            .detection
            .score
    };
    assert!(close(
        with(ScoreRule::WeightedMean),
        (0.25 + 0.36) / 1.1,
        1e-6
    ));
    assert!(close(with(ScoreRule::Max), 0.6, 1e-6));
    assert!(close(with(ScoreRule::NoisyOr), 1.0 - 0.5 * 0.4, 1e-6));
    // Footprints 0.5 m apart along their 4 m length: BEV IoU 3.5 / 4.5; the weaker vote counts
    // that much.
    let o = 3.5 / 4.5;
    assert!(close(
        with(ScoreRule::Agreement),
        1.0 - 0.4 * (1.0 - 0.5 * o),
        1e-5
    ));
}

#[test]
fn yaw_is_pi_aligned_to_the_heaviest_member_and_circular() {
    // Heaviest member says 0.1 rad; a weak one says the opposite heading (π − 0.1).
    let a = [det(0.0, 0.0, 0.1, 0.9)];
    let b = [det(0.3, 0.0, PI - 0.1, 0.1)];
    let inputs = [
        VehicleInput {
            vehicle_id: 1,
            world_from_vehicle: Pose::IDENTITY,
            objects: &a,
        },
        VehicleInput {
            vehicle_id: 2,
            world_from_vehicle: Pose::IDENTITY,
            objects: &b,
        },
    ];
    let y = run(&inputs, Method::ThreeStage).objects()[0]
        .detection
        .bbox
        .yaw_rad;
    // Turned to −0.1; weighted circular mean of 0.1 (0.9) and −0.1 (0.1).
    let want = (0.9f64 * 0.1f64.sin() + 0.1 * (-0.1f64).sin())
        .atan2(0.9 * 0.1f64.cos() + 0.1 * 0.1f64.cos());
    assert!(close(y, want as f32, 1e-5), "{y} vs {want}");
    // Mean fusion aligns to the most confident member too, then weighs equally → 0.
    let y = run(&inputs, Method::Mean).objects()[0]
        .detection
        .bbox
        .yaw_rad;
    assert!(close(y, 0.0, 1e-5), "{y}");

    // Near ±π a linear mean would give 0 (the opposite heading); the circular mean gives π.
    let a = [det(0.0, 0.0, 3.1, 0.5)];
    let b = [det(0.3, 0.0, -3.1, 0.5)];
    let inputs = [
        VehicleInput {
            vehicle_id: 1,
            world_from_vehicle: Pose::IDENTITY,
            objects: &a,
        },
        VehicleInput {
            vehicle_id: 2,
            world_from_vehicle: Pose::IDENTITY,
            objects: &b,
        },
    ];
    let y = run(&inputs, Method::ThreeStage).objects()[0]
        .detection
        .bbox
        .yaw_rad;
    assert!(close(y.abs(), PI, 1e-5), "{y}");
    // Just under π/2 apart: no turn; just over: the weak one is turned by π. (Members this far
    // apart only share a cluster with centre association.)
    let centre = FusionConfig {
        association: invs_fusion::Association::Centre,
        ..Default::default()
    };
    for (other, want) in [(1.57f32, 0.785f32), (1.58, (1.58 - PI) / 2.0)] {
        let a = [det(0.0, 0.0, 0.0, 0.5)];
        let b = [det(0.3, 0.0, other, 0.5)];
        let inputs = [
            VehicleInput {
                vehicle_id: 1,
                world_from_vehicle: Pose::IDENTITY,
                objects: &a,
            },
            VehicleInput {
                vehicle_id: 2,
                world_from_vehicle: Pose::IDENTITY,
                objects: &b,
            },
        ];
        let y = fuse_frame(&inputs, Method::ThreeStage, &centre)
            .unwrap()
            .0
            .objects()[0]
            .detection
            .bbox
            .yaw_rad;
        assert!(close(y, want, 1e-5), "{y} vs {want}");
    }
}

#[test]
fn ties_go_to_the_first_member_in_input_order() {
    let a = [det(0.0, 0.0, 0.0, 0.7)];
    let b = [det(0.4, 0.0, 0.2, 0.7)];
    let va = VehicleInput {
        vehicle_id: 1,
        world_from_vehicle: Pose::IDENTITY,
        objects: &a,
    };
    let vb = VehicleInput {
        vehicle_id: 2,
        world_from_vehicle: Pose::IDENTITY,
        objects: &b,
    };
    assert_eq!(
        run(&[va, vb], Method::MaxScore).objects()[0].detection,
        a[0]
    );
    assert_eq!(
        run(&[vb, va], Method::MaxScore).objects()[0].detection,
        b[0]
    );
    // Mean fusion's yaw reference follows the same rule: both within π/2 here, so the result is
    // the plain mean either way.
    let y = run(&[vb, va], Method::Mean).objects()[0]
        .detection
        .bbox
        .yaw_rad;
    assert!(close(y, 0.1, 1e-5));
}

#[test]
fn pruning_keeps_higher_score_and_reports_it_in_the_associations() {
    // A 12 m truck box and a car box whose centres are 3 m apart (two clusters at eps 1.5) but
    // overlap in 3D; a far car stays.
    let truck = Detection::new(
        Box3d::new(Vec3::new(0.0, 0.0, 1.5), Vec3::new(12.0, 2.5, 3.0), 0.0),
        0.6,
    );
    let car = det(3.0, 0.0, 0.0, 0.9);
    let far = det(40.0, 0.0, 0.0, 0.3);
    let objs = [truck, car, far];
    let inputs = [VehicleInput {
        vehicle_id: 4,
        world_from_vehicle: Pose::IDENTITY,
        objects: &objs,
    }];
    assert!(invs_geometry::iou_3d(&truck.bbox, &car.bbox) > 0.1);
    let (m, stats) = fuse_frame(&inputs, Method::ThreeStage, &FusionConfig::default()).unwrap();
    assert_eq!(stats.clusters, 3);
    assert_eq!(stats.pruned, 1);
    let scores: Vec<f32> = m.objects().iter().map(|o| o.detection.score).collect();
    assert_eq!(scores, vec![0.9, 0.3]);
    assert_eq!(
        m.assignments(0),
        &[
            Assignment::Clustered {
                cluster: 0,
                fused: None
            },
            Assignment::Clustered {
                cluster: 1,
                fused: Some(0)
            },
            Assignment::Clustered {
                cluster: 2,
                fused: Some(1)
            },
        ]
    );
    assert_eq!(
        m.association_matrix(0),
        vec![
            vec![true, false, false],
            vec![false, true, false],
            vec![false, false, true]
        ]
    );
    // Raise the truck's score: now it wins and the car goes.
    let objs = [
        Detection {
            score: 0.95,
            ..truck
        },
        car,
        far,
    ];
    let inputs = [VehicleInput {
        vehicle_id: 4,
        world_from_vehicle: Pose::IDENTITY,
        objects: &objs,
    }];
    let m = run(&inputs, Method::ThreeStage);
    assert_eq!(m.objects().len(), 2);
    assert_eq!(m.objects()[0].detection.bbox.size_m.x, 12.0);
    // δ = 1 keeps everything (IoU never exceeds 1).
    let cfg = FusionConfig {
        prune_iou: 1.0,
        ..Default::default()
    };
    assert_eq!(
        fuse_frame(&inputs, Method::ThreeStage, &cfg)
            .unwrap()
            .0
            .objects()
            .len(),
        3
    );
}

#[test]
fn bad_input_is_rejected_per_object_and_counted() {
    let good = det(5.0, 0.0, 0.0, 0.5);
    let mut nan = good;
    nan.bbox.center_m.y = f32::NAN;
    let mut inf = good;
    inf.bbox.yaw_rad = f32::INFINITY;
    let mut neg = good;
    neg.bbox.size_m.x = -1.0;
    let mut huge = good;
    huge.bbox.size_m.x = 500.0;
    let mut far = good;
    far.bbox.center_m.x = 1e9;
    let objs = [
        nan,
        good,
        inf,
        neg,
        huge,
        far,
        Detection { score: 0.0, ..good },
        Detection { score: 1.5, ..good },
        Detection {
            score: f32::NAN,
            ..good
        },
    ];
    let other = [det(5.2, 0.0, 0.0, 0.5)];
    let inputs = [
        VehicleInput {
            vehicle_id: 1,
            world_from_vehicle: Pose::IDENTITY,
            objects: &objs,
        },
        VehicleInput {
            vehicle_id: 2,
            world_from_vehicle: Pose::new(f64::NAN, 0.0, 0.0, 0.0),
            objects: &other,
        },
        // A valid local box that lands at an absurd world position.
        VehicleInput {
            vehicle_id: 3,
            world_from_vehicle: Pose::new(99_999.0, 0.0, 0.0, 0.0),
            objects: &other,
        },
    ];
    for method in Method::ALL {
        let (m, s) = fuse_frame(&inputs, method, &FusionConfig::default()).unwrap();
        assert_eq!(s.input_objects, 11);
        assert_eq!(s.rejected_non_finite, 2);
        assert_eq!(s.rejected_non_positive_size, 1);
        assert_eq!(s.rejected_size_too_large, 1);
        assert_eq!(s.rejected_out_of_range, 2);
        assert_eq!(s.rejected_score, 3);
        assert_eq!(s.rejected_bad_pose, 1);
        assert_eq!(s.rejected(), 10);
        assert_eq!(m.objects().len(), 1);
        assert_eq!(m.objects()[0].detection, good);
        assert_eq!(
            m.assignments(1),
            &[Assignment::Rejected(Rejection::BadPose)]
        );
        assert_eq!(
            m.assignments(0)[0],
            Assignment::Rejected(Rejection::Box(BoxError::NonFinite))
        );
    }
}

#[test]
fn empty_frames_give_empty_maps() {
    let (m, s) = fuse_frame(&[], Method::ThreeStage, &FusionConfig::default()).unwrap();
    assert!(m.objects().is_empty());
    assert_eq!(s.clusters, 0);
    let none: [Detection; 0] = [];
    let inputs = [VehicleInput {
        vehicle_id: 1,
        world_from_vehicle: Pose::IDENTITY,
        objects: &none,
    }];
    let (m, _) = fuse_frame(&inputs, Method::Mean, &FusionConfig::default()).unwrap();
    assert!(m.objects().is_empty());
    assert_eq!(m.num_vehicles(), 1);
    assert!(m.assignments(0).is_empty());
}

#[test]
fn min_samples_drops_lone_objects_as_noise() {
    let a = [det(0.0, 0.0, 0.0, 0.5), det(30.0, 0.0, 0.0, 0.9)];
    let b = [det(0.5, 0.0, 0.0, 0.5)];
    let inputs = [
        VehicleInput {
            vehicle_id: 1,
            world_from_vehicle: Pose::IDENTITY,
            objects: &a,
        },
        VehicleInput {
            vehicle_id: 2,
            world_from_vehicle: Pose::IDENTITY,
            objects: &b,
        },
    ];
    let cfg = FusionConfig {
        min_samples: 2,
        ..Default::default()
    };
    let (m, s) = fuse_frame(&inputs, Method::ThreeStage, &cfg).unwrap();
    assert_eq!(s.noise, 1);
    assert_eq!(m.objects().len(), 1);
    assert_eq!(m.assignments(0)[1], Assignment::Noise);
}

#[test]
fn invalid_config_is_refused_with_the_field() {
    let cfg = FusionConfig {
        eps_m: -1.0,
        ..Default::default()
    };
    assert_eq!(Fuser::new(&cfg).unwrap_err().path, "fusion.eps_m");
}

#[test]
fn method_names_parse() {
    for m in Method::ALL {
        assert_eq!(m.name().parse::<Method>().unwrap(), m);
    }
    assert!(
        "average"
            .parse::<Method>()
            .unwrap_err()
            .contains("three-stage")
    );
}

/// Two vehicles see one car; one of them has it 90° off (length ↔ width). The box association
/// keeps the two apart (the wrong box cannot drag the right one); centre association merges.
#[test]
fn box_association_separates_boxes_90_degrees_apart_and_centre_merges_them() {
    let a = [det(10.0, 0.0, 0.0, 0.8)];
    let b = [det(10.3, 0.0, PI / 2.0, 0.6)];
    // 180° apart is the same undirected box: still one cluster.
    let c = [det(10.0, 0.2, PI, 0.5)];
    let objs: [&[Detection]; 3] = [&a, &b, &c];
    let frame = [0u32, 1, 2].map(|k| VehicleInput {
        vehicle_id: k,
        world_from_vehicle: Pose::IDENTITY,
        objects: objs[k as usize],
    });
    let cfg = FusionConfig {
        prune_iou: 1.0,
        ..Default::default()
    };
    let (boxed, stats) = fuse_frame(&frame, Method::ThreeStage, &cfg).unwrap();
    assert_eq!(stats.clusters, 2, "{boxed:?}");
    assert_eq!(boxed.assignments(0), boxed.assignments(2));
    assert_ne!(boxed.assignments(0), boxed.assignments(1));
    let centre = FusionConfig {
        association: invs_fusion::Association::Centre,
        ..cfg
    };
    let (_, stats) = fuse_frame(&frame, Method::ThreeStage, &centre).unwrap();
    assert_eq!(stats.clusters, 1);
}

#[test]
fn association_distance_is_the_7d_box_distance_with_axial_heading() {
    use invs_fusion::{association_distance_sq, axial_heading_diff_rad};
    let a = Box3d::new(Vec3::new(1.0, 2.0, 0.5), Vec3::new(4.0, 2.0, 1.5), 0.1);
    let b = Box3d::new(Vec3::new(2.0, 0.0, 0.5), Vec3::new(3.0, 2.0, 1.0), 0.1 + PI);
    // Δx 1, Δy 2, Δl 1, Δh 0.5, δ 0 (π apart).
    let want = 1.0 + 4.0 + 1.0 + 0.25;
    assert!((association_distance_sq(&a, &b) - want).abs() < 1e-5);
    assert!((axial_heading_diff_rad(0.0, 3.0) - (std::f64::consts::PI - 3.0)).abs() < 1e-12);
    assert!((axial_heading_diff_rad(3.0, -3.0) - (2.0 * std::f64::consts::PI - 6.0)).abs() < 1e-12);
    let d = axial_heading_diff_rad(0.0, std::f64::consts::FRAC_PI_2);
    assert!((d - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
}

#[test]
fn association_names_parse() {
    use invs_fusion::Association;
    for a in Association::ALL {
        assert_eq!(a.name().parse::<Association>().unwrap(), a);
    }
    let c: FusionConfig = serde_json::from_str(r#"{"association": "centre"}"#).unwrap();
    assert_eq!(c.association, Association::Centre);
    assert_eq!(FusionConfig::default().association, Association::Box);
    assert!("7d".parse::<Association>().is_err());
}

/// `average_min_iou`: a member that disagrees with the most confident one (here 35° off in
/// heading, BEV IoU ≈ 0.45) stays out of the three-stage average and score; 0 averages all.
#[test]
fn the_average_gate_keeps_disagreeing_members_out() {
    let best = det(10.0, 0.0, 0.0, 0.9);
    let off = det(10.3, 0.0, 35f32.to_radians(), 0.6);
    let near = det(10.2, 0.1, 0.02, 0.5);
    let (a, b, c) = ([best], [off], [near]);
    let inputs = at_identity(&[&a, &b, &c]);
    let fused = |gate: f64, rule: ScoreRule| {
        let cfg = FusionConfig {
            average_min_iou: gate,
            score_rule: rule,
            ..Default::default()
        };
        let (map, _) = fuse_frame(&inputs, Method::ThreeStage, &cfg).unwrap();
        assert_eq!(map.objects().len(), 1, "one cluster");
        map.objects()[0].detection
    };
    let all = fused(0.0, ScoreRule::WeightedMean);
    let gated = fused(0.6, ScoreRule::WeightedMean);
    // Gated: only `best` and `near`, weights 0.9 and 0.5.
    let x = (0.9 * 10.0 + 0.5 * 10.2) / 1.4;
    assert!(close(gated.bbox.center_m.x, x, 1e-4), "{gated:?}");
    assert!(close(gated.score, (0.81 + 0.25) / 1.4, 1e-5));
    assert!(gated.bbox.yaw_rad.abs() < 0.01, "{gated:?}");
    // Ungated: the 35° member pulls the heading by ~10°.
    assert!(all.bbox.yaw_rad > 5f32.to_radians(), "{all:?}");
    assert!(close(
        fused(0.6, ScoreRule::NoisyOr).score,
        1.0 - 0.1 * 0.5,
        1e-5
    ));
    // Agreement: the gated-out member adds nothing, `near` adds its vote times its IoU.
    let o_near = invs_geometry::bev_iou(&near.bbox, &best.bbox);
    assert!(o_near > 0.6 && o_near < 0.99, "{o_near}");
    assert!(close(
        fused(0.6, ScoreRule::Agreement).score,
        1.0 - 0.1 * (1.0 - 0.5 * o_near),
        1e-5
    ));
}

/// `average_gate = "3d"`: a member with the same footprint but another ground level and height
/// (3D IoU ≈ 0.44 with the most confident one) enters the BEV-gated average and stays out of
/// the 3D-gated one.
#[test]
fn the_3d_gate_keeps_members_of_another_height_out() {
    use invs_fusion::AverageGate;
    let best = det(10.0, 0.0, 0.0, 0.9);
    let low = Detection::new(
        Box3d::new(Vec3::new(10.0, 0.0, 0.3), Vec3::new(4.0, 1.8, 1.0), 0.0),
        0.6,
    );
    let (a, b) = ([best], [low]);
    let inputs = at_identity(&[&a, &b]);
    let fused = |gate: AverageGate| {
        let cfg = FusionConfig {
            average_min_iou: 0.5,
            average_gate: gate,
            ..Default::default()
        };
        let (map, _) = fuse_frame(&inputs, Method::ThreeStage, &cfg).unwrap();
        assert_eq!(map.objects().len(), 1, "one cluster");
        map.objects()[0].detection
    };
    let bev = fused(AverageGate::Bev);
    let z = (0.9 * 0.8 + 0.6 * 0.3) / 1.5;
    let h = (0.9 * 1.6 + 0.6 * 1.0) / 1.5;
    assert!(close(bev.bbox.center_m.z, z, 1e-5), "{bev:?}");
    assert!(close(bev.bbox.size_m.z, h, 1e-5), "{bev:?}");
    let three_d = fused(AverageGate::ThreeD);
    assert!(close(three_d.bbox.center_m.z, 0.8, 1e-6), "{three_d:?}");
    assert!(close(three_d.bbox.size_m.z, 1.6, 1e-6), "{three_d:?}");
}
