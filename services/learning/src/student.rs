//! The student-set rule (DESIGN.md §7, reference code `Fusion.py`): vehicle k is a student for a
//! frame when some box of its local map differs from the fused box of its cluster by more than
//! a threshold in L2 over (x, y, z, l, w, h). Objects k missed entirely do not make it a student,
//! nor do its boxes that were rejected, left as DBSCAN noise or whose cluster was pruned.
//!
//! [`student_mask`] (feature `fusion`) is the rule on a fused frame, exact: it follows the
//! fuser's cluster membership. The edge computes it for every map and sends it in the map
//! header; the offline experiment calls the same function on its own fused frames.

use invs_geometry::Box3d;

/// ‖Δ(x, y, z, l, w, h)‖₂ between two boxes (yaw is not part of the rule). Both boxes must be
/// in the same frame (any one: a rigid motion keeps the centre distance and the sizes).
pub fn box_l2_diff(local: &Box3d, fused: &Box3d) -> f32 {
    let dc = local.center_m - fused.center_m;
    let ds = local.size_m - fused.size_m;
    (dc.length_squared() + ds.length_squared()).sqrt()
}

/// Whether a local box makes its vehicle a student: strictly farther than `threshold`.
pub fn differs(local: &Box3d, fused: &Box3d, threshold: f32) -> bool {
    box_l2_diff(local, fused) > threshold
}

/// The students of a fused frame as a bit mask (bit v: vehicle id v is a student; ids ≥ 32 are
/// never set). `senders` gives, in the order they were added to the fuser, each sender's
/// reported pose and its local objects in its own frame (what went into
/// `Fuser::add_vehicle`). Does not allocate.
#[cfg(feature = "fusion")]
pub fn student_mask<'a>(
    map: &invs_fusion::FusedMap,
    senders: impl IntoIterator<Item = (&'a invs_geometry::Pose, &'a [invs_geometry::Detection])>,
    threshold: f32,
) -> u32 {
    use invs_fusion::Assignment;
    let mut mask = 0u32;
    for (k, (pose, dets)) in senders.into_iter().enumerate().take(map.num_vehicles()) {
        let Some(bit) = 1u32.checked_shl(map.vehicle_id(k)) else {
            continue;
        };
        let student = map.assignments(k).iter().zip(dets).any(|(a, d)| match a {
            Assignment::Clustered { fused: Some(j), .. } => differs(
                &pose.transform_box(&d.bbox),
                &map.objects()[*j as usize].detection.bbox,
                threshold,
            ),
            _ => false,
        });
        if student {
            mask |= bit;
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn bx(x: f32, l: f32) -> Box3d {
        Box3d::new(Vec3::new(x, 2.0, 0.8), Vec3::new(l, 1.8, 1.5), 0.3)
    }

    #[test]
    fn l2_over_centre_and_size() {
        // Δx = 0.3, Δl = 0.4 → 0.5.
        let d = box_l2_diff(&bx(10.3, 4.4), &bx(10.0, 4.0));
        assert!((d - 0.5).abs() < 1e-6, "{d}");
        // Yaw is ignored.
        let mut b = bx(10.0, 4.0);
        b.yaw_rad = 2.0;
        assert_eq!(box_l2_diff(&b, &bx(10.0, 4.0)), 0.0);
    }

    #[test]
    fn student_rule_at_the_threshold() {
        let fused = bx(10.0, 4.0);
        // Exactly 0.5: not a student (the rule is strictly greater).
        assert!(!differs(&bx(10.5, 4.0), &fused, 0.5));
        assert!(!differs(&bx(10.499, 4.0), &fused, 0.5));
        assert!(differs(&bx(10.5 + 1e-3, 4.0), &fused, 0.5));
    }

    #[cfg(feature = "fusion")]
    #[test]
    fn the_mask_follows_cluster_membership() {
        use invs_fusion::{FusedMap, Fuser, FusionConfig, Method};
        use invs_geometry::{Detection, Pose};
        let car = |x: f32, l: f32, p: f32| Detection::new(bx(x, l), p);
        // Vehicle ids 3, 5, 7 (not their sender index). Sender 3 at the origin, 5 and 7 10 m
        // along x: the same car is at x = 20 (world) for all three, with different sizes.
        let poses = [
            Pose::new(0.0, 0.0, 0.0, 0.0),
            Pose::new(10.0, 0.0, 0.0, 0.0),
            Pose::new(10.0, 0.0, 0.0, 0.0),
        ];
        let lists: [Vec<Detection>; 3] = [
            vec![car(20.0, 4.0, 0.9), car(60.0, 4.0, 0.9)],
            vec![car(10.0, 4.1, 0.9)],
            // 1.2 m too long: off the fused box by ≈ 0.8; plus a lone car far away (its own
            // cluster: equal to its fused box, no student by itself).
            vec![car(10.0, 5.2, 0.9), car(-5.0, 4.0, 0.5)],
        ];
        let ids = [3u32, 5, 7];
        let mut fuser = Fuser::new(&FusionConfig::default()).unwrap();
        let mut map = FusedMap::new();
        fuser.begin();
        for i in 0..3 {
            fuser.add_vehicle(ids[i], &poses[i], &lists[i]);
        }
        fuser.finish(Method::ThreeStage, &mut map);
        let senders = || poses.iter().zip(lists.iter().map(|l| l.as_slice()));
        assert_eq!(student_mask(&map, senders(), 0.5), 1 << 7);
        // Fused length (4.0 + 4.1 + 5.2) / 3: vehicle 3 is 0.43 off, vehicle 5 0.33.
        assert_eq!(student_mask(&map, senders(), 0.4), (1 << 7) | (1 << 3));
        assert_eq!(student_mask(&map, senders(), 2.0), 0);
        // Only the senders given count.
        assert_eq!(student_mask(&map, senders().take(2), 0.5), 0);
    }
}
