//! The shadow pass of a live-FL run: what the test phase would have scored without the fleet's
//! learning. After the run, off the deadline path, it re-creates the clouds of exactly the
//! test-phase frames the live AP scored (the simulator is deterministic: scenario frame f is
//! the world as built, stepped f times, and each scan is seeded by frame and vehicle), casts
//! them as the world node does, runs w⁰ — `[detector] weights`, loaded as a vehicle loads them
//! ([`invs_nodes::detector::make_detector`]) — on every cloud whose live list arrived, fuses the
//! lists the edge fused (each map's received mask) with the edge's own core and `[fusion]`
//! section, and scores the result with the live AP's function on the same truth. g − w⁰ is then
//! the learning alone: same frames, same vehicles, same lists lost on the way.
//!
//! Where a live list itself came from w⁰ (version 0, or a g of rounds that all kept the
//! previous model), the shadow's list must be identical to it, and a map fused only from such lists identical to the live map: `reproduction` counts
//! both, the check that the shadow saw what the run saw.

use crate::observe::live_ap::{EvalData, LiveAp, LiveFrame};
use crate::observe::monitor::FlObserved;
use invs_geometry::{Detection, Pose};
use invs_msgs::{
    FrameHeader, GLOBAL_MAP_CAPACITY, GlobalMap, MapObject, OBJECT_LIST_CAPACITY, ObjectList,
    ObjectMsg,
};
use invs_nodes::edge::EdgeCore;
use invs_nodes::sim_world::{self, SimWorld};
use invs_nodes::world::WorldSource;
use invs_nodes::{detection_from_map, detection_from_msg, detection_to_msg, pose_to_msg};
use invs_scenario::Config;
use invs_transport::clock::FrameClock;
use serde::Serialize;
use std::fmt::Write as _;
use std::time::{Duration, Instant};

/// The run id of the shadow's edge core (any non-zero id: it only sees its own headers).
const SHADOW_RUN_ID: u64 = 1;

/// How often the pass logs its progress.
const PROGRESS_EVERY: Duration = Duration::from_secs(10);

/// What became of the pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ShadowStatus {
    /// Scored: the test phase ran a learned model and w⁰ was scored beside it.
    Scored,
    /// Scored, but no test-phase list came from a learned model (no FL round aggregated): both
    /// sides are w⁰, so the figures are a reproduction check (difference 0).
    NoLearnedModel,
    /// Not run (`note` says why).
    Skipped,
    /// Started and failed (`note` says why); the run's report is unaffected.
    Failed,
}

/// AP points (100 × AP) of g minus those of w⁰; `None` where either is undefined.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ApGain {
    pub bev: Option<f64>,
    #[serde(rename = "3d")]
    pub three_d: Option<f64>,
}

impl ApGain {
    fn of(g: &invs_eval::ApPair, w0: &invs_eval::ApPair) -> Self {
        let d = |a: Option<f64>, b: Option<f64>| Some(100.0 * (a? - b?));
        Self {
            bev: d(g.bev_r40, w0.bev_r40),
            three_d: d(g.three_d_r40, w0.three_d_r40),
        }
    }
}

/// The shadow's lists and maps against the live ones that w⁰ made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Reproduction {
    /// Live test-phase lists made by w⁰ (see [`w0_versions_below`]), and how many the shadow
    /// made identically (same pose, same boxes and scores, bit for bit).
    pub w0_lists: u64,
    pub w0_lists_identical: u64,
    /// Live maps fused only from lists of w⁰, and how many the shadow fused identically.
    pub w0_maps: u64,
    pub w0_maps_identical: u64,
}

/// The scores of a pass that ran.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShadowScores {
    /// Test-phase frames scored: exactly those of `ap_by_phase.test_phase`.
    pub frames: usize,
    /// First and last scenario frame among them.
    pub scenario_frames: [u32; 2],
    /// Clouds re-created and detected with w⁰.
    pub clouds: u64,
    /// The live test phase (the fleet's model, g once a round aggregated).
    pub with_g: LiveAp,
    /// The same frames with w⁰.
    pub with_w0: LiveAp,
    /// g − w⁰ in AP points: own maps (no fusion) and the global map (fused).
    pub own_maps_gain: ApGain,
    pub global_map_gain: ApGain,
    pub reproduction: Reproduction,
    /// Wall time of the pass (s).
    pub shadow_s: f64,
}

