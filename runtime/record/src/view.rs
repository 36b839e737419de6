//! The view channels, for viewers (Foxglove, Lichtblick): the `foxglove` crate's well-known
//! messages, protobuf-encoded with the FileDescriptorSet schemas the crate ships —
//! `foxglove.PointCloud` per vehicle, `foxglove.SceneUpdate` boxes for each local map, the
//! global map and the truth, `foxglove.FrameTransforms` world ← vehicle k — and the latency and
//! deadline figures of each global map as a small JSON message (`invs.Latency`: no well-known
//! schema fits them; Foxglove plots its fields).
//!
//! One function builds each message ([`point_cloud`], [`vehicle_transform`], [`local_map`],
//! [`global_map`], [`truth`], [`latency`]); [`Views::encode`] turns one raw sample into its
//! view messages with them. The recording's writer thread and the live view (invs-viewer)
//! both call [`Views::encode`], so a file and a live viewer get the same bytes.

use crate::{Stream, read_pod};
use foxglove::Encode as _;
use foxglove::schemas::{
    Color, CubePrimitive, Duration, FrameTransform, FrameTransforms, PackedElementField,
    PointCloud, Pose, Quaternion, SceneEntity, SceneUpdate, Timestamp, Vector3,
    packed_element_field::NumericType,
};
use invs_msgs::{FrameHeader, GlobalMap, MapHeader, ObjectList, TruthList};

/// What a view channel carries: its schema and message encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ViewKind {
    PointCloud,
    SceneUpdate,
    FrameTransforms,
    Latency,
}

// The figures of one global map (the fields of [`Latency`]).
const LATENCY_SCHEMA: &str = r#"{"title":"invs.Latency","type":"object","properties":{"frame":{"type":"integer"},"e2e_ms":{"type":"number"},"fusion_ms":{"type":"number"},"deadline_ms":{"type":"number"},"deadline_miss":{"type":"boolean"},"received_mask":{"type":"integer"},"fused_at_bound":{"type":"boolean"},"late_lists":{"type":"integer"},"objects":{"type":"integer"}}}"#;

impl ViewKind {
    /// The schema the channel is registered with (MCAP schema record, WebSocket advertisement).
    pub fn schema(self) -> foxglove::Schema {
        let s = match self {
            ViewKind::PointCloud => PointCloud::get_schema(),
            ViewKind::SceneUpdate => SceneUpdate::get_schema(),
            ViewKind::FrameTransforms => FrameTransforms::get_schema(),
            ViewKind::Latency => None,
        };
        s.unwrap_or_else(|| {
            foxglove::Schema::new("invs.Latency", "jsonschema", LATENCY_SCHEMA.as_bytes())
        })
    }

    /// The channel's message encoding: `protobuf`, or `json` for the latency figures.
    pub fn message_encoding(self) -> &'static str {
        match self {
            ViewKind::Latency => "json",
            _ => "protobuf",
        }
    }
}

/// Vehicle k's cloud, in its sensor frame `vehicle_k`.
pub fn points_topic(k: u32) -> String {
    format!("/view/vehicle_{k}/points")
}
/// world ← `vehicle_k`, one transform per cloud.
pub fn transform_topic(k: u32) -> String {
    format!("/tf/vehicle_{k}")
}
/// Vehicle k's object list, boxes in `vehicle_k`.
pub fn local_map_topic(k: u32) -> String {
    format!("/view/vehicle_{k}/local_map")
}
pub const GLOBAL_MAP_TOPIC: &str = "/view/global_map";
pub const TRUTH_TOPIC: &str = "/view/truth";
pub const LATENCY_TOPIC: &str = "/view/latency";

/// The view channels a raw stream feeds (none for the streams without a view).
pub fn channels_of(s: Stream) -> Vec<(String, ViewKind)> {
    match s {
        Stream::Points(k) => vec![
            (transform_topic(k), ViewKind::FrameTransforms),
            (points_topic(k), ViewKind::PointCloud),
        ],
        Stream::Objects(k) => vec![(local_map_topic(k), ViewKind::SceneUpdate)],
        Stream::GlobalMap => vec![
            (GLOBAL_MAP_TOPIC.into(), ViewKind::SceneUpdate),
            (LATENCY_TOPIC.into(), ViewKind::Latency),
        ],
        Stream::Truth => vec![(TRUTH_TOPIC.into(), ViewKind::SceneUpdate)],
        _ => Vec::new(),
    }
}

