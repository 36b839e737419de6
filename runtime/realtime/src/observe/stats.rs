//! Latency statistics off the real-time path: a real-time loop pushes `Copy` [`Record`]s into a
//! wait-free rtrb ring ([`Recorder::record`] never allocates, locks or blocks); a stats thread
//! drains the ring into one HDR histogram per [`Stage`], a bounded per-frame timeline for the
//! plot ([`Timeline`]) and the end-to-end latency per time window ([`LatencyWindow`]) for the
//! soak. Its memory does not grow with the run: the ring and the timeline are reserved and
//! written once at start (the timeline halves its resolution when full), and a window costs
//! one summary.

use hdrhistogram::Histogram;
use serde::Serialize;
use std::thread::JoinHandle;
use std::time::Duration;

/// A timed stage of a frame (DESIGN.md §1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Stage {
    /// World: casting one vehicle's LiDAR into the loaned sample.
    RayCast,
    /// World send → vehicle receive of a cloud.
    CloudTransit,
    /// Vehicle: detector on one cloud.
    Detector,
    /// Vehicle send → edge receive of an object list.
    ListTransit,
    /// Edge: three-stage fusion of one frame.
    Fusion,
    /// Edge send → subscriber receive of the global map.
    MapPublish,
    /// Capture → global map sent.
    EndToEnd,
    /// |capture-to-capture interval − nominal period|.
    FramePeriodJitter,
}

impl Stage {
    pub const ALL: [Stage; 8] = [
        Stage::RayCast,
        Stage::CloudTransit,
        Stage::Detector,
        Stage::ListTransit,
        Stage::Fusion,
        Stage::MapPublish,
        Stage::EndToEnd,
        Stage::FramePeriodJitter,
    ];

    /// Key in `report.json`.
    pub fn key(self) -> &'static str {
        match self {
            Stage::RayCast => "ray_cast",
            Stage::CloudTransit => "cloud_transit",
            Stage::Detector => "detector",
            Stage::ListTransit => "list_transit",
            Stage::Fusion => "fusion",
            Stage::MapPublish => "map_publish",
            Stage::EndToEnd => "end_to_end",
            Stage::FramePeriodJitter => "frame_period_jitter",
        }
    }
}

/// One measurement: `value_ns` of `stage` for `frame` (captured at `capture_ns`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record {
    pub stage: Stage,
    pub frame: u64,
    pub capture_ns: u64,
    pub value_ns: u64,
}

/// Percentiles of one stage in microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageSummary {
    pub count: u64,
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub mean_us: f64,
}

impl StageSummary {
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        let us = |ns: u64| ns as f64 / 1e3;
        Self {
            count: h.len(),
            p50_us: us(h.value_at_quantile(0.50)),
            p90_us: us(h.value_at_quantile(0.90)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            max_us: us(h.max()),
            mean_us: h.mean() / 1e3,
        }
    }
}

/// Points of a [`Timeline`]: 2¹⁵ per series (768 KB), 27 minutes of frames at 20 Hz before
/// the first halving.
pub const TIMELINE_POINTS: usize = 1 << 15;

/// `(frame, capture_ns, value_ns)` per frame, at most [`TIMELINE_POINTS`]: when full, each pair
/// of neighbours merges into its larger value (a spike stays visible), and from then on each
/// point stands for twice as many frames.
#[derive(Debug, Clone)]
pub struct Timeline {
    points: Vec<(u64, u64, u64)>,
    /// Frames per point.
    stride: u64,
    /// The point being merged from the last `< stride` frames.
    pending: Option<(u64, u64, u64)>,
    pending_n: u64,
}

impl Default for Timeline {
    fn default() -> Self {
        Self::with_capacity(TIMELINE_POINTS)
    }
}

