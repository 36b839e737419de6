//! Turning detections into the paper's numbers: each scheme's map for vehicle k in k's frame
//! (own detections, or the fused global map brought back with k's pose), cropped to k's
//! detection region, against k's truth (DESIGN.md §8), then AP per vehicle, pooled ("all"),
//! and per bin.

use super::data::TestFrame;
use invs_eval::{Bin, IouKind, VehicleFrame, evaluate_bin};
use invs_fusion::{FusedMap, Fuser, Method};
use invs_geometry::{Box3d, Detection, Pose, bev_iou};
use serde::{Deserialize, Serialize};

/// The paper's overlap threshold.
pub const IOU: f32 = 0.7;
/// A fused box overlapping the evaluating vehicle's own body more than this is that vehicle
/// (seen by the others), not an object for it.
pub const EGO_IOU: f32 = 0.05;

/// A vehicle's detection region in its own frame (inclusive), on box centres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Region {
    pub x_m: [f64; 2],
    pub y_m: [f64; 2],
}

impl Region {
    pub fn contains(&self, b: &Box3d) -> bool {
        let (x, y) = (b.center_m.x as f64, b.center_m.y as f64);
        x >= self.x_m[0] && x <= self.x_m[1] && y >= self.y_m[0] && y <= self.y_m[1]
    }
}

fn keep(d: &Detection, region: &Region, ego: &Box3d) -> bool {
    region.contains(&d.bbox) && bev_iou(ego, &d.bbox) <= EGO_IOU
}

fn vehicle_frame(t: &TestFrame, k: usize, dets: Vec<Detection>) -> VehicleFrame {
    let mut vf = VehicleFrame::from_meta(&t.metas[k], dets);
    vf.dense = t.dense;
    vf
}

/// Vehicle-major frames (all frames of vehicle 0, then 1, …) so each vehicle is a slice.
/// Own maps of `model`.
pub fn own_frames(test: &[TestFrame], model: usize, region: &Region) -> Vec<VehicleFrame> {
    let k_n = test.first().map_or(0, |t| t.metas.len());
    let mut out = Vec::with_capacity(k_n * test.len());
    for k in 0..k_n {
        for t in test {
            let dets = t.dets[model][k]
                .iter()
                .filter(|d| keep(d, region, &t.ego[k]))
                .copied()
                .collect();
            out.push(vehicle_frame(t, k, dets));
        }
    }
    out
}

/// Fused maps of `model`'s detections by `method`, every vehicle reporting `pose(t, k)`, each
/// vehicle's copy brought into its frame with its own reported pose. Vehicle-major.
pub fn fused_frames(
    test: &[TestFrame],
    model: usize,
    method: Method,
    fuser: &mut Fuser,
    pose: impl Fn(&TestFrame, usize) -> Pose,
    region: &Region,
) -> Vec<VehicleFrame> {
    let k_n = test.first().map_or(0, |t| t.metas.len());
    let mut per_vehicle: Vec<Vec<VehicleFrame>> =
        (0..k_n).map(|_| Vec::with_capacity(test.len())).collect();
    let mut map = FusedMap::new();
    for t in test {
        fuser.begin();
        for k in 0..k_n {
            fuser.add_vehicle(k as u32, &pose(t, k), &t.dets[model][k]);
        }
        fuser.finish(method, &mut map);
        for (k, frames) in per_vehicle.iter_mut().enumerate() {
            let vehicle_from_world = pose(t, k).inverse();
            let dets = map
                .objects()
                .iter()
                .map(|o| {
                    Detection::new(
                        vehicle_from_world.transform_box(&o.detection.bbox),
                        o.detection.score,
                    )
                })
                .filter(|d| keep(d, region, &t.ego[k]))
                .collect();
            frames.push(vehicle_frame(t, k, dets));
        }
    }
    per_vehicle.into_iter().flatten().collect()
}

/// AP_BEV and AP_3D (R40, IoU > 0.7) and the counts behind them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ApPair {
    pub bev_r40: Option<f64>,
    #[serde(rename = "3d_r40")]
    pub three_d_r40: Option<f64>,
    pub num_gt: usize,
    pub num_det: usize,
    pub tp_bev: usize,
    pub tp_3d: usize,
}