/// Every view channel of a run of `vehicles` intelligent vehicles, in a fixed order.
pub fn channels(vehicles: u32) -> Vec<(String, ViewKind)> {
    let mut v = Vec::new();
    for k in 0..vehicles {
        v.extend(channels_of(Stream::Points(k)));
        v.extend(channels_of(Stream::Objects(k)));
    }
    v.extend(channels_of(Stream::GlobalMap));
    v.extend(channels_of(Stream::Truth));
    v
}

/// One encoded view message.
#[derive(Debug, Clone)]
pub struct ViewMsg {
    pub topic: String,
    pub kind: ViewKind,
    pub data: Vec<u8>,
}

/// Colours: truth black, fused map red, vehicle k from a fixed palette (render uses the same).
pub(crate) const VEHICLE_RGB: [[f32; 3]; 8] = [
    [0.12, 0.47, 0.71],
    [1.00, 0.50, 0.05],
    [0.17, 0.63, 0.17],
    [0.58, 0.40, 0.74],
    [0.55, 0.34, 0.29],
    [0.89, 0.47, 0.76],
    [0.50, 0.50, 0.50],
    [0.09, 0.75, 0.81],
];

pub(crate) fn vehicle_rgb(k: u32) -> [f32; 3] {
    VEHICLE_RGB[k as usize % VEHICLE_RGB.len()]
}

/// Log time of a sample: its frame's capture time, or its send time where it has none (the
/// recorder's and the live view's rule).
pub fn log_time_ns(capture_ns: u64, send_ns: u64) -> u64 {
    if capture_ns != 0 { capture_ns } else { send_ns }
}

fn stamp(ns: u64) -> Timestamp {
    // CLOCK_MONOTONIC ns: seconds since boot fit u32 for 136 years.
    Timestamp::new((ns / 1_000_000_000) as u32, (ns % 1_000_000_000) as u32)
}

fn v3(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

fn yaw_quat(yaw: f64) -> Quaternion {
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: (yaw / 2.0).sin(),
        w: (yaw / 2.0).cos(),
    }
}

fn cube(c: [f32; 3], s: [f32; 3], yaw: f32, rgba: [f32; 4]) -> CubePrimitive {
    CubePrimitive {
        pose: Some(Pose {
            position: Some(v3(c[0] as f64, c[1] as f64, c[2] as f64)),
            orientation: Some(yaw_quat(yaw as f64)),
        }),
        size: Some(v3(s[0] as f64, s[1] as f64, s[2] as f64)),
        color: Some(Color {
            r: rgba[0] as f64,
            g: rgba[1] as f64,
            b: rgba[2] as f64,
            a: rgba[3] as f64,
        }),
    }
}

/// One entity of boxes, replacing the previous frame's entity of the same id.
fn scene(ns: u64, frame_id: &str, id: &str, cubes: Vec<CubePrimitive>) -> SceneUpdate {
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Some(stamp(ns)),
            frame_id: frame_id.into(),
            id: id.into(),
            // Zero: until replaced by the next frame's entity of the same id.
            lifetime: Some(Duration::new(0, 0)),
            frame_locked: false,
            cubes,
            ..Default::default()
        }],
    }
}

/// world ← `vehicle_k` at the cloud's capture: the pose its header carries, the LiDAR's (its z
/// the mount height), so `vehicle_k` is the sensor frame the cloud and the local map are in.
pub fn vehicle_transform(k: u32, h: &FrameHeader) -> FrameTransforms {
    let p = &h.world_from_vehicle;
    FrameTransforms {
        transforms: vec![FrameTransform {
            timestamp: Some(stamp(h.capture_ns)),
            parent_frame_id: "world".into(),
            child_frame_id: format!("vehicle_{k}"),
            translation: Some(v3(p.x_m, p.y_m, p.z_m)),
            rotation: Some(yaw_quat(p.yaw_rad)),
        }],
    }
}