/// `shadow_w0` in report.json: the test phase with g against the same frames with w⁰.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShadowW0 {
    pub status: ShadowStatus,
    /// Why it was skipped or failed, or what a `no_learned_model` result means.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// w⁰: the `[detector] weights` file.
    pub weights: String,
    #[serde(flatten)]
    pub scores: Option<ShadowScores>,
}

/// Why the pass does not run for this run, if it does not.
pub fn skip_reason(cfg: &Config, evaluate: bool, repeat: bool) -> Option<&'static str> {
    if !cfg.learning.enabled {
        Some("live FL off (learning.enabled = false): no learned model to compare with w⁰")
    } else if !cfg.learning.shadow_w0 {
        Some("learning.shadow_w0 = false")
    } else if !evaluate {
        Some("--no-eval: no live AP to compare with")
    } else if repeat {
        Some("a soak repeats the scenario: the pass runs after single runs")
    } else {
        None
    }
}

/// Model versions below this one are w⁰ itself: g after rounds that all kept the previous model
/// (the version counts closed rounds, aggregated or not).
pub fn w0_versions_below(fl: &FlObserved) -> u32 {
    fl.rounds
        .iter()
        .find(|r| r.aggregated == 1)
        .map_or(u32::MAX, |r| r.model_version)
}

/// The pass for a finished run whose monitor kept `eval` and saw `fl` (see the module docs);
/// `evaluate`: the live AP was kept, `repeat`: the scenario repeated (soak).
pub fn for_run(
    cfg: &Config,
    eval: &EvalData,
    fl: &FlObserved,
    evaluate: bool,
    repeat: bool,
) -> ShadowW0 {
    let weights = cfg.detector.weights.display().to_string();
    let done = |status, note: String, scores| ShadowW0 {
        status,
        note: Some(note),
        weights: weights.clone(),
        scores,
    };
    if let Some(why) = skip_reason(cfg, evaluate, repeat) {
        return done(ShadowStatus::Skipped, why.to_string(), None);
    }
    match score(cfg, eval, w0_versions_below(fl)) {
        Ok((s, _)) if s.frames == 0 => done(
            ShadowStatus::Skipped,
            "the run scored no test-phase frame".into(),
            None,
        ),
        Ok((s, learned)) if learned => ShadowW0 {
            status: ShadowStatus::Scored,
            note: None,
            weights,
            scores: Some(s),
        },
        Ok((s, _)) => done(
            ShadowStatus::NoLearnedModel,
            "no test-phase list came from a learned model (no FL round aggregated): both \
             sides ran w⁰, so this is a reproduction check"
                .into(),
            Some(s),
        ),
        Err(e) => {
            tracing::warn!("shadow pass failed: {e:#}");
            done(ShadowStatus::Failed, format!("{e:#}"), None)
        }
    }
}

/// The scores, and whether some test-phase list came from a learned model (a version from
/// `w0_below` on).
fn score(cfg: &Config, eval: &EvalData, w0_below: u32) -> anyhow::Result<(ShadowScores, bool)> {
    let t0 = Instant::now();
    let end = cfg.learning.train_frames_end;
    let test = |f: u32| f >= end;
    let frames: Vec<(u64, &LiveFrame)> = eval.scored_frames(test).collect();
    let (k, rule) = eval.fleet();
    let learned = frames.iter().any(|(_, f)| {
        f.lists
            .iter()
            .flatten()
            .any(|l| l.model_version >= w0_below)
    });
    tracing::info!(
        frames = frames.len(),
        weights = %cfg.detector.weights.display(),
        "shadow pass: the test-phase frames again with w⁰ (off the deadline path)"
    );
    let mut pass = Pass::new(cfg, k, w0_below)?;
    let mut shadow = EvalData::new(k, rule);
    let mut repro = Reproduction::default();
    let mut last_log = Instant::now();
    for (i, &(seq, f)) in frames.iter().enumerate() {
        pass.frame(seq, f, &mut shadow, &mut repro)?;
        if last_log.elapsed() >= PROGRESS_EVERY {
            last_log = Instant::now();
            tracing::info!(
                done = i + 1,
                frames = frames.len(),
                elapsed_s = format!("{:.1}", t0.elapsed().as_secs_f64()),
                "shadow pass"
            );
        }
    }
    let scenario_frames = [
        frames.first().map_or(0, |(_, f)| f.scenario_frame),
        frames.last().map_or(0, |(_, f)| f.scenario_frame),
    ];
    let with_g = eval.live_ap_where(test);
    let with_w0 = shadow.live_ap_where(test);
    let s = ShadowScores {
        frames: frames.len(),
        scenario_frames,
        clouds: pass.clouds,
        own_maps_gain: ApGain::of(&with_g.own_maps, &with_w0.own_maps),
        global_map_gain: ApGain::of(&with_g.global_map, &with_w0.global_map),
        with_g,
        with_w0,
        reproduction: repro,
        shadow_s: t0.elapsed().as_secs_f64(),
    };
    tracing::info!(
        frames = s.frames,
        clouds = s.clouds,
        shadow_s = format!("{:.1}", s.shadow_s),
        "shadow pass done"
    );
    Ok((s, learned))
}

