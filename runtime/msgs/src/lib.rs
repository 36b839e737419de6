//! invs-msgs: the wire format of the INVS runtime.
//!
//! Every payload is `#[repr(C)]`, `Copy` and `ZeroCopySend` with a stable `type_name`, so that
//! iceoryx2 can place it in shared memory and outside clients (the `iox2` CLI, the Python
//! `iceoryx2==0.10.0` package, C++) can read it from `docs/messages.md` alone.
//!
//! Times are `CLOCK_MONOTONIC` nanoseconds ([`mono_now_ns`]); that clock is one system-wide
//! clock on Linux, so a time stamped in one process can be subtracted from one taken in another.
//!
//! [`LAYOUT_HASH`] is a hash of the size, alignment and field offsets of every message here plus
//! [`MSG_VERSION`]. It travels in every header and as the `invs.layout` attribute of every
//! service, so a peer built with a different layout is refused instead of misreading memory.

use iceoryx2::prelude::ZeroCopySend;

/// Bumped by hand when a field changes meaning without changing the layout.
pub const MSG_VERSION: u32 = 3;
/// Most intelligent vehicles a run may have: the edge's fan-in, the size of the map header's
/// per-vehicle arrays ([`MapHeader::list_transit_ns`], the [`VehicleMask`]s). A scenario with
/// more is refused at start naming this limit.
pub const MAX_VEHICLES: usize = 1024;
/// Most vehicles live federated learning runs with (the per-vehicle arrays and `u32` masks of
/// [`FlStatus`]); a run with learning and more intelligent vehicles is refused at start.
pub const MAX_FL_VEHICLES: usize = 16;
/// `u64` words of a [`VehicleMask`].
pub const VEHICLE_MASK_WORDS: usize = MAX_VEHICLES / 64;
/// Depth of a vehicle's training-phase queues (training clouds, teacher lists, global maps):
/// with every 3rd frame training, a detector may stall for 64 × 3 frames (9.6 s at 20 Hz) before
/// a training frame is lost; a loss beyond that is counted and reported, never silent.
pub const TRAIN_QUEUE_FRAMES: usize = 64;
/// Capacity of one vehicle's object list.
pub const OBJECT_LIST_CAPACITY: usize = 256;
/// Capacity of the global map: every object of the largest fleet's world (a city grid's
/// [`MAX_VEHICLES`] intelligent and hundreds of other vehicles) with room for false positives.
pub const GLOBAL_MAP_CAPACITY: usize = 2048;
/// Capacity of the ground-truth list (and of a teacher list): every object of the world; a
/// scenario with more vehicles is refused at start naming it.
pub const TRUTH_CAPACITY: usize = 2048;
/// Capacity of one vehicle's seen list ([`SeenList`]).
pub const SEEN_CAPACITY: usize = 256;
/// `vehicle_id` of samples not sent by a vehicle (world tick, truth, edge map).
pub const NO_VEHICLE: u32 = u32::MAX;
/// iceoryx2 service attribute that carries [`LAYOUT_HASH`] (as 16 lower-case hex digits).
pub const LAYOUT_ATTRIBUTE: &str = "invs.layout";

/// One LiDAR return in the sensor frame of the vehicle (x forward, y left, z up, metres);
/// `intensity` in [0, 1]. Layout: 4 × f32, 16 bytes, align 4.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::Point")]
pub struct Point {
    pub x_m: f32,
    pub y_m: f32,
    pub z_m: f32,
    pub intensity: f32,
}

impl Point {
    pub const fn new(x_m: f32, y_m: f32, z_m: f32, intensity: f32) -> Self {
        Self {
            x_m,
            y_m,
            z_m,
            intensity,
        }
    }

    /// Views points as `[x, y, z, intensity]` arrays, the detector's input type, without copying.
    pub fn as_arrays(points: &[Point]) -> &[[f32; 4]] {
        // SAFETY: `Point` is `repr(C)` of four f32 with no padding: same size (16), alignment
        // (4) and validity as `[f32; 4]`, so the slice can be reinterpreted element for element.
        unsafe { core::slice::from_raw_parts(points.as_ptr().cast::<[f32; 4]>(), points.len()) }
    }
}

/// A planar pose `world_from_vehicle` (or any `a_from_b`): translation in metres, yaw about +z
/// in radians. Layout: 4 × f64, 32 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::Pose")]
pub struct PoseMsg {
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub yaw_rad: f64,
}

/// The user header on every points, object-list, tick and truth sample.
/// Layout: 112 bytes, align 8 (see `docs/messages.md` for offsets).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::FrameHeader")]
pub struct FrameHeader {
    /// [`LAYOUT_HASH`] of the sender's build.
    pub layout_hash: u64,
    /// Scenario run id (random per `invs-runtime` start); samples of another run are ignored.
    pub run_id: u64,
    /// Frame sequence number of the run (monotonic across scenario repeats and world restarts).
    pub frame: u64,
    /// When the world captured the frame (CLOCK_MONOTONIC ns).
    pub capture_ns: u64,
    /// When this sample was sent (CLOCK_MONOTONIC ns).
    pub send_ns: u64,
    /// Processing time of the sending stage: ray cast (points), detector (object list).
    pub proc_ns: u64,
    /// Object lists: cloud transit, world send → vehicle receive (ns); 0 elsewhere.
    pub upstream_transit_ns: u64,
    /// The sender's `world_from_vehicle` as the vehicle reports it (identity for non-vehicles).
    pub world_from_vehicle: PoseMsg,
    /// 0-based intelligent vehicle index, or [`NO_VEHICLE`].
    pub vehicle_id: u32,
    /// Frame number inside the scenario (restarts at 0 when the scenario repeats).
    pub scenario_frame: u32,
    /// Valid elements of the payload (points of a cloud, objects of a list).
    pub count: u32,
    /// Stale inputs this sender skipped since its previous sample (load shedding).
    pub skipped_stale: u32,
    /// Object lists: version of the detector weights that produced the list (0 = the
    /// pretrained model, r = the global model g after r federated rounds); 0 elsewhere.
    pub model_version: u32,
    pub _reserved: u32,
}

