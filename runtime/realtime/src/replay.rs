//! Replay: drives one node's core on exactly the recorded inputs of an MCAP recording, with a
//! [`ManualClock`] set to the recorded times, and compares its outputs with the recorded ones.
//!
//! The edge's output depends on arrival timing through the fusion bound: a frame is fused when
//! all K lists are in or when the bound passes, whichever is first, so which lists went into a
//! map, whether it was fused at the bound, which lists were late and each list's transit time
//! all depend on *when* each list reached the edge. A replay that fed the lists as fast as it
//! can (or at the recorded pace on another machine's scheduler) would fuse other sets. The
//! recording holds what the edge saw: each map's header names the lists it fused
//! (`received_mask`), their transit (`list_transit_ns`: edge receive − vehicle send) and its
//! own send and fusion times. So the replay puts every fused list at the edge's own receive
//! time (`send_ns + list_transit_ns[k]`), every list the map did not take after the map's
//! fusion, and wakes the core exactly where the edge fused (`map.send_ns − map.fusion_ns`),
//! all on the manual clock. The core then decides for itself, with the same code as the live
//! edge; nothing of the comparison is relaxed except the two fields that are measurements of
//! this machine's speed (`fusion_ns`, `send_ns`).

use crate::clock::{Clock, FrameClock, ManualClock};
use crate::nodes::edge::EdgeCore;
use crate::transport::my_layout_hash;
use anyhow::Context;
use invs_msgs::{
    FrameHeader, GLOBAL_MAP_CAPACITY, GlobalMap, MapHeader, MapObject, OBJECT_LIST_CAPACITY,
    ObjectList, ObjectMsg, PHASE_FL_PAUSE, PhaseMsg, Point,
};
use invs_record::reader::Recording;
use invs_record::{Stream, bytes_of, read_pod, read_pod_slice};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Which node to replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Only {
    Edge,
    Vehicle(u32),
}

impl std::str::FromStr for Only {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "edge" {
            return Ok(Only::Edge);
        }
        s.strip_prefix("vehicle_")
            .and_then(|k| k.parse().ok())
            .map(Only::Vehicle)
            .ok_or_else(|| format!("{s:?}: expected `edge` or `vehicle_K` (e.g. vehicle_0)"))
    }
}

#[derive(Debug, Clone)]
pub struct ReplayOptions {
    pub only: Only,
    /// Pace: Some(r) = r × the recorded pace, None = as fast as it goes.
    pub rate: Option<f64>,
    /// A vehicle's detector weights instead of the recorded config's.
    pub weights: Option<PathBuf>,
}

/// What a replay produced and how it compares.
#[derive(Debug, Clone, Default)]
pub struct ReplayOutcome {
    /// "global maps" or "object lists".
    pub what: &'static str,
    /// Recorded outputs compared.
    pub frames: usize,
    /// Of them, identical.
    pub identical: usize,
    /// Recorded outputs left out (why in `notes`).
    pub skipped: usize,
    /// The first differences, one line each.
    pub differences: Vec<String>,
    pub notes: Vec<String>,
}

impl ReplayOutcome {
    pub fn summary_line(&self) -> String {
        format!(
            "replayed {} frames, {}/{} {} identical",
            self.frames, self.identical, self.frames, self.what
        )
    }
}

const MAX_LISTED: usize = 10;

/// Replays `rec` (see the module docs).
pub fn replay(rec: &Recording, opts: &ReplayOptions) -> anyhow::Result<ReplayOutcome> {
    let meta = rec.require_replayable(my_layout_hash())?;
    let mut cfg = invs_scenario::Config::from_toml_str(
        &meta.config_toml,
        Path::new(&format!("{} (as recorded)", meta.config_path)),
    )
    .context("the recording's scenario config")?;
    if let Some(w) = &opts.weights {
        cfg.detector.weights = w.clone();
    }
    match opts.only {
        Only::Edge => replay_edge(rec, &cfg, meta.run_id, opts.rate),
        Only::Vehicle(k) => {
            anyhow::ensure!(
                k < meta.vehicles,
                "vehicle_{k}: the recording has vehicles 0..{}",
                meta.vehicles
            );
            replay_vehicle(
                rec,
                &cfg,
                k,
                opts.rate,
                opts.weights.is_some(),
                meta.cloud_every,
            )
        }
    }
}

/// Sleeps so that recorded time `t_ns` (from `t0_ns`) is reached at `rate` × the recorded pace.
struct Pace {
    rate: Option<f64>,
    t0_ns: Option<u64>,
    wall0: Instant,
}

