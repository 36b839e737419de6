//! Road network and static scenery: arms with lanes, a junction with one connector per allowed
//! movement (straight, left, right), the conflict table between connectors, and buildings.
//! Not an object map (the fused global map: invs-fusion; scoring one: invs-eval's `map`).
//!
//! World frame: x east, y north, z up, junction centre at the origin, road at z = 0. Traffic
//! drives on the right. Arm `a` is the side a vehicle comes from: 0 west, 1 south, 2 east,
//! 3 north; its inbound heading is `a·π/2`. Geometry is built for arm 0 (heading +x) and rotated.

use crate::config::ScenarioConfig;
use crate::layout::{CORNER_RADIUS_M, Layout, arms_of};
use crate::shapes::{MAX_LENGTH_M, MAX_WIDTH_M};
use glam::Vec2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f32::consts::FRAC_PI_2;

/// Clearance added around two vehicles when deciding whether their connectors conflict.
const CONFLICT_MARGIN_M: f32 = 0.3;
const SWEEP_STEP_M: f32 = 0.25;
/// Size classes for junction conflicts: cars (sedan, SUV, van) and trucks; (l, w) bounds.
pub const CLASS_SIZE_M: [[f32; 2]; 2] = [[5.6, 2.15], [MAX_LENGTH_M, MAX_WIDTH_M]];

