//! The JSON exchange format of `invs-runtime fuse --input local.json --output global.json`:
//! local object maps per frame and vehicle in, the fused global maps out. This module is the one
//! owner of the format (the command only reads and writes the files), so the parser can be
//! fuzzed as a library function.
//!
//! Input: `{"frames":[{"frame":0,"vehicles":[{"id":1,"pose":{"x":..,"y":..,"z":..,"yaw":..},
//! "objects":[{"x":..,"y":..,"z":..,"l":..,"w":..,"h":..,"yaw":..,"score":..}]}]}]}` with
//! objects in the sender's frame (x forward, y left, z up, geometric centre) and `pose` =
//! `world_from_vehicle`. Output: per frame, the fused objects in the world frame with the ids of
//! the vehicles that supported each.

use crate::{FusedMap, Fuser, FusionStats, Method};
use glam::Vec3;
use invs_geometry::{Box3d, Detection, Pose};
use serde::{Deserialize, Serialize};

/// Most frames, vehicles per frame and objects per vehicle a local-map file may hold. JSON
/// needs ≥ 2 bytes per element anyway, so these only refuse files far beyond any real run
/// (20 Hz × 1 h = 72 000 frames) before the fusion spends time on them.
pub const MAX_FRAMES: usize = 1_000_000;
pub const MAX_VEHICLES_PER_FRAME: usize = 1024;
pub const MAX_OBJECTS_PER_VEHICLE: usize = 65_536;

