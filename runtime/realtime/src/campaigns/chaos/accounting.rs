//! The chaos accounting: every frame on time, late or unpublished, and every deadline miss tied
//! to the fault whose window it fell in (or to none) — the `chaos` section of report.json.

use super::plan::*;
use crate::observe::monitor::{Miss, MissKind, RunCounters};
use serde::Serialize;
use std::collections::BTreeMap;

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
