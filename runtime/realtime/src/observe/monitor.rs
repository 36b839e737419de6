//! The run's observer (a thread of the orchestrator): subscribes to every service, turns the
//! timestamps in the headers into per-stage latencies (recorded through the rtrb ring into the
//! stats thread), counts deadline misses and losses, and keeps what the live AP needs.
//!
//! Stage latencies come from the headers, so they are measured by the process that saw them:
//! ray cast and detector by their own nodes, cloud transit by the vehicle, list transit and
//! fusion by the edge, map publish by this subscriber, end-to-end as map send − capture.

use crate::observe::stats::{Histograms, Recorder, Stage, StatsThread};
use iceoryx2::prelude::*;
use invs_learner::convert::{detection_from_map, detection_from_msg, pose_from_msg};
use invs_msgs::{FL_DONE, FL_ROUND_CLOSED, FlStatus, MAX_VEHICLES, PHASE_FL_PAUSE, PHASE_TEST};
use invs_transport::clock::{Clock, FrameClock};
use invs_transport::{self as transport, Accept, Domain, TransportError, WaitSetContext};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

pub use crate::observe::accounting::{FrameBook, ListWindow, Miss, MissKind, RunCounters};

/// Index of the edge in [`Liveness::death_ns`].
pub const EDGE_SLOT: usize = MAX_VEHICLES;

/// One slot per vehicle (up to [`MAX_VEHICLES`]) and the edge's, all 0.
fn vehicle_slots() -> Box<[AtomicU64]> {
    (0..=MAX_VEHICLES).map(|_| AtomicU64::new(0)).collect()
}

/// Shared between the supervisor (writes) and the monitor (reads), lock-free.
#[derive(Debug)]
pub struct Liveness {
    /// When vehicle k (or the edge at [`EDGE_SLOT`]) was seen dead and is awaited back; 0 = none.
    pub death_ns: Box<[AtomicU64]>,
    /// When the world died (frames are not expected until it is back); 0 = alive.
    pub world_down_ns: AtomicU64,
    pub frames: AtomicU64,
    pub maps: AtomicU64,
    pub misses: AtomicU64,
    pub last_frame: AtomicU64,
    /// Capture time of `last_frame` (the chaos rogue aims at the next frame).
    pub last_capture_ns: AtomicU64,
    pub last_e2e_us: AtomicU64,
    /// When the orchestrator began stopping the nodes; frames in flight then are not misses.
    pub shutdown_ns: AtomicU64,
    /// FL rounds closed so far.
    pub fl_rounds_closed: AtomicU64,
    /// The world is paused for the FL rounds.
    pub fl_paused: AtomicBool,
    /// Send time of the newest list of vehicle k (the edge's newest map at [`EDGE_SLOT`]) the
    /// monitor accepted: the chaos soak's "the node is back".
    pub output_ns: Box<[AtomicU64]>,
    /// The edge's rejection and late counters so far (from the map headers).
    pub rejected_lists: AtomicU64,
    pub rejected_objects: AtomicU64,
    pub late_lists: AtomicU64,
    pub stop: AtomicBool,
}

impl Default for Liveness {
    fn default() -> Self {
        Self {
            death_ns: vehicle_slots(),
            world_down_ns: AtomicU64::new(0),
            frames: AtomicU64::new(0),
            maps: AtomicU64::new(0),
            misses: AtomicU64::new(0),
            last_frame: AtomicU64::new(0),
            last_capture_ns: AtomicU64::new(0),
            last_e2e_us: AtomicU64::new(0),
            shutdown_ns: AtomicU64::new(0),
            fl_rounds_closed: AtomicU64::new(0),
            fl_paused: AtomicBool::new(false),
            output_ns: vehicle_slots(),
            rejected_lists: AtomicU64::new(0),
            rejected_objects: AtomicU64::new(0),
            late_lists: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        }
    }
}

/// A node that came back after a death: how long from death to its first output.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Recovery {
    pub node: String,
    pub recovered_ms: f64,
}

pub use crate::observe::live_ap::{EvalData, LiveAp};

/// What the monitor saw of the learning phases.
#[derive(Debug, Default, Clone)]
pub struct FlObserved {
    /// Every closed round, in order.
    pub rounds: Vec<FlStatus>,
    pub done: Option<FlStatus>,
    /// When the world paused its clock / resumed it (CLOCK_MONOTONIC ns).
    pub paused_ns: Option<u64>,
    pub resumed_ns: Option<u64>,
    /// Object lists per (test phase?, model version).
    pub lists_by_version: BTreeMap<(bool, u32), u64>,
}

