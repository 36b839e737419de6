//! What a chaos soak injects: the plan (`--chaos`), the faults drawn during the run and the
//! rogue publisher's malformations. The record of each event (what was done, when, and how the
//! system recovered) is report.json's, in invs-realtime's `report::chaos`.

pub use invs_realtime::report::chaos::{FaultEvent, FaultKind, RogueOutcome};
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
