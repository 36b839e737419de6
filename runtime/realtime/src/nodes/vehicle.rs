//! A vehicle node: takes the newest cloud of its LiDAR service (zero-copy: the detector reads the
//! world's shared memory), runs the detector and publishes its object list with its pose.
//! Stale clouds (a newer one already waiting) are skipped and counted, so latency never piles up.

use super::vehicle_fl::VehicleFl;
use super::{NodeContext, detection_to_msg, should_stop};
use crate::clock::{FrameClock, mono_now_ns};
use crate::transport::{self, my_layout_hash};
use iceoryx2::prelude::*;
use invs_geometry::Detection;
use invs_msgs::{FrameHeader, OBJECT_LIST_CAPACITY, ObjectMsg, Point};
use invs_scenario::runtime::VehicleDetector;

/// What a vehicle runs on a cloud: boxes in its own frame, score in (0, 1].
pub trait LocalDetector {
    fn name(&self) -> &'static str;
    /// Must not allocate once warmed up; `out` is cleared by the caller.
    fn detect(&mut self, points: &[[f32; 4]], out: &mut Vec<Detection>);
    /// The learned detector, for loading a federated global model (None: nothing to learn).
    fn learned_mut(&mut self) -> Option<&mut invs_perception::Detector> {
        None
    }
}

/// `detector = "none"`: publishes empty lists (transport and timing checks only).
#[derive(Debug, Default)]
pub struct NoDetector;

impl LocalDetector for NoDetector {
    fn name(&self) -> &'static str {
        "none"
    }
    fn detect(&mut self, _points: &[[f32; 4]], _out: &mut Vec<Detection>) {}
}

/// The detector selected by `[runtime] detector`.
pub fn make_detector(cfg: &invs_scenario::Config) -> anyhow::Result<Box<dyn LocalDetector>> {
    match cfg.runtime.detector {
        VehicleDetector::None => Ok(Box::new(NoDetector)),
        VehicleDetector::Learned => learned_detector(cfg),
    }
}

fn learned_detector(cfg: &invs_scenario::Config) -> anyhow::Result<Box<dyn LocalDetector>> {
    let path = &cfg.detector.weights;
    let det = invs_perception::Detector::from_weights(
        path,
        invs_perception::DecodeParams::from_config(&cfg.detector),
    )
    .map_err(|e| {
        anyhow::anyhow!(
            "cannot load the detector weights {}: {e} (train them with `invs-runtime train`, \
             or set `[runtime] detector = \"none\"` for a transport-only run)",
            path.display()
        )
    })?;
    Ok(Box::new(Learned { det, failures: 0 }))
}

/// The learned sparse-conv detector of invs-perception.
struct Learned {
    det: invs_perception::Detector,
    failures: u64,
}

impl LocalDetector for Learned {
    fn name(&self) -> &'static str {
        "learned"
    }
    fn learned_mut(&mut self) -> Option<&mut invs_perception::Detector> {
        Some(&mut self.det)
    }
    fn detect(&mut self, points: &[[f32; 4]], out: &mut Vec<Detection>) {
        if let Err(e) = self.det.detect(points, out) {
            // A decode failure costs this frame's list, never the node.
            self.failures += 1;
            out.clear();
            if self.failures.is_power_of_two() {
                tracing::warn!(failures = self.failures, "detector failed: {e}");
            }
        }
    }
}

/// Fault injection for tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Faults {
    /// Append broken objects to every list and claim a count above capacity on every 4th frame.
    pub malformed: bool,
    /// Upload the locally trained model with NaN values (the edge must refuse it).
    pub nan_upload: bool,
    /// A detector that takes [`SLOW_DETECTOR`] per cloud (3 frames at 20 Hz): the cloud queue
    /// overflows, training frames must not be lost.
    pub slow_detector: bool,
}

/// The extra time a `slow_detector` fault spends per cloud.
pub const SLOW_DETECTOR: std::time::Duration = std::time::Duration::from_millis(150);

