//! Traffic: vehicles drive along routes (entry lane → connector → exit lane) with IDM car
//! following; a junction is shared by first-come-first-served reservations of non-conflicting
//! connectors. Two hard guards make overlaps impossible rather than unlikely: a vehicle never
//! advances past its leader's current rear (minus a gap) or an unreserved stop line, and a final
//! separating-axis check freezes any vehicle whose move would touch another.
//!
//! In a grid, an exit lane is the next junction's entry lane: once out of a junction a vehicle
//! takes one of the next junction's routes from that lane (drawn as at the start), and it is
//! let into a junction only when its exit lane has room for it behind the queue there, so no
//! vehicle stops in a junction and blocks the crossing traffic.
//!
//! The phases look vehicles up by road segment and by grid cell ([`index`]) rather than
//! comparing every pair, with the same results as the pairwise loops, ties included (a step
//! with ~1300 vehicles costs about as much as the pairwise one did with ~100).

mod index;

use crate::SimError;
use crate::config::{KindSizes, SIZE_TRUNCATION_SIGMA, TrafficConfig};
use crate::map::{Map, Movement, NO_JUNCTION, movement_allowed, rects_overlap};
use crate::shapes::{MAX_SCALE, nominal_size_m};
use crate::truth::VehicleKind;
use glam::{Vec2, Vec3};
use index::{Buckets, CellGrid};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Hard standstill gap the position clamp keeps to the leader's rear (m).
const HARD_GAP_M: f32 = 0.6;
/// Strongest braking IDM may ask for (m/s²).
const MAX_BRAKE_MPS2: f32 = 9.0;
/// Margin of the final overlap check (m).
const OVERLAP_MARGIN_M: f32 = 0.05;
const NO_REQUEST: u32 = u32::MAX;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    pub id: u32,
    pub kind: VehicleKind,
    /// Label box size (l, w, h).
    pub size_m: Vec3,
    /// `Some(k)` for intelligent vehicle k.
    pub intelligent: Option<u32>,
    /// `false` while waiting off the map to re-enter.
    pub active: bool,
    pub route: u16,
    /// Route coordinate of the box centre.
    pub s_m: f32,
    pub v_mps: f32,
    pub desired_mps: f32,
    /// Holds the junction for its connector.
    pub reserved: bool,
    request_since: u32,
    /// Footprint centre and heading in the world.
    pub pos_m: Vec2,
    pub yaw_rad: f32,
}

impl Vehicle {
    /// Size class for junction conflicts.
    pub fn class(&self) -> usize {
        crate::map::size_class(self.size_m.x, self.size_m.y)
    }

    pub fn half_xy(&self) -> Vec2 {
        Vec2::new(self.size_m.x, self.size_m.y) * 0.5
    }
}

#[derive(Debug, Clone)]
struct Params {
    s0: f32,
    t_headway: f32,
    a_max: f32,
    b_comf: f32,
    a_lat: f32,
    p_left: f32,
    p_right: f32,
    speed: [f32; 2],
    intelligent_speed: f32,
    mix: [(VehicleKind, f64); 4],
    sizes: KindSizes,
}

/// Last seconds of a green phase in which no new vehicle is let into the junction, so the
/// junction is clear when the next phase starts.
const AMBER_S: f32 = 2.0;

/// Traffic-light plan: phase of every route and the phases' durations.
#[derive(Debug, Clone)]
struct Signals {
    route_phase: Vec<u8>,
    /// Phase in which a left turn may also go when it does not cut across anyone (permissive
    /// left, yielding to the phase's own traffic); `u8::MAX` for other movements.
    permissive_phase: Vec<u8>,
    durations: Vec<f32>,
    cycle_s: f32,
}

impl Signals {
    fn new(map: &Map, green_s: f32, left_s: f32) -> Signals {
        // Phases: (road, left?) for the east-west road (arms 0, 2) then the north-south one.
        let key = |r: &crate::map::Route| (r.arm % 2, r.movement == Movement::Left);
        let order = [(0, false), (0, true), (1, false), (1, true)];
        let present: Vec<(u8, bool)> = order
            .into_iter()
            .filter(|k| map.routes.iter().any(|r| key(r) == *k))
            .collect();
        let route_phase = map
            .routes
            .iter()
            .map(|r| present.iter().position(|k| *k == key(r)).unwrap() as u8)
            .collect();
        let permissive_phase = map
            .routes
            .iter()
            .map(|r| match r.movement {
                Movement::Left => present
                    .iter()
                    .position(|k| *k == (r.arm % 2, false))
                    .map_or(u8::MAX, |p| p as u8),
                _ => u8::MAX,
            })
            .collect();
        let durations: Vec<f32> = present
            .iter()
            .map(|k| if k.1 { left_s } else { green_s })
            .collect();
        let cycle_s = durations.iter().sum();
        Signals {
            route_phase,
            permissive_phase,
            durations,
            cycle_s,
        }
    }

    /// Phase at time `t_s` and the seconds left in it.
    fn phase_at(&self, t_s: f32) -> (u8, f32) {
        let mut t = t_s % self.cycle_s;
        for (i, d) in self.durations.iter().enumerate() {
            if t < *d {
                return (i as u8, d - t);
            }
            t -= d;
        }
        (0, self.durations[0])
    }
}

