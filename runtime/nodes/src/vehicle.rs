//! A vehicle node: takes the newest cloud of its LiDAR service (zero-copy: the detector reads the
//! world's shared memory), runs the detector and publishes its object list with its pose.
//! Stale clouds (a newer one already waiting) are skipped and counted, so latency never piles up;
//! so is a cloud whose list could not reach the edge by the fusion bound any more (a vehicle
//! that cannot keep up sheds frames instead of sending every list late).

use crate::detector::{LocalDetector, make_detector};
use crate::vehicle_fl::{FlPorts, VehicleFl};
use crate::{NodeContext, detection_to_msg};
use iceoryx2::prelude::*;
use invs_geometry::Detection;
use invs_msgs::{FrameHeader, OBJECT_LIST_CAPACITY, ObjectMsg, Point};
use invs_transport::clock::{Clock, FrameClock};
use invs_transport::replay_clock::ClockFollower;
use invs_transport::should_stop;
use invs_transport::{self as transport, Accept, Newest, WaitSetContext, my_layout_hash};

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

/// What the vehicle does with the newest cloud of a drain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CloudVerdict {
    Detect,
    /// Another message layout.
    Foreign,
    /// Not newer than the last cloud detected (a repeat, or a frame out of order).
    Old,
}

/// The vehicle's frame logic without iceoryx2: the newest cloud wins, the older ones queued
/// with it are stale (counted into the next list's `skipped_stale`), foreign and old frames
/// are ignored.
#[derive(Debug, Clone)]
pub struct VehicleCore {
    k: u32,
    accept: Accept,
    last_frame: Option<u64>,
    skipped: u32,
    /// Wall times of the last [`RECENT_DETECTS`] detections (0: not yet filled).
    recent_detect_ns: [u64; RECENT_DETECTS],
    next_recent: usize,
    /// The previous cloud was shed on the estimate (the next one is always detected, so the
    /// estimate keeps being measured and a detector that became fast again is seen).
    shed_last: bool,
    /// Clouds shed because their list could not make the fusion bound (in total).
    pub shed_late: u64,
}

/// Detections the "can this list still make the bound?" estimate looks back on.
pub const RECENT_DETECTS: usize = 8;

impl VehicleCore {
    pub fn new(k: u32) -> Self {
        Self {
            k,
            // A vehicle serves whichever run its world is in.
            accept: Accept::any_run(),
            last_frame: None,
            skipped: 0,
            recent_detect_ns: [0; RECENT_DETECTS],
            next_recent: 0,
            shed_last: false,
            shed_late: 0,
        }
    }

    /// A cloud to detect, received at `recv_ns`, whose frame is fused at `bound_ns`: false when
    /// its list cannot arrive in time (the bound has passed, or even the fastest of the recent
    /// detections would end after it). The edge would drop that list as late, so the cloud is
    /// shed (counted with the skipped clouds) and the core goes to the next frame instead of
    /// pushing every later list past its bound too. At most every other cloud is shed on the
    /// estimate alone.
    pub fn in_time(&mut self, recv_ns: u64, bound_ns: u64) -> bool {
        let fastest = self
            .recent_detect_ns
            .iter()
            .copied()
            .filter(|&d| d > 0)
            .min();
        let passed = recv_ns >= bound_ns;
        let predicted = !self.shed_last && fastest.is_some_and(|d| recv_ns + d > bound_ns);
        if passed || predicted {
            self.shed_last = !passed;
            self.skipped = self.skipped.saturating_add(1);
            self.shed_late += 1;
            return false;
        }
        self.shed_last = false;
        true
    }

    /// A detection took `detect_ns` (wall time, as the bound is).
    pub fn detected(&mut self, detect_ns: u64) {
        self.recent_detect_ns[self.next_recent] = detect_ns.max(1);
        self.next_recent = (self.next_recent + 1) % RECENT_DETECTS;
    }

    /// A drain of the cloud queue ended with `newest`; `older` clouds came before it.
    pub fn on_cloud(&mut self, older: u32, newest: &FrameHeader) -> CloudVerdict {
        self.skipped = self.skipped.saturating_add(older);
        if !self.accept.admits(newest) {
            return CloudVerdict::Foreign;
        }
        if self.last_frame.is_some_and(|f| newest.frame <= f) {
            return CloudVerdict::Old;
        }
        self.last_frame = Some(newest.frame);
        CloudVerdict::Detect
    }

