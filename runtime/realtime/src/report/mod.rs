//! The run report: printed at the end of every run (also after Ctrl-C) and written as
//! `report.json` (`deadline_misses`, `frames`, per stage `{"p50_us", "p99_us", "max_us", …}`).
//! Not the experiment's results (invs-experiment's `report`: results.json, results.md).

pub mod chaos;
pub mod latency_plot;

use crate::observe::monitor::{EvalData, FlObserved, LiveAp, Recovery, RunCounters};
use crate::observe::stats::{Histograms, Stage, StageSummary};
use crate::run::supervisor::NodeRecord;
use invs_eval::ApPair;
use invs_msgs::FlStatus;
use invs_nodes::fl_edge::reject_name;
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
    /// "synthetic load (noise-model)" when the vehicles make their lists from the detector's
    /// error model instead of running it (`[runtime] detector = "noise-model"`); absent with
    /// real detectors.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub synthetic_load: Option<String>,
    pub vehicles: u32,
    pub rate_hz: f64,
    pub fusion_bound_ms: f64,
    pub duration_s: f64,
    /// How the run ended: "scenario complete", "interrupted", "duration reached", …
    pub ended: String,
    /// `deadline_misses` / `frames` (both in `counters`).
    pub deadline_miss_rate: f64,
    /// `frames`, `maps_published`, `deadline_misses`, the list counters…: at the top level of
    /// report.json, each key once (the report keeps no copies of them).
    #[serde(flatten)]
    pub counters: RunCounters,
    pub stages: BTreeMap<&'static str, StageSummary>,
    pub ap: Option<LiveAp>,
    pub nodes: Vec<NodeRecord>,
    pub recoveries: Vec<Recovery>,
    pub stale_nodes_reclaimed: usize,
    /// AP of the frames before `[learning] train_frames_end` and of those from it on (with
    /// learning enabled: the model before FL and the model after FL).
    pub ap_by_phase: Option<PhaseAp>,
    /// The live FL/KD phases (`[learning] enabled`).
    pub learning: Option<LearningReport>,
    /// The test phase with the learned g against the same frames with w⁰ (the shadow pass,
    /// `[learning] shadow_w0`); without live FL it says it was skipped and why.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shadow_w0: Option<crate::observe::shadow::ShadowW0>,
    /// The chaos soak's faults, recoveries and miss attribution (`soak --chaos`, filled by
    /// invs-campaigns through [`crate::run::campaign::FaultCampaign`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub chaos: Option<chaos::ChaosReport>,
    /// The MCAP recording of the run (`--record`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<invs_replay::recorder::RecordingReport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PhaseAp {
    pub train_frames_end: u32,
    /// Scenario frames 0 … train_frames_end−1.
    pub train_phase: LiveAp,
    /// Scenario frames train_frames_end … (the test phase).
    pub test_phase: LiveAp,
}

impl PhaseAp {
    pub fn from_eval(eval: &EvalData, train_frames_end: u32) -> Self {
        Self {
            train_frames_end,
            train_phase: eval.live_ap_where(|f| f < train_frames_end),
            test_phase: eval.live_ap_where(|f| f >= train_frames_end),
        }
    }
}

/// One federated round as the edge reported it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RoundReport {
    pub round: u32,
    /// "aggregated" (new g) or "kept_previous".
    pub status: String,
    pub round_ms: f64,
    /// Vehicles whose upload was averaged, with ‖w_k − g‖₂ and n_k.
    pub accepted: Vec<AcceptedUpload>,
    /// Vehicles whose upload was refused, with the reason.
    pub rejected: Vec<(u32, String)>,
    /// Vehicles that delivered no valid model (refused, declined, dead or late).
    pub missing: Vec<u32>,
    pub global_delta_norm: f32,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AcceptedUpload {
    pub vehicle: u32,
    pub update_norm: f32,
    pub samples: u32,
}

