//! The city grid (`config/city_grid.toml`): junctions joined by roads, vehicles driving
//! through several of them, and traffic that keeps moving without touching.

mod common;

use invs_sim::World;
use invs_sim::config::MAX_INTELLIGENT_VEHICLES;
use invs_sim::map::{NO_JUNCTION, rects_overlap};

/// What a run of the traffic showed.
struct Drive {
    mean_speed_mps: f32,
    /// Over the last 200 frames (10 s): a grid that locks up slowly shows here.
    last_speed_mps: f32,
    /// Junctions entered by a vehicle after its first (a route of the next junction taken).
    handovers: usize,
    /// Junction handovers of the intelligent vehicles.
    intelligent_handovers: usize,
    /// Intelligent vehicles that went on to a second junction.
    intelligent_multi: usize,
    /// Longest time any vehicle stood still inside a junction (s).
    longest_junction_stop_s: f32,
}

/// Steps `frames` frames, checking every one: no two active boxes overlap, nobody is in a
/// building or off the map.
impl Drive {
    /// Mean speed above `min_mps` over the run and at its end, and no vehicle standing 2 s
    /// or more inside a junction.
    fn assert_flows(&self, min_mps: f32) {
        assert!(
            self.mean_speed_mps > min_mps,
            "mean speed {}",
            self.mean_speed_mps
        );
        assert!(
            self.last_speed_mps > min_mps,
            "mean speed at the end {}",
            self.last_speed_mps
        );
        assert!(
            self.longest_junction_stop_s < 2.0,
            "a vehicle stood {} s in a junction",
            self.longest_junction_stop_s
        );
    }
}

fn drive(mut w: World, frames: u32) -> Drive {
    let half = w.map().half_extent_m() + 1.0;
    let k_n = w.num_intelligent();
    let mut junction_of: Vec<u16> = w
        .vehicles()
        .iter()
        .map(|v| w.map().routes[v.route as usize].junction)
        .collect();
    let mut crossed = vec![0usize; k_n];
    let (mut speed_sum, mut speed_n) = (0.0f64, 0usize);
    let (mut last_sum, mut last_n) = (0.0f64, 0usize);
    let (mut handovers, mut intelligent_handovers) = (0, 0);
    let mut stopped_in_junction = vec![0u32; junction_of.len()];
    let mut longest_stop = 0u32;
    for f in 0..frames {
        let vs = w.vehicles();
        let active: Vec<usize> = (0..vs.len()).filter(|&i| vs[i].active).collect();
        for (n, &i) in active.iter().enumerate() {
            let a = &vs[i];
            for &j in &active[n + 1..] {
                let b = &vs[j];
                assert!(
                    !rects_overlap(
                        a.pos_m,
                        a.yaw_rad,
                        a.half_xy(),
                        b.pos_m,
                        b.yaw_rad,
                        b.half_xy(),
                        0.0
                    ),
                    "frame {f}: vehicles {} and {} overlap at {} / {}",
                    a.id,
                    b.id,
                    a.pos_m,
                    b.pos_m
                );
            }
            assert!(
                a.pos_m.abs().max_element() <= half,
                "frame {f}: vehicle {} off the map at {}",
                a.id,
                a.pos_m
            );
            assert!(
                !w.map().in_building(a.pos_m, 0.0),
                "frame {f}: vehicle {} in a building",
                a.id
            );
            speed_sum += a.v_mps as f64;
            speed_n += 1;
            let route = &w.map().routes[a.route as usize];
            if route.seg_index(a.s_m) == 1 && a.v_mps < 0.1 {
                stopped_in_junction[i] += 1;
                longest_stop = longest_stop.max(stopped_in_junction[i]);
            } else {
                stopped_in_junction[i] = 0;
            }
            if f + 200 >= frames {
                last_sum += a.v_mps as f64;
                last_n += 1;
            }
            let jn = w.map().routes[a.route as usize].junction;
            if jn != junction_of[i] {
                // A vehicle back from off the map starts anew at its arm's end.
                if a.s_m > 0.5 * a.size_m.x + 1.0 {
                    handovers += 1;
                    if i < k_n {
                        intelligent_handovers += 1;
                        crossed[i] += 1;
                    }
                }
                junction_of[i] = jn;
            }
        }
        w.step();
    }
    assert_eq!(w.emergency_stops(), 0, "the overlap guard had to step in");
    Drive {
        mean_speed_mps: (speed_sum / speed_n.max(1) as f64) as f32,
        last_speed_mps: (last_sum / last_n.max(1) as f64) as f32,
        longest_junction_stop_s: longest_stop as f32 / w.scenario().rate_hz as f32,
        handovers,
        intelligent_handovers,
        intelligent_multi: crossed.iter().filter(|&&c| c >= 1).count(),
    }
}

