//! Ground-truth sampling (SECOND's `gt_sampling`): the labelled objects of rare, long bodies
//! and their points are collected once from the training set, and each training sample gets a
//! few of them pasted in at the place (relative to the sensor) where they were seen, so their
//! point pattern stays that of a real scan. A pasted object replaces the sample's points in its
//! box and never overlaps a box already there. Seeded: the same (seed, epoch, sample) pastes
//! the same objects.

use crate::config::AugmentConfig;
use crate::dataset::{DatasetError, Sample};
use glam::Vec3;
use invs_geometry::{Box3d, bev_iou};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Points closer than this to a box's faces count as the object's (and are cut from a sample
/// the box is pasted into).
const BOX_MARGIN_M: f32 = 0.15;
/// Draws per pasted object: a draw that would overlap is retried this many times.
const TRIES_PER_OBJECT: usize = 4;

/// One object of the bank: its box and its points, in the frame of the sensor that saw it.
/// (It is never pasted back into its own sample: its box is there, and overlaps are skipped.)
#[derive(Debug, Clone)]
struct Entry {
    bbox: Box3d,
    points: Vec<[f32; 4]>,
}

/// The objects that can be pasted.
#[derive(Debug, Default, Clone)]
pub struct ObjectBank {
    entries: Vec<Entry>,
    per_sample: u32,
}

impl ObjectBank {
    /// Collects, from `samples`, every box at least `cfg.paste_min_length_m` long with at least
    /// `cfg.paste_min_points` points. Empty (and pasting nothing) when `cfg.paste_objects` is 0.
    ///
    /// Entries are kept in the frame of a network at `network_height_m` ([`crate::frame`]),
    /// the frame the samples they are pasted into are moved to.
    pub fn build<'a>(
        samples: impl IntoIterator<Item = &'a Sample>,
        cfg: &AugmentConfig,
        network_height_m: f32,
    ) -> Result<Self, DatasetError> {
        let mut bank = Self {
            entries: Vec::new(),
            per_sample: cfg.paste_objects,
        };
        if cfg.paste_objects == 0 {
            return Ok(bank);
        }
        let mut buf = Vec::new();
        for s in samples {
            if !s.boxes.iter().any(|b| b.size_m.x >= cfg.paste_min_length_m) {
                continue;
            }
            s.points_into(&mut buf)?;
            let dz = crate::frame::z_shift_m(s.sensor_height_m, network_height_m);
            crate::frame::shift_points(&mut buf, dz);
            let mut long: Vec<Box3d> = s
                .boxes
                .iter()
                .filter(|b| b.size_m.x >= cfg.paste_min_length_m)
                .copied()
                .collect();
            crate::frame::shift_boxes(&mut long, dz);
            for b in long {
                let points: Vec<[f32; 4]> = buf
                    .iter()
                    .filter(|p| b.contains_point(Vec3::new(p[0], p[1], p[2]), BOX_MARGIN_M))
                    .copied()
                    .collect();
                if points.len() >= cfg.paste_min_points as usize {
                    bank.entries.push(Entry { bbox: b, points });
                }
            }
        }
        Ok(bank)
    }

    /// Objects in the bank.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Pastes up to `per_sample` objects into (`points`, `boxes`) of one sample, drawn for
    /// (`seed`, `epoch`, `id`). Returns how many were pasted.
    pub fn paste(
        &self,
        seed: u64,
        epoch: u32,
        id: u64,
        points: &mut Vec<[f32; 4]>,
        boxes: &mut Vec<Box3d>,
    ) -> u32 {
        if self.entries.is_empty() || self.per_sample == 0 {
            return 0;
        }
        let mut rng = ChaCha8Rng::seed_from_u64(
            seed.rotate_left(17)
                ^ (epoch as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)
                ^ id.wrapping_mul(0x9E37_79B9_7F4A_7C15),
        );
        let mut pasted = 0;
        for _ in 0..self.per_sample as usize * TRIES_PER_OBJECT {
            if pasted == self.per_sample {
                break;
            }
            let e = &self.entries[rng.random_range(0..self.entries.len())];
            if boxes.iter().any(|b| overlaps(b, &e.bbox)) {
                continue;
            }
            points.retain(|p| {
                !e.bbox
                    .contains_point(Vec3::new(p[0], p[1], p[2]), BOX_MARGIN_M)
            });
            points.extend_from_slice(&e.points);
            boxes.push(e.bbox);
            pasted += 1;
        }
        pasted
    }
}

