//! Whether a difference between two schemes is larger than the test frames' own spread: a
//! delete-one-block jackknife over test frames. The frames are cut into blocks of
//! [`BLOCK_FRAMES`] consecutive frames (neighbouring frames show the same objects, so single
//! frames are not independent draws); each replicate leaves one block out, for both schemes
//! and every vehicle, and scores both (all vehicles, at the paper's IoU). The interval is the
//! R40 difference ± 1.96 jackknife standard errors of the all-point AP difference.
//!
//! Why the all-point AP for the spread: R40 reads the curve at 40 fixed recall levels and
//! counts 0 past the largest recall reached, so leaving out one block can move that recall
//! across a level and R40 by ~p/40 at once, and the jackknife multiplies such a jump by √(n−1)
//! (measured on the validation run: standard errors of 2.5–3.8 points for 10 of the 16
//! differences, 0.2–0.4 for the other 6). The all-point AP (area under the same interpolated
//! curve) has no levels and moves smoothly.
//!
//! Why not the bootstrap: a resample repeats frames, and AP's interpolated precision (a running
//! maximum) rises with the noise that repeats bring — on synthetic frames the resampled AP's
//! 95 % range ran from −0.9 to +2.7 points around the full-set AP, and the percentile
//! intervals of the experiment's differences sat lopsided on their point values. A jackknife
//! replicate is a real subset of the frames, without repeats.

use crate::scheme::Scheme;
use invs_eval::{Bin, FrameMatches, IouKind, SortedMatches, VehicleFrame};
use serde::{Deserialize, Serialize};

/// Frames per block: 1 s of the 20 Hz scenario.
pub const BLOCK_FRAMES: usize = 20;

/// The pairs the paper's claims compare (a − b). The last nine complete "FL-based fusion beats
/// every other scheme" for the suite ([`crate::suite`]); appended, so that the first eight keep
/// their places in results.json.
pub const PAIRS: [(Scheme, Scheme); 17] = [
    (Scheme::ThreeStage, Scheme::MaxScoreFusion),
    (Scheme::ThreeStage, Scheme::MeanFusion),
    (Scheme::Edfl, Scheme::NoFusion),
    (Scheme::PerfectFl, Scheme::NoFusion),
    (Scheme::PerfectFlFusion, Scheme::MaxScoreFusion),
    (Scheme::EdflFusion, Scheme::MaxScoreFusion),
    (Scheme::EdflFusion, Scheme::ThreeStage),
    (Scheme::PerfectFlFusion, Scheme::EdflFusion),
    (Scheme::PerfectFlFusion, Scheme::ThreeStage),
    (Scheme::PerfectFlFusion, Scheme::MeanFusion),
    (Scheme::PerfectFlFusion, Scheme::NoFusion),
    (Scheme::PerfectFlFusion, Scheme::Edfl),
    (Scheme::PerfectFlFusion, Scheme::PerfectFl),
    (Scheme::EdflFusion, Scheme::MeanFusion),
    (Scheme::EdflFusion, Scheme::NoFusion),
    (Scheme::EdflFusion, Scheme::Edfl),
    (Scheme::EdflFusion, Scheme::PerfectFl),
];

