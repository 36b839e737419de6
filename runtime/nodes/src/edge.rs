//! The edge node: waits for the K object lists of a frame (blocking WaitSet, woken by the
//! fusion bound), fuses when all are in or at the bound, whichever is first, and publishes
//! the global map. Up to [`OPEN_FRAMES`] frames wait at once and are fused oldest first, so an
//! edge that falls a period behind publishes every map (late) rather than dropping one. Lists
//! for a frame already fused are late: dropped and counted. Malformed
//! lists and objects are rejected and counted; nothing a peer sends can crash the edge.
//!
//! [`EdgeCore`] is the frame logic without iceoryx2 (unit-tested); [`run`] is the process loop.

use super::{NodeContext, detection_from_msg, pose_from_msg};
use anyhow::Context;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetGuard;
use invs_fusion::{FusedMap, Fuser, Method};
use invs_geometry::{Detection, Pose};
use invs_msgs::{
    FrameHeader, GLOBAL_MAP_CAPACITY, GlobalMap, MAX_VEHICLES, MapHeader, MapObject,
    OBJECT_LIST_CAPACITY, ObjectList, VehicleMask,
};
use invs_transport::clock::{Clock, FrameClock, SystemClock};
use invs_transport::replay_clock::{ClockFollower, Step};
use invs_transport::should_stop;
use invs_transport::{self as transport, Accept, TransportError, WaitSetContext, my_layout_hash};
use std::sync::Arc;

#[derive(Debug, Clone)]
struct Slot {
    dets: Vec<Detection>,
    pose: Pose,
    transit_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct OpenFrame {
    frame: u64,
    scenario_frame: u32,
    run_id: u64,
    capture_ns: u64,
    bound_ns: u64,
    mask: VehicleMask,
}

/// Counters since the previous map (they go into its header) and in total.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EdgeCounters {
    pub late_lists: u64,
    pub rejected_objects: u64,
    pub rejected_lists: u64,
    pub skipped_frames: u64,
    pub maps: u64,
    pub fused_at_bound: u64,
}

/// What [`EdgeCore::fuse`] produced, for the map header.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuseOutcome {
    pub frame: u64,
    pub scenario_frame: u32,
    pub run_id: u64,
    pub capture_ns: u64,
    pub received_mask: VehicleMask,
    pub at_bound: bool,
    pub fusion_ns: u64,
    /// Bit k: vehicle k is a student in this frame (`invs_learning::student_mask`; fleets of
    /// up to [`STUDENT_RULE_VEHICLES`] only, 0 beyond).
    pub student_mask: u32,
}

/// Per vehicle, the run of global maps in a row that went out without its list (late or never
/// sent by the fusion bound): exactly what the report counts as `missing_lists`, which reads
/// each map's received mask. The edge logs a run once when it starts and once when it ends, so
/// the log and the report count the same lists.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ListGaps {
    /// Vehicle k: the first frame of its current run and the maps in it.
    open: Vec<Option<(u64, u64)>>,
    /// Lists missing from the maps published so far.
    pub total: u64,
}

/// A run of maps without a vehicle's list starting or ending ([`ListGaps::on_map`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GapEvent {
    Started {
        vehicle: usize,
        frame: u64,
    },
    /// `maps` maps from frame `first` on went out without the list; `back` is the first frame
    /// with it again (None: the run ended first).
    Ended {
        vehicle: usize,
        first: u64,
        maps: u64,
        back: Option<u64>,
    },
}

impl ListGaps {
    pub fn new(k: usize) -> Self {
        Self {
            open: vec![None; k],
            total: 0,
        }
    }

    /// A map for `frame` went out with the lists of `received_mask`.
    pub fn on_map(
        &mut self,
        frame: u64,
        received_mask: &VehicleMask,
        mut event: impl FnMut(GapEvent),
    ) {
        for (k, run) in self.open.iter_mut().enumerate() {
            let got = received_mask.contains(k);
            match (got, run.as_mut()) {
                (false, Some((_, maps))) => *maps += 1,
                (false, None) => {
                    *run = Some((frame, 1));
                    event(GapEvent::Started { vehicle: k, frame });
                }
                (true, Some(&mut (first, maps))) => {
                    *run = None;
                    event(GapEvent::Ended {
                        vehicle: k,
                        first,
                        maps,
                        back: Some(frame),
                    });
                }
                (true, None) => {}
            }
            self.total += !got as u64;
        }
    }

    /// The runs still open when the edge stops.
    pub fn finish(&mut self, mut event: impl FnMut(GapEvent)) {
        for (k, run) in self.open.iter_mut().enumerate() {
            if let Some((first, maps)) = run.take() {
                event(GapEvent::Ended {
                    vehicle: k,
                    first,
                    maps,
                    back: None,
                });
            }
        }
    }
}