/// The shadow's world, detector and edge, and their reused buffers.
struct Pass<'c> {
    cfg: &'c Config,
    k: usize,
    world: SimWorld,
    detector: Box<dyn invs_nodes::detector::LocalDetector>,
    edge: EdgeCore,
    /// Live lists of a version below this one came from w⁰.
    w0_below: u32,
    cloud: Vec<[f32; 4]>,
    dets: Vec<Detection>,
    list: Box<ObjectList>,
    map: Box<GlobalMap>,
    clouds: u64,
}

impl<'c> Pass<'c> {
    fn new(cfg: &'c Config, k: usize, w0_below: u32) -> anyhow::Result<Self> {
        let world = sim_world::make(cfg)?;
        let frame_clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);
        Ok(Self {
            cfg,
            k,
            cloud: Vec::with_capacity(world.max_points_per_scan()),
            world,
            detector: invs_nodes::detector::make_detector(cfg)?,
            edge: EdgeCore::new(k, frame_clock, &cfg.fusion, SHADOW_RUN_ID)?,
            w0_below,
            dets: Vec::new(),
            list: Box::new(ObjectList {
                count: 0,
                _reserved: 0,
                objects: [ObjectMsg::default(); OBJECT_LIST_CAPACITY],
            }),
            map: Box::new(GlobalMap {
                count: 0,
                _reserved: 0,
                objects: [MapObject::default(); GLOBAL_MAP_CAPACITY],
            }),
            clouds: 0,
        })
    }

    /// The world at scenario frame `f`: stepped forward, or built anew when it is past `f`
    /// (a repeated scenario).
    fn seek(&mut self, f: u32) -> anyhow::Result<()> {
        if self.world.frame() > f {
            self.world = sim_world::make(self.cfg)?;
        }
        while self.world.frame() < f {
            self.world.step();
        }
        Ok(())
    }

    /// Run frame `seq` (live material `f`) into `shadow`, with w⁰.
    fn frame(
        &mut self,
        seq: u64,
        f: &LiveFrame,
        shadow: &mut EvalData,
        repro: &mut Reproduction,
    ) -> anyhow::Result<()> {
        self.seek(f.scenario_frame)?;
        shadow.set_truth(seq, f.scenario_frame, &f.truth);
        let live_list = |v: usize| f.lists.get(v).and_then(Option::as_ref);
        let fused_mask = f.map_mask.unwrap_or(0);
        let base = FrameHeader {
            scenario_frame: f.scenario_frame,
            ..FrameHeader::new(SHADOW_RUN_ID, seq, 0)
        };
        self.edge.on_tick(&base);
        for v in 0..self.k {
            let fused = fused_mask & (1 << v) != 0;
            let live = live_list(v);
            if !fused && live.is_none() {
                continue;
            }
            let pose = self.detect(v);
            let sent: Vec<Detection> = self.list.objects[..self.list.count as usize]
                .iter()
                .map(detection_from_msg)
                .collect();
            if let Some(l) = live.filter(|l| l.model_version < self.w0_below) {
                repro.w0_lists += 1;
                repro.w0_lists_identical +=
                    u64::from(l.reported_world_from_vehicle == pose && l.objects == sent);
            }
            if fused {
                let h = FrameHeader {
                    vehicle_id: v as u32,
                    count: self.list.count,
                    world_from_vehicle: pose_to_msg(&pose),
                    ..base
                };
                self.edge.on_list(v, &h, &self.list, 0);
            }
            if live.is_some() {
                shadow.set_list(seq, v, pose, 0, sent);
            }
        }
        let Some(mask) = f.map_mask else {
            return Ok(());
        };
        let Some(_) = self.edge.fuse(0) else {
            anyhow::bail!("the shadow edge did not fuse frame {seq}");
        };
        self.edge.write_map(&mut self.map);
        let map: Vec<Detection> = self.map.objects[..self.map.count as usize]
            .iter()
            .map(detection_from_map)
            .collect();
        let all_w0 = (0..self.k)
            .filter(|v| mask & (1 << v) != 0)
            .all(|v| live_list(v).is_some_and(|l| l.model_version < self.w0_below));
        if all_w0 {
            repro.w0_maps += 1;
            repro.w0_maps_identical += u64::from(map == f.map);
        }
        shadow.set_map(seq, f.scenario_frame, mask, map);
        Ok(())
    }

    /// Vehicle `v`'s cloud of the current frame through w⁰ into `self.list`, as the vehicle
    /// publishes it; returns the pose the vehicle reports.
    fn detect(&mut self, v: usize) -> Pose {
        cast(&mut self.world, v, &mut self.cloud);
        self.clouds += 1;
        self.dets.clear();
        self.detector.detect(&self.cloud, &mut self.dets);
        let n = self.dets.len().min(OBJECT_LIST_CAPACITY);
        for (i, d) in self.dets[..n].iter().enumerate() {
            self.list.objects[i] = detection_to_msg(d, i as u32);
        }
        self.list.count = n as u32;
        self.world.reported_world_from_vehicle(v)
    }
}

