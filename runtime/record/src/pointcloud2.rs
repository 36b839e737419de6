//! Real LiDAR in: `sensor_msgs/msg/PointCloud2` messages read back from a ROS 2 bag (a rosbag2
//! folder `R/` with `metadata.yaml` and `R_0.mcap`, or a plain `.mcap` file; message encoding
//! `cdr`) and turned into the runtime's points (`[x, y, z, intensity]` f32).
//!
//! Layouts: `x`, `y`, `z` FLOAT32 or FLOAT64 at any offset inside any `point_step` (padding
//! and other fields are skipped), `intensity` of any numeric type or missing (then 0);
//! organised clouds (height > 1, `row_step` past the row's points) are read row by row; points
//! with a non-finite coordinate (a non-dense cloud's invalid returns) are dropped. Big-endian
//! data, a missing or non-float coordinate, and fields outside the point are refused with an
//! error that names the field.

use crate::cdr::{CdrError, CdrReader};
use invs_msgs::Point;
use std::path::{Path, PathBuf};

/// The ROS 2 type name the bag's channel must carry.
pub const POINT_CLOUD2_TYPE: &str = "sensor_msgs/msg/PointCloud2";

/// `sensor_msgs/PointField` datatypes.
pub mod datatype {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;
}

/// Bytes of one element of `datatype`, or None for an unknown one.
fn datatype_size(d: u8) -> Option<usize> {
    use datatype::*;
    match d {
        INT8 | UINT8 => Some(1),
        INT16 | UINT16 => Some(2),
        INT32 | UINT32 | FLOAT32 => Some(4),
        FLOAT64 => Some(8),
        _ => None,
    }
}

fn datatype_name(d: u8) -> String {
    use datatype::*;
    match d {
        INT8 => "INT8".into(),
        UINT8 => "UINT8".into(),
        INT16 => "INT16".into(),
        UINT16 => "UINT16".into(),
        INT32 => "INT32".into(),
        UINT32 => "UINT32".into(),
        FLOAT32 => "FLOAT32".into(),
        FLOAT64 => "FLOAT64".into(),
        other => format!("unknown datatype {other}"),
    }
}

/// One `sensor_msgs/PointField`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

/// A decoded `sensor_msgs/msg/PointCloud2` (its `data` borrowed from the message).
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud2<'a> {
    pub stamp_sec: i32,
    pub stamp_nanosec: u32,
    pub frame_id: &'a str,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: &'a [u8],
    pub is_dense: bool,
}

/// Why a cloud (or the bag holding it) could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CloudError {
    #[error("PointCloud2 CDR: {0}")]
    Cdr(#[from] CdrError),
    #[error(
        "the cloud has no `{0}` field (fields: {1}); x, y and z are needed (intensity is optional)"
    )]
    MissingField(&'static str, String),
    #[error("field `{name}` is {ty}: only FLOAT32 and FLOAT64 coordinates are read")]
    CoordinateType { name: String, ty: String },
    #[error("field `{name}` has {ty}, which has no known size")]
    UnknownType { name: String, ty: String },
    #[error("field `{name}` (offset {offset}, {size} bytes) ends past point_step {point_step}")]
    FieldOutsidePoint {
        name: String,
        offset: u32,
        size: usize,
        point_step: u32,
    },
    #[error(
        "the cloud is big-endian (is_bigendian = true): only little-endian point data are read"
    )]
    BigEndian,
    #[error(
        "the cloud's data are {len} bytes, less than its {height} rows × row_step {row_step} \
         (width {width} × point_step {point_step})"
    )]
    ShortData {
        len: usize,
        height: u32,
        width: u32,
        row_step: u32,
        point_step: u32,
    },
    #[error("cannot read {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a readable MCAP file: {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path}: no channel on topic {topic} (topics: {topics})")]
    NoTopic {
        path: PathBuf,
        topic: String,
        topics: String,
    },
    #[error(
        "{path}: topic {topic} carries {ty} (message encoding {encoding}), not \
         sensor_msgs/msg/PointCloud2 in cdr"
    )]
    NotPointCloud2 {
        path: PathBuf,
        topic: String,
        ty: String,
        encoding: String,
    },
    #[error("{path}: message {index} on {topic}: {source}")]
    Message {
        path: PathBuf,
        topic: String,
        index: usize,
        source: Box<CloudError>,
    },
}