impl FrameHeader {
    /// A header with this build's layout hash and everything else zero / [`NO_VEHICLE`].
    pub fn new(run_id: u64, frame: u64, capture_ns: u64) -> Self {
        Self {
            layout_hash: LAYOUT_HASH,
            run_id,
            frame,
            capture_ns,
            vehicle_id: NO_VEHICLE,
            ..Default::default()
        }
    }
}

/// One detected object in the sending vehicle's frame. Layout: 40 bytes, align 4.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::Object")]
pub struct ObjectMsg {
    /// Geometric box centre (m).
    pub center_m: [f32; 3],
    /// Length (along the heading), width, height (m).
    pub size_m: [f32; 3],
    /// Heading about +z (rad); length axis = (cos yaw, sin yaw).
    pub yaw_rad: f32,
    /// Confidence in (0, 1] (the sigmoid of the detector logit).
    pub score: f32,
    /// Per-list index (0..count); not a track id.
    pub id: u32,
    pub _reserved: u32,
}

/// A vehicle's local object map for one frame: `objects[..header.count]` are valid.
/// `count` here repeats `header.count` so the payload is self-describing. 10 248 bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("invs::ObjectList")]
pub struct ObjectList {
    pub count: u32,
    pub _reserved: u32,
    pub objects: [ObjectMsg; OBJECT_LIST_CAPACITY],
}

/// One fused object of the global map, world frame. Layout: 48 bytes, align 4.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::MapObject")]
pub struct MapObject {
    pub center_m: [f32; 3],
    pub size_m: [f32; 3],
    pub yaw_rad: f32,
    /// Fused score q_m (paper eq. 3).
    pub score: f32,
    /// Bit k set: vehicle k contributed a detection to this object.
    pub support_mask: u32,
    /// Number of contributing detections.
    pub support_count: u32,
    /// Index in this map (0..count).
    pub id: u32,
    pub _reserved: u32,
}

/// The global dynamic map of one frame: `objects[..count]` are valid.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("invs::GlobalMap")]
pub struct GlobalMap {
    pub count: u32,
    pub _reserved: u32,
    pub objects: [MapObject; GLOBAL_MAP_CAPACITY],
}

/// A set of vehicles 0..[`MAX_VEHICLES`]: bit `k % 64` of `words[k / 64]` is vehicle k.
/// Layout: 16 × u64, 128 bytes, align 8.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("invs::VehicleMask")]
pub struct VehicleMask {
    pub words: [u64; VEHICLE_MASK_WORDS],
}

impl VehicleMask {
    /// The empty set.
    pub const EMPTY: Self = Self {
        words: [0; VEHICLE_MASK_WORDS],
    };

    /// Vehicles 0..k (k at most [`MAX_VEHICLES`]; beyond it, all of them).
    pub fn first(k: usize) -> Self {
        let mut m = Self::EMPTY;
        let k = k.min(MAX_VEHICLES);
        for (i, w) in m.words.iter_mut().enumerate() {
            let lo = i * 64;
            *w = match k.saturating_sub(lo) {
                0 => 0,
                n if n >= 64 => u64::MAX,
                n => (1u64 << n) - 1,
            };
        }
        m
    }

    /// Adds vehicle `k` (ignored beyond [`MAX_VEHICLES`], which no run reaches: a larger
    /// fleet is refused at start).
    #[inline]
    pub fn insert(&mut self, k: usize) {
        if let Some(w) = self.words.get_mut(k / 64) {
            *w |= 1u64 << (k % 64);
        }
    }

    #[inline]
    pub fn contains(&self, k: usize) -> bool {
        self.words
            .get(k / 64)
            .is_some_and(|w| w & (1u64 << (k % 64)) != 0)
    }

    /// Vehicles in the set.
    pub fn count(&self) -> u32 {
        self.words.iter().map(|w| w.count_ones()).sum()
    }

    pub fn is_empty(&self) -> bool {
        self.words.iter().all(|&w| w == 0)
    }

    /// The set of the vehicles whose bits `mask` sets (vehicles 0..32).
    pub fn from_u32(mask: u32) -> Self {
        let mut m = Self::EMPTY;
        m.words[0] = u64::from(mask);
        m
    }

    /// Every vehicle of `self` is in `other`.
    pub fn is_subset(&self, other: &Self) -> bool {
        self.words
            .iter()
            .zip(&other.words)
            .all(|(a, b)| a & !b == 0)
    }
}

