//! A fleet process: many noise-model or recorded vehicles (`[runtime] detector =
//! "noise-model"` or `"recorded"`) in one process, `invs-runtime node fleet --vehicles a..b`.
//! Synthetic load for the edge: no cloud, no network. Each hosted vehicle has its own iceoryx2
//! node (`vehicle_<k>`, the name a real vehicle has), reads its own seen service (what the
//! world's coarse visibility cast says it could see, in its frame, stamped as its cloud would
//! be), makes its object list — through the shipped detector's measured error model
//! (`invs_perception::noise_model`, seeded by the scenario seed, frame and vehicle), or as the
//! list it published in that scenario frame of a recording ([`RecordedLists`]) — and
//! publishes it on the service a real vehicle uses, with
//! the same header rules ([`VehicleCore`]: stale inputs counted, lists that could not make the
//! fusion bound shed) — so the edge cannot tell them from real vehicles.
//!
//! One WaitSet waits on every hosted vehicle's seen listener; a wake-up handles only the
//! vehicles whose listener fired (looked up by attachment id), allocating nothing.

use crate::NodeContext;
use crate::recorded_lists::RecordedLists;
use crate::vehicle::{CloudVerdict, ListOut, VehicleCore, publish_list};
use anyhow::Context;
use iceoryx2::prelude::*;
use invs_geometry::{Box3d, Detection};
use invs_msgs::{FrameHeader, OBJECT_LIST_CAPACITY, SEEN_CAPACITY, SeenList};
use invs_perception::noise_model::{NoiseModel, SeenTruth};
use invs_scenario::runtime::VehicleDetector;
use invs_transport::clock::{Clock, FrameClock};
use invs_transport::{self as transport, IpcService, Newest, WaitSetContext, should_stop};
use std::ops::Range;