#[derive(Debug, Clone)]
pub struct Traffic {
    pub vehicles: Vec<Vehicle>,
    p: Params,
    signals: Signals,
    rng: ChaCha8Rng,
    next_id: u32,
    step_count: u32,
    /// Moves cancelled by the final overlap check (should stay near zero).
    pub emergency_stops: u64,
    /// Vehicles that left the map and came back.
    pub respawns: u64,
    // Scratch, reused every step.
    old: Vec<(f32, Vec2, f32)>,
    leader: Vec<(f32, f32)>,
    requests: Vec<(bool, u32, u32, usize)>,
    blocked: Vec<usize>,
    /// Per segment: the rear of the last vehicle on it (m from its start), then less the
    /// room claimed by vehicles let into a junction towards it (grid exits only).
    exit_room: Vec<f32>,
    /// Active vehicles by the segment they are on.
    by_segment: Buckets,
    /// Active vehicles by grid cell.
    cells: CellGrid,
    /// Largest half diagonal of any vehicle's footprint (sizes never change).
    max_half_m: f32,
    near: Vec<u32>,
    moved_to: Vec<Vec2>,
    reserved_now: Vec<u32>,
    /// Vehicles back on the map in this step's respawn phase.
    fresh: Vec<u32>,
}

/// Side of the traffic's grid cells (m): about one car length and gap.
const CELL_M: f32 = 8.0;

/// Room kept on an exit lane beyond a vehicle's length and standstill gap before it is let
/// into the junction (m).
const EXIT_ROOM_MARGIN_M: f32 = 1.0;

fn pick_kind(rng: &mut ChaCha8Rng, mix: &[(VehicleKind, f64); 4]) -> VehicleKind {
    let total: f64 = mix.iter().map(|m| m.1).sum();
    let mut u = rng.random_range(0.0..total);
    for &(k, w) in mix {
        if u < w {
            return k;
        }
        u -= w;
    }
    mix[0].0
}

