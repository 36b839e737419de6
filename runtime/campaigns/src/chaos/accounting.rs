//! The chaos accounting: every frame on time, late or unpublished, and every deadline miss tied
//! to the fault whose window it fell in (or to none) — what fills the `chaos` section of
//! report.json ([`ChaosReport`], defined with the report in invs-realtime).
//! Not the monitor's deadline accounting (invs-realtime's `observe::accounting`).

use super::plan::*;
use invs_realtime::observe::monitor::{Miss, MissKind, RunCounters};
use invs_realtime::report::chaos::{
    ChaosReport, FaultEvent, FaultKind, FrameAccount, RogueOutcome,
};
use std::collections::BTreeMap;

/// Attributes each miss to the fault whose window holds its frame: from one period before
/// the fault (a frame in flight when it struck) to one period after its recovery.
pub fn report(
    plan: &ChaosPlan,
    mut events: Vec<FaultEvent>,
    misses: &[Miss],
    misses_not_kept: u64,
    c: &RunCounters,
    period_ns: u64,
) -> ChaosReport {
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
    ChaosReport {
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