/// Logs a [`GapEvent`]: the lists it names are the report's `missing_lists` (a list late at the
/// fusion bound is also in `late_lists` when it arrives).
fn log_gap(e: GapEvent) {
    match e {
        GapEvent::Started { vehicle, frame } => tracing::warn!(
            "vehicle_{vehicle}'s object list missing from the global map of frame {frame} \
             (late or not sent by the fusion bound)"
        ),
        GapEvent::Ended {
            vehicle,
            first,
            maps,
            back,
        } => {
            let back = back.map_or("until the edge stopped".into(), |f| {
                format!("back in the map of frame {f}")
            });
            tracing::warn!(
                "vehicle_{vehicle}'s object list missing from {maps} global map(s) in a row, \
                 from frame {first} on; {back}"
            )
        }
    }
}

/// The student rule (`invs_learning::student_mask`, a `u32` of sender bits) runs for fleets of
/// up to this many vehicles; live FL, which reads it, has at most
/// [`invs_msgs::MAX_FL_VEHICLES`].
pub const STUDENT_RULE_VEHICLES: usize = 32;

/// Frames the edge keeps open at once. An edge that was not scheduled for a period finds the
/// next tick before it fused the previous frame; it fuses both (the older one late) instead of
/// dropping the older, so a training frame still gets the map its EDFL labels come from. Only
/// a stall of this many periods skips a frame.
pub const OPEN_FRAMES: usize = 4;

/// The edge's frame logic: which lists belong to which frame, when to fuse, what to reject.
pub struct EdgeCore {
    k: usize,
    clock: FrameClock,
    fuser: Fuser,
    method: Method,
    pub fused: FusedMap,
    /// The lists of the frame fused last (its map header reads their transit times).
    slots: Vec<Slot>,
    /// Frames waiting for lists, oldest first, each with its lists (at most [`OPEN_FRAMES`]).
    open: Vec<(OpenFrame, Vec<Slot>)>,
    /// Recycled list sets: opening a frame never allocates.
    spare: Vec<Vec<Slot>>,
    last_done: Option<u64>,
    /// 0 until the first tick or list (nodes started by hand adopt the world's run id).
    pub run_id: u64,
    delta: EdgeCounters,
    pub total: EdgeCounters,
    /// The student rule's threshold (`[learning] student_l2_threshold`).
    pub student_l2_threshold: f32,
    /// Times the fusion (the system clock unless [`EdgeCore::with_clock`]).
    time: Arc<dyn Clock>,
}

impl EdgeCore {
    pub fn new(
        k: usize,
        clock: FrameClock,
        fusion: &invs_fusion::FusionConfig,
        run_id: u64,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(
            (1..=MAX_VEHICLES).contains(&k),
            "the edge supports 1..={MAX_VEHICLES} vehicles, got {k}"
        );
        let mut fuser = Fuser::new(fusion).context("invalid [fusion] section")?;
        fuser.reserve(k * OBJECT_LIST_CAPACITY, k);
        let mut fused = FusedMap::new();
        fused.reserve(k * OBJECT_LIST_CAPACITY, k);
        Ok(Self {
            k,
            clock,
            fuser,
            method: Method::ThreeStage,
            fused,
            slots: slot_set(k),
            open: Vec::with_capacity(OPEN_FRAMES + 1),
            spare: (0..OPEN_FRAMES).map(|_| slot_set(k)).collect(),
            last_done: None,
            run_id,
            delta: EdgeCounters::default(),
            total: EdgeCounters::default(),
            student_l2_threshold: invs_learning::LearningConfig::default().student_l2_threshold,
            time: SystemClock::shared(),
        })
    }

    /// Times the fusion with `clock` (a node's clock; a manual one in tests and replay).
    pub fn with_clock(mut self, clock: Arc<dyn Clock>) -> Self {
        self.time = clock;
        self
    }

    /// Opens `frame` unless it is old (fused already, or older than every open frame of a full
    /// window); a full window skips its oldest frame (counted). Returns the frame's index in
    /// `open`.
    fn open_frame(&mut self, h: &FrameHeader) -> Option<usize> {
        if self.last_done.is_some_and(|d| h.frame <= d) {
            return None;
        }
        if let Some(i) = self.open.iter().position(|(o, _)| o.frame == h.frame) {
            return Some(i);
        }
        if self.open.len() >= OPEN_FRAMES {
            if self.open[0].0.frame > h.frame {
                return None;
            }
            let (_, slots) = self.open.remove(0);
            self.spare.push(slots);
            self.delta.skipped_frames += 1;
            self.total.skipped_frames += 1;
        }
        let at = self.open.partition_point(|(o, _)| o.frame < h.frame);
        let slots = self.spare.pop().unwrap_or_else(|| slot_set(self.k));
        let o = OpenFrame {
            frame: h.frame,
            scenario_frame: h.scenario_frame,
            run_id: h.run_id,
            capture_ns: h.capture_ns,
            bound_ns: self.clock.fusion_bound_at_ns(h.capture_ns),
            mask: VehicleMask::EMPTY,
        };
        self.open.insert(at, (o, slots));
        Some(at)
    }

