//! **TEST DATA, NOT A DETECTOR.** A detector-noise model that perturbs the simulator's truth per
//! vehicle, so fusion and evaluation can be exercised before a learned detector exists. Nothing
//! in the runtime may use it as a default; it exists for tests, benchmarks and the offline
//! `fuse --sim` comparison.
//!
//! Per vehicle and frame (seeded from `(seed, frame, vehicle)`, so the result does not depend on
//! the order frames are processed in):
//! - an object with no point in the vehicle's own cloud is never detected; others are detected
//!   with a probability that falls with few points, low visibility and distance;
//! - a centre pulled towards the sensor (only the near faces are seen), growing with distance;
//! - centre noise σ = σ₀ + σ_d·d + σ_occ·(1 − v) per horizontal axis (half that in z), size noise
//!   and yaw noise that grow with occlusion, and an occasional heading flip by π;
//! - false positives (Poisson per frame) at random places in the detection region;
//! - scores that correlate with quality the way a detector's can: a logistic of the expected
//!   accuracy of the view (σ, visibility) plus score noise — by default nothing of the realised
//!   error, since classification confidence predicts localisation poorly (IoU-Net, Jiang et al.
//!   2018); false positives score low.

use glam::Vec3;
use invs_dataset::truth::VehicleFrameMeta;
use invs_geometry::{Box3d, Detection, wrap_angle_rad_f32};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, Poisson};

