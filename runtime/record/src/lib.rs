//! invs-record: MCAP recordings of an INVS run, without iceoryx2.
//!
//! Two kinds of channel (DESIGN.md §10):
//! - **raw**, for replay: one channel per service, topic = the service name, each message the
//!   sample's user header bytes followed by its payload bytes exactly as they were in shared
//!   memory (a cloud's zero-filled tail past `header.count` is left out). Channel metadata
//!   names the payload and header types and the `invs.layout` hash; log time = the frame's
//!   capture time, publish time = the sample's `send_ns`.
//! - **view**, for viewers (Foxglove, Lichtblick): `foxglove.PointCloud` per vehicle,
//!   `foxglove.SceneUpdate` boxes for each local map, the global map and the truth,
//!   `foxglove.FrameTransforms` world ← vehicle k — the `foxglove` crate's protobuf messages
//!   and schemas — and the latency/deadline figures (`invs.Latency`, JSON). [`view`] builds
//!   them; the live view (invs-viewer) serves the same messages over the Foxglove WebSocket
//!   protocol.
//!
//! With the `ros2` [`Profile`] the view channels are ROS 2 messages instead (CDR, `ros2msg`
//! schemas: PointCloud2, MarkerArray, TFMessage; `ros2.rs`), the raw channels stay (so
//! `replay --verify` reads such a file too), and the file is written as a rosbag2 folder with
//! its `metadata.yaml` ([`Profile::files`]).
//!
//! [`writer::start`] hands a [`writer::Capture`] to the thread that receives samples; every
//! push is a wait-free copy into an rtrb byte ring, and a writer thread of its own (niced)
//! encodes, compresses (zstd chunks) and writes. A write error stops the recording, never the
//! caller. [`reader::Recording::read`] reads a file back, keeping what is readable of a
//! truncated one.

pub mod cdr;
pub mod pointcloud2;
pub mod reader;
mod ros2;
pub mod view;
pub mod writer;

pub use ros2::{global_map_markers, local_map_markers};

use invs_msgs::{
    FlStatus, FrameHeader, FrameTick, GlobalMap, MapHeader, ModelHeader, ObjectList, PhaseMsg,
    TruthList, names,
};

/// Message encoding of the raw channels: user header bytes ‖ payload bytes.
pub const RAW_ENCODING: &str = "invs.raw";
/// Name of the MCAP metadata record that describes the run ([`RecordingMeta`]).
pub const META_NAME: &str = "invs.recording";

/// What a recording holds besides the raw channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Profile {
    /// MCAP profile `invs`: the Foxglove view channels (JSON), one file.
    #[default]
    Invs,
    /// MCAP profile `ros2`: ROS 2 messages (CDR) a `ros2 bag` reads, in a rosbag2 folder.
    Ros2,
}

impl Profile {
    pub const ALL: [Profile; 2] = [Profile::Invs, Profile::Ros2];

    pub fn name(self) -> &'static str {
        match self {
            Profile::Invs => "invs",
            Profile::Ros2 => "ros2",
        }
    }

    /// Where a recording asked for at `path` goes: (the MCAP file, the rosbag2 folder's
    /// `metadata.yaml` if any). `ros2` writes `R/R_0.mcap` and `R/metadata.yaml` for
    /// `R.mcap` (or `R`), the folder `ros2 bag record -s mcap -o R` makes.
    pub fn files(self, path: &std::path::Path) -> (std::path::PathBuf, Option<std::path::PathBuf>) {
        match self {
            Profile::Invs => (path.to_path_buf(), None),
            Profile::Ros2 => {
                let dir = if path.extension().is_some_and(|e| e == "mcap") {
                    path.with_extension("")
                } else {
                    path.to_path_buf()
                };
                let stem = dir
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "recording".into());
                (
                    dir.join(format!("{stem}_0.mcap")),
                    Some(dir.join("metadata.yaml")),
                )
            }
        }
    }
}

impl std::fmt::Display for Profile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Profile {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Profile::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                let names: Vec<&str> = Profile::ALL.iter().map(|p| p.name()).collect();
                format!(
                    "unknown recording profile {s:?}; allowed: {}",
                    names.join(", ")
                )
            })
    }
}

/// A service whose samples are recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Stream {
    /// Vehicle k's cloud: `[Point]` + `FrameHeader`.
    Points(u32),
    /// Vehicle k's object list: `ObjectList` + `FrameHeader`.
    Objects(u32),
    Tick,
    Truth,
    GlobalMap,
    Phase,
    FlStatus,
    /// The global model broadcast: `[u8]` (INVM) + `ModelHeader`.
    Model,
}