    fn accept_run(&mut self, h: &FrameHeader) -> bool {
        // A restarted world keeps the run id; another run on the same prefix does not.
        let mut accept = Accept::run(self.run_id);
        let ok = accept.admits_adopting(h);
        self.run_id = accept.run_id;
        ok
    }

    /// The world's tick for a frame.
    pub fn on_tick(&mut self, h: &FrameHeader) {
        if self.accept_run(h) {
            self.open_frame(h);
        }
    }

    fn reject_list(&mut self) {
        self.delta.rejected_lists += 1;
        self.total.rejected_lists += 1;
    }

    fn late(&mut self) {
        self.delta.late_lists += 1;
        self.total.late_lists += 1;
    }

    /// Vehicle `k`'s list, received at `recv_ns`.
    pub fn on_list(&mut self, k: usize, h: &FrameHeader, list: &ObjectList, recv_ns: u64) {
        if k >= self.k || !self.accept_run(h) || h.vehicle_id as usize != k {
            self.reject_list();
            return;
        }
        let count = h.count as usize;
        if count > OBJECT_LIST_CAPACITY || list.count as usize != count {
            self.reject_list();
            return;
        }
        let Some(i) = self.open_frame(h) else {
            self.late();
            return;
        };
        let (open, slots) = &mut self.open[i];
        // One list per vehicle and frame: a second one (a rogue peer on the vehicle's
        // service) would silently replace the first, so it is rejected and counted instead.
        if open.mask.contains(k) {
            self.reject_list();
            return;
        }
        open.mask.insert(k);
        let slot = &mut slots[k];
        slot.dets.clear();
        // The fuser validates every object (NaN, sizes, range) and counts rejections.
        slot.dets
            .extend(list.objects[..count].iter().map(detection_from_msg));
        slot.pose = pose_from_msg(&h.world_from_vehicle);
        slot.transit_ns = recv_ns.saturating_sub(h.send_ns);
    }

    /// The oldest open frame's fusion bound, if one is open.
    pub fn bound_ns(&self) -> Option<u64> {
        self.open.first().map(|(o, _)| o.bound_ns)
    }

    /// The oldest open frame has all its lists, or its bound has passed. (Frames are fused
    /// oldest first; call [`EdgeCore::fuse`] while this holds.)
    pub fn ready(&self, now_ns: u64) -> bool {
        self.open
            .first()
            .is_some_and(|(o, _)| self.all_in(o) || now_ns >= o.bound_ns)
    }

    /// Every vehicle's list of `o` is in (k < K ≤ MAX_VEHICLES: each has its bit).
    fn all_in(&self, o: &OpenFrame) -> bool {
        o.mask.count() as usize == self.k
    }

    /// Fuses the oldest open frame (call when [`EdgeCore::ready`]).
    pub fn fuse(&mut self, now_ns: u64) -> Option<FuseOutcome> {
        if self.open.is_empty() {
            return None;
        }
        let (o, slots) = self.open.remove(0);
        let done = std::mem::replace(&mut self.slots, slots);
        self.spare.push(done);
        let t0 = self.time.now_ns();
        self.fuser.begin();
        for k in 0..self.k {
            if o.mask.contains(k) {
                let s = &self.slots[k];
                self.fuser.add_vehicle(k as u32, &s.pose, &s.dets);
            }
        }
        let stats = self.fuser.finish(self.method, &mut self.fused);
        let fusion_ns = self.time.now_ns().saturating_sub(t0);
        // The same senders, in the same order, as went into the fuser.
        let student_mask = if self.k <= STUDENT_RULE_VEHICLES {
            invs_learning::student_mask(
                &self.fused,
                (0..self.k)
                    .filter(|&k| o.mask.contains(k))
                    .map(|k| (&self.slots[k].pose, self.slots[k].dets.as_slice())),
                self.student_l2_threshold,
            )
        } else {
            0
        };
        self.delta.rejected_objects += stats.rejected() as u64;
        self.total.rejected_objects += stats.rejected() as u64;
        let at_bound = !self.all_in(&o) && now_ns >= o.bound_ns;
        self.total.fused_at_bound += at_bound as u64;
        self.last_done = Some(o.frame);
        Some(FuseOutcome {
            frame: o.frame,
            scenario_frame: o.scenario_frame,
            run_id: o.run_id,
            capture_ns: o.capture_ns,
            received_mask: o.mask,
            at_bound,
            fusion_ns,
            student_mask,
        })
    }