/// Parameters of the noise model (all lengths in metres).
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseModel {
    pub seed: u64,
    pub center_sigma_m: f32,
    pub center_sigma_per_m: f32,
    pub center_sigma_occluded_m: f32,
    /// A LiDAR sees the near faces of a car, so its box centre is pulled towards the sensor:
    /// bias = view_bias_m + view_bias_per_m · distance, along the line of sight. Views from
    /// different vehicles are biased in different directions.
    pub view_bias_m: f32,
    pub view_bias_per_m: f32,
    /// Relative size noise at full visibility, and added at zero visibility.
    pub size_sigma: f32,
    pub size_sigma_occluded: f32,
    pub yaw_sigma_rad: f32,
    pub yaw_sigma_occluded_rad: f32,
    /// Probability of a heading flipped by π (at zero visibility; a fifth of it when fully visible).
    pub flip_prob: f32,
    /// Points at which the detection probability reaches 1 − 1/e (before visibility/distance).
    pub points_scale: f32,
    /// Range at which the detection probability has fallen by half from distance alone.
    pub range_half_m: f32,
    pub false_positives_per_frame: f32,
    /// Score logit = bias + visibility_gain·v − sigma_gain·σ/0.3 m − error_gain·(realised
    /// error) + noise·N(0, 1).
    pub score_bias: f32,
    pub score_visibility_gain: f32,
    pub score_sigma_gain: f32,
    pub score_error_gain: f32,
    /// Standard deviation of the score logit noise.
    pub score_noise: f32,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            seed: 0x1C2A_2021,
            center_sigma_m: 0.06,
            center_sigma_per_m: 0.004,
            center_sigma_occluded_m: 0.35,
            view_bias_m: 0.1,
            view_bias_per_m: 0.003,
            size_sigma: 0.03,
            size_sigma_occluded: 0.08,
            yaw_sigma_rad: 0.02,
            yaw_sigma_occluded_rad: 0.12,
            flip_prob: 0.1,
            points_scale: 15.0,
            range_half_m: 150.0,
            false_positives_per_frame: 0.5,
            score_bias: 1.5,
            score_visibility_gain: 1.5,
            score_sigma_gain: 2.0,
            score_error_gain: 0.0,
            score_noise: 1.0,
        }
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl NoiseModel {
    /// Noisy detections, in the vehicle's frame, of the objects in `meta`. `region_x_m` and
    /// `region_y_m` bound where false positives appear (the vehicle's detection region).
    pub fn detect(
        &self,
        meta: &VehicleFrameMeta,
        region_x_m: [f32; 2],
        region_y_m: [f32; 2],
    ) -> Vec<Detection> {
        let mut rng = ChaCha8Rng::seed_from_u64(
            self.seed
                ^ (meta.frame as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
                ^ (meta.vehicle_index as u64 + 1).wrapping_mul(0xc2b2_ae3d_27d4_eb4f),
        );
        let unit = Normal::new(0.0f32, 1.0).expect("valid normal");
        let mut out = Vec::with_capacity(meta.objects.len() + 2);
        for o in &meta.objects {
            // Draw everything up front so one object's outcome does not shift the others' noise.
            let u_detect: f32 = rng.random();
            let n: [f32; 8] = std::array::from_fn(|_| unit.sample(&mut rng));
            let u_flip: f32 = rng.random();
            if o.points == 0 {
                continue;
            }
            let v = o.visibility.clamp(0.0, 1.0);
            let d = o.distance_m.max(0.0);
            let p_detect = (1.0 - (-(o.points as f32) / self.points_scale).exp())
                * (0.5 + 0.5 * v)
                * (1.0 / (1.0 + d / self.range_half_m));
            if u_detect >= p_detect {
                continue;
            }
            let occ = 1.0 - v;
            let sigma = self.center_sigma_m
                + self.center_sigma_per_m * d
                + self.center_sigma_occluded_m * occ;
            let t = o.vehicle_box;
            let los = glam::Vec2::new(t.center_m.x, t.center_m.y).normalize_or_zero();
            let bias = self.view_bias_m + self.view_bias_per_m * d;
            let dc = Vec3::new(
                n[0] * sigma - bias * los.x,
                n[1] * sigma - bias * los.y,
                0.5 * n[2] * sigma,
            );
            let s_sigma = self.size_sigma + self.size_sigma_occluded * occ;
            let scale = Vec3::new(
                (1.0 + n[3] * s_sigma).max(0.5),
                (1.0 + n[4] * s_sigma).max(0.5),
                (1.0 + n[5] * s_sigma).max(0.5),
            );
            let mut yaw =
                t.yaw_rad + n[6] * (self.yaw_sigma_rad + self.yaw_sigma_occluded_rad * occ);
            if u_flip < self.flip_prob * (0.2 + 0.8 * occ) {
                yaw += std::f32::consts::PI;
            }
            let bbox = Box3d::new(t.center_m + dc, t.size_m * scale, wrap_angle_rad_f32(yaw));
            // A detector knows how good its view was (points, visibility → σ), not its actual
            // error: the score follows the expected quality, plus a little of the realised error
            // and noise.
            let err = dc.length() / 0.5 + (scale - Vec3::ONE).abs().max_element() / 0.1;
            let logit = self.score_bias + self.score_visibility_gain * v
                - self.score_sigma_gain * sigma / 0.3
                - self.score_error_gain * err
                + self.score_noise * n[7];
            out.push(Detection::new(bbox, sigmoid(logit).clamp(0.01, 0.99)));
        }
        // False positives: car-sized boxes at the height of the truth objects.
        let z = meta
            .objects
            .first()
            .map_or(-1.7, |o| o.vehicle_box.center_m.z);
        let count = if self.false_positives_per_frame > 0.0 {
            Poisson::new(self.false_positives_per_frame as f64)
                .map(|p| p.sample(&mut rng) as usize)
                .unwrap_or(0)
        } else {
            0
        };
        for _ in 0..count {
            let x = rng.random_range(region_x_m[0]..region_x_m[1]);
            let y = rng.random_range(region_y_m[0]..region_y_m[1]);
            let size = Vec3::new(
                rng.random_range(3.8..5.0),
                rng.random_range(1.6..2.0),
                rng.random_range(1.4..1.8),
            );
            let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            let score = sigmoid(-1.5 + 0.7 * unit.sample(&mut rng)).clamp(0.01, 0.99);
            out.push(Detection::new(
                Box3d::new(Vec3::new(x, y, z), size, yaw),
                score,
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_dataset::truth::{ObjectView, VehicleKind, Viewers};
    use invs_geometry::{Pose, iou_3d};

    fn meta(frame: u32, vehicle: u32) -> VehicleFrameMeta {
        let objects = (0..30)
            .map(|i| {
                let x = 5.0 + i as f32 * 2.5;
                let vis = (i % 10) as f32 / 9.0;
                ObjectView {
                    id: i,
                    kind: VehicleKind::Sedan,
                    vehicle_box: Box3d::new(
                        Vec3::new(x, (i % 3) as f32 * 6.0 - 6.0, -1.7),
                        Vec3::new(4.5, 1.8, 1.6),
                        0.3,
                    ),
                    points: if i % 7 == 0 {
                        0
                    } else {
                        (400.0 * vis / (1.0 + x / 10.0)) as u32 + 1
                    },
                    points_unoccluded: 400,
                    distance_m: x,
                    visibility: vis,
                    seen_by: [vehicle].into_iter().collect::<Viewers>(),
                }
            })
            .collect();
        VehicleFrameMeta {
            frame,
            vehicle_index: vehicle,
            object_id: 100,
            world_from_vehicle: Pose::IDENTITY,
            reported_world_from_vehicle: Pose::IDENTITY,
            objects,
        }
    }

    #[test]
    fn seeded_and_order_independent() {
        let m = NoiseModel::default();
        let a = m.detect(&meta(3, 1), [0.0, 80.0], [-40.0, 40.0]);
        let _ = m.detect(&meta(4, 1), [0.0, 80.0], [-40.0, 40.0]);
        let b = m.detect(&meta(3, 1), [0.0, 80.0], [-40.0, 40.0]);
        assert_eq!(a, b);
        let c = m.detect(&meta(3, 2), [0.0, 80.0], [-40.0, 40.0]);
        assert_ne!(a, c);
    }

    #[test]
    fn misses_unseen_objects_and_scores_follow_quality() {
        let m = NoiseModel::default();
        let (mut good, mut bad) = (Vec::new(), Vec::new());
        let mut on_unseen = 0;
        for f in 0..200 {
            let mt = meta(f, 0);
            for d in m.detect(&mt, [0.0, 80.0], [-40.0, 40.0]) {
                let best = mt
                    .objects
                    .iter()
                    .map(|o| (iou_3d(&d.bbox, &o.vehicle_box), o.points))
                    .fold((0.0f32, 0u32), |a, b| if b.0 > a.0 { b } else { a });
                // Objects without points are never detected (only a random FP may land there).
                if best.0 > 0.5 && best.1 == 0 {
                    on_unseen += 1;
                }
                if best.0 > 0.7 {
                    good.push(d.score)
                } else {
                    bad.push(d.score)
                }
            }
        }
        assert!(
            on_unseen <= 3,
            "{on_unseen} detections of objects without points"
        );
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        assert!(
            good.len() > 100 && bad.len() > 50,
            "{} {}",
            good.len(),
            bad.len()
        );
        assert!(
            mean(&good) > mean(&bad) + 0.15,
            "{} vs {}",
            mean(&good),
            mean(&bad)
        );
    }
}