/// Decodes one CDR-encoded PointCloud2 message.
pub fn decode(msg: &[u8]) -> Result<PointCloud2<'_>, CdrError> {
    let mut r = CdrReader::new(msg)?;
    let stamp_sec = r.i32("header.stamp.sec")?;
    let stamp_nanosec = r.u32("header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let n = r.seq_len("fields")?;
    // Each field takes at least 13 bytes: a corrupt count must not allocate gigabytes.
    let mut fields = Vec::with_capacity(n.min(r.remaining() / 13 + 1));
    for _ in 0..n {
        fields.push(PointField {
            name: r.string("fields[].name")?.to_string(),
            offset: r.u32("fields[].offset")?,
            datatype: r.u8("fields[].datatype")?,
            count: r.u32("fields[].count")?,
        });
    }
    let is_bigendian = r.bool("is_bigendian")?;
    let point_step = r.u32("point_step")?;
    let row_step = r.u32("row_step")?;
    let data = r.bytes("data")?;
    let is_dense = r.bool("is_dense")?;
    Ok(PointCloud2 {
        stamp_sec,
        stamp_nanosec,
        frame_id,
        height,
        width,
        fields,
        is_bigendian,
        point_step,
        row_step,
        data,
        is_dense,
    })
}

/// Where one scalar of a point is.
#[derive(Debug, Clone, Copy)]
struct Slot {
    offset: usize,
    datatype: u8,
}

impl Slot {
    /// The scalar of point `p` (little-endian; `slot` checked that it lies inside `p`).
    fn read(self, p: &[u8]) -> f64 {
        use datatype::*;
        let b = &p[self.offset..];
        let w4 = || [b[0], b[1], b[2], b[3]];
        match self.datatype {
            INT8 => b[0] as i8 as f64,
            UINT8 => b[0] as f64,
            INT16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            UINT16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            INT32 => i32::from_le_bytes(w4()) as f64,
            UINT32 => u32::from_le_bytes(w4()) as f64,
            FLOAT32 => f32::from_le_bytes(w4()) as f64,
            _ => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    }
}

impl PointCloud2<'_> {
    fn fields_list(&self) -> String {
        let names: Vec<String> = self
            .fields
            .iter()
            .map(|f| format!("{} {}", f.name, datatype_name(f.datatype)))
            .collect();
        if names.is_empty() {
            "none".into()
        } else {
            names.join(", ")
        }
    }

    fn slot(&self, name: &'static str, coordinate: bool) -> Result<Option<Slot>, CloudError> {
        let Some(f) = self.fields.iter().find(|f| f.name == name) else {
            return Ok(None);
        };
        let ty = datatype_name(f.datatype);
        let Some(size) = datatype_size(f.datatype) else {
            return Err(CloudError::UnknownType {
                name: f.name.clone(),
                ty,
            });
        };
        if coordinate && !matches!(f.datatype, datatype::FLOAT32 | datatype::FLOAT64) {
            return Err(CloudError::CoordinateType {
                name: f.name.clone(),
                ty,
            });
        }
        if f.offset as usize + size > self.point_step as usize {
            return Err(CloudError::FieldOutsidePoint {
                name: f.name.clone(),
                offset: f.offset,
                size,
                point_step: self.point_step,
            });
        }
        Ok(Some(Slot {
            offset: f.offset as usize,
            datatype: f.datatype,
        }))
    }