#[derive(Debug, Clone, Serialize)]
pub struct LearningReport {
    pub kd_mode: String,
    pub rounds_configured: u32,
    pub local_epochs: u32,
    pub train_every_nth_frame: u32,
    pub train_frames_end: u32,
    /// The world's frame clock paused → resumed (s): the whole FL phase as the world saw it.
    pub fl_phase_s: Option<f64>,
    /// The FL phase at the edge, first broadcast → final broadcast (s).
    pub edge_fl_s: Option<f64>,
    /// Version of g after the last round (rounds closed); None when FL never finished.
    pub final_model_version: Option<u32>,
    pub rounds: Vec<RoundReport>,
    pub uploads_accepted: u64,
    pub uploads_rejected: u64,
    pub rejected_by_reason: BTreeMap<String, u64>,
    /// Object lists per model version: `train_phase` / `test_phase` → version → lists.
    pub lists_by_model_version: BTreeMap<&'static str, BTreeMap<u32, u64>>,
    /// Per vehicle that answered a round: its training frames scheduled, kept, lost, labelled.
    pub capture: Vec<CaptureReport>,
    /// Vehicles that never answered a round (no capture figures: e.g. dead in the FL pause).
    pub capture_unreported: Vec<u32>,
}

/// One vehicle's training-frame capture, as its last upload reported it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CaptureReport {
    pub vehicle: u32,
    /// Training frames of the schedule.
    pub scheduled: u32,
    /// Training clouds kept.
    pub kept: u32,
    /// Scheduled but never kept (the vehicle was not running, or its queue overflowed).
    pub lost: u32,
    /// Kept frames with KD labels.
    pub labelled: u32,
    /// Kept frames that never got labels.
    pub unlabelled: u32,
}

impl CaptureReport {
    /// Vehicle `v`'s figures in the newest round it answered.
    fn of(rounds: &[FlStatus], v: usize) -> Option<Self> {
        let m = rounds.iter().rev().find(|m| m.frames_scheduled[v] > 0)?;
        let (scheduled, kept, labelled) = (
            m.frames_scheduled[v],
            m.frames_kept[v],
            m.frames_labelled[v],
        );
        Some(Self {
            vehicle: v as u32,
            scheduled,
            kept,
            lost: scheduled.saturating_sub(kept),
            labelled,
            unlabelled: kept.saturating_sub(labelled),
        })
    }
}

impl LearningReport {
    /// `vehicles`: the run's intelligent vehicles (K).
    pub fn from_observed(
        cfg: &invs_learning::LearningConfig,
        vehicles: usize,
        fl: &FlObserved,
    ) -> Self {
        let mut rejected_by_reason = BTreeMap::new();
        let (mut acc, mut rej) = (0u64, 0u64);
        let rounds = fl
            .rounds
            .iter()
            .map(|m| {
                let bits = |mask: u32| -> Vec<u32> {
                    (0..invs_msgs::MAX_FL_VEHICLES as u32)
                        .filter(|v| mask & (1 << v) != 0)
                        .collect()
                };
                let accepted: Vec<AcceptedUpload> = bits(m.accepted_mask)
                    .into_iter()
                    .map(|v| AcceptedUpload {
                        vehicle: v,
                        update_norm: m.update_norm[v as usize],
                        samples: m.samples[v as usize],
                    })
                    .collect();
                let rejected: Vec<(u32, String)> = bits(m.rejected_mask)
                    .into_iter()
                    .map(|v| (v, reject_name(m.reject_code[v as usize]).to_string()))
                    .collect();
                acc += accepted.len() as u64;
                rej += rejected.len() as u64;
                for (_, why) in &rejected {
                    *rejected_by_reason.entry(why.clone()).or_insert(0) += 1;
                }
                RoundReport {
                    round: m.round,
                    status: if m.aggregated == 1 {
                        "aggregated".into()
                    } else {
                        "kept_previous".into()
                    },
                    round_ms: m.round_ns as f64 / 1e6,
                    accepted,
                    rejected,
                    missing: bits(m.missing_mask),
                    global_delta_norm: m.global_delta_norm,
                }
            })
            .collect();
        let mut lists_by_model_version: BTreeMap<&'static str, BTreeMap<u32, u64>> =
            BTreeMap::new();
        for (&(test, v), &n) in &fl.lists_by_version {
            let key = if test { "test_phase" } else { "train_phase" };
            *lists_by_model_version
                .entry(key)
                .or_default()
                .entry(v)
                .or_default() += n;
        }
        let mut capture = Vec::new();
        let mut capture_unreported = Vec::new();
        for v in 0..vehicles.min(invs_msgs::MAX_VEHICLES) {
            match CaptureReport::of(&fl.rounds, v) {
                Some(r) => capture.push(r),
                None => capture_unreported.push(v as u32),
            }
        }
        Self {
            kd_mode: format!("{:?}", cfg.kd_mode).to_lowercase(),
            rounds_configured: cfg.rounds,
            local_epochs: cfg.local_epochs,
            train_every_nth_frame: cfg.train_every_nth_frame,
            train_frames_end: cfg.train_frames_end,
            fl_phase_s: match (fl.paused_ns, fl.resumed_ns) {
                (Some(a), Some(b)) if b >= a => Some((b - a) as f64 / 1e9),
                _ => None,
            },
            edge_fl_s: fl.done.map(|d| d.round_ns as f64 / 1e9),
            final_model_version: fl.done.map(|d| d.model_version),
            rounds,
            uploads_accepted: acc,
            uploads_rejected: rej,
            rejected_by_reason,
            lists_by_model_version,
            capture,
            capture_unreported,
        }
    }
}