/// Everything the monitor saw.
#[derive(Debug)]
pub struct MonitorResult {
    pub histograms: Histograms,
    pub counters: RunCounters,
    pub recoveries: Vec<Recovery>,
    pub eval: EvalData,
    pub fl: FlObserved,
    /// Every deadline miss with its frame's capture time (up to [`accounting::MISS_LOG_CAP`]).
    pub misses: Vec<Miss>,
    pub misses_not_kept: u64,
}

#[derive(Debug, Clone)]
pub struct MonitorOptions {
    pub k: usize,
    /// The vehicles read clouds (false for noise-model vehicles: no cloud services exist).
    pub clouds: bool,
    pub frame: FrameClock,
    /// The clock the nodes and the supervisor stamp their times with.
    pub clock: Arc<dyn Clock>,
    pub run_id: u64,
    /// Keep truth, maps and lists for the live AP.
    pub evaluate: bool,
    /// How the live AP makes and scores each vehicle's map (the scenario's rule).
    pub map_rule: invs_eval::MapRule,
    pub stats_ring: usize,
    /// Width of the end-to-end latency windows (the soak's latency over time).
    pub latency_window: std::time::Duration,
    /// Scenario frames from here on are the test phase (`[learning] train_frames_end`).
    pub train_frames_end: u32,
}

/// Starts the monitor thread; it runs until `live.stop` is set. Returns once its services are
/// open (so the first frame is not missed).
pub fn spawn(
    domain: Domain,
    opts: MonitorOptions,
    live: Arc<Liveness>,
) -> anyhow::Result<std::thread::JoinHandle<anyhow::Result<MonitorResult>>> {
    let (ready_tx, ready_rx) = crossbeam::channel::bounded::<Result<(), String>>(1);
    let h = std::thread::Builder::new()
        .name("invs-monitor".into())
        .spawn(move || monitor_thread(domain, opts, live, ready_tx))?;
    match ready_rx.recv() {
        Ok(Ok(())) => Ok(h),
        Ok(Err(e)) => {
            let _ = h.join();
            anyhow::bail!("{e}")
        }
        Err(_) => match h.join() {
            Ok(Err(e)) => Err(e),
            _ => anyhow::bail!("the monitor thread ended before it was ready"),
        },
    }
}

/// Every service the monitor reads.
struct MonitorPorts {
    tick: transport::TickInlet,
    truth: transport::TruthInlet,
    map: transport::MapInlet,
    phase: transport::PhaseInlet,
    fl_status: transport::FlStatusInlet,
    clouds: Vec<transport::PointsInlet>,
    lists: Vec<transport::ObjectsInlet>,
}

impl MonitorPorts {
    fn open(
        node: &Node<transport::IpcService>,
        k: usize,
        with_clouds: bool,
    ) -> Result<Self, TransportError> {
        let mut clouds = Vec::new();
        let mut lists = Vec::new();
        for v in 0..k as u32 {
            if with_clouds {
                clouds.push(transport::points_inlet(node, v)?);
            }
            lists.push(transport::objects_inlet(node, v)?);
        }
        Ok(Self {
            tick: transport::tick_inlet(node)?,
            truth: transport::truth_inlet(node)?,
            map: transport::map_inlet(node)?,
            phase: transport::phase_inlet(node)?,
            fl_status: transport::fl_status_inlet(node)?,
            clouds,
            lists,
        })
    }

    /// The ports that wake the monitor. Not the K clouds and K lists: everything the monitor
    /// takes from them is stamped in their headers, so reading them at the next tick or map
    /// (at least twice a frame; each buffer holds 2 frames) loses nothing, while waking for
    /// each of them cost the monitor 2K + 5 wake-ups a frame, each reading every port, on the
    /// cores the detectors need before the bound (the orchestrator at K = 10: 4.6 → 3.8 ms of
    /// CPU per frame without them, BENCHMARKS.md).
    fn wakers(&self) -> [&iceoryx2::port::listener::Listener<transport::IpcService>; 5] {
        [
            self.tick.listener(),
            self.truth.listener(),
            self.map.listener(),
            self.phase.listener(),
            self.fl_status.listener(),
        ]
    }
}