/// Vehicle `v`'s cloud of the world's current frame into `out`, as the world node casts it
/// into its shared-memory sample: the in-order, gap-free prefix of the scan, at most
/// `max_points_per_scan` points.
pub fn cast<W: WorldSource>(world: &mut W, v: usize, out: &mut Vec<[f32; 4]>) {
    let cap = world.max_points_per_scan();
    out.clear();
    world.scan(v, |i, p| {
        if i == out.len() && out.len() < cap {
            out.push(p);
        }
    });
}

impl ShadowW0 {
    /// The report's text block.
    pub fn to_text(&self) -> String {
        let mut o = String::new();
        let Some(s) = &self.scores else {
            let _ = writeln!(
                o,
                "shadow pass (the test phase with w⁰): {} — {}",
                match self.status {
                    ShadowStatus::Failed => "failed",
                    _ => "skipped",
                },
                self.note.as_deref().unwrap_or("")
            );
            return o;
        };
        let f = |v: Option<f64>| v.map_or("-".into(), |x| format!("{:.2}", 100.0 * x));
        let d = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:+.2}"));
        let r = &s.reproduction;
        let _ = writeln!(
            o,
            "test phase, learned g against w⁰ ({}) on the same {} frames (scenario frames \
             {}-{}; shadow pass {:.1} s, {} clouds; lists of w⁰ reproduced {}/{}, maps {}/{}):",
            self.weights,
            s.frames,
            s.scenario_frames[0],
            s.scenario_frames[1],
            s.shadow_s,
            s.clouds,
            r.w0_lists_identical,
            r.w0_lists,
            r.w0_maps_identical,
            r.w0_maps
        );
        for (name, g, w0, gain) in [
            (
                "own maps  ",
                &s.with_g.own_maps,
                &s.with_w0.own_maps,
                s.own_maps_gain,
            ),
            (
                "global map",
                &s.with_g.global_map,
                &s.with_w0.global_map,
                s.global_map_gain,
            ),
        ] {
            let _ = writeln!(
                o,
                "  {name} AP@0.7 BEV g {} w⁰ {} ({}), 3D g {} w⁰ {} ({})",
                f(g.bev_r40),
                f(w0.bev_r40),
                d(gain.bev),
                f(g.three_d_r40),
                f(w0.three_d_r40),
                d(gain.three_d)
            );
        }
        if let Some(n) = &self.note {
            let _ = writeln!(o, "  {n}");
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_nodes::world::WorldSource;

    fn smoke() -> Config {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        Config::load(&root.join("config/smoke.toml")).unwrap().0
    }

    #[test]
    fn the_gain_is_in_ap_points_and_undefined_where_either_side_is() {
        let pair = |bev, three_d| invs_eval::ApPair {
            bev_r40: bev,
            three_d_r40: three_d,
            ..Default::default()
        };
        let g = ApGain::of(&pair(Some(0.5), None), &pair(Some(0.25), Some(0.1)));
        assert_eq!(g.bev, Some(25.0));
        assert_eq!(g.three_d, None);
    }

    #[test]
    fn the_pass_is_skipped_with_its_reason() {
        let mut cfg = smoke();
        let eval = EvalData::new(2, cfg.map_rule());
        let s = for_run(&cfg, &eval, &FlObserved::default(), true, false);
        assert_eq!(s.status, ShadowStatus::Skipped);
        assert!(s.note.as_deref().unwrap().contains("live FL off"), "{s:?}");
        assert!(
            s.to_text().contains("skipped — live FL off"),
            "{}",
            s.to_text()
        );
        cfg.learning.enabled = true;
        cfg.learning.shadow_w0 = false;
        let s = for_run(&cfg, &eval, &FlObserved::default(), true, false);
        assert_eq!(s.note.as_deref(), Some("learning.shadow_w0 = false"));
        cfg.learning.shadow_w0 = true;
        assert!(
            skip_reason(&cfg, false, false)
                .unwrap()
                .contains("--no-eval")
        );
        assert!(skip_reason(&cfg, true, true).unwrap().contains("soak"));
        assert_eq!(skip_reason(&cfg, true, false), None);
        let json = serde_json::to_value(&s).unwrap();
        assert_eq!(json["status"], "skipped");
        assert!(json.get("frames").is_none(), "{json}");
    }

    /// The smoke scenario with live FL whose last `test` frames are the test phase, with the
    /// shipped detector as w⁰.
    fn learning_smoke(test: u32) -> Config {
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let mut cfg = smoke();
        cfg.learning.enabled = true;
        cfg.learning.train_frames_end = cfg.scenario.frames - test;
        cfg.detector.weights = root.join(&cfg.detector.weights);
        cfg
    }

    /// A run as the nodes make it, written independently of the pass: frame f of the world
    /// stepped f times, every vehicle's scan through w⁰, the edge's fusion of the lists that
    /// arrived — except vehicle 1's list of the first test frame (lost on the way), and with
    /// `shift` the lists and maps of each frame made from the clouds of the frame before.
    fn live_run(cfg: &Config, shift: bool) -> EvalData {
        let k = cfg.traffic.intelligent_vehicles as usize;
        let mut eval = EvalData::new(k, cfg.map_rule());
        let mut world = sim_world::make(cfg).unwrap();
        let mut det = invs_nodes::detector::make_detector(cfg).unwrap();
        let clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);
        let mut edge = EdgeCore::new(k, clock, &cfg.fusion, 9).unwrap();
        let mut truth = Box::new(invs_msgs::TruthList {
            count: 0,
            _reserved: 0,
            objects: [invs_msgs::TruthObject::default(); invs_msgs::TRUTH_CAPACITY],
        });
        let mut list = Box::new(ObjectList {
            count: 0,
            _reserved: 0,
            objects: [ObjectMsg::default(); OBJECT_LIST_CAPACITY],
        });
        let mut map = Box::new(GlobalMap {
            count: 0,
            _reserved: 0,
            objects: [MapObject::default(); GLOBAL_MAP_CAPACITY],
        });
        let first_test = cfg.learning.train_frames_end;
        for seq in 0..cfg.scenario.frames as u64 {
            let f = seq as u32;
            if f > 0 {
                world.step();
            }
            if f + u32::from(shift) < first_test || f + u32::from(shift) >= cfg.scenario.frames {
                continue;
            }
            let scenario_frame = f + u32::from(shift);
            let base = FrameHeader {
                scenario_frame,
                ..FrameHeader::new(9, seq, 0)
            };
            edge.on_tick(&base);
            for v in 0..k {
                let mut cloud = Vec::new();
                world.scan(v, |_, p| cloud.push(p));
                let mut dets = Vec::new();
                det.detect(&cloud, &mut dets);
                dets.truncate(OBJECT_LIST_CAPACITY);
                for (i, d) in dets.iter().enumerate() {
                    list.objects[i] = detection_to_msg(d, i as u32);
                }
                list.count = dets.len() as u32;
                let pose = world.reported_world_from_vehicle(v);
                if v == 1 && scenario_frame == first_test {
                    continue;
                }
                let h = FrameHeader {
                    vehicle_id: v as u32,
                    count: list.count,
                    world_from_vehicle: pose_to_msg(&pose),
                    ..base
                };
                edge.on_list(v, &h, &list, 0);
                let got = list.objects[..dets.len()].iter().map(detection_from_msg);
                eval.set_list(seq, v, pose, 0, got.collect());
            }
            let out = edge.fuse(0).unwrap();
            edge.write_map(&mut map);
            let m = map.objects[..map.count as usize]
                .iter()
                .map(detection_from_map);
            eval.set_map(
                seq,
                scenario_frame,
                out.received_mask.words[0] as u32,
                m.collect(),
            );
            world.truth(&mut truth);
            eval.set_truth(seq, scenario_frame, &truth.objects[..truth.count as usize]);
        }
        eval
    }