    /// The cloud's points into `out` (cleared first); returns how many were dropped for a
    /// non-finite coordinate.
    pub fn points_into(&self, out: &mut Vec<Point>) -> Result<usize, CloudError> {
        out.clear();
        if self.is_bigendian {
            return Err(CloudError::BigEndian);
        }
        let need = |name: &'static str| -> Result<Slot, CloudError> {
            self.slot(name, true)?
                .ok_or_else(|| CloudError::MissingField(name, self.fields_list()))
        };
        let (x, y, z) = (need("x")?, need("y")?, need("z")?);
        let intensity = self.slot("intensity", false)?;
        let (h, w, step) = (
            self.height as usize,
            self.width as usize,
            self.point_step as usize,
        );
        let row_step = self.row_step as usize;
        let short = || CloudError::ShortData {
            len: self.data.len(),
            height: self.height,
            width: self.width,
            row_step: self.row_step,
            point_step: self.point_step,
        };
        // The last row needs only its points, not the padding behind them.
        let row_bytes = w.checked_mul(step).ok_or_else(short)?;
        if h > 0 && w > 0 {
            let need_len = (h - 1)
                .checked_mul(row_step)
                .and_then(|v| v.checked_add(row_bytes))
                .ok_or_else(short)?;
            if row_step < row_bytes || self.data.len() < need_len {
                return Err(short());
            }
        }
        out.reserve(h * w);
        let mut dropped = 0;
        for r in 0..h {
            let row = &self.data[r * row_step..r * row_step + row_bytes];
            for p in row.chunks_exact(step) {
                let (px, py, pz) = (x.read(p) as f32, y.read(p) as f32, z.read(p) as f32);
                if !(px.is_finite() && py.is_finite() && pz.is_finite()) {
                    dropped += 1;
                    continue;
                }
                let i = intensity.map_or(0.0, |s| s.read(p) as f32);
                out.push(Point::new(px, py, pz, i));
            }
        }
        Ok(dropped)
    }
}

/// One cloud of a bag: when it was logged, its header stamp and frame, its points.
#[derive(Debug, Clone)]
pub struct BagCloud {
    pub log_time_ns: u64,
    /// `header.stamp` in ns (sec × 10⁹ + nanosec; negative seconds read as 0).
    pub stamp_ns: u64,
    pub frame_id: String,
    pub points: Vec<Point>,
    /// Points left out for a non-finite coordinate.
    pub dropped: usize,
}

/// The MCAP file of `path`: the file itself, or a rosbag2 folder's (its `.mcap` files, in name
/// order: `R_0.mcap`, `R_1.mcap`, …).
pub fn bag_files(path: &Path) -> Result<Vec<PathBuf>, CloudError> {
    if !path.is_dir() {
        return Ok(vec![path.to_path_buf()]);
    }
    let io = |source| CloudError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(io(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            "a rosbag2 folder with no .mcap file (only the MCAP storage is read)",
        )));
    }
    Ok(files)
}

