//! The run report: printed at the end of every run (also after Ctrl-C) and written as
//! `report.json` (`deadline_misses`, `frames`, per stage `{"p50_us", "p99_us", "max_us", …}`).

use crate::monitor::{LiveAp, Recovery, RunCounters};
use crate::stats::{Histograms, Stage, StageSummary};
use crate::supervisor::NodeRecord;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;

#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub scenario: String,
    pub config: String,
    pub prefix: String,
    pub run_id: u64,
    pub detector: String,
    pub vehicles: u32,
    pub rate_hz: f64,
    pub fusion_bound_ms: f64,
    pub duration_s: f64,
    /// How the run ended: "scenario complete", "interrupted", "duration reached", …
    pub ended: String,
    pub frames: u64,
    pub deadline_misses: u64,
    pub deadline_miss_rate: f64,
    pub maps_published: u64,
    #[serde(flatten)]
    pub counters: RunCounters,
    pub stages: BTreeMap<&'static str, StageSummary>,
    pub ap: Option<LiveAp>,
    pub nodes: Vec<NodeRecord>,
    pub recoveries: Vec<Recovery>,
    pub stale_nodes_reclaimed: usize,
}

impl Report {
    pub fn stages_from(h: &Histograms) -> BTreeMap<&'static str, StageSummary> {
        Stage::ALL
            .iter()
            .map(|s| (s.key(), h.summary(*s)))
            .collect()
    }

    pub fn to_text(&self) -> String {
        let mut o = String::new();
        let _ = writeln!(
            o,
            "INVS run {} — scenario {:?}, {} vehicles, {} Hz, detector {}, {:.1} s ({})",
            self.run_id,
            self.scenario,
            self.vehicles,
            self.rate_hz,
            self.detector,
            self.duration_s,
            self.ended
        );
        let _ = writeln!(
            o,
            "frames {}  maps {}  deadline misses {} ({:.3} %)  late maps {}  unpublished {}",
            self.frames,
            self.maps_published,
            self.deadline_misses,
            100.0 * self.deadline_miss_rate,
            self.counters.late_maps,
            self.counters.unpublished_frames
        );
        let c = &self.counters;
        let _ = writeln!(
            o,
            "lists: missing {}  late (dropped) {}  rejected lists {}  rejected objects {}  \
             fused at bound {}  skipped: edge frames {}, vehicle clouds {}",
            c.missing_lists,
            c.late_lists,
            c.rejected_lists,
            c.rejected_objects,
            c.fused_at_bound,
            c.edge_skipped_frames,
            c.vehicle_skipped_clouds
        );
        let _ = writeln!(
            o,
            "{:<20} {:>8} {:>10} {:>10} {:>10} {:>10} {:>10}",
            "stage (µs)", "count", "p50", "p90", "p99", "p99.9", "max"
        );
        for s in Stage::ALL {
            let v = &self.stages[s.key()];
            let _ = writeln!(
                o,
                "{:<20} {:>8} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>10.1}",
                s.key(),
                v.count,
                v.p50_us,
                v.p90_us,
                v.p99_us,
                v.p999_us,
                v.max_us
            );
        }
        if let Some(ap) = &self.ap {
            let f = |v: Option<f64>| v.map(|x| format!("{:.2}", 100.0 * x)).unwrap_or("-".into());
            let _ = writeln!(
                o,
                "AP@0.7 (R40, %) over {} frames: global map BEV {} 3D {} (truth {}, detections {})",
                ap.frames,
                f(ap.global_map.bev_r40),
                f(ap.global_map.r3d_r40),
                ap.global_map.num_gt,
                ap.global_map.num_det
            );
            for (k, v) in ap.vehicles.iter().enumerate() {
                let _ = writeln!(
                    o,
                    "  vehicle {k} own map: BEV {} 3D {} (truth {}, detections {})",
                    f(v.bev_r40),
                    f(v.r3d_r40),
                    v.num_gt,
                    v.num_det
                );
            }
        }
        for n in &self.nodes {
            if n.restarts > 0 || !n.deaths.is_empty() {
                let _ = writeln!(
                    o,
                    "node {}: {} restarts, deaths: {}",
                    n.node,
                    n.restarts,
                    n.deaths.join(", ")
                );
            }
        }
        for r in &self.recoveries {
            let _ = writeln!(
                o,
                "{} back {:.0} ms after its death",
                r.node, r.recovered_ms
            );
        }
        if self.stale_nodes_reclaimed > 0 {
            let _ = writeln!(
                o,
                "reclaimed the resources of {} dead node(s) at start-up",
                self.stale_nodes_reclaimed
            );
        }
        o
    }
}
