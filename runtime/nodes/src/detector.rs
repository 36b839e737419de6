//! The detector adapter of a vehicle node: what it runs on a cloud ([`LocalDetector`]), chosen by
//! `[runtime] detector` — none (transport and timing checks) or the learned sparse-conv detector
//! of invs-perception, which the vehicle's FL side (`vehicle_fl.rs`) also loads global
//! models into.
//! Not the detector itself (invs-perception's `detector`: network, decode, weights I/O).

use invs_geometry::Detection;
use invs_scenario::runtime::VehicleDetector;

/// What a vehicle runs on a cloud: boxes in its own frame, score in (0, 1].
pub trait LocalDetector {
    fn name(&self) -> &'static str;
    /// Must not allocate once warmed up; `out` is cleared by the caller.
    fn detect(&mut self, points: &[[f32; 4]], out: &mut Vec<Detection>);
    /// The learned detector, for loading a federated global model (None: nothing to learn).
    fn learned_mut(&mut self) -> Option<&mut invs_perception::Detector> {
        None
    }
}

/// `detector = "none"`: publishes empty lists (transport and timing checks only).
#[derive(Debug, Default)]
pub struct NoDetector;

impl LocalDetector for NoDetector {
    fn name(&self) -> &'static str {
        "none"
    }
    fn detect(&mut self, _points: &[[f32; 4]], _out: &mut Vec<Detection>) {}
}

/// The detector selected by `[runtime] detector`.
pub fn make_detector(cfg: &invs_scenario::Config) -> anyhow::Result<Box<dyn LocalDetector>> {
    match cfg.runtime.detector {
        VehicleDetector::None => Ok(Box::new(NoDetector)),
        VehicleDetector::Learned => learned_detector(cfg),
        d @ (VehicleDetector::NoiseModel | VehicleDetector::Recorded) => anyhow::bail!(
            "`[runtime] detector = \"{}\"` vehicles have no cloud detector: they run in a fleet \
             process (`invs-runtime node fleet --vehicles A..B`)",
            d.name()
        ),
    }
}

fn learned_detector(cfg: &invs_scenario::Config) -> anyhow::Result<Box<dyn LocalDetector>> {
    let path = &cfg.detector.weights;
    let mut det = invs_perception::Detector::from_weights(
        path,
        invs_perception::DecodeParams::from_config(&cfg.detector),
    )
    .map_err(|e| {
        anyhow::anyhow!(
            "cannot load the detector weights {}: {e} (train them with `invs-runtime train`, \
             or set `[runtime] detector = \"none\"` for a transport-only run)",
            path.display()
        )
    })?;
    // The clouds come from this scenario's LiDAR; the weights may have been trained on another
    // mount (invs_perception::frame).
    det.set_source_sensor_height_m(cfg.lidar.mount_height_m as f32);
    Ok(Box::new(Learned { det, failures: 0 }))
}

/// The learned sparse-conv detector of invs-perception.
struct Learned {
    det: invs_perception::Detector,
    failures: u64,
}

impl LocalDetector for Learned {
    fn name(&self) -> &'static str {
        "learned"
    }
    fn learned_mut(&mut self) -> Option<&mut invs_perception::Detector> {
        Some(&mut self.det)
    }
    fn detect(&mut self, points: &[[f32; 4]], out: &mut Vec<Detection>) {
        if let Err(e) = self.det.detect(points, out) {
            // A decode failure costs this frame's list, never the node.
            self.failures += 1;
            out.clear();
            if self.failures.is_power_of_two() {
                tracing::warn!(failures = self.failures, "detector failed: {e}");
            }
        }
    }
}