    /// Writes the map header (and resets the per-map counters).
    pub fn header(&mut self, out: &FuseOutcome) -> MapHeader {
        let mut list_transit_ns = [0u64; MAX_VEHICLES];
        for (k, t) in list_transit_ns.iter_mut().enumerate().take(self.k) {
            if out.received_mask.contains(k) {
                *t = self.slots[k].transit_ns.max(1);
            }
        }
        let c = std::mem::take(&mut self.delta);
        self.total.maps += 1;
        let sat = |v: u64| v.min(u32::MAX as u64) as u32;
        MapHeader {
            layout_hash: my_layout_hash(),
            run_id: out.run_id,
            frame: out.frame,
            capture_ns: out.capture_ns,
            send_ns: 0,
            fusion_ns: out.fusion_ns,
            expected_lists: self.k as u32,
            received_lists: out.received_mask.count(),
            received_mask: out.received_mask.words[0] as u32,
            fused_at_bound: out.at_bound as u32,
            late_lists: sat(c.late_lists),
            rejected_objects: sat(c.rejected_objects),
            rejected_lists: sat(c.rejected_lists),
            skipped_frames: sat(c.skipped_frames),
            scenario_frame: out.scenario_frame,
            student_mask: out.student_mask,
            received: out.received_mask,
            list_transit_ns,
        }
    }

    /// Copies the fused objects into a map payload (at most [`GLOBAL_MAP_CAPACITY`]).
    pub fn write_map(&self, map: &mut GlobalMap) {
        let objs = self.fused.objects();
        let n = objs.len().min(GLOBAL_MAP_CAPACITY);
        map.count = n as u32;
        for (i, o) in objs[..n].iter().enumerate() {
            let mut mask = 0u32;
            let support = self.fused.support(o);
            for &v in support {
                mask |= 1 << (v & 31);
            }
            let b = &o.detection.bbox;
            map.objects[i] = MapObject {
                center_m: b.center_m.to_array(),
                size_m: b.size_m.to_array(),
                yaw_rad: b.yaw_rad,
                score: o.detection.score,
                support_mask: mask,
                support_count: o.num_members,
                id: i as u32,
                _reserved: 0,
            };
        }
    }
}

/// The edge's input ports.
struct EdgeInputs {
    tick: transport::TickInlet,
    lists: Vec<transport::ObjectsInlet>,
    phase: transport::PhaseInlet,
}

impl EdgeInputs {
    /// Hands every tick and list that arrived to the core (`fired`: only the lists of these
    /// vehicles, whose listeners woke the WaitSet — the others hold no new list, and at K in
    /// the hundreds reading every port on each of a frame's K wake-ups costs K² receives;
    /// `None`: every list, as a replay step does).
    fn drain(&self, core: &mut EdgeCore, clock: &dyn Clock, fired: Option<&[usize]>) {
        let _ = self.tick.for_each(|s| core.on_tick(s.user_header()));
        let mut take = |v: usize| {
            let Some(l) = self.lists.get(v) else { return };
            if let Err(e) =
                l.for_each(|s| core.on_list(v, s.user_header(), s.payload(), clock.now_ns()))
            {
                tracing::warn!(vehicle = v, "receive failed: {e}");
            }
        };
        match fired {
            Some(vs) => vs.iter().for_each(|&v| take(v)),
            None => (0..self.lists.len()).for_each(take),
        }
    }

    /// Whether the world's newest phase of this run is the FL pause (history 1: a restarted
    /// edge sees a pause still in progress and runs it anew). Adopts the run id of a pause.
    fn fl_pause(&self, core: &mut EdgeCore) -> bool {
        let mut pause = false;
        let _ = self.phase.for_each(|s| {
            let p = s.payload();
            pause = Accept::run(core.run_id).admits(p) && p.phase == invs_msgs::PHASE_FL_PAUSE;
            if pause && core.run_id == 0 {
                core.run_id = p.run_id;
            }
        });
        pause
    }
}

fn slot_set(k: usize) -> Vec<Slot> {
    (0..k)
        .map(|_| Slot {
            dets: Vec::with_capacity(OBJECT_LIST_CAPACITY),
            pose: Pose::IDENTITY,
            transit_ns: 0,
        })
        .collect()
}

