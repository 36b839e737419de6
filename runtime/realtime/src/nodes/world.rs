//! The world node: the frame clock of the run. On every tick of an iceoryx2 interval it steps
//! the simulator, publishes the frame tick, casts each vehicle's LiDAR straight into a loaned
//! shared-memory sample (no intermediate copy) and publishes the ground truth (for live
//! evaluation only; vehicles never subscribe to it).
//!
//! With `[learning] enabled`, the world is also the clock of the learning phases: on training
//! frames it publishes each vehicle's teacher truth (`kd_mode = "perfect"`; read only by the
//! vehicle's learning phase), and before scenario frame `train_frames_end` it **pauses its
//! frame clock** (publishes the `PHASE_FL_PAUSE` phase, sends no frames) until the edge reports
//! the FL rounds done (`FL_DONE` on the FL status service) or a pause limit of
//! `rounds × round_timeout_s + 120 s` passes; then it publishes `PHASE_TEST` and goes on with
//! the test frames. Frames keep their sequence numbers; only the capture times jump.

use super::{NodeContext, pose_to_msg, should_stop};
use crate::clock::{FrameClock, mono_now_ns};
use crate::transport::{self, TransportError, my_layout_hash};
use iceoryx2::prelude::*;
use invs_geometry::Pose;
use invs_msgs::{
    FL_DONE, FrameHeader, FrameTick, MAX_VEHICLES, PHASE_FL_PAUSE, PHASE_TEST, PHASE_TRAIN,
    PhaseMsg, Point, TeacherList, TruthList, TruthObject,
};
use std::mem::MaybeUninit;

/// What the world node needs from a simulator.
pub trait WorldSource {
    fn num_intelligent(&self) -> usize;
    /// Upper bound of the points one scan returns (the loan size).
    fn max_points_per_scan(&self) -> usize;
    /// Scenario frame of the current state (0 right after construction).
    fn frame(&self) -> u32;
    /// Advances the traffic by one frame.
    fn step(&mut self);
    /// The pose vehicle `k` reports (GPS), as it goes out in its cloud's header.
    fn reported_world_from_vehicle(&self, k: usize) -> Pose;
    /// Casts vehicle `k`'s LiDAR; `sink(i, [x, y, z, intensity])` is called for i = 0, 1, …
    /// in order; returns the number of points.
    fn scan<F: FnMut(usize, [f32; 4])>(&mut self, k: usize, sink: F) -> usize;
    /// Ground truth of the current frame into `out` (`count` set, at most the capacity).
    fn truth(&mut self, out: &mut TruthList);
    /// The perfect-FL teacher's truth for vehicle `k` (its frame) into `out`.
    fn teacher(&mut self, _k: usize, out: &mut TeacherList) {
        out.count = 0;
    }
}

/// Where the world starts and whether it repeats the scenario.
#[derive(Debug, Clone, Copy, Default)]
pub struct WorldOptions {
    /// Frame sequence number of the first frame (a restarted world continues the count).
    pub first_seq: u64,
    /// Start over when the scenario ends (soak); otherwise the node exits with success.
    pub repeat: bool,
}

