//! The chaos soak (`invs-runtime soak --chaos`): a seeded schedule of faults that the
//! orchestrator executes on its own children while the monitor watches, and the accounting
//! that ties every deadline miss to a fault (or to none).
//!
//! Faults: SIGKILL of a random vehicle, SIGKILL of the edge, SIGSTOP/SIGCONT of a vehicle, a
//! rogue publisher sending malformed lists on a vehicle's service (and trying to open it with
//! another layout), a NaN model upload during live FL (only when `[learning] enabled`), and a
//! dead node's shared memory left under the prefix before the start.
//!
//! Events never overlap: the next one is drawn only after the previous one recovered (or gave
//! up), `interval`…2×`interval` later, so a miss can be attributed to one fault at most.

use crate::monitor::{EDGE_SLOT, Liveness, Miss, MissKind, RunCounters};
use crate::supervisor::Supervisor;
use invs_msgs::{LAYOUT_HASH, OBJECT_LIST_CAPACITY, ObjectMsg};
use invs_transport::clock::mono_now_ns;
use invs_transport::{self as transport, Domain, TransportError};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// How long a SIGSTOPped vehicle stays stopped.
pub const STOP_MS: u64 = 200;
/// A node not back this long after its fault counts as not recovered.
const RECOVERY_TIMEOUT_NS: u64 = 5_000_000_000;
/// No fault starts this close to the end of a run with a `--duration`: every fault of the
/// schedule gets room to recover (recoveries measured here take ≤ 0.5 s).
pub const END_MARGIN: std::time::Duration = std::time::Duration::from_secs(2);
/// The rogue's lists per malformation, one every [`ROGUE_SPACING_NS`] (slower than a frame
/// period, so the edge drains each before the next and none is overwritten in its buffer).
const ROGUE_PER_KIND: u32 = 4;
const ROGUE_SPACING_NS: u64 = 60_000_000;
/// Broken objects per NaN list.
const NAN_OBJECTS: u32 = 3;

/// What `--chaos` asks for.
#[derive(Debug, Clone)]
pub struct ChaosPlan {
    pub seed: u64,
    /// Spacing between the end of one fault and the start of the next: `interval`…2×.
    pub interval: Duration,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FaultKind {
    KillVehicle,
    KillEdge,
    StopVehicle,
    RogueLists,
    NanUpload,
    StaleShm,
}

impl FaultKind {
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::KillVehicle => "kill_vehicle",
            FaultKind::KillEdge => "kill_edge",
            FaultKind::StopVehicle => "stop_vehicle",
            FaultKind::RogueLists => "rogue_lists",
            FaultKind::NanUpload => "nan_upload",
            FaultKind::StaleShm => "stale_shm",
        }
    }
}

/// The faults drawn during the run, in a shuffled cycle (so each appears every 4 events).
const LIVE_KINDS: [FaultKind; 4] = [
    FaultKind::KillVehicle,
    FaultKind::KillEdge,
    FaultKind::StopVehicle,
    FaultKind::RogueLists,
];

/// The rogue publisher's malformations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Rogue {
    /// Valid header, objects with NaN centres: the fuser must reject each object.
    Nan,
    /// A count above the list's capacity: the whole list is rejected.
    OverCapacity,
    /// Another run's id: rejected.
    WrongRunId,
    /// Another build's layout hash in the header: rejected.
    WrongLayoutHash,
}

const ROGUE_KINDS: [Rogue; 4] = [
    Rogue::Nan,
    Rogue::OverCapacity,
    Rogue::WrongRunId,
    Rogue::WrongLayoutHash,
];

impl Rogue {
    fn name(self) -> &'static str {
        match self {
            Rogue::Nan => "nan_objects",
            Rogue::OverCapacity => "count_over_capacity",
            Rogue::WrongRunId => "wrong_run_id",
            Rogue::WrongLayoutHash => "wrong_layout_hash_header",
        }
    }
}

/// What the rogue sent and what the edge counted for it.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct RogueOutcome {
    /// Lists sent, by malformation.
    pub sent: BTreeMap<&'static str, u64>,
    pub nan_objects_sent: u64,
    /// Opens of the service with another layout attribute (`invs.layout`) that were refused,
    /// of `layout_opens_tried`.
    pub layout_opens_tried: u64,
    pub layout_opens_refused: u64,
    /// The edge's counters over the event (from the map headers).
    pub edge_rejected_lists: u64,
    pub edge_rejected_objects: u64,
    pub edge_late_lists: u64,
    /// Every malformed list sent shows in the edge's counters: the whole-list rejections as
    /// rejected lists, each NaN list as its rejected objects or (fused already) a late list.
    pub all_counted: bool,
}

