//! One frame for every sensor: the ground-aligned frame the network sees.
//!
//! A cloud comes in its sensor's frame (x forward, y left, z up, origin at the sensor), from a
//! sensor mounted some height above the road: the simulator's `lidar.mount_height_m` (2.5 m
//! for the fleet), KITTI's Velodyne at 1.73 m. A network trained on one height would see the
//! road, and every object, at the wrong z on another, and FL would have to learn a height
//! offset. So every source declares its sensor's height, every network records the height of
//! the frame it was trained in (its weights file's `sensor_height_m`), and the points and boxes
//! are moved by `source − network` metres in z on the way in (and the boxes back on the way
//! out). In that frame the road lies at `z = −network height` whatever the sensor: it is the
//! ground-aligned frame (z above the road) shifted by one constant per network, which keeps the
//! weights trained before the frame was recorded exact (they saw the road at −2.5 m).
//!
//! When source and network agree the shift is exactly 0 and nothing is touched, so the
//! same-domain pipeline's bytes are unchanged.

use invs_geometry::{Box3d, Detection};

/// Height of the frame that weights files without a `sensor_height_m` entry were trained in:
/// every such file was trained on the simulator's default mount (2.5 m, CARLA's).
pub const DEFAULT_SENSOR_HEIGHT_M: f32 = 2.5;

/// The weights-file metadata key holding the network's frame height (metres, decimal text).
pub const META_SENSOR_HEIGHT: &str = "sensor_height_m";

/// Metres to add to z to move points from a sensor at `source_height_m` into the frame of a
/// network trained at `network_height_m`.
pub fn z_shift_m(source_height_m: f32, network_height_m: f32) -> f32 {
    source_height_m - network_height_m
}

/// Adds `dz_m` to every point's z (nothing when it is 0).
pub fn shift_points(points: &mut [[f32; 4]], dz_m: f32) {
    if dz_m != 0.0 {
        for p in points {
            p[2] += dz_m;
        }
    }
}

/// Adds `dz_m` to every box centre's z (nothing when it is 0).
pub fn shift_boxes(boxes: &mut [Box3d], dz_m: f32) {
    if dz_m != 0.0 {
        for b in boxes {
            b.center_m.z += dz_m;
        }
    }
}

/// Adds `dz_m` to every detection's centre z (nothing when it is 0).
pub fn shift_detections(dets: &mut [Detection], dz_m: f32) {
    if dz_m != 0.0 {
        for d in dets {
            d.bbox.center_m.z += dz_m;
        }
    }
}

/// A sensor height read from outside (a flag, a file): finite and within 0–20 m.
pub fn check_sensor_height_m(h: f64) -> Result<f32, String> {
    if h.is_finite() && (0.0..=20.0).contains(&h) {
        Ok(h as f32)
    } else {
        Err(format!(
            "sensor height {h} m is not a height above the road (0 to 20 m)"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn the_road_lands_at_the_networks_height_whatever_the_sensor() {
        // A road point under a 2.5 m sensor seen by a network trained at 1.73 m.
        let mut p = [[10.0, 0.0, -2.5, 0.3]];
        shift_points(&mut p, z_shift_m(2.5, 1.73));
        assert!((p[0][2] + 1.73).abs() < 1e-6, "{}", p[0][2]);
        // And a box's centre moves with it, and back.
        let mut b = [Box3d::new(
            Vec3::new(10.0, 0.0, -1.8),
            Vec3::new(4.0, 1.6, 1.4),
            0.0,
        )];
        shift_boxes(&mut b, z_shift_m(2.5, 1.73));
        assert!((b[0].center_m.z - (-1.8 + 0.77)).abs() < 1e-6);
        shift_boxes(&mut b, z_shift_m(1.73, 2.5));
        assert!((b[0].center_m.z + 1.8).abs() < 1e-6);
    }

    #[test]
    fn an_equal_height_moves_nothing_bit_for_bit() {
        let orig = [[1.0e-7_f32, -3.0, -2.4999998, 0.5]];
        let mut p = orig;
        shift_points(&mut p, z_shift_m(2.5, 2.5));
        assert_eq!(
            p.map(|q| q.map(f32::to_bits)),
            orig.map(|q| q.map(f32::to_bits))
        );
    }

    #[test]
    fn heights_from_outside_are_checked() {
        assert_eq!(check_sensor_height_m(1.73), Ok(1.73));
        assert!(check_sensor_height_m(f64::NAN).is_err());
        assert!(check_sensor_height_m(-1.0).is_err());
        assert!(check_sensor_height_m(25.0).is_err());
    }
}