/// Vehicle k's cloud: `points` are the raw payload's 16-byte points (x, y, z, intensity
/// FLOAT32), as many whole ones as the header counts.
pub fn point_cloud(k: u32, h: &FrameHeader, points: &[u8]) -> PointCloud {
    const STRIDE: usize = core::mem::size_of::<invs_msgs::Point>();
    let n = (h.count as usize * STRIDE).min(points.len() / STRIDE * STRIDE);
    let field = |name: &str, offset: u32| PackedElementField {
        name: name.into(),
        offset,
        r#type: NumericType::Float32 as i32,
    };
    PointCloud {
        timestamp: Some(stamp(h.capture_ns)),
        frame_id: format!("vehicle_{k}"),
        // In the sensor frame: the transform world ← vehicle_k is the LiDAR's pose.
        pose: Some(Pose {
            position: Some(v3(0.0, 0.0, 0.0)),
            orientation: Some(yaw_quat(0.0)),
        }),
        point_stride: STRIDE as u32,
        fields: vec![
            field("x", 0),
            field("y", 4),
            field("z", 8),
            field("intensity", 12),
        ],
        data: foxglove::bytes::Bytes::copy_from_slice(&points[..n]),
    }
}

/// Vehicle k's object list as boxes in its own frame.
pub fn local_map(k: u32, h: &FrameHeader, l: &ObjectList) -> SceneUpdate {
    let [r, g, b] = vehicle_rgb(k);
    let n = (l.count as usize).min(l.objects.len());
    let cubes = l.objects[..n]
        .iter()
        .map(|o| cube(o.center_m, o.size_m, o.yaw_rad, [r, g, b, 0.5]))
        .collect();
    scene(
        h.capture_ns,
        &format!("vehicle_{k}"),
        &format!("local_map_{k}"),
        cubes,
    )
}

/// The fused map as boxes in `world`.
pub fn global_map(h: &MapHeader, m: &GlobalMap) -> SceneUpdate {
    let n = (m.count as usize).min(m.objects.len());
    let cubes = m.objects[..n]
        .iter()
        .map(|o| cube(o.center_m, o.size_m, o.yaw_rad, [0.9, 0.1, 0.1, 0.6]))
        .collect();
    scene(h.capture_ns, "world", "global_map", cubes)
}

/// The ground truth as boxes in `world`.
pub fn truth(h: &FrameHeader, t: &TruthList) -> SceneUpdate {
    let n = (t.count as usize).min(t.objects.len());
    let cubes = t.objects[..n]
        .iter()
        .map(|o| cube(o.center_m, o.size_m, o.yaw_rad, [0.0, 0.0, 0.0, 0.35]))
        .collect();
    scene(h.capture_ns, "world", "truth", cubes)
}

/// The figures of one global map (`invs.Latency`, JSON).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Latency {
    pub frame: u64,
    pub e2e_ms: f64,
    pub fusion_ms: f64,
    pub deadline_ms: f64,
    pub deadline_miss: bool,
    pub received_mask: u32,
    pub fused_at_bound: bool,
    pub late_lists: u32,
    pub objects: u32,
}

/// The map's latency against the frame period `deadline_ms`.
pub fn latency(h: &MapHeader, m: &GlobalMap, deadline_ms: f64) -> Latency {
    let e2e_ms = h.send_ns.saturating_sub(h.capture_ns) as f64 / 1e6;
    Latency {
        frame: h.frame,
        e2e_ms,
        fusion_ms: h.fusion_ns as f64 / 1e6,
        deadline_ms,
        deadline_miss: e2e_ms > deadline_ms,
        received_mask: h.received_mask,
        fused_at_bound: h.fused_at_bound != 0,
        late_lists: h.late_lists,
        objects: m.count,
    }
}

fn protobuf<T: foxglove::Encode>(m: &T) -> Option<Vec<u8>> {
    let mut buf = Vec::with_capacity(m.encoded_len().unwrap_or(0));
    // A Vec grows as needed: encoding into it cannot run out of room.
    m.encode(&mut buf).ok()?;
    Some(buf)
}

/// Encodes raw samples into view messages.
#[derive(Debug, Clone)]
pub struct Views {
    period_ms: f64,
}

impl Views {
    /// For a run at `rate_hz` frames per second (the deadline is one frame period).
    pub fn new(rate_hz: f64) -> Self {
        Self {
            period_ms: 1e3 / rate_hz.max(1e-3),
        }
    }

