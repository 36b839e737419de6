//! The monitor's deadline accounting without iceoryx2: which frames were opened (ticks), which
//! got their global map in time, late, or never, and the run's counters from the headers.
//! Not the chaos accounting (invs-campaigns' `chaos::accounting`: misses tied to faults).

use invs_msgs::{FrameHeader, MapHeader};
use invs_transport::clock::FrameClock;
use serde::Serialize;
use std::collections::VecDeque;

/// Counters of the run.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct RunCounters {
    /// Frames whose deadline passed during the run (the denominator of the miss rate).
    pub frames: u64,
    pub maps_published: u64,
    /// Maps sent after capture + period, plus frames that never got a map.
    pub deadline_misses: u64,
    pub late_maps: u64,
    pub unpublished_frames: u64,
    /// Lists expected but not fused (vehicle dead, late or silent).
    pub missing_lists: u64,
    pub late_lists: u64,
    pub rejected_objects: u64,
    pub rejected_lists: u64,
    /// Frames the edge skipped because a newer one arrived.
    pub edge_skipped_frames: u64,
    /// Clouds the vehicles skipped because a newer one was waiting.
    pub vehicle_skipped_clouds: u64,
    /// Maps fused at the bound (some list missing) rather than complete.
    pub fused_at_bound: u64,
    /// K lists per frame whose deadline passed (the denominator of the list loss rate).
    pub lists_expected: u64,
    /// Of those, lists not in their frame's global map: late at the fusion bound, never
    /// sent (skipped, dead vehicle), rejected, or their frame never got a map.
    pub lists_late_or_missing: u64,
    pub lists_received: Vec<u64>,
    /// Clouds each vehicle skipped (stale, or too late to make the fusion bound).
    pub skipped_clouds_by_vehicle: Vec<u64>,
    pub stats_ring_overflow: u64,
    /// Lists expected and lost per window of capture time (filled at the end of the run).
    pub lists_by_window: Vec<ListWindow>,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    frame: u64,
    capture_ns: u64,
}

/// How a frame missed its deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum MissKind {
    /// Its map was sent after capture + period.
    Late,
    /// It never got a map.
    Unpublished,
}

/// One deadline miss, kept so the chaos soak can attribute it to a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Miss {
    pub frame: u64,
    pub capture_ns: u64,
    pub kind: MissKind,
}

/// At most this many misses are kept (12 000 frames is 10 minutes at 20 Hz); the rest are
/// only counted, in [`FrameBook::misses_not_kept`].
pub const MISS_LOG_CAP: usize = 100_000;

/// Lists expected and lost per window of capture time, from the first frame: when lists went
/// missing and when they came back (a link that heals, a restarted node).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ListWindow {
    pub start_s: f64,
    pub width_s: f64,
    pub lists_expected: u64,
    pub lists_late_or_missing: u64,
}

/// The first width of the list windows.
pub const LIST_WINDOW_NS: u64 = 5_000_000_000;
/// At most this many windows; when full, neighbours merge and the width doubles, so a run of
/// any length keeps a bounded series.
pub const LIST_WINDOWS_CAP: usize = 1024;

/// [`ListWindow`]s with a width that doubles when the series is full.
#[derive(Debug, Clone, PartialEq)]
struct ListSeries {
    t0_ns: Option<u64>,
    width_ns: u64,
    windows: Vec<ListWindow>,
}

impl ListSeries {
    fn new() -> Self {
        Self {
            t0_ns: None,
            width_ns: LIST_WINDOW_NS,
            windows: Vec::with_capacity(LIST_WINDOWS_CAP),
        }
    }

    fn add(&mut self, capture_ns: u64, expected: u64, lost: u64) {
        let t0 = *self.t0_ns.get_or_insert(capture_ns);
        let mut i = (capture_ns.saturating_sub(t0) / self.width_ns) as usize;
        while i >= LIST_WINDOWS_CAP {
            self.halve();
            i = (capture_ns.saturating_sub(t0) / self.width_ns) as usize;
        }
        while self.windows.len() <= i {
            let n = self.windows.len() as u64;
            self.windows.push(ListWindow {
                start_s: (n * self.width_ns) as f64 / 1e9,
                width_s: self.width_ns as f64 / 1e9,
                ..Default::default()
            });
        }
        let w = &mut self.windows[i];
        w.lists_expected += expected;
        w.lists_late_or_missing += lost;
    }