impl Stream {
    /// The iceoryx2 service name (and the raw channel's topic).
    pub fn service(self) -> String {
        match self {
            Stream::Points(k) => names::points(k),
            Stream::Objects(k) => names::objects(k),
            Stream::Tick => names::TICK.into(),
            Stream::Truth => names::TRUTH.into(),
            Stream::GlobalMap => names::GLOBAL_MAP.into(),
            Stream::Phase => names::PHASE.into(),
            Stream::FlStatus => names::FL_STATUS.into(),
            Stream::Model => names::GLOBAL_MODEL.into(),
        }
    }

    /// The stream of a service name (None: not a recorded service).
    pub fn from_service(s: &str) -> Option<Stream> {
        let fixed = [
            Stream::Tick,
            Stream::Truth,
            Stream::GlobalMap,
            Stream::Phase,
            Stream::FlStatus,
            Stream::Model,
        ];
        if let Some(f) = fixed.into_iter().find(|f| f.service() == s) {
            return Some(f);
        }
        let vehicle = |rest: &str, tail: &str| {
            rest.strip_suffix(tail)
                .and_then(|k| k.parse::<u32>().ok())
                .filter(|k| (*k as usize) < invs_msgs::MAX_VEHICLES)
        };
        if let Some(rest) = s.strip_prefix("invs/world/vehicle_") {
            return vehicle(rest, "/points").map(Stream::Points);
        }
        if let Some(rest) = s.strip_prefix("invs/vehicle_") {
            return vehicle(rest, "/objects").map(Stream::Objects);
        }
        None
    }

    /// (payload type name, header type name, header size in bytes).
    pub fn types(self) -> (&'static str, &'static str, usize) {
        use core::mem::size_of;
        let fh = ("invs::FrameHeader", size_of::<FrameHeader>());
        let (p, (h, n)) = match self {
            Stream::Points(_) => ("[invs::Point]", fh),
            Stream::Objects(_) => ("invs::ObjectList", fh),
            Stream::Tick => ("invs::FrameTick", fh),
            Stream::Truth => ("invs::TruthList", fh),
            Stream::GlobalMap => (
                "invs::GlobalMap",
                ("invs::MapHeader", size_of::<MapHeader>()),
            ),
            Stream::Phase => ("invs::Phase", fh),
            Stream::FlStatus => ("invs::FlStatus", fh),
            Stream::Model => ("[u8]", ("invs::ModelHeader", size_of::<ModelHeader>())),
        };
        (p, h, n)
    }

    /// Payload size of a fixed-size payload (None for slices).
    pub fn payload_size(self) -> Option<usize> {
        use core::mem::size_of;
        match self {
            Stream::Points(_) | Stream::Model => None,
            Stream::Objects(_) => Some(size_of::<ObjectList>()),
            Stream::Tick => Some(size_of::<FrameTick>()),
            Stream::Truth => Some(size_of::<TruthList>()),
            Stream::GlobalMap => Some(size_of::<GlobalMap>()),
            Stream::Phase => Some(size_of::<PhaseMsg>()),
            Stream::FlStatus => Some(size_of::<FlStatus>()),
        }
    }

    /// A compact code for the hand-off ring: the kind in the top four bits, a vehicle's index
    /// (< MAX_VEHICLES ≤ 4096) in the other twelve.
    fn code(self) -> u16 {
        const _: () = assert!(invs_msgs::MAX_VEHICLES <= 0x1000);
        match self {
            Stream::Points(k) => k as u16,
            Stream::Objects(k) => 0x1000 | k as u16,
            Stream::Tick => 0x2000,
            Stream::Truth => 0x2001,
            Stream::GlobalMap => 0x2002,
            Stream::Phase => 0x2003,
            Stream::FlStatus => 0x2004,
            Stream::Model => 0x2005,
        }
    }

    fn from_code(c: u16) -> Option<Stream> {
        Some(match c {
            0..=0xfff => Stream::Points(c as u32),
            0x1000..=0x1fff => Stream::Objects((c & 0xfff) as u32),
            0x2000 => Stream::Tick,
            0x2001 => Stream::Truth,
            0x2002 => Stream::GlobalMap,
            0x2003 => Stream::Phase,
            0x2004 => Stream::FlStatus,
            0x2005 => Stream::Model,
            _ => return None,
        })
    }
}