pub fn ap_pair(frames: &[VehicleFrame], bin: Bin) -> ApPair {
    let b = evaluate_bin(frames, bin, IouKind::Bev, IOU);
    let t = evaluate_bin(frames, bin, IouKind::ThreeD, IOU);
    ApPair {
        bev_r40: b.r40,
        three_d_r40: t.r40,
        num_gt: b.num_gt,
        num_det: b.num_det,
        tp_bev: b.tp,
        tp_3d: t.tp,
    }
}

/// The eight bins of the paper's radar, in its order.
pub const BINS: [Bin; 8] = [
    Bin::Sr,
    Bin::Mr,
    Bin::Lr,
    Bin::No,
    Bin::Po,
    Bin::Lo,
    Bin::Ld,
    Bin::Hd,
];

/// One scheme's numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct SchemeScore {
    /// `per_vehicle[k]`.
    pub per_vehicle: Vec<ApPair>,
    pub all: ApPair,
    /// In [`BINS`] order.
    pub bins: Vec<ApPair>,
}

/// Scores vehicle-major `frames` of `k_n` vehicles; `with_bins` adds the eight bins.
pub fn score(frames: &[VehicleFrame], k_n: usize, with_bins: bool) -> SchemeScore {
    let per = frames.len() / k_n.max(1);
    let per_vehicle = (0..k_n)
        .map(|k| ap_pair(&frames[k * per..(k + 1) * per], Bin::All))
        .collect();
    SchemeScore {
        per_vehicle,
        all: ap_pair(frames, Bin::All),
        bins: if with_bins {
            BINS.iter().map(|&b| ap_pair(frames, b)).collect()
        } else {
            Vec::new()
        },
    }
}

/// Reported pose with extra GPS noise: x, y ~ N(0, σ_m²), yaw ~ N(0, σ_deg²), drawn from a
/// hash of (seed, frame, vehicle) so every σ of a sweep sees the same unit draws.
pub fn noisy_pose(p: &Pose, sigma_m: f64, sigma_deg: f64, seed: u64, frame: u32, k: usize) -> Pose {
    use invs_sim::lidar::splitmix64;
    let base = seed ^ 0x0915_E5EE_D000 ^ ((frame as u64) << 20) ^ ((k as u64) << 8);
    let g = |i: u64| {
        let h1 = splitmix64(base ^ (2 * i));
        let h2 = splitmix64(base ^ (2 * i + 1));
        let u1 = ((h1 >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
        let u2 = (h2 >> 11) as f64 / (1u64 << 53) as f64;
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    };
    let mut q = *p;
    q.x_m += sigma_m * g(0);
    q.y_m += sigma_m * g(1);
    q.yaw_rad = invs_geometry::wrap_angle_rad(q.yaw_rad + sigma_deg.to_radians() * g(2));
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_and_scales_with_sigma() {
        let p = Pose::new(10.0, -5.0, 2.5, 0.3);
        let a = noisy_pose(&p, 0.2, 0.2, 7, 510, 3);
        let b = noisy_pose(&p, 0.2, 0.2, 7, 510, 3);
        assert_eq!(a, b);
        assert_eq!(noisy_pose(&p, 0.0, 0.0, 7, 510, 3), p);
        let c = noisy_pose(&p, 0.4, 0.4, 7, 510, 3);
        assert!(((c.x_m - p.x_m) - 2.0 * (a.x_m - p.x_m)).abs() < 1e-9);
        assert_ne!(noisy_pose(&p, 0.2, 0.2, 7, 511, 3), a);
        // Roughly unit variance over many draws.
        let n = 4000;
        let var: f64 = (0..n)
            .map(|f| (noisy_pose(&p, 1.0, 0.0, 7, f, 0).x_m - p.x_m).powi(2))
            .sum::<f64>()
            / n as f64;
        assert!((var - 1.0).abs() < 0.1, "{var}");
    }

    #[test]
    fn region_is_inclusive() {
        let r = Region {
            x_m: [0.0, 80.0],
            y_m: [-40.0, 40.0],
        };
        let b = |x: f32, y: f32| Box3d::new(glam::Vec3::new(x, y, 0.0), glam::Vec3::ONE, 0.0);
        assert!(r.contains(&b(0.0, 40.0)));
        assert!(!r.contains(&b(-0.1, 0.0)));
        assert!(!r.contains(&b(10.0, 40.5)));
    }
}
