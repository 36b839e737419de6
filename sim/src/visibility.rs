//! A coarse visibility cast: which other vehicles intelligent vehicle k could see this frame,
//! and how much of each, without casting its LiDAR cloud. For vehicles that publish object
//! lists from a noise model of the detector instead of running it (synthetic load): they need
//! the truth they could see, conditioned on how occluded it is, at a small fraction of a scan's
//! cost.
//!
//! Per object in the sensor's field of view and range, [`RAYS`] rays go from the sensor to
//! points spread over the object's visible faces ([`BEARINGS`] bearings across its silhouette,
//! each at mid height and near the top, [`HEIGHTS`]); a ray is blocked by a building or
//! another vehicle's label box that it passes through below that box's top before it reaches
//! the object (the rays descend from the mount height to their end points, so a low car does
//! not hide a truck's upper half). A ray whose bearing leaves the
//! field of view counts as blocked (truncation). `visible_fraction` is the share of unblocked
//! rays. Every body is its upright label box here, not the scan's two-part shape: coarse by
//! design.

use crate::World;
use glam::{Vec2, Vec3};
use invs_geometry::Box3d;
use std::cell::RefCell;
use std::f32::consts::{PI, TAU};

/// Bearings sampled across an object's silhouette.
pub const BEARINGS: usize = 12;
/// Heights of the rays' end points on the object, as shares of its height: mid height, and
/// near the top, which a lower body in front does not hide (a van behind a sedan).
pub const HEIGHTS: [f32; 2] = [0.5, 0.9];
/// Rays cast per object.
pub const RAYS: usize = BEARINGS * HEIGHTS.len();
/// Possible occluders of one object kept on the stack; beyond it every body is tested.
const MAX_CANDIDATES: usize = 64;

/// One object vehicle k could see this frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeenObject {
    /// The object's traffic slot (index into [`World::vehicles`]).
    pub slot: u32,
    /// Its truth box in vehicle k's frame: the LiDAR's frame (x forward, y left, z up, origin
    /// at the sensor, so the road is at z = −mount height), the frame of vehicle k's cloud and
    /// of the boxes the detector makes from it; the same box [`World::for_each_view`] gives.
    pub box_vehicle: Box3d,
    /// Horizontal distance from the sensor to the box centre (m).
    pub range_m: f32,
    /// Share of the object's rays that reach it unoccluded and inside the field of view, in
    /// (0, 1].
    pub visible_fraction: f32,
}

/// An upright box in the sensor's horizontal frame, with its bearing window.
#[derive(Debug, Clone, Copy)]
struct Body {
    center: Vec2,
    cos_yaw: f32,
    sin_yaw: f32,
    half: Vec2,
    height_m: f32,
    /// Distance of the centre from the sensor and its bearing.
    dist_m: f32,
    bearing_rad: f32,
    /// Half-angle the body's bounding circle covers as seen from the sensor (π if it holds
    /// the sensor).
    half_angle_rad: f32,
    /// Traffic slot, or [`BUILDING`].
    slot: u32,
}

const BUILDING: u32 = u32::MAX;

/// The per-call working set, kept per thread so `seen_by` allocates nothing once warm.
#[derive(Debug, Default)]
struct Scratch {
    bodies: Vec<Body>,
}

thread_local! {
    static SCRATCH: RefCell<Scratch> = RefCell::new(Scratch::default());
}

fn wrap_pi(a: f32) -> f32 {
    let mut a = (a + PI) % TAU;
    if a < 0.0 {
        a += TAU;
    }
    a - PI
}

impl Body {
    fn new(center: Vec2, yaw: f32, half: Vec2, height_m: f32, slot: u32) -> Body {
        let (sin_yaw, cos_yaw) = yaw.sin_cos();
        let dist_m = center.length();
        let radius = half.length();
        let half_angle_rad = if dist_m <= radius {
            PI
        } else {
            (radius / dist_m).asin()
        };
        Body {
            center,
            cos_yaw,
            sin_yaw,
            half,
            height_m,
            dist_m,
            bearing_rad: center.y.atan2(center.x),
            half_angle_rad,
            slot,
        }
    }