/// Plain-old-data message types: read and written as their bytes.
///
/// # Safety
/// The type is `#[repr(C)]`, has no padding bytes and every bit pattern is a valid value
/// (integers, floats and arrays of them only), as every type of invs-msgs is.
pub unsafe trait Pod: Copy + 'static {}
// SAFETY: invs-msgs types: `repr(C)` integers, floats and arrays of them with explicit
// `_reserved` fields instead of padding (their layout test pins the sizes).
unsafe impl Pod for FrameHeader {}
// SAFETY: as above.
unsafe impl Pod for MapHeader {}
// SAFETY: as above.
unsafe impl Pod for ModelHeader {}
// SAFETY: as above.
unsafe impl Pod for ObjectList {}
// SAFETY: as above.
unsafe impl Pod for GlobalMap {}
// SAFETY: as above.
unsafe impl Pod for TruthList {}
// SAFETY: as above.
unsafe impl Pod for FrameTick {}
// SAFETY: as above.
unsafe impl Pod for PhaseMsg {}
// SAFETY: as above.
unsafe impl Pod for FlStatus {}
// SAFETY: as above.
unsafe impl Pod for invs_msgs::Point {}
// SAFETY: as above.
unsafe impl Pod for invs_msgs::ObjectMsg {}
// SAFETY: as above.
unsafe impl Pod for invs_msgs::MapObject {}
// SAFETY: as above.
unsafe impl Pod for invs_msgs::TruthObject {}
// SAFETY: plain bytes.
unsafe impl Pod for u8 {}

/// The bytes of a value.
pub fn bytes_of<T: Pod>(v: &T) -> &[u8] {
    // SAFETY: `T: Pod` has no padding, so all `size_of::<T>()` bytes are initialised.
    unsafe { core::slice::from_raw_parts((v as *const T).cast::<u8>(), core::mem::size_of::<T>()) }
}

/// The bytes of a slice of values.
pub fn bytes_of_slice<T: Pod>(v: &[T]) -> &[u8] {
    // SAFETY: as in `bytes_of`, element by element.
    unsafe { core::slice::from_raw_parts(v.as_ptr().cast::<u8>(), core::mem::size_of_val(v)) }
}

/// A value read from the front of `bytes` (None when there are too few). Boxed: payloads are
/// 10–25 KB.
pub fn read_pod<T: Pod>(bytes: &[u8]) -> Option<Box<T>> {
    if bytes.len() < core::mem::size_of::<T>() {
        return None;
    }
    // SAFETY: enough bytes; `T: Pod` accepts every bit pattern; unaligned read.
    let v = unsafe { core::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) };
    Some(Box::new(v))
}

/// Values of a slice payload (the bytes after the header), as many whole ones as there are.
pub fn read_pod_slice<T: Pod>(bytes: &[u8]) -> Vec<T> {
    let n = bytes.len() / core::mem::size_of::<T>();
    (0..n)
        .map(|i| {
            let at = &bytes[i * core::mem::size_of::<T>()..];
            // SAFETY: `at` holds at least one `T`; `T: Pod`; unaligned read.
            unsafe { core::ptr::read_unaligned(at.as_ptr().cast::<T>()) }
        })
        .collect()
}

/// What a recording says about its run (the `invs.recording` metadata record).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RecordingMeta {
    /// `invs.layout` of the recording build (16 hex digits).
    pub layout: String,
    /// Intelligent vehicles (K).
    pub vehicles: u32,
    pub rate_hz: f64,
    pub fusion_bound_ms: f64,
    /// LiDAR mount height (m): the clouds are in the sensor frame, this far above the vehicle's.
    pub mount_height_m: f64,
    /// The scenario file's text, so a replay runs with the recorded settings.
    pub config_toml: String,
    /// Where the config came from (for messages only).
    pub config_path: String,
    pub prefix: String,
    /// 0 when the recorder attached to a run it did not start.
    pub run_id: u64,
    /// Whether the Foxglove view channels were written.
    pub views: bool,
    /// Clouds of every n-th frame were recorded (1: all, 0: none); clouds are ~440 KB per
    /// vehicle and frame, most of a recording's size.
    pub cloud_every: u32,
}

impl RecordingMeta {
    fn to_map(&self) -> std::collections::BTreeMap<String, String> {
        let mut m = std::collections::BTreeMap::new();
        m.insert("layout".into(), self.layout.clone());
        m.insert("vehicles".into(), self.vehicles.to_string());
        m.insert("rate_hz".into(), self.rate_hz.to_string());
        m.insert("fusion_bound_ms".into(), self.fusion_bound_ms.to_string());
        m.insert("mount_height_m".into(), self.mount_height_m.to_string());
        m.insert("config_toml".into(), self.config_toml.clone());
        m.insert("config_path".into(), self.config_path.clone());
        m.insert("prefix".into(), self.prefix.clone());
        m.insert("run_id".into(), self.run_id.to_string());
        m.insert("views".into(), self.views.to_string());
        m.insert("cloud_every".into(), self.cloud_every.to_string());
        m
    }