/// One fault and its recovery.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FaultEvent {
    pub kind: FaultKind,
    pub target: String,
    /// Start, seconds from the start of the run (null: before the run, or not injected).
    pub t_s: Option<f64>,
    /// How long the fault itself lasted (the SIGSTOP; 0 for a kill).
    pub fault_ms: f64,
    /// From the fault's end to the node's next output (kill: a list / map sent by the
    /// restarted node; stop: a list sent after SIGCONT; rogue: until the edge has counted
    /// every malformed list; stale memory: the reclaim). Null: not recovered.
    pub recovery_ms: Option<f64>,
    /// Deadline misses attributed to this fault.
    pub misses: u64,
    /// Why the fault was not injected.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rogue: Option<RogueOutcome>,
    /// Attribution window, CLOCK_MONOTONIC ns.
    #[serde(skip)]
    pub start_ns: u64,
    #[serde(skip)]
    pub end_ns: u64,
}

impl FaultEvent {
    fn new(kind: FaultKind, target: String) -> Self {
        Self {
            kind,
            target,
            t_s: None,
            fault_ms: 0.0,
            recovery_ms: None,
            misses: 0,
            skipped: None,
            detail: None,
            rogue: None,
            start_ns: 0,
            end_ns: 0,
        }
    }
}

/// What happens to the event in progress.
enum Phase {
    /// Killed: waiting for the supervisor's restart (a new pid), then its first output.
    Killed {
        slot: usize,
        old_pid: u32,
        restarted_ns: Option<u64>,
    },
    /// Stopped until `cont_at_ns`.
    Stopped {
        slot: usize,
        pid: u32,
        cont_at_ns: u64,
    },
    /// Continued at `after_ns`: waiting for output sent after it.
    AwaitOutput {
        slot: usize,
        after_ns: u64,
    },
    Rogue(Box<RogueState>),
}

struct RogueState {
    // Field order: the ports go before the node that owns them.
    outlet: Option<transport::ObjectsOutlet>,
    _node: Option<iceoryx2::prelude::Node<transport::IpcService>>,
    vehicle: u32,
    sent: u32,
    next_send_ns: u64,
    last_send_ns: u64,
    base: (u64, u64, u64),
    outcome: RogueOutcome,
}

struct Active {
    event: FaultEvent,
    phase: Phase,
}

/// Executes the schedule; [`Chaos::step`] is called from the orchestrator's loop.
pub struct Chaos {
    plan: ChaosPlan,
    rng: ChaCha8Rng,
    order: Vec<FaultKind>,
    next_kind: usize,
    next_at_ns: u64,
    active: Option<Active>,
    events: Vec<FaultEvent>,
    k: u32,
    run_id: u64,
    period_ns: u64,
    started_ns: u64,
    domain: Domain,
}

impl Chaos {
    pub fn new(plan: ChaosPlan, k: u32, run_id: u64, period_ns: u64, domain: Domain) -> Self {
        let rng = ChaCha8Rng::seed_from_u64(plan.seed);
        Self {
            plan,
            rng,
            order: Vec::new(),
            next_kind: 0,
            next_at_ns: 0,
            active: None,
            events: Vec::new(),
            k,
            run_id,
            period_ns,
            started_ns: 0,
            domain,
        }
    }

    /// A vehicle drawn from the schedule's generator (the NaN uploader, before the start).
    pub fn pick_vehicle(&mut self) -> u32 {
        self.rng.random_range(0..self.k.max(1))
    }

    /// Records an event that happened (or was skipped) outside the schedule.
    pub fn record(&mut self, e: FaultEvent) {
        self.events.push(e);
    }

    /// The run (the world) started at `now_ns`: the first fault comes one spacing later.
    pub fn begin(&mut self, now_ns: u64) {
        self.started_ns = now_ns;
        self.next_at_ns = now_ns + self.spacing_ns();
    }

    fn spacing_ns(&mut self) -> u64 {
        let base = self.plan.interval.as_nanos() as u64;
        base + self.rng.random_range(0..=base)
    }

    fn t_s(&self, ns: u64) -> f64 {
        ns.saturating_sub(self.started_ns) as f64 / 1e9
    }

    fn draw_kind(&mut self) -> FaultKind {
        if self.next_kind >= self.order.len() {
            self.order = LIVE_KINDS.to_vec();
            self.order.shuffle(&mut self.rng);
            self.next_kind = 0;
        }
        let kind = self.order[self.next_kind];
        self.next_kind += 1;
        kind
    }