/// `invs-runtime node vehicle --id K`: runs until SIGINT/SIGTERM.
pub fn run(ctx: &NodeContext, k: u32, faults: Faults) -> anyhow::Result<()> {
    let cfg = &ctx.cfg;
    anyhow::ensure!(
        k < cfg.traffic.intelligent_vehicles,
        "vehicle id {k} is out of range: the scenario has {} intelligent vehicles (0..{})",
        cfg.traffic.intelligent_vehicles,
        cfg.traffic.intelligent_vehicles
    );
    let mut detector = make_detector(cfg)?;
    let clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);

    let node = ctx.domain.node(&format!("vehicle_{k}"), true)?;
    let cloud = transport::points_inlet(&node, k)?;
    let objects = transport::objects_outlet(&node, k)?;
    let (fl_ports, mut fl) = if cfg.learning.enabled {
        let (p, f) = VehicleFl::open(ctx, &node, k, detector.as_mut(), faults.nan_upload)?;
        (Some(p), Some(f))
    } else {
        (None, None)
    };
    let ws = WaitSetBuilder::new()
        .create::<transport::S>()
        .map_err(|e| anyhow::anyhow!("cannot create the vehicle WaitSet: {e:?}"))?;
    let _guard = ws
        .attach_deadline(&cloud.listener, clock.period() * 4)
        .map_err(|e| anyhow::anyhow!("cannot attach the cloud listener: {e:?}"))?;
    let mut fl_guards = Vec::new();
    if let Some(p) = &fl_ports {
        for l in p.listeners() {
            fl_guards.push(
                ws.attach_notification(l)
                    .map_err(|e| anyhow::anyhow!("cannot attach a learning listener: {e:?}"))?,
            );
        }
    }
    // A (re)started vehicle takes the latest global model (history 1) before its first frame.
    if let (Some(f), Some(p)) = (fl.as_mut(), &fl_ports) {
        // The edge hands history to new subscribers every 100 ms; a fresh run has none yet
        // and only loses this wait at start-up (the world starts after every vehicle is up).
        let t0 = std::time::Instant::now();
        while !p.has_model() && t0.elapsed() < std::time::Duration::from_millis(250) {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        f.poll(p, detector.as_mut());
    }
    tracing::info!(vehicle = k, detector = detector.name(), "vehicle ready");

    let mut dets: Vec<Detection> = Vec::with_capacity(OBJECT_LIST_CAPACITY * 2);
    let mut last_frame: Option<u64> = None;
    let mut skipped: u32 = 0;
    loop {
        // While training or awaiting an ack, wake often enough to hand the upload over.
        let timeout = if fl.as_ref().is_some_and(|f| f.busy()) {
            std::time::Duration::from_millis(10)
        } else {
            clock.period() * 4
        };
        let r = ws
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .map_err(|e| anyhow::anyhow!("vehicle WaitSet failed: {e:?}"))?;
        if should_stop(&r) {
            break;
        }
        // Learning first: training clouds and their labels come off their own deep queues
        // before the detector runs, and g sent before the world resumed is loaded before the
        // next cloud.
        if let (Some(f), Some(p)) = (fl.as_mut(), &fl_ports) {
            f.poll(p, detector.as_mut());
        }
        cloud.drain_events();
        // Newest cloud wins; older ones still queued are stale.
        let mut newest = None;
        while let Ok(Some(s)) = cloud.subscriber.receive() {
            if newest.replace(s).is_some() {
                skipped += 1;
            }
        }
        let Some(sample) = newest else { continue };
        let recv_ns = mono_now_ns();
        let h = *sample.user_header();
        if h.layout_hash != my_layout_hash() {
            tracing::warn!(vehicle = k, "cloud with a foreign message layout ignored");
            continue;
        }
        if last_frame.is_some_and(|f| h.frame <= f) {
            continue;
        }
        last_frame = Some(h.frame);
        let payload = sample.payload();
        let n = (h.count as usize).min(payload.len());
        let t0 = mono_now_ns();
        dets.clear();
        detector.detect(Point::as_arrays(&payload[..n]), &mut dets);
        if faults.slow_detector {
            std::thread::sleep(SLOW_DETECTOR);
        }
        let detect_ns = mono_now_ns() - t0;
        drop(sample);
        let model_version = match fl.as_mut() {
            Some(f) => f.model_version,
            None => 0,
        };

        let mut out = match objects.publisher.loan_uninit() {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!("cannot loan an object list: {e:?}");
                continue;
            }
        };
        // SAFETY: all-zero bytes are a valid `ObjectList`; zeroing in place avoids a 10 KB copy.
        let mut out = unsafe {
            out.payload_mut().as_mut_ptr().write_bytes(0, 1);
            out.assume_init()
        };
        let list = out.payload_mut();
        let mut count = dets.len().min(OBJECT_LIST_CAPACITY);
        for (i, d) in dets[..count].iter().enumerate() {
            list.objects[i] = detection_to_msg(d, i as u32);
        }
        let mut claimed = count;
        if faults.malformed {
            count = inject_malformed(&mut list.objects, count);
            claimed = if h.frame % 4 == 0 {
                OBJECT_LIST_CAPACITY + 1
            } else {
                count
            };
        }
        list.count = claimed as u32;
        *out.user_header_mut() = FrameHeader {
            layout_hash: my_layout_hash(),
            run_id: h.run_id,
            frame: h.frame,
            capture_ns: h.capture_ns,
            send_ns: mono_now_ns(),
            proc_ns: detect_ns,
            upstream_transit_ns: recv_ns.saturating_sub(h.send_ns),
            world_from_vehicle: h.world_from_vehicle,
            vehicle_id: k,
            scenario_frame: h.scenario_frame,
            count: claimed as u32,
            skipped_stale: std::mem::take(&mut skipped),
            model_version,
            _reserved: 0,
        };
        if let Err(e) = out.send() {
            tracing::warn!("cannot send the object list: {e:?}");
            continue;
        }
        objects.notify();
    }
    Ok(())
}

/// Appends a NaN box, an impossible size and a zero score after the first `count` objects.
fn inject_malformed(objects: &mut [ObjectMsg; OBJECT_LIST_CAPACITY], count: usize) -> usize {
    let bad = [
        ObjectMsg {
            center_m: [f32::NAN, 1.0, 0.5],
            size_m: [4.0, 2.0, 1.5],
            score: 0.9,
            ..Default::default()
        },
        ObjectMsg {
            center_m: [10.0, 1.0, 0.5],
            size_m: [1e6, 2.0, -1.5],
            score: 0.9,
            ..Default::default()
        },
        ObjectMsg {
            center_m: [12.0, 1.0, 0.5],
            size_m: [4.0, 2.0, 1.5],
            score: f32::INFINITY,
            ..Default::default()
        },
    ];
    let mut n = count;
    for b in bad {
        if n < OBJECT_LIST_CAPACITY {
            objects[n] = ObjectMsg { id: n as u32, ..b };
            n += 1;
        }
    }
    n
}
