//! The `ros2` profile's channels: ROS 2 messages (schema encoding `ros2msg`, message encoding
//! `cdr`) made on the writer thread from the raw samples, as `ros2 bag record` would have
//! stored them:
//! - `/invs/vehicle_k/points`: `sensor_msgs/msg/PointCloud2` (x, y, z, intensity FLOAT32) in
//!   `vehicle_k`;
//! - `/invs/vehicle_k/local_map`, `/invs/global_map`, `/invs/truth`:
//!   `visualization_msgs/msg/MarkerArray`, one CUBE per object;
//! - `/tf`: `tf2_msgs/msg/TFMessage` per cloud: world ← `vehicle_k`, the pose the cloud's
//!   header carries. That pose is the LiDAR's (its z is the mount height), so `vehicle_k` is the
//!   sensor frame the clouds and the local maps are in.
//!
//! Stamps are the frame's capture time. Each channel owns a [`CdrWriter`] kept between
//! messages, so the per-message cost is the encoding, not allocations.

use crate::cdr::CdrWriter;
use crate::{RecordingMeta, Stream, read_pod, view::vehicle_rgb};
use invs_msgs::{FrameHeader, GlobalMap, MapHeader, MapObject, ObjectList, ObjectMsg, TruthList};

/// A ROS 2 message type: its name and its definition as `ros2 bag` stores it (the type's .msg
/// text, then each type it uses after a line of 80 `=` and `MSG: pkg/Type`).
pub(crate) struct Ros2Type {
    pub name: &'static str,
    pub definition: String,
}

// The .msg definitions (fields and constants; comments left out). Types inside a package name
// their siblings without the package, as the .msg files do.
const TIME: (&str, &str) = ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n");
const DURATION: (&str, &str) = ("builtin_interfaces/Duration", "int32 sec\nuint32 nanosec\n");
const HEADER: (&str, &str) = (
    "std_msgs/Header",
    "builtin_interfaces/Time stamp\nstring frame_id\n",
);
const COLOR_RGBA: (&str, &str) = (
    "std_msgs/ColorRGBA",
    "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
);
const POINT_FIELD: (&str, &str) = (
    "sensor_msgs/PointField",
    "uint8 INT8    = 1\nuint8 UINT8   = 2\nuint8 INT16   = 3\nuint8 UINT16  = 4\n\
     uint8 INT32   = 5\nuint8 UINT32  = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n\
     string name\nuint32 offset\nuint8  datatype\nuint32 count\n",
);
const POINT_CLOUD2: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
     PointField[] fields\nbool    is_bigendian\nuint32  point_step\nuint32  row_step\n\
     uint8[] data\nbool is_dense\n";
const POINT: (&str, &str) = ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n");
const VECTOR3: (&str, &str) = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n");
const QUATERNION: (&str, &str) = (
    "geometry_msgs/Quaternion",
    "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
);
const POSE: (&str, &str) = (
    "geometry_msgs/Pose",
    "Point position\nQuaternion orientation\n",
);
const TRANSFORM: (&str, &str) = (
    "geometry_msgs/Transform",
    "Vector3 translation\nQuaternion rotation\n",
);
const TRANSFORM_STAMPED: (&str, &str) = (
    "geometry_msgs/TransformStamped",
    "std_msgs/Header header\nstring child_frame_id\nTransform transform\n",
);
const TF_MESSAGE: &str = "geometry_msgs/TransformStamped[] transforms\n";
const COMPRESSED_IMAGE: (&str, &str) = (
    "sensor_msgs/CompressedImage",
    "std_msgs/Header header\nstring format\nuint8[] data\n",
);
const UV_COORDINATE: (&str, &str) = ("visualization_msgs/UVCoordinate", "float32 u\nfloat32 v\n");
const MESH_FILE: (&str, &str) = (
    "visualization_msgs/MeshFile",
    "string filename\nuint8[] data\n",
);
// Marker as of ROS 2 Humble (texture and mesh_file fields included): the bytes must match the
// type a player has installed.
const MARKER: (&str, &str) = (
    "visualization_msgs/Marker",
    "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n\
     int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n\
     int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n\n\
     int32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\n\
     std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
     geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
     builtin_interfaces/Duration lifetime\nbool frame_locked\n\
     geometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\n\
     string texture_resource\nsensor_msgs/CompressedImage texture\n\
     UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\nMeshFile mesh_file\n\
     bool mesh_use_embedded_materials\n",
);
const MARKER_ARRAY: &str = "Marker[] markers\n";