    /// Advances the event in progress, or starts the next one when due and `may_start` (false
    /// near the end of a run of known length: a fault needs room to recover).
    pub fn step(&mut self, now_ns: u64, sup: &Supervisor, live: &Liveness, may_start: bool) {
        if self.next_at_ns == 0 {
            return;
        }
        if let Some(a) = self.active.take() {
            self.active = self.advance(a, now_ns, sup, live);
            if self.active.is_none() {
                self.next_at_ns = mono_now_ns() + self.spacing_ns();
            }
            return;
        }
        if may_start && now_ns >= self.next_at_ns && !live.fl_paused.load(Ordering::Relaxed) {
            let kind = self.draw_kind();
            match self.start(kind, sup, live) {
                Some(a) => self.active = Some(a),
                // The target is down (restarting): try the same kind a little later.
                None => {
                    self.next_kind -= 1;
                    self.next_at_ns = now_ns + 500_000_000;
                }
            }
        }
    }

    fn pid_of(sup: &Supervisor, name: &str) -> Option<u32> {
        sup.pids()
            .into_iter()
            .find(|(n, _)| n == name)
            .map(|(_, p)| p)
    }

    fn start(&mut self, kind: FaultKind, sup: &Supervisor, live: &Liveness) -> Option<Active> {
        let v = self.pick_vehicle();
        let (target, slot) = match kind {
            FaultKind::KillEdge => ("edge".to_string(), EDGE_SLOT),
            _ => (format!("vehicle_{v}"), v as usize),
        };
        let mut event = FaultEvent::new(kind, target.clone());
        let phase = match kind {
            FaultKind::KillVehicle | FaultKind::KillEdge => {
                let pid = Self::pid_of(sup, &target)?;
                signal(pid, libc::SIGKILL);
                event.start_ns = mono_now_ns();
                tracing::info!(node = %target, pid, "chaos: SIGKILL");
                Phase::Killed {
                    slot,
                    old_pid: pid,
                    restarted_ns: None,
                }
            }
            FaultKind::StopVehicle => {
                let pid = Self::pid_of(sup, &target)?;
                signal(pid, libc::SIGSTOP);
                event.start_ns = mono_now_ns();
                tracing::info!(node = %target, pid, "chaos: SIGSTOP for {STOP_MS} ms");
                Phase::Stopped {
                    slot,
                    pid,
                    cont_at_ns: event.start_ns + STOP_MS * 1_000_000,
                }
            }
            FaultKind::RogueLists => {
                event.start_ns = mono_now_ns();
                Phase::Rogue(Box::new(self.open_rogue(v, live, &mut event)))
            }
            FaultKind::NanUpload | FaultKind::StaleShm => unreachable!("not scheduled"),
        };
        event.t_s = Some(self.t_s(event.start_ns));
        Some(Active { event, phase })
    }

    fn open_rogue(&mut self, v: u32, live: &Liveness, event: &mut FaultEvent) -> RogueState {
        // A killed vehicle's dead publisher holds one of the service's two publisher slots
        // until someone reclaims it.
        if let Err(e) = self.domain.reclaim_stale() {
            tracing::warn!("chaos: cannot reclaim dead nodes before the rogue: {e}");
        }
        let mut outcome = RogueOutcome::default();
        let opened = self.domain.node("chaos_rogue", false).and_then(|node| {
            outcome.layout_opens_tried = 1;
            match transport::open_objects_claiming_layout(&node, v, LAYOUT_HASH ^ 0x5a5a) {
                Err(TransportError::LayoutMismatch { .. }) => outcome.layout_opens_refused = 1,
                Err(e) => tracing::warn!("chaos: the other-layout open failed otherwise: {e}"),
                Ok(()) => tracing::error!("chaos: a service opened with another layout"),
            }
            let outlet = transport::objects_outlet(&node, v)?;
            Ok((node, outlet))
        });
        let (node, outlet) = match opened {
            Ok((n, o)) => (Some(n), Some(o)),
            Err(e) => {
                event.detail = Some(format!("the rogue could not publish: {e}"));
                (None, None)
            }
        };
        tracing::info!(vehicle = v, "chaos: rogue publisher on vehicle_{v}'s lists");
        RogueState {
            outlet,
            _node: node,
            vehicle: v,
            sent: 0,
            next_send_ns: mono_now_ns(),
            last_send_ns: mono_now_ns(),
            base: (
                live.rejected_lists.load(Ordering::Relaxed),
                live.rejected_objects.load(Ordering::Relaxed),
                live.late_lists.load(Ordering::Relaxed),
            ),
            outcome,
        }
    }

