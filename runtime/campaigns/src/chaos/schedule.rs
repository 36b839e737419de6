//! The seeded schedule the orchestrator executes ([`Chaos::step`] from its loop): one fault at a
//! time, the next drawn only after the previous one recovered or gave up.

use super::faults::*;
use super::plan::*;
use invs_msgs::LAYOUT_HASH;
use invs_realtime::observe::monitor::{EDGE_SLOT, Liveness};
use invs_realtime::run::supervisor::Supervisor;
use invs_transport::clock::mono_now_ns;
use invs_transport::{self as transport, Domain, TransportError};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::atomic::Ordering;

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
    pub(super) next_at_ns: u64,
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

    pub(super) fn draw_kind(&mut self) -> FaultKind {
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
