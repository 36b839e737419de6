//! The world node: the frame clock of the run. On every tick of an iceoryx2 interval it steps
//! the simulator, publishes the frame tick, casts each vehicle's LiDAR straight into a loaned
//! shared-memory sample (no intermediate copy) and publishes the ground truth (for live
//! evaluation only; vehicles never subscribe to it).
//! Not the simulated world itself (invs-sim's `world`), which it steps.
//!
//! With `[runtime] cast_ahead` (the default) the stepping and casting of frame t + 1 happen
//! before its tick, once frame t's fusion bound has passed, into samples the world holds on
//! loan; the tick then only stamps and sends them. The clouds are the same (the simulator
//! seeds each scan by frame and vehicle); what changes is that the last vehicle's cloud no
//! longer waits for every other vehicle's ray casting.
//!
//! With `[learning] enabled`, the world is also the clock of the learning phases: on training
//! frames it publishes each vehicle's teacher truth (`kd_mode = "perfect"`; read only by the
//! vehicle's learning phase), and before scenario frame `train_frames_end` it **pauses its
//! frame clock** (publishes the `PHASE_FL_PAUSE` phase, sends no frames) until the edge reports
//! the FL rounds done (`FL_DONE` on the FL status service) or a pause limit of
//! `rounds × round_timeout_s + 120 s` passes; then it publishes `PHASE_TEST` and goes on with
//! the test frames. Frames keep their sequence numbers; only the capture times jump.

use super::{NodeContext, pose_to_msg};
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetGuard;
use invs_geometry::Pose;
use invs_learning::LearningConfig;
use invs_msgs::{
    FL_DONE, FrameHeader, FrameTick, MAX_VEHICLES, PHASE_FL_PAUSE, PHASE_TEST, PHASE_TRAIN,
    PhaseMsg, Point, SeenList, TeacherList, TruthList, TruthObject,
};
use invs_transport::clock::{Clock, FrameClock};
use invs_transport::should_stop;
use invs_transport::{self as transport, Accept, TransportError, WaitSetContext, my_layout_hash};
use std::time::Duration;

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
    /// What noise-model vehicle `k` could see (its frame) into `out` (`count` set, at most the
    /// capacity): the world's coarse visibility cast, instead of its cloud.
    fn seen(&mut self, k: usize, out: &mut SeenList);
}

/// Where the world starts and whether it repeats the scenario.
#[derive(Debug, Clone, Copy, Default)]
pub struct WorldOptions {
    /// Frame sequence number of the first frame (a restarted world continues the count).
    pub first_seq: u64,
    /// Start over when the scenario ends (soak); otherwise the node exits with success.
    pub repeat: bool,
    /// Publish no clouds (the edge host of a multi-host run: its vehicles' clouds are made
    /// on their own hosts; this world is the frame clock and the truth).
    pub no_clouds: bool,
}

/// Why the frame clock resumed after the FL pause.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ResumeReason {
    /// The edge reported the FL rounds done.
    FlDone,
    /// The pause limit passed first.
    PauseLimit,
}

/// The FL pause that just ended: publish `PHASE_TEST` before the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Resumed {
    pub reason: ResumeReason,
    pub paused_ns: u64,
    pub last_frame: u64,
    pub next_scenario_frame: u32,
}

/// How the source moves before a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Advance {
    /// The first frame: the source as built.
    Stay,
    Step,
    /// The scenario ended and repeats: a fresh source.
    Restart,
}

/// What the world does on a wake-up of its frame interval.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorldAction {
    /// Publish `PHASE_FL_PAUSE`; no frames until the pause ends.
    Pause {
        last_frame: u64,
        next_scenario_frame: u32,
    },
    /// Paused: nothing to send.
    Wait,
    /// Move the source, then publish frame `seq`.
    Frame {
        seq: u64,
        advance: Advance,
        resumed: Option<Resumed>,
    },
    /// The scenario is over (no repeat).
    End,
}

/// The world's frame logic without iceoryx2: frame numbers, scenario end and repeat, and the
/// FL pause (before `train_frames_end`, until FL_DONE or the pause limit).
#[derive(Debug, Clone)]
pub struct WorldCore {
    frames: u32,
    repeat: bool,
    /// `train_frames_end` when the run has learning phases.
    pause_before: Option<u32>,
    pause_limit_ns: u64,
    seq: u64,
    first: bool,
    paused_once: bool,
    paused_since_ns: Option<u64>,
}

impl WorldCore {
    /// `learning`: the `[learning]` section when it is enabled.
    pub fn new(frames: u32, opts: WorldOptions, learning: Option<&LearningConfig>) -> Self {
        let learning = learning.filter(|l| l.enabled && l.train_frames_end < frames);
        let limit_s = learning.map_or(0.0, |l| l.rounds as f64 * l.round_timeout_s + 120.0);
        Self {
            frames,
            repeat: opts.repeat,
            pause_before: learning.map(|l| l.train_frames_end),
            pause_limit_ns: (limit_s * 1e9) as u64,
            seq: opts.first_seq,
            first: true,
            paused_once: false,
            paused_since_ns: None,
        }
    }