    /// g = w⁰: the shadow reproduces every list and map of the run and the difference is
    /// exactly 0; a run whose clouds are one frame off is caught.
    #[test]
    fn with_g_equal_to_w0_the_difference_is_exactly_zero() {
        let cfg = learning_smoke(6);
        let s = for_run(
            &cfg,
            &live_run(&cfg, false),
            &FlObserved::default(),
            true,
            false,
        );
        assert_eq!(s.status, ShadowStatus::NoLearnedModel, "{s:?}");
        let sc = s.scores.as_ref().unwrap();
        assert_eq!(sc.frames, 6);
        assert_eq!(sc.scenario_frames, [54, 59]);
        assert_eq!(sc.clouds, 11, "vehicle 1's lost list is not re-made");
        let r = sc.reproduction;
        assert_eq!((r.w0_lists, r.w0_lists_identical), (11, 11), "{r:?}");
        assert_eq!((r.w0_maps, r.w0_maps_identical), (6, 6), "{r:?}");
        assert!(sc.with_w0.own_maps.num_det > 0, "w⁰ detects: {sc:?}");
        assert_eq!(sc.with_g, sc.with_w0);
        for gain in [sc.own_maps_gain, sc.global_map_gain] {
            assert_eq!(gain.bev, Some(0.0), "{sc:?}");
            assert_eq!(gain.three_d, Some(0.0), "{sc:?}");
        }
        let text = s.to_text();
        assert!(
            text.contains("lists of w⁰ reproduced 11/11, maps 6/6"),
            "{text}"
        );
        assert!(text.contains("(+0.00)"), "{text}");

        let off = for_run(
            &cfg,
            &live_run(&cfg, true),
            &FlObserved::default(),
            true,
            false,
        );
        let r = off.scores.unwrap().reproduction;
        assert!(
            r.w0_lists_identical < r.w0_lists,
            "clouds a frame off: {r:?}"
        );
    }