    fn advance(
        &mut self,
        mut a: Active,
        now_ns: u64,
        sup: &Supervisor,
        live: &Liveness,
    ) -> Option<Active> {
        let timed_out = now_ns > a.event.start_ns + RECOVERY_TIMEOUT_NS;
        let phase = match a.phase {
            Phase::Killed {
                slot,
                old_pid,
                restarted_ns,
            } => {
                let restarted_ns = restarted_ns.or_else(|| {
                    Self::pid_of(sup, &a.event.target)
                        .filter(|p| *p != old_pid)
                        .map(|_| now_ns)
                });
                // Output stamped after the restart was seen is the new process's.
                let out = live.output_ns[slot].load(Ordering::Relaxed);
                if let Some(r) = restarted_ns
                    && out > r
                {
                    return self.close(a.event, Some(out));
                }
                Phase::Killed {
                    slot,
                    old_pid,
                    restarted_ns,
                }
            }
            Phase::Stopped {
                slot,
                pid,
                cont_at_ns,
            } => {
                if now_ns < cont_at_ns {
                    Phase::Stopped {
                        slot,
                        pid,
                        cont_at_ns,
                    }
                } else {
                    signal(pid, libc::SIGCONT);
                    let cont = mono_now_ns();
                    a.event.fault_ms = (cont - a.event.start_ns) as f64 / 1e6;
                    Phase::AwaitOutput {
                        slot,
                        after_ns: cont,
                    }
                }
            }
            Phase::AwaitOutput { slot, after_ns } => {
                // A stopped process stamps nothing: output after SIGCONT is its recovery.
                let out = live.output_ns[slot].load(Ordering::Relaxed);
                if out > after_ns {
                    let mut e = a.event;
                    e.recovery_ms = Some((out - after_ns) as f64 / 1e6);
                    e.end_ns = out;
                    self.events.push(e);
                    return None;
                }
                Phase::AwaitOutput { slot, after_ns }
            }
            Phase::Rogue(mut r) => {
                if self.rogue_step(&mut r, now_ns, live) {
                    let mut e = a.event;
                    let counted = mono_now_ns();
                    e.fault_ms = (r.last_send_ns - e.start_ns) as f64 / 1e6;
                    e.recovery_ms = Some(counted.saturating_sub(r.last_send_ns) as f64 / 1e6);
                    e.end_ns = counted;
                    e.rogue = Some(r.outcome.clone());
                    self.events.push(e);
                    return None;
                }
                if timed_out {
                    let mut e = a.event;
                    e.end_ns = now_ns;
                    e.fault_ms = (r.last_send_ns - e.start_ns) as f64 / 1e6;
                    e.rogue = Some(r.outcome.clone());
                    e.detail.get_or_insert_with(|| {
                        "the edge did not count every rogue list in time".into()
                    });
                    self.events.push(e);
                    return None;
                }
                Phase::Rogue(r)
            }
        };
        if timed_out {
            // Never leave a node stopped behind.
            if let Phase::Stopped { pid, .. } = phase {
                signal(pid, libc::SIGCONT);
            }
            let mut e = a.event;
            e.end_ns = now_ns;
            e.detail = Some("not recovered within 5 s".into());
            self.events.push(e);
            return None;
        }
        a.phase = phase;
        Some(a)
    }

    /// A killed node's first output at `out_ns`.
    fn close(&mut self, mut e: FaultEvent, out_ns: Option<u64>) -> Option<Active> {
        if let Some(out) = out_ns {
            e.recovery_ms = Some(out.saturating_sub(e.start_ns) as f64 / 1e6);
            e.end_ns = out;
        }
        self.events.push(e);
        None
    }