/// Vehicle `k` (0-based) in the report text: people count from 1, as the experiment's tables
/// do, and the node name (`vehicle_<k>`, 0-based like every identifier) says which node it is.
pub fn vehicle_label(k: usize) -> String {
    format!("vehicle {} (vehicle_{k})", k + 1)
}

/// Vehicles named by their nodes: `[vehicle_0, vehicle_2]`.
fn node_list<'a>(ks: impl IntoIterator<Item = &'a u32>) -> String {
    let names: Vec<String> = ks.into_iter().map(|k| format!("vehicle_{k}")).collect();
    format!("[{}]", names.join(", "))
}

/// The one line a run without live FL prints: how to run the same scenario with it.
fn live_fl_hint(config: &str) -> String {
    format!(
        "live FL: off (the detectors stay as loaded); to run the federated rounds in the \
         world's pause after the train phase: invs-runtime --config {config} --set \
         learning.enabled=true ([learning] sets the rounds and epochs)"
    )
}

impl Report {
    pub fn stages_from(h: &Histograms) -> BTreeMap<&'static str, StageSummary> {
        Stage::ALL
            .iter()
            .map(|s| (s.key(), h.summary(*s)))
            .collect()
    }

    /// One page of text, top to bottom: each part in the order it prints.
    pub fn to_text(&self) -> String {
        let mut o = String::new();
        self.write_counters(&mut o);
        self.write_recording(&mut o);
        self.write_stages(&mut o);
        self.write_live_ap(&mut o);
        if let Some(l) = &self.learning {
            write_learning(&mut o, l);
        }
        self.write_phase_ap(&mut o);
        // Without live FL the hint below says so; the skipped pass adds nothing to it.
        if let Some(sh) = self.shadow_w0.as_ref().filter(|_| self.learning.is_some()) {
            o.push_str(&sh.to_text());
        }
        if self.learning.is_none() {
            let _ = writeln!(o, "{}", live_fl_hint(&self.config));
        }
        self.write_nodes(&mut o);
        if let Some(c) = &self.chaos {
            o.push_str(&c.to_text());
        }
        o
    }

    /// The run's line, then its frames, maps and lists.
    fn write_counters(&self, o: &mut String) {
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
        if let Some(l) = &self.synthetic_load {
            let how = invs_scenario::VehicleDetector::from_name(&self.detector)
                .and_then(|d| d.lists_origin())
                .unwrap_or("synthetic");
            let _ = writeln!(o, "{l}: the vehicles' lists are {how}");
        }
        let _ = writeln!(
            o,
            "frames {}  maps {}  deadline misses {} ({:.3} %)  late maps {}  unpublished {}",
            self.counters.frames,
            self.counters.maps_published,
            self.counters.deadline_misses,
            100.0 * self.deadline_miss_rate,
            self.counters.late_maps,
            self.counters.unpublished_frames
        );
        let c = &self.counters;
        let _ = writeln!(
            o,
            "lists: {} of {} late or missing at the fusion bound ({:.3} %); skipped clouds \
             per vehicle {:?}",
            c.lists_late_or_missing,
            c.lists_expected,
            100.0 * c.lists_late_or_missing as f64 / c.lists_expected.max(1) as f64,
            c.skipped_clouds_by_vehicle
        );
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
    }

    fn write_recording(&self, o: &mut String) {
        if let Some(r) = &self.recording {
            let _ = writeln!(
                o,
                "recording {}: {} messages, {:.1} MB, {} samples dropped{}",
                r.path,
                r.messages.values().sum::<u64>(),
                r.bytes as f64 / 1e6,
                r.dropped,
                r.error
                    .as_ref()
                    .map(|e| format!("; {e}"))
                    .unwrap_or_default()
            );
        }
    }

    /// The latency table: one row per stage.
    fn write_stages(&self, o: &mut String) {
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
    }

    /// The live AP over the whole run, pooled and per vehicle.
    fn write_live_ap(&self, o: &mut String) {
        let Some(ap) = &self.ap else { return };
        let f = percent;
        let _ = writeln!(
            o,
            "AP@0.7 (R40, %) over {} frames, every vehicle's map in its frame and region: \
             from the global map BEV {} 3D {} (truth {}, detections {}); own maps BEV {} 3D {}",
            ap.frames,
            f(ap.global_map.bev_r40),
            f(ap.global_map.three_d_r40),
            ap.global_map.num_gt,
            ap.global_map.num_det,
            f(ap.own_maps.bev_r40),
            f(ap.own_maps.three_d_r40)
        );
        for (k, v) in ap.vehicles.iter().enumerate() {
            let g = ap.global_map_by_vehicle.get(k).copied().unwrap_or_default();
            let _ = writeln!(
                o,
                "  {}: own map BEV {} 3D {} (truth {}, detections {}); from the global \
                 map BEV {} 3D {}",
                vehicle_label(k),
                f(v.bev_r40),
                f(v.three_d_r40),
                v.num_gt,
                v.num_det,
                f(g.bev_r40),
                f(g.three_d_r40)
            );
        }
    }

    /// The live AP of the train phase and of the test phase (before and after FL).
    fn write_phase_ap(&self, o: &mut String) {
        let Some(p) = &self.ap_by_phase else { return };
        let f = percent;
        let (before, after) = if self.learning.is_some() {
            (
                "frames before FL (train phase)",
                "frames after FL (test phase)",
            )
        } else {
            ("train-phase frames (no FL)", "test-phase frames (no FL)")
        };
        for (name, ap) in [(before, &p.train_phase), (after, &p.test_phase)] {
            let per_vehicle = |pick: fn(&ApPair) -> Option<f64>| {
                ap.vehicles
                    .iter()
                    .map(|v| f(pick(v)))
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            let _ = writeln!(
                o,
                "AP@0.7 (R40, %) {name}, {} frames: from the global map BEV {} 3D {}; own \
                 maps BEV {} 3D {} (per vehicle BEV {}, 3D {})",
                ap.frames,
                f(ap.global_map.bev_r40),
                f(ap.global_map.three_d_r40),
                f(ap.own_maps.bev_r40),
                f(ap.own_maps.three_d_r40),
                per_vehicle(|v| v.bev_r40),
                per_vehicle(|v| v.three_d_r40)
            );
        }
    }

    /// Deaths, restarts and recoveries of the nodes, and what the start-up reclaimed.
    fn write_nodes(&self, o: &mut String) {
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
    }
}

