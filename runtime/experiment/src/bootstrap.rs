//! Whether a difference between two schemes is larger than the test frames' own spread: a
//! paired moving-block bootstrap over test frames. Each resample draws blocks of
//! [`BLOCK_FRAMES`] consecutive frames (neighbouring frames show the same objects, so single
//! frames are not independent draws), the same frames for both schemes and for every vehicle,
//! and scores both schemes on them (all vehicles, AP R40 at the paper's IoU). The interval is
//! the 2.5–97.5 % percentile of the differences.

use crate::scheme::Scheme;
use invs_eval::{Bin, FrameMatches, IouKind, SortedMatches, VehicleFrame};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Frames per block: 1 s of the 20 Hz scenario.
pub const BLOCK_FRAMES: usize = 20;
pub const RESAMPLES: usize = 1000;
const SEED: u64 = 0xB007_57A9;

/// The pairs the paper's claims compare (a − b).
pub const PAIRS: [(Scheme, Scheme); 8] = [
    (Scheme::ThreeStage, Scheme::MaxScoreFusion),
    (Scheme::ThreeStage, Scheme::MeanFusion),
    (Scheme::Edfl, Scheme::NoFusion),
    (Scheme::PerfectFl, Scheme::NoFusion),
    (Scheme::PerfectFlFusion, Scheme::MaxScoreFusion),
    (Scheme::EdflFusion, Scheme::MaxScoreFusion),
    (Scheme::EdflFusion, Scheme::ThreeStage),
    (Scheme::PerfectFlFusion, Scheme::EdflFusion),
];

/// A difference in AP points (×100) and its 95 % bootstrap interval.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct DiffInterval {
    pub diff: f64,
    pub lo: f64,
    pub hi: f64,
}