    /// The run has learning phases (pause, phase messages).
    pub fn learning(&self) -> bool {
        self.pause_before.is_some()
    }

    pub fn is_paused(&self) -> bool {
        self.paused_since_ns.is_some()
    }

    /// Sequence number of the next frame.
    pub fn next_seq(&self) -> u64 {
        self.seq
    }

    pub fn pause_limit(&self) -> Duration {
        Duration::from_nanos(self.pause_limit_ns)
    }

    /// The interval fired at `now_ns`; `frame` is the source's scenario frame, `fl_done` says
    /// an FL_DONE of this run arrived since the previous wake-up.
    pub fn on_wake(&mut self, now_ns: u64, frame: u32, fl_done: bool) -> WorldAction {
        if let Some(since) = self.paused_since_ns {
            let reason = if fl_done {
                ResumeReason::FlDone
            } else if now_ns.saturating_sub(since) > self.pause_limit_ns {
                ResumeReason::PauseLimit
            } else {
                return WorldAction::Wait;
            };
            self.paused_since_ns = None;
            let resumed = Resumed {
                reason,
                paused_ns: now_ns.saturating_sub(since),
                last_frame: self.seq.saturating_sub(1),
                next_scenario_frame: self.pause_before.unwrap_or(0),
            };
            return self.frame(frame, Some(resumed));
        }
        if let Some(end) = self.pause_before
            && !self.paused_once
            && !self.first
            && frame + 1 == end
        {
            self.paused_once = true;
            self.paused_since_ns = Some(now_ns);
            return WorldAction::Pause {
                last_frame: self.seq.saturating_sub(1),
                next_scenario_frame: end,
            };
        }
        self.frame(frame, None)
    }

    /// Whether the next wake-up, with the source at `frame` and no FL news, will step the
    /// source to `frame + 1` and publish it (so its clouds can be cast ahead of the tick).
    pub fn next_wake_steps(&self, frame: u32) -> bool {
        let pauses = self
            .pause_before
            .is_some_and(|end| !self.paused_once && frame + 1 == end);
        !self.first && !self.is_paused() && !pauses && frame + 1 < self.frames
    }

    fn frame(&mut self, frame: u32, resumed: Option<Resumed>) -> WorldAction {
        let advance = if self.first {
            Advance::Stay
        } else if frame + 1 >= self.frames {
            if !self.repeat {
                return WorldAction::End;
            }
            Advance::Restart
        } else {
            Advance::Step
        };
        self.first = false;
        self.seq += 1;
        WorldAction::Frame {
            seq: self.seq - 1,
            advance,
            resumed,
        }
    }
}

/// The world's ports; the learning ones are open only when the run has learning phases.
struct WorldPorts {
    tick: transport::TickOutlet,
    clouds: Vec<transport::PointsOutlet>,
    truth: transport::TruthOutlet,
    teachers: Vec<transport::TeacherOutlet>,
    train_clouds: Vec<transport::PointsOutlet>,
    /// Noise-model vehicles' seen lists (instead of clouds).
    seen: Vec<transport::SeenOutlet>,
    phase: Option<transport::PhaseOutlet>,
    fl_status: Option<transport::FlStatusInlet>,
}

impl WorldPorts {
    fn open(
        node: &Node<transport::IpcService>,
        k: u32,
        max_points: usize,
        learning: bool,
        perfect: bool,
        clouds: bool,
        seen: bool,
    ) -> Result<Self, TransportError> {
        fn each<T>(
            n: u32,
            f: impl Fn(u32) -> Result<T, TransportError>,
        ) -> Result<Vec<T>, TransportError> {
            (0..n).map(f).collect()
        }
        let n = |on: bool| if on { k } else { 0 };
        // Without clouds (the edge host of a multi-host run) the per-vehicle services are
        // the followers' on each vehicle's host: the training copies and teacher lists too.
        Ok(Self {
            tick: transport::tick_outlet(node)?,
            clouds: each(n(clouds), |v| transport::points_outlet(node, v, max_points))?,
            truth: transport::truth_outlet(node)?,
            teachers: each(n(perfect && clouds), |v| transport::teacher_outlet(node, v))?,
            // Training clouds travel on their own deep queue (a copy of the cloud), so their
            // capture does not depend on the vehicle's detector keeping up with its 2-deep
            // cloud queue.
            train_clouds: each(n(learning && clouds), |v| {
                transport::train_points_outlet(node, v, max_points)
            })?,
            seen: each(n(seen), |v| transport::seen_outlet(node, v))?,
            phase: learning
                .then(|| transport::phase_outlet(node))
                .transpose()?,
            fl_status: learning
                .then(|| transport::fl_status_inlet(node))
                .transpose()?,
        })
    }