/// The user header of a global-map sample: the frame, its timing and what went into it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("invs::MapHeader")]
pub struct MapHeader {
    pub layout_hash: u64,
    pub run_id: u64,
    pub frame: u64,
    /// Capture time of the frame (CLOCK_MONOTONIC ns).
    pub capture_ns: u64,
    /// When the map was sent (ns); `send_ns - capture_ns` is the end-to-end latency.
    pub send_ns: u64,
    /// Time spent in fusion (ns).
    pub fusion_ns: u64,
    /// Lists expected for the frame (K).
    pub expected_lists: u32,
    /// Lists fused (the vehicles of `received`).
    pub received_lists: u32,
    /// Bit k: vehicle k's list was fused — vehicles 0..32 only (clients of fleets of up to
    /// 32 read this; `received` holds every vehicle).
    pub received_mask: u32,
    /// 1 when the fusion bound fired before all lists were in, else 0.
    pub fused_at_bound: u32,
    /// Since the previous map: lists that arrived after their frame was fused or skipped.
    pub late_lists: u32,
    /// Since the previous map: objects rejected as malformed (NaN, impossible size, …).
    pub rejected_objects: u32,
    /// Since the previous map: whole lists rejected (count above capacity, wrong layout/run).
    pub rejected_lists: u32,
    /// Since the previous map: frames opened but skipped because a newer one arrived.
    pub skipped_frames: u32,
    pub scenario_frame: u32,
    /// Bit k set: vehicle k is a student in this frame (DESIGN.md §7: some box of its list
    /// differs from the fused box of its cluster by more than `student_l2_threshold` in L2
    /// over x, y, z, l, w, h). Only fused lists count. Computed for fleets of up to 32
    /// vehicles (live FL's limit is [`MAX_FL_VEHICLES`]); 0 beyond.
    pub student_mask: u32,
    /// Every vehicle whose list was fused.
    pub received: VehicleMask,
    /// Per vehicle: list transit (vehicle send → edge receive, ns); 0 when its list is missing
    /// (and for k ≥ `expected_lists`).
    pub list_transit_ns: [u64; MAX_VEHICLES],
}

impl Default for MapHeader {
    fn default() -> Self {
        Self {
            layout_hash: 0,
            run_id: 0,
            frame: 0,
            capture_ns: 0,
            send_ns: 0,
            fusion_ns: 0,
            expected_lists: 0,
            received_lists: 0,
            received_mask: 0,
            fused_at_bound: 0,
            late_lists: 0,
            rejected_objects: 0,
            rejected_lists: 0,
            skipped_frames: 0,
            scenario_frame: 0,
            student_mask: 0,
            received: VehicleMask::EMPTY,
            list_transit_ns: [0; MAX_VEHICLES],
        }
    }
}

/// Payload of the world's frame tick: tells the edge a frame was captured.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::FrameTick")]
pub struct FrameTick {
    /// Nominal frame period (ns).
    pub period_ns: u64,
    /// Intelligent vehicles in the scenario (K).
    pub num_vehicles: u32,
    pub _reserved: u32,
}

/// One ground-truth object in the world frame. Layout: 48 bytes, align 4.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::TruthObject")]
pub struct TruthObject {
    pub center_m: [f32; 3],
    pub size_m: [f32; 3],
    pub yaw_rad: f32,
    /// Stable object id for the scenario.
    pub id: u32,
    /// Bit k set: the centre lies in vehicle k's detection region.
    pub region_mask: u32,
    /// Bit k set: vehicle k's own cloud has ≥ 5 points on the object.
    pub seen_mask: u32,
    /// `intelligent_index + 1` when the object is an intelligent vehicle, else 0.
    pub intelligent: u32,
    /// 0 sedan, 1 SUV, 2 van, 3 truck.
    pub kind: u32,
}

/// Ground truth of one frame: `objects[..count]` are valid. Never sent to vehicles.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("invs::TruthList")]
pub struct TruthList {
    pub count: u32,
    pub _reserved: u32,
    pub objects: [TruthObject; TRUTH_CAPACITY],
}

/// One object of the perfect-FL teacher's list for vehicle k: its truth box in k's frame and
/// how well k sees it. Layout: 40 bytes, align 4.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::TeacherObject")]
pub struct TeacherObject {
    pub center_m: [f32; 3],
    pub size_m: [f32; 3],
    pub yaw_rad: f32,
    /// Stable object id for the scenario.
    pub id: u32,
    /// Points of vehicle k's own cloud on the object.
    pub own_points: u32,
    /// 1 when some intelligent vehicle's cloud has ≥ 5 points on it, else 0.
    pub fleet_seen: u32,
}

/// The teacher's truth for one vehicle and frame (perfect-FL labels): `objects[..count]` are
/// valid. Sent only on training frames with `[learning] kd_mode = "perfect"`; read only by the
/// vehicle's learning phase, never by its detector.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("invs::TeacherList")]
pub struct TeacherList {
    pub count: u32,
    pub _reserved: u32,
    pub objects: [TeacherObject; TRUTH_CAPACITY],
}

/// One object a noise-model vehicle could see (`[runtime] detector = "noise-model"`): its
/// truth box in the vehicle's frame, its range and how much of it is visible (the world's
/// coarse visibility cast). Layout: 48 bytes, align 4.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::SeenObject")]
pub struct SeenObjectMsg {
    pub center_m: [f32; 3],
    pub size_m: [f32; 3],
    pub yaw_rad: f32,
    /// Distance from the sensor to the box centre (m).
    pub range_m: f32,
    /// Share of the object the sensor sees, in [0, 1].
    pub visible_fraction: f32,
    /// The object's slot in the world's truth (stable for the scenario).
    pub slot: u32,
    pub _reserved: [u32; 2],
}