impl Timeline {
    /// A timeline of at most `cap` points (≥ 2), its memory written once so the process's
    /// resident size does not creep up as the run goes on.
    pub fn with_capacity(cap: usize) -> Self {
        let cap = cap.max(2) & !1;
        // Not zeros: `vec![0; n]` (and a zero `resize`) becomes a zeroed allocation whose pages
        // the kernel maps only when first written, so the resident size would grow by 24 B a
        // frame until the timeline filled (~27 minutes at 20 Hz).
        let mut points = vec![(u64::MAX, u64::MAX, u64::MAX); cap];
        points.clear();
        Self {
            points,
            stride: 1,
            pending: None,
            pending_n: 0,
        }
    }

    pub fn push(&mut self, frame: u64, capture_ns: u64, value_ns: u64) {
        let x = (frame, capture_ns, value_ns);
        let merged = match self.pending {
            Some(p) if p.2 >= x.2 => p,
            _ => x,
        };
        self.pending_n += 1;
        if self.pending_n < self.stride {
            self.pending = Some(merged);
            return;
        }
        self.pending = None;
        self.pending_n = 0;
        if self.points.len() == self.points.capacity() {
            let half = self.points.len() / 2;
            for i in 0..half {
                let (a, b) = (self.points[2 * i], self.points[2 * i + 1]);
                self.points[i] = if a.2 >= b.2 { a } else { b };
            }
            self.points.truncate(half);
            self.stride *= 2;
        }
        self.points.push(merged);
    }

    /// The points, oldest first (the newest `< stride` frames are not in yet).
    pub fn points(&self) -> &[(u64, u64, u64)] {
        &self.points
    }

    /// Frames per point (1 until the timeline first filled).
    pub fn stride(&self) -> u64 {
        self.stride
    }
}

/// End-to-end latency of the maps published in one time window (by capture time, from the
/// first map's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencyWindow {
    pub start_s: f64,
    pub maps: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

/// [`LatencyWindow`]s, built as the records arrive with one histogram reused.
#[derive(Debug, Clone)]
pub struct Windows {
    width_ns: u64,
    t0_ns: Option<u64>,
    current: u64,
    hist: Histogram<u64>,
    pub done: Vec<LatencyWindow>,
}

impl Windows {
    pub fn new(width: Duration) -> Self {
        Self {
            width_ns: (width.as_nanos() as u64).max(1),
            t0_ns: None,
            current: 0,
            hist: new_histogram(),
            done: Vec::new(),
        }
    }

    pub fn add(&mut self, capture_ns: u64, value_ns: u64) {
        let t0 = *self.t0_ns.get_or_insert(capture_ns);
        let w = capture_ns.saturating_sub(t0) / self.width_ns;
        if w != self.current {
            self.close();
            self.current = w;
        }
        self.hist.saturating_record(value_ns.max(1));
    }

    fn close(&mut self) {
        if self.hist.is_empty() {
            return;
        }
        let h = &self.hist;
        self.done.push(LatencyWindow {
            start_s: (self.current * self.width_ns) as f64 / 1e9,
            maps: h.len(),
            p50_us: h.value_at_quantile(0.5) as f64 / 1e3,
            p99_us: h.value_at_quantile(0.99) as f64 / 1e3,
            max_us: h.max() as f64 / 1e3,
        });
        self.hist.reset();
    }

    /// Every window, the open one included.
    pub fn finish(mut self) -> Vec<LatencyWindow> {
        self.close();
        self.done
    }
}

/// Histograms of every stage, the per-frame timelines of end-to-end latency and jitter, and
/// the end-to-end latency per window.
#[derive(Debug, Clone)]
pub struct Histograms {
    pub stages: Vec<(Stage, Histogram<u64>)>,
    /// Per published map: end-to-end latency.
    pub end_to_end: Timeline,
    /// Per frame tick: jitter.
    pub jitter: Timeline,
    pub end_to_end_windows: Windows,
}

