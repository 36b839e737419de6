//! `label_2/*.txt`: one object per line,
//! `type truncated occluded alpha x1 y1 x2 y2 h w l x y z rotation_y [score]`.
//!
//! Locations are the bottom centre of the box in the rectified camera frame (x right, y down,
//! z forward); `rotation_y` turns the length axis to (cos ry, 0, −sin ry). Detections carry the
//! 16th column, the score. Every type is parsed (`DontCare`, `Pedestrian`, …); callers that only
//! want cars check [`KittiLabel::is_car`].

use crate::KittiError;
use std::fmt::Write as _;
use std::path::Path;

/// One KITTI label (or detection) line, with the devkit's field order and units.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiLabel {
    /// Object type (`Car`, `Van`, `DontCare`, …), case kept as written.
    pub kind: String,
    /// Fraction of the object outside the image, 0 ..= 1 (−1 for DontCare).
    pub truncated: f32,
    /// 0 fully visible, 1 partly occluded, 2 largely occluded, 3 unknown (−1 for DontCare).
    pub occluded: i32,
    /// Observation angle (rad), `ry − atan2(x, z)`.
    pub alpha_rad: f32,
    /// 2D box in image_2 pixels: left, top, right, bottom.
    pub bbox_px: [f32; 4],
    /// Height, width, length (m) — KITTI's order.
    pub dimensions_hwl_m: [f32; 3],
    /// Bottom centre in the rectified camera frame (m).
    pub location_cam_m: [f32; 3],
    /// Rotation about the camera's y axis (rad).
    pub rotation_y_rad: f32,
    /// Detection confidence (16th column); `None` for ground truth.
    pub score: Option<f32>,
}

impl KittiLabel {
    /// `true` for the `Car` class (exact, as the devkit compares class names).
    pub fn is_car(&self) -> bool {
        self.kind == "Car"
    }

    /// The line as written to a label file, without a newline. Floats are written in their
    /// shortest exact form so that parsing gives back the same `f32` values.
    pub fn to_line(&self) -> String {
        let mut s = String::with_capacity(120);
        self.write_line(&mut s);
        s
    }

    /// Appends [`KittiLabel::to_line`] to `out`.
    pub fn write_line(&self, out: &mut String) {
        let [x1, y1, x2, y2] = self.bbox_px;
        let [h, w, l] = self.dimensions_hwl_m;
        let [x, y, z] = self.location_cam_m;
        // Writing to a String cannot fail.
        let _ = write!(
            out,
            "{} {} {} {} {} {} {} {} {} {} {} {} {} {} {}",
            self.kind,
            self.truncated,
            self.occluded,
            self.alpha_rad,
            x1,
            y1,
            x2,
            y2,
            h,
            w,
            l,
            x,
            y,
            z,
            self.rotation_y_rad
        );
        if let Some(score) = self.score {
            let _ = write!(out, " {score}");
        }
    }
}

impl std::fmt::Display for KittiLabel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.to_line())
    }
}

const FIELD_NAMES: [&str; 16] = [
    "type",
    "truncated",
    "occluded",
    "alpha",
    "bbox left",
    "bbox top",
    "bbox right",
    "bbox bottom",
    "height",
    "width",
    "length",
    "location x",
    "location y",
    "location z",
    "rotation_y",
    "score",
];

/// Parses one line (15 columns for truth, 16 with a score). The error message names the column.
pub fn parse_label_line(line: &str) -> Result<KittiLabel, String> {
    let cols: Vec<&str> = line.split_whitespace().collect();
    if cols.len() != 15 && cols.len() != 16 {
        return Err(format!(
            "expected 15 columns (16 with a score), found {}",
            cols.len()
        ));
    }
    let num = |i: usize| -> Result<f32, String> {
        let v: f32 = cols[i].parse().map_err(|_| {
            format!(
                "column {} ({}): '{}' is not a number",
                i + 1,
                FIELD_NAMES[i],
                cols[i]
            )
        })?;
        if !v.is_finite() {
            return Err(format!(
                "column {} ({}): '{}' is not finite",
                i + 1,
                FIELD_NAMES[i],
                cols[i]
            ));
        }
        Ok(v)
    };
    // The devkit writes `occluded` as an integer; some tools write "1.00", accept that too.
    let occ = num(2)?;
    if occ.fract() != 0.0 {
        return Err(format!(
            "column 3 (occluded): '{}' is not an integer",
            cols[2]
        ));
    }
    Ok(KittiLabel {
        kind: cols[0].to_string(),
        truncated: num(1)?,
        occluded: occ as i32,
        alpha_rad: num(3)?,
        bbox_px: [num(4)?, num(5)?, num(6)?, num(7)?],
        dimensions_hwl_m: [num(8)?, num(9)?, num(10)?],
        location_cam_m: [num(11)?, num(12)?, num(13)?],
        rotation_y_rad: num(14)?,
        score: if cols.len() == 16 {
            Some(num(15)?)
        } else {
            None
        },
    })
}