/// What vehicle k could see in one frame, instead of its cloud (noise-model vehicles):
/// `objects[..count]` are valid; the header is the cloud's would be (pose, frame, capture).
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("invs::SeenList")]
pub struct SeenList {
    pub count: u32,
    pub _reserved: u32,
    pub objects: [SeenObjectMsg; SEEN_CAPACITY],
}

/// `PhaseMsg::phase`: frames 0 … train_frames_end−1 run, vehicles keep training samples.
pub const PHASE_TRAIN: u32 = 0;
/// `PhaseMsg::phase`: the world's frame clock is paused while the FL rounds run.
pub const PHASE_FL_PAUSE: u32 = 1;
/// `PhaseMsg::phase`: the test frames run with the new global model.
pub const PHASE_TEST: u32 = 2;

/// The world's learning phase (history 1: a late or restarted node sees the current phase).
/// Layout: 40 bytes, align 8.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::Phase")]
pub struct PhaseMsg {
    pub layout_hash: u64,
    pub run_id: u64,
    pub send_ns: u64,
    /// Frame sequence number of the last frame published before this message.
    pub last_frame: u64,
    /// [`PHASE_TRAIN`], [`PHASE_FL_PAUSE`] or [`PHASE_TEST`].
    pub phase: u32,
    /// Scenario frame the world publishes next.
    pub next_scenario_frame: u32,
}

/// One step of a replay's manual clock (`invs-runtime replay`): the replayer moves the replayed
/// node's clock to `now_ns` and the node, once it has handled every input sent before the step,
/// answers with the same `seq` on the done service. Only replays use it. Layout: 32 bytes,
/// align 8.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::ReplayClock")]
pub struct ReplayClock {
    pub layout_hash: u64,
    /// Step number, from 1; 0 in the node's first answer ("ready, no step handled yet").
    pub seq: u64,
    /// The node's time from this step on (ns of the recording's CLOCK_MONOTONIC).
    pub now_ns: u64,
    /// [`REPLAY_WAKE`]: the node takes the step's inputs and decides, as after a wake-up of
    /// its WaitSet (the recorded edge fused here); [`REPLAY_DELIVER`]: it only takes them, each
    /// stamped with `now_ns` as its receive time.
    pub kind: u32,
    pub _reserved: u32,
}

/// [`ReplayClock::kind`]: take the inputs, then decide (fuse, detect) as the live node would.
pub const REPLAY_WAKE: u32 = 1;
/// [`ReplayClock::kind`]: only take the inputs (the recorded node decided nothing here).
pub const REPLAY_DELIVER: u32 = 0;

/// `ModelHeader::purpose`: vehicles train E local epochs from this g and upload w_k for `round`.
pub const MODEL_TRAIN_ROUND: u32 = 1;
/// `ModelHeader::purpose`: the final global model after the last round; vehicles detect with it.
pub const MODEL_FINAL: u32 = 2;

/// User header of the global-model broadcast; the payload is the model in the `INVM` wire
/// format of invs-learning (`services/learning/src/wire.rs`). Layout: 56 bytes, align 8.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::ModelHeader")]
pub struct ModelHeader {
    pub layout_hash: u64,
    pub run_id: u64,
    pub send_ns: u64,
    /// Identifies one FL phase of the edge (its start time, ns); a restarted edge starts anew.
    pub fl_session: u64,
    /// Version of g: rounds closed so far (0 = the pretrained model). For
    /// [`MODEL_TRAIN_ROUND`] it is also the round vehicles train for.
    pub version: u32,
    /// [`MODEL_TRAIN_ROUND`] or [`MODEL_FINAL`].
    pub purpose: u32,
    /// Rounds configured.
    pub rounds: u32,
    /// Peak learning rate of this round's local training.
    pub lr: f32,
    /// Valid payload bytes.
    pub num_bytes: u32,
    pub _reserved: u32,
}

/// User header of an upload request (payload: w_k in the `INVM` wire format, or empty when
/// the vehicle declines the round because it holds no samples). Layout: 64 bytes, align 8.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::UploadHeader")]
pub struct UploadHeader {
    pub layout_hash: u64,
    pub run_id: u64,
    /// `ModelHeader::fl_session` of the round trained for.
    pub fl_session: u64,
    pub send_ns: u64,
    pub vehicle_id: u32,
    pub round: u32,
    /// Local training samples n_k.
    pub num_samples: u32,
    /// 1: no upload (no samples); the edge counts the vehicle as answered and missing.
    pub declined: u32,
    /// Training frames the schedule had for this vehicle (every n-th of the training phase).
    pub frames_scheduled: u32,
    /// Training clouds this vehicle kept (scheduled − kept were lost: it was not running, or
    /// its training queue overflowed).
    pub frames_kept: u32,
    /// Kept training frames that got KD labels (kept − labelled never got their labels).
    pub frames_labelled: u32,
    pub _reserved: u32,
}

/// `reject_code` values beyond `1 + RejectKind` index (invs-learning): the buffer did not
/// decode as a model of the global model's layout.
pub const REJECT_MALFORMED: u32 = 100;
/// `reject_code`: the vehicle declined the round (no samples).
pub const REJECT_DECLINED: u32 = 101;
/// `reject_code`: the upload names another run, FL session or message layout.
pub const REJECT_FOREIGN: u32 = 102;