impl Pace {
    fn new(rate: Option<f64>) -> Self {
        Self {
            rate: rate.filter(|r| r.is_finite() && *r > 0.0),
            t0_ns: None,
            wall0: Instant::now(),
        }
    }
    fn wait(&mut self, t_ns: u64) {
        let Some(rate) = self.rate else { return };
        let t0 = *self.t0_ns.get_or_insert(t_ns);
        let due = Duration::from_secs_f64(t_ns.saturating_sub(t0) as f64 / 1e9 / rate);
        if let Some(d) = due.checked_sub(self.wall0.elapsed()) {
            std::thread::sleep(d);
        }
    }
}

enum Event {
    Tick(Box<FrameHeader>),
    List {
        k: usize,
        h: Box<FrameHeader>,
        list: Box<ObjectList>,
        recv_ns: u64,
    },
    Pause,
    /// The edge fused a recorded map here.
    Wake,
}

impl Event {
    /// At one instant, inputs come before the wake that reads them.
    fn order(&self) -> u8 {
        match self {
            Event::Tick(_) => 0,
            Event::List { .. } => 1,
            Event::Pause => 2,
            Event::Wake => 3,
        }
    }
}

fn empty_map() -> Box<GlobalMap> {
    Box::new(GlobalMap {
        count: 0,
        _reserved: 0,
        objects: [MapObject::default(); GLOBAL_MAP_CAPACITY],
    })
}

/// The header fields a replay reproduces: all but the two timing measurements.
fn comparable(h: &MapHeader) -> MapHeader {
    MapHeader {
        fusion_ns: 0,
        send_ns: 0,
        ..*h
    }
}

fn describe_map_difference(
    rec: &MapHeader,
    got: &MapHeader,
    rm: &GlobalMap,
    gm: &GlobalMap,
) -> String {
    let (a, b) = (comparable(rec), comparable(got));
    let mut what = Vec::new();
    macro_rules! field {
        ($($f:ident),*) => {$(
            if a.$f != b.$f {
                what.push(format!("{} recorded {:?} replayed {:?}", stringify!($f), a.$f, b.$f));
            }
        )*};
    }
    field!(
        run_id,
        capture_ns,
        received_mask,
        fused_at_bound,
        late_lists,
        rejected_objects,
        rejected_lists,
        skipped_frames,
        student_mask,
        list_transit_ns
    );
    if rm.count != gm.count {
        what.push(format!(
            "objects recorded {} replayed {}",
            rm.count, gm.count
        ));
    } else if bytes_of(rm) != bytes_of(gm) {
        what.push("object values differ".into());
    }
    format!("frame {}: {}", rec.frame, what.join(", "))
}

/// A list its frame's map did not take: (send_ns, vehicle, index of its frame's map, header,
/// list).
type LateList = (u64, usize, usize, Box<FrameHeader>, Box<ObjectList>);