    /// Neighbours merge in place (no allocation: the series keeps its reserved capacity).
    fn halve(&mut self) {
        self.width_ns *= 2;
        let width_s = self.width_ns as f64 / 1e9;
        let n = self.windows.len().div_ceil(2);
        for j in 0..n {
            let mut w = self.windows[2 * j];
            if let Some(b) = self.windows.get(2 * j + 1) {
                w.lists_expected += b.lists_expected;
                w.lists_late_or_missing += b.lists_late_or_missing;
            }
            w.width_s = width_s;
            self.windows[j] = w;
        }
        self.windows.truncate(n);
    }
}

/// Frames awaiting their map, and the counters of the run.
#[derive(Debug, Clone)]
pub struct FrameBook {
    frame: FrameClock,
    pending: VecDeque<Pending>,
    /// (frame, capture) of the previous tick, for the period jitter.
    last_tick: Option<(u64, u64)>,
    pub counters: RunCounters,
    /// Every deadline miss, in the order seen (up to [`MISS_LOG_CAP`]).
    pub misses: Vec<Miss>,
    pub misses_not_kept: u64,
    lists: ListSeries,
}

impl FrameBook {
    pub fn new(k: usize, frame: FrameClock) -> Self {
        Self {
            frame,
            pending: VecDeque::with_capacity(64),
            last_tick: None,
            counters: RunCounters {
                lists_received: vec![0; k],
                skipped_clouds_by_vehicle: vec![0; k],
                ..Default::default()
            },
            misses: Vec::new(),
            misses_not_kept: 0,
            lists: ListSeries::new(),
        }
    }

    /// The lists per window of capture time so far.
    pub fn list_windows(&self) -> &[ListWindow] {
        &self.lists.windows
    }

    fn log_miss(&mut self, frame: u64, capture_ns: u64, kind: MissKind) {
        if self.misses.len() < MISS_LOG_CAP {
            self.misses.push(Miss {
                frame,
                capture_ns,
                kind,
            });
        } else {
            self.misses_not_kept += 1;
        }
    }

    /// A phase change: the first tick after a pause is not a period sample.
    pub fn on_phase(&mut self) {
        self.last_tick = None;
    }

    /// The world opened a frame; the period jitter when it directly follows the previous one.
    pub fn on_tick(&mut self, h: &FrameHeader) -> Option<u64> {
        let jitter = match self.last_tick {
            Some((f, t)) if h.frame == f + 1 => Some(
                h.capture_ns
                    .saturating_sub(t)
                    .abs_diff(self.frame.period_ns),
            ),
            _ => None,
        };
        self.last_tick = Some((h.frame, h.capture_ns));
        self.pending.push_back(Pending {
            frame: h.frame,
            capture_ns: h.capture_ns,
        });
        jitter
    }

    /// Vehicle `v`'s object list.
    pub fn on_list(&mut self, v: usize, h: &FrameHeader) {
        if let Some(n) = self.counters.lists_received.get_mut(v) {
            *n += 1;
        }
        self.counters.vehicle_skipped_clouds += h.skipped_stale as u64;
        if let Some(n) = self.counters.skipped_clouds_by_vehicle.get_mut(v) {
            *n += h.skipped_stale as u64;
        }
    }

    fn unpublished(&mut self, p: Pending) {
        self.log_miss(p.frame, p.capture_ns, MissKind::Unpublished);
        let c = &mut self.counters;
        c.unpublished_frames += 1;
        c.deadline_misses += 1;
        c.frames += 1;
        // No map: none of the frame's K lists reached one.
        let k = c.lists_received.len() as u64;
        c.lists_expected += k;
        c.lists_late_or_missing += k;
        self.lists.add(p.capture_ns, k, k);
    }

    /// A global map: its frame is resolved (on time or late), and earlier frames still
    /// waiting never get one (the edge never goes back).
    pub fn on_map(&mut self, h: &MapHeader) {
        let mut on_time = None;
        while let Some(p) = self.pending.front().copied() {
            if p.frame < h.frame {
                self.unpublished(p);
                self.pending.pop_front();
            } else {
                if p.frame == h.frame {
                    self.pending.pop_front();
                    on_time = Some(!self.frame.is_deadline_miss(h.capture_ns, h.send_ns));
                }
                break;
            }
        }
        // A map whose tick was not seen (or came out of order) is judged by its own header.
        let late =
            !on_time.unwrap_or_else(|| !self.frame.is_deadline_miss(h.capture_ns, h.send_ns));
        if late {
            self.log_miss(h.frame, h.capture_ns, MissKind::Late);
        }
        let c = &mut self.counters;
        c.frames += 1;
        c.maps_published += 1;
        if late {
            c.late_maps += 1;
            c.deadline_misses += 1;
        }
        let received = h.received_lists as u64;
        let lost = (h.expected_lists as u64).saturating_sub(received);
        c.missing_lists += lost;
        c.lists_expected += h.expected_lists as u64;
        c.lists_late_or_missing += lost;
        c.late_lists += h.late_lists as u64;
        c.rejected_objects += h.rejected_objects as u64;
        c.rejected_lists += h.rejected_lists as u64;
        c.edge_skipped_frames += h.skipped_frames as u64;
        c.fused_at_bound += h.fused_at_bound as u64;
        self.lists.add(h.capture_ns, h.expected_lists as u64, lost);
    }