    /// While paused: hands the phase history to a restarted edge and looks for FL_DONE of
    /// this run; the model version it reports.
    fn fl_done(&self, run_id: u64) -> Option<u32> {
        if let Some(p) = &self.phase {
            p.offer_history();
        }
        let mut done = None;
        if let Some(st) = &self.fl_status {
            let _ = st.for_each_accepted(&Accept::run(run_id), |s| {
                if s.payload().state == FL_DONE && done.is_none() {
                    done = Some(s.payload().model_version);
                }
            });
        }
        done
    }
}

/// Kept between the end of a cast-ahead batch and the next tick: the wake-up's slack.
const CAST_SLACK_NS: u64 = 500_000;

/// When to step and cast the next frame: at the fusion bound of the frame just sent (the
/// detectors are done or late by then), or earlier if a batch as long as the last one,
/// started there, would run past the next tick (`next_tick_ns`) — a large fleet's casts
/// with its later bound — since a late tick shifts the whole next frame.
fn cast_ahead_at_ns(bound_ns: u64, next_tick_ns: u64, last_batch_ns: u64) -> u64 {
    bound_ns.min(next_tick_ns.saturating_sub(last_batch_ns.saturating_add(CAST_SLACK_NS)))
}

/// `invs-runtime node world`: runs the scenario (or repeats it) until it ends or a signal.
pub fn run<W: WorldSource>(
    ctx: &NodeContext,
    opts: WorldOptions,
    mut make: impl FnMut() -> anyhow::Result<W>,
) -> anyhow::Result<u64> {
    let cfg = &ctx.cfg;
    let clock = &*ctx.clock;
    let frame_clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);
    let frames = cfg.scenario.frames;
    let mut world = make()?;
    let k = world.num_intelligent();
    anyhow::ensure!(
        k <= MAX_VEHICLES,
        "the world has {k} intelligent vehicles; the messages carry at most MAX_VEHICLES = \
         {MAX_VEHICLES}"
    );
    // Fleet-hosted vehicles (noise-model, recorded) get what they could see instead of a cloud.
    let seen = cfg.runtime.detector.fleet_hosted() && !opts.no_clouds;
    let clouds = !opts.no_clouds && !seen;
    invs_transport::limits::prepare_for_vehicles(
        k,
        invs_transport::limits::FILES_PER_READ_VEHICLE,
    )?;
    let max_points = world.max_points_per_scan().max(1);
    let run_id = if ctx.run_id == 0 {
        // Started by hand: a run id of its own so peers can tell runs apart.
        invs_transport::run_id::new_run_id()
    } else {
        ctx.run_id
    };
    let lcfg = &cfg.learning;
    let core = WorldCore::new(frames, opts, Some(lcfg));
    let perfect = core.learning() && lcfg.kd_mode == invs_learning::KdMode::Perfect;

    let node = ctx.domain.node("world", true)?;
    let ports = WorldPorts::open(
        &node,
        k as u32,
        max_points,
        core.learning(),
        perfect,
        clouds,
        seen,
    )?;
    let ws = transport::waitset(true)?;
    let interval = ws
        .attach_interval(frame_clock.period())
        .or_ws("cannot attach the frame interval")?;
    let cast_ahead = cfg.runtime.cast_ahead && (clouds || seen);
    tracing::info!(
        vehicles = k,
        max_points,
        frames,
        cast_ahead,
        seen,
        "world ready"
    );

    let sender = Sender {
        clock,
        ports: &ports,
        run_id,
        clouds: CloudSender { clock, max_points },
        period_ns: frame_clock.period_ns,
        k: k as u32,
    };
    sender.phase(PHASE_TRAIN, core.next_seq(), 0);
    let mut st = WorldLoop {
        sender: &sender,
        core,
        lcfg,
        perfect,
        cast_ahead,
        frame_clock,
        ahead: Vec::with_capacity(k),
        ahead_seen: Vec::with_capacity(k),
        stepped_ahead: false,
        cast_at_ns: None,
        last_batch_ns: 0,
    };
    loop {
        let Some(ticked) = st.wait(&ws, &interval)? else {
            break;
        };
        if !ticked {
            st.cast_ahead(&mut world);
            continue;
        }
        let (seq, advance) = match st.wake(&world) {
            Wake::Frame(seq, advance) => (seq, advance),
            Wake::Idle => continue,
            Wake::End => break,
        };
        let capture_ns = clock.now_ns();
        match (advance, std::mem::take(&mut st.stepped_ahead)) {
            (Advance::Stay, _) => {}
            // Stepped before the tick, with the clouds.
            (Advance::Step, true) => {}
            (Advance::Step, false) => world.step(),
            (Advance::Restart, _) => {
                st.ahead.clear();
                st.ahead_seen.clear();
                // The old world goes first: two worlds at once is a one-off heap step.
                drop(world);
                world = make()?;
            }
        }
        st.publish(&mut world, seq, capture_ns);
    }
    let sent = st.core.next_seq() - opts.first_seq;
    tracing::info!(frames = sent, "world stopped");
    Ok(st.core.next_seq())
}

/// What a tick of the frame interval comes to.
enum Wake {
    /// Publish frame `seq`, the source moved as `Advance` says.
    Frame(u64, Advance),
    /// Nothing to publish (paused, or the pause just began).
    Idle,
    /// The scenario is over.
    End,
}

