//! What a chaos soak injects: the plan (`--chaos`), the kinds of fault and the record of each
//! event (what was done, when, and how the system recovered).

use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Duration;

/// How long a SIGSTOPped vehicle stays stopped.
pub const STOP_MS: u64 = 200;
/// A node not back this long after its fault counts as not recovered.
pub(super) const RECOVERY_TIMEOUT_NS: u64 = 5_000_000_000;
/// No fault starts this close to the end of a run with a `--duration`: every fault of the
/// schedule gets room to recover (recoveries measured here take ≤ 0.5 s).
pub const END_MARGIN: std::time::Duration = std::time::Duration::from_secs(2);
/// The rogue's lists per malformation, one every [`ROGUE_SPACING_NS`] (slower than a frame
/// period, so the edge drains each before the next and none is overwritten in its buffer).
pub(super) const ROGUE_PER_KIND: u32 = 4;
pub(super) const ROGUE_SPACING_NS: u64 = 60_000_000;
/// Broken objects per NaN list.
pub(super) const NAN_OBJECTS: u32 = 3;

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
pub(super) const LIVE_KINDS: [FaultKind; 4] = [
    FaultKind::KillVehicle,
    FaultKind::KillEdge,
    FaultKind::StopVehicle,
    FaultKind::RogueLists,
];

/// The rogue publisher's malformations.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Rogue {
    /// Valid header, objects with NaN centres: the fuser must reject each object.
    Nan,
    /// A count above the list's capacity: the whole list is rejected.
    OverCapacity,
    /// Another run's id: rejected.
    WrongRunId,
    /// Another build's layout hash in the header: rejected.
    WrongLayoutHash,
}

pub(super) const ROGUE_KINDS: [Rogue; 4] = [
    Rogue::Nan,
    Rogue::OverCapacity,
    Rogue::WrongRunId,
    Rogue::WrongLayoutHash,
];

impl Rogue {
    pub(super) fn name(self) -> &'static str {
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
    pub(super) fn new(kind: FaultKind, target: String) -> Self {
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