impl Traffic {
    pub fn new(map: &Map, cfg: &TrafficConfig, seed: u64) -> Result<Traffic, SimError> {
        let p = Params {
            s0: cfg.min_gap_m as f32,
            t_headway: cfg.time_headway_s as f32,
            a_max: cfg.max_accel_mps2 as f32,
            b_comf: cfg.comfort_decel_mps2 as f32,
            a_lat: cfg.max_lateral_accel_mps2 as f32,
            p_left: cfg.turn_left_prob as f32,
            p_right: cfg.turn_right_prob as f32,
            speed: [cfg.speed_mps[0] as f32, cfg.speed_mps[1] as f32],
            intelligent_speed: cfg.intelligent_speed_mps as f32,
            mix: cfg.kind_mix.weights(),
            sizes: cfg.sizes.clone(),
        };
        let mut t = Traffic {
            vehicles: Vec::new(),
            p,
            signals: Signals::new(
                map,
                cfg.signal_green_s as f32,
                cfg.signal_left_green_s as f32,
            ),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x7AFF_1C00),
            next_id: 0,
            step_count: 0,
            emergency_stops: 0,
            respawns: 0,
            old: Vec::new(),
            leader: Vec::new(),
            requests: Vec::new(),
            blocked: Vec::new(),
            exit_room: Vec::new(),
            by_segment: Buckets::default(),
            cells: CellGrid::new(map.half_extent_m() + 10.0, CELL_M),
            max_half_m: 0.0,
            near: Vec::new(),
            moved_to: Vec::new(),
            reserved_now: Vec::new(),
            fresh: Vec::new(),
        };
        let k_n = cfg.intelligent_vehicles as usize;
        let spawns = &map.spawns;
        if k_n > spawns.len() {
            return Err(SimError::Placement(format!(
                "{k_n} intelligent vehicles but only {} spawn points",
                spawns.len()
            )));
        }
        for (k, sp) in spawns.iter().take(k_n).enumerate() {
            let route = t.pick_movement(map, sp.junction, sp.arm, sp.lane);
            let size = t.draw_size(cfg.intelligent_kind);
            let r = &map.routes[route];
            let s = r.start_s[1] - sp.before_stop_m - 0.5 * size.x;
            let v = t.make_vehicle(
                map,
                k as u32,
                cfg.intelligent_kind,
                size,
                Some(k as u32),
                route,
                s,
            );
            if t.overlaps_any(&v, 2.0 * t.p.s0) {
                return Err(SimError::Placement(format!(
                    "intelligent vehicle {k} overlaps another at its spawn point"
                )));
            }
            t.vehicles.push(v);
        }
        t.next_id = k_n as u32;
        for _ in 0..cfg.ordinary_vehicles {
            let kind = pick_kind(&mut t.rng, &t.p.mix);
            let size = t.draw_size(kind);
            let mut placed = None;
            for _attempt in 0..4000 {
                let (junction, arm) = map.entries[t.rng.random_range(0..map.entries.len())];
                let lane = t.rng.random_range(0..map.lanes) as u8;
                let route = t.pick_movement(map, junction, arm, lane);
                let r = &map.routes[route];
                let half = 0.5 * size.x;
                // On the entry lane before the stop line, or on the exit lane.
                let s = if t.rng.random_bool(0.65) {
                    t.rng.random_range(half + 1.0..r.start_s[1] - half - 1.0)
                } else {
                    t.rng
                        .random_range(r.start_s[2] + half + 2.0..r.len - half - 2.0)
                };
                let id = t.next_id;
                let v = t.make_vehicle(map, id, kind, size, None, route, s);
                if !t.overlaps_any(&v, (2.0 * t.p.s0).max(4.0)) {
                    placed = Some(v);
                    break;
                }
            }
            let v = placed.ok_or_else(|| {
                SimError::Placement(format!(
                    "no free place for ordinary vehicle {} of {}",
                    t.vehicles.len() - k_n + 1,
                    cfg.ordinary_vehicles
                ))
            })?;
            t.next_id += 1;
            t.vehicles.push(v);
        }
        // Start at speeds that can stop behind the leader and at the stop line.
        let n = t.vehicles.len();
        t.max_half_m = t
            .vehicles
            .iter()
            .map(|v| v.half_xy().length())
            .fold(0.0, f32::max);
        // Sized once: the steps then allocate nothing.
        for v in [&mut t.near, &mut t.reserved_now, &mut t.fresh] {
            v.reserve(n);
        }
        t.leader.resize(n, (f32::INFINITY, 0.0));
        t.index_segments(map);
        t.find_leaders(map);
        for i in 0..n {
            let (gap, _) = t.leader[i];
            let b = t.p.b_comf;
            let v = &mut t.vehicles[i];
            v.v_mps = v.v_mps.min((2.0 * b * (gap - t.p.s0).max(0.0)).sqrt());
        }
        Ok(t)
    }

    /// The label size (l, w, h) of a new vehicle of `kind`: from its `[traffic.sizes]`
    /// distribution if it has one, else the nominal size jittered. The jitter's two draws are
    /// the only ones a kind without a distribution makes, so configs without the table give
    /// the same bytes as before the table existed.
    fn draw_size(&mut self, kind: VehicleKind) -> Vec3 {
        let Some(d) = self.p.sizes.of(kind).cloned() else {
            let n = nominal_size_m(kind);
            let sl = self.rng.random_range(1.0 / MAX_SCALE..=MAX_SCALE);
            let sh = self.rng.random_range(1.0 / MAX_SCALE..=MAX_SCALE);
            return Vec3::new(n.x * sl, n.y * sl.sqrt(), n.z * sh);
        };
        // In order l, w, h.
        let l = self.truncated_normal(d.mean_m[0], d.sigma_m[0]);
        let w = self.truncated_normal(d.mean_m[1], d.sigma_m[1]);
        let h = self.truncated_normal(d.mean_m[2], d.sigma_m[2]);
        Vec3::new(l, w, h)
    }

    /// Normal(mean, σ) redrawn until within ±SIZE_TRUNCATION_SIGMA σ (accepts 98.8 %).
    fn truncated_normal(&mut self, mean: f64, sigma: f64) -> f32 {
        loop {
            let z: f64 = self.rng.sample(StandardNormal);
            if z.abs() <= SIZE_TRUNCATION_SIGMA {
                return (mean + sigma * z) as f32;
            }
        }
    }

    /// A route from (junction, arm, lane): left/right with their probabilities where allowed.
    fn pick_movement(&mut self, map: &Map, junction: u16, arm: u8, lane: u8) -> usize {
        let mut opts: [(usize, f32); 3] = [(usize::MAX, 0.0); 3];
        let mut n = 0;
        for m in [Movement::Straight, Movement::Left, Movement::Right] {
            if !movement_allowed(lane as u32, map.lanes, m) {
                continue;
            }
            if let Some(r) = map.find_route_at(junction, arm, lane, m) {
                let w = match m {
                    Movement::Left => self.p.p_left,
                    Movement::Right => self.p.p_right,
                    Movement::Straight => (1.0 - self.p.p_left - self.p.p_right).max(0.0),
                };
                opts[n] = (r, w);
                n += 1;
            }
        }
        let opts = &opts[..n];
        let total: f32 = opts.iter().map(|o| o.1).sum();
        if total <= 0.0 {
            return opts[self.rng.random_range(0..n)].0;
        }
        let mut u = self.rng.random_range(0.0..total);
        for &(r, w) in opts {
            if u < w {
                return r;
            }
            u -= w;
        }
        opts[n - 1].0
    }

    #[allow(clippy::too_many_arguments)]
    fn make_vehicle(
        &mut self,
        map: &Map,
        id: u32,
        kind: VehicleKind,
        size_m: Vec3,
        intelligent: Option<u32>,
        route: usize,
        s_m: f32,
    ) -> Vehicle {
        let desired = match intelligent {
            Some(_) => self.p.intelligent_speed,
            None => self.rng.random_range(self.p.speed[0]..=self.p.speed[1]),
        };
        let (pos, yaw) = map.route_pose(route, s_m);
        Vehicle {
            id,
            kind,
            size_m,
            intelligent,
            active: true,
            route: route as u16,
            s_m,
            v_mps: 0.7 * desired,
            desired_mps: desired,
            reserved: false,
            request_since: NO_REQUEST,
            pos_m: pos,
            yaw_rad: yaw,
        }
    }

    fn overlaps_any(&self, v: &Vehicle, margin: f32) -> bool {
        self.vehicles.iter().any(|o| blocks(v, o, margin))
    }

    /// Groups the active vehicles by the segment they are on (for the phases that look along
    /// the lanes).
    fn index_segments(&mut self, map: &Map) {
        let vs = &self.vehicles;
        self.by_segment.build(map.segments.len(), vs.len(), |i| {
            let v = &vs[i];
            v.active.then(|| {
                let r = &map.routes[v.route as usize];
                r.segs[r.seg_index(v.s_m)] as u32
            })
        });
    }

    /// For every active vehicle: the gap (m, bumper to bumper along its route) to the nearest
    /// vehicle ahead on its lanes, and that vehicle's speed; of equal gaps, the lowest index's.
    /// Looks at the vehicles on the segments ahead on its route and, before its connector's
    /// end, on the connectors that leave its entry lane (`index_segments` first).
    fn find_leaders(&mut self, map: &Map) {
        let n = self.vehicles.len();
        for i in 0..n {
            let me = &self.vehicles[i];
            let mut best = (f32::INFINITY, 0.0f32);
            let mut best_j = usize::MAX;
            if me.active {
                let r = &map.routes[me.route as usize];
                let k = r.seg_index(me.s_m);
                let front = me.s_m + 0.5 * me.size_m.x;
                let mut consider = |seg: u16| {
                    for &j in self.by_segment.of(seg as usize) {
                        let j = j as usize;
                        if j == i {
                            continue;
                        }
                        let o = &self.vehicles[j];
                        let ro = &map.routes[o.route as usize];
                        let ko = ro.seg_index(o.s_m);
                        let seg = ro.segs[ko];
                        // Where the other vehicle is in my route's coordinate, if on my lanes.
                        let m = if r.segs[k..].contains(&seg) {
                            r.segs.iter().position(|&x| x == seg)
                        } else if ko == 1 && k <= 1 && ro.segs[0] == r.segs[0] {
                            // Already turning off my entry lane onto a sibling connector.
                            Some(1)
                        } else {
                            None
                        };
                        let Some(m) = m else { continue };
                        let at = r.start_s[m] + (o.s_m - ro.start_s[ko]);
                        if at <= me.s_m {
                            continue;
                        }
                        let gap = at - 0.5 * o.size_m.x - front;
                        if gap < best.0 || (gap == best.0 && j < best_j) {
                            best = (gap, o.v_mps);
                            best_j = j;
                        }
                    }
                };
                for &seg in &r.segs[k..] {
                    consider(seg);
                }
                if k <= 1 {
                    for &sib in &map.routes_by_entry[r.segs[0] as usize] {
                        if sib != me.route {
                            consider(map.routes[sib as usize].segs[1]);
                        }
                    }
                }
            }
            self.leader[i] = best;
        }
    }

    /// Advances all vehicles by `dt_s`: one traffic step in order, each phase over the same
    /// vehicle arrays.
    pub fn step(&mut self, map: &Map, dt_s: f32) {
        self.step_count += 1;
        let n = self.vehicles.len();
        let (green, left_s) = self.signals.phase_at(self.step_count as f32 * dt_s);
        let admitting = left_s > AMBER_S;
        self.leader.resize(n, (f32::INFINITY, 0.0));
        self.old.clear();
        self.old
            .extend(self.vehicles.iter().map(|v| (v.s_m, v.pos_m, v.yaw_rad)));
        self.release_junction(map);
        self.index_segments(map);
        self.request_junction(map, green, admitting);
        self.grant_junction(map);
        self.follow(map, dt_s);
        self.undo_overlaps();
        self.leave_and_respawn(map);
    }

    /// Phase 1: release the junction once a vehicle's rear is out of it; in a grid, a vehicle
    /// out of its junction takes a route of the next one.
    fn release_junction(&mut self, map: &Map) {
        for i in 0..self.vehicles.len() {
            let v = &mut self.vehicles[i];
            if !v.active {
                continue;
            }
            let r = &map.routes[v.route as usize];
            if v.reserved && v.s_m - 0.5 * v.size_m.x > r.start_s[2] + 0.5 {
                v.reserved = false;
            }
            if !v.reserved && r.next_junction != NO_JUNCTION && r.seg_index(v.s_m) == 2 {
                self.next_route(map, i);
            }
        }
    }

    /// Vehicle i, on its route's exit lane, onto a route of the junction that lane leads to:
    /// the same lane, the same place on it.
    fn next_route(&mut self, map: &Map, i: usize) {
        let v = self.vehicles[i];
        let r = &map.routes[v.route as usize];
        let arm = (crate::map::exit_arm(r.arm, r.movement) + 2) % 4;
        let route = self.pick_movement(map, r.next_junction, arm, r.lane);
        debug_assert_eq!(map.routes[route].segs[0], r.segs[2]);
        let v = &mut self.vehicles[i];
        v.s_m -= r.start_s[2];
        v.route = route as u16;
        v.request_since = NO_REQUEST;
    }

    /// Phase 2a: first-come-first-served requests of the first vehicle of each entry lane
    /// (under the signal phase `green`; none while the amber runs out, `!admitting`).
    fn request_junction(&mut self, map: &Map, green: u8, admitting: bool) {
        let n = self.vehicles.len();
        self.requests.clear();
        for i in 0..n {
            let v = &self.vehicles[i];
            if !v.active || v.reserved || !admitting {
                continue;
            }
            let primary = self.signals.route_phase[v.route as usize] == green;
            if !primary && self.signals.permissive_phase[v.route as usize] != green {
                continue;
            }
            let r = &map.routes[v.route as usize];
            if r.seg_index(v.s_m) != 0 {
                continue;
            }
            let to_stop = r.start_s[1] - (v.s_m + 0.5 * v.size_m.x);
            if to_stop > (v.v_mps * v.v_mps / (2.0 * self.p.b_comf) + 4.0).max(8.0) {
                continue;
            }
            let first = !self.by_segment.of(r.segs[0] as usize).iter().any(|&j| {
                let o = &self.vehicles[j as usize];
                o.s_m > v.s_m
                    && map.routes[o.route as usize].segs[0] == r.segs[0]
                    && map.routes[o.route as usize].seg_index(o.s_m) == 0
            });
            if !first {
                continue;
            }
            let since = if v.request_since == NO_REQUEST {
                self.step_count
            } else {
                v.request_since
            };
            self.requests.push((!primary, since, v.id, i));
        }
    }

    /// The room left on every segment behind its last vehicle, less what the vehicles in a
    /// junction towards it will take (only the grid's exits, which lead to a junction, need it).
    fn measure_exit_room(&mut self, map: &Map) {
        self.exit_room.clear();
        self.exit_room
            .extend(map.segments.iter().map(|s| s.geom.len()));
        for v in self.vehicles.iter().filter(|v| v.active) {
            let r = &map.routes[v.route as usize];
            let k = r.seg_index(v.s_m);
            let seg = r.segs[k] as usize;
            let rear = v.s_m - r.start_s[k] - 0.5 * v.size_m.x;
            self.exit_room[seg] = self.exit_room[seg].min(rear);
            if v.reserved && k < 2 {
                self.exit_room[r.segs[2] as usize] -= v.size_m.x + self.p.s0;
            }
        }
    }

    /// Phase 2b: grant the requests in order (right of way first, then the longest waiting)
    /// that conflict with no reserved vehicle and no waiting vehicle with right of way, and,
    /// in a grid, whose exit lane has room for them.
    fn grant_junction(&mut self, map: &Map) {
        self.requests.sort_unstable();
        self.blocked.clear();
        if self.requests.is_empty() {
            return;
        }
        if map.junctions() > 1 {
            self.measure_exit_room(map);
        }
        self.reserved_now.clear();
        self.reserved_now
            .extend((0..self.vehicles.len() as u32).filter(|&o| {
                let o = &self.vehicles[o as usize];
                o.active && o.reserved
            }));
        for q in 0..self.requests.len() {
            let (permissive, since, _, i) = self.requests[q];
            let ri = self.vehicles[i].route as usize;
            let ci = self.vehicles[i].class();
            let route = &map.routes[ri];
            if route.next_junction != NO_JUNCTION {
                let need = self.vehicles[i].size_m.x + self.p.s0;
                let exit = route.segs[2] as usize;
                if self.exit_room[exit] < need + EXIT_ROOM_MARGIN_M {
                    // Waits at the stop line; blocks nobody (its exit is not theirs).
                    self.vehicles[i].request_since = since;
                    continue;
                }
            }
            let conflicting = self.reserved_now.iter().any(|&o| {
                let o = &self.vehicles[o as usize];
                map.conflict_at(o.route as usize, o.class(), o.s_m, ri, ci)
            }) || self.blocked.iter().any(|&b| {
                let o = &self.vehicles[b];
                map.conflict(ri, ci, o.route as usize, o.class())
            });
            let v = &mut self.vehicles[i];
            if conflicting {
                v.request_since = since;
                // A waiting vehicle with right of way keeps later conflicting ones out.
                if !permissive {
                    self.blocked.push(i);
                }
            } else {
                v.reserved = true;
                v.request_since = NO_REQUEST;
                self.reserved_now.push(i as u32);
                if route.next_junction != NO_JUNCTION {
                    self.exit_room[route.segs[2] as usize] -= v.size_m.x + self.p.s0;
                }
            }
        }
    }

    /// Phase 3: car following (IDM towards the leader, the stop line or the turn's speed).
    fn follow(&mut self, map: &Map, dt_s: f32) {
        let n = self.vehicles.len();
        self.find_leaders(map);
        for i in 0..n {
            if !self.vehicles[i].active {
                continue;
            }
            let (mut gap, mut v_lead) = self.leader[i];
            let v = &self.vehicles[i];
            let r = &map.routes[v.route as usize];
            let front = v.s_m + 0.5 * v.size_m.x;
            if !v.reserved && r.seg_index(v.s_m) == 0 {
                let to_stop = r.start_s[1] - 0.3 - front;
                if to_stop < gap {
                    gap = to_stop;
                    v_lead = 0.0;
                }
            }
            // Slow down for the turn ahead, smoothly.
            let mut v0 = v.desired_mps;
            if r.radius_m.is_finite() && v.s_m - 0.5 * v.size_m.x < r.start_s[2] {
                let v_turn = (self.p.a_lat * r.radius_m).sqrt();
                let d = (r.start_s[1] - front).max(0.0);
                v0 = v0.min((v_turn * v_turn + 2.0 * self.p.b_comf * d).sqrt());
            }
            let p = &self.p;
            let speed = v.v_mps;
            let s_star = p.s0
                + (speed * p.t_headway
                    + speed * (speed - v_lead) / (2.0 * (p.a_max * p.b_comf).sqrt()))
                .max(0.0);
            let free = 1.0 - (speed / v0.max(0.1)).powi(4);
            let inter = if gap.is_finite() {
                (s_star / gap.max(0.1)).powi(2)
            } else {
                0.0
            };
            let acc = (p.a_max * (free - inter)).clamp(-MAX_BRAKE_MPS2, p.a_max);
            let v_new = (speed + acc * dt_s).max(0.0);
            let mut ds = 0.5 * (speed + v_new) * dt_s;
            let mut v_new = v_new;
            if gap.is_finite() {
                let room = (gap - HARD_GAP_M).max(0.0);
                if ds > room {
                    ds = room;
                    v_new = v_new.min(room / dt_s);
                }
            }
            let v = &mut self.vehicles[i];
            v.s_m += ds;
            v.v_mps = v_new;
            let (pos, yaw) = map.route_pose(v.route as usize, v.s_m);
            v.pos_m = pos;
            v.yaw_rad = yaw;
        }
    }

    /// Phase 4, the final guard: no move may create an overlap; undo moves until none does.
    /// Pairs in index order, as a loop over all pairs would take them; only pairs whose moved
    /// centres are close enough to touch from where either vehicle was or went are looked at.
    fn undo_overlaps(&mut self) {
        let n = self.vehicles.len();
        self.moved_to.clear();
        self.moved_to.extend(self.vehicles.iter().map(|v| v.pos_m));
        let moved = self
            .vehicles
            .iter()
            .zip(&self.old)
            .filter(|(v, _)| v.active)
            .map(|(v, o)| (v.pos_m - o.1).length())
            .fold(0.0f32, f32::max);
        // rects_overlap never reports boxes whose centres are further apart than their grown
        // half diagonals (each ≤ half diagonal + 0.75 · margin).
        let reach = 2.0 * self.max_half_m + 1.5 * OVERLAP_MARGIN_M + 2.0 * moved + 0.01;
        let vs = &self.vehicles;
        self.cells.build(n, |i| vs[i].active.then_some(vs[i].pos_m));
        for _round in 0..n.max(1) {
            let mut changed = false;
            for i in 0..n {
                if !self.vehicles[i].active {
                    continue;
                }
                self.near.clear();
                let near = &mut self.near;
                self.cells.for_each_near(self.moved_to[i], reach, |j| {
                    if j as usize > i {
                        near.push(j);
                    }
                });
                self.near.sort_unstable();
                for q in 0..self.near.len() {
                    let j = self.near[q] as usize;
                    let (a, b) = (&self.vehicles[i], &self.vehicles[j]);
                    if !a.active || !b.active {
                        continue;
                    }
                    if !rects_overlap(
                        a.pos_m,
                        a.yaw_rad,
                        a.half_xy(),
                        b.pos_m,
                        b.yaw_rad,
                        b.half_xy(),
                        OVERLAP_MARGIN_M,
                    ) {
                        continue;
                    }
                    for idx in [i, j] {
                        let (s, pos, yaw) = self.old[idx];
                        let v = &mut self.vehicles[idx];
                        if v.s_m != s {
                            v.s_m = s;
                            v.pos_m = pos;
                            v.yaw_rad = yaw;
                            v.v_mps = 0.0;
                            self.emergency_stops += 1;
                            changed = true;
                        }
                    }
                }
            }
            if !changed {
                break;
            }
        }
    }

    /// Phase 5: leave at the end of the route; come back at an arm's end when there is room.
    fn leave_and_respawn(&mut self, map: &Map) {
        let n = self.vehicles.len();
        for i in 0..n {
            let v = &mut self.vehicles[i];
            if v.active && v.s_m + 0.5 * v.size_m.x >= map.routes[v.route as usize].len {
                v.active = false;
                v.reserved = false;
                v.request_since = NO_REQUEST;
            }
        }
        if self.vehicles.iter().all(|v| v.active) {
            return;
        }
        self.index_segments(map);
        let vs = &self.vehicles;
        self.cells.build(n, |i| vs[i].active.then_some(vs[i].pos_m));
        self.fresh.clear();
        for i in 0..n {
            if !self.vehicles[i].active {
                self.try_respawn(map, i);
            }
        }
    }

    /// [`Traffic::overlaps_any`] by the grid cells, for the respawn phase: the vehicles in the
    /// cells (built at its start) and those back on the map since.
    fn overlaps_near(&self, v: &Vehicle, margin: f32) -> bool {
        let touches = |j: u32| blocks(v, &self.vehicles[j as usize], margin);
        let reach = v.half_xy().length() + self.max_half_m + 1.5 * margin + 0.01;
        let mut hit = false;
        self.cells
            .for_each_near(v.pos_m, reach, |j| hit = hit || touches(j));
        hit || self.fresh.iter().any(|&j| touches(j))
    }

    fn try_respawn(&mut self, map: &Map, i: usize) {
        let (junction, arm) = map.edge_entries[self.rng.random_range(0..map.edge_entries.len())];
        let lane = self.rng.random_range(0..map.lanes) as u8;
        let route = self.pick_movement(map, junction, arm, lane);
        let old = self.vehicles[i];
        let s = 0.5 * old.size_m.x + 0.5;
        let id = match old.intelligent {
            Some(k) => k,
            None => self.next_id,
        };
        let mut v = self.make_vehicle(map, id, old.kind, old.size_m, old.intelligent, route, s);
        if self.overlaps_near(&v, 2.0 * self.p.s0) {
            return;
        }
        // Enter no faster than the vehicle ahead allows (of equal gaps, the lowest index's).
        let r = &map.routes[route];
        let mut gap = f32::INFINITY;
        let mut v_lead = v.desired_mps;
        let mut lead_j = u32::MAX;
        let on_lane = self.by_segment.of(r.segs[0] as usize);
        for &j in on_lane.iter().chain(&self.fresh) {
            let o = &self.vehicles[j as usize];
            let ro = &map.routes[o.route as usize];
            if ro.segs[0] == r.segs[0] && ro.seg_index(o.s_m) == 0 {
                let g = o.s_m - 0.5 * o.size_m.x - (s + 0.5 * v.size_m.x);
                if g < gap || (g == gap && j < lead_j) {
                    gap = g;
                    v_lead = o.v_mps;
                    lead_j = j;
                }
            }
        }
        let stop = r.start_s[1] - (s + 0.5 * v.size_m.x);
        let room = gap.min(stop) - self.p.s0;
        v.v_mps = v
            .desired_mps
            .min(v_lead.max((2.0 * self.p.b_comf * room.max(0.0)).sqrt()))
            .min((2.0 * self.p.b_comf * room.max(0.0)).sqrt());
        if old.intelligent.is_none() {
            self.next_id += 1;
        }
        self.respawns += 1;
        self.vehicles[i] = v;
        self.fresh.push(i as u32);
    }
}