/// The world loop's state between wake-ups (the source itself stays with the loop, which
/// replaces it on a restart).
struct WorldLoop<'p> {
    sender: &'p Sender<'p>,
    core: WorldCore,
    lcfg: &'p LearningConfig,
    /// Perfect-KD teacher lists on training frames.
    perfect: bool,
    cast_ahead: bool,
    frame_clock: FrameClock,
    /// The next frame's clouds, cast ahead (one per vehicle; `None` where the loan failed).
    /// Reused: no allocation per frame.
    ahead: Vec<Option<Cast<'p>>>,
    /// The same for fleet-hosted vehicles' seen lists.
    ahead_seen: Vec<Option<SeenCast<'p>>>,
    /// Whether the source was stepped for `ahead`.
    stepped_ahead: bool,
    /// When to cast ahead (see `cast_ahead_at_ns`), and how long the last batch took.
    cast_at_ns: Option<u64>,
    last_batch_ns: u64,
}

impl<'p> WorldLoop<'p> {
    /// Waits for the frame interval (or the cast-ahead time, which ends the wait first):
    /// Some(whether the interval ticked), None on a stop request.
    fn wait(
        &mut self,
        ws: &WaitSet<transport::IpcService>,
        interval: &WaitSetGuard<'_, '_, transport::IpcService>,
    ) -> anyhow::Result<Option<bool>> {
        let mut ticked = true;
        let r = match self.cast_at_ns {
            Some(at_ns) => {
                ticked = false;
                let wait = Duration::from_nanos(at_ns.saturating_sub(self.sender.clock.now_ns()));
                ws.wait_and_process_once_with_timeout(
                    |id| {
                        ticked |= id.has_event_from(interval);
                        CallbackProgression::Continue
                    },
                    wait,
                )
            }
            None => ws.wait_and_process_once(|_| CallbackProgression::Continue),
        }
        .or_ws("world WaitSet failed")?;
        if should_stop(&r) {
            return Ok(None);
        }
        self.cast_at_ns = None;
        Ok(Some(ticked))
    }

    /// Steps the source to the next frame and casts its clouds before its tick.
    fn cast_ahead<W: WorldSource>(&mut self, world: &mut W) {
        let clock = self.sender.clock;
        let t0 = clock.now_ns();
        world.step();
        self.stepped_ahead = true;
        self.ahead.clear();
        for (v, out) in self.sender.ports.clouds.iter().enumerate() {
            self.ahead.push(self.sender.clouds.cast(world, v, out));
        }
        self.ahead_seen.clear();
        for (v, out) in self.sender.ports.seen.iter().enumerate() {
            self.ahead_seen
                .push(self.sender.clouds.cast_seen(world, v, out));
        }
        self.last_batch_ns = clock.now_ns().saturating_sub(t0);
    }

    /// The frame logic's answer to a tick, with the phase messages it calls for.
    fn wake<W: WorldSource>(&mut self, world: &W) -> Wake {
        let sender = self.sender;
        let done = if self.core.is_paused() {
            sender.ports.fl_done(sender.run_id)
        } else {
            None
        };
        // The frame last published (the source is one ahead of it after a cast-ahead).
        let published = world.frame() - u32::from(self.stepped_ahead);
        match self
            .core
            .on_wake(sender.clock.now_ns(), published, done.is_some())
        {
            WorldAction::Wait => Wake::Idle,
            WorldAction::End => Wake::End,
            WorldAction::Pause {
                last_frame,
                next_scenario_frame: next,
            } => {
                sender.phase(PHASE_FL_PAUSE, last_frame, next);
                tracing::info!(next_frame = next, "frame clock paused for the FL rounds");
                Wake::Idle
            }
            WorldAction::Frame {
                seq,
                advance,
                resumed,
            } => {
                if let Some(r) = resumed {
                    let paused_s = r.paused_ns as f64 / 1e9;
                    match r.reason {
                        ResumeReason::FlDone => {
                            tracing::info!(version = done, paused_s, "FL done; frame clock resumes")
                        }
                        ResumeReason::PauseLimit => tracing::warn!(
                            limit = ?self.core.pause_limit(),
                            "FL not done within the pause limit; resuming anyway"
                        ),
                    }
                    sender.phase(PHASE_TEST, r.last_frame, r.next_scenario_frame);
                }
                Wake::Frame(seq, advance)
            }
        }
    }

    /// Publishes frame `seq` of the (moved) source, and when to cast the next one ahead.
    fn publish<W: WorldSource>(&mut self, world: &mut W, seq: u64, capture_ns: u64) {
        let scenario_frame = world.frame();
        let base = FrameHeader {
            layout_hash: my_layout_hash(),
            scenario_frame,
            ..FrameHeader::new(self.sender.run_id, seq, capture_ns)
        };
        let training = self.core.learning() && self.lcfg.is_training_frame(scenario_frame);
        self.sender.frame(
            world,
            &base,
            training,
            self.perfect && training,
            &mut self.ahead,
            &mut self.ahead_seen,
        );
        if self.cast_ahead && self.core.next_wake_steps(scenario_frame) {
            self.cast_at_ns = Some(cast_ahead_at_ns(
                self.frame_clock.fusion_bound_at_ns(capture_ns),
                self.frame_clock.deadline_ns(capture_ns),
                self.last_batch_ns,
            ));
        }
    }
}