/// Parses a whole label file's text; blank lines are skipped. `origin` (usually the path) is
/// used in error messages as `origin:line: message`.
pub fn parse_labels(text: &str, origin: &str) -> Result<Vec<KittiLabel>, KittiError> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let label = parse_label_line(line).map_err(|message| KittiError::Parse {
            origin: origin.to_string(),
            line: i + 1,
            message,
        })?;
        out.push(label);
    }
    Ok(out)
}

/// Reads and parses a label file.
pub fn read_labels(path: &Path) -> Result<Vec<KittiLabel>, KittiError> {
    let text = std::fs::read_to_string(path).map_err(|e| KittiError::io(path, e))?;
    parse_labels(&text, &path.display().to_string())
}

/// The text of a label file: one line per label, each ending in a newline.
pub fn format_labels(labels: &[KittiLabel]) -> String {
    let mut s = String::with_capacity(labels.len() * 120);
    for l in labels {
        l.write_line(&mut s);
        s.push('\n');
    }
    s
}

/// Writes a label file (an empty file for no labels, as KITTI tools expect).
pub fn write_labels(path: &Path, labels: &[KittiLabel]) -> Result<(), KittiError> {
    std::fs::write(path, format_labels(labels)).map_err(|e| KittiError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    const REAL: &str = "Car 0.00 1 2.04 334.85 178.94 624.50 372.04 1.57 1.50 3.68 -1.17 1.65 7.86 1.90\n\
DontCare -1 -1 -10 800.38 163.67 825.45 184.07 -1 -1 -1 -1000 -1000 -1000 -10\n";

    #[test]
    fn parses_truth_and_dontcare() {
        let l = parse_labels(REAL, "x").unwrap();
        assert_eq!(l.len(), 2);
        assert!(l[0].is_car());
        assert_eq!(l[0].occluded, 1);
        assert_eq!(l[0].dimensions_hwl_m, [1.57, 1.50, 3.68]);
        assert_eq!(l[0].location_cam_m, [-1.17, 1.65, 7.86]);
        assert_eq!(l[0].rotation_y_rad, 1.90);
        assert_eq!(l[0].score, None);
        assert!(!l[1].is_car());
        assert_eq!(l[1].occluded, -1);
    }

    #[test]
    fn format_parse_round_trip_is_exact() {
        let mut l = parse_labels(REAL, "x").unwrap();
        l[0].score = Some(0.123_456_7);
        l[0].alpha_rad = std::f32::consts::PI / 3.0;
        let text = format_labels(&l);
        let back = parse_labels(&text, "y").unwrap();
        assert_eq!(back, l);
    }

    #[test]
    fn errors_name_origin_line_and_column() {
        let text = "Car 0 0 0 1 2 3 4 1.5 1.6 3.9 1 2 10 0.1\n\nCar 0 0 0 1 2 3 4 1.5 abc 3.9 1 2 10 0.1\n";
        let e = parse_labels(text, "label_2/000001.txt")
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("label_2/000001.txt:3:"), "{e}");
        assert!(e.contains("column 10 (width)") && e.contains("abc"), "{e}");
        let e = parse_labels("Car 0 0 0 1 2 3\n", "f")
            .unwrap_err()
            .to_string();
        assert!(e.contains("f:1:") && e.contains("found 7"), "{e}");
        let e = parse_labels("Car 0 0 0 1 2 3 4 1 1 1 1 1 1 NaN\n", "f")
            .unwrap_err()
            .to_string();
        assert!(e.contains("not finite"), "{e}");
        let e = parse_labels("Car 0 0.5 0 1 2 3 4 1 1 1 1 1 1 0\n", "f")
            .unwrap_err()
            .to_string();
        assert!(e.contains("occluded"), "{e}");
    }
}