    /// The header of the object list made from `cloud` (received at `recv_ns`, detected in
    /// `detect_ns`, sent at `send_ns`); hands over the stale count.
    pub fn list_header(
        &mut self,
        cloud: &FrameHeader,
        recv_ns: u64,
        detect_ns: u64,
        send_ns: u64,
        count: u32,
        model_version: u32,
    ) -> FrameHeader {
        FrameHeader {
            layout_hash: my_layout_hash(),
            run_id: cloud.run_id,
            frame: cloud.frame,
            capture_ns: cloud.capture_ns,
            send_ns,
            proc_ns: detect_ns,
            upstream_transit_ns: recv_ns.saturating_sub(cloud.send_ns),
            world_from_vehicle: cloud.world_from_vehicle,
            vehicle_id: self.k,
            scenario_frame: cloud.scenario_frame,
            count,
            skipped_stale: std::mem::take(&mut self.skipped),
            model_version,
            _reserved: 0,
        }
    }
}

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
    let frame_clock = FrameClock::new(cfg.scenario.rate_hz, cfg.runtime.fusion_bound_ms);

    let node = ctx.domain.node(&format!("vehicle_{k}"), true)?;
    // `node --replay-clock`: time is the replayer's, step by step (replay_clock.rs).
    let (follower, clock_arc) = ClockFollower::for_node(&node, ctx.replay_clock, &ctx.clock)?;
    let clock = &*clock_arc;
    let cloud = transport::points_inlet(&node, k)?;
    let objects = transport::objects_outlet(&node, k)?;
    // Not in a replay: it compares the detector on recorded clouds, and no edge runs the
    // rounds there.
    let (fl_ports, mut fl) = if cfg.learning.enabled && follower.is_none() {
        let (p, f) = VehicleFl::open(ctx, &node, k, detector.as_mut(), faults.nan_upload)?;
        (Some(p), Some(f))
    } else {
        (None, None)
    };
    let ws = transport::waitset(true)?;
    let mut guards = Vec::new();
    match &follower {
        // Replayed: only the replayer's steps wake the vehicle (it sends the cloud first).
        Some(f) => guards.push(
            ws.attach_notification(f.listener())
                .or_ws("cannot attach the replay clock listener")?,
        ),
        None => guards.push(
            ws.attach_deadline(cloud.listener(), frame_clock.period() * 4)
                .or_ws("cannot attach the cloud listener")?,
        ),
    }
    if let Some(p) = &fl_ports {
        for l in p.listeners() {
            guards.push(
                ws.attach_notification(l)
                    .or_ws("cannot attach a learning listener")?,
            );
        }
    }
    // A (re)started vehicle takes the latest global model (history 1) before its first frame.
    if let (Some(f), Some(p)) = (fl.as_mut(), &fl_ports) {
        // The edge hands history to new subscribers every 100 ms; a fresh run has none yet
        // and only loses this wait at start-up (the world starts after every vehicle is up).
        let t0 = clock.now_ns();
        while !p.has_model() && clock.elapsed(t0) < std::time::Duration::from_millis(250) {
            clock.sleep(std::time::Duration::from_millis(5));
        }
        f.poll(p, detector.as_mut());
    }
    if let Some(f) = &follower {
        f.ready()?;
    }
    tracing::info!(
        vehicle = k,
        detector = detector.name(),
        replay = follower.is_some(),
        "vehicle ready"
    );

    let mut st = VehicleLoop {
        k,
        clock,
        frame_clock,
        faults,
        cloud: &cloud,
        objects: &objects,
        fl_ports: fl_ports.as_ref(),
        fl,
        detector,
        core: VehicleCore::new(k),
        dets: Vec::with_capacity(OBJECT_LIST_CAPACITY * 2),
    };
    loop {
        // While training or awaiting an ack, wake often enough to hand the upload over.
        let timeout = if follower.is_some() {
            invs_transport::REPLAY_POLL
        } else if st.fl.as_ref().is_some_and(|f| f.busy()) {
            std::time::Duration::from_millis(10)
        } else {
            frame_clock.period() * 4
        };
        let r = ws
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
            .or_ws("vehicle WaitSet failed")?;
        if should_stop(&r) {
            break;
        }
        // Replayed: a wake-up without a new step is not the replayer's and changes nothing
        // (every step of a vehicle's replay brings a cloud and is a wake).
        if let Some(f) = &follower
            && f.step().is_none()
        {
            continue;
        }
        st.wake();
        if let Some(f) = &follower {
            f.done()?;
        }
    }
    Ok(())
}

