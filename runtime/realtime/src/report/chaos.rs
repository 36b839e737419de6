//! The `chaos` section of report.json: the faults a chaos soak injected, how the system
//! recovered from each, and every frame accounted for. What the section holds lives here, with
//! the report; the soak that fills it (its plan, schedule, faults and the miss attribution) is
//! invs-campaigns' `chaos`, which acts in a run through [`crate::run::campaign`].

use serde::Serialize;
use std::collections::BTreeMap;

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
    /// A fault of `kind` on the node `target`, not started yet.
    pub fn new(kind: FaultKind, target: String) -> Self {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_chaos_text_has_the_balance_a_line_per_event_and_the_totals() {
        let killed = FaultEvent {
            t_s: Some(12.25),
            recovery_ms: Some(310.04),
            misses: 2,
            ..FaultEvent::new(FaultKind::KillEdge, "edge".into())
        };
        let skipped = FaultEvent {
            skipped: Some("live FL off".into()),
            ..FaultEvent::new(FaultKind::NanUpload, "vehicle_1".into())
        };
        let lost = FaultEvent {
            t_s: Some(30.0),
            detail: Some("not recovered within 5 s".into()),
            ..FaultEvent::new(FaultKind::StopVehicle, "vehicle_0".into())
        };
        let r = ChaosReport {
            seed: 3,
            interval_s: 20.0,
            events: vec![killed, skipped, lost],
            frames: FrameAccount {
                frames: 100,
                on_time: 97,
                late: 1,
                unpublished: 2,
                balanced: true,
                late_by_cause: BTreeMap::new(),
                unpublished_by_cause: BTreeMap::new(),
            },
            attributed_misses: 2,
            unattributed_misses: 1,
            unattributed_miss_rate: 0.01,
            misses_not_kept: 0,
            recovery_ms_max: Some(310.04),
            recovery_ms_median: Some(310.04),
            not_recovered: 1,
            rejected_inputs: BTreeMap::new(),
            rogue_lists_all_counted: false,
        };
        let text = r.to_text();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 5, "{text}");
        assert_eq!(
            lines[0],
            "chaos (seed 3): 100 frames = 97 on time + 1 late + 2 unpublished (all accounted)"
        );
        assert_eq!(
            lines[1],
            "  t=   12.2 s  kill_edge     edge       recovered in 310.0 ms  misses 2"
        );
        assert!(
            lines[2].starts_with("    before run  nan_upload"),
            "{}",
            lines[2]
        );
        assert!(lines[2].contains("skipped: live FL off"), "{}", lines[2]);
        assert!(
            lines[3].ends_with("NOT RECOVERED  misses 0  (not recovered within 5 s)"),
            "{}",
            lines[3]
        );
        assert!(
            lines[4].contains("recovery max 310.0 ms, median 310.0 ms"),
            "{}",
            lines[4]
        );
        assert!(lines[4].contains("(1.000 % of frames)"), "{}", lines[4]);
    }
}