fn replay_edge(
    rec: &Recording,
    cfg: &invs_scenario::Config,
    run_id: u64,
    rate: Option<f64>,
) -> anyhow::Result<ReplayOutcome> {
    let k = cfg.traffic.intelligent_vehicles as usize;
    let frame_clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);
    let clock = ManualClock::new(0);
    let mut core = EdgeCore::new(k, frame_clock, &cfg.fusion, run_id)?
        .with_clock(Arc::new(clock.clone()) as Arc<dyn Clock>);
    core.student_l2_threshold = cfg.learning.student_l2_threshold;

    // The recorded maps, and when the edge fused each one.
    let mut maps: Vec<(Box<MapHeader>, Box<GlobalMap>)> = Vec::new();
    for m in rec.of(Stream::GlobalMap) {
        let (Some(h), Some(p)) = (
            read_pod::<MapHeader>(&m.header),
            read_pod::<GlobalMap>(&m.payload),
        ) else {
            anyhow::bail!("{}: a global-map message is too short", rec.path.display());
        };
        maps.push((h, p));
    }
    anyhow::ensure!(
        !maps.is_empty(),
        "{}: no global maps were recorded, nothing to compare",
        rec.path.display()
    );
    let fused_at = |h: &MapHeader| h.send_ns.saturating_sub(h.fusion_ns);
    let by_frame: HashMap<u64, usize> = maps
        .iter()
        .enumerate()
        .map(|(i, (h, _))| (h.frame, i))
        .collect();

    let mut events: Vec<(u64, Event)> = Vec::new();
    for m in rec.of(Stream::Tick) {
        if let Some(h) = read_pod::<FrameHeader>(&m.header) {
            let t = if h.send_ns != 0 {
                h.send_ns
            } else {
                h.capture_ns
            };
            events.push((t, Event::Tick(h)));
        }
    }
    let mut late: Vec<LateList> = Vec::new();
    for v in 0..k {
        for m in rec.of(Stream::Objects(v as u32)) {
            let (Some(h), Some(list)) = (
                read_pod::<FrameHeader>(&m.header),
                read_pod::<ObjectList>(&m.payload),
            ) else {
                continue;
            };
            let t = match by_frame.get(&h.frame).map(|&i| (i, &*maps[i].0)) {
                // Fused: at the edge's own receive time, which its map recorded.
                Some((_, mh)) if mh.received_mask & (1 << v) != 0 && mh.run_id == h.run_id => {
                    h.send_ns.saturating_add(mh.list_transit_ns[v])
                }
                // Not taken by its frame's map: late, placed below.
                Some((i, _)) => {
                    late.push((h.send_ns, v, i, h, list));
                    continue;
                }
                None => h.send_ns,
            };
            events.push((
                t,
                Event::List {
                    k: v,
                    h,
                    list,
                    recv_ns: t,
                },
            ));
        }
    }
    // A late list reached the edge after its frame's fusion, and the edge counted it into the
    // `late_lists` of the next map it published: each map's count says how many arrived in its
    // window (after the previous map, up to it). Late lists are handed out to those windows in
    // the order they were sent, never to a window before their own frame's map.
    late.sort_by_key(|l| (l.0, l.1));
    let mut room: Vec<u32> = maps.iter().map(|(h, _)| h.late_lists).collect();
    let mut window = 0usize;
    let mut uncounted = 0usize;
    for (send_ns, v, own, h, list) in late {
        let mut i = window.max(own + 1);
        while i < room.len() && room[i] == 0 {
            i += 1;
        }
        if i >= room.len() {
            // Counted by no map: the edge never received it (its 2-sample queue overflowed,
            // or it came after the last map). A late list's content is never used, only
            // counted, so leaving it out is what the edge saw.
            uncounted += 1;
            continue;
        }
        room[i] -= 1;
        window = i;
        // Inside the window: after the previous map, at the latest with this one.
        let t = send_ns
            .max(fused_at(&maps[i - 1].0) + 1)
            .min(fused_at(&maps[i].0));
        events.push((
            t,
            Event::List {
                k: v,
                h,
                list,
                recv_ns: t,
            },
        ));
    }
    for m in rec.of(Stream::Phase) {
        if let Some(p) = read_pod::<PhaseMsg>(&m.payload)
            && p.phase == PHASE_FL_PAUSE
        {
            events.push((p.send_ns, Event::Pause));
        }
    }
    for (h, _) in &maps {
        events.push((fused_at(h), Event::Wake));
    }
    events.sort_by_key(|(t, e)| (*t, e.order()));

    let mut replayed: HashMap<u64, (MapHeader, Box<GlobalMap>)> = HashMap::new();
    let mut extra = Vec::new();
    let mut pause = false;
    let mut pace = Pace::new(rate);
    let mut emit = |core: &mut EdgeCore, now: u64| {
        while let Some(out) = core.fuse(now) {
            let h = core.header(&out);
            let mut m = empty_map();
            core.write_map(&mut m);
            if !by_frame.contains_key(&h.frame) {
                extra.push(h.frame);
            }
            replayed.insert(h.frame, (h, m));
            if !core.ready(now) {
                break;
            }
        }
    };
    for (t, e) in events {
        pace.wait(t);
        clock.set(t);
        match e {
            Event::Tick(h) => core.on_tick(&h),
            Event::List {
                k,
                h,
                list,
                recv_ns,
            } => core.on_list(k, &h, &list, recv_ns),
            Event::Pause => pause = true,
            Event::Wake => {
                if core.ready(t) {
                    emit(&mut core, t);
                }
                // The world paused for FL: the edge fuses every open frame with what it has.
                if pause {
                    while core.bound_ns().is_some() {
                        emit(&mut core, t);
                    }
                    pause = false;
                }
            }
        }
    }

    let mut o = ReplayOutcome {
        what: "global maps",
        frames: maps.len(),
        ..Default::default()
    };
    if uncounted > 0 {
        o.notes.push(format!(
            "{uncounted} late lists the recording has were counted by no map (the edge's queue \
             dropped them, or they came after its last map); not replayed"
        ));
    }
    for (h, m) in &maps {
        match replayed.get(&h.frame) {
            Some((gh, gm))
                if comparable(h) == comparable(gh) && bytes_of(&**m) == bytes_of(&**gm) =>
            {
                o.identical += 1
            }
            Some((gh, gm)) => o.differences.push(describe_map_difference(h, gh, m, gm)),
            None => o.differences.push(format!(
                "frame {}: recorded, but the replay fused no map for it",
                h.frame
            )),
        }
    }
    for f in extra {
        o.differences.push(format!(
            "frame {f}: the replay fused a map the recording does not have"
        ));
    }
    o.differences.truncate(MAX_LISTED);
    Ok(o)
}