impl DiffInterval {
    /// Both ends on the same side of 0.
    pub fn excludes_zero(&self) -> bool {
        self.lo > 0.0 || self.hi < 0.0
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairDiff {
    pub a: String,
    pub b: String,
    pub bev: DiffInterval,
    pub three_d: DiffInterval,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bootstrap {
    pub block_frames: usize,
    pub resamples: usize,
    pub pairs: Vec<PairDiff>,
}

/// One scheme's frames matched once, BEV and 3D (Bin::All), for reweighting.
pub struct SchemeMatches {
    pub scheme: Scheme,
    bev: SortedMatches,
    three_d: SortedMatches,
}

impl SchemeMatches {
    /// `frames` vehicle-major, as [`crate::score`] makes them.
    pub fn new(scheme: Scheme, frames: &[VehicleFrame], iou: f32) -> Self {
        let matched = |kind: IouKind| {
            let m: Vec<FrameMatches> = frames
                .iter()
                .map(|f| {
                    f.to_eval_frame(Bin::All)
                        .map_or_else(FrameMatches::default, |e| FrameMatches::of(&e, kind, iou))
                })
                .collect();
            SortedMatches::new(&m)
        };
        Self {
            scheme,
            bev: matched(IouKind::Bev),
            three_d: matched(IouKind::ThreeD),
        }
    }
}

/// Frame weights of one resample: `n_test` frames per vehicle, `k_n` vehicles (vehicle-major).
fn resample_weights(rng: &mut impl Rng, n_test: usize, k_n: usize, out: &mut Vec<u32>) {
    let block = BLOCK_FRAMES.min(n_test).max(1);
    let mut per_frame = vec![0u32; n_test];
    for _ in 0..n_test.div_ceil(block) {
        let start = rng.random_range(0..=n_test - block);
        for w in &mut per_frame[start..start + block] {
            *w += 1;
        }
    }
    out.clear();
    for _ in 0..k_n {
        out.extend_from_slice(&per_frame);
    }
}

/// The paired bootstrap of [`PAIRS`] over `schemes` (each matched on the same vehicle-major
/// frames: `k_n` vehicles × `n_test` frames). Pairs with a scheme missing are left out.
pub fn run(schemes: &[SchemeMatches], n_test: usize, k_n: usize) -> Bootstrap {
    let find = |s: Scheme| schemes.iter().position(|m| m.scheme == s);
    let pairs: Vec<(usize, usize)> = PAIRS
        .iter()
        .filter_map(|&(a, b)| Some((find(a)?, find(b)?)))
        .collect();
    let ap = |m: &SortedMatches, w: &[u32]| 100.0 * m.r40(w).unwrap_or(0.0);
    let ones = vec![1u32; n_test * k_n];
    let point: Vec<[f64; 2]> = schemes
        .iter()
        .map(|m| [ap(&m.bev, &ones), ap(&m.three_d, &ones)])
        .collect();
    // diffs[pair][view] over resamples.
    let mut diffs =
        vec![[Vec::with_capacity(RESAMPLES), Vec::with_capacity(RESAMPLES)]; pairs.len()];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(SEED);
    let mut w = Vec::new();
    let mut aps = vec![[0.0f64; 2]; schemes.len()];
    for _ in 0..RESAMPLES {
        resample_weights(&mut rng, n_test, k_n, &mut w);
        for (m, a) in schemes.iter().zip(aps.iter_mut()) {
            *a = [ap(&m.bev, &w), ap(&m.three_d, &w)];
        }
        for (d, &(i, j)) in diffs.iter_mut().zip(&pairs) {
            for v in 0..2 {
                d[v].push(aps[i][v] - aps[j][v]);
            }
        }
    }
    let interval = |point: f64, v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        DiffInterval {
            diff: point,
            lo: q(0.025),
            hi: q(0.975),
        }
    };
    let pairs = pairs
        .iter()
        .zip(diffs.iter_mut())
        .map(|(&(i, j), d)| PairDiff {
            a: schemes[i].scheme.key().to_string(),
            b: schemes[j].scheme.key().to_string(),
            bev: interval(point[i][0] - point[j][0], &mut d[0]),
            three_d: interval(point[i][1] - point[j][1], &mut d[1]),
        })
        .collect();
    Bootstrap {
        block_frames: BLOCK_FRAMES.min(n_test).max(1),
        resamples: RESAMPLES,
        pairs,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use invs_eval::{ApPair, TruthObject};
    use invs_geometry::{Box3d, Detection};

    /// `n` frames × `k_n` vehicles, one car each; `hit(t)` says whether the detection sits on it
    /// (else 10 m off: a false positive and a miss).
    fn frames(n: usize, k_n: usize, hit: impl Fn(usize) -> bool) -> Vec<VehicleFrame> {
        let car = |x: f32| Box3d::new(Vec3::new(x, 0.0, 0.8), Vec3::new(4.0, 1.8, 1.6), 0.0);
        (0..k_n)
            .flat_map(|k| (0..n).map(move |t| (k, t)))
            .map(|(k, t)| VehicleFrame {
                frame: t as u32,
                vehicle: k as u32,
                truth: vec![TruthObject {
                    bbox: car(20.0),
                    distance_m: 20.0,
                    visibility: 1.0,
                    counts: true,
                }],
                dets: vec![Detection::new(
                    car(if hit(t) { 20.0 } else { 30.0 }),
                    0.3 + 0.6 * ((t * 7 + k) % 10) as f32 / 10.0,
                )],
                dense: false,
            })
            .collect()
    }

    #[test]
    fn equal_schemes_give_zero_and_a_better_one_an_interval_above_zero() {
        let (n, k_n) = (100, 2);
        let good = frames(n, k_n, |t| t % 10 != 0);
        let poor = frames(n, k_n, |t| t % 2 == 0);
        let schemes = [
            SchemeMatches::new(Scheme::ThreeStage, &good, 0.7),
            SchemeMatches::new(Scheme::MaxScoreFusion, &poor, 0.7),
            SchemeMatches::new(Scheme::MeanFusion, &good, 0.7),
        ];
        let b = run(&schemes, n, k_n);
        assert_eq!(b.pairs.len(), 2, "only the pairs whose schemes are there");
        let vs_max = &b.pairs[0];
        assert_eq!(
            (vs_max.a.as_str(), vs_max.b.as_str()),
            ("three_stage", "max_score_fusion")
        );
        let direct = |f: &[VehicleFrame]| ApPair::of(f, Bin::All, 0.7);
        let expect = 100.0 * (direct(&good).bev_r40.unwrap() - direct(&poor).bev_r40.unwrap());
        assert!(
            (vs_max.bev.diff - expect).abs() < 1e-9,
            "{vs_max:?} vs {expect}"
        );
        assert!(vs_max.bev.lo > 0.0 && vs_max.three_d.lo > 0.0, "{vs_max:?}");
        assert!(vs_max.bev.lo <= vs_max.bev.diff && vs_max.bev.diff <= vs_max.bev.hi);
        let vs_mean = &b.pairs[1];
        assert_eq!(vs_mean.bev, DiffInterval::default());
        assert!(!vs_mean.bev.excludes_zero());
    }

    #[test]
    fn weights_draw_whole_blocks_the_same_for_every_vehicle() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut w = Vec::new();
        resample_weights(&mut rng, 50, 3, &mut w);
        assert_eq!(w.len(), 150);
        // ceil(50 / 20) = 3 blocks of 20 frames.
        assert_eq!(w[..50].iter().sum::<u32>(), 60);
        assert_eq!(&w[..50], &w[50..100]);
        assert_eq!(&w[..50], &w[100..]);
        // Fewer frames than a block: the one block is every frame.
        resample_weights(&mut rng, 7, 1, &mut w);
        assert_eq!(w, vec![1; 7]);
    }
}