    /// Sends the rogue's next list when due; true once all were sent and the edge counted them.
    fn rogue_step(&mut self, r: &mut RogueState, now_ns: u64, live: &Liveness) -> bool {
        let total = ROGUE_PER_KIND * ROGUE_KINDS.len() as u32;
        if r.outlet.is_none() {
            return false;
        }
        if r.sent < total {
            if now_ns >= r.next_send_ns {
                let kind = ROGUE_KINDS[(r.sent as usize) % ROGUE_KINDS.len()];
                if let Some(o) = &r.outlet {
                    // The next frame, with the capture time its tick will have: the list is
                    // in time for it, so its NaN objects reach the fuser (and the real list
                    // of that frame becomes the rejected duplicate).
                    let frame = live.last_frame.load(Ordering::Relaxed) + 1;
                    let capture = live.last_capture_ns.load(Ordering::Relaxed) + self.period_ns;
                    if send_rogue(o, kind, r.vehicle, self.run_id, frame, capture) {
                        *r.outcome.sent.entry(kind.name()).or_default() += 1;
                        if kind == Rogue::Nan {
                            r.outcome.nan_objects_sent += NAN_OBJECTS as u64;
                        }
                    }
                }
                r.sent += 1;
                r.last_send_ns = mono_now_ns();
                r.next_send_ns = now_ns + ROGUE_SPACING_NS;
            }
            return false;
        }
        let o = &mut r.outcome;
        o.edge_rejected_lists = live.rejected_lists.load(Ordering::Relaxed) - r.base.0;
        o.edge_rejected_objects = live.rejected_objects.load(Ordering::Relaxed) - r.base.1;
        o.edge_late_lists = live.late_lists.load(Ordering::Relaxed) - r.base.2;
        let whole: u64 = [
            Rogue::OverCapacity,
            Rogue::WrongRunId,
            Rogue::WrongLayoutHash,
        ]
        .iter()
        .map(|k| o.sent.get(k.name()).copied().unwrap_or(0))
        .sum();
        let nan_lists = o.sent.get(Rogue::Nan.name()).copied().unwrap_or(0);
        // Each NaN list shows somewhere: its objects rejected by the fuser, late (its frame
        // fused already) or, second for its frame, a rejected duplicate (rejected lists beyond
        // the whole-list malformations).
        let nan_counted = o.edge_rejected_objects / NAN_OBJECTS as u64
            + o.edge_late_lists
            + o.edge_rejected_lists.saturating_sub(whole);
        o.all_counted = o.edge_rejected_lists >= whole
            && nan_counted >= nan_lists
            && o.layout_opens_refused == o.layout_opens_tried;
        o.all_counted
    }

    /// The run ends: an event in progress is closed unrecovered (a stopped node continued).
    pub fn finish(&mut self, now_ns: u64) {
        if let Some(a) = self.active.take() {
            if let Phase::Stopped { pid, .. } = a.phase {
                signal(pid, libc::SIGCONT);
            }
            let mut e = a.event;
            e.end_ns = now_ns;
            e.detail = Some("the run ended before it recovered".into());
            self.events.push(e);
        }
    }

    pub fn events(&self) -> &[FaultEvent] {
        &self.events
    }

    pub fn into_events(self) -> Vec<FaultEvent> {
        self.events
    }
}

fn signal(pid: u32, sig: libc::c_int) {
    // SAFETY: plain kill(2) on a pid of our own child (from the supervisor).
    unsafe { libc::kill(pid as i32, sig) };
}

/// One malformed list on vehicle `v`'s service; false if it could not be sent.
fn send_rogue(
    o: &transport::ObjectsOutlet,
    kind: Rogue,
    v: u32,
    run_id: u64,
    frame: u64,
    capture_ns: u64,
) -> bool {
    let mut s = match o.loan_zeroed() {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!("chaos: the rogue cannot loan a list: {e}");
            return false;
        }
    };
    let now = mono_now_ns();
    let mut h = invs_msgs::FrameHeader::new(run_id, frame, capture_ns);
    h.send_ns = now;
    h.vehicle_id = v;
    let list = s.payload_mut();
    let count = match kind {
        Rogue::Nan => {
            for i in 0..NAN_OBJECTS as usize {
                list.objects[i] = ObjectMsg {
                    center_m: [f32::NAN, 1.0, 0.8],
                    size_m: [4.5, 1.8, 1.5],
                    yaw_rad: f32::NAN,
                    score: 0.9,
                    id: i as u32,
                    _reserved: 0,
                };
            }
            NAN_OBJECTS
        }
        Rogue::OverCapacity => OBJECT_LIST_CAPACITY as u32 + 7,
        Rogue::WrongRunId => {
            h.run_id = run_id ^ 0x5a5a_5a5a;
            0
        }
        Rogue::WrongLayoutHash => {
            h.layout_hash = LAYOUT_HASH ^ 0x5a5a;
            0
        }
    };
    list.count = count;
    h.count = count;
    *s.user_header_mut() = h;
    match s.send() {
        Ok(_) => true,
        Err(e) => {
            tracing::warn!("chaos: the rogue cannot send: {e}");
            false
        }
    }
}