/// An AP as a percentage with two decimals, `-` when there was nothing to score.
fn percent(v: Option<f64>) -> String {
    v.map(|x| format!("{:.2}", 100.0 * x)).unwrap_or("-".into())
}

/// The live FL phases: the rounds, the lists by model version, each vehicle's capture.
fn write_learning(o: &mut String, l: &LearningReport) {
    let _ = writeln!(
        o,
        "federated learning ({} labels, E = {}, every {}-th of frames 0-{}): {} of {} rounds, \
         final model version {}, FL phase {} s (world paused), uploads accepted {} rejected {}{}",
        l.kd_mode,
        l.local_epochs,
        l.train_every_nth_frame,
        l.train_frames_end.saturating_sub(1),
        l.rounds.len(),
        l.rounds_configured,
        l.final_model_version
            .map(|v| v.to_string())
            .unwrap_or("- (not finished)".into()),
        l.fl_phase_s
            .map(|s| format!("{s:.1}"))
            .unwrap_or("-".into()),
        l.uploads_accepted,
        l.uploads_rejected,
        if l.rejected_by_reason.is_empty() {
            String::new()
        } else {
            format!(" ({:?})", l.rejected_by_reason)
        }
    );
    for r in &l.rounds {
        let rejected: Vec<String> = r
            .rejected
            .iter()
            .map(|(v, why)| format!("vehicle_{v}: {why}"))
            .collect();
        let _ = writeln!(
            o,
            "  round {}: {} in {:.0} ms, accepted {}, rejected [{}], missing {}, |Δg| {:.4}",
            r.round,
            r.status,
            r.round_ms,
            node_list(r.accepted.iter().map(|a| &a.vehicle)),
            rejected.join(", "),
            node_list(&r.missing),
            r.global_delta_norm
        );
    }
    for (phase, m) in &l.lists_by_model_version {
        let _ = writeln!(o, "  {phase} object lists by model version: {m:?}");
    }
    for c in &l.capture {
        let _ = writeln!(
            o,
            "  {} training frames: {} scheduled, {} kept, {} lost, {} labelled, {} unlabelled",
            vehicle_label(c.vehicle as usize),
            c.scheduled,
            c.kept,
            c.lost,
            c.labelled,
            c.unlabelled
        );
    }
    if !l.capture_unreported.is_empty() {
        let _ = writeln!(
            o,
            "  vehicles that reported no training frames: {}",
            node_list(&l.capture_unreported)
        );
    }
}

