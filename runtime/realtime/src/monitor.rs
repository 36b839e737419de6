//! The run's observer (a thread of the orchestrator): subscribes to every service, turns the
//! timestamps in the headers into per-stage latencies (recorded through the rtrb ring into the
//! stats thread), counts deadline misses and losses, and keeps what the live AP needs.
//!
//! Stage latencies come from the headers, so they are measured by the process that saw them:
//! ray cast and detector by their own nodes, cloud transit by the vehicle, list transit and
//! fusion by the edge, map publish by this subscriber, end-to-end as map send − capture.

use crate::clock::{FrameClock, mono_now_ns};
use crate::nodes::{detection_from_map, detection_from_msg, pose_from_msg};
use crate::stats::{Histograms, Stage, StatsThread};
use crate::transport::{self, Domain, TransportError};
use iceoryx2::prelude::*;
use invs_msgs::{
    FL_DONE, FL_ROUND_CLOSED, FlStatus, LAYOUT_HASH, MAX_VEHICLES, PHASE_FL_PAUSE, PHASE_TEST,
};
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

/// Index of the edge in [`Liveness::death_ns`].
pub const EDGE_SLOT: usize = MAX_VEHICLES;

/// Shared between the supervisor (writes) and the monitor (reads), lock-free.
#[derive(Debug, Default)]
pub struct Liveness {
    /// When vehicle k (or the edge at [`EDGE_SLOT`]) was seen dead and is awaited back; 0 = none.
    pub death_ns: [AtomicU64; MAX_VEHICLES + 1],
    /// When the world died (frames are not expected until it is back); 0 = alive.
    pub world_down_ns: AtomicU64,
    pub frames: AtomicU64,
    pub maps: AtomicU64,
    pub misses: AtomicU64,
    pub last_frame: AtomicU64,
    pub last_e2e_us: AtomicU64,
    /// When the orchestrator began stopping the nodes; frames in flight then are not misses.
    pub shutdown_ns: AtomicU64,
    /// FL rounds closed so far.
    pub fl_rounds_closed: AtomicU64,
    /// The world is paused for the FL rounds.
    pub fl_paused: AtomicBool,
    pub stop: AtomicBool,
}

/// A node that came back after a death: how long from death to its first output.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Recovery {
    pub node: String,
    pub recovered_ms: f64,
}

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
    pub lists_received: Vec<u64>,
    pub stats_ring_overflow: u64,
}

pub use crate::live_ap::{EvalData, LiveAp};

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
}

#[derive(Debug, Clone)]
pub struct MonitorOptions {
    pub k: usize,
    pub clock: FrameClock,
    pub run_id: u64,
    /// Keep truth, maps and lists for the live AP.
    pub evaluate: bool,
    /// How the live AP makes and scores each vehicle's map (the scenario's rule).
    pub map_rule: invs_eval::MapRule,
    pub stats_ring: usize,
    /// Scenario frames from here on are the test phase (`[learning] train_frames_end`).
    pub train_frames_end: u32,
}