/// Leaves a dead node's shared memory under `prefix`: starts vehicle 0 of `config` as a node
/// (the real binary), waits until it is up, SIGKILLs it. Returns its pid.
pub fn plant_stale_node(
    exe: &Path,
    config: &Path,
    prefix: &str,
    domain: &Domain,
) -> anyhow::Result<u32> {
    use anyhow::Context;
    use std::os::unix::process::CommandExt;
    let mut cmd = std::process::Command::new(exe);
    cmd.arg("--config")
        .arg(config)
        .args(["node", "--prefix", prefix, "--run-id", "1"])
        .args(["vehicle", "--id", "0"])
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .context("cannot start the node to leave stale")?;
    let pid = child.id();
    let t0 = mono_now_ns();
    loop {
        let up = domain
            .list_nodes()?
            .iter()
            .any(|(n, p, alive)| *alive && *p == pid as i32 && n == "vehicle_0");
        if up {
            // Its ports open after the node: let it create its services.
            std::thread::sleep(Duration::from_millis(300));
            break;
        }
        if let Some(st) = child.try_wait()? {
            anyhow::bail!("the node to leave stale ended first ({st})");
        }
        if mono_now_ns() - t0 > 20_000_000_000 {
            let _ = child.kill();
            let _ = child.wait();
            anyhow::bail!("the node to leave stale was not up after 20 s");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(pid, libc::SIGKILL);
    let _ = child.wait();
    Ok(pid)
}

/// Every frame of the run: on time, late or unpublished, the misses by cause.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct FrameAccount {
    pub frames: u64,
    pub on_time: u64,
    pub late: u64,
    pub unpublished: u64,
    /// on_time + late + unpublished == frames.
    pub balanced: bool,
    /// Late and unpublished frames by cause: a fault kind, or "none".
    pub late_by_cause: BTreeMap<&'static str, u64>,
    pub unpublished_by_cause: BTreeMap<&'static str, u64>,
}

/// The `chaos` section of report.json.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ChaosReport {
    pub seed: u64,
    pub interval_s: f64,
    pub events: Vec<FaultEvent>,
    pub frames: FrameAccount,
    pub attributed_misses: u64,
    pub unattributed_misses: u64,
    /// Unattributed misses / frames.
    pub unattributed_miss_rate: f64,
    /// Misses the monitor counted but did not keep (over its log's cap): not attributed.
    pub misses_not_kept: u64,
    pub recovery_ms_max: Option<f64>,
    pub recovery_ms_median: Option<f64>,
    /// Injected events without a recovery.
    pub not_recovered: u64,
    /// Inputs the edge rejected over the whole run, by reason (from the map headers), and the
    /// rogue's lists: all counted?
    pub rejected_inputs: BTreeMap<&'static str, u64>,
    pub rogue_lists_all_counted: bool,
}

impl ChaosReport {
    /// Attributes each miss to the fault whose window holds its frame: from one period before
    /// the fault (a frame in flight when it struck) to one period after its recovery.
    pub fn build(
        plan: &ChaosPlan,
        mut events: Vec<FaultEvent>,
        misses: &[Miss],
        misses_not_kept: u64,
        c: &RunCounters,
        period_ns: u64,
    ) -> Self {
        let mut late_by: BTreeMap<&'static str, u64> = BTreeMap::new();
        let mut unpub_by: BTreeMap<&'static str, u64> = BTreeMap::new();
        let mut attributed = 0;
        for m in misses {
            let hit = events.iter_mut().find(|e| {
                e.t_s.is_some()
                    && e.skipped.is_none()
                    && m.capture_ns + period_ns >= e.start_ns
                    && m.capture_ns <= e.end_ns + period_ns
            });
            let cause = match hit {
                Some(e) => {
                    e.misses += 1;
                    attributed += 1;
                    e.kind.name()
                }
                None => "none",
            };
            let by = match m.kind {
                MissKind::Late => &mut late_by,
                MissKind::Unpublished => &mut unpub_by,
            };
            *by.entry(cause).or_default() += 1;
        }
        let unattributed = misses.len() as u64 - attributed;
        let mut rec: Vec<f64> = events
            .iter()
            .filter(|e| e.t_s.is_some() || e.kind == FaultKind::StaleShm)
            .filter_map(|e| e.recovery_ms)
            .collect();
        rec.sort_by(f64::total_cmp);
        let injected = events
            .iter()
            .filter(|e| e.skipped.is_none() && e.kind != FaultKind::NanUpload)
            .count() as u64;
        let on_time = c.maps_published - c.late_maps;
        let rogue: Vec<&RogueOutcome> = events.iter().filter_map(|e| e.rogue.as_ref()).collect();
        Self {
            seed: plan.seed,
            interval_s: plan.interval.as_secs_f64(),
            frames: FrameAccount {
                frames: c.frames,
                on_time,
                late: c.late_maps,
                unpublished: c.unpublished_frames,
                balanced: on_time + c.late_maps + c.unpublished_frames == c.frames,
                late_by_cause: late_by,
                unpublished_by_cause: unpub_by,
            },
            attributed_misses: attributed,
            unattributed_misses: unattributed,
            unattributed_miss_rate: if c.frames > 0 {
                unattributed as f64 / c.frames as f64
            } else {
                0.0
            },
            misses_not_kept,
            recovery_ms_max: rec.last().copied(),
            recovery_ms_median: (!rec.is_empty()).then(|| rec[rec.len() / 2]),
            not_recovered: injected.saturating_sub(rec.len() as u64),
            rejected_inputs: BTreeMap::from([
                ("lists_wrong_run_layout_vehicle_or_count", c.rejected_lists),
                ("objects_nan_size_or_range", c.rejected_objects),
                ("lists_late", c.late_lists),
            ]),
            rogue_lists_all_counted: !rogue.is_empty() && rogue.iter().all(|r| r.all_counted),
            events,
        }
    }