    /// The range interval `[t0, t1]` (t ≥ 0) over which the horizontal ray from the sensor
    /// along unit `dir` lies inside the footprint.
    fn slab(&self, dir: Vec2) -> Option<(f32, f32)> {
        // The ray in the box's frame.
        let o = -self.center;
        let o = Vec2::new(
            o.x * self.cos_yaw + o.y * self.sin_yaw,
            -o.x * self.sin_yaw + o.y * self.cos_yaw,
        );
        let d = Vec2::new(
            dir.x * self.cos_yaw + dir.y * self.sin_yaw,
            -dir.x * self.sin_yaw + dir.y * self.cos_yaw,
        );
        let (mut t0, mut t1) = (0.0f32, f32::INFINITY);
        for (oa, da, h) in [(o.x, d.x, self.half.x), (o.y, d.y, self.half.y)] {
            if da.abs() < 1e-9 {
                if oa.abs() > h {
                    return None;
                }
            } else {
                let (a, b) = ((-h - oa) / da, (h - oa) / da);
                let (a, b) = if a < b { (a, b) } else { (b, a) };
                t0 = t0.max(a);
                t1 = t1.min(b);
                if t0 > t1 {
                    return None;
                }
            }
        }
        Some((t0, t1))
    }

    /// Bearings (relative to the centre's) of the footprint's extreme corners as seen from the
    /// sensor.
    fn angular_extent(&self) -> (f32, f32) {
        let (c, s) = (self.bearing_rad.cos(), self.bearing_rad.sin());
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for (sx, sy) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
            let lx = sx * self.half.x;
            let ly = sy * self.half.y;
            let p = self.center
                + Vec2::new(
                    lx * self.cos_yaw - ly * self.sin_yaw,
                    lx * self.sin_yaw + ly * self.cos_yaw,
                );
            // Bearing of p relative to the centre's direction (no wrap-around).
            let a = (p.x * -s + p.y * c).atan2(p.x * c + p.y * s);
            lo = lo.min(a);
            hi = hi.max(a);
        }
        (lo, hi)
    }
}

impl World {
    /// The other vehicles intelligent vehicle k could see this frame, with the share of each
    /// that is visible (see the module doc), into `out` (cleared first). Objects wholly outside
    /// the LiDAR's horizontal field of view, with their centre beyond its range, or with no
    /// unblocked ray are left out (one across the field of view's edge is in, its rays outside
    /// counted as blocked). Casts no cloud and changes nothing; allocates nothing once
    /// `out` and this thread's working set have grown.
    pub fn seen_by(&self, k: usize, out: &mut Vec<SeenObject>) {
        out.clear();
        let vehicles = self.vehicles();
        let lidar = self.lidar_config();
        let me = &vehicles[self.world_from_vehicle_slot(k)];
        let range_m = lidar.range_m as f32;
        let view = View {
            range_m,
            mount_m: lidar.mount_height_m as f32,
            fov_half_rad: 0.5 * (lidar.horizontal_fov_deg as f32).to_radians(),
            fov_center_rad: (lidar.horizontal_center_deg as f32).to_radians(),
        };
        let (s, c) = me.yaw_rad.sin_cos();
        let to_sensor = |p: Vec2| {
            let d = p - me.pos_m;
            Vec2::new(d.x * c + d.y * s, -d.x * s + d.y * c)
        };
        let vehicle_from_world = self.world_from_vehicle(k).inverse();
        SCRATCH.with(|scratch| {
            let bodies = &mut scratch.borrow_mut().bodies;
            bodies.clear();
            // Everything that can block or be seen within range (an occluder is nearer than
            // what it hides).
            for b in self.buildings() {
                let body = Body::new(
                    to_sensor(b.center),
                    -me.yaw_rad,
                    b.half,
                    b.height_m,
                    BUILDING,
                );
                if body.dist_m - body.half.length() <= range_m {
                    bodies.push(body);
                }
            }
            for (slot, v) in vehicles.iter().enumerate() {
                if !v.active || std::ptr::eq(v, me) {
                    continue;
                }
                let body = Body::new(
                    to_sensor(v.pos_m),
                    v.yaw_rad - me.yaw_rad,
                    v.half_xy(),
                    v.size_m.z,
                    slot as u32,
                );
                if body.dist_m - body.half.length() <= range_m {
                    bodies.push(body);
                }
            }
            cast(bodies, &view, |target, visible| {
                let v = &vehicles[target.slot as usize];
                let world_box = Box3d::new(
                    Vec3::new(v.pos_m.x, v.pos_m.y, 0.5 * v.size_m.z),
                    v.size_m,
                    v.yaw_rad,
                );
                out.push(SeenObject {
                    slot: target.slot,
                    box_vehicle: vehicle_from_world.transform_box(&world_box),
                    range_m: target.dist_m,
                    visible_fraction: visible as f32 / RAYS as f32,
                });
            });
        });
    }