/// The edge's answer to an upload. Layout: 16 bytes, align 4.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::UploadAck")]
pub struct UploadAck {
    pub round: u32,
    /// 1: validated and kept for aggregation; 0: refused (see `reject_code`).
    pub accepted: u32,
    /// 0, `1 + RejectKind` index, or [`REJECT_MALFORMED`] / [`REJECT_DECLINED`] / [`REJECT_FOREIGN`].
    pub reject_code: u32,
    /// ‖w_k − g‖₂ (0 when not computed).
    pub update_norm: f32,
}

/// `FlStatus::state`: round `round` is open (g of version `round` broadcast).
pub const FL_ROUND_OPEN: u32 = 1;
/// `FlStatus::state`: round `round` closed; the per-vehicle fields describe it.
pub const FL_ROUND_CLOSED: u32 = 2;
/// `FlStatus::state`: every round ran and the final g is broadcast; the world resumes.
pub const FL_DONE: u32 = 3;

/// The edge's FL progress (history 1). Layout: 456 bytes, align 8.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("invs::FlStatus")]
pub struct FlStatus {
    pub layout_hash: u64,
    pub run_id: u64,
    pub send_ns: u64,
    /// Round open → closed (ns); for [`FL_DONE`] the whole FL phase at the edge.
    pub round_ns: u64,
    /// [`FL_ROUND_OPEN`], [`FL_ROUND_CLOSED`] or [`FL_DONE`].
    pub state: u32,
    pub round: u32,
    pub rounds: u32,
    /// Version of g after this message (rounds closed so far).
    pub model_version: u32,
    /// Bit k: vehicle k was asked / uploaded a model that was averaged / was refused / never
    /// delivered a valid model (refused ones included).
    pub expected_mask: u32,
    pub accepted_mask: u32,
    pub rejected_mask: u32,
    pub missing_mask: u32,
    /// 1: the round produced a new g; 0: it kept the previous one (too few clients, …).
    pub aggregated: u32,
    /// ‖g_new − g_old‖₂.
    pub global_delta_norm: f32,
    /// Per vehicle: why its upload was refused (see [`UploadAck::reject_code`]); 0 = not refused.
    pub reject_code: [u32; MAX_FL_VEHICLES],
    /// Per vehicle: ‖w_k − g‖₂ of its upload (0 when none was validated).
    pub update_norm: [f32; MAX_FL_VEHICLES],
    /// Per vehicle: the sample count n_k of its upload.
    pub samples: [u32; MAX_FL_VEHICLES],
    /// Per vehicle, from its upload: training frames scheduled, kept and labelled
    /// ([`UploadHeader::frames_scheduled`] …); all 0 when it never answered.
    pub frames_scheduled: [u32; MAX_FL_VEHICLES],
    pub frames_kept: [u32; MAX_FL_VEHICLES],
    pub frames_labelled: [u32; MAX_FL_VEHICLES],
}

/// Service names (relative to the iceoryx2 prefix of the run). Each data service has an event
/// service of the same name; publishers notify it after every send.
pub mod names {
    /// `[Point]` + [`FrameHeader`](super::FrameHeader): vehicle k's cloud.
    pub fn points(k: u32) -> String {
        format!("invs/world/vehicle_{k}/points")
    }
    /// [`ObjectList`](super::ObjectList) + [`FrameHeader`](super::FrameHeader).
    pub fn objects(k: u32) -> String {
        format!("invs/vehicle_{k}/objects")
    }
    /// [`FrameTick`](super::FrameTick) + [`FrameHeader`](super::FrameHeader).
    pub const TICK: &str = "invs/world/tick";
    /// [`TruthList`](super::TruthList) + [`FrameHeader`](super::FrameHeader).
    pub const TRUTH: &str = "invs/world/truth";
    /// [`GlobalMap`](super::GlobalMap) + [`MapHeader`](super::MapHeader).
    pub const GLOBAL_MAP: &str = "invs/edge/global_map";
    /// `[u8]` (the `INVM` model format) + [`ModelHeader`](super::ModelHeader), history 1.
    pub const GLOBAL_MODEL: &str = "invs/edge/global_model";
    /// Request-response: `[u8]` + [`UploadHeader`](super::UploadHeader) →
    /// [`UploadAck`](super::UploadAck). Vehicles upload w_k, the edge answers.
    pub const UPLOAD: &str = "invs/edge/fl_upload";
    /// [`FlStatus`](super::FlStatus) + [`FrameHeader`](super::FrameHeader), history 1.
    pub const FL_STATUS: &str = "invs/edge/fl_status";
    /// [`PhaseMsg`](super::PhaseMsg) + [`FrameHeader`](super::FrameHeader), history 1.
    pub const PHASE: &str = "invs/world/phase";
    /// [`TeacherList`](super::TeacherList) + [`FrameHeader`](super::FrameHeader): perfect-FL
    /// truth for vehicle k (training frames only).
    pub fn teacher(k: u32) -> String {
        format!("invs/world/vehicle_{k}/teacher")
    }
    /// [`SeenList`](super::SeenList) + [`FrameHeader`](super::FrameHeader): what noise-model
    /// vehicle k could see (instead of its cloud).
    pub fn seen(k: u32) -> String {
        format!("invs/world/vehicle_{k}/seen")
    }
    /// `[Point]` + [`FrameHeader`](super::FrameHeader): a copy of vehicle k's cloud on each
    /// training frame of the training phase, on a deep queue
    /// ([`TRAIN_QUEUE_FRAMES`](super::TRAIN_QUEUE_FRAMES)) so a busy detector loses none.
    pub fn train_points(k: u32) -> String {
        format!("invs/world/vehicle_{k}/train_points")
    }
    /// [`ReplayClock`](super::ReplayClock), no user header: a replay's clock steps, replayer →
    /// replayed node (only under a replay's prefix).
    pub const REPLAY_CLOCK: &str = "invs/replay/clock";
    /// [`ReplayClock`](super::ReplayClock), no user header: the replayed node's answer, the
    /// last step it has handled.
    pub const REPLAY_DONE: &str = "invs/replay/done";
}