    /// The view messages of one raw sample, `header` and `payload` its bytes as they were
    /// sent (none for a stream without a view, or a sample too short to read); topics and
    /// kinds as [`channels_of`] lists them.
    pub fn encode(&mut self, s: Stream, header: &[u8], payload: &[u8]) -> Vec<ViewMsg> {
        let mut out = Vec::new();
        let mut push = |topic: String, kind: ViewKind, data: Option<Vec<u8>>| {
            if let Some(data) = data {
                out.push(ViewMsg { topic, kind, data });
            }
        };
        match s {
            Stream::Points(k) => {
                if let Some(h) = read_pod::<FrameHeader>(header) {
                    let tf = protobuf(&vehicle_transform(k, &h));
                    push(transform_topic(k), ViewKind::FrameTransforms, tf);
                    let cloud = protobuf(&point_cloud(k, &h, payload));
                    push(points_topic(k), ViewKind::PointCloud, cloud);
                }
            }
            Stream::Objects(k) => {
                if let (Some(h), Some(l)) = (
                    read_pod::<FrameHeader>(header),
                    read_pod::<ObjectList>(payload),
                ) {
                    let m = protobuf(&local_map(k, &h, &l));
                    push(local_map_topic(k), ViewKind::SceneUpdate, m);
                }
            }
            Stream::GlobalMap => {
                if let (Some(h), Some(m)) = (
                    read_pod::<MapHeader>(header),
                    read_pod::<GlobalMap>(payload),
                ) {
                    let scene = protobuf(&global_map(&h, &m));
                    push(GLOBAL_MAP_TOPIC.into(), ViewKind::SceneUpdate, scene);
                    let fig = serde_json::to_vec(&latency(&h, &m, self.period_ms)).ok();
                    push(LATENCY_TOPIC.into(), ViewKind::Latency, fig);
                }
            }
            Stream::Truth => {
                if let (Some(h), Some(t)) = (
                    read_pod::<FrameHeader>(header),
                    read_pod::<TruthList>(payload),
                ) {
                    push(
                        TRUTH_TOPIC.into(),
                        ViewKind::SceneUpdate,
                        protobuf(&truth(&h, &t)),
                    );
                }
            }
            _ => {}
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{bytes_of, bytes_of_slice};
    use foxglove::Decode as _;
    use invs_msgs::{FrameHeader, MapObject, Point, PoseMsg};

    fn header(pose: PoseMsg, count: u32) -> FrameHeader {
        FrameHeader {
            world_from_vehicle: pose,
            count,
            capture_ns: 1_234_567_890_123,
            ..FrameHeader::default()
        }
    }

    /// A point on the road under the sensor (z = −mount height in the sensor frame) must land
    /// at world z = 0 through the cloud's pose and /tf's world ← vehicle_k (the LiDAR's pose).
    #[test]
    fn a_road_point_under_the_sensor_lands_on_the_road() {
        let mount_m = 2.5;
        let h = header(
            PoseMsg {
                x_m: 10.0,
                y_m: -3.0,
                z_m: mount_m,
                yaw_rad: 0.0,
            },
            1,
        );
        let point = Point::new(0.0, 0.0, -mount_m as f32, 0.5);
        let msgs = Views::new(20.0).encode(
            Stream::Points(0),
            bytes_of(&h),
            bytes_of_slice(std::slice::from_ref(&point)),
        );
        let data_of = |topic: &str| &msgs.iter().find(|m| m.topic == topic).expect(topic).data;
        let tf = FrameTransforms::decode(&data_of("/tf/vehicle_0")[..]).unwrap();
        let cloud = PointCloud::decode(&data_of("/view/vehicle_0/points")[..]).unwrap();
        let tf_z = tf.transforms[0].translation.unwrap().z;
        let cloud_z = cloud.pose.unwrap().position.unwrap().z;
        let world_z = tf_z + cloud_z + point.z_m as f64;
        assert!(
            world_z.abs() < 1e-6,
            "the road point sits at z = {world_z} m"
        );
        assert_eq!(tf.transforms[0].child_frame_id, "vehicle_0");
        assert_eq!(cloud.frame_id, "vehicle_0");
    }

    #[test]
    fn a_cloud_holds_the_counted_points_bytes_as_they_are() {
        let pts = [
            Point::new(1.0, 2.0, 3.0, 0.25),
            Point::new(-4.0, 5.5, -6.0, 1.0),
            Point::new(7.0, 8.0, 9.0, 0.0),
        ];
        // The header counts 2 of the 3 points; a partial point at the end is never sent.
        let h = header(PoseMsg::default(), 2);
        let mut payload = bytes_of_slice(&pts).to_vec();
        payload.push(0);
        let c = point_cloud(3, &h, &payload);
        assert_eq!(c.point_stride, 16);
        assert_eq!(&c.data[..], bytes_of_slice(&pts[..2]));
        let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["x", "y", "z", "intensity"]);
        assert!(
            c.fields
                .iter()
                .all(|f| f.r#type == NumericType::Float32 as i32)
        );
        let t = c.timestamp.unwrap();
        assert_eq!((t.sec(), t.nsec()), (1234, 567_890_123));
        // A header counting more than the payload holds keeps to the payload.
        let c = point_cloud(3, &header(PoseMsg::default(), 99), &payload);
        assert_eq!(c.data.len(), 3 * 16);
    }

    #[test]
    fn a_global_map_is_one_entity_of_its_boxes_and_its_figures() {
        // All zero bytes: a valid GlobalMap (Pod), too large for a Default array impl.
        let zeros = vec![0u8; core::mem::size_of::<GlobalMap>()];
        let mut m = read_pod::<GlobalMap>(&zeros).unwrap();
        m.count = 3;
        for (i, o) in m.objects.iter_mut().take(3).enumerate() {
            *o = MapObject {
                center_m: [i as f32, 2.0, 1.0],
                size_m: [4.0, 2.0, 1.5],
                yaw_rad: 0.5,
                ..MapObject::default()
            };
        }
        let h = MapHeader {
            frame: 42,
            capture_ns: 1_000_000_000,
            send_ns: 1_060_000_000,
            ..MapHeader::default()
        };
        let msgs = Views::new(20.0).encode(Stream::GlobalMap, bytes_of(&h), bytes_of(&*m));
        let topics: Vec<(&str, ViewKind)> =
            msgs.iter().map(|m| (m.topic.as_str(), m.kind)).collect();
        let listed = channels_of(Stream::GlobalMap);
        let listed: Vec<(&str, ViewKind)> = listed.iter().map(|(t, k)| (t.as_str(), *k)).collect();
        assert_eq!(topics, listed);
        let s = SceneUpdate::decode(&msgs[0].data[..]).unwrap();
        assert_eq!(s.entities.len(), 1);
        let e = &s.entities[0];
        assert_eq!(
            (e.frame_id.as_str(), e.id.as_str()),
            ("world", "global_map")
        );
        assert_eq!(e.cubes.len(), 3);
        let c = e.cubes[2];
        assert_eq!(c.pose.unwrap().position.unwrap().x, 2.0);
        assert_eq!(c.size.unwrap().z, 1.5);
        let l: Latency = serde_json::from_slice(&msgs[1].data).unwrap();
        assert_eq!((l.frame, l.objects), (42, 3));
        assert!((l.e2e_ms - 60.0).abs() < 1e-9 && l.deadline_miss, "{l:?}");
        assert_eq!(l.deadline_ms, 50.0);
    }

    #[test]
    fn the_schemas_are_the_crates_protobuf_descriptors() {
        for (kind, name) in [
            (ViewKind::PointCloud, "foxglove.PointCloud"),
            (ViewKind::SceneUpdate, "foxglove.SceneUpdate"),
            (ViewKind::FrameTransforms, "foxglove.FrameTransforms"),
        ] {
            let s = kind.schema();
            assert_eq!((s.name.as_str(), s.encoding.as_str()), (name, "protobuf"));
            assert!(!s.data.is_empty());
            assert_eq!(kind.message_encoding(), "protobuf");
        }
        let s = ViewKind::Latency.schema();
        assert_eq!(
            (s.name.as_str(), s.encoding.as_str()),
            ("invs.Latency", "jsonschema")
        );
        let _: serde_json::Value = serde_json::from_slice(&s.data).unwrap();
        let all = channels(2);
        assert_eq!(all.len(), 2 * 3 + 3);
        assert!(
            all.iter()
                .any(|(t, k)| t == "/view/vehicle_1/points" && *k == ViewKind::PointCloud)
        );
    }
}