/// Whether two boxes touch in BEV (their footprints grown by the margin overlap).
fn overlaps(a: &Box3d, b: &Box3d) -> bool {
    let grow = |x: &Box3d| Box3d {
        size_m: x.size_m + Vec3::splat(2.0 * BOX_MARGIN_M),
        ..*x
    };
    bev_iou(&grow(a), &grow(b)) > 0.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::PointSource;

    fn truck(x: f32, y: f32) -> Box3d {
        Box3d::new(Vec3::new(x, y, -0.9), Vec3::new(7.6, 2.45, 3.3), 0.0)
    }

    fn sample(boxes: Vec<Box3d>) -> Sample {
        // 40 points on each box, plus ground points.
        let mut pts = Vec::new();
        for b in &boxes {
            for i in 0..40 {
                let t = i as f32 / 40.0 - 0.5;
                pts.push([
                    b.center_m.x + t * b.size_m.x,
                    b.center_m.y,
                    b.center_m.z,
                    0.5,
                ]);
            }
        }
        // Ground below the boxes' margin: not part of any object.
        for i in 0..100 {
            pts.push([i as f32 * 0.5, 0.0, -3.0, 0.1]);
        }
        Sample {
            id: "s".into(),
            frame: 0,
            points: PointSource::Memory(pts),
            sensor_height_m: crate::frame::DEFAULT_SENSOR_HEIGHT_M,
            boxes,
            ignore: Vec::new(),
        }
    }

    fn cfg(n: u32) -> AugmentConfig {
        AugmentConfig {
            paste_objects: n,
            paste_min_length_m: 6.0,
            paste_min_points: 20,
            ..AugmentConfig::default()
        }
    }

    #[test]
    fn bank_holds_long_bodies_with_their_points_only() {
        let car = Box3d::new(Vec3::new(20.0, 5.0, -1.0), Vec3::new(4.6, 1.85, 1.45), 0.0);
        let samples = vec![sample(vec![truck(15.0, 0.0), car]), sample(vec![car])];
        let bank = ObjectBank::build(&samples, &cfg(2), 2.5).unwrap();
        assert_eq!(bank.len(), 1);
        assert_eq!(bank.entries[0].points.len(), 40);
        assert!(
            ObjectBank::build(&samples, &cfg(0), 2.5)
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn pasting_is_seeded_skips_overlaps_and_replaces_points_in_the_box() {
        let mut empty = sample(vec![]);
        // Clutter where either truck would land: it must give way to the pasted points.
        if let PointSource::Memory(p) = &mut empty.points {
            p.extend((0..10).map(|i| [13.0 + 0.3 * i as f32, 0.2, -2.4, 0.1]));
            p.extend((0..10).map(|i| [28.0 + 0.3 * i as f32, 10.2, -2.4, 0.1]));
        }
        let samples = vec![
            sample(vec![truck(15.0, 0.0)]),
            sample(vec![truck(30.0, 10.0)]),
            empty,
        ];
        let bank = ObjectBank::build(&samples, &cfg(2), 2.5).unwrap();
        assert_eq!(bank.len(), 2);
        let run = |seed: u64| {
            let mut pts = Vec::new();
            samples[2].points_into(&mut pts).unwrap();
            let mut boxes = Vec::new();
            let n = bank.paste(seed, 0, 2, &mut pts, &mut boxes);
            (n, pts, boxes)
        };
        let (n, pts, boxes) = run(1);
        assert_eq!((n, boxes.clone()), (run(1).0, run(1).2));
        assert!(n >= 1 && n as usize == boxes.len());
        // The clutter under a pasted truck is gone; its own 40 points are there.
        for b in &boxes {
            let inside = pts
                .iter()
                .filter(|p| b.contains_point(Vec3::new(p[0], p[1], p[2]), BOX_MARGIN_M))
                .count();
            assert_eq!(inside, 40);
        }
        // Sample 0 only gets the other truck: its own overlaps its box.
        let mut pts = Vec::new();
        let mut boxes = vec![truck(15.0, 0.0)];
        for id in 0..20 {
            let mut b = boxes.clone();
            bank.paste(3, 1, id, &mut pts, &mut b);
            assert!(b.len() <= 2);
            if b.len() == 2 {
                assert_eq!(b[1], truck(30.0, 10.0));
            }
        }
        boxes.push(truck(30.0, 10.5));
        let mut b = boxes.clone();
        assert_eq!(
            bank.paste(3, 1, 7, &mut pts, &mut b),
            0,
            "overlaps are skipped"
        );
    }
}
