//! The chaos soak (`invs-runtime soak --chaos`): a seeded schedule of faults that the
//! orchestrator executes on its own children while the monitor watches, and the accounting
//! that ties every deadline miss to a fault (or to none).
//! Not the report's `chaos` section (invs-realtime's `report::chaos`), which it fills.
//!
//! Faults: SIGKILL of a random vehicle, SIGKILL of the edge, SIGSTOP/SIGCONT of a vehicle, a
//! rogue publisher sending malformed lists on a vehicle's service (and trying to open it with
//! another layout), a NaN model upload during live FL (only when `[learning] enabled`), and a
//! dead node's shared memory left under the prefix before the start.
//!
//! Events never overlap: the next one is drawn only after the previous one recovered (or gave
//! up), `interval`…2×`interval` later, so a miss can be attributed to one fault at most.

//!
//! The orchestrator runs the soak through [`ChaosCampaign`], invs-realtime's
//! [`FaultCampaign`](invs_realtime::run::campaign::FaultCampaign); what it finds goes to the
//! `chaos` section of report.json ([`ChaosReport`], defined with the report).

mod accounting;
mod campaign;
mod faults;
mod plan;
mod schedule;

pub use accounting::report;
pub use campaign::ChaosCampaign;
pub use faults::{nan_upload_event, plant_stale_node, resolve_nan_upload, stale_shm_event};
pub use invs_realtime::report::chaos::{ChaosReport, FrameAccount};
pub use plan::{ChaosPlan, END_MARGIN, FaultEvent, FaultKind, RogueOutcome, STOP_MS};
pub use schedule::Chaos;

#[cfg(test)]
mod tests {
    use super::accounting::*;
    use super::faults::*;
    use super::plan::*;
    use super::schedule::*;
    use invs_realtime::observe::monitor::{Miss, MissKind, RunCounters};
    use invs_transport::Domain;
    use std::time::Duration;

    #[test]
    fn a_nan_upload_recovers_when_its_round_refused_it_and_closed() {
        use invs_realtime::report::{AcceptedUpload, RoundReport};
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
        let r = report(&plan, events, &misses, 0, &c, P);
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