/// Parses JSON as `serde_json` does, but refuses an object with a repeated key (`serde_json`
/// silently keeps the last value; other readers keep the first or fail). For the tests that
/// read report.json and its siblings.
pub fn parse_json_unique_keys(text: &str) -> Result<serde_json::Value, serde_json::Error> {
    serde_json::from_str::<UniqueKeys>(text).map(|u| u.0)
}

/// A JSON value whose objects have no repeated key (see [`parse_json_unique_keys`]).
struct UniqueKeys(serde_json::Value);

impl<'de> serde::Deserialize<'de> for UniqueKeys {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(UniqueKeysVisitor).map(UniqueKeys)
    }
}

struct UniqueKeysVisitor;

impl<'de> serde::de::Visitor<'de> for UniqueKeysVisitor {
    type Value = serde_json::Value;

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a JSON value")
    }
    fn visit_bool<E>(self, v: bool) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_i64<E>(self, v: i64) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_u64<E>(self, v: u64) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_f64<E>(self, v: f64) -> Result<Self::Value, E> {
        Ok(serde_json::Number::from_f64(v).map_or(serde_json::Value::Null, Into::into))
    }
    fn visit_str<E>(self, v: &str) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_string<E>(self, v: String) -> Result<Self::Value, E> {
        Ok(v.into())
    }
    fn visit_unit<E>(self) -> Result<Self::Value, E> {
        Ok(serde_json::Value::Null)
    }
    fn visit_none<E>(self) -> Result<Self::Value, E> {
        Ok(serde_json::Value::Null)
    }
    fn visit_some<D: serde::Deserializer<'de>>(self, d: D) -> Result<Self::Value, D::Error> {
        serde::Deserialize::deserialize(d).map(|u: UniqueKeys| u.0)
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut a: A) -> Result<Self::Value, A::Error> {
        let mut v = Vec::new();
        while let Some(UniqueKeys(x)) = a.next_element()? {
            v.push(x);
        }
        Ok(v.into())
    }
    fn visit_map<A: serde::de::MapAccess<'de>>(self, mut a: A) -> Result<Self::Value, A::Error> {
        let mut m = serde_json::Map::new();
        while let Some(k) = a.next_key::<String>()? {
            let UniqueKeys(v) = a.next_value()?;
            if m.insert(k.clone(), v).is_some() {
                return Err(serde::de::Error::custom(format!("duplicate key `{k}`")));
            }
        }
        Ok(m.into())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vehicles_are_counted_from_1_and_named_by_their_0_based_nodes() {
        assert_eq!(vehicle_label(0), "vehicle 1 (vehicle_0)");
        assert_eq!(vehicle_label(4), "vehicle 5 (vehicle_4)");
        assert_eq!(node_list(&[0, 2]), "[vehicle_0, vehicle_2]");
        assert_eq!(node_list(&[]), "[]");
    }

    #[test]
    fn the_strict_reader_refuses_a_repeated_key_at_any_depth() {
        let v = parse_json_unique_keys(r#"{"a": [1, {"b": null}], "c": -2.5, "d": "x"}"#).unwrap();
        assert_eq!(v["a"][1]["b"], serde_json::Value::Null);
        assert_eq!(v["c"], -2.5);
        for bad in [
            r#"{"a": 1, "a": 2}"#,
            r#"{"x": [{"b": 1, "c": 2, "b": 1}]}"#,
        ] {
            let e = parse_json_unique_keys(bad).unwrap_err().to_string();
            assert!(e.contains("duplicate key"), "{bad}: {e}");
        }
    }

    /// A report with every optional part that a plain run writes.
    fn sample_report() -> Report {
        let h = Histograms::new(std::time::Duration::from_secs(1));
        Report {
            scenario: "smoke".into(),
            config: "config/smoke.toml".into(),
            prefix: "p".into(),
            run_id: 7,
            detector: "learned".into(),
            synthetic_load: None,
            vehicles: 2,
            rate_hz: 20.0,
            fusion_bound_ms: 35.0,
            duration_s: 3.0,
            ended: "scenario complete".into(),
            deadline_miss_rate: 1.0 / 60.0,
            counters: RunCounters {
                frames: 60,
                maps_published: 59,
                deadline_misses: 1,
                lists_expected: 120,
                lists_received: vec![60, 59],
                skipped_clouds_by_vehicle: vec![0, 1],
                ..Default::default()
            },
            stages: Report::stages_from(&h),
            ap: Some(LiveAp::default()),
            nodes: Vec::new(),
            recoveries: Vec::new(),
            stale_nodes_reclaimed: 0,
            ap_by_phase: Some(PhaseAp {
                train_frames_end: 30,
                train_phase: LiveAp::default(),
                test_phase: LiveAp::default(),
            }),
            learning: None,
            shadow_w0: None,
            chaos: None,
            recording: None,
        }
    }

    #[test]
    fn report_json_has_every_key_once_with_the_counters_at_the_top_level() {
        let text = serde_json::to_string_pretty(&sample_report()).unwrap();
        let v = parse_json_unique_keys(&text).unwrap_or_else(|e| panic!("{e}:\n{text}"));
        // The readers (tests, scripts) find the headline figures at the top level.
        assert_eq!(v["frames"], 60);
        assert_eq!(v["maps_published"], 59);
        assert_eq!(v["deadline_misses"], 1);
        assert_eq!(v["lists_expected"], 120);
        assert!(v["stages"]["end_to_end"]["p99_us"].is_number());
    }

    /// A report with every part the text prints (chaos aside, which prints its own lines).
    fn full_report() -> Report {
        let pair = |bev: f64, three_d: f64, gt: usize| ApPair {
            bev_r40: Some(bev),
            three_d_r40: Some(three_d),
            num_gt: gt,
            num_det: gt + 3,
            ..Default::default()
        };
        let ap = LiveAp {
            frames: 60,
            global_map: pair(0.71, 0.52, 40),
            global_map_by_vehicle: vec![pair(0.7, 0.5, 20)],
            own_maps: pair(0.61, 0.42, 40),
            vehicles: vec![pair(0.6, 0.4, 20), ApPair::default()],
        };
        let mut r = sample_report();
        r.counters.late_maps = 2;
        r.counters.missing_lists = 3;
        r.counters.rejected_objects = 4;
        r.recording = Some(invs_replay::recorder::RecordingReport {
            path: "r.mcap".into(),
            bytes: 2_345_678,
            messages: BTreeMap::from([("a".to_string(), 5), ("b".to_string(), 6)]),
            dropped: 1,
            error: Some("disk full".into()),
        });
        r.ap = Some(ap.clone());
        r.ap_by_phase = Some(PhaseAp {
            train_frames_end: 30,
            train_phase: ap.clone(),
            test_phase: LiveAp::default(),
        });
        r.learning = Some(LearningReport {
            kd_mode: "soft".into(),
            rounds_configured: 3,
            local_epochs: 2,
            train_every_nth_frame: 5,
            train_frames_end: 30,
            fl_phase_s: Some(12.34),
            edge_fl_s: Some(11.0),
            final_model_version: None,
            rounds: vec![RoundReport {
                round: 0,
                status: "aggregated".into(),
                round_ms: 812.4,
                accepted: vec![AcceptedUpload {
                    vehicle: 0,
                    update_norm: 1.5,
                    samples: 6,
                }],
                rejected: vec![(1, "non_finite".into())],
                missing: vec![],
                global_delta_norm: 0.12345,
            }],
            uploads_accepted: 1,
            uploads_rejected: 1,
            rejected_by_reason: BTreeMap::from([("non_finite".to_string(), 1)]),
            lists_by_model_version: BTreeMap::from([("train_phase", BTreeMap::from([(0, 60)]))]),
            capture: vec![CaptureReport {
                vehicle: 0,
                scheduled: 6,
                kept: 5,
                lost: 1,
                labelled: 4,
                unlabelled: 1,
            }],
            capture_unreported: vec![1],
        });
        r.nodes = vec![
            NodeRecord {
                node: "edge".into(),
                pid: 10,
                restarts: 1,
                deaths: vec!["signal 9".into()],
                running: true,
                nice: None,
                rt_priority: None,
            },
            NodeRecord {
                node: "world".into(),
                pid: 11,
                restarts: 0,
                deaths: vec![],
                running: true,
                nice: None,
                rt_priority: None,
            },
        ];
        r.recoveries = vec![Recovery {
            node: "edge".into(),
            recovered_ms: 412.6,
        }];
        r.stale_nodes_reclaimed = 2;
        r
    }

    #[test]
    fn the_text_report_prints_every_part_in_order() {
        // The text as it printed before to_text was split into its parts: kept byte for byte.
        let want = concat!(
            "INVS run 7 — scenario \"smoke\", 2 vehicles, 20 Hz, detector learned, 3.0 s (scenario complete)\n",
            "frames 60  maps 59  deadline misses 1 (1.667 %)  late maps 2  unpublished 0\n",
            "lists: 0 of 120 late or missing at the fusion bound (0.000 %); skipped clouds per vehicle [0, 1]\n",
            "lists: missing 3  late (dropped) 0  rejected lists 0  rejected objects 4  fused at bound 0  skipped: edge frames 0, vehicle clouds 0\n",
            "recording r.mcap: 11 messages, 2.3 MB, 1 samples dropped; disk full\n",
            "stage (µs)              count        p50        p90        p99      p99.9        max\n",
            "ray_cast                    0        0.0        0.0        0.0        0.0        0.0\n",
            "cloud_transit               0        0.0        0.0        0.0        0.0        0.0\n",
            "detector                    0        0.0        0.0        0.0        0.0        0.0\n",
            "list_transit                0        0.0        0.0        0.0        0.0        0.0\n",
            "fusion                      0        0.0        0.0        0.0        0.0        0.0\n",
            "map_publish                 0        0.0        0.0        0.0        0.0        0.0\n",
            "end_to_end                  0        0.0        0.0        0.0        0.0        0.0\n",
            "frame_period_jitter         0        0.0        0.0        0.0        0.0        0.0\n",
            "AP@0.7 (R40, %) over 60 frames, every vehicle's map in its frame and region: from the global map BEV 71.00 3D 52.00 (truth 40, detections 43); own maps BEV 61.00 3D 42.00\n",
            "  vehicle 1 (vehicle_0): own map BEV 60.00 3D 40.00 (truth 20, detections 23); from the global map BEV 70.00 3D 50.00\n",
            "  vehicle 2 (vehicle_1): own map BEV - 3D - (truth 0, detections 0); from the global map BEV - 3D -\n",
            "federated learning (soft labels, E = 2, every 5-th of frames 0-29): 1 of 3 rounds, final model version - (not finished), FL phase 12.3 s (world paused), uploads accepted 1 rejected 1 ({\"non_finite\": 1})\n",
            "  round 0: aggregated in 812 ms, accepted [vehicle_0], rejected [vehicle_1: non_finite], missing [], |Δg| 0.1235\n",
            "  train_phase object lists by model version: {0: 60}\n",
            "  vehicle 1 (vehicle_0) training frames: 6 scheduled, 5 kept, 1 lost, 4 labelled, 1 unlabelled\n",
            "  vehicles that reported no training frames: [vehicle_1]\n",
            "AP@0.7 (R40, %) frames before FL (train phase), 60 frames: from the global map BEV 71.00 3D 52.00; own maps BEV 61.00 3D 42.00 (per vehicle BEV 60.00 -, 3D 40.00 -)\n",
            "AP@0.7 (R40, %) frames after FL (test phase), 0 frames: from the global map BEV - 3D -; own maps BEV - 3D - (per vehicle BEV , 3D )\n",
            "node edge: 1 restarts, deaths: signal 9\n",
            "edge back 413 ms after its death\n",
            "reclaimed the resources of 2 dead node(s) at start-up\n",
        );
        let text = full_report().to_text();
        for (i, (got, want)) in text.lines().zip(want.lines()).enumerate() {
            assert_eq!(got, want, "line {}", i + 1);
        }
        assert_eq!(text, want);
    }

    #[test]
    fn the_phase_lines_print_what_they_name_and_a_run_without_fl_says_how_to_run_it() {
        let mut r = sample_report();
        let pair = |bev: f64, three_d: f64| ApPair {
            bev_r40: Some(bev),
            three_d_r40: Some(three_d),
            ..Default::default()
        };
        let p = r.ap_by_phase.as_mut().unwrap();
        p.test_phase.frames = 30;
        p.test_phase.own_maps = pair(0.5, 0.4);
        p.test_phase.vehicles = vec![pair(0.61, 0.51), pair(0.62, 0.52)];
        let text = r.to_text();
        let line = text
            .lines()
            .find(|l| l.contains("test-phase frames"))
            .unwrap_or_else(|| panic!("no test-phase line:\n{text}"));
        assert!(
            line.ends_with(
                "own maps BEV 50.00 3D 40.00 (per vehicle BEV 61.00 62.00, 3D 51.00 52.00)"
            ),
            "{line}"
        );
        let hint: Vec<&str> = text
            .lines()
            .filter(|l| l.starts_with("live FL: off"))
            .collect();
        assert_eq!(hint.len(), 1, "{text}");
        assert!(
            hint[0].contains("--config config/smoke.toml --set learning.enabled=true"),
            "{}",
            hint[0]
        );
    }
}
