//! Road network and static scenery: arms with lanes, junctions with one connector per allowed
//! movement (straight, left, right), the conflict table between connectors, and buildings.
//! A grid's junctions are joined by roads whose lanes are one junction's exit and the next
//! one's entry; a route ends there and the vehicle takes a route of the next junction.
//! Not an object map (the fused global map: invs-fusion; scoring one: invs-eval's `map`).
//!
//! World frame: x east, y north, z up, the (middle) junction's centre at the origin, road at
//! z = 0. Traffic drives on the right. Arm `a` is the side a vehicle comes from: 0 west,
//! 1 south, 2 east, 3 north; its inbound heading is `a·π/2`. Geometry is built for arm 0
//! (heading +x) and rotated, then moved to its junction.

use crate::building::Building;
use crate::config::ScenarioConfig;
use crate::layout::{CORNER_RADIUS_M, JunctionGrid, Layout, SpawnPoint, arms_of, spawn_points};
/// The footprints' overlap test lives with the shapes (the layout's spawn points need it too).
pub use crate::shapes::rects_overlap;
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

/// Entry lane → connector → exit lane. Route coordinate `s` runs from the entry lane's start
/// (an arm's end, or the previous junction's edge in a grid).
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
    /// Junction the connector crosses.
    pub junction: u16,
    /// Index among its junction's routes (every junction of a map has the same routes).
    pub local: u16,
    /// Junction the exit lane leads to ([`NO_JUNCTION`]: off the map).
    pub next_junction: u16,
    /// This route's coordinate minus that of its twin on junction 0 (same connector shape):
    /// how far the conflict table's positions shift.
    pub clear_shift_m: f32,
}

/// [`Route::next_junction`] of an exit lane that leaves the map.
pub const NO_JUNCTION: u16 = u16::MAX;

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
    /// The arms of every junction.
    pub arms: Vec<u8>,
    /// Where the junctions stand (one at the origin but for a grid).
    pub grid: JunctionGrid,
    pub segments: Vec<Segment>,
    pub routes: Vec<Route>,
    /// `clear_s[((ca * 2 + cb) * n + a) * n + b]` for junction 0's n routes: route coordinate
    /// past which a vehicle of size class ca on route a can no longer touch one of class cb on
    /// route b in the junction; −∞ when they never conflict. Another junction's routes use
    /// their twins' entries shifted by [`Route::clear_shift_m`].
    pub clear_s: Vec<f32>,
    pub buildings: Vec<Building>,
    /// The intelligent vehicles' starting places (vehicle k takes point k).
    pub spawns: Vec<SpawnPoint>,
    /// (junction, arm) of every entry lane group, in order: where the ordinary vehicles are
    /// first placed.
    pub entries: Vec<(u16, u8)>,
    /// (junction, arm) of the entries from the map's edge: where vehicles come back.
    pub edge_entries: Vec<(u16, u8)>,
    /// Routes starting on each segment (empty but for entry lanes), in route order.
    pub routes_by_entry: Vec<Vec<u16>>,
    /// `route_at[(junction · 4 + arm) · lanes + lane][movement]`: the route, or `u16::MAX`.
    route_at: Vec<[u16; 3]>,
    /// Junction 0's routes, the first ones (the conflict table's).
    local_routes: usize,
}

fn rot(v: Vec2, a: f32) -> Vec2 {
    Vec2::from_angle(a).rotate(v)
}