    /// The traffic slot of intelligent vehicle k (intelligent vehicles hold the first slots).
    fn world_from_vehicle_slot(&self, k: usize) -> usize {
        assert!(
            k < self.num_intelligent(),
            "intelligent vehicle {k} out of range 0..{}",
            self.num_intelligent()
        );
        k
    }
}

/// The sensor's horizontal field of view, range and height.
#[derive(Debug, Clone, Copy)]
struct View {
    range_m: f32,
    mount_m: f32,
    fov_half_rad: f32,
    fov_center_rad: f32,
}

impl View {
    fn in_fov(&self, bearing_rad: f32) -> bool {
        self.fov_half_rad >= PI
            || wrap_pi(bearing_rad - self.fov_center_rad).abs() <= self.fov_half_rad
    }

    /// Whether some of the body's bearings lie in the field of view.
    fn overlaps_fov(&self, body: &Body) -> bool {
        self.fov_half_rad >= PI
            || wrap_pi(body.bearing_rad - self.fov_center_rad).abs() - body.half_angle_rad
                <= self.fov_half_rad
    }
}

/// Calls `emit(body, visible rays)` for every vehicle body of `bodies` that reaches into the
/// field of view, whose centre is in range, and that at least one ray reaches.
fn cast(bodies: &[Body], view: &View, mut emit: impl FnMut(&Body, usize)) {
    for (ti, target) in bodies.iter().enumerate() {
        if target.slot == BUILDING || target.dist_m > view.range_m || !view.overlaps_fov(target) {
            continue;
        }
        let visible = visible_rays(bodies, ti, view);
        if visible > 0 {
            emit(target, visible);
        }
    }
}