/// CLOCK_MONOTONIC in nanoseconds (system-wide, comparable across processes).
#[inline]
pub fn mono_now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

const fn fnv1a(mut h: u64, v: u64) -> u64 {
    let bytes = v.to_le_bytes();
    let mut i = 0;
    while i < 8 {
        h ^= bytes[i] as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
        i += 1;
    }
    h
}

macro_rules! layout_words {
    ($($ty:ty { $($field:ident),* }),* $(,)?) => {
        &[
            $(
                core::mem::size_of::<$ty>() as u64,
                core::mem::align_of::<$ty>() as u64,
                $( core::mem::offset_of!($ty, $field) as u64, )*
            )*
        ]
    };
}

const LAYOUT_WORDS: &[u64] = layout_words!(
    Point {
        x_m,
        y_m,
        z_m,
        intensity
    },
    PoseMsg {
        x_m,
        y_m,
        z_m,
        yaw_rad
    },
    FrameHeader {
        layout_hash,
        run_id,
        frame,
        capture_ns,
        send_ns,
        proc_ns,
        upstream_transit_ns,
        world_from_vehicle,
        vehicle_id,
        scenario_frame,
        count,
        skipped_stale,
        model_version,
        _reserved
    },
    ObjectMsg {
        center_m,
        size_m,
        yaw_rad,
        score,
        id,
        _reserved
    },
    ObjectList {
        count,
        _reserved,
        objects
    },
    MapObject {
        center_m,
        size_m,
        yaw_rad,
        score,
        support_mask,
        support_count,
        id,
        _reserved
    },
    GlobalMap {
        count,
        _reserved,
        objects
    },
    VehicleMask { words },
    MapHeader {
        layout_hash,
        run_id,
        frame,
        capture_ns,
        send_ns,
        fusion_ns,
        expected_lists,
        received_lists,
        received_mask,
        fused_at_bound,
        late_lists,
        rejected_objects,
        rejected_lists,
        skipped_frames,
        scenario_frame,
        student_mask,
        received,
        list_transit_ns
    },
    FrameTick {
        period_ns,
        num_vehicles,
        _reserved
    },
    TruthObject {
        center_m,
        size_m,
        yaw_rad,
        id,
        region_mask,
        seen_mask,
        intelligent,
        kind
    },
    TruthList {
        count,
        _reserved,
        objects
    },
    TeacherObject {
        center_m,
        size_m,
        yaw_rad,
        id,
        own_points,
        fleet_seen
    },
    TeacherList {
        count,
        _reserved,
        objects
    },
    SeenObjectMsg {
        center_m,
        size_m,
        yaw_rad,
        range_m,
        visible_fraction,
        slot,
        _reserved
    },
    SeenList {
        count,
        _reserved,
        objects
    },
    PhaseMsg {
        layout_hash,
        run_id,
        send_ns,
        last_frame,
        phase,
        next_scenario_frame
    },
    ModelHeader {
        layout_hash,
        run_id,
        send_ns,
        fl_session,
        version,
        purpose,
        rounds,
        lr,
        num_bytes,
        _reserved
    },
    UploadHeader {
        layout_hash,
        run_id,
        fl_session,
        send_ns,
        vehicle_id,
        round,
        num_samples,
        declined,
        frames_scheduled,
        frames_kept,
        frames_labelled,
        _reserved
    },
    UploadAck {
        round,
        accepted,
        reject_code,
        update_norm
    },
    FlStatus {
        layout_hash,
        run_id,
        send_ns,
        round_ns,
        state,
        round,
        rounds,
        model_version,
        expected_mask,
        accepted_mask,
        rejected_mask,
        missing_mask,
        aggregated,
        global_delta_norm,
        reject_code,
        update_norm,
        samples,
        frames_scheduled,
        frames_kept,
        frames_labelled
    },
    ReplayClock {
        layout_hash,
        seq,
        now_ns,
        kind,
        _reserved
    },
);

const fn layout_hash() -> u64 {
    let mut h = fnv1a(0xcbf2_9ce4_8422_2325, MSG_VERSION as u64);
    let mut i = 0;
    while i < LAYOUT_WORDS.len() {
        h = fnv1a(h, LAYOUT_WORDS[i]);
        i += 1;
    }
    h
}

/// Hash of every message layout in this crate (see the crate docs).
pub const LAYOUT_HASH: u64 = layout_hash();