/// `g` rotated by `a` about the origin, then moved by `at` (the move left out at the origin, so
/// a single junction's numbers stay bit for bit those it always had).
fn place_geom(g: SegGeom, a: f32, at: Vec2) -> SegGeom {
    let place = |p: Vec2| {
        let p = rot(p, a);
        if at == Vec2::ZERO { p } else { p + at }
    };
    match g {
        SegGeom::Line { start, dir, len } => SegGeom::Line {
            start: place(start),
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
            center: place(center),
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

fn movement_index(m: Movement) -> usize {
    match m {
        Movement::Straight => 0,
        Movement::Left => 1,
        Movement::Right => 2,
    }
}

/// The sizes [`Map::new`] builds every arm from, in the arm's own frame (heading +x).
struct ArmGeometry {
    lanes: u32,
    lane_width_m: f32,
    junction_half_m: f32,
    arm_length_m: f32,
}

/// Segment index of every (arm, lane)'s entry and exit lane (`u16::MAX`: no such lane).
#[derive(Clone, Copy)]
struct LaneEnds {
    entry: [[u16; 3]; 4],
    exit: [[u16; 3]; 4],
}

const NO_LANES: LaneEnds = LaneEnds {
    entry: [[u16::MAX; 3]; 4],
    exit: [[u16::MAX; 3]; 4],
};

impl ArmGeometry {
    /// Offset of lane `i`'s centre line from the road's centre line.
    fn lane_offset_m(&self, i: u32) -> f32 {
        (i as f32 + 0.5) * self.lane_width_m
    }

    /// Pushes every arm's entry and exit lanes onto `segments`, lane by lane: the single
    /// junction's arms.
    fn lane_segments(&self, arms: &[u8], segments: &mut Vec<Segment>) -> LaneEnds {
        let mut ends = NO_LANES;
        for &a in arms {
            self.arm_lanes(a, self.arm_length_m, Vec2::ZERO, true, &mut ends, segments);
        }
        ends
    }

    /// Pushes arm `a`'s entry lanes (and its exit lanes with `exits`) onto `segments`: lanes
    /// from `reach_m` before the centre `at` to the junction's edge and back.
    fn arm_lanes(
        &self,
        a: u8,
        reach_m: f32,
        at: Vec2,
        exits: bool,
        ends: &mut LaneEnds,
        segments: &mut Vec<Segment>,
    ) {
        let (j, arm_len) = (self.junction_half_m, reach_m);
        let ang = a as f32 * FRAC_PI_2;
        for i in 0..self.lanes {
            let o = self.lane_offset_m(i);
            // Inbound (heading +x in the arm's frame) on the right: y = −o.
            ends.entry[a as usize][i as usize] = segments.len() as u16;
            segments.push(Segment {
                geom: place_geom(
                    SegGeom::Line {
                        start: Vec2::new(-arm_len, -o),
                        dir: Vec2::X,
                        len: arm_len - j,
                    },
                    ang,
                    at,
                ),
                kind: SegKind::Entry {
                    arm: a,
                    lane: i as u8,
                },
            });
            if !exits {
                continue;
            }
            // Outbound (heading −x in the arm's frame): y = +o.
            ends.exit[a as usize][i as usize] = segments.len() as u16;
            segments.push(Segment {
                geom: place_geom(
                    SegGeom::Line {
                        start: Vec2::new(-j, o),
                        dir: -Vec2::X,
                        len: arm_len - j,
                    },
                    ang,
                    at,
                ),
                kind: SegKind::Exit {
                    arm: a,
                    lane: i as u8,
                },
            });
        }
    }

    /// Every junction's lanes of a grid: an outer arm's entry and exit lanes, and once per
    /// road between two junctions its lanes each way, each the entry of the junction it
    /// leads to and the exit of the one it leaves.
    fn grid_lane_segments(&self, g: &JunctionGrid, segments: &mut Vec<Segment>) -> Vec<LaneEnds> {
        let mut ends = vec![NO_LANES; g.junctions()];
        for (j, e) in ends.iter_mut().enumerate() {
            for a in 0..4u8 {
                let (reach, exits) = match g.neighbour(j, a) {
                    Some(_) => (g.block_m - self.junction_half_m, false),
                    None => (self.arm_length_m, true),
                };
                self.arm_lanes(a, reach, g.center(j), exits, e, segments);
            }
        }
        for j in 0..g.junctions() {
            for a in 0..4u8 {
                if let Some(n) = g.neighbour(j, a) {
                    let back = ((a + 2) % 4) as usize;
                    ends[n].exit[back] = ends[j].entry[a as usize];
                }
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

    /// One route per allowed movement from every entry lane of the junction at `at`; pushes
    /// its connector onto `segments`. `next[b]`: the junction exit arm b leads to.
    fn routes(
        &self,
        arms: &[u8],
        ends: &LaneEnds,
        (junction, at, next): (u16, Vec2, [u16; 4]),
        segments: &mut Vec<Segment>,
    ) -> Vec<Route> {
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
                        geom: place_geom(geom, ang, at),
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
                        junction,
                        local: routes.len() as u16,
                        next_junction: next[b as usize],
                        clear_shift_m: 0.0,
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
        let grid = cfg.junction_grid();
        let geo = ArmGeometry {
            lanes,
            lane_width_m: w,
            junction_half_m: j,
            arm_length_m: arm_len,
        };
        let mut segments = Vec::new();
        let mut routes = Vec::new();
        if cfg.layout == Layout::Grid {
            let ends = geo.grid_lane_segments(&grid, &mut segments);
            for (jn, e) in ends.iter().enumerate() {
                let next =
                    [0u8, 1, 2, 3].map(|b| grid.neighbour(jn, b).map_or(NO_JUNCTION, |n| n as u16));
                let at = (jn as u16, grid.center(jn), next);
                routes.extend(geo.routes(&arms, e, at, &mut segments));
            }
        } else {
            let lane_ends = geo.lane_segments(&arms, &mut segments);
            let at = (0, Vec2::ZERO, [NO_JUNCTION; 4]);
            routes = geo.routes(&arms, &lane_ends, at, &mut segments);
        }
        let mut map = Map {
            layout: cfg.layout,
            lanes,
            lane_width_m: w,
            half_road_m: half_road,
            junction_half_m: j,
            arm_length_m: arm_len,
            arms,
            grid,
            segments,
            routes,
            clear_s: Vec::new(),
            buildings: Vec::new(),
            spawns: spawn_points(&grid),
            entries: Vec::new(),
            edge_entries: Vec::new(),
            routes_by_entry: Vec::new(),
            route_at: Vec::new(),
            local_routes: 0,
        };
        map.index_routes();
        map.clear_s = map.compute_conflicts();
        map.buildings = match cfg.layout {
            Layout::Grid => map.make_grid_buildings(cfg),
            _ => map.make_buildings(cfg),
        };
        if cfg.roadside_clutter_per_100m > 0.0 {
            let clutter = crate::clutter::roadside_clutter(
                &map.road_rects(),
                &map.buildings,
                cfg.building_setback_m as f32,
                cfg.roadside_clutter_per_100m as f32,
                cfg.seed,
            );
            map.buildings.extend(clutter);
        }
        map
    }

    /// The lookup tables over the routes: by (junction, arm, lane, movement), by entry
    /// segment, the entries, and every route's shift against its junction-0 twin.
    fn index_routes(&mut self) {
        let lanes = self.lanes as usize;
        let junctions = self.grid.junctions();
        self.route_at = vec![[u16::MAX; 3]; junctions * 4 * lanes];
        self.routes_by_entry = vec![Vec::new(); self.segments.len()];
        for (i, r) in self.routes.iter().enumerate() {
            let at = (r.junction as usize * 4 + r.arm as usize) * lanes + r.lane as usize;
            let slot = &mut self.route_at[at][movement_index(r.movement)];
            if *slot == u16::MAX {
                *slot = i as u16;
            }
            self.routes_by_entry[r.segs[0] as usize].push(i as u16);
        }
        let n0 = self.routes.iter().take_while(|r| r.junction == 0).count();
        self.local_routes = n0;
        for i in n0..self.routes.len() {
            let twin = self.routes[self.routes[i].local as usize].start_s[1];
            self.routes[i].clear_shift_m = self.routes[i].start_s[1] - twin;
        }
        for jn in 0..junctions {
            for &a in &self.arms {
                self.entries.push((jn as u16, a));
                if self.layout != Layout::Grid || self.grid.neighbour(jn, a).is_none() {
                    self.edge_entries.push((jn as u16, a));
                }
            }
        }
    }

    /// Number of junctions.
    pub fn junctions(&self) -> usize {
        self.grid.junctions()
    }

    /// Position and heading at coordinate `s` of route `r`.
    pub fn route_pose(&self, r: usize, s: f32) -> (Vec2, f32) {
        let route = &self.routes[r];
        let k = route.seg_index(s);
        self.segments[route.segs[k] as usize]
            .geom
            .pose_at(s - route.start_s[k])
    }

    /// Index into `clear_s` of junction-0 routes a and b.
    fn clear_index(&self, a: usize, ca: usize, b: usize, cb: usize) -> usize {
        let n = self.local_routes;
        ((ca * 2 + cb) * n + a) * n + b
    }

    /// Routes a and b may not be in the junction together (vehicles of classes ca, cb); routes
    /// through different junctions never conflict.
    pub fn conflict(&self, a: usize, ca: usize, b: usize, cb: usize) -> bool {
        let (ra, rb) = (&self.routes[a], &self.routes[b]);
        ra.junction == rb.junction
            && self.clear_s[self.clear_index(ra.local as usize, ca, rb.local as usize, cb)]
                > f32::NEG_INFINITY
    }

    /// A vehicle of class ca at coordinate `s_a` of route a still conflicts with a vehicle of
    /// class cb on route b.
    pub fn conflict_at(&self, a: usize, ca: usize, s_a: f32, b: usize, cb: usize) -> bool {
        let (ra, rb) = (&self.routes[a], &self.routes[b]);
        ra.junction == rb.junction
            && s_a - ra.clear_shift_m
                <= self.clear_s[self.clear_index(ra.local as usize, ca, rb.local as usize, cb)]
    }

    /// Two routes conflict when the largest vehicle driving one of them through the junction
    /// (from its front at the stop line until its rear has left) could touch the largest vehicle
    /// on the other; the conflict on a ends at the last such position of a. Routes from the
    /// same entry lane never conflict: they follow each other.
    /// Junction 0's routes stand for every junction's (the same shapes, moved).
    #[allow(clippy::needless_range_loop)]
    fn compute_conflicts(&self) -> Vec<f32> {
        let n = self.local_routes;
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
        let n = self.local_routes;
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

    /// Buildings of a grid: in every block between the roads (and beyond the outer junctions,
    /// out to the map's edge), a block on each junction corner and rows along every road
    /// side, with alleys between them, as the single junction's.
    fn make_grid_buildings(&self, cfg: &ScenarioConfig) -> Vec<Building> {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xB01D_1265);
        let [hlo, hhi] = [
            cfg.building_height_m[0] as f32,
            cfg.building_height_m[1] as f32,
        ];
        let g = &self.grid;
        let edge = self.half_road_m + cfg.building_setback_m as f32;
        let far = self.arm_length_m * 0.95;
        // (lo, hi, road at lo, road at hi) between the road lines and out to the edges.
        let spans = |lines: Vec<f32>| {
            let mut out = vec![(lines[0] - far, lines[0] - edge, false, true)];
            for w in lines.windows(2) {
                out.push((w[0] + edge, w[1] - edge, true, true));
            }
            let last = lines[lines.len() - 1];
            out.push((last + edge, last + far, true, false));
            out
        };
        let xs = spans((0..g.cols as usize).map(|c| g.center(c).x).collect());
        let ys = spans(
            (0..g.rows as usize)
                .map(|r| g.center(r * g.cols as usize).y)
                .collect(),
        );
        const CORNER_M: f32 = 22.0;
        const BLOCK_M: f32 = 18.0;
        const DEPTH_M: f32 = 14.0;
        const ALLEY_M: f32 = 8.0;
        let mut out = Vec::new();
        let mut push = |x0: f32, x1: f32, y0: f32, y1: f32, rng: &mut ChaCha8Rng| {
            out.push(Building {
                center: Vec2::new(0.5 * (x0 + x1), 0.5 * (y0 + y1)),
                half: Vec2::new(0.5 * (x1 - x0), 0.5 * (y1 - y0)),
                height_m: rng.random_range(hlo..=hhi),
            });
        };
        // Blocks of BLOCK_M along [lo, hi], leaving a corner block and an alley at a road end.
        let run = |lo: f32, hi: f32, corner_lo: bool, corner_hi: bool| {
            let skip = CORNER_M + ALLEY_M;
            let (lo, hi) = (
                lo + if corner_lo { skip } else { 0.0 },
                hi - if corner_hi { skip } else { 0.0 },
            );
            let mut at = Vec::new();
            let mut x = lo;
            while x + BLOCK_M < hi {
                at.push(x);
                x += BLOCK_M + ALLEY_M;
            }
            at
        };
        for &(x0, x1, west, east) in &xs {
            for &(y0, y1, south, north) in &ys {
                for (road, cx, cy) in [
                    (west && south, x0, y0),
                    (east && south, x1 - CORNER_M, y0),
                    (east && north, x1 - CORNER_M, y1 - CORNER_M),
                    (west && north, x0, y1 - CORNER_M),
                ] {
                    if road {
                        push(cx, cx + CORNER_M, cy, cy + CORNER_M, &mut rng);
                    }
                }
                if south {
                    for x in run(x0, x1, west, east) {
                        push(x, x + BLOCK_M, y0, y0 + DEPTH_M, &mut rng);
                    }
                }
                if north {
                    for x in run(x0, x1, west, east) {
                        push(x, x + BLOCK_M, y1 - DEPTH_M, y1, &mut rng);
                    }
                }
                if west {
                    for y in run(y0, y1, south, north) {
                        push(x0, x0 + DEPTH_M, y, y + BLOCK_M, &mut rng);
                    }
                }
                if east {
                    for y in run(y0, y1, south, north) {
                        push(x1 - DEPTH_M, x1, y, y + BLOCK_M, &mut rng);
                    }
                }
            }
        }
        out
    }

    /// Index of junction 0's route from (arm, lane) with movement `m`, if the map has it.
    pub fn find_route(&self, arm: u8, lane: u8, m: Movement) -> Option<usize> {
        self.find_route_at(0, arm, lane, m)
    }

    /// Index of junction `junction`'s route from (arm, lane) with movement `m`, if any.
    pub fn find_route_at(&self, junction: u16, arm: u8, lane: u8, m: Movement) -> Option<usize> {
        let at = (junction as usize * 4 + arm as usize) * self.lanes as usize + lane as usize;
        self.route_at
            .get(at)
            .map(|r| r[movement_index(m)])
            .filter(|&r| r != u16::MAX)
            .map(usize::from)
    }

    /// Junction 0's routes starting on (arm, lane).
    pub fn routes_from(&self, arm: u8, lane: u8) -> impl Iterator<Item = usize> + '_ {
        (0..self.routes.len()).filter(move |&r| {
            let route = &self.routes[r];
            route.junction == 0 && route.arm == arm && route.lane == lane
        })
    }

    /// The road's surface as rectangles (centre, half extents, heading): every arm and every
    /// junction's square.
    pub fn road_rects(&self) -> Vec<(Vec2, Vec2, f32)> {
        let (w, l) = (self.half_road_m, self.arm_length_m);
        let mut out = Vec::new();
        for jn in 0..self.junctions() {
            let at = self.grid.center(jn);
            for &a in &self.arms {
                let dir =
                    Vec2::from_angle(a as f32 * std::f32::consts::FRAC_PI_2 + std::f32::consts::PI);
                let reach = match (self.layout, self.grid.neighbour(jn, a)) {
                    // A road between two junctions is drawn once, from its west or south end.
                    (Layout::Grid, Some(_)) if a == 0 || a == 1 => continue,
                    (Layout::Grid, Some(_)) => self.grid.block_m,
                    _ => l,
                };
                let c = dir * (0.5 * reach);
                out.push((
                    if at == Vec2::ZERO { c } else { c + at },
                    Vec2::new(0.5 * reach, w),
                    dir.y.atan2(dir.x),
                ));
            }
            out.push((at, Vec2::splat(self.junction_half_m), 0.0));
        }
        out
    }

    /// Half the side of a square around the origin that holds the whole map.
    pub fn half_extent_m(&self) -> f32 {
        let g = &self.grid;
        let half_grid = 0.5 * (g.rows.max(g.cols) - 1) as f32 * g.block_m;
        half_grid + self.arm_length_m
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
    use crate::layout::{entry_length_m, spawn_points};
    use invs_geometry::wrap_angle_rad_f32 as wrap;

    fn close(a: Vec2, b: Vec2) -> bool {
        (a - b).length() < 1e-2
    }

    #[test]
    fn sixteen_crossroad_spawn_points_apart_and_on_their_lanes() {
        let sp = spawn_points(&ScenarioConfig::default().junction_grid());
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
            let sp = spawn_points(&cfg.junction_grid());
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
        for (layout, clutter) in [
            (Layout::Crossroad, 0.0),
            (Layout::Tjunction, 0.0),
            (Layout::Crossroad, 20.0),
            (Layout::Tjunction, 20.0),
        ] {
            let cfg = ScenarioConfig {
                layout,
                building_setback_m: 7.0,
                roadside_clutter_per_100m: clutter,
                ..Default::default()
            };
            let map = Map::new(&cfg);
            let plain = Map::new(&ScenarioConfig {
                roadside_clutter_per_100m: 0.0,
                ..cfg.clone()
            });
            // Clutter only adds: the buildings come first and are the same.
            assert_eq!(map.buildings[..plain.buildings.len()], plain.buildings[..]);
            assert_eq!(
                map.buildings.len() > plain.buildings.len() + 50,
                clutter > 0.0
            );
            assert!(map.buildings.len() >= 10);
            for r in 0..map.routes.len() {
                let len = map.routes[r].len;
                let mut s = 0.0;
                while s < len {
                    let (p, _) = map.route_pose(r, s);
                    assert!(
                        !plain.in_building(p, MAX_WIDTH_M),
                        "route {r} at s={s} hits a building"
                    );
                    // Roadside objects stand off the road: half the widest body and 0.5 m.
                    assert!(
                        !map.in_building(p, 0.5 * MAX_WIDTH_M + 0.5),
                        "route {r} at s={s} hits a roadside object"
                    );
                    s += 0.5;
                }
            }
        }
    }
}
