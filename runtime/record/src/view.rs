//! The view channels: Foxglove schemas in JSON (message encoding `json`, schema encoding
//! `jsonschema`; bytes fields base64, as Foxglove's JSON encoding asks), made on the writer
//! thread from the raw samples.

use crate::{RecordingMeta, Stream, read_pod};
use base64::Engine as _;
use invs_msgs::{FrameHeader, GlobalMap, MapHeader, ObjectList, TruthList};
use serde_json::{Value, json};

pub(crate) struct Schema {
    pub name: &'static str,
    pub json: &'static str,
}

macro_rules! schema {
    ($name:literal, $body:expr) => {
        Schema {
            name: $name,
            json: $body,
        }
    };
}

// The parts of Foxglove's published JSON schemas these channels fill (same field names and
// types; `data` marked base64 so viewers decode it).
pub(crate) static POINT_CLOUD: Schema = schema!(
    "foxglove.PointCloud",
    r#"{"title":"foxglove.PointCloud","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"pose":{"type":"object","properties":{"position":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"orientation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}},"point_stride":{"type":"integer","minimum":0},"fields":{"type":"array","items":{"type":"object","properties":{"name":{"type":"string"},"offset":{"type":"integer","minimum":0},"type":{"type":"integer","description":"foxglove.NumericType: 7 = FLOAT32"}}}},"data":{"type":"string","contentEncoding":"base64"}}}"#
);
pub(crate) static SCENE_UPDATE: Schema = schema!(
    "foxglove.SceneUpdate",
    r#"{"title":"foxglove.SceneUpdate","type":"object","properties":{"deletions":{"type":"array","items":{"type":"object"}},"entities":{"type":"array","items":{"type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_id":{"type":"string"},"id":{"type":"string"},"lifetime":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"frame_locked":{"type":"boolean"},"metadata":{"type":"array","items":{"type":"object","properties":{"key":{"type":"string"},"value":{"type":"string"}}}},"arrows":{"type":"array"},"cubes":{"type":"array","items":{"type":"object","properties":{"pose":{"type":"object"},"size":{"type":"object"},"color":{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}}}}},"spheres":{"type":"array"},"cylinders":{"type":"array"},"lines":{"type":"array"},"triangles":{"type":"array"},"texts":{"type":"array"},"models":{"type":"array"}}}}}}"#
);
pub(crate) static FRAME_TRANSFORM: Schema = schema!(
    "foxglove.FrameTransform",
    r#"{"title":"foxglove.FrameTransform","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer"},"nsec":{"type":"integer"}}},"parent_frame_id":{"type":"string"},"child_frame_id":{"type":"string"},"translation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}},"rotation":{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}}}"#
);
pub(crate) static LATENCY: Schema = schema!(
    "invs.Latency",
    r#"{"title":"invs.Latency","type":"object","properties":{"frame":{"type":"integer"},"e2e_ms":{"type":"number"},"fusion_ms":{"type":"number"},"deadline_ms":{"type":"number"},"deadline_miss":{"type":"boolean"},"received_mask":{"type":"integer"},"fused_at_bound":{"type":"boolean"},"late_lists":{"type":"integer"},"objects":{"type":"integer"}}}"#
);