/// `invs-runtime node edge`: runs until SIGINT/SIGTERM.
pub fn run(ctx: &NodeContext) -> anyhow::Result<EdgeCounters> {
    let cfg = &ctx.cfg;
    let k = cfg.traffic.intelligent_vehicles as usize;
    invs_transport::limits::prepare_for_vehicles(
        k,
        invs_transport::limits::FILES_PER_READ_VEHICLE,
    )?;
    let frame_clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);
    let node = ctx.domain.node("edge", true)?;
    // `node --replay-clock`: time is the replayer's, step by step (replay_clock.rs).
    let (follower, clock_arc) = ClockFollower::for_node(&node, ctx.replay_clock, &ctx.clock)?;
    let clock = &*clock_arc;
    let mut core =
        EdgeCore::new(k, frame_clock, &cfg.fusion, ctx.run_id)?.with_clock(Arc::clone(&clock_arc));
    core.student_l2_threshold = cfg.learning.student_l2_threshold;

    let inputs = EdgeInputs {
        tick: transport::tick_inlet(&node)?,
        lists: (0..k as u32)
            .map(|v| transport::objects_inlet(&node, v))
            .collect::<Result<Vec<_>, TransportError>>()?,
        phase: transport::phase_inlet(&node)?,
    };
    let map = transport::map_outlet(&node)?;
    // Federated rounds run here while the world is paused (`[learning] enabled`). Not in a
    // replay: no vehicle uploads there (the recorded rounds' models are in the recording); the
    // pause still fuses the open frames, as the recorded edge did before its rounds.
    let mut fl = if cfg.learning.enabled && follower.is_none() {
        Some(super::fl_edge::FlEdge::open(
            cfg,
            &node,
            Arc::clone(&clock_arc),
        )?)
    } else {
        None
    };
    let pauses = fl.is_some() || (cfg.learning.enabled && follower.is_some());
    // A restart after the rounds: the final g is offered again, and no second phase is run.
    let fl_done = fl
        .as_mut()
        .and_then(|f| f.restore_final(&ctx.domain.state_dir(), ctx.run_id))
        .is_some();

    let ws = transport::waitset(true)?;
    let wakes = attach_wakes(&ws, &inputs, follower.as_ref())?;
    if let Some(f) = &follower {
        f.ready()?;
    }
    tracing::info!(vehicles = k, replay = follower.is_some(), "edge ready");

    // List attachment id → vehicle.
    let list_ids = transport::AttachmentIndex::new(&wakes.lists);
    let mut fired: Vec<usize> = Vec::with_capacity(k);
    let mut st = EdgeLoop {
        core,
        map,
        clock,
        gaps: ListGaps::new(k),
        fl,
        fl_done,
        pauses,
        history_offered_ns: 0,
    };
    loop {
        let timeout = match (&follower, st.core.bound_ns()) {
            (Some(_), _) => invs_transport::REPLAY_POLL,
            (None, Some(b)) => FrameClock::until(b, clock.now_ns()),
            (None, None) => frame_clock.period() * 2,
        };
        fired.clear();
        let r = ws
            .wait_and_process_once_with_timeout(
                |id| {
                    if let Some(v) = list_ids.get(&id) {
                        fired.push(v);
                    }
                    CallbackProgression::Continue
                },
                timeout,
            )
            .or_ws("edge WaitSet failed")?;
        if should_stop(&r) {
            break;
        }
        // Replayed: a wake-up without a new step is not the replayer's and changes nothing; a
        // delivery step only hands the inputs over (replay_clock.rs says why).
        let decide = match follower.as_ref().map(|f| f.step()) {
            None => true,
            Some(None) => continue,
            Some(Some(step)) => step == Step::Wake,
        };
        let only = follower.is_none().then_some(fired.as_slice());
        inputs.drain(&mut st.core, clock, only);
        let now = clock.now_ns();
        if decide {
            st.fuse_due(now);
            if !st.learning(&inputs, now, &node, &ctx.domain)? {
                break;
            }
        }
        if let Some(f) = &follower {
            f.done()?;
        }
    }
    st.gaps.finish(log_gap);
    tracing::info!(core.total = ?st.core.total, missing_lists = st.gaps.total, "edge stopped");
    Ok(st.core.total)
}

type Guard<'w, 'a> = WaitSetGuard<'w, 'a, transport::IpcService>;

/// What wakes the edge. Live: ticks, lists and the phase; replayed: only the replayer's steps
/// (it sends a step's inputs before the step).
struct Wakes<'w, 'a> {
    _tick: Option<Guard<'w, 'a>>,
    _phase: Option<Guard<'w, 'a>>,
    lists: Vec<Guard<'w, 'a>>,
    _step: Option<Guard<'w, 'a>>,
}

fn attach_wakes<'w, 'a>(
    ws: &'w WaitSet<transport::IpcService>,
    inputs: &'a EdgeInputs,
    follower: Option<&'a ClockFollower>,
) -> anyhow::Result<Wakes<'w, 'a>> {
    Ok(match follower {
        None => {
            let tick = ws
                .attach_notification(inputs.tick.listener())
                .or_ws("cannot attach the tick listener")?;
            let phase = ws
                .attach_notification(inputs.phase.listener())
                .or_ws("cannot attach the phase listener")?;
            // No per-list deadlines: a WaitSet deadline resets only when the WaitSet itself
            // sees that listener fire, and `drain` takes every vehicle's lists after any
            // wake-up, so it "missed" lists that had arrived. Missing lists are logged from
            // the maps instead (`ListGaps`), as the report counts them.
            let lists = inputs
                .lists
                .iter()
                .map(|l| ws.attach_notification(l.listener()))
                .collect::<Result<Vec<_>, _>>()
                .or_ws("cannot attach a list listener")?;
            Wakes {
                _tick: Some(tick),
                _phase: Some(phase),
                lists,
                _step: None,
            }
        }
        Some(f) => {
            let step = ws
                .attach_notification(f.listener())
                .or_ws("cannot attach the replay clock listener")?;
            Wakes {
                _tick: None,
                _phase: None,
                lists: Vec::new(),
                _step: Some(step),
            }
        }
    })
}

