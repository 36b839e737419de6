//! `velodyne/*.bin`: a flat little-endian array of float32 `x, y, z, intensity` per point,
//! LiDAR frame (x forward, y left, z up, metres), no header.

use crate::KittiError;
use std::path::Path;

/// Decodes a `.bin` buffer into `out` (cleared first; reuses its capacity).
pub fn parse_velodyne(
    bytes: &[u8],
    origin: &str,
    out: &mut Vec<[f32; 4]>,
) -> Result<(), KittiError> {
    if !bytes.len().is_multiple_of(16) {
        return Err(KittiError::VelodyneLength {
            origin: origin.to_string(),
            len: bytes.len(),
        });
    }
    out.clear();
    out.reserve(bytes.len() / 16);
    for chunk in bytes.chunks_exact(16) {
        let f = |i: usize| f32::from_le_bytes([chunk[i], chunk[i + 1], chunk[i + 2], chunk[i + 3]]);
        out.push([f(0), f(4), f(8), f(12)]);
    }
    Ok(())
}

/// Reads a `.bin` file into `out` (cleared first).
pub fn read_velodyne_into(path: &Path, out: &mut Vec<[f32; 4]>) -> Result<(), KittiError> {
    let bytes = std::fs::read(path).map_err(|e| KittiError::io(path, e))?;
    parse_velodyne(&bytes, &path.display().to_string(), out)
}

/// Reads a `.bin` file.
pub fn read_velodyne(path: &Path) -> Result<Vec<[f32; 4]>, KittiError> {
    let mut v = Vec::new();
    read_velodyne_into(path, &mut v)?;
    Ok(v)
}

/// Encodes points as a `.bin` buffer.
pub fn velodyne_bytes(points: &[[f32; 4]]) -> Vec<u8> {
    let mut b = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in p {
            b.extend_from_slice(&v.to_le_bytes());
        }
    }
    b
}

/// Writes a `.bin` file.
pub fn write_velodyne(path: &Path, points: &[[f32; 4]]) -> Result<(), KittiError> {
    std::fs::write(path, velodyne_bytes(points)).map_err(|e| KittiError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_round_trip_and_length_check() {
        let pts = vec![[1.0, -2.5, 0.25, 0.9], [f32::MAX, 0.0, -0.0, 1e-7]];
        let b = velodyne_bytes(&pts);
        assert_eq!(b.len(), 32);
        let mut back = Vec::new();
        parse_velodyne(&b, "x", &mut back).unwrap();
        assert_eq!(back, pts);
        let e = parse_velodyne(&b[..31], "v.bin", &mut back)
            .unwrap_err()
            .to_string();
        assert!(e.contains("v.bin") && e.contains("31 bytes"), "{e}");
    }
}