/// `invs-runtime node world --follow K`: vehicle K's host in a multi-host run. No frame clock
/// of its own: it follows the frame ticks that cross from the edge host, steps its own
/// instance of the (deterministic) simulator to each tick's scenario frame and publishes only
/// vehicle K's cloud, with the tick's frame number, run id and capture time, on this host.
/// The cloud is the one the single-host world would cast; it never leaves the host.
pub fn run_follower<W: WorldSource>(
    ctx: &NodeContext,
    k: u32,
    mut make: impl FnMut() -> anyhow::Result<W>,
) -> anyhow::Result<u64> {
    let clock = &*ctx.clock;
    let mut world = make()?;
    anyhow::ensure!(
        (k as usize) < world.num_intelligent(),
        "--follow {k}: the world has {} intelligent vehicles",
        world.num_intelligent()
    );
    let max_points = world.max_points_per_scan().max(1);
    let node = ctx.domain.node("world", true)?;
    let ticks = transport::tick_inlet(&node)?;
    let cloud = transport::points_outlet(&node, k, max_points)?;
    // Live FL: the training copy of this vehicle's cloud and, for perfect KD, its teacher
    // truth are made here too, by the same rule as the single-host world (`is_training_frame`
    // of the tick's scenario frame): clouds never leave the host, and the simulator's truth
    // is an oracle each host's instance has, not V2X traffic.
    let lcfg = &ctx.cfg.learning;
    let learning =
        WorldCore::new(ctx.cfg.scenario.frames, WorldOptions::default(), Some(lcfg)).learning();
    let perfect = learning && lcfg.kd_mode == invs_learning::KdMode::Perfect;
    let train = learning
        .then(|| transport::train_points_outlet(&node, k, max_points))
        .transpose()?;
    let teacher = perfect
        .then(|| transport::teacher_outlet(&node, k))
        .transpose()?;
    let ws = transport::waitset(true)?;
    let _guard = ws
        .attach_notification(ticks.listener())
        .or_ws("cannot attach the tick listener")?;
    let mut accept = Accept::run(ctx.run_id);
    let mut frames = 0u64;
    let mut skipped = 0u32;
    tracing::info!(vehicle = k, max_points, "world follower ready");
    loop {
        let r = ws
            .wait_and_process_once(|_| CallbackProgression::Continue)
            .or_ws("world follower WaitSet failed")?;
        if should_stop(&r) {
            break;
        }
        // The newest tick only: a late frame is not worth casting.
        let Ok(newest) = ticks.receive_newest() else {
            continue;
        };
        skipped += newest.older;
        let Some(s) = newest.sample else { continue };
        let tick = *s.user_header();
        drop(s);
        if !accept.admits_adopting(&tick) {
            continue;
        }
        let target = tick.scenario_frame;
        if world.frame() > target {
            // The scenario started over (repeat, or a restarted world on the edge host).
            drop(world);
            world = make()?;
        }
        while world.frame() < target {
            world.step();
        }
        let sender = CloudSender { clock, max_points };
        let base = FrameHeader {
            skipped_stale: std::mem::take(&mut skipped),
            ..tick
        };
        let training = learning && lcfg.is_training_frame(target);
        if training && let Some(t) = &teacher {
            sender.teacher(&mut world, k as usize, t, &base);
        }
        let copy_to = if training { train.as_ref() } else { None };
        if let Some(c) = sender.cast(&mut world, k as usize, &cloud) {
            sender.send(&world, k as usize, c, copy_to, &base);
        }
        frames += 1;
    }
    tracing::info!(frames, "world follower stopped");
    Ok(frames)
}

/// Casts and publishes one cloud (the world and its followers).
struct CloudSender<'a> {
    clock: &'a dyn Clock,
    max_points: usize,
}

/// Publishes the world's samples (the frame path allocates nothing).
struct Sender<'a> {
    clock: &'a dyn Clock,
    ports: &'a WorldPorts,
    run_id: u64,
    /// The clouds' half, shared with the world follower.
    clouds: CloudSender<'a>,
    period_ns: u64,
    /// Intelligent vehicles K (also when this world publishes no clouds).
    k: u32,
}