/// The edge loop's state: the frame logic, the map port, the list gaps and the FL rounds.
struct EdgeLoop<'a> {
    core: EdgeCore,
    map: transport::MapOutlet,
    clock: &'a dyn Clock,
    gaps: ListGaps,
    fl: Option<super::fl_edge::FlEdge>,
    /// The rounds ran (or a restart found them done): no second phase.
    fl_done: bool,
    /// The world's FL pause fuses the open frames (live FL, or its replay).
    pauses: bool,
    history_offered_ns: u64,
}

impl EdgeLoop<'_> {
    /// Publishes the map of `out` and notes which lists it lacked.
    fn emit(&mut self, out: &FuseOutcome) {
        if publish(&self.map, &mut self.core, out, self.clock) {
            self.gaps.on_map(out.frame, &out.received_mask, log_gap);
        }
    }

    /// Fuses every frame due at `now`, oldest first; after a stall several may be due at once.
    fn fuse_due(&mut self, now: u64) {
        while self.core.ready(now)
            && let Some(out) = self.core.fuse(now)
        {
            self.emit(&out);
        }
    }

    /// g and the FL status for nodes that joined (every 100 ms), and on the world's FL pause the
    /// last training frames fused and the rounds run. false: terminated during the rounds.
    fn learning(
        &mut self,
        inputs: &EdgeInputs,
        now: u64,
        node: &Node<transport::IpcService>,
        domain: &invs_transport::Domain,
    ) -> anyhow::Result<bool> {
        if let Some(f) = &self.fl
            && now >= self.history_offered_ns + 100_000_000
        {
            self.history_offered_ns = now;
            f.offer_history();
        }
        if inputs.fl_pause(&mut self.core) && !self.fl_done && self.pauses {
            // The world's clock is paused: the last training frames are fused and published.
            while self.core.ready(u64::MAX)
                && let Some(out) = self.core.fuse(self.clock.now_ns())
            {
                self.emit(&out);
            }
            self.fl_done = true;
            if let Some(f) = self.fl.as_mut()
                && f.run_phase(node, domain, self.core.run_id)?
                    == super::fl_edge::PhaseEnd::Terminated
            {
                return Ok(false);
            }
        }
        Ok(true)
    }
}