    fn from_map(m: &std::collections::BTreeMap<String, String>) -> Option<Self> {
        let g = |k: &str| m.get(k).cloned();
        Some(Self {
            layout: g("layout")?,
            vehicles: g("vehicles")?.parse().ok()?,
            rate_hz: g("rate_hz")?.parse().ok()?,
            fusion_bound_ms: g("fusion_bound_ms")?.parse().ok()?,
            mount_height_m: g("mount_height_m")?.parse().ok()?,
            config_toml: g("config_toml")?,
            config_path: g("config_path").unwrap_or_default(),
            prefix: g("prefix").unwrap_or_default(),
            run_id: g("run_id")?.parse().ok()?,
            views: g("views")? == "true",
            cloud_every: g("cloud_every").and_then(|v| v.parse().ok()).unwrap_or(1),
        })
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot create the recording {path}: {source}")]
    Create {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("cannot start the recording {path}: {detail}")]
    Start {
        path: std::path::PathBuf,
        detail: String,
    },
    #[error("cannot read the recording {path}: {source}")]
    Read {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file: {detail}")]
    NotMcap {
        path: std::path::PathBuf,
        detail: String,
    },
    #[error(
        "{path} is truncated or damaged: {detail}; {readable} messages before the damage are \
         readable, but a replay needs the whole recording"
    )]
    Truncated {
        path: std::path::PathBuf,
        detail: String,
        readable: usize,
    },
    #[error(
        "{path} was recorded with another message layout (recording: invs.layout={recording}, \
         this build: invs.layout={ours}); replay it with the invs-runtime build that recorded it"
    )]
    LayoutMismatch {
        path: std::path::PathBuf,
        recording: String,
        ours: String,
    },
    #[error("{path} has no `{META_NAME}` metadata record (not recorded by invs-runtime?)")]
    NoMeta { path: std::path::PathBuf },
}

/// An MCAP error with its I/O cause spelled out (mcap's own text leaves it out).
pub(crate) fn mcap_error_text(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => io.to_string(),
        other => other.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_round_trip_through_service_names_and_codes() {
        let all = [
            Stream::Points(0),
            Stream::Points(15),
            Stream::Points(invs_msgs::MAX_VEHICLES as u32 - 1),
            Stream::Objects(3),
            Stream::Objects(invs_msgs::MAX_VEHICLES as u32 - 1),
            Stream::Tick,
            Stream::Truth,
            Stream::GlobalMap,
            Stream::Phase,
            Stream::FlStatus,
            Stream::Model,
        ];
        for s in all {
            assert_eq!(Stream::from_service(&s.service()), Some(s), "{s:?}");
            assert_eq!(Stream::from_code(s.code()), Some(s), "{s:?}");
        }
        assert_eq!(Stream::from_service("invs/world/vehicle_x/points"), None);
        // Vehicles past the messages' limit are no stream.
        let last = invs_msgs::MAX_VEHICLES - 1;
        let last_service = format!("invs/world/vehicle_{last}/points");
        assert_eq!(
            Stream::from_service(&last_service),
            Some(Stream::Points(last as u32))
        );
        let beyond = format!("invs/world/vehicle_{}/points", invs_msgs::MAX_VEHICLES);
        assert_eq!(Stream::from_service(&beyond), None);
        assert_eq!(Stream::from_service("invs/edge/fl_upload"), None);
    }

    #[test]
    fn profiles_parse_by_name_and_lay_out_their_files() {
        assert_eq!("ros2".parse::<Profile>(), Ok(Profile::Ros2));
        assert_eq!("invs".parse::<Profile>(), Ok(Profile::Invs));
        let e = "ros1".parse::<Profile>().unwrap_err();
        assert!(e.contains("\"ros1\"") && e.contains("invs, ros2"), "{e}");
        let p = std::path::Path::new("/tmp/x/R.mcap");
        assert_eq!(Profile::Invs.files(p), (p.to_path_buf(), None));
        assert_eq!(
            Profile::Ros2.files(p),
            (
                "/tmp/x/R/R_0.mcap".into(),
                Some("/tmp/x/R/metadata.yaml".into())
            )
        );
        assert_eq!(
            Profile::Ros2.files("bag".as_ref()).0,
            std::path::PathBuf::from("bag/bag_0.mcap")
        );
    }

    #[test]
    fn pod_bytes_round_trip() {
        let h = FrameHeader {
            count: 7,
            vehicle_id: 2,
            ..FrameHeader::new(5, 9, 11)
        };
        let b = bytes_of(&h);
        assert_eq!(b.len(), 112);
        assert_eq!(*read_pod::<FrameHeader>(b).unwrap(), h);
        assert!(read_pod::<FrameHeader>(&b[..100]).is_none());
        let pts = [
            invs_msgs::Point::new(1.0, 2.0, 3.0, 0.5),
            invs_msgs::Point::new(4.0, 5.0, 6.0, 1.0),
        ];
        let mut bytes = bytes_of_slice(&pts).to_vec();
        bytes.push(0); // a partial element is ignored
        assert_eq!(read_pod_slice::<invs_msgs::Point>(&bytes), pts.to_vec());
    }
}
