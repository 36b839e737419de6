//! The chaos soak inside one run: what it does at each of the orchestrator's points
//! ([`FaultCampaign`]).
//! Not the hook it implements (invs-realtime's `run::campaign`, the orchestrator's side).

use super::accounting;
use super::faults::{nan_upload_event, plant_stale_node, resolve_nan_upload, stale_shm_event};
use super::plan::{ChaosPlan, END_MARGIN};
use super::schedule::Chaos;
use invs_realtime::observe::monitor::Liveness;
use invs_realtime::report::chaos::ChaosReport;
use invs_realtime::run::campaign::{BeforeReclaim, FaultCampaign, RunEnd, RunStart};
use invs_realtime::run::supervisor::Supervisor;
use std::time::Duration;

/// The chaos soak of one run: a dead node's shared memory planted before the reclaim, the NaN
/// uploader drawn before the start, the seeded schedule stepped from the orchestrator's loop,
/// and every miss attributed at the end.
pub struct ChaosCampaign {
    plan: ChaosPlan,
    /// The planted node's pid, or why none was planted.
    planted: Option<Result<u32, String>>,
    schedule: Option<Chaos>,
}

impl ChaosCampaign {
    pub fn new(plan: ChaosPlan) -> Self {
        Self {
            plan,
            planted: None,
            schedule: None,
        }
    }
}

impl FaultCampaign for ChaosCampaign {
    fn before_reclaim(&mut self, run: BeforeReclaim<'_>) {
        // A dead node's shared memory under the prefix, for the reclaim to meet.
        self.planted = Some(
            plant_stale_node(run.exe, run.config, run.prefix, run.domain)
                .map_err(|e| format!("{e:#}")),
        );
    }

    fn start(&mut self, run: RunStart<'_>) -> Vec<u32> {
        let mut c = Chaos::new(
            self.plan.clone(),
            run.vehicles,
            run.run_id,
            run.period_ns,
            run.domain.clone(),
        );
        if let Some(p) = self.planted.take() {
            c.record(stale_shm_event(p, run.reclaimed, run.reclaim_ms));
        }
        let v = c.pick_vehicle();
        c.record(nan_upload_event(run.learning, v));
        self.schedule = Some(c);
        if run.learning { vec![v] } else { Vec::new() }
    }

    fn begin(&mut self, now_ns: u64) {
        if let Some(c) = &mut self.schedule {
            c.begin(now_ns);
        }
    }

    fn step(&mut self, now_ns: u64, sup: &Supervisor, live: &Liveness, left: Option<Duration>) {
        if let Some(c) = &mut self.schedule {
            c.step(now_ns, sup, live, left.is_none_or(|l| END_MARGIN < l));
        }
    }

    fn finish(&mut self, now_ns: u64) {
        if let Some(c) = &mut self.schedule {
            c.finish(now_ns);
        }
    }

    fn report(&mut self, run: RunEnd<'_>) -> ChaosReport {
        let mut events = self
            .schedule
            .take()
            .map(Chaos::into_events)
            .unwrap_or_default();
        let rounds = run.learning.map_or(&[][..], |l| &l.rounds[..]);
        resolve_nan_upload(&mut events, rounds);
        accounting::report(
            &self.plan,
            events,
            &run.monitor.misses,
            run.monitor.misses_not_kept,
            &run.monitor.counters,
            run.period_ns,
        )
    }
}