/// One view message.
pub(crate) struct ViewMsg {
    pub topic: String,
    pub schema: &'static Schema,
    pub json: String,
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

pub(crate) struct Views {
    period_ms: f64,
}

fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn yaw_quat(yaw: f64) -> Value {
    json!({"x": 0.0, "y": 0.0, "z": (yaw / 2.0).sin(), "w": (yaw / 2.0).cos()})
}

fn cube(c: [f32; 3], s: [f32; 3], yaw: f32, rgba: [f32; 4]) -> Value {
    json!({
        "pose": {"position": {"x": c[0], "y": c[1], "z": c[2]}, "orientation": yaw_quat(yaw as f64)},
        "size": {"x": s[0], "y": s[1], "z": s[2]},
        "color": {"r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3]},
    })
}

fn scene(ns: u64, frame_id: &str, id: &str, cubes: Vec<Value>) -> String {
    json!({
        "deletions": [],
        "entities": [{
            "timestamp": stamp(ns),
            "frame_id": frame_id,
            "id": id,
            // Until replaced by the next frame's entity of the same id.
            "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": false,
            "metadata": [],
            "arrows": [], "cubes": cubes, "spheres": [], "cylinders": [], "lines": [],
            "triangles": [], "texts": [], "models": [],
        }],
    })
    .to_string()
}

pub(crate) fn vehicle_rgb(k: u32) -> [f32; 3] {
    VEHICLE_RGB[k as usize % VEHICLE_RGB.len()]
}

impl Views {
    pub fn new(meta: &RecordingMeta) -> Self {
        Self {
            period_ms: 1e3 / meta.rate_hz.max(1e-3),
        }
    }

    /// The view messages of one raw sample (none for a stream without a view, or a sample
    /// too short to read).
    pub fn encode(&mut self, s: Stream, header: &[u8], payload: &[u8]) -> Vec<ViewMsg> {
        let mut out = Vec::new();
        match s {
            Stream::Points(k) => self.points(k, header, payload, &mut out),
            Stream::Objects(k) => local_map(k, header, payload, &mut out),
            Stream::GlobalMap => self.global_map(header, payload, &mut out),
            Stream::Truth => truth(header, payload, &mut out),
            _ => {}
        }
        out
    }

    /// Vehicle k's cloud: its pose as a transform, and the points in its sensor frame.
    fn points(&self, k: u32, header: &[u8], payload: &[u8], out: &mut Vec<ViewMsg>) {
        let Some(h) = read_pod::<FrameHeader>(header) else {
            return;
        };
        let p = &h.world_from_vehicle;
        out.push(ViewMsg {
            topic: format!("/tf/vehicle_{k}"),
            schema: &FRAME_TRANSFORM,
            json: json!({
                "timestamp": stamp(h.capture_ns),
                "parent_frame_id": "world",
                "child_frame_id": format!("vehicle_{k}"),
                "translation": {"x": p.x_m, "y": p.y_m, "z": p.z_m},
                "rotation": yaw_quat(p.yaw_rad),
            })
            .to_string(),
        });
        let n = (h.count as usize * 16).min(payload.len() / 16 * 16);
        out.push(ViewMsg {
            topic: format!("/view/vehicle_{k}/points"),
            schema: &POINT_CLOUD,
            json: json!({
                "timestamp": stamp(h.capture_ns),
                "frame_id": format!("vehicle_{k}"),
                // The cloud is in vehicle k's frame, the sensor's: /tf's world ← vehicle_k is
                // the LiDAR's pose (its z the mount height), so no offset here.
                "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                         "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                "point_stride": 16,
                "fields": [
                    {"name": "x", "offset": 0, "type": 7},
                    {"name": "y", "offset": 4, "type": 7},
                    {"name": "z", "offset": 8, "type": 7},
                    {"name": "intensity", "offset": 12, "type": 7},
                ],
                "data": base64::engine::general_purpose::STANDARD.encode(&payload[..n]),
            })
            .to_string(),
        });
    }

    /// The fused map as a scene, and its latency figures.
    fn global_map(&self, header: &[u8], payload: &[u8], out: &mut Vec<ViewMsg>) {
        let (Some(h), Some(m)) = (
            read_pod::<MapHeader>(header),
            read_pod::<GlobalMap>(payload),
        ) else {
            return;
        };
        let n = (m.count as usize).min(m.objects.len());
        let cubes = m.objects[..n]
            .iter()
            .map(|o| cube(o.center_m, o.size_m, o.yaw_rad, [0.9, 0.1, 0.1, 0.6]))
            .collect();
        out.push(ViewMsg {
            topic: "/view/global_map".into(),
            schema: &SCENE_UPDATE,
            json: scene(h.capture_ns, "world", "global_map", cubes),
        });
        let e2e_ms = h.send_ns.saturating_sub(h.capture_ns) as f64 / 1e6;
        out.push(ViewMsg {
            topic: "/view/latency".into(),
            schema: &LATENCY,
            json: json!({
                "frame": h.frame,
                "e2e_ms": e2e_ms,
                "fusion_ms": h.fusion_ns as f64 / 1e6,
                "deadline_ms": self.period_ms,
                "deadline_miss": e2e_ms > self.period_ms,
                "received_mask": h.received_mask,
                "fused_at_bound": h.fused_at_bound != 0,
                "late_lists": h.late_lists,
                "objects": m.count,
            })
            .to_string(),
        });
    }
}

/// Vehicle k's object list as a scene in its own frame.
fn local_map(k: u32, header: &[u8], payload: &[u8], out: &mut Vec<ViewMsg>) {
    let (Some(h), Some(l)) = (
        read_pod::<FrameHeader>(header),
        read_pod::<ObjectList>(payload),
    ) else {
        return;
    };
    let [r, g, b] = vehicle_rgb(k);
    let n = (l.count as usize).min(l.objects.len());
    let cubes = l.objects[..n]
        .iter()
        .map(|o| cube(o.center_m, o.size_m, o.yaw_rad, [r, g, b, 0.5]))
        .collect();
    out.push(ViewMsg {
        topic: format!("/view/vehicle_{k}/local_map"),
        schema: &SCENE_UPDATE,
        json: scene(
            h.capture_ns,
            &format!("vehicle_{k}"),
            &format!("local_map_{k}"),
            cubes,
        ),
    });
}

/// The ground truth as a scene.
fn truth(header: &[u8], payload: &[u8], out: &mut Vec<ViewMsg>) {
    let (Some(h), Some(t)) = (
        read_pod::<FrameHeader>(header),
        read_pod::<TruthList>(payload),
    ) else {
        return;
    };
    let n = (t.count as usize).min(t.objects.len());
    let cubes = t.objects[..n]
        .iter()
        .map(|o| cube(o.center_m, o.size_m, o.yaw_rad, [0.0, 0.0, 0.0, 0.35]))
        .collect();
    out.push(ViewMsg {
        topic: "/view/truth".into(),
        schema: &SCENE_UPDATE,
        json: scene(h.capture_ns, "world", "truth", cubes),
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{bytes_of, bytes_of_slice};
    use invs_msgs::{FrameHeader, Point, PoseMsg};

    /// A point on the road under the sensor (z = −mount height in the sensor frame) must land
    /// at world z = 0 through the cloud's pose and /tf's world ← vehicle_k (the LiDAR's pose).
    #[test]
    fn a_road_point_under_the_sensor_lands_on_the_road() {
        let mount_m = 2.5;
        let meta = RecordingMeta {
            layout: String::new(),
            vehicles: 1,
            rate_hz: 20.0,
            fusion_bound_ms: 35.0,
            mount_height_m: mount_m,
            config_toml: String::new(),
            config_path: String::new(),
            prefix: String::new(),
            run_id: 1,
            views: true,
            cloud_every: 1,
        };
        let header = FrameHeader {
            world_from_vehicle: PoseMsg {
                x_m: 10.0,
                y_m: -3.0,
                z_m: mount_m,
                yaw_rad: 0.0,
            },
            count: 1,
            ..FrameHeader::default()
        };
        let point = Point::new(0.0, 0.0, -mount_m as f32, 0.5);
        let msgs = Views::new(&meta).encode(
            Stream::Points(0),
            bytes_of(&header),
            bytes_of_slice(std::slice::from_ref(&point)),
        );
        let json_of = |topic: &str| -> Value {
            let m = msgs.iter().find(|m| m.topic == topic).expect(topic);
            serde_json::from_str(&m.json).unwrap()
        };
        let tf_z = json_of("/tf/vehicle_0")["translation"]["z"]
            .as_f64()
            .unwrap();
        let cloud_z = json_of("/view/vehicle_0/points")["pose"]["position"]["z"]
            .as_f64()
            .unwrap();
        let world_z = tf_z + cloud_z + point.z_m as f64;
        assert!(
            world_z.abs() < 1e-6,
            "the road point sits at z = {world_z} m"
        );
    }
}