/// The seed of vehicle `k`'s list for scenario frame `frame`: the same scenario gives the same
/// lists, every vehicle and frame its own draw (splitmix64 over the three).
pub fn list_seed(scenario_seed: u64, frame: u32, k: u32) -> u64 {
    let mut z = scenario_seed
        ^ (u64::from(frame) << 20).wrapping_mul(0x9e37_79b9_7f4a_7c15)
        ^ u64::from(k).wrapping_mul(0xd1b5_4a32_d192_ed03);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// `--vehicles a..b`: the half-open range, or `a` alone for one vehicle.
pub fn parse_range(s: &str) -> Result<Range<u32>, String> {
    let bad = || format!("{s:?}: expected A..B (vehicles A to B − 1) or K");
    match s.split_once("..") {
        Some((a, b)) => {
            let a: u32 = a.trim().parse().map_err(|_| bad())?;
            let b: u32 = b.trim().parse().map_err(|_| bad())?;
            if a >= b {
                return Err(format!("{s:?}: the range is empty"));
            }
            Ok(a..b)
        }
        None => {
            let k: u32 = s.trim().parse().map_err(|_| bad())?;
            Ok(k..k + 1)
        }
    }
}

/// The fleet processes of K vehicles at `per_process` each: `0..p, p..2p, …`.
pub fn fleet_ranges(k: u32, per_process: u32) -> Vec<Range<u32>> {
    let p = per_process.max(1);
    (0..k.div_ceil(p))
        .map(|i| i * p..((i + 1) * p).min(k))
        .collect()
}

/// One hosted vehicle: its node and its ports (its frame logic is beside it, mutable while
/// the WaitSet borrows the ports).
struct Hosted {
    k: u32,
    seen: transport::SeenInlet,
    objects: transport::ObjectsOutlet,
    _node: Node<IpcService>,
}

/// `invs-runtime node fleet --vehicles a..b`: runs until SIGINT/SIGTERM.
pub fn run(ctx: &NodeContext, vehicles: Range<u32>) -> anyhow::Result<()> {
    let cfg = &ctx.cfg;
    anyhow::ensure!(
        cfg.runtime.detector.fleet_hosted(),
        "a fleet process hosts noise-model or recorded vehicles: set `[runtime] detector = \
         \"noise-model\"` or `\"recorded\"` (it is {:?})",
        cfg.runtime.detector.name()
    );
    let k_all = cfg.traffic.intelligent_vehicles;
    anyhow::ensure!(
        !vehicles.is_empty() && vehicles.end <= k_all,
        "--vehicles {}..{} is out of range: the scenario has {k_all} intelligent vehicles \
         (0..{k_all})",
        vehicles.start,
        vehicles.end
    );
    let hosted_n = vehicles.len();
    let files = invs_transport::limits::prepare_for_vehicles(
        hosted_n,
        invs_transport::limits::FILES_PER_HOSTED_VEHICLE,
    )?;
    let source = if cfg.runtime.detector == VehicleDetector::Recorded {
        let path = &cfg.runtime.recorded_lists;
        let lists = RecordedLists::load(path, cfg, vehicles.clone())?;
        tracing::info!(lists = lists.len(), recording = %path.display(), "recorded lists read");
        ListSource::Recorded(lists)
    } else {
        let path = &cfg.runtime.noise_model;
        ListSource::Model(Box::new(NoiseModel::load(path).with_context(|| {
            format!(
                "cannot load the noise model {} (`[runtime] noise_model`)",
                path.display()
            )
        })?))
    };
    let frame_clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);
    let clock = &*ctx.clock;
    let mut hosted = Vec::with_capacity(hosted_n);
    for k in vehicles.clone() {
        let node = ctx.domain.node(&format!("vehicle_{k}"), true)?;
        hosted.push(Hosted {
            k,
            seen: transport::seen_inlet(&node, k)?,
            objects: transport::objects_outlet(&node, k)?,
            _node: node,
        });
    }
    let mut cores: Vec<VehicleCore> = vehicles.clone().map(VehicleCore::new).collect();
    let ws = transport::waitset(true)?;
    let guards = hosted
        .iter()
        .map(|h| ws.attach_notification(h.seen.listener()))
        .collect::<Result<Vec<_>, _>>()
        .or_ws("cannot attach a seen listener")?;
    // Attachment id → hosted index.
    let ids = transport::AttachmentIndex::new(&guards);
    tracing::info!(
        vehicles = ?vehicles,
        open_files_limit = files,
        "fleet ready ({})",
        cfg.runtime.detector.synthetic_load().unwrap_or_default()
    );
    let mut st = FleetLoop {
        clock,
        frame_clock,
        source: &source,
        not_recorded: 0,
        scenario_seed: cfg.scenario.seed,
        truths: Vec::with_capacity(SEEN_CAPACITY),
        dets: Vec::with_capacity(OBJECT_LIST_CAPACITY * 2),
    };
    let mut fired: Vec<usize> = Vec::with_capacity(hosted_n);
    loop {
        fired.clear();
        let r = ws
            .wait_and_process_once_with_timeout(
                |id| {
                    if let Some(i) = ids.get(&id) {
                        fired.push(i);
                    }
                    CallbackProgression::Continue
                },
                frame_clock.period() * 4,
            )
            .or_ws("fleet WaitSet failed")?;
        if should_stop(&r) {
            break;
        }
        for &i in &fired {
            st.wake(&hosted[i], &mut cores[i]);
        }
    }
    drop(guards);
    tracing::info!(
        vehicles = ?vehicles,
        lists_not_in_the_recording = st.not_recorded,
        "fleet stopped"
    );
    Ok(())
}

/// Where the hosted vehicles' lists come from.
enum ListSource {
    Model(Box<NoiseModel>),
    Recorded(RecordedLists),
}

/// What every hosted vehicle shares: the clock, the list source and the reused buffers.
struct FleetLoop<'a> {
    clock: &'a dyn Clock,
    frame_clock: FrameClock,
    source: &'a ListSource,
    /// Frames a recorded vehicle had no list for (its recorded list was late or lost): it
    /// publishes none, as it did then.
    not_recorded: u64,
    scenario_seed: u64,
    truths: Vec<SeenTruth>,
    dets: Vec<Detection>,
}