impl Sender<'_> {
    fn phase(&self, phase: u32, last: u64, next: u32) {
        let Some(out) = &self.ports.phase else { return };
        let msg = PhaseMsg {
            layout_hash: my_layout_hash(),
            run_id: self.run_id,
            send_ns: self.clock.now_ns(),
            last_frame: last,
            phase,
            next_scenario_frame: next,
        };
        let header = FrameHeader {
            layout_hash: my_layout_hash(),
            ..FrameHeader::new(self.run_id, last, 0)
        };
        if let Err(e) = out.send_value(msg, header) {
            tracing::warn!("cannot publish the phase: {e}");
        }
    }

    /// One frame: the tick, teacher lists (`teacher`), every cloud (with its training copy
    /// when `training`) and the truth. Clouds cast ahead are taken from `ahead` (emptied);
    /// the others are cast now.
    fn frame<'p, W: WorldSource>(
        &'p self,
        world: &mut W,
        base: &FrameHeader,
        training: bool,
        teacher: bool,
        ahead: &mut Vec<Option<Cast<'p>>>,
        ahead_seen: &mut Vec<Option<SeenCast<'p>>>,
    ) {
        let p = self.ports;
        // The tick first: the edge opens the frame before any list can arrive.
        let tick = FrameTick {
            period_ns: self.period_ns,
            num_vehicles: self.k,
            _reserved: 0,
        };
        let h = FrameHeader {
            send_ns: self.clock.now_ns(),
            ..*base
        };
        let _ = p.tick.send_value(tick, h);
        // The teacher's truth goes out before the clouds, so a vehicle has it when it keeps
        // the cloud (only on training frames; nothing else reads it).
        if teacher {
            for (v, out) in p.teachers.iter().enumerate() {
                self.clouds.teacher(world, v, out, base);
            }
        }
        for (v, out) in p.clouds.iter().enumerate() {
            let copy_to = if training {
                p.train_clouds.get(v)
            } else {
                None
            };
            let cast = ahead.get_mut(v).and_then(Option::take);
            if let Some(c) = cast.or_else(|| self.clouds.cast(world, v, out)) {
                self.clouds.send(world, v, c, copy_to, base);
            }
        }
        ahead.clear();
        for (v, out) in p.seen.iter().enumerate() {
            let cast = ahead_seen.get_mut(v).and_then(Option::take);
            if let Some(c) = cast.or_else(|| self.clouds.cast_seen(world, v, out)) {
                self.clouds.send_seen(world, v, c, base);
            }
        }
        ahead_seen.clear();
        if let Ok(mut s) = p.truth.loan_zeroed() {
            world.truth(s.payload_mut());
            let count = s.payload().count;
            *s.user_header_mut() = FrameHeader {
                count,
                send_ns: self.clock.now_ns(),
                ..*base
            };
            let _ = s.send();
        }
    }
}

impl CloudSender<'_> {
    /// Vehicle `v`'s coarse visibility cast into a sample loaned from `out`; `None` (logged)
    /// when no sample can be loaned.
    fn cast_seen<'p, W: WorldSource>(
        &self,
        world: &mut W,
        v: usize,
        out: &'p transport::SeenOutlet,
    ) -> Option<SeenCast<'p>> {
        let t0 = self.clock.now_ns();
        let mut sample = match out.loan_zeroed() {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!(vehicle = v, "cannot loan a seen sample: {e}");
                return None;
            }
        };
        world.seen(v, sample.payload_mut());
        Some(SeenCast {
            sample,
            cast_ns: self.clock.now_ns().saturating_sub(t0),
        })
    }

    /// Stamps and sends vehicle `v`'s seen list as its cloud would be (pose, frame, capture
    /// time; `proc_ns` = the visibility cast).
    fn send_seen<W: WorldSource>(
        &self,
        world: &W,
        v: usize,
        cast: SeenCast<'_>,
        base: &FrameHeader,
    ) {
        let SeenCast {
            mut sample,
            cast_ns,
        } = cast;
        let count = sample.payload().count;
        *sample.user_header_mut() = FrameHeader {
            vehicle_id: v as u32,
            count,
            proc_ns: cast_ns,
            world_from_vehicle: pose_to_msg(&world.reported_world_from_vehicle(v)),
            send_ns: self.clock.now_ns(),
            ..*base
        };
        if let Err(e) = sample.send() {
            tracing::warn!(vehicle = v, "cannot send a seen list: {e}");
        }
    }

    fn teacher<W: WorldSource>(
        &self,
        world: &mut W,
        v: usize,
        out: &transport::TeacherOutlet,
        base: &FrameHeader,
    ) {
        let Ok(mut s) = out.loan_zeroed() else {
            tracing::warn!(vehicle = v, "cannot loan a teacher sample");
            return;
        };
        world.teacher(v, s.payload_mut());
        let count = s.payload().count;
        *s.user_header_mut() = FrameHeader {
            vehicle_id: v as u32,
            count,
            send_ns: self.clock.now_ns(),
            ..*base
        };
        let _ = s.send();
    }

    /// Casts vehicle `v`'s LiDAR into a sample loaned from `out`; `None` (logged) when no
    /// sample can be loaned.
    fn cast<'p, W: WorldSource>(
        &self,
        world: &mut W,
        v: usize,
        out: &'p transport::PointsOutlet,
    ) -> Option<Cast<'p>> {
        let t0 = self.clock.now_ns();
        // Only an in-order, gap-free prefix counts, so the count is exactly what was written; a
        // source that reports more points than it promised loses the excess.
        let loaned = out.loan_slice_with(self.max_points, |w| {
            let reported = world.scan(v, |i, [x, y, z, intensity]| {
                if i == w.len() {
                    w.push(Point::new(x, y, z, intensity));
                }
            });
            (reported, w.len())
        });
        let (sample, (reported, n)) = match loaned {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!(vehicle = v, "cannot loan a cloud sample: {e}");
                return None;
            }
        };
        if reported != n {
            tracing::debug!(
                vehicle = v,
                reported,
                written = n,
                "scan count differs from sink calls"
            );
        }
        Some(Cast {
            sample,
            points: n,
            raycast_ns: self.clock.now_ns().saturating_sub(t0),
        })
    }

    /// Stamps and sends a cast cloud (its training copy first, when `train`).
    fn send<W: WorldSource>(
        &self,
        world: &W,
        v: usize,
        cast: Cast<'_>,
        train: Option<&transport::PointsOutlet>,
        base: &FrameHeader,
    ) {
        let Cast {
            mut sample,
            points: n,
            raycast_ns,
        } = cast;
        *sample.user_header_mut() = FrameHeader {
            vehicle_id: v as u32,
            count: n as u32,
            proc_ns: raycast_ns,
            world_from_vehicle: pose_to_msg(&world.reported_world_from_vehicle(v)),
            send_ns: self.clock.now_ns(),
            ..*base
        };
        // The training copy goes first, so a vehicle woken by the cloud finds it queued.
        if let Some(t) = train
            && let Err(e) = t.send_slice(&sample.payload()[..n], *sample.user_header())
        {
            tracing::warn!(vehicle = v, "cannot send a training cloud: {e}");
        }
        if let Err(e) = sample.send() {
            tracing::warn!(vehicle = v, "cannot send a cloud: {e}");
        }
    }
}