/// Size class of a vehicle of length `l` and width `w` for [`Map::conflict_at`].
pub fn size_class(l: f32, w: f32) -> usize {
    if l <= CLASS_SIZE_M[0][0] && w <= CLASS_SIZE_M[0][1] {
        0
    } else {
        1
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SegGeom {
    Line {
        start: Vec2,
        dir: Vec2,
        len: f32,
    },
    /// Arc around `center`; `sign` +1 turns left (counter-clockwise), −1 right.
    Arc {
        center: Vec2,
        radius: f32,
        start_angle: f32,
        sign: f32,
        len: f32,
    },
}

impl SegGeom {
    pub fn len(&self) -> f32 {
        match *self {
            SegGeom::Line { len, .. } | SegGeom::Arc { len, .. } => len,
        }
    }

    /// Position and heading at arc length `s` (clamped to the segment).
    pub fn pose_at(&self, s: f32) -> (Vec2, f32) {
        match *self {
            SegGeom::Line { start, dir, len } => {
                (start + dir * s.clamp(0.0, len), dir.y.atan2(dir.x))
            }
            SegGeom::Arc {
                center,
                radius,
                start_angle,
                sign,
                len,
            } => {
                let a = start_angle + sign * s.clamp(0.0, len) / radius;
                (
                    center + radius * Vec2::new(a.cos(), a.sin()),
                    a + sign * FRAC_PI_2,
                )
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Movement {
    Straight,
    Left,
    Right,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SegKind {
    Entry { arm: u8, lane: u8 },
    Connector,
    Exit { arm: u8, lane: u8 },
}

#[derive(Debug, Clone, Copy)]
pub struct Segment {
    pub geom: SegGeom,
    pub kind: SegKind,
}

/// Entry lane → connector → exit lane. Route coordinate `s` runs from the arm's end.
#[derive(Debug, Clone, Copy)]
pub struct Route {
    pub segs: [u16; 3],
    /// Route coordinate where each segment starts; `start_s[1]` is the stop line.
    pub start_s: [f32; 3],
    pub len: f32,
    pub arm: u8,
    pub lane: u8,
    pub movement: Movement,
    /// Radius of the turn (infinite for straight on).
    pub radius_m: f32,
}

impl Route {
    /// Index (0..3) of the segment holding route coordinate `s`.
    pub fn seg_index(&self, s: f32) -> usize {
        if s < self.start_s[1] {
            0
        } else if s < self.start_s[2] {
            1
        } else {
            2
        }
    }
}

/// An axis-aligned block standing on the ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Building {
    pub center: Vec2,
    pub half: Vec2,
    pub height_m: f32,
}

#[derive(Debug, Clone)]
pub struct Map {
    pub layout: Layout,
    pub lanes: u32,
    pub lane_width_m: f32,
    /// Half width of a road (all lanes of both directions).
    pub half_road_m: f32,
    /// Half size of the square junction; the stop lines are at this distance from the centre.
    pub junction_half_m: f32,
    pub arm_length_m: f32,
    pub arms: Vec<u8>,
    pub segments: Vec<Segment>,
    pub routes: Vec<Route>,
    /// `clear_s[((ca * 2 + cb) * n + a) * n + b]`: route coordinate past which a vehicle of
    /// size class ca on route a can no longer touch one of class cb on route b in the junction;
    /// −∞ when they never conflict.
    pub clear_s: Vec<f32>,
    pub buildings: Vec<Building>,
}

fn rot(v: Vec2, a: f32) -> Vec2 {
    Vec2::from_angle(a).rotate(v)
}

fn rotate_geom(g: SegGeom, a: f32) -> SegGeom {
    match g {
        SegGeom::Line { start, dir, len } => SegGeom::Line {
            start: rot(start, a),
            dir: rot(dir, a),
            len,
        },
        SegGeom::Arc {
            center,
            radius,
            start_angle,
            sign,
            len,
        } => SegGeom::Arc {
            center: rot(center, a),
            radius,
            start_angle: start_angle + a,
            sign,
            len,
        },
    }
}

pub fn movement_allowed(lane: u32, lanes: u32, m: Movement) -> bool {
    match m {
        Movement::Straight => true,
        Movement::Left => lane == 0,
        Movement::Right => lane + 1 == lanes,
    }
}

pub fn exit_arm(arm: u8, m: Movement) -> u8 {
    match m {
        Movement::Straight => (arm + 2) % 4,
        Movement::Right => (arm + 1) % 4,
        Movement::Left => (arm + 3) % 4,
    }
}

/// Separating-axis test of two rectangles (centre, heading, half extents) grown by `margin`.
pub fn rects_overlap(
    c1: Vec2,
    yaw1: f32,
    h1: Vec2,
    c2: Vec2,
    yaw2: f32,
    h2: Vec2,
    margin: f32,
) -> bool {
    let (h1, h2) = (
        h1 + Vec2::splat(margin * 0.5),
        h2 + Vec2::splat(margin * 0.5),
    );
    let d = c2 - c1;
    let r = h1.length() + h2.length();
    if d.length_squared() > r * r {
        return false;
    }
    let a1 = Vec2::from_angle(yaw1);
    let a2 = Vec2::from_angle(yaw2);
    let axes = [a1, a1.perp(), a2, a2.perp()];
    for ax in axes {
        let p1 = h1.x * a1.dot(ax).abs() + h1.y * a1.perp().dot(ax).abs();
        let p2 = h2.x * a2.dot(ax).abs() + h2.y * a2.perp().dot(ax).abs();
        if d.dot(ax).abs() > p1 + p2 {
            return false;
        }
    }
    true
}

/// The sizes [`Map::new`] builds every arm from, in the arm's own frame (heading +x).
struct ArmGeometry {
    lanes: u32,
    lane_width_m: f32,
    junction_half_m: f32,
    arm_length_m: f32,
}

/// Segment index of every (arm, lane)'s entry and exit lane (`u16::MAX`: no such lane).
struct LaneEnds {
    entry: [[u16; 3]; 4],
    exit: [[u16; 3]; 4],
}

impl ArmGeometry {
    /// Offset of lane `i`'s centre line from the road's centre line.
    fn lane_offset_m(&self, i: u32) -> f32 {
        (i as f32 + 0.5) * self.lane_width_m
    }

    /// Pushes every arm's entry and exit lanes onto `segments`, lane by lane.
    fn lane_segments(&self, arms: &[u8], segments: &mut Vec<Segment>) -> LaneEnds {
        let (j, arm_len) = (self.junction_half_m, self.arm_length_m);
        let mut ends = LaneEnds {
            entry: [[u16::MAX; 3]; 4],
            exit: [[u16::MAX; 3]; 4],
        };
        for &a in arms {
            let ang = a as f32 * FRAC_PI_2;
            for i in 0..self.lanes {
                let o = self.lane_offset_m(i);
                // Inbound (heading +x in the arm's frame) on the right: y = −o.
                ends.entry[a as usize][i as usize] = segments.len() as u16;
                segments.push(Segment {
                    geom: rotate_geom(
                        SegGeom::Line {
                            start: Vec2::new(-arm_len, -o),
                            dir: Vec2::X,
                            len: arm_len - j,
                        },
                        ang,
                    ),
                    kind: SegKind::Entry {
                        arm: a,
                        lane: i as u8,
                    },
                });
                // Outbound (heading −x in the arm's frame): y = +o.
                ends.exit[a as usize][i as usize] = segments.len() as u16;
                segments.push(Segment {
                    geom: rotate_geom(
                        SegGeom::Line {
                            start: Vec2::new(-j, o),
                            dir: -Vec2::X,
                            len: arm_len - j,
                        },
                        ang,
                    ),
                    kind: SegKind::Exit {
                        arm: a,
                        lane: i as u8,
                    },
                });
            }
        }
        ends
    }

    /// The junction path of movement `m` from the lane at offset `o`, in the arm's frame, with
    /// its turn radius (infinite for straight on).
    fn connector(&self, m: Movement, o: f32) -> (SegGeom, f32) {
        let j = self.junction_half_m;
        match m {
            Movement::Straight => (
                SegGeom::Line {
                    start: Vec2::new(-j, -o),
                    dir: Vec2::X,
                    len: 2.0 * j,
                },
                f32::INFINITY,
            ),
            Movement::Right => {
                let r = j - o;
                (
                    SegGeom::Arc {
                        center: Vec2::new(-j, -j),
                        radius: r,
                        start_angle: FRAC_PI_2,
                        sign: -1.0,
                        len: r * FRAC_PI_2,
                    },
                    r,
                )
            }
            Movement::Left => {
                let r = j + o;
                (
                    SegGeom::Arc {
                        center: Vec2::new(-j, j),
                        radius: r,
                        start_angle: -FRAC_PI_2,
                        sign: 1.0,
                        len: r * FRAC_PI_2,
                    },
                    r,
                )
            }
        }
    }

    /// One route per allowed movement from every entry lane; pushes its connector onto
    /// `segments`.
    fn routes(&self, arms: &[u8], ends: &LaneEnds, segments: &mut Vec<Segment>) -> Vec<Route> {
        let mut routes = Vec::new();
        for &a in arms {
            let ang = a as f32 * FRAC_PI_2;
            for i in 0..self.lanes {
                let o = self.lane_offset_m(i);
                for m in [Movement::Straight, Movement::Left, Movement::Right] {
                    let b = exit_arm(a, m);
                    if !movement_allowed(i, self.lanes, m) || !arms.contains(&b) {
                        continue;
                    }
                    let (geom, radius) = self.connector(m, o);
                    let c = segments.len() as u16;
                    segments.push(Segment {
                        geom: rotate_geom(geom, ang),
                        kind: SegKind::Connector,
                    });
                    let e = ends.entry[a as usize][i as usize];
                    let x = ends.exit[b as usize][i as usize];
                    let l0 = segments[e as usize].geom.len();
                    let l1 = segments[c as usize].geom.len();
                    let l2 = segments[x as usize].geom.len();
                    routes.push(Route {
                        segs: [e, c, x],
                        start_s: [0.0, l0, l0 + l1],
                        len: l0 + l1 + l2,
                        arm: a,
                        lane: i as u8,
                        movement: m,
                        radius_m: radius,
                    });
                }
            }
        }
        routes
    }
}

impl Map {
    /// The map of a scenario: lanes on every arm, one connector per allowed movement (each
    /// with its route), the conflict table, then the buildings.
    pub fn new(cfg: &ScenarioConfig) -> Map {
        let lanes = cfg.lanes_per_direction.max(1);
        let w = cfg.lane_width_m as f32;
        let half_road = lanes as f32 * w;
        let j = half_road + CORNER_RADIUS_M;
        let arm_len = cfg.arm_length_m as f32;
        let arms = arms_of(cfg.layout);
        let geo = ArmGeometry {
            lanes,
            lane_width_m: w,
            junction_half_m: j,
            arm_length_m: arm_len,
        };
        let mut segments = Vec::new();
        let lane_ends = geo.lane_segments(&arms, &mut segments);
        let routes = geo.routes(&arms, &lane_ends, &mut segments);
        let mut map = Map {
            layout: cfg.layout,
            lanes,
            lane_width_m: w,
            half_road_m: half_road,
            junction_half_m: j,
            arm_length_m: arm_len,
            arms,
            segments,
            routes,
            clear_s: Vec::new(),
            buildings: Vec::new(),
        };
        map.clear_s = map.compute_conflicts();
        map.buildings = map.make_buildings(cfg);
        map
    }

    /// Position and heading at coordinate `s` of route `r`.
    pub fn route_pose(&self, r: usize, s: f32) -> (Vec2, f32) {
        let route = &self.routes[r];
        let k = route.seg_index(s);
        self.segments[route.segs[k] as usize]
            .geom
            .pose_at(s - route.start_s[k])
    }

    fn clear_index(&self, a: usize, ca: usize, b: usize, cb: usize) -> usize {
        let n = self.routes.len();
        ((ca * 2 + cb) * n + a) * n + b
    }

    /// Routes a and b may not be in the junction together (vehicles of classes ca, cb).
    pub fn conflict(&self, a: usize, ca: usize, b: usize, cb: usize) -> bool {
        self.clear_s[self.clear_index(a, ca, b, cb)] > f32::NEG_INFINITY
    }

    /// A vehicle of class ca at coordinate `s_a` of route a still conflicts with a vehicle of
    /// class cb on route b.
    pub fn conflict_at(&self, a: usize, ca: usize, s_a: f32, b: usize, cb: usize) -> bool {
        s_a <= self.clear_s[self.clear_index(a, ca, b, cb)]
    }

    /// Two routes conflict when the largest vehicle driving one of them through the junction
    /// (from its front at the stop line until its rear has left) could touch the largest vehicle
    /// on the other; the conflict on a ends at the last such position of a. Routes from the
    /// same entry lane never conflict: they follow each other.
    #[allow(clippy::needless_range_loop)]
    fn compute_conflicts(&self) -> Vec<f32> {
        let n = self.routes.len();
        let mut out = vec![f32::NEG_INFINITY; 4 * n * n];
        for ca in 0..2 {
            for cb in ca..2 {
                let ha = Vec2::from(CLASS_SIZE_M[ca]) * 0.5;
                let hb = Vec2::from(CLASS_SIZE_M[cb]) * 0.5;
                let sa = self.sweeps(CLASS_SIZE_M[ca][0]);
                let sb = self.sweeps(CLASS_SIZE_M[cb][0]);
                for a in 0..n {
                    for b in 0..n {
                        if self.routes[a].segs[0] == self.routes[b].segs[0] {
                            continue;
                        }
                        let (iab, iba) = (
                            self.clear_index(a, ca, b, cb),
                            self.clear_index(b, cb, a, ca),
                        );
                        for &(s_a, pa, ya) in &sa[a] {
                            for &(s_b, pb, yb) in &sb[b] {
                                if rects_overlap(pa, ya, ha, pb, yb, hb, CONFLICT_MARGIN_M) {
                                    // One sample step further, to cover the positions in between.
                                    out[iab] = out[iab].max(s_a + SWEEP_STEP_M);
                                    out[iba] = out[iba].max(s_b + SWEEP_STEP_M);
                                }
                            }
                        }
                    }
                }
            }
        }
        out
    }

    /// Poses along every route from the front at the stop line to the rear out of the junction.
    fn sweeps(&self, length_m: f32) -> Vec<Vec<(f32, Vec2, f32)>> {
        let n = self.routes.len();
        (0..n)
            .map(|r| {
                let route = &self.routes[r];
                let (s0, s1) = (
                    route.start_s[1] - 0.5 * length_m,
                    route.start_s[2] + 0.5 * length_m,
                );
                let steps = ((s1 - s0) / SWEEP_STEP_M).ceil() as usize;
                (0..=steps)
                    .map(|i| {
                        let s = s0 + (s1 - s0) * i as f32 / steps as f32;
                        let (p, yaw) = self.route_pose(r, s);
                        (s, p, yaw)
                    })
                    .collect()
            })
            .collect()
    }

    fn make_buildings(&self, cfg: &ScenarioConfig) -> Vec<Building> {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xB01D_1265);
        let [hlo, hhi] = [
            cfg.building_height_m[0] as f32,
            cfg.building_height_m[1] as f32,
        ];
        let edge = self.half_road_m + cfg.building_setback_m as f32;
        let far = self.arm_length_m * 0.95;
        let mut out = Vec::new();
        let mut push = |x0: f32, x1: f32, y0: f32, y1: f32, rng: &mut ChaCha8Rng| {
            let (xa, xb) = (x0.min(x1), x0.max(x1));
            let (ya, yb) = (y0.min(y1), y0.max(y1));
            out.push(Building {
                center: Vec2::new(0.5 * (xa + xb), 0.5 * (ya + yb)),
                half: Vec2::new(0.5 * (xb - xa), 0.5 * (yb - ya)),
                height_m: rng.random_range(hlo..=hhi),
            });
        };
        const CORNER_M: f32 = 22.0;
        const BLOCK_M: f32 = 18.0;
        const DEPTH_M: f32 = 14.0;
        const ALLEY_M: f32 = 8.0;
        let has_north = self.arms.contains(&3);
        for (sx, sy) in [(-1.0f32, -1.0f32), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            if sy > 0.0 && !has_north {
                // Along the top of the T: one row of blocks from one end to the other.
                let mut x = -far;
                while x + BLOCK_M < far {
                    push(x, x + BLOCK_M, edge, edge + DEPTH_M, &mut rng);
                    x += BLOCK_M + ALLEY_M;
                }
                break;
            }
            // The corner block, which hides the crossing arms from approaching vehicles.
            push(
                sx * edge,
                sx * (edge + CORNER_M),
                sy * edge,
                sy * (edge + CORNER_M),
                &mut rng,
            );
            let mut d = edge + CORNER_M + ALLEY_M;
            while d + BLOCK_M < far {
                // Along the east-west arm, then along the north-south arm.
                push(
                    sx * d,
                    sx * (d + BLOCK_M),
                    sy * edge,
                    sy * (edge + DEPTH_M),
                    &mut rng,
                );
                push(
                    sx * edge,
                    sx * (edge + DEPTH_M),
                    sy * d,
                    sy * (d + BLOCK_M),
                    &mut rng,
                );
                d += BLOCK_M + ALLEY_M;
            }
        }
        out
    }

    /// Index of the route from (arm, lane) with movement `m`, if the map has it.
    pub fn find_route(&self, arm: u8, lane: u8, m: Movement) -> Option<usize> {
        self.routes
            .iter()
            .position(|r| r.arm == arm && r.lane == lane && r.movement == m)
    }

    /// The routes starting on (arm, lane).
    pub fn routes_from(&self, arm: u8, lane: u8) -> impl Iterator<Item = usize> + '_ {
        (0..self.routes.len())
            .filter(move |&r| self.routes[r].arm == arm && self.routes[r].lane == lane)
    }

    /// `true` when the BEV point lies inside a building (grown by `margin`).
    pub fn in_building(&self, p: Vec2, margin: f32) -> bool {
        self.buildings.iter().any(|b| {
            let d = (p - b.center).abs();
            d.x <= b.half.x + margin && d.y <= b.half.y + margin
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::{entry_length_m, intelligent_spawn_points};
    use invs_geometry::wrap_angle_rad_f32 as wrap;

    fn close(a: Vec2, b: Vec2) -> bool {
        (a - b).length() < 1e-2
    }

    #[test]
    fn sixteen_crossroad_spawn_points_apart_and_on_their_lanes() {
        let sp = intelligent_spawn_points(Layout::Crossroad, 2);
        assert_eq!(sp.len(), 16);
        // The first eight are pinned: earlier results and tests were made with them.
        assert_eq!(
            sp[..8]
                .iter()
                .map(|p| (p.arm, p.lane, p.before_stop_m))
                .collect::<Vec<_>>(),
            vec![
                (0, 0, 30.0),
                (2, 1, 45.0),
                (1, 0, 60.0),
                (3, 1, 25.0),
                (0, 1, 75.0),
                (2, 0, 18.0),
                (1, 1, 35.0),
                (3, 0, 55.0)
            ]
        );
        let d = ScenarioConfig::default();
        let entry = entry_length_m(d.arm_length_m, d.lanes_per_direction, d.lane_width_m) as f32;
        for lanes in [1, 2] {
            let cfg = ScenarioConfig {
                lanes_per_direction: lanes,
                ..Default::default()
            };
            let map = Map::new(&cfg);
            let sp = intelligent_spawn_points(Layout::Crossroad, lanes);
            // The largest vehicle's footprint at each point, as the traffic places it.
            let rects: Vec<(Vec2, f32)> = sp
                .iter()
                .map(|p| {
                    assert!(p.before_stop_m + MAX_LENGTH_M < entry, "{p:?} off its arm");
                    let r = map.find_route(p.arm, p.lane, Movement::Straight).unwrap();
                    let s = map.routes[r].start_s[1] - p.before_stop_m - 0.5 * MAX_LENGTH_M;
                    assert!(s > 0.0);
                    map.route_pose(r, s)
                })
                .collect();
            let half = Vec2::new(0.5 * MAX_LENGTH_M, 0.5 * MAX_WIDTH_M);
            for i in 0..rects.len() {
                for j in i + 1..rects.len() {
                    let ((a, ya), (b, yb)) = (rects[i], rects[j]);
                    assert!(
                        !rects_overlap(a, ya, half, b, yb, half, 4.0),
                        "lanes {lanes}: spawn points {i} and {j} overlap"
                    );
                }
            }
        }
    }

    #[test]
    fn routes_are_continuous() {
        for layout in [Layout::Crossroad, Layout::Tjunction] {
            let cfg = ScenarioConfig {
                layout,
                ..Default::default()
            };
            let map = Map::new(&cfg);
            assert!(!map.routes.is_empty());
            for (r, route) in map.routes.iter().enumerate() {
                for k in 1..3 {
                    let s = route.start_s[k];
                    let (a, ha) = map.route_pose(r, s - 1e-3);
                    let (b, hb) = map.route_pose(r, s + 1e-3);
                    assert!(close(a, b), "route {r} jumps at segment {k}: {a} vs {b}");
                    assert!(wrap(ha - hb).abs() < 1e-2, "route {r} heading jumps at {k}");
                }
                // Every route ends at an arm end.
                let (p, _) = map.route_pose(r, route.len);
                assert!((p.abs().max_element() - map.arm_length_m).abs() < 1e-2);
            }
        }
    }

    #[test]
    fn opposing_straights_do_not_conflict_but_crossing_ones_do() {
        let map = Map::new(&ScenarioConfig::default());
        let w = map.find_route(0, 0, Movement::Straight).unwrap();
        let e = map.find_route(2, 0, Movement::Straight).unwrap();
        let s = map.find_route(1, 0, Movement::Straight).unwrap();
        let wl = map.find_route(0, 0, Movement::Left).unwrap();
        for (ca, cb) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            assert!(!map.conflict(w, ca, e, cb));
            assert!(map.conflict(w, ca, s, cb));
            assert!(
                !map.conflict(w, ca, wl, cb),
                "same entry lane: they follow each other"
            );
            assert!(
                map.conflict(wl, ca, e, cb),
                "a left turn crosses the oncoming lane"
            );
            assert_eq!(map.conflict(wl, ca, e, cb), map.conflict(e, cb, wl, ca));
        }
    }

    #[test]
    fn roads_are_clear_of_buildings() {
        for layout in [Layout::Crossroad, Layout::Tjunction] {
            let cfg = ScenarioConfig {
                layout,
                ..Default::default()
            };
            let map = Map::new(&cfg);
            assert!(map.buildings.len() >= 10);
            for r in 0..map.routes.len() {
                let len = map.routes[r].len;
                let mut s = 0.0;
                while s < len {
                    let (p, _) = map.route_pose(r, s);
                    assert!(
                        !map.in_building(p, MAX_WIDTH_M),
                        "route {r} at s={s} hits a building"
                    );
                    s += 0.5;
                }
            }
        }
    }
}