    #[test]
    fn w0_lasts_until_the_first_round_that_aggregated() {
        let round = |model_version, aggregated| invs_msgs::FlStatus {
            model_version,
            aggregated,
            ..Default::default()
        };
        let mut fl = FlObserved::default();
        assert_eq!(w0_versions_below(&fl), u32::MAX, "no round: w⁰ throughout");
        fl.rounds = vec![round(1, 0), round(2, 0)];
        assert_eq!(w0_versions_below(&fl), u32::MAX, "every round kept w⁰");
        fl.rounds.push(round(3, 1));
        fl.rounds.push(round(4, 0));
        assert_eq!(w0_versions_below(&fl), 3, "g of version 3 on is learned");
    }

    /// A cast is the world's scan, cut as the world node cuts it into its loan.
    #[test]
    fn a_cast_is_the_scan_of_the_frame() {
        let cfg = smoke();
        let mut w = sim_world::make(&cfg).unwrap();
        w.step();
        let mut a = Vec::new();
        cast(&mut w, 1, &mut a);
        let mut b = Vec::new();
        w.scan(1, |_, p| b.push(p));
        assert!(!a.is_empty());
        assert_eq!(a, b);
        // Deterministic: the same frame again, and not the other vehicle's.
        let mut c = Vec::new();
        cast(&mut w, 1, &mut c);
        assert_eq!(a, c);
        cast(&mut w, 0, &mut c);
        assert_ne!(a, c);
    }
}