/// Every PointCloud2 on `topic` of the bag at `path`, in log-time order.
pub fn read_bag_clouds(path: &Path, topic: &str) -> Result<Vec<BagCloud>, CloudError> {
    let mut clouds = Vec::new();
    let mut topics = std::collections::BTreeSet::new();
    let mut found = false;
    for file in bag_files(path)? {
        let buf = std::fs::read(&file).map_err(|source| CloudError::Io {
            path: file.clone(),
            source,
        })?;
        let mcap_err = |source| CloudError::Mcap {
            path: file.clone(),
            source,
        };
        for m in mcap::MessageStream::new(&buf).map_err(mcap_err)? {
            let m = m.map_err(mcap_err)?;
            if m.channel.topic != topic {
                topics.insert(m.channel.topic.clone());
                continue;
            }
            found = true;
            let ty = m.channel.schema.as_ref().map_or("no schema", |s| &s.name);
            if ty != POINT_CLOUD2_TYPE || m.channel.message_encoding != "cdr" {
                return Err(CloudError::NotPointCloud2 {
                    path: file.clone(),
                    topic: topic.to_string(),
                    ty: ty.to_string(),
                    encoding: m.channel.message_encoding.clone(),
                });
            }
            let index = clouds.len();
            let wrap = |e: CloudError| CloudError::Message {
                path: file.clone(),
                topic: topic.to_string(),
                index,
                source: Box::new(e),
            };
            let pc = decode(&m.data).map_err(|e| wrap(e.into()))?;
            let mut points = Vec::new();
            let dropped = pc.points_into(&mut points).map_err(wrap)?;
            clouds.push(BagCloud {
                log_time_ns: m.log_time,
                stamp_ns: (pc.stamp_sec.max(0) as u64) * 1_000_000_000 + pc.stamp_nanosec as u64,
                frame_id: pc.frame_id.to_string(),
                points,
                dropped,
            });
        }
    }
    if !found {
        return Err(CloudError::NoTopic {
            path: path.to_path_buf(),
            topic: topic.to_string(),
            topics: if topics.is_empty() {
                "none".into()
            } else {
                topics.into_iter().collect::<Vec<_>>().join(", ")
            },
        });
    }
    clouds.sort_by_key(|c| c.log_time_ns);
    Ok(clouds)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cdr::CdrWriter;

    /// A PointCloud2 with `fields` (name, offset, datatype), `point_step`, and `data`.
    fn cloud(
        w: &mut CdrWriter,
        fields: &[(&str, u32, u8)],
        (height, width, point_step, row_step): (u32, u32, u32, u32),
        bigendian: bool,
        data: &[u8],
    ) {
        w.begin().i32(12).u32(34).string("velodyne");
        w.u32(height).u32(width).seq_len(fields.len());
        for (name, offset, ty) in fields {
            w.string(name).u32(*offset).u8(*ty).u32(1);
        }
        w.bool(bigendian)
            .u32(point_step)
            .u32(row_step)
            .bytes(data)
            .bool(true);
    }

    const XYZI: [(&str, u32, u8); 4] = [
        ("x", 0, datatype::FLOAT32),
        ("y", 4, datatype::FLOAT32),
        ("z", 8, datatype::FLOAT32),
        ("intensity", 12, datatype::FLOAT32),
    ];

    fn f32s(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn the_writer_s_layout_decodes_to_its_points() {
        let data = f32s(&[1.0, 2.0, 3.0, 0.5, -4.0, 5.5, -1.5, 0.25]);
        let mut w = CdrWriter::new();
        cloud(&mut w, &XYZI, (1, 2, 16, 32), false, &data);
        let pc = decode(w.as_bytes()).unwrap();
        assert_eq!((pc.stamp_sec, pc.stamp_nanosec), (12, 34));
        assert_eq!(pc.frame_id, "velodyne");
        assert_eq!((pc.height, pc.width, pc.point_step), (1, 2, 16));
        assert_eq!(pc.fields.len(), 4);
        assert_eq!(pc.fields[3].name, "intensity");
        assert!(pc.is_dense && !pc.is_bigendian);
        let mut pts = Vec::new();
        assert_eq!(pc.points_into(&mut pts).unwrap(), 0);
        assert_eq!(
            pts,
            vec![
                Point::new(1.0, 2.0, 3.0, 0.5),
                Point::new(-4.0, 5.5, -1.5, 0.25)
            ]
        );
    }

    #[test]
    fn float64_fields_other_offsets_and_padding_are_read() {
        // point_step 40: uint16 ring at 0, f64 z at 8, f64 x at 16, f64 y at 24, u8 intensity
        // at 32, 7 bytes of padding; no field at 2..8.
        let fields = [
            ("ring", 0, datatype::UINT16),
            ("z", 8, datatype::FLOAT64),
            ("x", 16, datatype::FLOAT64),
            ("y", 24, datatype::FLOAT64),
            ("intensity", 32, datatype::UINT8),
        ];
        let mut data = Vec::new();
        for (x, y, z, i) in [(1.25f64, -2.5f64, 0.125f64, 200u8), (10.0, 20.0, -1.0, 3)] {
            let mut p = [0u8; 40];
            p[0..2].copy_from_slice(&7u16.to_le_bytes());
            p[8..16].copy_from_slice(&z.to_le_bytes());
            p[16..24].copy_from_slice(&x.to_le_bytes());
            p[24..32].copy_from_slice(&y.to_le_bytes());
            p[32] = i;
            data.extend_from_slice(&p);
        }
        let mut w = CdrWriter::new();
        cloud(&mut w, &fields, (1, 2, 40, 80), false, &data);
        let mut pts = Vec::new();
        decode(w.as_bytes()).unwrap().points_into(&mut pts).unwrap();
        assert_eq!(
            pts,
            vec![
                Point::new(1.25, -2.5, 0.125, 200.0),
                Point::new(10.0, 20.0, -1.0, 3.0)
            ]
        );
    }

    #[test]
    fn organised_clouds_skip_row_padding_and_invalid_points() {
        // 2 rows × 1 point, row_step 20 (4 bytes of padding after each row's point); the second
        // point is a NaN return; no intensity field → 0.
        let fields = &XYZI[..3];
        let mut data = f32s(&[1.0, 2.0, 3.0]);
        data.extend_from_slice(&[0xAA; 8]);
        data.extend(f32s(&[f32::NAN, 0.0, 0.0]));
        let mut w = CdrWriter::new();
        cloud(&mut w, fields, (2, 1, 12, 20), false, &data);
        let mut pts = Vec::new();
        let dropped = decode(w.as_bytes()).unwrap().points_into(&mut pts).unwrap();
        assert_eq!(dropped, 1);
        assert_eq!(pts, vec![Point::new(1.0, 2.0, 3.0, 0.0)]);
    }

    fn refusal(fields: &[(&str, u32, u8)], step: u32, bigendian: bool, data: &[u8]) -> String {
        let mut w = CdrWriter::new();
        let n = data.len() as u32 / step.max(1);
        cloud(&mut w, fields, (1, n, step, n * step), bigendian, data);
        let mut pts = Vec::new();
        decode(w.as_bytes())
            .unwrap()
            .points_into(&mut pts)
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn unreadable_layouts_are_refused_naming_the_field() {
        let data = f32s(&[1.0, 2.0, 3.0, 0.5]);
        let e = refusal(&[XYZI[0], XYZI[1], XYZI[3]], 16, false, &data);
        assert!(e.contains("no `z` field"), "{e}");
        assert!(e.contains("x FLOAT32, y FLOAT32, intensity FLOAT32"), "{e}");
        let e = refusal(
            &[XYZI[0], XYZI[1], ("z", 8, datatype::INT32), XYZI[3]],
            16,
            false,
            &data,
        );
        assert!(e.contains("`z` is INT32"), "{e}");
        let e = refusal(&XYZI, 16, true, &data);
        assert!(e.contains("big-endian"), "{e}");
        let e = refusal(
            &[XYZI[0], XYZI[1], ("z", 12, datatype::FLOAT64)],
            16,
            false,
            &data,
        );
        assert!(
            e.contains("`z` (offset 12, 8 bytes) ends past point_step 16"),
            "{e}"
        );
        let e = refusal(
            &[XYZI[0], XYZI[1], XYZI[2], ("intensity", 12, 9)],
            16,
            false,
            &data,
        );
        assert!(e.contains("`intensity` has unknown datatype 9"), "{e}");
        // Fewer bytes than width × point_step.
        let mut w = CdrWriter::new();
        cloud(&mut w, &XYZI, (1, 2, 16, 32), false, &data);
        let e = decode(w.as_bytes())
            .unwrap()
            .points_into(&mut Vec::new())
            .unwrap_err()
            .to_string();
        assert!(e.contains("data are 16 bytes"), "{e}");
    }

    #[test]
    fn a_truncated_message_is_a_cdr_error() {
        let data = f32s(&[1.0, 2.0, 3.0, 0.5]);
        let mut w = CdrWriter::new();
        cloud(&mut w, &XYZI, (1, 1, 16, 16), false, &data);
        let b = w.as_bytes();
        let e = decode(&b[..b.len() - 6]).unwrap_err();
        assert!(matches!(e, CdrError::Truncated { what: "data", .. }), "{e}");
    }
}