fn monitor_thread(
    domain: Domain,
    opts: MonitorOptions,
    live: Arc<Liveness>,
    ready: crossbeam::channel::Sender<Result<(), String>>,
) -> anyhow::Result<MonitorResult> {
    let opened = domain.node("monitor", false).and_then(|node| {
        let ports = MonitorPorts::open(&node, opts.k, opts.clouds)?;
        Ok((node, ports))
    });
    let (_node, ports) = match opened {
        Ok(x) => x,
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return Err(e.into());
        }
    };
    let ws = transport::waitset(false)?;
    let mut guards = Vec::new();
    for l in ports.wakers() {
        guards.push(
            ws.attach_notification(l)
                .or_ws("cannot attach a monitor listener")?,
        );
    }
    let _ = ready.send(Ok(()));

    let (rec, stats) = StatsThread::spawn(opts.stats_ring, opts.latency_window);
    let mut m = Monitor {
        accept: Accept::run(opts.run_id),
        book: FrameBook::new(opts.k, opts.frame),
        rec,
        recoveries: Vec::new(),
        eval: EvalData::new(opts.k, opts.map_rule),
        fl: FlObserved::default(),
        opts: &opts,
        live: &live,
    };
    while !live.stop.load(Ordering::Relaxed) {
        ws.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(100),
        )
        .or_ws("monitor WaitSet failed")?;
        let now = opts.clock.now_ns();
        // Before the ticks: the first tick after a pause must not count as period jitter.
        m.phases(&ports.phase);
        m.fl_status(&ports.fl_status);
        m.ticks(&ports.tick);
        m.truth(&ports.truth);
        m.clouds(&ports.clouds);
        m.lists(&ports.lists);
        m.maps(&ports.map);
        m.book.sweep(now, live.shutdown_ns.load(Ordering::Relaxed));
        let c = &m.book.counters;
        live.frames.store(c.frames, Ordering::Relaxed);
        live.maps.store(c.maps_published, Ordering::Relaxed);
        live.misses.store(c.deadline_misses, Ordering::Relaxed);
        live.rejected_lists
            .store(c.rejected_lists, Ordering::Relaxed);
        live.rejected_objects
            .store(c.rejected_objects, Ordering::Relaxed);
        live.late_lists.store(c.late_lists, Ordering::Relaxed);
    }
    // Frames still pending at stop: a miss only if their deadline passed a period before the
    // nodes were told to stop.
    let shutdown = live.shutdown_ns.load(Ordering::Relaxed);
    let stop_ns = if shutdown != 0 {
        shutdown
    } else {
        opts.clock.now_ns()
    };
    let Monitor {
        mut book,
        rec,
        recoveries,
        eval,
        fl,
        ..
    } = m;
    book.finish(stop_ns);
    book.counters.stats_ring_overflow = rec.overflowed;
    book.counters.lists_by_window = book.list_windows().to_vec();
    drop(rec);
    let histograms = stats.finish();
    Ok(MonitorResult {
        histograms,
        counters: book.counters,
        recoveries,
        eval,
        fl,
        misses: book.misses,
        misses_not_kept: book.misses_not_kept,
    })
}

/// The monitor's state: the deadline book (the core), stage records, recoveries, the live
/// AP material and the learning phases seen.
struct Monitor<'a> {
    opts: &'a MonitorOptions,
    live: &'a Liveness,
    accept: Accept,
    book: FrameBook,
    rec: Recorder,
    recoveries: Vec<Recovery>,
    eval: EvalData,
    fl: FlObserved,
}