    /// A few lines for the terminal.
    pub fn to_text(&self) -> String {
        use std::fmt::Write as _;
        let mut o = String::new();
        let f = &self.frames;
        let _ = writeln!(
            o,
            "chaos (seed {}): {} frames = {} on time + {} late + {} unpublished ({})",
            self.seed,
            f.frames,
            f.on_time,
            f.late,
            f.unpublished,
            if f.balanced {
                "all accounted"
            } else {
                "NOT BALANCED"
            }
        );
        for e in &self.events {
            let when = e
                .t_s
                .map(|t| format!("t={t:>7.1} s"))
                .unwrap_or_else(|| "  before run".into());
            let rec = e
                .recovery_ms
                .map(|r| format!("recovered in {r:.1} ms"))
                .unwrap_or_else(|| "NOT RECOVERED".into());
            let what = e.skipped.as_ref().map(|s| format!("skipped: {s}"));
            let _ = writeln!(
                o,
                "  {when}  {:<13} {:<10} {}  misses {}{}",
                e.kind.name(),
                e.target,
                what.unwrap_or(rec),
                e.misses,
                e.detail
                    .as_ref()
                    .map(|d| format!("  ({d})"))
                    .unwrap_or_default()
            );
        }
        let _ = writeln!(
            o,
            "  recovery max {} ms, median {} ms; misses: {} attributed to faults, {} to none \
             ({:.3} % of frames); rogue lists all counted: {}",
            self.recovery_ms_max
                .map(|r| format!("{r:.1}"))
                .unwrap_or("-".into()),
            self.recovery_ms_median
                .map(|r| format!("{r:.1}"))
                .unwrap_or("-".into()),
            self.attributed_misses,
            self.unattributed_misses,
            self.unattributed_miss_rate * 100.0,
            self.rogue_lists_all_counted
        );
        o
    }
}

/// The NaN-upload fault: injected through the vehicle's `--inject-nan-upload` when live FL
/// runs, otherwise recorded as skipped.
pub fn nan_upload_event(fl_enabled: bool, vehicle: u32) -> FaultEvent {
    let mut e = FaultEvent::new(FaultKind::NanUpload, format!("vehicle_{vehicle}"));
    if fl_enabled {
        e.detail = Some(
            "the vehicle uploads a NaN model at the FL round; the edge's verdict is in \
             report.learning"
                .into(),
        );
    } else {
        e.skipped = Some("live FL off ([learning] enabled = false)".into());
    }
    e
}

/// The NaN upload's outcome, read from the FL rounds the edge reported: recovered when the
/// edge refused the vehicle's upload as non-finite and the round still closed (its duration is
/// the recovery: the fleet got a finite g without the poisoned upload).
pub fn resolve_nan_upload(events: &mut [FaultEvent], rounds: &[crate::report::RoundReport]) {
    for e in events
        .iter_mut()
        .filter(|e| e.kind == FaultKind::NanUpload && e.skipped.is_none())
    {
        let Some(v) = e
            .target
            .strip_prefix("vehicle_")
            .and_then(|k| k.parse::<u32>().ok())
        else {
            continue;
        };
        let refused = rounds.iter().find(|r| {
            r.rejected
                .iter()
                .any(|(k, why)| *k == v && why == "non_finite")
        });
        match refused {
            Some(r) => {
                e.recovery_ms = Some(r.round_ms);
                e.detail = Some(format!(
                    "round {}: the upload was refused as non_finite; the round closed ({}) with {} accepted uploads",
                    r.round,
                    r.status,
                    r.accepted.len()
                ));
            }
            None => {
                e.detail = Some(
                    "no FL round refused this vehicle's upload (it uploaded nothing, or the phase never came)"
                        .into(),
                )
            }
        }
    }
}