fn replay_vehicle(
    rec: &Recording,
    cfg: &invs_scenario::Config,
    k: u32,
    rate: Option<f64>,
    other_weights: bool,
    cloud_every: u32,
) -> anyhow::Result<ReplayOutcome> {
    let mut det = crate::nodes::vehicle::make_detector(cfg)?;
    let clouds: HashMap<u64, (Box<FrameHeader>, Vec<Point>)> = rec
        .of(Stream::Points(k))
        .filter_map(|m| {
            let h = read_pod::<FrameHeader>(&m.header)?;
            Some((h.frame, (h, read_pod_slice::<Point>(&m.payload))))
        })
        .collect();
    let mut o = ReplayOutcome {
        what: "object lists",
        ..Default::default()
    };
    let mut pace = Pace::new(rate);
    let mut dets = Vec::with_capacity(OBJECT_LIST_CAPACITY * 2);
    let mut later_models = 0;
    let mut not_recorded = 0;
    let (mut objects_recorded, mut objects_replayed) = (0usize, 0usize);
    for m in rec.of(Stream::Objects(k)) {
        let (Some(h), Some(list)) = (
            read_pod::<FrameHeader>(&m.header),
            read_pod::<ObjectList>(&m.payload),
        ) else {
            continue;
        };
        if h.model_version != 0 && !other_weights {
            // Detected with a federated global model: not the recorded config's weights.
            later_models += 1;
            continue;
        }
        pace.wait(h.capture_ns);
        let Some((ch, pts)) = clouds.get(&h.frame) else {
            if cloud_every != 1 {
                // Recorded with --record-clouds N: this frame's cloud was left out by design.
                not_recorded += 1;
                continue;
            }
            o.frames += 1;
            o.differences.push(format!(
                "frame {}: its cloud is not in the recording",
                h.frame
            ));
            continue;
        };
        o.frames += 1;
        let n = (ch.count as usize).min(pts.len());
        dets.clear();
        det.detect(Point::as_arrays(&pts[..n]), &mut dets);
        let count = dets.len().min(OBJECT_LIST_CAPACITY);
        let mine: Vec<ObjectMsg> = dets[..count]
            .iter()
            .enumerate()
            .map(|(i, d)| crate::nodes::detection_to_msg(d, i as u32))
            .collect();
        let theirs = &list.objects[..(list.count as usize).min(OBJECT_LIST_CAPACITY)];
        objects_recorded += theirs.len();
        objects_replayed += mine.len();
        if mine.len() == theirs.len()
            && invs_record::bytes_of_slice(&mine) == invs_record::bytes_of_slice(theirs)
        {
            o.identical += 1;
        } else {
            o.differences.push(format!(
                "frame {}: recorded {} objects, replayed {}",
                h.frame,
                theirs.len(),
                mine.len()
            ));
        }
    }
    if other_weights {
        // Comparing models on identical clouds: how many boxes each found.
        o.notes.push(format!(
            "objects over the compared lists: recorded {objects_recorded}, replayed with the \
             other weights {objects_replayed}"
        ));
    }
    if not_recorded > 0 {
        o.skipped += not_recorded;
        o.notes.push(format!(
            "{not_recorded} lists have no recorded cloud (recorded with clouds of every \
             {cloud_every}-th frame only)"
        ));
    }
    if later_models > 0 {
        o.skipped += later_models;
        o.notes.push(format!(
            "{later_models} lists were detected with a federated global model (model_version > 0) \
             and are not compared; --weights W compares them against W"
        ));
    }
    o.differences.truncate(MAX_LISTED);
    Ok(o)
}