    /// Frames whose deadline passed two periods before `now_ns` without a map are
    /// unpublished; once the nodes are being stopped (`shutdown_ns` ≠ 0) time stops there.
    pub fn sweep(&mut self, now_ns: u64, shutdown_ns: u64) {
        let horizon = if shutdown_ns != 0 {
            now_ns.min(shutdown_ns)
        } else {
            now_ns
        };
        while let Some(p) = self.pending.front().copied() {
            if horizon > self.frame.deadline_ns(p.capture_ns) + self.frame.period_ns * 2 {
                self.unpublished(p);
                self.pending.pop_front();
            } else {
                break;
            }
        }
    }

    /// The run ended at `stop_ns`: a frame still waiting is a miss only if its deadline
    /// passed a period before (frames in flight at the stop are not).
    pub fn finish(&mut self, stop_ns: u64) {
        while let Some(p) = self.pending.pop_front() {
            if self.frame.deadline_ns(p.capture_ns) + self.frame.period_ns < stop_ns {
                self.unpublished(p);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_transport::clock::{Clock, ManualClock};
    use std::time::Duration;

    const MS: u64 = 1_000_000;

    /// The world's tick for `frame`, captured now.
    fn tick(clock: &ManualClock, frame: u64) -> FrameHeader {
        FrameHeader::new(1, frame, clock.now_ns())
    }

    fn map(frame: u64, capture_ns: u64, send_ns: u64) -> MapHeader {
        MapHeader {
            frame,
            capture_ns,
            send_ns,
            expected_lists: 2,
            received_lists: 2,
            received_mask: 0b11,
            ..Default::default()
        }
    }

    fn book() -> (FrameBook, ManualClock) {
        (
            FrameBook::new(2, FrameClock::new(20.0, 35.0)),
            ManualClock::new(1_000 * MS),
        )
    }

    #[test]
    fn on_time_and_late_maps() {
        let (mut b, clock) = book();
        let t1 = tick(&clock, 1);
        assert_eq!(b.on_tick(&t1), None, "no period before the first tick");
        b.on_map(&map(1, t1.capture_ns, t1.capture_ns + 50 * MS));
        clock.advance(Duration::from_millis(52));
        let t2 = tick(&clock, 2);
        assert_eq!(b.on_tick(&t2), Some(2 * MS), "52 ms after a 50 ms period");
        b.on_map(&map(2, t2.capture_ns, t2.capture_ns + 50 * MS + 1));
        let c = &b.counters;
        assert_eq!((c.frames, c.maps_published), (2, 2));
        assert_eq!(
            (c.late_maps, c.deadline_misses, c.unpublished_frames),
            (1, 1, 0)
        );
        assert_eq!(
            b.misses,
            [Miss {
                frame: 2,
                capture_ns: t2.capture_ns,
                kind: MissKind::Late
            }]
        );
    }

    #[test]
    fn a_frame_that_never_gets_a_map_is_a_miss() {
        let (mut b, clock) = book();
        for f in 1..=3 {
            b.on_tick(&tick(&clock, f));
            clock.advance(Duration::from_millis(50));
        }
        // Frame 3's map arrives: frames 1 and 2 will never get one.
        b.on_map(&map(3, 1_100 * MS, 1_120 * MS));
        let c = &b.counters;
        assert_eq!(
            (c.frames, c.unpublished_frames, c.deadline_misses),
            (3, 2, 2)
        );
        // Frame 4 has no map at all: a miss once its deadline is two periods gone.
        let t4 = tick(&clock, 4);
        b.on_tick(&t4);
        clock.advance(Duration::from_millis(150));
        b.sweep(clock.now_ns(), 0);
        assert_eq!(
            b.counters.unpublished_frames, 2,
            "exactly deadline + 2 periods"
        );
        clock.advance(Duration::from_nanos(1));
        b.sweep(clock.now_ns(), 0);
        assert_eq!(b.counters.unpublished_frames, 3);
        assert_eq!(b.counters.frames, 4);
        // Every miss is kept with its frame and capture time, for the chaos attribution.
        let kept: Vec<(u64, MissKind)> = b.misses.iter().map(|m| (m.frame, m.kind)).collect();
        assert_eq!(kept, [1, 2, 4].map(|f| (f, MissKind::Unpublished)).to_vec());
        assert_eq!(b.misses[2].capture_ns, t4.capture_ns);
        // Lists: frame 3's map had both, the three unpublished frames lost K = 2 each.
        assert_eq!(
            (b.counters.lists_expected, b.counters.lists_late_or_missing),
            (8, 6)
        );
    }

    #[test]
    fn list_windows_show_when_lists_came_back_and_stay_bounded() {
        let mut w = ListSeries::new();
        let s = 1_000_000_000u64;
        // Lists lost in the first 5 s, none after.
        w.add(100 * s, 2, 2);
        w.add(104 * s, 2, 1);
        w.add(106 * s, 2, 0);
        w.add(112 * s, 2, 0);
        let got: Vec<(f64, u64, u64)> = w
            .windows
            .iter()
            .map(|x| (x.start_s, x.lists_expected, x.lists_late_or_missing))
            .collect();
        assert_eq!(got, [(0.0, 4, 3), (5.0, 2, 0), (10.0, 2, 0)]);
        // Far past the cap: the width doubles until it fits, the sums are kept.
        w.add(100 * s + LIST_WINDOW_NS * LIST_WINDOWS_CAP as u64 * 3, 2, 2);
        assert!(w.windows.len() <= LIST_WINDOWS_CAP);
        assert_eq!(w.width_ns, LIST_WINDOW_NS * 4);
        let total: (u64, u64) = w.windows.iter().fold((0, 0), |a, x| {
            (a.0 + x.lists_expected, a.1 + x.lists_late_or_missing)
        });
        assert_eq!(total, (10, 5));
        assert_eq!(w.windows[0].lists_late_or_missing, 3);
    }

    #[test]
    fn out_of_order_maps_and_phase_gaps() {
        let (mut b, clock) = book();
        let t5 = tick(&clock, 5);
        b.on_tick(&t5);
        b.on_map(&map(5, t5.capture_ns, t5.capture_ns + MS));
        // A map of an older frame (never ticked here) is judged by its own times.
        b.on_map(&map(3, 900 * MS, 990 * MS));
        b.on_map(&map(2, 900 * MS, 940 * MS));
        let c = &b.counters;
        assert_eq!((c.frames, c.maps_published, c.late_maps), (3, 3, 1));
        // A pause between frames 5 and 6: the tick after it is no period sample.
        b.on_phase();
        clock.advance(Duration::from_secs(30));
        assert_eq!(b.on_tick(&tick(&clock, 6)), None);
        // A gap in the frame numbers is none either.
        assert_eq!(b.on_tick(&tick(&clock, 8)), None);
    }

    #[test]
    fn header_counters_add_up() {
        let (mut b, _) = book();
        let mut m = map(1, 0, MS);
        m.received_mask = 0b01;
        m.received_lists = 1;
        m.late_lists = 2;
        m.rejected_objects = 3;
        m.rejected_lists = 1;
        m.skipped_frames = 4;
        m.fused_at_bound = 1;
        b.on_map(&m);
        b.on_list(
            1,
            &FrameHeader {
                skipped_stale: 5,
                ..FrameHeader::new(1, 1, 0)
            },
        );
        b.on_list(7, &FrameHeader::new(1, 1, 0));
        let c = &b.counters;
        assert_eq!(c.missing_lists, 1);
        assert_eq!(
            (c.late_lists, c.rejected_objects, c.rejected_lists),
            (2, 3, 1)
        );
        assert_eq!((c.edge_skipped_frames, c.fused_at_bound), (4, 1));
        assert_eq!(
            c.lists_received,
            vec![0, 1],
            "an unknown vehicle is not counted"
        );
        assert_eq!(c.vehicle_skipped_clouds, 5);
        assert_eq!(c.skipped_clouds_by_vehicle, vec![0, 5]);
        assert_eq!((c.lists_expected, c.lists_late_or_missing), (2, 1));
    }

    #[test]
    fn frames_in_flight_at_shutdown_are_not_misses() {
        let (mut b, clock) = book();
        b.on_tick(&tick(&clock, 1)); // deadline + period passes before the stop
        clock.advance(Duration::from_millis(60));
        b.on_tick(&tick(&clock, 2)); // in flight when the nodes are told to stop
        let stop = clock.now_ns() + 45 * MS;
        // The sweep never looks past the shutdown, however late the monitor wakes.
        clock.advance(Duration::from_secs(5));
        b.sweep(clock.now_ns(), stop);
        assert_eq!(b.counters.unpublished_frames, 0);
        b.finish(stop);
        let c = &b.counters;
        assert_eq!(
            (c.frames, c.unpublished_frames, c.deadline_misses),
            (1, 1, 1)
        );
    }
}