/// How many of `bodies[ti]`'s rays reach it.
fn visible_rays(bodies: &[Body], ti: usize, view: &View) -> usize {
    let mount_m = view.mount_m;
    let target = &bodies[ti];
    let (lo, hi) = target.angular_extent();
    let reach_m = target.dist_m + target.half.length();
    // The bodies that can stand in front of the target: nearer than its far side, their
    // bearing window overlapping its own. Kept on the stack (no allocation); with more than
    // fit, every body is tested.
    let (mid, half_width) = (target.bearing_rad + 0.5 * (lo + hi), 0.5 * (hi - lo));
    let mut cands = [0u32; MAX_CANDIDATES];
    let mut n_cands = 0;
    for (oi, o) in bodies.iter().enumerate() {
        if oi != ti
            && o.dist_m - o.half.length() < reach_m
            && wrap_pi(o.bearing_rad - mid).abs() <= o.half_angle_rad + half_width + 1e-4
        {
            if n_cands < MAX_CANDIDATES {
                cands[n_cands] = oi as u32;
            }
            n_cands += 1;
        }
    }
    let all: &[u32] = &[];
    let use_all = n_cands > MAX_CANDIDATES;
    let cands = if use_all { all } else { &cands[..n_cands] };
    let mut visible = 0;
    for i in 0..BEARINGS {
        let bearing = target.bearing_rad + lo + (hi - lo) * (i as f32 + 0.5) / BEARINGS as f32;
        if !view.in_fov(bearing) {
            continue;
        }
        let dir = Vec2::new(bearing.cos(), bearing.sin());
        // Where the ray meets the target's near face (the centre's distance if rounding
        // grazes it past a corner).
        let hit_m = target.slab(dir).map_or(target.dist_m, |(t0, _)| t0);
        let mut blocked = [false; HEIGHTS.len()];
        let mut test = |o: &Body| {
            if wrap_pi(o.bearing_rad - bearing).abs() > o.half_angle_rad {
                return;
            }
            let Some((t0, t1)) = o.slab(dir) else {
                return;
            };
            if t0 >= hit_m {
                return;
            }
            for (b, share) in blocked.iter_mut().zip(HEIGHTS) {
                // The ray descends (or climbs) linearly from the mount height to its end
                // point; over [t0, min(t1, hit)] it is inside the occluder when below its top.
                let target_z = share * target.height_m;
                let z_at = |t: f32| mount_m + (target_z - mount_m) * t / hit_m.max(1e-3);
                *b |= z_at(t0).min(z_at(t1.min(hit_m))) <= o.height_m;
            }
        };
        if use_all {
            for (oi, o) in bodies.iter().enumerate() {
                if oi != ti && o.dist_m - o.half.length() < reach_m {
                    test(o);
                }
            }
        } else {
            for &oi in cands {
                test(&bodies[oi as usize]);
            }
        }
        visible += blocked.iter().filter(|b| !**b).count();
    }
    visible
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{LidarConfig, ScenarioConfig, TrafficConfig};

    fn body(x: f32, y: f32, yaw: f32, l: f32, w: f32, h: f32, slot: u32) -> Body {
        Body::new(Vec2::new(x, y), yaw, Vec2::new(0.5 * l, 0.5 * w), h, slot)
    }

    /// The fleet's LiDAR: front 90°, 100 m, 2.5 m up.
    const VIEW: View = View {
        range_m: 100.0,
        mount_m: 2.5,
        fov_half_rad: 0.25 * PI,
        fov_center_rad: 0.0,
    };

    fn seen(bodies: &[Body]) -> Vec<(u32, usize)> {
        let mut v = Vec::new();
        cast(bodies, &VIEW, |b, n| v.push((b.slot, n)));
        v
    }

    #[test]
    fn a_car_in_the_open_in_front_is_fully_visible() {
        let bodies = [body(20.0, 0.0, 0.3, 4.6, 1.85, 1.45, 1)];
        assert_eq!(seen(&bodies), [(1, RAYS)]);
    }

    #[test]
    fn a_car_behind_a_building_is_hidden_and_left_out() {
        let bodies = [
            body(30.0, 0.0, 0.0, 4.6, 1.85, 1.45, 1),
            body(15.0, 0.0, 0.0, 6.0, 20.0, 12.0, BUILDING),
        ];
        assert_eq!(visible_rays(&bodies, 0, &VIEW), 0);
        assert!(seen(&bodies).is_empty());
        // A building behind the car hides nothing.
        let bodies = [
            body(10.0, 0.0, 0.0, 4.6, 1.85, 1.45, 1),
            body(25.0, 0.0, 0.0, 6.0, 20.0, 12.0, BUILDING),
        ];
        assert_eq!(seen(&bodies), [(1, RAYS)]);
    }

    #[test]
    fn a_car_half_behind_another_is_partly_hidden_and_a_truck_over_a_car_is_not() {
        let bodies = [
            body(30.0, 1.0, 0.0, 4.6, 1.85, 1.45, 1),
            body(15.0, 0.0, 0.0, 4.6, 1.85, 1.45, 2),
        ];
        let v = visible_rays(&bodies, 0, &VIEW);
        assert!(v > 0 && v < RAYS, "{v}");
        assert_eq!(visible_rays(&bodies, 1, &VIEW), RAYS);
        // A truck's mid height (1.65 m) seen from 2.5 m over a sedan (1.45 m) 10 m ahead.
        let bodies = [
            body(30.0, 0.0, 0.0, 7.6, 2.45, 3.3, 1),
            body(10.0, 0.0, 0.0, 4.6, 1.85, 1.45, 2),
        ];
        assert_eq!(visible_rays(&bodies, 0, &VIEW), RAYS);
    }

    #[test]
    fn objects_outside_the_field_of_view_or_range_are_skipped() {
        let bodies = [
            body(-20.0, 0.0, 0.0, 4.6, 1.85, 1.45, 1),
            body(5.0, 20.0, 0.0, 4.6, 1.85, 1.45, 2),
            body(101.0, 0.0, 0.0, 4.6, 1.85, 1.45, 3),
            body(99.0, 0.0, 0.0, 4.6, 1.85, 1.45, 4),
        ];
        assert_eq!(seen(&bodies), [(4, RAYS)]);
    }

    #[test]
    fn rays_outside_the_field_of_view_count_as_blocked() {
        // A long truck across the FOV's edge at 45°, its centre just inside.
        let bodies = [body(
            10.0,
            9.8,
            -std::f32::consts::FRAC_PI_4,
            7.6,
            2.45,
            3.3,
            1,
        )];
        let v = visible_rays(&bodies, 0, &VIEW);
        assert!(v > 0 && v < RAYS, "{v}");
    }

    #[test]
    fn the_bearing_wraps() {
        assert!((wrap_pi(3.0 * PI).abs() - PI).abs() < 1e-5);
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-6);
        assert!((wrap_pi(-0.5 - TAU) + 0.5).abs() < 1e-5);
    }

    /// On the crossroad the coarse cast agrees with the real scan: an object the scan puts
    /// ≥ 5 (and ≥ 100) points on is seen, one seen ≥ 75 % within 60 m has points, and the cast's share
    /// follows the scan's own visibility (points / points cast alone); its box is the one
    /// `for_each_view` gives.
    #[test]
    fn the_coarse_cast_agrees_with_the_scan_on_the_crossroad() {
        let mut w = World::new(
            &ScenarioConfig::default(),
            &TrafficConfig::default(),
            &LidarConfig::default(),
        )
        .expect("world");
        let mut out = Vec::new();
        let (mut well_hit, mut well_hit_seen) = (0usize, 0usize);
        let (mut clear, mut clear_hit) = (0usize, 0usize);
        let mut pairs: Vec<(f32, f32)> = Vec::new();
        let (mut with_points, mut with_points_seen) = (0usize, 0usize);
        for _ in 0..30 {
            for _ in 0..6 {
                w.step();
            }
            for k in 0..w.num_intelligent() {
                w.seen_by(k, &mut out);
                let truth = w.vehicle_meta(k);
                for o in &out {
                    assert!(o.visible_fraction > 0.0 && o.visible_fraction <= 1.0);
                    let b = &o.box_vehicle;
                    assert!(
                        o.range_m <= 100.0 && b.center_m.y.atan2(b.center_m.x).abs() <= 0.5 * PI
                    );
                    let (pts, _) = w.points_on(k, o.slot as usize);
                    if o.visible_fraction >= 0.75 && o.range_m < 60.0 {
                        clear += 1;
                        clear_hit += usize::from(pts > 0);
                    }
                    let id = w.vehicles()[o.slot as usize].id;
                    if let Some(t) = truth.objects.iter().find(|t| t.id == id) {
                        assert!((t.vehicle_box.center_m - b.center_m).length() < 1e-3);
                        pairs.push((o.visible_fraction, t.visibility));
                    }
                }
                for t in truth
                    .objects
                    .iter()
                    .filter(|t| t.points >= crate::MIN_POINTS_SEEN)
                {
                    with_points += 1;
                    let slot = w.vehicles().iter().position(|v| v.id == t.id);
                    with_points_seen +=
                        usize::from(out.iter().any(|o| Some(o.slot as usize) == slot));
                }
                for slot in 0..w.vehicles().len() {
                    if w.points_on(k, slot).0 >= 100 {
                        well_hit += 1;
                        let hit = out.iter().any(|o| o.slot as usize == slot);
                        well_hit_seen += usize::from(hit);
                    }
                }
            }
        }
        assert!(well_hit > 100 && clear > 100, "{well_hit} {clear}");
        assert!(
            well_hit_seen as f64 > 0.97 * well_hit as f64,
            "{well_hit_seen}/{well_hit}"
        );
        assert!(clear_hit as f64 > 0.9 * clear as f64, "{clear_hit}/{clear}");
        // An object k's own cloud has ≥ 5 points on (the truth k's detector is scored on).
        eprintln!(
            "{with_points_seen}/{with_points} {well_hit_seen}/{well_hit} {clear_hit}/{clear}"
        );
        assert!(
            with_points_seen as f64 > 0.98 * with_points as f64,
            "{with_points_seen}/{with_points}"
        );
        // Pearson correlation of the two visibilities over the objects in the region.
        let n = pairs.len() as f64;
        let (ma, mb) = pairs.iter().fold((0.0, 0.0), |(a, b), p| {
            (a + p.0 as f64 / n, b + p.1 as f64 / n)
        });
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for p in &pairs {
            let (a, b) = (p.0 as f64 - ma, p.1 as f64 - mb);
            sab += a * b;
            saa += a * a;
            sbb += b * b;
        }
        let r = sab / (saa * sbb).sqrt();
        assert!(r > 0.65, "correlation {r} over {} objects", pairs.len());
    }
}