/// Publishes the map of `out`; whether it went out.
fn publish(
    map: &transport::MapOutlet,
    core: &mut EdgeCore,
    out: &FuseOutcome,
    clock: &dyn Clock,
) -> bool {
    let mut header = core.header(out);
    let mut s = match map.loan_zeroed() {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!("cannot loan a map sample: {e}");
            return false;
        }
    };
    core.write_map(s.payload_mut());
    header.send_ns = clock.now_ns();
    *s.user_header_mut() = header;
    match s.send() {
        Ok(_) => true,
        Err(e) => {
            tracing::warn!("cannot send the global map: {e}");
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_msgs::{LAYOUT_HASH, ObjectMsg};

    fn core(k: usize) -> EdgeCore {
        EdgeCore::new(
            k,
            FrameClock::new(20.0, 35.0),
            &invs_fusion::FusionConfig::default(),
            9,
        )
        .unwrap()
    }

    fn tick(frame: u64, capture_ns: u64) -> FrameHeader {
        FrameHeader::new(9, frame, capture_ns)
    }

    fn list(
        k: u32,
        frame: u64,
        capture_ns: u64,
        objs: &[ObjectMsg],
    ) -> (FrameHeader, Box<ObjectList>) {
        let mut l = Box::new(ObjectList {
            count: objs.len() as u32,
            _reserved: 0,
            objects: [ObjectMsg::default(); OBJECT_LIST_CAPACITY],
        });
        l.objects[..objs.len()].copy_from_slice(objs);
        let h = FrameHeader {
            vehicle_id: k,
            count: objs.len() as u32,
            send_ns: capture_ns + 10,
            world_from_vehicle: super::super::pose_to_msg(&Pose::new(
                10.0 * k as f64,
                0.0,
                0.0,
                0.0,
            )),
            ..FrameHeader::new(9, frame, capture_ns)
        };
        (h, l)
    }

    fn car(x: f32, score: f32) -> ObjectMsg {
        ObjectMsg {
            center_m: [x, 0.0, 0.8],
            size_m: [4.5, 1.9, 1.6],
            yaw_rad: 0.0,
            score,
            id: 0,
            _reserved: 0,
        }
    }

    #[test]
    fn fuses_when_all_lists_are_in() {
        let mut c = core(2);
        c.on_tick(&tick(1, 1_000));
        let (h, l) = list(0, 1, 1_000, &[car(20.0, 0.9)]);
        c.on_list(0, &h, &l, 2_000);
        assert!(!c.ready(2_000));
        // Vehicle 1 sits 10 m further along x, so the same car is at x = 10 in its frame.
        let (h, l) = list(1, 1, 1_000, &[car(10.0, 0.7)]);
        c.on_list(1, &h, &l, 2_000);
        assert!(c.ready(2_000));
        let out = c.fuse(2_000).unwrap();
        assert_eq!(out.received_mask, VehicleMask::from_u32(0b11));
        assert!(!out.at_bound);
        assert_eq!(c.fused.objects().len(), 1, "one car seen by both");
        let hdr = c.header(&out);
        assert_eq!(hdr.list_transit_ns[0], 1_000 - 10);
        let mut m = Box::new(GlobalMap {
            count: 0,
            _reserved: 0,
            objects: [MapObject::default(); GLOBAL_MAP_CAPACITY],
        });
        c.write_map(&mut m);
        assert_eq!(m.count, 1);
        assert_eq!(m.objects[0].support_mask, 0b11);
    }

    #[test]
    fn the_header_names_the_students() {
        let mut c = core(3);
        c.on_tick(&tick(1, 1_000));
        // One car at world x = 30 (vehicle k sits at x = 10k); vehicle 2 sees it 1 m too long.
        for (k, len) in [(0u32, 4.5f32), (1, 4.6), (2, 5.5)] {
            let obj = ObjectMsg {
                size_m: [len, 1.9, 1.6],
                ..car(30.0 - 10.0 * k as f32, 0.8)
            };
            let (h, l) = list(k, 1, 1_000, &[obj]);
            c.on_list(k as usize, &h, &l, 2_000);
        }
        let out = c.fuse(2_000).unwrap();
        assert_eq!(c.fused.objects().len(), 1);
        // Fused length 4.87: vehicles 0 and 1 are within 0.5 of it, vehicle 2 is 0.63 off.
        assert_eq!(out.student_mask, 0b100);
        assert_eq!(c.header(&out).student_mask, 0b100);
        c.student_l2_threshold = 0.3;
        c.on_tick(&tick(2, 2_000));
        for (k, len) in [(0u32, 4.5f32), (1, 4.6), (2, 5.5)] {
            let obj = ObjectMsg {
                size_m: [len, 1.9, 1.6],
                ..car(30.0 - 10.0 * k as f32, 0.8)
            };
            let (h, l) = list(k, 2, 2_000, &[obj]);
            c.on_list(k as usize, &h, &l, 3_000);
        }
        assert_eq!(c.fuse(3_000).unwrap().student_mask, 0b101);
    }

    #[test]
    fn the_bound_fuses_partial_frames_and_later_lists_are_late() {
        let mut c = core(2);
        c.on_tick(&tick(1, 0));
        let (h, l) = list(0, 1, 0, &[car(20.0, 0.9)]);
        c.on_list(0, &h, &l, 1_000);
        assert!(!c.ready(34_999_999));
        assert!(c.ready(35_000_000));
        let out = c.fuse(35_000_000).unwrap();
        assert!(out.at_bound);
        assert_eq!(out.received_mask, VehicleMask::from_u32(0b01));
        let (h, l) = list(1, 1, 0, &[car(10.0, 0.9)]);
        c.on_list(1, &h, &l, 36_000_000);
        assert_eq!(c.total.late_lists, 1);
        assert!(
            c.bound_ns().is_none(),
            "a late list does not reopen its frame"
        );
        let hdr = c.header(&out);
        assert_eq!(hdr.late_lists, 1);
        assert_eq!(c.header(&out).late_lists, 0, "per-map counters reset");
    }

    #[test]
    fn malformed_lists_and_objects_are_rejected_and_counted() {
        let mut c = core(1);
        c.on_tick(&tick(1, 0));
        let mut nan = car(5.0, 0.9);
        nan.center_m[1] = f32::NAN;
        let mut huge = car(8.0, 0.9);
        huge.size_m[0] = 1e6;
        let mut neg = car(9.0, 0.9);
        neg.size_m[2] = -1.0;
        let (h, l) = list(0, 1, 0, &[car(20.0, 0.9), nan, huge, neg]);
        c.on_list(0, &h, &l, 10);
        let _ = c.fuse(10).unwrap();
        assert_eq!(c.total.rejected_objects, 3);
        assert_eq!(c.fused.objects().len(), 1);
        // Count above capacity, wrong layout hash, wrong vehicle id: whole list rejected.
        c.on_tick(&tick(2, 50_000_000));
        let (mut h, l) = list(0, 2, 50_000_000, &[car(20.0, 0.9)]);
        h.count = OBJECT_LIST_CAPACITY as u32 + 1;
        c.on_list(0, &h, &l, 50_000_100);
        let (mut h, l) = list(0, 2, 50_000_000, &[car(20.0, 0.9)]);
        h.layout_hash = LAYOUT_HASH ^ 1;
        c.on_list(0, &h, &l, 50_000_100);
        let (h, l) = list(3, 2, 50_000_000, &[car(20.0, 0.9)]);
        c.on_list(0, &h, &l, 50_000_100);
        assert_eq!(c.total.rejected_lists, 3);
        assert!(!c.ready(50_000_100));
        // A second list of the same vehicle for the same frame is rejected, the first kept.
        let (h, l) = list(0, 2, 50_000_000, &[car(20.0, 0.9)]);
        c.on_list(0, &h, &l, 50_000_200);
        let (h, l) = list(0, 2, 50_000_000, &[car(20.0, 0.9), car(30.0, 0.9)]);
        c.on_list(0, &h, &l, 50_000_300);
        assert_eq!(c.total.rejected_lists, 4);
        let _ = c.fuse(50_000_300).unwrap();
        assert_eq!(c.fused.objects().len(), 1, "the first list was fused");
    }

    #[test]
    fn a_newer_frame_keeps_an_unfused_one_open_and_both_are_fused_in_order() {
        let mut c = core(2);
        c.on_tick(&tick(1, 0));
        c.on_tick(&tick(2, 50_000_000));
        assert_eq!(c.total.skipped_frames, 0);
        // Frame 1's list still counts, though frame 2 is open too.
        let (h, l) = list(0, 1, 0, &[car(20.0, 0.9)]);
        c.on_list(0, &h, &l, 50_000_100);
        assert_eq!(c.total.late_lists, 0);
        assert_eq!(c.bound_ns(), Some(35_000_000));
        // Past both bounds: frame 1, then frame 2.
        let now = 90_000_000;
        assert!(c.ready(now));
        let a = c.fuse(now).unwrap();
        assert_eq!((a.frame, a.received_mask), (1, VehicleMask::from_u32(1)));
        assert_eq!(c.fused.objects().len(), 1);
        assert!(c.ready(now));
        assert_eq!(c.fuse(now).unwrap().frame, 2);
        assert!(!c.ready(now));
        // A list for a frame already fused is late.
        let (h, l) = list(1, 1, 0, &[]);
        c.on_list(1, &h, &l, now);
        assert_eq!(c.total.late_lists, 1);
        // Another run on the same prefix is ignored.
        let mut other = tick(3, 100_000_000);
        other.run_id = 1234;
        c.on_tick(&other);
        assert_eq!(c.bound_ns(), None);
    }

    #[test]
    fn a_full_window_skips_its_oldest_frame() {
        let mut c = core(2);
        for f in 0..=OPEN_FRAMES as u64 {
            c.on_tick(&tick(f + 1, f * 50_000_000));
        }
        assert_eq!(c.total.skipped_frames, 1);
        // Frame 1 went; frame 2 is the oldest now, and a list for frame 1 is late.
        assert_eq!(c.bound_ns(), Some(50_000_000 + 35_000_000));
        let (h, l) = list(0, 1, 0, &[]);
        c.on_list(0, &h, &l, 300_000_000);
        assert_eq!(c.total.late_lists, 1);
    }

    #[test]
    fn list_gaps_count_the_maps_without_a_list_and_log_each_run_once() {
        let mut g = ListGaps::new(3);
        let mut ev = Vec::new();
        // Vehicle 1 misses frames 11-13, vehicle 2 frame 12 and everything from 14 on.
        for (frame, mask) in [
            (10, 0b111),
            (11, 0b101),
            (12, 0b001),
            (13, 0b101),
            (14, 0b011),
        ] {
            g.on_map(frame, &VehicleMask::from_u32(mask), |e| ev.push(e));
        }
        g.on_map(15, &VehicleMask::from_u32(0b011), |e| ev.push(e));
        g.finish(|e| ev.push(e));
        use GapEvent::*;
        assert_eq!(
            ev,
            [
                Started {
                    vehicle: 1,
                    frame: 11
                },
                Started {
                    vehicle: 2,
                    frame: 12
                },
                Ended {
                    vehicle: 2,
                    first: 12,
                    maps: 1,
                    back: Some(13)
                },
                Ended {
                    vehicle: 1,
                    first: 11,
                    maps: 3,
                    back: Some(14)
                },
                Started {
                    vehicle: 2,
                    frame: 14
                },
                Ended {
                    vehicle: 2,
                    first: 14,
                    maps: 2,
                    back: None
                },
            ]
        );
        // The report's missing_lists: expected − received per map, summed.
        let expected: u64 = [0b111u32, 0b101, 0b001, 0b101, 0b011, 0b011]
            .iter()
            .map(|m| 3 - m.count_ones() as u64)
            .sum();
        assert_eq!(g.total, expected);
        assert_eq!(g.total, 6);
    }
}