/// The stale-memory fault: `reclaimed` dead nodes removed in `reclaim_ms` at the start.
pub fn stale_shm_event(
    planted: Result<u32, String>,
    reclaimed: usize,
    reclaim_ms: f64,
) -> FaultEvent {
    let mut e = FaultEvent::new(FaultKind::StaleShm, "vehicle_0".into());
    match planted {
        Ok(pid) => {
            e.detail = Some(format!(
                "node pid {pid} SIGKILLed before the start; {reclaimed} dead node(s) reclaimed"
            ));
            if reclaimed > 0 {
                e.recovery_ms = Some(reclaim_ms);
            }
        }
        Err(why) => e.skipped = Some(why),
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_nan_upload_recovers_when_its_round_refused_it_and_closed() {
        use crate::report::{AcceptedUpload, RoundReport};
        let round = |rejected: Vec<(u32, String)>| RoundReport {
            round: 0,
            status: "aggregated".into(),
            round_ms: 812.5,
            accepted: vec![AcceptedUpload {
                vehicle: 0,
                update_norm: 1.0,
                samples: 10,
            }],
            rejected,
            missing: vec![2],
            global_delta_norm: 0.5,
        };
        let mut events = vec![nan_upload_event(true, 2), nan_upload_event(false, 1)];
        resolve_nan_upload(&mut events, &[round(vec![(2, "non_finite".into())])]);
        assert_eq!(events[0].recovery_ms, Some(812.5));
        assert!(
            events[0]
                .detail
                .as_ref()
                .unwrap()
                .contains("refused as non_finite")
        );
        assert_eq!(events[1].recovery_ms, None, "skipped stays skipped");
        // Refused for another reason, or never refused: not recovered, and said why.
        let mut events = vec![nan_upload_event(true, 2)];
        resolve_nan_upload(&mut events, &[round(vec![(2, "norm".into())])]);
        assert_eq!(events[0].recovery_ms, None);
        assert!(events[0].detail.as_ref().unwrap().contains("no FL round"));
    }

    fn ev(kind: FaultKind, start_ns: u64, end_ns: u64) -> FaultEvent {
        FaultEvent {
            t_s: Some(0.0),
            recovery_ms: Some((end_ns - start_ns) as f64 / 1e6),
            start_ns,
            end_ns,
            ..FaultEvent::new(kind, "edge".into())
        }
    }

    #[test]
    fn misses_are_attributed_to_the_fault_window_or_to_none() {
        const P: u64 = 50_000_000;
        let events = vec![
            ev(FaultKind::KillEdge, 10 * P, 20 * P),
            ev(FaultKind::StopVehicle, 40 * P, 45 * P),
        ];
        let miss = |f: u64, kind| Miss {
            frame: f,
            capture_ns: f * P,
            kind,
        };
        let misses = [
            miss(9, MissKind::Unpublished),  // in flight when the edge died
            miss(15, MissKind::Unpublished), // edge down
            miss(21, MissKind::Late),        // a period after recovery
            miss(30, MissKind::Late),        // no fault near
            miss(8, MissKind::Unpublished),  // before the window
        ];
        let c = RunCounters {
            frames: 100,
            maps_published: 97,
            late_maps: 2,
            unpublished_frames: 3,
            ..Default::default()
        };
        let plan = ChaosPlan {
            seed: 7,
            interval: Duration::from_secs(1),
        };
        let r = ChaosReport::build(&plan, events, &misses, 0, &c, P);
        assert_eq!((r.attributed_misses, r.unattributed_misses), (3, 2));
        assert_eq!(r.events[0].misses, 3);
        assert_eq!(r.events[1].misses, 0);
        assert!(r.frames.balanced);
        assert_eq!(r.frames.unpublished_by_cause["kill_edge"], 2);
        assert_eq!(r.frames.unpublished_by_cause["none"], 1);
        assert_eq!(r.frames.late_by_cause["none"], 1);
        assert!((r.unattributed_miss_rate - 0.02).abs() < 1e-12);
        assert_eq!(r.recovery_ms_max, Some(500.0));
    }

    #[test]
    fn the_schedule_is_seeded_and_cycles_through_every_kind() {
        // Drawing opens nothing: the domain is only carried for the rogue.
        let d = Domain::new("invs_chaos_ut").unwrap();
        let plan = ChaosPlan {
            seed: 42,
            interval: Duration::from_secs(20),
        };
        let draw = |d: &Domain| {
            let mut c = Chaos::new(plan.clone(), 5, 1, 50_000_000, d.clone());
            c.begin(1_000);
            let first = c.next_at_ns;
            let kinds: Vec<FaultKind> = (0..8).map(|_| c.draw_kind()).collect();
            (first, kinds)
        };
        let (a, b) = (draw(&d), draw(&d));
        assert_eq!(a, b, "same seed, same schedule");
        let first = a.0 - 1_000;
        assert!(
            (20_000_000_000..=40_000_000_000).contains(&first),
            "{first}"
        );
        for cycle in a.1.chunks(4) {
            let mut c = cycle.to_vec();
            c.sort();
            assert_eq!(c, LIVE_KINDS.to_vec());
        }
    }
}