/// Why a local-map file was refused.
#[derive(Debug, thiserror::Error)]
pub enum LocalMapsError {
    /// Not JSON, or JSON of another shape; serde's message names the line, column and field.
    #[error("not a local-map file: {0}")]
    Json(#[from] serde_json::Error),
    #[error("frames[{frame}]: {what} has {got} entries, at most {max} are accepted")]
    TooMany {
        frame: usize,
        what: String,
        got: usize,
        max: usize,
    },
}

#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq)]
pub struct PoseJson {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
}

#[derive(Debug, Deserialize, Serialize, Clone, Copy, PartialEq)]
pub struct LocalObject {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub l: f32,
    pub w: f32,
    pub h: f32,
    pub yaw: f32,
    pub score: f32,
}

#[derive(Debug, Deserialize, Serialize, Clone, PartialEq)]
pub struct LocalVehicle {
    pub id: u32,
    pub pose: PoseJson,
    #[serde(default)]
    pub objects: Vec<LocalObject>,
}

#[derive(Debug, Deserialize, Serialize, Clone, PartialEq)]
pub struct LocalFrame {
    pub frame: u32,
    #[serde(default)]
    pub vehicles: Vec<LocalVehicle>,
}

/// A local-map file (`fuse --input`).
#[derive(Debug, Deserialize, Serialize, Clone, PartialEq)]
pub struct LocalFile {
    pub frames: Vec<LocalFrame>,
}

#[derive(Debug, Serialize, Deserialize, PartialEq)]
pub struct GlobalObject {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub l: f32,
    pub w: f32,
    pub h: f32,
    pub yaw: f32,
    pub score: f32,
    pub support: Vec<u32>,
}

#[derive(Debug, Serialize, Deserialize, PartialEq)]
pub struct GlobalFrame {
    pub frame: u32,
    pub objects: Vec<GlobalObject>,
}

/// A global-map file (`fuse --output`).
#[derive(Debug, Serialize, Deserialize, PartialEq)]
pub struct GlobalFile {
    pub frames: Vec<GlobalFrame>,
}

impl LocalFile {
    /// Parses a local-map file's text and checks the element limits ([`MAX_FRAMES`], …).
    /// Values are not checked here: the fuser validates every object and pose and counts what
    /// it rejects ([`FusionStats`]).
    pub fn from_json(text: &str) -> Result<Self, LocalMapsError> {
        let f: LocalFile = serde_json::from_str(text)?;
        let too_many = |frame: usize, what: String, got: usize, max: usize| {
            Err(LocalMapsError::TooMany {
                frame,
                what,
                got,
                max,
            })
        };
        if f.frames.len() > MAX_FRAMES {
            return too_many(0, "the file".into(), f.frames.len(), MAX_FRAMES);
        }
        for (i, fr) in f.frames.iter().enumerate() {
            if fr.vehicles.len() > MAX_VEHICLES_PER_FRAME {
                return too_many(
                    i,
                    "vehicles".into(),
                    fr.vehicles.len(),
                    MAX_VEHICLES_PER_FRAME,
                );
            }
            for (j, v) in fr.vehicles.iter().enumerate() {
                if v.objects.len() > MAX_OBJECTS_PER_VEHICLE {
                    return too_many(
                        i,
                        format!("vehicles[{j}].objects"),
                        v.objects.len(),
                        MAX_OBJECTS_PER_VEHICLE,
                    );
                }
            }
        }
        Ok(f)
    }
}

/// Fuses every frame of `local` with `method`; the global maps and the summed statistics.
pub fn fuse_local_file(
    fuser: &mut Fuser,
    method: Method,
    local: &LocalFile,
) -> (GlobalFile, FusionStats) {
    let mut map = FusedMap::new();
    let mut total = FusionStats::default();
    let mut frames = Vec::with_capacity(local.frames.len());
    let mut dets: Vec<Detection> = Vec::new();
    for f in &local.frames {
        fuser.begin();
        for v in &f.vehicles {
            dets.clear();
            dets.extend(v.objects.iter().map(|o| {
                Detection::new(
                    Box3d::new(Vec3::new(o.x, o.y, o.z), Vec3::new(o.l, o.w, o.h), o.yaw),
                    o.score,
                )
            }));
            let pose = Pose::new(v.pose.x, v.pose.y, v.pose.z, v.pose.yaw);
            fuser.add_vehicle(v.id, &pose, &dets);
        }
        let s = fuser.finish(method, &mut map);
        total.add(&s);
        frames.push(GlobalFrame {
            frame: f.frame,
            objects: map
                .objects()
                .iter()
                .map(|o| {
                    let b = o.detection.bbox;
                    GlobalObject {
                        x: b.center_m.x,
                        y: b.center_m.y,
                        z: b.center_m.z,
                        l: b.size_m.x,
                        w: b.size_m.y,
                        h: b.size_m.z,
                        yaw: b.yaw_rad,
                        score: o.detection.score,
                        support: map.support(o).to_vec(),
                    }
                })
                .collect(),
        });
    }
    (GlobalFile { frames }, total)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FusionConfig;

    const TWO_VIEWS: &str = r#"{"frames":[{"frame":3,"vehicles":[
        {"id":0,"pose":{"x":10,"y":0,"z":0,"yaw":0},
         "objects":[{"x":5,"y":1,"z":0.8,"l":4.5,"w":1.8,"h":1.6,"yaw":0.1,"score":0.9}]},
        {"id":1,"pose":{"x":15,"y":1,"z":0,"yaw":0},
         "objects":[{"x":0.1,"y":0,"z":0.8,"l":4.4,"w":1.8,"h":1.6,"yaw":0.1,"score":0.8}]}]}]}"#;

    #[test]
    fn two_views_of_one_car_fuse_into_one_object_supported_by_both() {
        let local = LocalFile::from_json(TWO_VIEWS).unwrap();
        let mut fuser = Fuser::new(&FusionConfig::default()).unwrap();
        let (global, stats) = fuse_local_file(&mut fuser, Method::ThreeStage, &local);
        assert_eq!(global.frames.len(), 1);
        assert_eq!(global.frames[0].frame, 3);
        let objs = &global.frames[0].objects;
        assert_eq!(objs.len(), 1, "{objs:?}");
        assert_eq!(objs[0].support, vec![0, 1]);
        assert_eq!((stats.input_objects, stats.rejected()), (2, 0));
    }

    #[test]
    fn errors_name_what_is_wrong() {
        let e = LocalFile::from_json(r#"{"frames":[{"frame":-1}]}"#).unwrap_err();
        assert!(e.to_string().contains("line 1"), "{e}");
        let e =
            LocalFile::from_json(r#"{"frames":[{"frame":0,"vehicles":[{"id":1}]}]}"#).unwrap_err();
        assert!(e.to_string().contains("missing field `pose`"), "{e}");
        let many: Vec<String> = (0..MAX_VEHICLES_PER_FRAME + 1)
            .map(|i| format!(r#"{{"id":{i},"pose":{{"x":0,"y":0,"z":0,"yaw":0}}}}"#))
            .collect();
        let text = format!(
            r#"{{"frames":[{{"frame":0,"vehicles":[{}]}}]}}"#,
            many.join(",")
        );
        let e = LocalFile::from_json(&text).unwrap_err().to_string();
        assert!(e.contains("frames[0]: vehicles has 1025 entries"), "{e}");
    }
}
