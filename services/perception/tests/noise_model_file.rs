//! The shipped noise model (`models/noise_model.json`, made by `invs-runtime fit-noise-model`
//! on the validation scenario) loads and is sane: this build's version, probabilities in
//! [0, 1], bins covering the fleet LiDAR's 0–100 m and every visible fraction, fitted on
//! enough data, and labelled as synthetic load.

use glam::Vec3;
use invs_geometry::Box3d;
use invs_perception::noise_model::{NOISE_MODEL_VERSION, NoiseModel, SeenTruth};
use std::path::Path;

fn shipped() -> NoiseModel {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/noise_model.json");
    NoiseModel::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn the_shipped_model_loads_and_is_sane() {
    let m = shipped();
    assert_eq!(m.version, NOISE_MODEL_VERSION);
    assert!(
        m.note.to_lowercase().contains("synthetic load"),
        "{}",
        m.note
    );
    assert!(
        m.provenance.config.contains("crossroad_val"),
        "{:?}",
        m.provenance
    );
    assert_eq!(
        m.provenance.scenario_seed, 7717,
        "fitted on the validation seed"
    );
    assert!(m.provenance.vehicle_frames >= 1000, "{:?}", m.provenance);
    assert_eq!(m.range_edges_m[0], 0.0);
    assert!(*m.range_edges_m.last().unwrap() >= 100.0);
    assert_eq!(m.visibility_edges[0], 0.0);
    assert!(*m.visibility_edges.last().unwrap() > 1.0);
    assert_eq!(m.detections.len(), m.range_bins() * m.visibility_bins());
    for b in &m.detections {
        assert!((0.0..=1.0).contains(&b.p_detect) && (0.0..=1.0).contains(&b.p_flip));
    }
    // What the detector does, in outline: near and fully visible objects are found far more
    // often than far, barely visible ones.
    let near = m.bin(10.0, 1.0).p_detect;
    let far = m.bin(70.0, 0.1).p_detect;
    assert!(near > 0.6 && near > far + 0.2, "near {near}, far {far}");
    let fps: f32 = m.false_positives.per_frame_by_range.iter().sum();
    assert!(
        fps.is_finite() && fps < 20.0,
        "{fps} false positives per frame"
    );
}

#[test]
fn the_shipped_model_makes_valid_lists() {
    let m = shipped();
    let seen: Vec<SeenTruth> = (0..10)
        .map(|i| {
            let r = 8.0 + 8.0 * i as f32;
            SeenTruth {
                box_m: Box3d::new(Vec3::new(r, 0.0, -1.8), Vec3::new(4.6, 1.85, 1.45), 0.0),
                range_m: r,
                visible_fraction: 1.0,
            }
        })
        .collect();
    let mut out = Vec::new();
    for seed in 0..200 {
        m.sample(&seen, seed, &mut out);
        for d in &out {
            d.validate(30.0, 1000.0).unwrap();
        }
    }
}