impl Monitor<'_> {
    fn phases(&mut self, inlet: &transport::PhaseInlet) {
        let accept = self.accept;
        let _ = inlet.for_each(|s| {
            let p = s.payload();
            if !accept.admits(p) {
                return;
            }
            match p.phase {
                PHASE_FL_PAUSE => {
                    self.fl.paused_ns = Some(p.send_ns);
                    self.live.fl_paused.store(true, Ordering::Relaxed);
                }
                PHASE_TEST => {
                    self.fl.resumed_ns = Some(p.send_ns);
                    self.live.fl_paused.store(false, Ordering::Relaxed);
                }
                _ => {}
            }
            self.book.on_phase();
        });
    }

    fn fl_status(&mut self, inlet: &transport::FlStatusInlet) {
        let accept = self.accept;
        let _ = inlet.for_each(|s| {
            let m = *s.payload();
            if !accept.admits(&m) {
                return;
            }
            match m.state {
                FL_ROUND_CLOSED => {
                    // A restarted edge runs the phase anew: its rounds replace the old ones.
                    self.fl.rounds.retain(|r| r.round < m.round);
                    self.fl.rounds.push(m);
                    self.live
                        .fl_rounds_closed
                        .store(self.fl.rounds.len() as u64, Ordering::Relaxed);
                }
                FL_DONE => self.fl.done = Some(m),
                _ => {}
            }
        });
    }

    fn ticks(&mut self, inlet: &transport::TickInlet) {
        let accept = self.accept;
        let _ = inlet.for_each_accepted(&accept, |s| {
            let h = s.user_header();
            if let Some(jitter) = self.book.on_tick(h) {
                self.rec
                    .record(Stage::FramePeriodJitter, h.frame, h.capture_ns, jitter);
            }
            self.live
                .last_capture_ns
                .store(h.capture_ns, Ordering::Relaxed);
            self.live.last_frame.store(h.frame, Ordering::Relaxed);
        });
    }

    fn truth(&mut self, inlet: &transport::TruthInlet) {
        let accept = self.accept;
        let evaluate = self.opts.evaluate;
        let eval = &mut self.eval;
        let _ = inlet.for_each_accepted(&accept, |s| {
            let h = s.user_header();
            if !evaluate {
                return;
            }
            let n = (s.payload().count as usize).min(s.payload().objects.len());
            eval.set_truth(h.frame, h.scenario_frame, &s.payload().objects[..n]);
        });
    }

    fn clouds(&mut self, clouds: &[transport::PointsInlet]) {
        let accept = self.accept;
        for cl in clouds {
            let _ = cl.for_each_accepted(&accept, |s| {
                let h = s.user_header();
                self.rec
                    .record(Stage::RayCast, h.frame, h.capture_ns, h.proc_ns);
            });
        }
    }

    fn lists(&mut self, lists: &[transport::ObjectsInlet]) {
        let accept = self.accept;
        for (v, l) in lists.iter().enumerate() {
            let _ = l.for_each_accepted(&accept, |s| {
                let h = s.user_header();
                self.book.on_list(v, h);
                self.live.output_ns[v].fetch_max(h.send_ns, Ordering::Relaxed);
                *self
                    .fl
                    .lists_by_version
                    .entry((
                        h.scenario_frame >= self.opts.train_frames_end,
                        h.model_version,
                    ))
                    .or_default() += 1;
                let rec = &mut self.rec;
                rec.record(
                    Stage::CloudTransit,
                    h.frame,
                    h.capture_ns,
                    h.upstream_transit_ns,
                );
                rec.record(Stage::Detector, h.frame, h.capture_ns, h.proc_ns);
                self.recovered(v, || format!("vehicle_{v}"), h.send_ns);
                if self.opts.evaluate {
                    let n = (h.count as usize).min(s.payload().objects.len());
                    let dets = s.payload().objects[..n]
                        .iter()
                        .map(detection_from_msg)
                        .collect();
                    let pose = pose_from_msg(&h.world_from_vehicle);
                    self.eval.set_list(h.frame, v, pose, h.model_version, dets);
                }
            });
        }
    }

    /// A node awaited back since its death (`slot` of [`Liveness::death_ns`]) sent at
    /// `send_ns`; its name is made only then.
    fn recovered(&mut self, slot: usize, node: impl FnOnce() -> String, send_ns: u64) {
        let died = self.live.death_ns[slot].load(Ordering::Relaxed);
        if died != 0 && send_ns > died {
            self.live.death_ns[slot].store(0, Ordering::Relaxed);
            self.recoveries.push(Recovery {
                node: node(),
                recovered_ms: (send_ns - died) as f64 / 1e6,
            });
        }
    }

    fn maps(&mut self, inlet: &transport::MapInlet) {
        let (accept, k) = (self.accept, self.opts.k);
        let _ = inlet.for_each(|s| {
            let recv = self.opts.clock.now_ns();
            let h = *s.user_header();
            if !accept.admits(&h) {
                return;
            }
            self.book.on_map(&h);
            self.live.output_ns[EDGE_SLOT].fetch_max(h.send_ns, Ordering::Relaxed);
            let rec = &mut self.rec;
            for v in 0..k.min(MAX_VEHICLES) {
                if h.received.contains(v) {
                    rec.record(
                        Stage::ListTransit,
                        h.frame,
                        h.capture_ns,
                        h.list_transit_ns[v],
                    );
                }
            }
            rec.record(Stage::Fusion, h.frame, h.capture_ns, h.fusion_ns);
            rec.record(
                Stage::MapPublish,
                h.frame,
                h.capture_ns,
                recv.saturating_sub(h.send_ns),
            );
            let e2e = h.send_ns.saturating_sub(h.capture_ns);
            rec.record(Stage::EndToEnd, h.frame, h.capture_ns, e2e);
            self.live.last_e2e_us.store(e2e / 1000, Ordering::Relaxed);
            self.recovered(EDGE_SLOT, || "edge".into(), h.send_ns);
            if self.opts.evaluate {
                let n = (s.payload().count as usize).min(s.payload().objects.len());
                let map = s.payload().objects[..n]
                    .iter()
                    .map(detection_from_map)
                    .collect();
                self.eval
                    .set_map(h.frame, h.scenario_frame, h.received_mask, map);
            }
        });
    }
}