/// The vehicle loop's state: its ports, the detector and its FL side, the frame logic and the
/// reused detection buffer.
struct VehicleLoop<'a> {
    k: u32,
    clock: &'a dyn Clock,
    frame_clock: FrameClock,
    faults: Faults,
    cloud: &'a transport::PointsInlet,
    objects: &'a transport::ObjectsOutlet,
    fl_ports: Option<&'a FlPorts>,
    fl: Option<VehicleFl>,
    detector: Box<dyn LocalDetector>,
    core: VehicleCore,
    /// Reused: no allocation per frame.
    dets: Vec<Detection>,
}

impl VehicleLoop<'_> {
    /// One wake-up: the learning side first, then the newest cloud, detected and its list
    /// published unless it is foreign, old or could not make the fusion bound.
    fn wake(&mut self) {
        let (k, clock) = (self.k, self.clock);
        // Learning first: training clouds and their labels come off their own deep queues
        // before the detector runs, and g sent before the world resumed is loaded before
        // the next cloud.
        if let (Some(f), Some(p)) = (self.fl.as_mut(), self.fl_ports) {
            f.poll(p, self.detector.as_mut());
        }
        let Ok(Newest {
            sample: Some(sample),
            older,
        }) = self.cloud.receive_newest()
        else {
            return;
        };
        let recv_ns = clock.now_ns();
        let h = *sample.user_header();
        match self.core.on_cloud(older, &h) {
            CloudVerdict::Detect => {}
            CloudVerdict::Foreign => {
                tracing::warn!(vehicle = k, "cloud with a foreign message layout ignored");
                return;
            }
            CloudVerdict::Old => return,
        }
        if !self
            .core
            .in_time(recv_ns, self.frame_clock.fusion_bound_at_ns(h.capture_ns))
        {
            if self.core.shed_late.is_power_of_two() {
                tracing::info!(
                    vehicle = k,
                    shed = self.core.shed_late,
                    "cloud shed: its list could not make the fusion bound"
                );
            }
            return;
        }
        let payload = sample.payload();
        let n = (h.count as usize).min(payload.len());
        let t0 = clock.now_ns();
        self.dets.clear();
        self.detector
            .detect(Point::as_arrays(&payload[..n]), &mut self.dets);
        if self.faults.slow_detector {
            clock.sleep(SLOW_DETECTOR);
        }
        let detect_ns = clock.now_ns().saturating_sub(t0);
        self.core.detected(detect_ns);
        drop(sample);
        let model_version = match self.fl.as_mut() {
            Some(f) => f.model_version,
            None => 0,
        };
        let list = ListOut {
            cloud: h,
            recv_ns,
            detect_ns,
            model_version,
        };
        publish_list(
            self.objects,
            &mut self.core,
            clock,
            &self.dets,
            &list,
            self.faults.malformed,
        );
    }
}

/// What the object list of one cloud is made of, besides the detections.
pub(crate) struct ListOut {
    pub(crate) cloud: FrameHeader,
    pub(crate) recv_ns: u64,
    pub(crate) detect_ns: u64,
    pub(crate) model_version: u32,
}