/// One vehicle's cloud, cast into its loaned sample and not sent yet.
struct Cast<'p> {
    sample: transport::Loan<'p, [Point], FrameHeader>,
    points: usize,
    /// How long the cast took (the cloud header's `proc_ns`).
    raycast_ns: u64,
}

/// One noise-model vehicle's seen list, cast into its loaned sample and not sent yet.
struct SeenCast<'p> {
    sample: transport::Loan<'p, SeenList, FrameHeader>,
    cast_ns: u64,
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

#[cfg(test)]
mod tests {
    use super::*;
    use invs_transport::clock::ManualClock;
    use std::time::Duration;

    const PERIOD: Duration = Duration::from_millis(50);

    #[test]
    fn the_cast_ahead_starts_at_the_bound_unless_it_would_overrun_the_tick() {
        const MS: u64 = 1_000_000;
        // Casts that fit between the bound and the tick start at the bound.
        assert_eq!(cast_ahead_at_ns(45 * MS, 50 * MS, 2 * MS), 45 * MS);
        assert_eq!(cast_ahead_at_ns(35 * MS, 50 * MS, 0), 35 * MS);
        // Ten casts of 0.5 ms after a 45 ms bound: started early enough to end 0.5 ms before it.
        assert_eq!(cast_ahead_at_ns(45 * MS, 50 * MS, 5 * MS), 44 * MS + MS / 2);
        // A batch longer than the frame: at once (the wait is then zero).
        assert_eq!(cast_ahead_at_ns(45 * MS, 50 * MS, 60 * MS), 0);
    }

    fn learning(end: u32) -> LearningConfig {
        LearningConfig {
            enabled: true,
            train_frames_end: end,
            rounds: 2,
            round_timeout_s: 10.0,
            ..LearningConfig::default()
        }
    }

    /// Drives `core` as the shell does, with a source that steps one frame per `Step`.
    struct Driver {
        core: WorldCore,
        clock: ManualClock,
        frame: u32,
    }

    impl Driver {
        fn new(core: WorldCore) -> Self {
            Self {
                core,
                clock: ManualClock::new(1_000_000_000),
                frame: 0,
            }
        }
        fn wake(&mut self, fl_done: bool) -> WorldAction {
            self.clock.advance(PERIOD);
            let a = self.core.on_wake(self.clock.now_ns(), self.frame, fl_done);
            if let WorldAction::Frame { advance, .. } = a {
                match advance {
                    Advance::Stay => {}
                    Advance::Step => self.frame += 1,
                    Advance::Restart => self.frame = 0,
                }
            }
            a
        }
        fn frame(&mut self) -> (u64, Advance) {
            match self.wake(false) {
                WorldAction::Frame {
                    seq,
                    advance,
                    resumed: None,
                } => (seq, advance),
                a => panic!("expected a frame, got {a:?}"),
            }
        }
    }