/// `invs-runtime node world`: runs the scenario (or repeats it) until it ends or a signal.
pub fn run<W: WorldSource>(
    ctx: &NodeContext,
    opts: WorldOptions,
    mut make: impl FnMut() -> anyhow::Result<W>,
) -> anyhow::Result<u64> {
    let cfg = &ctx.cfg;
    let clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);
    let frames = cfg.scenario.frames;
    let mut world = make()?;
    let k = world.num_intelligent();
    anyhow::ensure!(
        k <= MAX_VEHICLES,
        "the world has {k} intelligent vehicles; the messages carry at most {MAX_VEHICLES}"
    );
    let max_points = world.max_points_per_scan().max(1);
    let run_id = if ctx.run_id == 0 {
        // Started by hand: a run id of its own so peers can tell runs apart.
        mono_now_ns() ^ ((std::process::id() as u64) << 32)
    } else {
        ctx.run_id
    };

    let node = ctx.domain.node("world", true)?;
    let tick = transport::tick_outlet(&node)?;
    let clouds = (0..k as u32)
        .map(|v| transport::points_outlet(&node, v, max_points))
        .collect::<Result<Vec<_>, TransportError>>()?;
    let truth = transport::truth_outlet(&node)?;
    let lcfg = &cfg.learning;
    let learning = lcfg.enabled && lcfg.train_frames_end < frames;
    let perfect = learning && lcfg.kd_mode == invs_learning::KdMode::Perfect;
    let teachers = if perfect {
        (0..k as u32)
            .map(|v| transport::teacher_outlet(&node, v))
            .collect::<Result<Vec<_>, TransportError>>()?
    } else {
        Vec::new()
    };
    // Training clouds travel on their own deep queue (a copy of the cloud), so their capture
    // does not depend on the vehicle's detector keeping up with its 2-deep cloud queue.
    let train_clouds = if learning {
        (0..k as u32)
            .map(|v| transport::train_points_outlet(&node, v, max_points))
            .collect::<Result<Vec<_>, TransportError>>()?
    } else {
        Vec::new()
    };
    let (phase, fl_status) = if learning {
        (
            Some(transport::phase_outlet(&node)?),
            Some(transport::fl_status_inlet(&node)?),
        )
    } else {
        (None, None)
    };
    let mut paused = false;
    let ws = WaitSetBuilder::new()
        .create::<transport::S>()
        .map_err(|e| anyhow::anyhow!("cannot create the world WaitSet: {e:?}"))?;
    let _interval = ws
        .attach_interval(clock.period())
        .map_err(|e| anyhow::anyhow!("cannot attach the frame interval: {e:?}"))?;
    tracing::info!(vehicles = k, max_points, frames, "world ready");

    let mut seq = opts.first_seq;
    let mut first = true;
    if let Some(p) = &phase {
        publish_phase(p, run_id, seq, PHASE_TRAIN, 0);
    }
    loop {
        let r = ws
            .wait_and_process_once(|_| CallbackProgression::Continue)
            .map_err(|e| anyhow::anyhow!("world WaitSet failed: {e:?}"))?;
        if should_stop(&r) {
            break;
        }
        if let (Some(p), Some(st)) = (&phase, &fl_status)
            && !paused
            && !first
            && world.frame() + 1 == lcfg.train_frames_end
        {
            paused = true;
            let next = lcfg.train_frames_end;
            publish_phase(p, run_id, seq.saturating_sub(1), PHASE_FL_PAUSE, next);
            tracing::info!(next_frame = next, "frame clock paused for the FL rounds");
            let limit = std::time::Duration::from_secs_f64(
                lcfg.rounds as f64 * lcfg.round_timeout_s + 120.0,
            );
            let t0 = std::time::Instant::now();
            let mut stop = false;
            'pause: loop {
                let r = ws
                    .wait_and_process_once(|_| CallbackProgression::Continue)
                    .map_err(|e| anyhow::anyhow!("world WaitSet failed: {e:?}"))?;
                if should_stop(&r) {
                    stop = true;
                    break;
                }
                // A restarted edge learns of the pause from the phase history.
                p.offer_history();
                st.drain_events();
                while let Ok(Some(s)) = st.subscriber.receive() {
                    let m = s.payload();
                    if m.layout_hash == my_layout_hash() && m.run_id == run_id && m.state == FL_DONE
                    {
                        tracing::info!(
                            version = m.model_version,
                            paused_s = t0.elapsed().as_secs_f64(),
                            "FL done; frame clock resumes"
                        );
                        break 'pause;
                    }
                }
                if t0.elapsed() > limit {
                    tracing::warn!(
                        ?limit,
                        "FL not done within the pause limit; resuming anyway"
                    );
                    break;
                }
            }
            if stop {
                break;
            }
            publish_phase(p, run_id, seq.saturating_sub(1), PHASE_TEST, next);
        }
        let capture_ns = mono_now_ns();
        if !first {
            if world.frame() + 1 >= frames {
                if !opts.repeat {
                    break;
                }
                world = make()?;
            } else {
                world.step();
            }
        }
        first = false;
        let scenario_frame = world.frame();
        let base = FrameHeader {
            layout_hash: my_layout_hash(),
            scenario_frame,
            ..FrameHeader::new(run_id, seq, capture_ns)
        };

        // The tick first: the edge opens the frame before any list can arrive.
        if let Ok(s) = tick.publisher.loan_uninit() {
            let mut s = s.write_payload(FrameTick {
                period_ns: clock.period_ns,
                num_vehicles: k as u32,
                _reserved: 0,
            });
            *s.user_header_mut() = FrameHeader {
                send_ns: mono_now_ns(),
                ..base
            };
            if s.send().is_ok() {
                tick.notify();
            }
        }

        // The teacher's truth goes out before the clouds, so a vehicle has it when it keeps
        // the cloud (only on training frames; nothing else reads it).
        if perfect && lcfg.is_training_frame(scenario_frame) {
            for (v, out) in teachers.iter().enumerate() {
                publish_teacher(&mut world, v, out, &base);
            }
        }
        let train = learning && lcfg.is_training_frame(scenario_frame);
        for (v, out) in clouds.iter().enumerate() {
            let copy_to = if train { train_clouds.get(v) } else { None };
            publish_cloud(&mut world, v, out, copy_to, max_points, &base);
        }

        if let Ok(mut s) = truth.publisher.loan_uninit() {
            // SAFETY: all-zero bytes are a valid `TruthList`; zeroed in place (24 KB).
            let mut s = unsafe {
                s.payload_mut().as_mut_ptr().write_bytes(0, 1);
                s.assume_init()
            };
            world.truth(s.payload_mut());
            let count = s.payload().count;
            *s.user_header_mut() = FrameHeader {
                count,
                send_ns: mono_now_ns(),
                ..base
            };
            if s.send().is_ok() {
                truth.notify();
            }
        }
        seq += 1;
    }
    tracing::info!(frames = seq - opts.first_seq, "world stopped");
    Ok(seq)
}