impl FleetLoop<'_> {
    /// Vehicle `h`'s newest seen list → its object list, by the vehicle's rules.
    fn wake(&mut self, h: &Hosted, core: &mut VehicleCore) {
        let Ok(Newest {
            sample: Some(sample),
            older,
        }) = h.seen.receive_newest()
        else {
            return;
        };
        let recv_ns = self.clock.now_ns();
        let head: FrameHeader = *sample.user_header();
        match core.on_cloud(older, &head) {
            CloudVerdict::Detect => {}
            CloudVerdict::Foreign => {
                tracing::warn!(
                    vehicle = h.k,
                    "seen list with a foreign message layout ignored"
                );
                return;
            }
            CloudVerdict::Old => return,
        }
        if !core.in_time(
            recv_ns,
            self.frame_clock.fusion_bound_at_ns(head.capture_ns),
        ) {
            return;
        }
        let t0 = self.clock.now_ns();
        let dets: &[Detection] = match self.source {
            ListSource::Model(model) => {
                fill_truths(sample.payload(), &mut self.truths);
                drop(sample);
                let seed = list_seed(self.scenario_seed, head.scenario_frame, h.k);
                model.sample(&self.truths, seed, &mut self.dets);
                &self.dets
            }
            ListSource::Recorded(lists) => {
                drop(sample);
                match lists.get(h.k, head.scenario_frame) {
                    Some(d) => d,
                    None => {
                        self.not_recorded += 1;
                        return;
                    }
                }
            }
        };
        let detect_ns = self.clock.now_ns().saturating_sub(t0);
        core.detected(detect_ns);
        let list = ListOut {
            cloud: head,
            recv_ns,
            detect_ns,
            model_version: 0,
        };
        publish_list(&h.objects, core, self.clock, dets, &list, false);
    }
}

/// The seen list's valid objects as the noise model's input.
fn fill_truths(seen: &SeenList, out: &mut Vec<SeenTruth>) {
    out.clear();
    let n = (seen.count as usize).min(seen.objects.len());
    out.extend(seen.objects[..n].iter().map(|o| SeenTruth {
        box_m: Box3d::new(o.center_m.into(), o.size_m.into(), o.yaw_rad),
        range_m: o.range_m,
        visible_fraction: o.visible_fraction,
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_parse_and_split_the_fleet() {
        assert_eq!(parse_range("0..16"), Ok(0..16));
        assert_eq!(parse_range("7"), Ok(7..8));
        assert!(parse_range("5..5").unwrap_err().contains("empty"));
        assert!(parse_range("a..3").is_err());
        assert_eq!(fleet_ranges(256, 128), vec![0..128, 128..256]);
        assert_eq!(fleet_ranges(5, 128), vec![0..5]);
        assert_eq!(fleet_ranges(10, 4), vec![0..4, 4..8, 8..10]);
        assert!(fleet_ranges(0, 4).is_empty());
    }

    #[test]
    fn list_seeds_differ_by_frame_and_vehicle_and_repeat() {
        let s = list_seed(2021, 10, 3);
        assert_eq!(s, list_seed(2021, 10, 3));
        let others = [
            list_seed(2021, 11, 3),
            list_seed(2021, 10, 4),
            list_seed(2022, 10, 3),
        ];
        assert!(others.iter().all(|&o| o != s), "{others:?}");
    }

    #[test]
    fn seen_objects_become_the_models_input() {
        let mut l = Box::new(SeenList {
            count: 2,
            _reserved: 0,
            objects: [invs_msgs::SeenObjectMsg::default(); SEEN_CAPACITY],
        });
        l.objects[1].center_m = [12.0, -1.0, -1.7];
        l.objects[1].range_m = 12.04;
        l.objects[1].visible_fraction = 0.5;
        let mut out = Vec::new();
        fill_truths(&l, &mut out);
        assert_eq!(out.len(), 2);
        assert_eq!(out[1].box_m.center_m.x, 12.0);
        assert_eq!((out[1].range_m, out[1].visible_fraction), (12.04, 0.5));
        l.count = SEEN_CAPACITY as u32 + 5;
        fill_truths(&l, &mut out);
        assert_eq!(
            out.len(),
            SEEN_CAPACITY,
            "a count above capacity is clamped"
        );
    }
}
