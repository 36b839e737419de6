//! Pose (GPS) noise, one implementation for every consumer: the simulator's reported poses
//! (`[traffic] gps_sigma_m / gps_sigma_deg`) and the experiment's pose-noise sweep.
//!
//! x and y get N(0, σ_m²) in metres, yaw N(0, σ_deg²) in degrees (`rand_distr::Normal`). A
//! draw is a pure function of (stream, seed, frame, vehicle): it does not depend on call order,
//! and every σ of a sweep sees the same unit draws (a draw is σ·z with the same z).

use crate::lidar::splitmix64;
use invs_geometry::{Pose, wrap_angle_rad};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, NormalError};

/// Noise of one σ pair on one stream.
#[derive(Debug, Clone, Copy)]
pub struct PoseNoise {
    xy_m: Normal<f64>,
    yaw_rad: Normal<f64>,
    stream: u64,
}

impl PoseNoise {
    /// σ of x and y (m) and of yaw (degrees); `stream` separates independent noise sources
    /// (e.g. the simulator's GPS error and an extra error on top of it).
    pub fn new(sigma_m: f64, sigma_deg: f64, stream: u64) -> Result<Self, NormalError> {
        Ok(Self {
            xy_m: Normal::new(0.0, sigma_m)?,
            yaw_rad: Normal::new(0.0, sigma_deg.to_radians())?,
            stream,
        })
    }

    /// Whether both σ are zero (the pose comes back unchanged).
    pub fn is_zero(&self) -> bool {
        self.xy_m.std_dev() == 0.0 && self.yaw_rad.std_dev() == 0.0
    }

    /// `p` with the draw of (seed, frame, vehicle) added; yaw wrapped into (−π, π].
    pub fn apply(&self, p: &Pose, seed: u64, frame: u32, vehicle: usize) -> Pose {
        let key = seed ^ self.stream ^ ((frame as u64) << 20) ^ ((vehicle as u64) << 8);
        let mut rng = ChaCha8Rng::seed_from_u64(splitmix64(key));
        let mut q = *p;
        q.x_m += self.xy_m.sample(&mut rng);
        q.y_m += self.xy_m.sample(&mut rng);
        q.yaw_rad = wrap_angle_rad(q.yaw_rad + self.yaw_rad.sample(&mut rng));
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_deterministic_and_scales_with_sigma() {
        let p = Pose::new(10.0, -5.0, 2.5, 0.3);
        let n = |s: f64| PoseNoise::new(s, s, 0x77).unwrap();
        let a = n(0.2).apply(&p, 7, 510, 3);
        assert_eq!(a, n(0.2).apply(&p, 7, 510, 3));
        assert_eq!(n(0.0).apply(&p, 7, 510, 3), p);
        assert!(n(0.0).is_zero() && !n(0.2).is_zero());
        let c = n(0.4).apply(&p, 7, 510, 3);
        assert!(((c.x_m - p.x_m) - 2.0 * (a.x_m - p.x_m)).abs() < 1e-12);
        assert!(((c.y_m - p.y_m) - 2.0 * (a.y_m - p.y_m)).abs() < 1e-12);
        assert_ne!(n(0.2).apply(&p, 7, 511, 3), a);
        assert_ne!(n(0.2).apply(&p, 7, 510, 4), a);
        assert_ne!(
            PoseNoise::new(0.2, 0.2, 0x78).unwrap().apply(&p, 7, 510, 3),
            a
        );
        assert!(PoseNoise::new(f64::NAN, 0.0, 0).is_err());
    }

    #[test]
    fn draws_have_the_configured_spread() {
        let p = Pose::new(0.0, 0.0, 0.0, 0.0);
        let noise = PoseNoise::new(1.0, 2.0, 0x77).unwrap();
        let n = 4000;
        let (mut xx, mut yy, mut xy, mut yaw) = (0.0, 0.0, 0.0, 0.0);
        for f in 0..n {
            let q = noise.apply(&p, 7, f, 0);
            xx += q.x_m * q.x_m;
            yy += q.y_m * q.y_m;
            xy += q.x_m * q.y_m;
            yaw += q.yaw_rad.to_degrees().powi(2);
        }
        let n = n as f64;
        assert!((xx / n - 1.0).abs() < 0.1, "{}", xx / n);
        assert!((yy / n - 1.0).abs() < 0.1, "{}", yy / n);
        assert!((xy / n).abs() < 0.1, "x and y independent: {}", xy / n);
        assert!((yaw / n - 4.0).abs() < 0.4, "{}", yaw / n);
    }
}