fn new_histogram() -> Histogram<u64> {
    // 1 ns … 1 h at 3 significant digits (0.1 % resolution).
    Histogram::new_with_bounds(1, 3_600_000_000_000, 3).expect("static bounds are valid")
}

/// Latency windows of a run that does not ask for others.
pub const DEFAULT_WINDOW: Duration = Duration::from_secs(60);

impl Default for Histograms {
    fn default() -> Self {
        Self::new(DEFAULT_WINDOW)
    }
}

impl Histograms {
    pub fn new(window: Duration) -> Self {
        Self {
            stages: Stage::ALL.iter().map(|s| (*s, new_histogram())).collect(),
            end_to_end: Timeline::default(),
            jitter: Timeline::default(),
            end_to_end_windows: Windows::new(window),
        }
    }
}

impl Histograms {
    pub fn add(&mut self, r: &Record) {
        let h = &mut self.stages[r.stage as usize].1;
        // Saturate instead of failing: a value beyond an hour is a broken clock, not a latency.
        h.saturating_record(r.value_ns.max(1));
        match r.stage {
            Stage::EndToEnd => {
                self.end_to_end.push(r.frame, r.capture_ns, r.value_ns);
                self.end_to_end_windows.add(r.capture_ns, r.value_ns);
            }
            Stage::FramePeriodJitter => self.jitter.push(r.frame, r.capture_ns, r.value_ns),
            _ => {}
        }
    }

    pub fn get(&self, s: Stage) -> &Histogram<u64> {
        &self.stages[s as usize].1
    }

    pub fn summary(&self, s: Stage) -> StageSummary {
        StageSummary::of(self.get(s))
    }
}

/// Producer end, owned by a real-time loop.
pub struct Recorder {
    producer: rtrb::Producer<Record>,
    /// Records lost because the ring was full (the stats thread fell behind).
    pub overflowed: u64,
}

impl Recorder {
    /// Wait-free; never allocates. A full ring drops the record and counts it.
    #[inline]
    pub fn record(&mut self, stage: Stage, frame: u64, capture_ns: u64, value_ns: u64) {
        let r = Record {
            stage,
            frame,
            capture_ns,
            value_ns,
        };
        if self.producer.push(r).is_err() {
            self.overflowed += 1;
        }
    }
}

/// The stats thread; [`StatsThread::finish`] returns its histograms once the recorder is gone.
pub struct StatsThread {
    handle: JoinHandle<Histograms>,
}

impl StatsThread {
    /// A ring of `capacity` records and the thread that drains it into the histograms, with
    /// end-to-end latency windows `window` wide.
    pub fn spawn(capacity: usize, window: Duration) -> (Recorder, StatsThread) {
        let (mut producer, mut consumer) = rtrb::RingBuffer::<Record>::new(capacity.max(16));
        // Every slot written once now: the ring's pages are mapped before the run rather than
        // faulted in by the real-time loop (and the resident size creeping up) until it first
        // wraps.
        let filler = Record {
            stage: Stage::RayCast,
            frame: u64::MAX,
            capture_ns: u64::MAX,
            value_ns: u64::MAX,
        };
        while producer.push(filler).is_ok() {}
        while consumer.pop().is_ok() {}
        let handle = std::thread::Builder::new()
            .name("invs-stats".into())
            .spawn(move || {
                let mut h = Histograms::new(window);
                loop {
                    let mut got = 0usize;
                    while let Ok(r) = consumer.pop() {
                        h.add(&r);
                        got += 1;
                    }
                    if got == 0 {
                        if consumer.is_abandoned() && consumer.is_empty() {
                            break;
                        }
                        // A real pause, whatever the clock: it only yields the CPU.
                        std::thread::sleep(Duration::from_millis(2));
                    }
                }
                h
            })
            .expect("spawning the stats thread");
        (
            Recorder {
                producer,
                overflowed: 0,
            },
            StatsThread { handle },
        )
    }

