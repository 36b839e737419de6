//! Latency statistics off the real-time path: a real-time loop pushes `Copy` [`Record`]s into a
//! wait-free rtrb ring ([`Recorder::record`] never allocates, locks or blocks); a stats thread
//! drains the ring into one HDR histogram per [`Stage`] and keeps the per-frame timeline that the
//! plot and the soak windows use.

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

/// Histograms of every stage plus the per-frame timeline of end-to-end latency and jitter.
#[derive(Debug, Clone)]
pub struct Histograms {
    pub stages: Vec<(Stage, Histogram<u64>)>,
    /// `(frame, capture_ns, end_to_end_ns)` per published map.
    pub end_to_end: Vec<(u64, u64, u64)>,
    /// `(frame, capture_ns, jitter_ns)` per frame tick.
    pub jitter: Vec<(u64, u64, u64)>,
}

fn new_histogram() -> Histogram<u64> {
    // 1 ns … 1 h at 3 significant digits (0.1 % resolution).
    Histogram::new_with_bounds(1, 3_600_000_000_000, 3).expect("static bounds are valid")
}

impl Default for Histograms {
    fn default() -> Self {
        Self {
            stages: Stage::ALL.iter().map(|s| (*s, new_histogram())).collect(),
            end_to_end: Vec::new(),
            jitter: Vec::new(),
        }
    }
}

impl Histograms {
    pub fn add(&mut self, r: &Record) {
        let h = &mut self.stages[r.stage as usize].1;
        // Saturate instead of failing: a value beyond an hour is a broken clock, not a latency.
        h.saturating_record(r.value_ns.max(1));
        match r.stage {
            Stage::EndToEnd => self.end_to_end.push((r.frame, r.capture_ns, r.value_ns)),
            Stage::FramePeriodJitter => self.jitter.push((r.frame, r.capture_ns, r.value_ns)),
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
    /// A ring of `capacity` records and the thread that drains it into the histograms.
    pub fn spawn(capacity: usize) -> (Recorder, StatsThread) {
        let (producer, mut consumer) = rtrb::RingBuffer::<Record>::new(capacity.max(16));
        let handle = std::thread::Builder::new()
            .name("invs-stats".into())
            .spawn(move || {
                let mut h = Histograms::default();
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
        let (mut rec, th) = StatsThread::spawn(1024);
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
        assert_eq!(h.end_to_end.len(), 100);
        assert_eq!(h.summary(Stage::RayCast).count, 0);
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