/// [`LAYOUT_HASH`] as the `invs.layout` attribute value: 16 lower-case hex digits.
pub fn layout_attribute_value(hash: u64) -> String {
    format!("{hash:016x}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};

    /// The documented layouts (docs/messages.md); a change here must update the docs.
    #[test]
    fn layouts_match_the_documentation() {
        assert_eq!((size_of::<Point>(), align_of::<Point>()), (16, 4));
        assert_eq!((size_of::<PoseMsg>(), align_of::<PoseMsg>()), (32, 8));
        assert_eq!(
            (size_of::<FrameHeader>(), align_of::<FrameHeader>()),
            (112, 8)
        );
        assert_eq!(offset_of!(FrameHeader, model_version), 104);
        assert_eq!(offset_of!(FrameHeader, world_from_vehicle), 56);
        assert_eq!(offset_of!(FrameHeader, vehicle_id), 88);
        assert_eq!(offset_of!(FrameHeader, skipped_stale), 100);
        assert_eq!(size_of::<ObjectMsg>(), 40);
        assert_eq!(size_of::<ObjectList>(), 8 + 40 * OBJECT_LIST_CAPACITY);
        assert_eq!(size_of::<MapObject>(), 48);
        assert_eq!(size_of::<GlobalMap>(), 8 + 48 * GLOBAL_MAP_CAPACITY);
        assert_eq!(
            (size_of::<VehicleMask>(), align_of::<VehicleMask>()),
            (128, 8)
        );
        assert_eq!(size_of::<MapHeader>(), 48 + 40 + 128 + 8 * MAX_VEHICLES);
        assert_eq!(size_of::<MapHeader>(), 8408);
        assert_eq!(offset_of!(MapHeader, expected_lists), 48);
        assert_eq!(offset_of!(MapHeader, received_mask), 56);
        assert_eq!(offset_of!(MapHeader, scenario_frame), 80);
        assert_eq!(offset_of!(MapHeader, student_mask), 84);
        assert_eq!(offset_of!(MapHeader, received), 88);
        assert_eq!(offset_of!(MapHeader, list_transit_ns), 216);
        assert_eq!(size_of::<SeenObjectMsg>(), 48);
        assert_eq!(size_of::<SeenList>(), 8 + 48 * SEEN_CAPACITY);
        assert_eq!(size_of::<FrameTick>(), 16);
        assert_eq!(size_of::<TruthObject>(), 48);
        assert_eq!(size_of::<TruthList>(), 8 + 48 * TRUTH_CAPACITY);
        assert_eq!(size_of::<TeacherObject>(), 40);
        assert_eq!(size_of::<TeacherList>(), 8 + 40 * TRUTH_CAPACITY);
        assert_eq!((size_of::<PhaseMsg>(), align_of::<PhaseMsg>()), (40, 8));
        assert_eq!(offset_of!(PhaseMsg, next_scenario_frame), 36);
        assert_eq!(
            (size_of::<ModelHeader>(), align_of::<ModelHeader>()),
            (56, 8)
        );
        assert_eq!(offset_of!(ModelHeader, num_bytes), 48);
        assert_eq!(size_of::<UploadHeader>(), 64);
        assert_eq!(offset_of!(UploadHeader, vehicle_id), 32);
        assert_eq!(size_of::<UploadAck>(), 16);
        assert_eq!((size_of::<FlStatus>(), align_of::<FlStatus>()), (456, 8));
        assert_eq!(offset_of!(FlStatus, reject_code), 72);
        assert_eq!(offset_of!(FlStatus, update_norm), 136);
        assert_eq!(offset_of!(FlStatus, samples), 200);
        assert_eq!(
            (size_of::<ReplayClock>(), align_of::<ReplayClock>()),
            (32, 8)
        );
    }

    /// Every `### \`Rust\` — \`type name\`, N bytes, align A` heading of docs/messages.md names
    /// its type's real type name, size and alignment (iceoryx2 compares all three), and every
    /// message type has one.
    #[test]
    fn the_documented_headings_match_the_types() {
        macro_rules! row {
            ($t:ty, $name:literal) => {
                // SAFETY: `type_name` is unsafe only because implementors must keep it unique.
                (
                    $name,
                    unsafe { <$t as ZeroCopySend>::type_name() },
                    size_of::<$t>(),
                    align_of::<$t>(),
                )
            };
        }
        let types = [
            row!(Point, "Point"),
            row!(PoseMsg, "PoseMsg"),
            row!(FrameHeader, "FrameHeader"),
            row!(FrameTick, "FrameTick"),
            row!(ObjectMsg, "ObjectMsg"),
            row!(ObjectList, "ObjectList"),
            row!(MapObject, "MapObject"),
            row!(GlobalMap, "GlobalMap"),
            row!(MapHeader, "MapHeader"),
            row!(VehicleMask, "VehicleMask"),
            row!(SeenObjectMsg, "SeenObjectMsg"),
            row!(SeenList, "SeenList"),
            row!(TruthObject, "TruthObject"),
            row!(TruthList, "TruthList"),
            row!(PhaseMsg, "PhaseMsg"),
            row!(TeacherObject, "TeacherObject"),
            row!(TeacherList, "TeacherList"),
            row!(ModelHeader, "ModelHeader"),
            row!(UploadHeader, "UploadHeader"),
            row!(UploadAck, "UploadAck"),
            row!(FlStatus, "FlStatus"),
            row!(ReplayClock, "ReplayClock"),
        ];
        let doc = include_str!("../../../docs/messages.md");
        let mut seen = Vec::new();
        for line in doc.lines().filter(|l| l.starts_with("### `")) {
            // "### `Name` — `type::name`, 10 248 bytes, align 4 (…)"
            let parts: Vec<&str> = line.split('`').collect();
            assert!(parts.len() >= 5, "heading without a type name: {line}");
            let (name, type_name, rest) = (parts[1], parts[3], parts[4]);
            let (size_txt, rest) = rest
                .split_once(" bytes, align ")
                .unwrap_or_else(|| panic!("heading without \"N bytes, align A\": {line}"));
            let size: usize = size_txt
                .chars()
                .filter(char::is_ascii_digit)
                .collect::<String>()
                .parse()
                .unwrap();
            let align: usize = rest
                .chars()
                .take_while(char::is_ascii_digit)
                .collect::<String>()
                .parse()
                .unwrap_or_else(|_| panic!("no alignment in: {line}"));
            let t = types
                .iter()
                .find(|t| t.0 == name)
                .unwrap_or_else(|| panic!("heading of an unknown type: {line}"));
            assert_eq!((type_name, size, align), (t.1, t.2, t.3), "{line}");
            seen.push(name);
        }
        for t in &types {
            assert_eq!(
                seen.iter().filter(|n| **n == t.0).count(),
                1,
                "docs/messages.md needs one heading for {}",
                t.0
            );
        }
    }

    #[test]
    fn type_names_are_stable() {
        // SAFETY: `type_name` is unsafe only because implementors must keep it unique.
        unsafe {
            assert_eq!(Point::type_name(), "invs::Point");
            assert_eq!(FrameHeader::type_name(), "invs::FrameHeader");
            assert_eq!(ObjectList::type_name(), "invs::ObjectList");
            assert_eq!(GlobalMap::type_name(), "invs::GlobalMap");
            assert_eq!(MapHeader::type_name(), "invs::MapHeader");
            assert_eq!(VehicleMask::type_name(), "invs::VehicleMask");
            assert_eq!(SeenList::type_name(), "invs::SeenList");
            assert_eq!(TruthList::type_name(), "invs::TruthList");
            assert_eq!(FrameTick::type_name(), "invs::FrameTick");
            assert_eq!(TeacherList::type_name(), "invs::TeacherList");
            assert_eq!(PhaseMsg::type_name(), "invs::Phase");
            assert_eq!(ModelHeader::type_name(), "invs::ModelHeader");
            assert_eq!(UploadHeader::type_name(), "invs::UploadHeader");
            assert_eq!(UploadAck::type_name(), "invs::UploadAck");
            assert_eq!(ReplayClock::type_name(), "invs::ReplayClock");
            assert_eq!(FlStatus::type_name(), "invs::FlStatus");
        }
    }

    #[test]
    fn layout_hash_depends_on_every_word() {
        let mut h = fnv1a(0xcbf2_9ce4_8422_2325, MSG_VERSION as u64);
        for w in LAYOUT_WORDS {
            h = fnv1a(h, *w);
        }
        assert_eq!(h, LAYOUT_HASH);
        let mut other = fnv1a(0xcbf2_9ce4_8422_2325, MSG_VERSION as u64);
        for (i, w) in LAYOUT_WORDS.iter().enumerate() {
            other = fnv1a(other, if i == 5 { *w + 4 } else { *w });
        }
        assert_ne!(other, LAYOUT_HASH);
        assert_eq!(layout_attribute_value(0xab).len(), 16);
    }

    #[test]
    fn points_view_as_arrays() {
        let p = [
            Point::new(1.0, 2.0, 3.0, 0.5),
            Point::new(4.0, 5.0, 6.0, 1.0),
        ];
        assert_eq!(
            Point::as_arrays(&p),
            &[[1.0, 2.0, 3.0, 0.5], [4.0, 5.0, 6.0, 1.0]]
        );
    }

    #[test]
    fn vehicle_masks_hold_every_vehicle_of_the_largest_fleet() {
        let mut m = VehicleMask::EMPTY;
        assert!(m.is_empty());
        for k in [0, 31, 32, 63, 64, 255, MAX_VEHICLES - 1] {
            m.insert(k);
            assert!(m.contains(k), "{k}");
        }
        assert_eq!(m.count(), 7);
        assert!(!m.contains(1) && !m.contains(MAX_VEHICLES));
        m.insert(MAX_VEHICLES);
        assert_eq!(m.count(), 7, "beyond the limit: no bit");
        assert_eq!(VehicleMask::first(0), VehicleMask::EMPTY);
        assert_eq!(VehicleMask::first(5), VehicleMask::from_u32(0b11111));
        let all = VehicleMask::first(256);
        assert_eq!(all.count(), 256);
        assert!(all.contains(255) && !all.contains(256));
        assert_eq!(
            VehicleMask::first(MAX_VEHICLES + 9).count(),
            MAX_VEHICLES as u32
        );
        assert!(VehicleMask::from_u32(0b101).is_subset(&VehicleMask::first(3)));
        assert!(!VehicleMask::first(4).is_subset(&VehicleMask::first(3)));
    }

    #[test]
    fn mono_clock_advances() {
        let a = mono_now_ns();
        let b = mono_now_ns();
        assert!(b >= a && a > 0);
    }
}