fn concatenated(main: &str, deps: &[(&str, &str)]) -> String {
    let mut s = main.to_string();
    for (name, text) in deps {
        s.push_str(&"=".repeat(80));
        s.push_str("\nMSG: ");
        s.push_str(name);
        s.push('\n');
        s.push_str(text);
    }
    s
}

pub(crate) fn point_cloud2() -> Ros2Type {
    Ros2Type {
        name: "sensor_msgs/msg/PointCloud2",
        definition: concatenated(POINT_CLOUD2, &[HEADER, TIME, POINT_FIELD]),
    }
}

pub(crate) fn marker_array() -> Ros2Type {
    Ros2Type {
        name: "visualization_msgs/msg/MarkerArray",
        definition: concatenated(
            MARKER_ARRAY,
            &[
                MARKER,
                HEADER,
                TIME,
                POSE,
                POINT,
                QUATERNION,
                VECTOR3,
                COLOR_RGBA,
                DURATION,
                COMPRESSED_IMAGE,
                UV_COORDINATE,
                MESH_FILE,
            ],
        ),
    }
}

pub(crate) fn tf_message() -> Ros2Type {
    Ros2Type {
        name: "tf2_msgs/msg/TFMessage",
        definition: concatenated(
            TF_MESSAGE,
            &[
                TRANSFORM_STAMPED,
                HEADER,
                TIME,
                TRANSFORM,
                VECTOR3,
                QUATERNION,
            ],
        ),
    }
}

/// Which of the three types a message is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    PointCloud2,
    MarkerArray,
    TfMessage,
}

/// The three types, made once.
pub(crate) struct Types {
    pub point_cloud2: Ros2Type,
    pub marker_array: Ros2Type,
    pub tf_message: Ros2Type,
}

impl Types {
    pub fn new() -> Self {
        Self {
            point_cloud2: point_cloud2(),
            marker_array: marker_array(),
            tf_message: tf_message(),
        }
    }

    pub fn of(&self, k: Kind) -> &Ros2Type {
        match k {
            Kind::PointCloud2 => &self.point_cloud2,
            Kind::MarkerArray => &self.marker_array,
            Kind::TfMessage => &self.tf_message,
        }
    }
}

pub(crate) const TF_TOPIC: &str = "/tf";
pub(crate) const GLOBAL_MAP_TOPIC: &str = "/invs/global_map";
pub(crate) const TRUTH_TOPIC: &str = "/invs/truth";

/// Names and buffers of vehicle k's channels.
struct Vehicle {
    points_topic: String,
    map_topic: String,
    frame: String,
    points: CdrWriter,
    map: CdrWriter,
    tf: CdrWriter,
}

impl Vehicle {
    fn new(k: u32) -> Self {
        Self {
            points_topic: format!("/invs/vehicle_{k}/points"),
            map_topic: format!("/invs/vehicle_{k}/local_map"),
            frame: format!("vehicle_{k}"),
            points: CdrWriter::new(),
            map: CdrWriter::new(),
            tf: CdrWriter::new(),
        }
    }
}

/// The encoder of the `ros2` channels (one per recording, on the writer thread).
pub(crate) struct Ros2 {
    /// Marker lifetime: two frame periods, so a box whose object is gone disappears instead of
    /// staying where it was last seen (ids are list indices, reused every frame).
    lifetime_ns: u64,
    vehicles: Vec<Vehicle>,
    global_map: CdrWriter,
    truth: CdrWriter,
}