/// Whether `o` is on the map and its footprint, grown by `margin`, overlaps `v`'s.
fn blocks(v: &Vehicle, o: &Vehicle, margin: f32) -> bool {
    o.active
        && rects_overlap(
            v.pos_m,
            v.yaw_rad,
            v.half_xy(),
            o.pos_m,
            o.yaw_rad,
            o.half_xy(),
            margin,
        )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ScenarioConfig, SizeDistribution};

    /// σ of a normal truncated at ±2.5 σ, relative to the untruncated σ:
    /// sqrt(1 − 2·2.5·φ(2.5) / (2Φ(2.5) − 1)).
    const TRUNCATED_SIGMA_RATIO: f64 = 0.954_6;

    /// Two junctions, west (0) and east (1), 100 m apart; one intelligent vehicle at the west
    /// junction's stop line going straight on towards the east one, under a green light.
    fn two_junctions() -> (Map, Traffic) {
        let s = ScenarioConfig {
            layout: crate::config::Layout::Grid,
            grid_rows: 1,
            grid_cols: 2,
            block_m: 100.0,
            ..Default::default()
        };
        let map = Map::new(&s);
        let cfg = TrafficConfig {
            intelligent_vehicles: 1,
            ordinary_vehicles: 0,
            ..Default::default()
        };
        let mut t = Traffic::new(&map, &cfg, 1).unwrap();
        let r = map.find_route_at(0, 0, 0, Movement::Straight).unwrap();
        assert_eq!(map.routes[r].next_junction, 1);
        let size = t.vehicles[0].size_m;
        let s_m = map.routes[r].start_s[1] - 1.0 - 0.5 * size.x;
        let mut a = t.make_vehicle(&map, 0, VehicleKind::Sedan, size, Some(0), r, s_m);
        a.v_mps = 0.0;
        t.vehicles = vec![a];
        (map, t)
    }

    /// A stopped vehicle on the east junction's entry lane 0 from the west, its rear `rear_m`
    /// past the west junction's edge.
    fn queue_at(map: &Map, t: &mut Traffic, rear_m: f32) {
        let r = map.find_route_at(1, 0, 0, Movement::Straight).unwrap();
        let size = Vec3::new(4.6, 1.9, 1.5);
        let mut b = t.make_vehicle(map, 1, VehicleKind::Sedan, size, None, r, rear_m + 2.3);
        b.v_mps = 0.0;
        b.desired_mps = 0.5;
        t.vehicles.truncate(1);
        t.vehicles.push(b);
    }

    #[test]
    fn a_grid_vehicle_waits_at_the_stop_line_until_its_exit_has_room() {
        let (map, mut t) = two_junctions();
        let r = t.vehicles[0].route as usize;
        // The queue on its exit reaches back to 2 m from the junction: no room for a sedan.
        queue_at(&map, &mut t, 2.0);
        for _ in 0..20 {
            t.step(&map, 0.05);
            assert!(
                !t.vehicles[0].reserved,
                "let into a junction it cannot leave"
            );
            assert!(t.vehicles[0].s_m + 0.5 * t.vehicles[0].size_m.x < map.routes[r].start_s[1]);
        }
        // The queue moves up: room for it, and it goes.
        let (map, mut t) = two_junctions();
        queue_at(&map, &mut t, 12.0);
        t.step(&map, 0.05);
        assert!(t.vehicles[0].reserved);
        // Back west, the lanes lead to junction 0, and from its west arm off the map.
        let (map, _) = two_junctions();
        let west = map.find_route_at(1, 2, 0, Movement::Straight).unwrap();
        assert_eq!(map.routes[west].next_junction, 0);
        let out = map.find_route_at(0, 2, 0, Movement::Straight).unwrap();
        assert_eq!(map.routes[out].next_junction, crate::map::NO_JUNCTION);
    }

    #[test]
    fn out_of_a_junction_a_vehicle_takes_a_route_of_the_next_one_in_place() {
        let (map, mut t) = two_junctions();
        let r0 = t.vehicles[0].route as usize;
        let (mut handed, mut last) = (false, t.vehicles[0].pos_m);
        for _ in 0..400 {
            t.step(&map, 0.05);
            let v = &t.vehicles[0];
            assert!(
                (v.pos_m - last).length() < 1.0,
                "jumped from {last} to {}",
                v.pos_m
            );
            last = v.pos_m;
            let r = &map.routes[v.route as usize];
            if r.junction == 1 {
                assert_eq!(r.segs[0], map.routes[r0].segs[2]);
                assert_eq!((r.arm, r.lane), (0, map.routes[r0].lane));
                handed = true;
                break;
            }
        }
        assert!(handed, "never reached the east junction's routes");
    }

    fn traffic_with(sizes: KindSizes) -> Traffic {
        let s = ScenarioConfig::default();
        let cfg = TrafficConfig {
            ordinary_vehicles: 4,
            sizes,
            ..Default::default()
        };
        Traffic::new(&Map::new(&s), &cfg, s.seed).unwrap()
    }

    fn kitti_car() -> SizeDistribution {
        SizeDistribution {
            mean_m: [3.9, 1.6, 1.55],
            sigma_m: [0.4, 0.1, 0.15],
        }
    }

    #[test]
    fn drawn_sizes_follow_the_distribution_and_its_truncation() {
        let d = kitti_car();
        let mut t = traffic_with(KindSizes {
            sedan: Some(d.clone()),
            ..Default::default()
        });
        let n = 20_000;
        let draws: Vec<Vec3> = (0..n).map(|_| t.draw_size(VehicleKind::Sedan)).collect();
        for i in 0..3 {
            let x: Vec<f64> = draws.iter().map(|v| v[i] as f64).collect();
            let mean = x.iter().sum::<f64>() / n as f64;
            let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            let (m, s) = (d.mean_m[i], d.sigma_m[i]);
            // Within 4 standard errors (σ/√n ≈ 0.003 m for l); σ's is ≈ 0.5 %.
            assert!(
                (mean - m).abs() < 4.0 * s / (n as f64).sqrt(),
                "{i}: {mean}"
            );
            let ratio = var.sqrt() / s;
            assert!(
                (ratio - TRUNCATED_SIGMA_RATIO).abs() < 0.02,
                "{i}: σ ratio {ratio}"
            );
            let (lo, hi) = x
                .iter()
                .fold((f64::MAX, f64::MIN), |a, v| (a.0.min(*v), a.1.max(*v)));
            let edge = SIZE_TRUNCATION_SIGMA * s + 1e-5;
            assert!(lo >= m - edge && hi <= m + edge, "{i}: [{lo}, {hi}]");
            // The tails are cut at 2.5 σ, not tighter: draws reach past 2.3 σ on both sides.
            assert!(lo < m - 2.3 * s && hi > m + 2.3 * s, "{i}: [{lo}, {hi}]");
        }
    }

    #[test]
    fn kinds_without_a_distribution_keep_the_jitter_and_zero_sigma_gives_the_mean() {
        let mut t = traffic_with(KindSizes {
            truck: Some(SizeDistribution {
                mean_m: [7.0, 2.4, 3.0],
                sigma_m: [0.0; 3],
            }),
            ..Default::default()
        });
        for _ in 0..200 {
            assert_eq!(t.draw_size(VehicleKind::Truck), Vec3::new(7.0, 2.4, 3.0));
            let n = nominal_size_m(VehicleKind::Sedan);
            let v = t.draw_size(VehicleKind::Sedan);
            for i in 0..3 {
                assert!(v[i] >= n[i] / MAX_SCALE - 1e-5 && v[i] <= n[i] * MAX_SCALE + 1e-5);
            }
        }
    }

    #[test]
    fn vehicles_get_their_kinds_sizes() {
        let d = kitti_car();
        let t = traffic_with(KindSizes {
            sedan: Some(d.clone()),
            ..Default::default()
        });
        let nominal = nominal_size_m(VehicleKind::Sedan);
        let sedans: Vec<&Vehicle> = t
            .vehicles
            .iter()
            .filter(|v| v.kind == VehicleKind::Sedan)
            .collect();
        // The intelligent vehicles are sedans by default; none is the nominal 4.6 m.
        assert!(sedans.len() >= 5);
        for v in sedans {
            for i in 0..3 {
                let edge = SIZE_TRUNCATION_SIGMA * d.sigma_m[i] + 1e-5;
                assert!((v.size_m[i] as f64 - d.mean_m[i]).abs() <= edge, "{v:?}");
            }
            assert!((v.size_m.x - nominal.x).abs() > 1e-3, "{v:?}");
        }
    }
}