/// A difference in R40 AP points (×100), the jackknife standard error of the all-point AP
/// difference and the 95 % interval.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DiffInterval {
    pub diff: f64,
    pub se: f64,
    pub lo: f64,
    pub hi: f64,
    /// The all-point AP difference, full set.
    #[serde(default)]
    pub all_points_diff: f64,
    /// The all-point AP difference with each block left out, in block order.
    #[serde(default)]
    pub replicates: Vec<f64>,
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
pub struct Jackknife {
    pub block_frames: usize,
    pub blocks: usize,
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

/// Frame weights without block `b` (`n_test` frames per vehicle, `k_n` vehicles,
/// vehicle-major); `None` for the full set.
fn weights(n_test: usize, k_n: usize, b: Option<usize>, out: &mut Vec<u32>) {
    out.clear();
    for _ in 0..k_n {
        out.extend((0..n_test).map(|t| u32::from(b != Some(t / BLOCK_FRAMES))));
    }
}

/// The jackknife of [`PAIRS`] over `schemes` (each matched on the same vehicle-major frames:
/// `k_n` vehicles × `n_test` frames). Pairs with a scheme missing are left out. `None` with
/// fewer than two blocks of test frames: no spread to measure.
pub fn run(schemes: &[SchemeMatches], n_test: usize, k_n: usize) -> Option<Jackknife> {
    let find = |s: Scheme| schemes.iter().position(|m| m.scheme == s);
    let pairs: Vec<(usize, usize)> = PAIRS
        .iter()
        .filter_map(|&(a, b)| Some((find(a)?, find(b)?)))
        .collect();
    let blocks = n_test.div_ceil(BLOCK_FRAMES);
    if blocks < 2 {
        return None;
    }
    let mut w = Vec::new();
    // aps[replicate][scheme] = all-point [BEV, 3D] in points; replicate 0 is the full set.
    let aps: Vec<Vec<[f64; 2]>> = std::iter::once(None)
        .chain((0..blocks).map(Some))
        .map(|b| {
            weights(n_test, k_n, b, &mut w);
            let ap = |m: &SortedMatches| 100.0 * m.all_points(&w).unwrap_or(0.0);
            schemes
                .iter()
                .map(|m| [ap(&m.bev), ap(&m.three_d)])
                .collect()
        })
        .collect();
    weights(n_test, k_n, None, &mut w);
    let r40: Vec<[f64; 2]> = schemes
        .iter()
        .map(|m| [&m.bev, &m.three_d].map(|s| 100.0 * s.r40(&w).unwrap_or(0.0)))
        .collect();
    let interval = |i: usize, j: usize, v: usize| {
        let diff = r40[i][v] - r40[j][v];
        let reps: Vec<f64> = aps[1..].iter().map(|r| r[i][v] - r[j][v]).collect();
        let n = reps.len() as f64;
        let mean = reps.iter().sum::<f64>() / n;
        let se = ((n - 1.0) / n * reps.iter().map(|d| (d - mean).powi(2)).sum::<f64>()).sqrt();
        DiffInterval {
            diff,
            se,
            lo: diff - 1.96 * se,
            hi: diff + 1.96 * se,
            all_points_diff: aps[0][i][v] - aps[0][j][v],
            replicates: reps,
        }
    };
    Some(Jackknife {
        block_frames: BLOCK_FRAMES,
        blocks,
        pairs: pairs
            .iter()
            .map(|&(i, j)| PairDiff {
                a: schemes[i].scheme.key().to_string(),
                b: schemes[j].scheme.key().to_string(),
                bev: interval(i, j, 0),
                three_d: interval(i, j, 1),
            })
            .collect(),
    })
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
    fn weights_leave_one_block_out_for_every_vehicle() {
        let mut w = Vec::new();
        weights(50, 2, Some(1), &mut w);
        assert_eq!(w.len(), 100);
        for k in 0..2 {
            let v = &w[k * 50..(k + 1) * 50];
            assert!(v[..20].iter().all(|&x| x == 1));
            assert!(v[20..40].iter().all(|&x| x == 0));
            assert!(v[40..].iter().all(|&x| x == 1));
        }
        weights(50, 2, None, &mut w);
        assert_eq!(w, vec![1; 100]);
    }

    #[test]
    fn equal_schemes_give_zero_a_better_one_an_interval_above_zero() {
        let (n, k_n) = (200, 2);
        let good = frames(n, k_n, |t| t % 10 != 0);
        let poor = frames(n, k_n, |t| t % 2 == 0);
        let schemes = [
            SchemeMatches::new(Scheme::ThreeStage, &good, 0.7),
            SchemeMatches::new(Scheme::MaxScoreFusion, &poor, 0.7),
            SchemeMatches::new(Scheme::MeanFusion, &good, 0.7),
        ];
        let j = run(&schemes, n, k_n).unwrap();
        assert_eq!(
            (j.blocks, j.pairs.len()),
            (10, 2),
            "only the pairs whose schemes are there"
        );
        assert!(
            run(&schemes, BLOCK_FRAMES, k_n).is_none(),
            "one block: no spread"
        );
        let vs_max = &j.pairs[0];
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
        assert!(vs_max.bev.se > 0.0);
        assert!(
            vs_max.bev.excludes_zero() && vs_max.three_d.excludes_zero(),
            "{vs_max:?}"
        );
        let vs_mean = &j.pairs[1];
        assert_eq!((vs_mean.bev.diff, vs_mean.bev.se), (0.0, 0.0));
        assert_eq!(vs_mean.bev.replicates, vec![0.0; 10]);
        assert!(!vs_mean.bev.excludes_zero());
    }

    #[test]
    fn a_difference_that_varies_across_blocks_has_a_wider_interval() {
        // Same mean quality, but one scheme is better in half the blocks and worse in the
        // other half: its difference must not come out as certain.
        let (n, k_n) = (200, 1);
        let a = frames(n, k_n, |t| {
            if (t / 20) % 2 == 0 {
                t % 10 != 0
            } else {
                t % 2 == 0
            }
        });
        let b = frames(n, k_n, |t| {
            if (t / 20) % 2 == 0 {
                t % 2 == 0
            } else {
                t % 10 != 0
            }
        });
        let schemes = [
            SchemeMatches::new(Scheme::ThreeStage, &a, 0.7),
            SchemeMatches::new(Scheme::MaxScoreFusion, &b, 0.7),
        ];
        let d = run(&schemes, n, k_n).unwrap().pairs[0].bev.clone();
        assert!(!d.excludes_zero(), "{d:?}");
        assert!(d.se > 1.0, "{d:?}");
    }
}
