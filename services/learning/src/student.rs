//! The student-set rule (DESIGN.md §7, reference code `Fusion.py`): vehicle k is a student for a
//! frame when some box of its local map differs from the fused box of its cluster by more than
//! a threshold in L2 over (x, y, z, l, w, h). Objects k missed entirely do not make it a student.
//!
//! Both boxes must be in the same frame (any one: a rigid motion keeps the centre distance and
//! the sizes, so the measure does not depend on which).

use invs_geometry::Box3d;

/// ‖Δ(x, y, z, l, w, h)‖₂ between two boxes (yaw is not part of the rule).
pub fn box_l2_diff(local: &Box3d, fused: &Box3d) -> f32 {
    let dc = local.center_m - fused.center_m;
    let ds = local.size_m - fused.size_m;
    (dc.length_squared() + ds.length_squared()).sqrt()
}

/// Whether any (local box, its fused box) pair differs by strictly more than `threshold`.
pub fn is_student<'a>(
    pairs: impl IntoIterator<Item = (&'a Box3d, &'a Box3d)>,
    threshold: f32,
) -> bool {
    pairs
        .into_iter()
        .any(|(l, f)| box_l2_diff(l, f) > threshold)
}

/// One member of a fused cluster: which vehicle contributed it, its box and the cluster's fused
/// box (both in the same frame, e.g. world).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClusterMember {
    pub vehicle: u32,
    pub local_box: Box3d,
    pub fused_box: Box3d,
}

/// Marks `students[k] = true` for every vehicle k with a member farther than `threshold` from
/// its fused box; other entries are left as they are (so a caller can accumulate). Members of
/// vehicles beyond `students.len()` are ignored. Does not allocate.
pub fn mark_students(members: &[ClusterMember], threshold: f32, students: &mut [bool]) {
    for m in members {
        if let Some(s) = students.get_mut(m.vehicle as usize)
            && !*s
            && box_l2_diff(&m.local_box, &m.fused_box) > threshold
        {
            *s = true;
        }
    }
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
        let at = bx(10.5, 4.0); // exactly 0.5: not a student (rule is strictly greater)
        let above = bx(10.5 + 1e-3, 4.0);
        let below = bx(10.499, 4.0);
        assert!(!is_student([(&at, &fused)], 0.5));
        assert!(!is_student([(&below, &fused)], 0.5));
        assert!(is_student([(&below, &fused), (&above, &fused)], 0.5));
        assert!(!is_student(std::iter::empty(), 0.5));

        let members = [
            ClusterMember {
                vehicle: 0,
                local_box: below,
                fused_box: fused,
            },
            ClusterMember {
                vehicle: 2,
                local_box: above,
                fused_box: fused,
            },
            ClusterMember {
                vehicle: 9,
                local_box: above,
                fused_box: fused,
            },
        ];
        let mut s = [false; 3];
        mark_students(&members, 0.5, &mut s);
        assert_eq!(s, [false, false, true]);
    }
}