/// Publishes vehicle `core`'s list of `dets` (also the fleet's noise-model vehicles).
pub(crate) fn publish_list(
    objects: &transport::ObjectsOutlet,
    core: &mut VehicleCore,
    clock: &dyn Clock,
    dets: &[Detection],
    l: &ListOut,
    malformed: bool,
) {
    let mut out = match objects.loan_zeroed() {
        Ok(s) => s,
        Err(e) => {
            tracing::warn!("cannot loan an object list: {e}");
            return;
        }
    };
    let list = out.payload_mut();
    let mut count = dets.len().min(OBJECT_LIST_CAPACITY);
    for (i, d) in dets[..count].iter().enumerate() {
        list.objects[i] = detection_to_msg(d, i as u32);
    }
    let mut claimed = count;
    if malformed {
        count = inject_malformed(&mut list.objects, count);
        claimed = if l.cloud.frame.is_multiple_of(4) {
            OBJECT_LIST_CAPACITY + 1
        } else {
            count
        };
    }
    list.count = claimed as u32;
    *out.user_header_mut() = core.list_header(
        &l.cloud,
        l.recv_ns,
        l.detect_ns,
        clock.now_ns(),
        claimed as u32,
        l.model_version,
    );
    if let Err(e) = out.send() {
        tracing::warn!("cannot send the object list: {e}");
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use invs_msgs::LAYOUT_HASH;
    use invs_transport::clock::ManualClock;

    fn cloud(frame: u64, send_ns: u64) -> FrameHeader {
        FrameHeader {
            send_ns,
            scenario_frame: frame as u32,
            count: 100,
            ..FrameHeader::new(42, frame, send_ns.saturating_sub(1_000))
        }
    }

    #[test]
    fn the_newest_cloud_wins_and_the_stale_ones_are_counted() {
        let clock = ManualClock::new(5_000_000);
        let mut c = VehicleCore::new(3);
        // One cloud per drain: nothing skipped.
        assert_eq!(
            c.on_cloud(0, &cloud(1, clock.now_ns())),
            CloudVerdict::Detect
        );
        let h = c.list_header(&cloud(1, 4_000_000), clock.now_ns(), 7, 6_000_000, 2, 1);
        assert_eq!(h.skipped_stale, 0);
        assert_eq!(h.upstream_transit_ns, 1_000_000);
        assert_eq!((h.vehicle_id, h.frame, h.run_id, h.count), (3, 1, 42, 2));
        assert_eq!((h.proc_ns, h.send_ns, h.model_version), (7, 6_000_000, 1));
        assert_eq!(h.capture_ns, 3_999_000);
        // A slow detector: frames 2..4 queued, 4 wins, 2 and 3 are stale.
        clock.advance(std::time::Duration::from_millis(150));
        assert_eq!(
            c.on_cloud(2, &cloud(4, clock.now_ns())),
            CloudVerdict::Detect
        );
        let h = c.list_header(&cloud(4, 0), 0, 0, 0, 0, 0);
        assert_eq!(h.skipped_stale, 2);
        assert_eq!(
            h.upstream_transit_ns, 0,
            "a clock behind the sender saturates"
        );
        assert_eq!(c.list_header(&cloud(4, 0), 0, 0, 0, 0, 0).skipped_stale, 0);
    }

    #[test]
    fn a_cloud_whose_list_cannot_make_the_bound_is_shed_and_counted() {
        const MS: u64 = 1_000_000;
        let mut c = VehicleCore::new(0);
        // No detection measured yet: only a bound already passed sheds.
        assert!(c.in_time(10 * MS, 35 * MS));
        assert!(!c.in_time(35 * MS, 35 * MS));
        assert!(!c.in_time(40 * MS, 35 * MS), "a passed bound always sheds");
        c.detected(20 * MS);
        c.detected(12 * MS);
        // The fastest recent detection (12 ms) decides: 25 + 12 > 35 sheds, 20 + 12 does not.
        assert!(c.in_time(20 * MS, 35 * MS));
        assert!(!c.in_time(25 * MS, 35 * MS));
        // Never two in a row on the estimate: the next one is measured again.
        assert!(c.in_time(25 * MS, 35 * MS));
        assert!(!c.in_time(25 * MS, 35 * MS));
        assert_eq!(c.shed_late, 4);
        // The shed clouds reach the next list's skipped count.
        let h = c.list_header(&cloud(5, 0), 0, 0, 0, 0, 0);
        assert_eq!(h.skipped_stale, 4);
        // Old measurements leave the window: eight fast ones replace the slow ones.
        for _ in 0..RECENT_DETECTS {
            c.detected(2 * MS);
        }
        assert!(c.in_time(30 * MS, 35 * MS));
    }

    #[test]
    fn old_and_foreign_clouds_are_ignored_and_their_skips_carry_over() {
        let mut c = VehicleCore::new(0);
        assert_eq!(c.on_cloud(0, &cloud(10, 1)), CloudVerdict::Detect);
        // A repeat of frame 10, then an older frame (out of order): neither is detected.
        assert_eq!(c.on_cloud(0, &cloud(10, 1)), CloudVerdict::Old);
        assert_eq!(c.on_cloud(1, &cloud(9, 1)), CloudVerdict::Old);
        let foreign = FrameHeader {
            layout_hash: LAYOUT_HASH ^ 1,
            ..cloud(11, 1)
        };
        assert_eq!(c.on_cloud(1, &foreign), CloudVerdict::Foreign);
        // Any run is served (the world decides the run), and the count reaches the next list.
        let other_run = FrameHeader {
            run_id: 7,
            ..cloud(12, 1)
        };
        assert_eq!(c.on_cloud(0, &other_run), CloudVerdict::Detect);
        assert_eq!(c.list_header(&other_run, 0, 0, 0, 0, 0).skipped_stale, 2);
    }
}