/// One encoded message, borrowed from its channel's buffer.
pub(crate) struct Ros2Msg<'a> {
    pub topic: &'a str,
    pub kind: Kind,
    pub cdr: &'a [u8],
}

/// builtin_interfaces/Time of a capture time (ns since the epoch).
fn stamp(w: &mut CdrWriter, ns: u64) {
    w.i32((ns / 1_000_000_000) as i32)
        .u32((ns % 1_000_000_000) as u32);
}

fn header(w: &mut CdrWriter, ns: u64, frame_id: &str) {
    stamp(w, ns);
    w.string(frame_id);
}

fn yaw_quat(w: &mut CdrWriter, yaw_rad: f64) {
    w.f64(0.0)
        .f64(0.0)
        .f64((yaw_rad / 2.0).sin())
        .f64((yaw_rad / 2.0).cos());
}

/// A box to draw: centre, size, yaw.
type Cube = ([f32; 3], [f32; 3], f32);

/// A MarkerArray of CUBE markers, one per box, in `frame_id`.
fn marker_array_msg(
    w: &mut CdrWriter,
    ns_time: u64,
    frame_id: &str,
    marker_ns: &str,
    lifetime_ns: u64,
    rgba: [f32; 4],
    cubes: impl ExactSizeIterator<Item = Cube>,
) {
    w.begin().seq_len(cubes.len());
    for (i, (c, s, yaw)) in cubes.enumerate() {
        header(w, ns_time, frame_id);
        w.string(marker_ns)
            .i32(i as i32)
            .i32(1) // CUBE
            .i32(0); // ADD
        w.f64(c[0] as f64).f64(c[1] as f64).f64(c[2] as f64);
        yaw_quat(w, yaw as f64);
        w.f64(s[0] as f64).f64(s[1] as f64).f64(s[2] as f64);
        w.f32(rgba[0]).f32(rgba[1]).f32(rgba[2]).f32(rgba[3]);
        stamp(w, lifetime_ns); // builtin_interfaces/Duration: same layout as Time
        w.bool(false) // frame_locked
            .seq_len(0) // points
            .seq_len(0) // colors
            .string(""); // texture_resource
        // texture: sensor_msgs/CompressedImage, empty
        header(w, 0, "");
        w.string("").seq_len(0);
        w.seq_len(0) // uv_coordinates
            .string("") // text
            .string("") // mesh_resource
            .string("") // mesh_file.filename
            .seq_len(0) // mesh_file.data
            .bool(false); // mesh_use_embedded_materials
    }
}

/// Colour of the global map's boxes (the renders' fused-map red).
const GLOBAL_MAP_RGBA: [f32; 4] = [0.9, 0.1, 0.1, 0.6];

/// `visualization_msgs/msg/MarkerArray` of a global map, as the `ros2` profile writes it on
/// `/invs/global_map`: one CUBE per object in `world`, namespace `global_map`, id = index,
/// stamped `stamp_ns` (ns since the clock's epoch), shown for `lifetime_ns`. Also what the
/// bridge publishes as a ROS 2 topic over zenoh (invs-bridge's `ros2`).
pub fn global_map_markers(
    w: &mut CdrWriter,
    stamp_ns: u64,
    lifetime_ns: u64,
    objects: &[MapObject],
) {
    marker_array_msg(
        w,
        stamp_ns,
        "world",
        "global_map",
        lifetime_ns,
        GLOBAL_MAP_RGBA,
        objects.iter().map(|o| (o.center_m, o.size_m, o.yaw_rad)),
    );
}