    #[test]
    fn frames_run_to_the_scenario_end_or_repeat() {
        let opts = WorldOptions {
            first_seq: 7,
            repeat: false,
            ..Default::default()
        };
        let mut d = Driver::new(WorldCore::new(3, opts, None));
        assert!(!d.core.learning());
        assert_eq!(d.frame(), (7, Advance::Stay));
        assert_eq!(d.frame(), (8, Advance::Step));
        assert_eq!(d.frame(), (9, Advance::Step));
        assert_eq!(d.wake(false), WorldAction::End);
        assert_eq!(d.core.next_seq(), 10);

        let opts = WorldOptions {
            first_seq: 0,
            repeat: true,
            ..Default::default()
        };
        let mut d = Driver::new(WorldCore::new(2, opts, None));
        let got: Vec<_> = (0..5).map(|_| d.frame()).collect();
        use Advance::*;
        let want = [(0, Stay), (1, Step), (2, Restart), (3, Step), (4, Restart)];
        assert_eq!(got, want, "sequence numbers go on across repeats");
    }

    #[test]
    fn the_world_pauses_before_train_frames_end_and_resumes_on_fl_done() {
        let l = learning(3);
        let mut d = Driver::new(WorldCore::new(10, WorldOptions::default(), Some(&l)));
        assert!(d.core.learning());
        for f in 0..3 {
            assert_eq!(d.frame().0, f);
        }
        // Frame 2 went out; frame 3 is the first test frame: the clock pauses.
        assert_eq!(
            d.wake(false),
            WorldAction::Pause {
                last_frame: 2,
                next_scenario_frame: 3
            }
        );
        assert!(d.core.is_paused());
        for _ in 0..10 {
            assert_eq!(d.wake(false), WorldAction::Wait);
        }
        let WorldAction::Frame {
            seq: 3,
            advance: Advance::Step,
            resumed: Some(r),
        } = d.wake(true)
        else {
            panic!("FL_DONE resumes at once with the next frame");
        };
        assert_eq!(r.reason, ResumeReason::FlDone);
        assert_eq!(r.paused_ns, 11 * PERIOD.as_nanos() as u64);
        assert_eq!((r.last_frame, r.next_scenario_frame), (2, 3));
        assert_eq!(d.frame, 3);
        // Only one pause per run.
        assert_eq!(d.frame().0, 4);
    }

    #[test]
    fn a_pause_that_times_out_resumes_anyway() {
        let l = learning(2);
        let mut d = Driver::new(WorldCore::new(10, WorldOptions::default(), Some(&l)));
        assert_eq!(
            d.core.pause_limit(),
            Duration::from_secs(140),
            "2 × 10 s + 120 s"
        );
        d.frame();
        d.frame();
        assert!(matches!(d.wake(false), WorldAction::Pause { .. }));
        d.clock.advance(Duration::from_secs(140) - PERIOD);
        assert_eq!(
            d.wake(false),
            WorldAction::Wait,
            "exactly at the limit: still paused"
        );
        let WorldAction::Frame {
            resumed: Some(r), ..
        } = d.wake(false)
        else {
            panic!("past the limit the clock resumes");
        };
        assert_eq!(r.reason, ResumeReason::PauseLimit);
        assert!(!d.core.is_paused());
    }

    #[test]
    fn learning_that_leaves_no_test_frames_never_pauses() {
        let mut l = learning(5);
        let mut d = Driver::new(WorldCore::new(5, WorldOptions::default(), Some(&l)));
        assert!(!d.core.learning());
        for _ in 0..5 {
            d.frame();
        }
        assert_eq!(d.wake(false), WorldAction::End);
        l.enabled = false;
        assert!(!WorldCore::new(50, WorldOptions::default(), Some(&l)).learning());
        // A pause due before the first frame is not taken (the first frame opens the run).
        let l = learning(1);
        let mut d = Driver::new(WorldCore::new(5, WorldOptions::default(), Some(&l)));
        assert_eq!(d.frame().0, 0);
        assert!(matches!(
            d.wake(false),
            WorldAction::Pause { last_frame: 0, .. }
        ));
    }

    /// The cast-ahead is only taken when the next wake-up plainly steps: never before the
    /// scenario's end, a repeat, the FL pause or while paused.
    #[test]
    fn next_wake_steps_predicts_the_next_action() {
        let cases: [(u32, bool, Option<u32>); 4] = [
            (6, false, None),
            (4, true, None),
            (10, false, Some(4)),
            (10, true, Some(1)),
        ];
        for (frames, repeat, pause) in cases {
            let l = pause.map(learning);
            let opts = WorldOptions {
                repeat,
                ..Default::default()
            };
            let mut d = Driver::new(WorldCore::new(frames, opts, l.as_ref()));
            for i in 0..3 * frames {
                let predicted = d.core.next_wake_steps(d.frame);
                // Resume on the 3rd wake-up of a pause, to see predictions while paused too.
                let fl_done = d.core.is_paused() && i % 3 == 0;
                let a = d.wake(fl_done);
                let plain_step = matches!(
                    a,
                    WorldAction::Frame {
                        advance: Advance::Step,
                        resumed: None,
                        ..
                    }
                );
                assert_eq!(
                    predicted, plain_step,
                    "frames {frames}, repeat {repeat}, pause {pause:?}, wake {i}: {a:?}"
                );
                if a == WorldAction::End {
                    break;
                }
            }
        }
    }
}
