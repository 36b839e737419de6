//! The rules that span sections and are not the world's own (those are
//! [`invs_sim::config::validate_world`]: the LiDAR scans once per frame, the fleet fits the
//! map). Each error's path is the field it is located at, and its message names every field
//! involved by its dotted path, with its value.

use crate::Config;
use crate::runtime::VehicleDetector;
use invs_config::FieldError;

/// The frame period (ms) the scenario's rate gives.
pub fn frame_period_ms(cfg: &Config) -> f64 {
    1000.0 / cfg.scenario.rate_hz
}

/// Checks the cross-section rules the runtime relies on.
pub fn validate(cfg: &Config) -> Result<(), FieldError> {
    fleet_size(cfg)?;
    fusion_bounds(cfg)?;
    learning_phase(cfg)
}

/// K fits the messages: the map header's per-vehicle arrays ([`invs_msgs::MAX_VEHICLES`]) and,
/// with live FL, the FL status's ([`invs_msgs::MAX_FL_VEHICLES`]). Never a silent cap.
fn fleet_size(cfg: &Config) -> Result<(), FieldError> {
    let k = cfg.traffic.intelligent_vehicles as usize;
    if k > invs_msgs::MAX_VEHICLES {
        return Err(FieldError::new(
            "traffic.intelligent_vehicles",
            format!(
                "traffic.intelligent_vehicles = {k} exceeds the messages' limit MAX_VEHICLES = \
                 {} (runtime/msgs: the map header's per-vehicle arrays)",
                invs_msgs::MAX_VEHICLES
            ),
        ));
    }
    let objects = k + cfg.traffic.ordinary_vehicles as usize;
    if objects > invs_msgs::TRUTH_CAPACITY {
        return Err(FieldError::new(
            "traffic.ordinary_vehicles",
            format!(
                "traffic.intelligent_vehicles = {k} + traffic.ordinary_vehicles = {} = {objects} \
                 vehicles exceed the truth list's TRUTH_CAPACITY = {} (runtime/msgs)",
                cfg.traffic.ordinary_vehicles,
                invs_msgs::TRUTH_CAPACITY
            ),
        ));
    }
    if cfg.learning.enabled && k > invs_msgs::MAX_FL_VEHICLES {
        return Err(FieldError::new(
            "traffic.intelligent_vehicles",
            format!(
                "traffic.intelligent_vehicles = {k} with learning.enabled = true exceeds live \
                 FL's limit MAX_FL_VEHICLES = {} (runtime/msgs: the FL status's per-vehicle \
                 arrays)",
                invs_msgs::MAX_FL_VEHICLES
            ),
        ));
    }
    Ok(())
}

/// The edge fuses a frame at its fusion bound and must publish the map before the next frame
/// (the frame deadline, one period after capture); a bound at or past the period leaves no
/// time for that, and a frame's lists would be fused after the next frame's are due. The
/// grown bound of a larger fleet (`fusion_bound_max_ms`) obeys the same rule; a maximum below
/// the bound would never be used (the bound only grows), so it is a mistake, not a setting.
fn fusion_bounds(cfg: &Config) -> Result<(), FieldError> {
    let r = &cfg.runtime;
    let period_ms = frame_period_ms(cfg);
    let period = format!(
        "the frame period {} (1000 / scenario.rate_hz = {} Hz)",
        fmt_ms(period_ms),
        cfg.scenario.rate_hz
    );
    if r.fusion_bound_ms >= period_ms {
        return Err(FieldError::new(
            "runtime.fusion_bound_ms",
            format!(
                "runtime.fusion_bound_ms = {} must be below {period}: the edge fuses at the bound \
                 and must publish the map before the frame's deadline",
                fmt_ms(r.fusion_bound_ms)
            ),
        ));
    }
    if r.fusion_bound_max_ms < r.fusion_bound_ms {
        return Err(FieldError::new(
            "runtime.fusion_bound_max_ms",
            format!(
                "runtime.fusion_bound_max_ms = {} must not be below runtime.fusion_bound_ms = {}: \
                 the bound only grows with the fleet (set them equal to keep it fixed)",
                fmt_ms(r.fusion_bound_max_ms),
                fmt_ms(r.fusion_bound_ms)
            ),
        ));
    }
    if r.fusion_bound_max_ms >= period_ms {
        return Err(FieldError::new(
            "runtime.fusion_bound_max_ms",
            format!(
                "runtime.fusion_bound_max_ms = {} must be below {period}: a larger fleet's bound \
                 grows up to it and must still leave time to publish the map before the deadline",
                fmt_ms(r.fusion_bound_max_ms)
            ),
        ));
    }
    Ok(())
}

/// A live learning run trains on the frames before `train_frames_end` and tests on the rest,
/// with the learned detector on every intelligent vehicle; each round needs `min_clients`
/// uploads, at most one per intelligent vehicle.
fn learning_phase(cfg: &Config) -> Result<(), FieldError> {
    let l = &cfg.learning;
    if !l.enabled {
        // The offline experiment checks its own phases; a run without learning reports no
        // phase AP when the phases do not fit.
        return Ok(());
    }
    if cfg.runtime.detector != VehicleDetector::Learned {
        return Err(FieldError::new(
            "learning.enabled",
            format!(
                "learning.enabled = true needs runtime.detector = \"learned\": there is nothing \
                 to train with runtime.detector = \"{}\"",
                cfg.runtime.detector.name()
            ),
        ));
    }
    if l.train_frames_end >= cfg.scenario.frames {
        return Err(FieldError::new(
            "learning.train_frames_end",
            format!(
                "learning.train_frames_end = {} must be below scenario.frames = {}: the frames \
                 from it on are the test phase, and there would be none",
                l.train_frames_end, cfg.scenario.frames
            ),
        ));
    }
    if l.min_clients > cfg.traffic.intelligent_vehicles {
        return Err(FieldError::new(
            "learning.min_clients",
            format!(
                "learning.min_clients = {} exceeds traffic.intelligent_vehicles = {}: no round \
                 could get that many uploads, so the model would never change",
                l.min_clients, cfg.traffic.intelligent_vehicles
            ),
        ));
    }
    Ok(())
}

/// A millisecond value without needless zeros (`60 ms`, `33.333 ms`).
fn fmt_ms(ms: f64) -> String {
    let s = format!("{ms:.3}");
    format!("{} ms", s.trim_end_matches('0').trim_end_matches('.'))
}