#[test]
fn the_grid_joins_its_junctions_and_holds_1024_spawn_points() {
    let w = common::world("city_grid");
    let m = w.map();
    assert_eq!(m.junctions(), 9);
    assert_eq!(m.spawns.len(), MAX_INTELLIGENT_VEHICLES as usize);
    // 3 lanes: left + straight, straight, straight + right from every arm of every junction.
    assert_eq!(m.routes.len(), 9 * 4 * 5);
    // The middle junction's exits all lead to another junction, a corner's two of four.
    let next = |jn: u16| {
        m.routes
            .iter()
            .filter(|r| r.junction == jn && r.next_junction != NO_JUNCTION)
            .count()
    };
    assert_eq!(next(4), 20);
    assert!(next(0) > 0 && next(0) < 20);
    // Every route that leads on ends where the next junction's routes start.
    for r in &m.routes {
        if r.next_junction != NO_JUNCTION {
            let starts = m
                .routes
                .iter()
                .filter(|o| o.junction == r.next_junction && o.segs[0] == r.segs[2])
                .count();
            assert!(starts >= 1, "{r:?} leads nowhere");
        }
    }
    assert!(m.buildings.len() > 200, "{} buildings", m.buildings.len());
    // The first 9 intelligent vehicles start at 9 different junctions.
    let mut js: Vec<u16> = m.spawns[..9].iter().map(|p| p.junction).collect();
    js.sort_unstable();
    js.dedup();
    assert_eq!(js.len(), 9);
}

#[test]
fn grid_routes_are_continuous_and_clear_of_buildings() {
    let w = common::world("city_grid");
    let m = w.map();
    for (r, route) in m.routes.iter().enumerate() {
        for k in 1..3 {
            let s = route.start_s[k];
            let (a, _) = m.route_pose(r, s - 1e-3);
            let (b, _) = m.route_pose(r, s + 1e-3);
            assert!((a - b).length() < 1e-2, "route {r} jumps at segment {k}");
        }
        let mut s = 0.0;
        while s < route.len {
            let (p, _) = m.route_pose(r, s);
            assert!(
                !m.in_building(p, invs_sim::shapes::MAX_WIDTH_M),
                "route {r} at s={s} hits a building"
            );
            s += 1.0;
        }
    }
}

#[test]
fn city_traffic_never_overlaps_and_keeps_moving_for_60_s() {
    let w = common::world("city_grid");
    let frames = w.scenario().frames;
    assert_eq!(frames, 1200);
    let d = drive(w, frames);
    eprintln!(
        "mean speed {:.2} m/s, {} handovers ({} intelligent), longest stop in a junction {} s",
        d.mean_speed_mps, d.handovers, d.intelligent_handovers, d.longest_junction_stop_s
    );
    // 5.9 m/s at seed 3131 (free flow 7–11 m/s, lights every 350 m), and as much at the end;
    // let in only with room on its exit, nobody waits inside a junction.
    d.assert_flows(4.0);
    // A block takes ~40 s to drive at these speeds, plus the lights: over 60 s about half
    // of the vehicles go on from one junction to the next (179 at seed 3131).
    assert!(d.handovers > 120, "{} handovers", d.handovers);
    assert!(d.intelligent_multi >= 4, "{}", d.intelligent_multi);
}

#[test]
fn a_full_grid_of_1024_intelligent_vehicles_starts_and_moves() {
    let w = common::world_with("city_grid", |s| {
        s.traffic.intelligent_vehicles = MAX_INTELLIGENT_VEHICLES;
    });
    assert_eq!(w.num_intelligent(), 1024);
    assert_eq!(w.vehicles().len(), 1324);
    let d = drive(w, 400);
    eprintln!(
        "K = 1024: mean speed {:.2} m/s, {} handovers, longest stop in a junction {} s",
        d.mean_speed_mps, d.handovers, d.longest_junction_stop_s
    );
    // Dense (one vehicle per 30 m of lane): 2.3–3 m/s, steady over 10 min (measured).
    d.assert_flows(1.5);
}

#[test]
fn every_junction_has_the_same_conflicts_and_none_across_junctions() {
    let w = common::world("city_grid");
    let m = w.map();
    let n0 = m.routes.iter().filter(|r| r.junction == 0).count();
    for (a, ra) in m.routes.iter().enumerate() {
        for (b, rb) in m.routes.iter().enumerate().step_by(7) {
            for (ca, cb) in [(0, 0), (0, 1), (1, 1)] {
                if ra.junction != rb.junction {
                    assert!(!m.conflict(a, ca, b, cb));
                    assert!(!m.conflict_at(a, ca, f32::NEG_INFINITY, b, cb));
                    continue;
                }
                let (ta, tb) = (ra.local as usize, rb.local as usize);
                assert!(ta < n0 && tb < n0);
                assert_eq!(m.conflict(a, ca, b, cb), m.conflict(ta, ca, tb, cb));
                // The same place in the junction (its distance past the stop line) clears
                // both, or neither.
                let past_stop = [-3.0f32, 2.0, 8.0, 15.0, 25.0];
                for d in past_stop {
                    let here = m.conflict_at(a, ca, ra.start_s[1] + d, b, cb);
                    let twin = m.conflict_at(ta, ca, m.routes[ta].start_s[1] + d, tb, cb);
                    assert_eq!(here, twin, "routes {a}/{b} vs {ta}/{tb} at {d} m");
                }
            }
        }
    }
}
