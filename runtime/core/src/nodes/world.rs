//! The world node: the frame clock of the run. On every tick of an iceoryx2 interval it steps
//! the simulator, publishes the frame tick, casts each vehicle's LiDAR straight into a loaned
//! shared-memory sample (no intermediate copy) and publishes the ground truth (for live
//! evaluation only; vehicles never subscribe to it).

use super::{NodeContext, pose_to_msg, should_stop};
use crate::clock::{FrameClock, mono_now_ns};
use crate::transport::{self, TransportError, my_layout_hash};
use iceoryx2::prelude::*;
use invs_geometry::Pose;
use invs_msgs::{FrameHeader, FrameTick, MAX_VEHICLES, Point, TruthList, TruthObject};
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
    let ws = WaitSetBuilder::new()
        .create::<transport::S>()
        .map_err(|e| anyhow::anyhow!("cannot create the world WaitSet: {e:?}"))?;
    let _interval = ws
        .attach_interval(clock.period())
        .map_err(|e| anyhow::anyhow!("cannot attach the frame interval: {e:?}"))?;
    tracing::info!(vehicles = k, max_points, frames, "world ready");

    let mut seq = opts.first_seq;
    let mut first = true;
    loop {
        let r = ws
            .wait_and_process_once(|_| CallbackProgression::Continue)
            .map_err(|e| anyhow::anyhow!("world WaitSet failed: {e:?}"))?;
        if should_stop(&r) {
            break;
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

        for (v, out) in clouds.iter().enumerate() {
            publish_cloud(&mut world, v, out, max_points, &base);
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

fn publish_cloud<W: WorldSource>(
    world: &mut W,
    v: usize,
    out: &transport::PointsOutlet,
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
    if let Err(e) = s.send() {
        tracing::warn!(vehicle = v, "cannot send a cloud: {e:?}");
        return;
    }
    out.notify();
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