/// `visualization_msgs/msg/MarkerArray` of vehicle k's object list (its local map), as the
/// `ros2` profile writes it on `/invs/vehicle_k/local_map`: one CUBE per object in the frame
/// `frame_id` the objects are in (the bag: the vehicle's own `vehicle_k`), namespace
/// `marker_ns` (`vehicle_k`), in the vehicle's colour.
pub fn local_map_markers(
    w: &mut CdrWriter,
    stamp_ns: u64,
    lifetime_ns: u64,
    vehicle: u32,
    frame_id: &str,
    marker_ns: &str,
    objects: &[ObjectMsg],
) {
    let [r, g, b] = vehicle_rgb(vehicle);
    marker_array_msg(
        w,
        stamp_ns,
        frame_id,
        marker_ns,
        lifetime_ns,
        [r, g, b, 0.5],
        objects.iter().map(|o| (o.center_m, o.size_m, o.yaw_rad)),
    );
}

impl Ros2 {
    pub fn new(meta: &RecordingMeta) -> Self {
        let period_ns = (1e9 / meta.rate_hz.max(1e-3)) as u64;
        Self {
            lifetime_ns: 2 * period_ns,
            vehicles: (0..meta.vehicles).map(Vehicle::new).collect(),
            global_map: CdrWriter::new(),
            truth: CdrWriter::new(),
        }
    }

    fn vehicle(&mut self, k: u32) -> &mut Vehicle {
        while self.vehicles.len() <= k as usize {
            let n = self.vehicles.len() as u32;
            self.vehicles.push(Vehicle::new(n));
        }
        &mut self.vehicles[k as usize]
    }