/// Starts the monitor thread; it runs until `live.stop` is set. Returns once its services are
/// open (so the first frame is not missed).
pub fn spawn(
    domain: Domain,
    opts: MonitorOptions,
    live: Arc<Liveness>,
    live_stats: Option<(Duration, crossbeam::channel::Sender<Histograms>)>,
) -> anyhow::Result<std::thread::JoinHandle<anyhow::Result<MonitorResult>>> {
    let (ready_tx, ready_rx) = crossbeam::channel::bounded::<Result<(), String>>(1);
    let h = std::thread::Builder::new()
        .name("invs-monitor".into())
        .spawn(move || monitor_thread(domain, opts, live, live_stats, ready_tx))?;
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

struct Pending {
    frame: u64,
    capture_ns: u64,
}

fn monitor_thread(
    domain: Domain,
    opts: MonitorOptions,
    live: Arc<Liveness>,
    live_stats: Option<(Duration, crossbeam::channel::Sender<Histograms>)>,
    ready: crossbeam::channel::Sender<Result<(), String>>,
) -> anyhow::Result<MonitorResult> {
    let k = opts.k;
    let open = || -> Result<_, TransportError> {
        let node = domain.node("monitor", false)?;
        let tick = transport::tick_inlet(&node)?;
        let truth = transport::truth_inlet(&node)?;
        let map = transport::map_inlet(&node)?;
        let phase = transport::phase_inlet(&node)?;
        let fl = transport::fl_status_inlet(&node)?;
        let mut clouds = Vec::new();
        let mut lists = Vec::new();
        for v in 0..k as u32 {
            clouds.push(transport::points_inlet(&node, v)?);
            lists.push(transport::objects_inlet(&node, v)?);
        }
        Ok((node, tick, truth, map, clouds, lists, phase, fl))
    };
    let (_node, tick, truth, map, clouds, lists, phase, fl_status) = match open() {
        Ok(x) => x,
        Err(e) => {
            let _ = ready.send(Err(e.to_string()));
            return Err(e.into());
        }
    };
    let ws = WaitSetBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<transport::S>()
        .map_err(|e| anyhow::anyhow!("cannot create the monitor WaitSet: {e:?}"))?;
    let mut guards = Vec::new();
    for l in [
        &tick.listener,
        &truth.listener,
        &map.listener,
        &phase.listener,
        &fl_status.listener,
    ]
    .into_iter()
    .chain(clouds.iter().map(|c| &c.listener))
    .chain(lists.iter().map(|c| &c.listener))
    {
        guards.push(
            ws.attach_notification(l)
                .map_err(|e| anyhow::anyhow!("cannot attach a monitor listener: {e:?}"))?,
        );
    }
    let _ = ready.send(Ok(()));

    let (mut rec, stats) = StatsThread::spawn(opts.stats_ring, live_stats);
    let mut c = RunCounters {
        lists_received: vec![0; k],
        ..Default::default()
    };
    let mut recoveries = Vec::new();
    let mut eval = EvalData::new(k, opts.map_rule);
    let mut fl = FlObserved::default();
    let mut pending: VecDeque<Pending> = VecDeque::with_capacity(64);
    let mut last_tick: Option<(u64, u64)> = None;
    let clock = opts.clock;
    let accept = |layout: u64, run: u64| layout == LAYOUT_HASH && run == opts.run_id;

    while !live.stop.load(Ordering::Relaxed) {
        ws.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(100),
        )
        .map_err(|e| anyhow::anyhow!("monitor WaitSet failed: {e:?}"))?;
        let now = mono_now_ns();

        // Before the ticks: the first tick after a pause must not count as period jitter.
        phase.drain_events();
        while let Ok(Some(s)) = phase.subscriber.receive() {
            let p = s.payload();
            if !accept(p.layout_hash, p.run_id) {
                continue;
            }
            match p.phase {
                PHASE_FL_PAUSE => {
                    fl.paused_ns = Some(p.send_ns);
                    live.fl_paused.store(true, Ordering::Relaxed);
                }
                PHASE_TEST => {
                    fl.resumed_ns = Some(p.send_ns);
                    live.fl_paused.store(false, Ordering::Relaxed);
                }
                _ => {}
            }
            last_tick = None;
        }
        fl_status.drain_events();
        while let Ok(Some(s)) = fl_status.subscriber.receive() {
            let m = *s.payload();
            if !accept(m.layout_hash, m.run_id) {
                continue;
            }
            match m.state {
                FL_ROUND_CLOSED => {
                    // A restarted edge runs the phase anew: its rounds replace the old ones.
                    fl.rounds.retain(|r| r.round < m.round);
                    fl.rounds.push(m);
                    live.fl_rounds_closed
                        .store(fl.rounds.len() as u64, Ordering::Relaxed);
                }
                FL_DONE => fl.done = Some(m),
                _ => {}
            }
        }

        tick.drain_events();
        while let Ok(Some(s)) = tick.subscriber.receive() {
            let h = s.user_header();
            if !accept(h.layout_hash, h.run_id) {
                continue;
            }
            if let Some((f, t)) = last_tick
                && h.frame == f + 1
            {
                let dt = h.capture_ns.saturating_sub(t);
                rec.record(
                    Stage::FramePeriodJitter,
                    h.frame,
                    h.capture_ns,
                    dt.abs_diff(clock.period_ns),
                );
            }
            last_tick = Some((h.frame, h.capture_ns));
            pending.push_back(Pending {
                frame: h.frame,
                capture_ns: h.capture_ns,
            });
            live.last_frame.store(h.frame, Ordering::Relaxed);
        }

        truth.drain_events();
        while let Ok(Some(s)) = truth.subscriber.receive() {
            let h = s.user_header();
            if !opts.evaluate || !accept(h.layout_hash, h.run_id) {
                continue;
            }
            let n = (s.payload().count as usize).min(s.payload().objects.len());
            eval.set_truth(h.frame, h.scenario_frame, &s.payload().objects[..n]);
        }

        for (v, cl) in clouds.iter().enumerate() {
            cl.drain_events();
            while let Ok(Some(s)) = cl.subscriber.receive() {
                let h = s.user_header();
                if accept(h.layout_hash, h.run_id) {
                    rec.record(Stage::RayCast, h.frame, h.capture_ns, h.proc_ns);
                }
                let _ = v;
            }
        }

        for (v, l) in lists.iter().enumerate() {
            l.drain_events();
            while let Ok(Some(s)) = l.subscriber.receive() {
                let h = s.user_header();
                if !accept(h.layout_hash, h.run_id) {
                    continue;
                }
                c.lists_received[v] += 1;
                c.vehicle_skipped_clouds += h.skipped_stale as u64;
                *fl.lists_by_version
                    .entry((h.scenario_frame >= opts.train_frames_end, h.model_version))
                    .or_default() += 1;
                rec.record(
                    Stage::CloudTransit,
                    h.frame,
                    h.capture_ns,
                    h.upstream_transit_ns,
                );
                rec.record(Stage::Detector, h.frame, h.capture_ns, h.proc_ns);
                let died = live.death_ns[v].load(Ordering::Relaxed);
                if died != 0 && h.send_ns > died {
                    live.death_ns[v].store(0, Ordering::Relaxed);
                    recoveries.push(Recovery {
                        node: format!("vehicle_{v}"),
                        recovered_ms: (h.send_ns - died) as f64 / 1e6,
                    });
                }
                if opts.evaluate {
                    let n = (h.count as usize).min(s.payload().objects.len());
                    let dets = s.payload().objects[..n]
                        .iter()
                        .map(detection_from_msg)
                        .collect();
                    eval.set_list(h.frame, v, pose_from_msg(&h.world_from_vehicle), dets);
                }
            }
        }

        map.drain_events();
        while let Ok(Some(s)) = map.subscriber.receive() {
            let recv = mono_now_ns();
            let h = *s.user_header();
            if !accept(h.layout_hash, h.run_id) {
                continue;
            }
            // Frames before this one that never got a map will not get one (the edge never
            // goes back); this one is resolved now.
            let mut on_time = None;
            while let Some(p) = pending.front() {
                if p.frame < h.frame {
                    c.unpublished_frames += 1;
                    c.deadline_misses += 1;
                    c.frames += 1;
                    pending.pop_front();
                } else {
                    if p.frame == h.frame {
                        pending.pop_front();
                        on_time = Some(!clock.is_deadline_miss(h.capture_ns, h.send_ns));
                    }
                    break;
                }
            }
            c.frames += 1;
            c.maps_published += 1;
            if on_time == Some(false)
                || (on_time.is_none() && clock.is_deadline_miss(h.capture_ns, h.send_ns))
            {
                c.late_maps += 1;
                c.deadline_misses += 1;
            }
            let received = h.received_mask.count_ones() as u64;
            c.missing_lists += (h.expected_lists as u64).saturating_sub(received);
            c.late_lists += h.late_lists as u64;
            c.rejected_objects += h.rejected_objects as u64;
            c.rejected_lists += h.rejected_lists as u64;
            c.edge_skipped_frames += h.skipped_frames as u64;
            c.fused_at_bound += h.fused_at_bound as u64;
            for v in 0..k.min(MAX_VEHICLES) {
                if h.received_mask & (1 << v) != 0 {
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
            live.last_e2e_us.store(e2e / 1000, Ordering::Relaxed);
            let died = live.death_ns[EDGE_SLOT].load(Ordering::Relaxed);
            if died != 0 && h.send_ns > died {
                live.death_ns[EDGE_SLOT].store(0, Ordering::Relaxed);
                recoveries.push(Recovery {
                    node: "edge".into(),
                    recovered_ms: (h.send_ns - died) as f64 / 1e6,
                });
            }
            if opts.evaluate {
                let n = (s.payload().count as usize).min(s.payload().objects.len());
                let map = s.payload().objects[..n]
                    .iter()
                    .map(detection_from_map)
                    .collect();
                eval.set_map(h.frame, h.scenario_frame, map);
            }
        }

        // A frame whose deadline passed two periods ago without a map is unpublished.
        let shutdown = live.shutdown_ns.load(Ordering::Relaxed);
        let horizon = if shutdown != 0 {
            now.min(shutdown)
        } else {
            now
        };
        while let Some(p) = pending.front() {
            if horizon > clock.deadline_ns(p.capture_ns) + clock.period_ns * 2 {
                c.unpublished_frames += 1;
                c.deadline_misses += 1;
                c.frames += 1;
                pending.pop_front();
            } else {
                break;
            }
        }
        live.frames.store(c.frames, Ordering::Relaxed);
        live.maps.store(c.maps_published, Ordering::Relaxed);
        live.misses.store(c.deadline_misses, Ordering::Relaxed);
    }
    // Frames still pending at stop: a miss only if their deadline passed a period before the
    // nodes were told to stop.
    let shutdown = live.shutdown_ns.load(Ordering::Relaxed);
    let stop_ns = if shutdown != 0 {
        shutdown
    } else {
        mono_now_ns()
    };
    for p in pending {
        if clock.deadline_ns(p.capture_ns) + clock.period_ns < stop_ns {
            c.unpublished_frames += 1;
            c.deadline_misses += 1;
            c.frames += 1;
        }
    }
    c.stats_ring_overflow = rec.overflowed;
    drop(rec);
    let histograms = stats.finish();
    Ok(MonitorResult {
        histograms,
        counters: c,
        recoveries,
        eval,
        fl,
    })
}