fn publish_phase(out: &transport::PhaseOutlet, run_id: u64, last: u64, phase: u32, next: u32) {
    let Ok(s) = out.publisher.loan_uninit() else {
        tracing::warn!("cannot loan a phase sample");
        return;
    };
    let mut s = s.write_payload(PhaseMsg {
        layout_hash: my_layout_hash(),
        run_id,
        send_ns: mono_now_ns(),
        last_frame: last,
        phase,
        next_scenario_frame: next,
    });
    *s.user_header_mut() = FrameHeader {
        layout_hash: my_layout_hash(),
        ..FrameHeader::new(run_id, last, 0)
    };
    if s.send().is_ok() {
        out.notify();
    }
}

fn publish_teacher<W: WorldSource>(
    world: &mut W,
    v: usize,
    out: &transport::TeacherOutlet,
    base: &FrameHeader,
) {
    let Ok(mut s) = out.publisher.loan_uninit() else {
        tracing::warn!(vehicle = v, "cannot loan a teacher sample");
        return;
    };
    // SAFETY: all-zero bytes are a valid `TeacherList`; zeroed in place (20 KB).
    let mut s = unsafe {
        s.payload_mut().as_mut_ptr().write_bytes(0, 1);
        s.assume_init()
    };
    world.teacher(v, s.payload_mut());
    let count = s.payload().count;
    *s.user_header_mut() = FrameHeader {
        vehicle_id: v as u32,
        count,
        send_ns: mono_now_ns(),
        ..*base
    };
    if s.send().is_ok() {
        out.notify();
    }
}

fn publish_cloud<W: WorldSource>(
    world: &mut W,
    v: usize,
    out: &transport::PointsOutlet,
    train: Option<&transport::PointsOutlet>,
    max_points: usize,
    base: &FrameHeader,
) {
    let mut s = match out.publisher.loan_slice_uninit(max_points) {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!(vehicle = v, "cannot loan a cloud sample: {e:?}");
            return;
        }
    };
    let t0 = mono_now_ns();
    let buf = s.payload_mut();
    // Only an in-order, gap-free prefix counts, so `n` is exactly what was written; a source
    // that reports more points than it promised loses the excess, never memory safety.
    let mut n = 0usize;
    let reported = world.scan(v, |i, [x, y, z, w]| {
        if i == n && i < buf.len() {
            buf[i].write(Point::new(x, y, z, w));
            n += 1;
        }
    });
    if reported != n {
        tracing::debug!(
            vehicle = v,
            reported,
            written = n,
            "scan count differs from sink calls"
        );
    }
    // The tail is zeroed so every byte an outside reader can see is initialised.
    buf[n..].fill(MaybeUninit::new(Point::default()));
    let raycast_ns = mono_now_ns() - t0;
    // SAFETY: elements 0..n were written by the sink above and n..max_points were just filled.
    let mut s = unsafe { s.assume_init() };
    *s.user_header_mut() = FrameHeader {
        vehicle_id: v as u32,
        count: n as u32,
        proc_ns: raycast_ns,
        world_from_vehicle: pose_to_msg(&world.reported_world_from_vehicle(v)),
        send_ns: mono_now_ns(),
        ..*base
    };
    if let Some(t) = train {
        publish_train_copy(v, t, &s.payload()[..n], s.user_header());
    }
    if let Err(e) = s.send() {
        tracing::warn!(vehicle = v, "cannot send a cloud: {e:?}");
        return;
    }
    out.notify();
}

/// The training frame's copy of a cloud (only its `count` points).
fn publish_train_copy(v: usize, out: &transport::PointsOutlet, points: &[Point], h: &FrameHeader) {
    let s = match out.publisher.loan_slice_uninit(points.len().max(1)) {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!(vehicle = v, "cannot loan a training cloud: {e:?}");
            return;
        }
    };
    let mut s = if points.is_empty() {
        s.write_from_fn(|_| Point::default())
    } else {
        s.write_from_slice(points)
    };
    *s.user_header_mut() = *h;
    match s.send() {
        Ok(_) => {
            out.notify();
        }
        Err(e) => tracing::warn!(vehicle = v, "cannot send a training cloud: {e:?}"),
    }
}

/// Fills one truth object (shared by every [`WorldSource`] implementation).
pub fn truth_object(
    b: &invs_geometry::Box3d,
    id: u32,
    kind: u32,
    intelligent: Option<u32>,
    region_mask: u32,
    seen_mask: u32,
) -> TruthObject {
    TruthObject {
        center_m: b.center_m.to_array(),
        size_m: b.size_m.to_array(),
        yaw_rad: b.yaw_rad,
        id,
        region_mask,
        seen_mask,
        intelligent: intelligent.map(|i| i + 1).unwrap_or(0),
        kind,
    }
}