    /// Waits for the recorder to be dropped and the ring drained.
    pub fn finish(self) -> Histograms {
        self.handle.join().unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_reach_the_histograms() {
        let (mut rec, th) = StatsThread::spawn(1024, Duration::from_micros(1));
        for i in 1..=100u64 {
            rec.record(Stage::Fusion, i, i * 50, i * 1_000);
            rec.record(Stage::EndToEnd, i, i * 50, 10_000);
        }
        drop(rec);
        let h = th.finish();
        let s = h.summary(Stage::Fusion);
        assert_eq!(s.count, 100);
        assert!((s.p50_us - 50.0).abs() < 0.1, "{s:?}");
        assert!((s.max_us - 100.0).abs() < 0.1, "{s:?}");
        assert_eq!(h.end_to_end.points().len(), 100);
        // Captures 50 ns apart from 50 ns on: five 1 µs windows of 20 maps each.
        let w = h.end_to_end_windows.clone().finish();
        assert_eq!(w.iter().map(|w| w.maps).collect::<Vec<_>>(), vec![20; 5]);
        assert_eq!(w[1].start_s, 1e-6);
        assert_eq!(h.summary(Stage::RayCast).count, 0);
    }

    #[test]
    fn a_full_timeline_halves_and_keeps_the_spikes() {
        let mut t = Timeline::with_capacity(8);
        for f in 0..8u64 {
            t.push(f, f * 10, 100 + f);
        }
        assert_eq!((t.points().len(), t.stride()), (8, 1));
        // The 9th point halves the 8: pairs merge into their larger value.
        t.push(8, 80, 5_000);
        assert_eq!(t.stride(), 2);
        let vals: Vec<u64> = t.points().iter().map(|p| p.2).collect();
        assert_eq!(vals, vec![101, 103, 105, 107, 5_000]);
        // From now on two frames make one point, the larger one.
        t.push(9, 90, 1);
        t.push(10, 100, 7);
        assert_eq!(t.points().last(), Some(&(10, 100, 7)));
        for f in 11..1000 {
            t.push(f, f * 10, 1);
        }
        assert!(t.points().len() <= 8 && t.points.capacity() == 8);
        assert!(
            t.points().iter().any(|p| p.2 == 5_000),
            "the spike survives"
        );
    }

    /// Of the pages holding `bytes` from `ptr`, the fraction the process has resident.
    fn resident_fraction(ptr: *const u8, bytes: usize) -> f64 {
        // SAFETY: sysconf has no preconditions.
        let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) } as usize;
        let start = ptr as usize & !(page - 1);
        let len = ptr as usize + bytes - start;
        let mut vec = vec![0u8; len.div_ceil(page)];
        // SAFETY: `start..start + len` lies in one live allocation (page-aligned down), and
        // `vec` has one byte per page of it.
        let rc = unsafe { libc::mincore(start as *mut libc::c_void, len, vec.as_mut_ptr()) };
        assert_eq!(rc, 0, "mincore: {}", std::io::Error::last_os_error());
        vec.iter().filter(|b| *b & 1 == 1).count() as f64 / vec.len() as f64
    }

    #[test]
    fn a_new_timeline_is_resident_before_its_first_point() {
        // Large enough for its own pages (an mmap, not the heap's already-touched ones).
        let t = Timeline::with_capacity(1 << 16);
        let bytes = t.points.capacity() * std::mem::size_of::<(u64, u64, u64)>();
        let f = resident_fraction(t.points.as_ptr().cast(), bytes);
        assert!(f > 0.99, "only {:.0} % of the timeline resident", 100.0 * f);
    }

    #[test]
    fn a_full_ring_counts_instead_of_blocking() {
        let (producer, _consumer) = rtrb::RingBuffer::<Record>::new(4);
        let mut rec = Recorder {
            producer,
            overflowed: 0,
        };
        for i in 0..10 {
            rec.record(Stage::Detector, i, 0, 1);
        }
        assert_eq!(rec.overflowed, 6);
    }
}
