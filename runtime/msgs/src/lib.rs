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
pub const MSG_VERSION: u32 = 1;
/// Most intelligent vehicles a run may have (`supporting vehicle` masks are `u32`).
pub const MAX_VEHICLES: usize = 16;
/// Capacity of one vehicle's object list.
pub const OBJECT_LIST_CAPACITY: usize = 256;
/// Capacity of the global map.
pub const GLOBAL_MAP_CAPACITY: usize = 512;
/// Capacity of the ground-truth list.
pub const TRUTH_CAPACITY: usize = 512;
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
/// Layout: 104 bytes, align 8 (see `docs/messages.md` for offsets).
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

/// The user header of a global-map sample: the frame, its timing and what went into it.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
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
    /// Per vehicle: list transit (vehicle send → edge receive, ns); 0 when its list is missing.
    pub list_transit_ns: [u64; MAX_VEHICLES],
    /// Lists expected for the frame (K).
    pub expected_lists: u32,
    /// Bit k set: vehicle k's list was fused.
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
    /// Reserved for the federated global model broadcast (`[u8]`, history 1; issue 6).
    pub const GLOBAL_MODEL: &str = "invs/edge/global_model";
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
        skipped_stale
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
    MapHeader {
        layout_hash,
        run_id,
        frame,
        capture_ns,
        send_ns,
        fusion_ns,
        list_transit_ns,
        expected_lists,
        received_mask,
        fused_at_bound,
        late_lists,
        rejected_objects,
        rejected_lists,
        skipped_frames,
        scenario_frame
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
            (104, 8)
        );
        assert_eq!(offset_of!(FrameHeader, world_from_vehicle), 56);
        assert_eq!(offset_of!(FrameHeader, vehicle_id), 88);
        assert_eq!(offset_of!(FrameHeader, skipped_stale), 100);
        assert_eq!(size_of::<ObjectMsg>(), 40);
        assert_eq!(size_of::<ObjectList>(), 8 + 40 * OBJECT_LIST_CAPACITY);
        assert_eq!(size_of::<MapObject>(), 48);
        assert_eq!(size_of::<GlobalMap>(), 8 + 48 * GLOBAL_MAP_CAPACITY);
        assert_eq!(size_of::<MapHeader>(), 48 + 8 * MAX_VEHICLES + 32);
        assert_eq!(offset_of!(MapHeader, expected_lists), 176);
        assert_eq!(size_of::<FrameTick>(), 16);
        assert_eq!(size_of::<TruthObject>(), 48);
        assert_eq!(size_of::<TruthList>(), 8 + 48 * TRUTH_CAPACITY);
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
            assert_eq!(TruthList::type_name(), "invs::TruthList");
            assert_eq!(FrameTick::type_name(), "invs::FrameTick");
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
    fn mono_clock_advances() {
        let a = mono_now_ns();
        let b = mono_now_ns();
        assert!(b >= a && a > 0);
    }
}