    /// Encodes the ROS 2 messages of one raw sample and hands each to `out` (none for a stream
    /// without one, or a sample too short to read).
    pub fn encode<E>(
        &mut self,
        s: Stream,
        header_bytes: &[u8],
        payload: &[u8],
        mut out: impl FnMut(Ros2Msg<'_>) -> Result<(), E>,
    ) -> Result<(), E> {
        let lifetime_ns = self.lifetime_ns;
        match s {
            Stream::Points(k) => {
                let Some(h) = read_pod::<FrameHeader>(header_bytes) else {
                    return Ok(());
                };
                let v = self.vehicle(k);
                tf_msg(&mut v.tf, &h, &v.frame);
                out(Ros2Msg {
                    topic: TF_TOPIC,
                    kind: Kind::TfMessage,
                    cdr: v.tf.as_bytes(),
                })?;
                cloud_msg(&mut v.points, &h, &v.frame, payload);
                out(Ros2Msg {
                    topic: &v.points_topic,
                    kind: Kind::PointCloud2,
                    cdr: v.points.as_bytes(),
                })
            }
            Stream::Objects(k) => {
                let (Some(h), Some(l)) = (
                    read_pod::<FrameHeader>(header_bytes),
                    read_pod::<ObjectList>(payload),
                ) else {
                    return Ok(());
                };
                let v = self.vehicle(k);
                let n = (l.count as usize).min(l.objects.len());
                local_map_markers(
                    &mut v.map,
                    h.capture_ns,
                    lifetime_ns,
                    k,
                    &v.frame,
                    &v.frame,
                    &l.objects[..n],
                );
                out(Ros2Msg {
                    topic: &v.map_topic,
                    kind: Kind::MarkerArray,
                    cdr: v.map.as_bytes(),
                })
            }
            Stream::GlobalMap => {
                let (Some(h), Some(m)) = (
                    read_pod::<MapHeader>(header_bytes),
                    read_pod::<GlobalMap>(payload),
                ) else {
                    return Ok(());
                };
                let n = (m.count as usize).min(m.objects.len());
                global_map_markers(
                    &mut self.global_map,
                    h.capture_ns,
                    lifetime_ns,
                    &m.objects[..n],
                );
                out(Ros2Msg {
                    topic: GLOBAL_MAP_TOPIC,
                    kind: Kind::MarkerArray,
                    cdr: self.global_map.as_bytes(),
                })
            }
            Stream::Truth => {
                let (Some(h), Some(t)) = (
                    read_pod::<FrameHeader>(header_bytes),
                    read_pod::<TruthList>(payload),
                ) else {
                    return Ok(());
                };
                let n = (t.count as usize).min(t.objects.len());
                marker_array_msg(
                    &mut self.truth,
                    h.capture_ns,
                    "world",
                    "truth",
                    lifetime_ns,
                    [0.0, 0.0, 0.0, 0.35],
                    t.objects[..n]
                        .iter()
                        .map(|o| (o.center_m, o.size_m, o.yaw_rad)),
                );
                out(Ros2Msg {
                    topic: TRUTH_TOPIC,
                    kind: Kind::MarkerArray,
                    cdr: self.truth.as_bytes(),
                })
            }
            _ => Ok(()),
        }
    }
}

/// TFMessage: world ← vehicle, the recorded pose.
fn tf_msg(w: &mut CdrWriter, h: &FrameHeader, frame: &str) {
    let p = &h.world_from_vehicle;
    w.begin().seq_len(1);
    header(w, h.capture_ns, "world");
    w.string(frame);
    w.f64(p.x_m).f64(p.y_m).f64(p.z_m);
    yaw_quat(w, p.yaw_rad);
}

/// PointCloud2 of the points as recorded (`[x, y, z, intensity]` f32, 16 bytes each, in this
/// machine's byte order: little-endian on every target the runtime builds for).
fn cloud_msg(w: &mut CdrWriter, h: &FrameHeader, frame: &str, payload: &[u8]) {
    const STEP: usize = core::mem::size_of::<invs_msgs::Point>();
    let n = (h.count as usize).min(payload.len() / STEP);
    w.begin();
    header(w, h.capture_ns, frame);
    w.u32(1).u32(n as u32).seq_len(4);
    for (i, name) in ["x", "y", "z", "intensity"].into_iter().enumerate() {
        w.string(name)
            .u32(4 * i as u32)
            .u8(crate::pointcloud2::datatype::FLOAT32)
            .u32(1); // one each
    }
    w.bool(cfg!(target_endian = "big"))
        .u32(STEP as u32)
        .u32((STEP * n) as u32)
        .bytes(&payload[..n * STEP])
        .bool(true); // is_dense: no invalid points are sent
}

/// The ROS 2 topics written so far: the rosbag2 `metadata.yaml` of the bag.
#[derive(Debug, Default)]
pub(crate) struct BagTopics {
    /// Type name and message count by topic.
    topics: std::collections::BTreeMap<String, (&'static str, u64)>,
    first_ns: Option<u64>,
    last_ns: u64,
}

/// A YAML double-quoted scalar.
fn quoted(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

impl BagTopics {
    pub fn add(&mut self, topic: &str, type_name: &'static str, log_ns: u64) {
        match self.topics.get_mut(topic) {
            Some((_, n)) => *n += 1,
            None => {
                self.topics.insert(topic.to_string(), (type_name, 1));
            }
        }
        self.first_ns = Some(self.first_ns.map_or(log_ns, |f| f.min(log_ns)));
        self.last_ns = self.last_ns.max(log_ns);
    }

    /// `metadata.yaml` as `ros2 bag record` (Humble, version 5) writes it for one MCAP file;
    /// it lists the ROS 2 topics only (the raw invs channels have no ROS type).
    pub fn metadata_yaml(&self, file_name: &str) -> String {
        use std::fmt::Write as _;
        let start = self.first_ns.unwrap_or(0);
        let duration = self.last_ns.saturating_sub(start);
        let count: u64 = self.topics.values().map(|(_, n)| n).sum();
        let mut y = String::new();
        let _ = writeln!(y, "rosbag2_bagfile_information:");
        let _ = writeln!(y, "  version: 5");
        let _ = writeln!(y, "  storage_identifier: mcap");
        let _ = writeln!(y, "  duration:\n    nanoseconds: {duration}");
        let _ = writeln!(y, "  starting_time:\n    nanoseconds_since_epoch: {start}");
        let _ = writeln!(y, "  message_count: {count}");
        let _ = writeln!(y, "  topics_with_message_count:");
        for (topic, (ty, n)) in &self.topics {
            let _ = writeln!(y, "    - topic_metadata:");
            let _ = writeln!(y, "        name: {}", quoted(topic));
            let _ = writeln!(y, "        type: {ty}");
            let _ = writeln!(y, "        serialization_format: cdr");
            let _ = writeln!(y, "        offered_qos_profiles: \"\"");
            let _ = writeln!(y, "      message_count: {n}");
        }
        let _ = writeln!(y, "  compression_format: \"\"");
        let _ = writeln!(y, "  compression_mode: \"\"");
        let _ = writeln!(y, "  relative_file_paths:\n    - {}", quoted(file_name));
        let _ = writeln!(y, "  files:\n    - path: {}", quoted(file_name));
        let _ = writeln!(
            y,
            "      starting_time:\n        nanoseconds_since_epoch: {start}"
        );
        let _ = writeln!(y, "      duration:\n        nanoseconds: {duration}");
        let _ = writeln!(y, "      message_count: {count}");
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_concatenate_the_used_types_as_ros2_bag_does() {
        let t = tf_message();
        let parts: Vec<&str> = t.definition.split(&"=".repeat(80)).collect();
        assert_eq!(parts.len(), 7, "{}", t.definition);
        assert_eq!(parts[0], TF_MESSAGE);
        assert!(parts[1].starts_with("\nMSG: geometry_msgs/TransformStamped\n"));
        assert!(
            marker_array()
                .definition
                .contains("\nMSG: visualization_msgs/MeshFile\nstring filename\n")
        );
    }

    #[test]
    fn the_bag_metadata_counts_each_topic_and_spans_the_log_times() {
        let mut b = BagTopics::default();
        b.add("/tf", "tf2_msgs/msg/TFMessage", 2_000);
        b.add("/tf", "tf2_msgs/msg/TFMessage", 5_000);
        b.add(
            "/invs/global_map",
            "visualization_msgs/msg/MarkerArray",
            1_000,
        );
        let y = b.metadata_yaml("R_0.mcap");
        assert!(y.contains("  duration:\n    nanoseconds: 4000\n"), "{y}");
        assert!(y.contains("nanoseconds_since_epoch: 1000\n"), "{y}");
        assert!(y.contains("  message_count: 3\n"), "{y}");
        assert!(
            y.contains(
                "        name: \"/tf\"\n        type: tf2_msgs/msg/TFMessage\n        \
                 serialization_format: cdr\n        offered_qos_profiles: \"\"\n      \
                 message_count: 2\n"
            ),
            "{y}"
        );
        assert!(
            y.contains("  relative_file_paths:\n    - \"R_0.mcap\"\n"),
            "{y}"
        );
        assert_eq!(quoted(r#"a"b\c"#), r#""a\"b\\c""#);
    }

    #[test]
    fn an_empty_cloud_is_its_header_and_fields() {
        let mut w = CdrWriter::new();
        let h = FrameHeader::new(0, 0, 1_500_000_000);
        cloud_msg(&mut w, &h, "v", &[]);
        let b = w.as_bytes();
        // header: sec 1, nanosec 5e8, "v" → 4 + 4 + 4 + 2 bytes, then 2 pad bytes
        assert_eq!(&b[4..8], &1i32.to_le_bytes());
        assert_eq!(&b[8..12], &500_000_000u32.to_le_bytes());
        assert_eq!(&b[12..18], &[2, 0, 0, 0, b'v', 0]);
        assert_eq!(&b[20..24], &1u32.to_le_bytes()); // height
        assert_eq!(&b[24..28], &0u32.to_le_bytes()); // width
        assert_eq!(&b[28..32], &4u32.to_le_bytes()); // 4 fields
        // field x: name "x", offset 0, FLOAT32, count 1
        assert_eq!(
            &b[32..47],
            &[2, 0, 0, 0, b'x', 0, 0, 0, 0, 0, 0, 0, 7, 0, 0][..]
        );
        // Ends: is_bigendian 0, point_step 16, row_step 0, data [], is_dense 1.
        let tail = &b[b.len() - 17..];
        assert_eq!(
            tail,
            &[0, 0, 0, 0, 16, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1][..]
        );
    }
}
