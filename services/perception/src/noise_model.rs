//! The shipped detector's measured error model: object lists made from the truth a vehicle
//! could see, without running the network. **Synthetic load**: vehicles that publish such lists
//! exercise the edge (transport fan-in, fusion, FL) at fleet sizes whose detectors one machine
//! could not run; their lists imitate the detector's errors, they are not its output.
//!
//! The model is binned by range (BEV distance to the box centre) and by the coarse visible
//! fraction of `invs_sim::World::seen_by`; per bin it holds the detection probability and the
//! errors of the detections matched to truth: position along and across the line of sight and
//! in z, size ratios (l, w, h, detection / truth), yaw (the share of ~180° flips and the
//! residual after removing them) and the score. The errors are kept as measured hits, whole
//! (`hits`: up to [`FitOptions::max_hits_per_bin`] error vectors per bin, spread over the fit's
//! frames), and a sampled detection takes one of them: what made the detector's boxes good or
//! bad stays together — a badly placed box is also badly sized and scores low. Drawing each
//! error from its own distribution (independently, or through a Gaussian copula of their
//! normal scores) matched every histogram and still scored 4–11 AP points (BEV, IoU 0.7)
//! below the detector on the validation frames; the hits come within ~2 (the dependence is in
//! the errors' sizes, not their signs). False positives are counted per
//! frame by range, with their own size, height and score quantiles; they are drawn at uniform
//! bearings in the field of view. A bin with too few hits of its own carries its range row's
//! (or the whole fit's), and says so (`pooled`).
//!
//! The fit ([`NoiseModelFit`]) takes frames of (seen truth, detections), matches them like
//! `train --eval-only --errors` (nearest centre within [`MATCH_DISTANCE_M`], best score first)
//! and fills the bins; `invs-runtime fit-noise-model` feeds it the validation scenario.

mod fit;

pub use fit::{FitOptions, NoiseModelFit, match_detections};

use invs_geometry::{Box3d, Detection, wrap_angle_rad_f32};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::Distribution;
use serde::{Deserialize, Serialize};
use std::f32::consts::PI;
use std::path::{Path, PathBuf};

/// The file format's version; [`NoiseModel::load`] refuses any other.
pub const NOISE_MODEL_VERSION: u32 = 1;

/// A detection is on a truth box when its BEV centre is this close (as `detector_errors`).
pub const MATCH_DISTANCE_M: f32 = 2.0;

/// A heading error beyond this is a flip (the detector took the back for the front); the
/// residual is then the error less π.
pub const FLIP_THRESHOLD_RAD: f32 = 0.5 * PI;

/// One object the vehicle could see: its truth box (vehicle frame), range and visible share.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeenTruth {
    pub box_m: Box3d,
    pub range_m: f32,
    pub visible_fraction: f32,
}

/// Values at the model's `quantile_probs` (ascending): inverse-CDF sampling by linear
/// interpolation between them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Quantiles(pub Vec<f32>);

impl Quantiles {
    /// The value at probability `u` in [0, 1].
    pub fn at(&self, probs: &[f32], u: f32) -> f32 {
        let q = &self.0;
        if q.is_empty() {
            return 0.0;
        }
        let i = probs.partition_point(|&p| p <= u).clamp(1, q.len() - 1);
        let (p0, p1) = (probs[i - 1], probs[i]);
        let t = if p1 > p0 {
            ((u - p0) / (p1 - p0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        q[i - 1] + t * (q[i] - q[i - 1])
    }

    fn sample(&self, probs: &[f32], rng: &mut impl Rng) -> f32 {
        self.at(probs, rng.random::<f32>())
    }
}

/// Errors of the detections matched to truth in one bin (or pooled, see `pooled`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthBin {
    /// Truth boxes seen in this bin during the fit and how many had a detection on them.
    pub truth: u32,
    pub detected: u32,
    /// P(detection | seen truth in this bin), in [0, 1].
    pub p_detect: f32,
    /// `true` when the errors below are the range row's or the whole fit's (too few matches
    /// here).
    pub pooled: bool,
    /// Share of detections whose heading is off by more than 90° (the ~180° flips).
    pub p_flip: f32,
    /// The measured errors of this bin's hits, one [`Hit`] each.
    pub hits: Vec<Hit>,
}

/// One detection's measured error against its truth box: centre error along the line of sight
/// (away from the sensor positive), across it (to the left positive) and in z (m); length,
/// width and height ratios (detection / truth); the heading error after removing a flip (rad,
/// in [−π/2, π/2]); the score.
pub type Hit = [f32; HIT_FIELDS];

/// Entries of a [`Hit`].
pub const HIT_FIELDS: usize = 8;
/// Names of a [`Hit`]'s entries, in order (for errors and reports).
pub const HIT_NAMES: [&str; HIT_FIELDS] = [
    "along_m",
    "across_m",
    "dz_m",
    "l_ratio",
    "w_ratio",
    "h_ratio",
    "yaw_residual_rad",
    "score",
];
/// Each entry's allowed range.
const HIT_LIMITS: [(f32, f32); HIT_FIELDS] = [
    (-10.0, 10.0),
    (-10.0, 10.0),
    (-10.0, 10.0),
    (0.01, 20.0),
    (0.01, 20.0),
    (0.01, 20.0),
    (-0.5 * PI - 1e-3, 0.5 * PI + 1e-3),
    (0.0, 1.0),
];

/// Detections on no truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FalsePositives {
    /// Mean false positives per vehicle frame whose centre range falls in each range bin.
    pub per_frame_by_range: Vec<f32>,
    /// Their count in the fit (all ranges).
    pub count: u32,
    pub l_m: Quantiles,
    pub w_m: Quantiles,
    pub h_m: Quantiles,
    /// Centre z in the vehicle frame (m).
    pub z_m: Quantiles,
    pub score: Quantiles,
}

/// Where the fit came from (free text and counts, for the reader).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    pub config: String,
    pub weights: String,
    pub scenario_seed: u64,
    pub frames: String,
    pub vehicle_frames: u64,
}

/// The detector's measured error model (see the module doc).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseModel {
    pub version: u32,
    /// Says what the model is for: synthetic load.
    pub note: String,
    pub provenance: Provenance,
    pub match_distance_m: f32,
    /// The LiDAR's horizontal field of view (false positives are drawn inside it).
    pub fov_deg: f32,
    pub fov_center_deg: f32,
    /// Range bin edges (m), ascending from 0; a range beyond the last falls in the last bin.
    pub range_edges_m: Vec<f32>,
    /// Visible-fraction bin edges, ascending from 0 to above 1 (bin i is [e_i, e_i+1)).
    pub visibility_edges: Vec<f32>,
    /// The probabilities of every [`Quantiles`], ascending from 0 to 1.
    pub quantile_probs: Vec<f32>,
    /// `detections[r * (visibility_edges.len() - 1) + v]`: range bin r, visibility bin v.
    pub detections: Vec<TruthBin>,
    pub false_positives: FalsePositives,
}

/// Why a noise-model file cannot be used; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum NoiseModelError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Unreadable JSON, a missing or unknown field (serde names it, with line and column).
    #[error("{path}: {source}")]
    Parse {
        path: PathBuf,
        source: serde_json::Error,
    },
    #[error("{path}: version {found}, this build reads version {NOISE_MODEL_VERSION}")]
    Version { path: PathBuf, found: u32 },
    #[error("{path}: {field}: {reason}")]
    Invalid {
        path: PathBuf,
        field: String,
        reason: String,
    },
}

/// The bin of `x` among ascending `edges` (clamped to the first and last bin).
pub fn bin_of(edges: &[f32], x: f32) -> usize {
    let n = edges.len().saturating_sub(1).max(1);
    edges
        .partition_point(|&e| e <= x)
        .saturating_sub(1)
        .min(n - 1)
}

impl NoiseModel {
    pub fn range_bins(&self) -> usize {
        self.range_edges_m.len() - 1
    }

    pub fn visibility_bins(&self) -> usize {
        self.visibility_edges.len() - 1
    }

    /// The bin of a truth at `range_m` with `visible_fraction`.
    pub fn bin(&self, range_m: f32, visible_fraction: f32) -> &TruthBin {
        let r = bin_of(&self.range_edges_m, range_m);
        let v = bin_of(&self.visibility_edges, visible_fraction);
        &self.detections[r * self.visibility_bins() + v]
    }

    /// Reads and checks a model file.
    pub fn load(path: &Path) -> Result<Self, NoiseModelError> {
        let text = std::fs::read_to_string(path).map_err(|source| NoiseModelError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json(&text, path)
    }

    /// [`NoiseModel::load`] from text; `path` names it in errors.
    pub fn from_json(text: &str, path: &Path) -> Result<Self, NoiseModelError> {
        // The version first, so an old or new file says so rather than naming a field.
        #[derive(Deserialize)]
        struct Head {
            version: u32,
        }
        let parse = |source| NoiseModelError::Parse {
            path: path.to_path_buf(),
            source,
        };
        let head: Head = serde_json::from_str(text).map_err(parse)?;
        if head.version != NOISE_MODEL_VERSION {
            return Err(NoiseModelError::Version {
                path: path.to_path_buf(),
                found: head.version,
            });
        }
        let m: NoiseModel = serde_json::from_str(text).map_err(parse)?;
        m.validate()
            .map_err(|(field, reason)| NoiseModelError::Invalid {
                path: path.to_path_buf(),
                field,
                reason,
            })?;
        Ok(m)
    }

    /// Writes the model as pretty JSON.
    pub fn save(&self, path: &Path) -> Result<(), NoiseModelError> {
        let io = |source| NoiseModelError::Io {
            path: path.to_path_buf(),
            source,
        };
        let pretty =
            serde_json::to_string_pretty(self).map_err(|source| NoiseModelError::Parse {
                path: path.to_path_buf(),
                source,
            })?;
        let mut text = inline_number_arrays(&pretty);
        text.push('\n');
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        std::fs::write(path, text).map_err(io)
    }

    /// The checks of [`NoiseModel::load`]: (field, what is wrong).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, r: &str| Err((f.to_string(), r.to_string()));
        let edges = |name: &str, e: &[f32], last_above: f32| -> Result<(), (String, String)> {
            if e.len() < 2 {
                return bad(name, "needs at least two edges");
            }
            if e[0] != 0.0 {
                return bad(name, "must start at 0");
            }
            if !e.windows(2).all(|w| w[0] < w[1]) || e.iter().any(|x| !x.is_finite()) {
                return bad(name, "must be finite and strictly ascending");
            }
            if e[e.len() - 1] < last_above {
                return Err((
                    name.to_string(),
                    format!("must end at or above {last_above}"),
                ));
            }
            Ok(())
        };
        edges("range_edges_m", &self.range_edges_m, 1.0)?;
        edges("visibility_edges", &self.visibility_edges, 1.0)?;
        if self.visibility_edges[self.visibility_edges.len() - 1] <= 1.0 {
            return bad(
                "visibility_edges",
                "the last edge must lie above 1 (a fully visible object)",
            );
        }
        let p = &self.quantile_probs;
        if p.len() < 2 || p[0] != 0.0 || p[p.len() - 1] != 1.0 || !p.windows(2).all(|w| w[0] < w[1])
        {
            return bad("quantile_probs", "must ascend strictly from 0 to 1");
        }
        let unit = |f: String, x: f32| -> Result<(), (String, String)> {
            if (0.0..=1.0).contains(&x) {
                Ok(())
            } else {
                Err((f, format!("{x} is not a probability in [0, 1]")))
            }
        };
        let quant = |f: String, q: &Quantiles, lo: f32, hi: f32| -> Result<(), (String, String)> {
            if q.0.len() != p.len() {
                return Err((
                    f,
                    format!("has {} values, quantile_probs {}", q.0.len(), p.len()),
                ));
            }
            if !q.0.iter().all(|x| x.is_finite() && *x >= lo && *x <= hi) {
                return Err((f, format!("values must be finite within [{lo}, {hi}]")));
            }
            if !q.0.windows(2).all(|w| w[0] <= w[1]) {
                return Err((f, "values must not descend".into()));
            }
            Ok(())
        };
        let want = self.range_bins() * self.visibility_bins();
        if self.detections.len() != want {
            return Err((
                "detections".into(),
                format!("{} bins, the edges make {want}", self.detections.len()),
            ));
        }
        for (i, b) in self.detections.iter().enumerate() {
            let f = |n: &str| format!("detections[{i}].{n}");
            unit(f("p_detect"), b.p_detect)?;
            unit(f("p_flip"), b.p_flip)?;
            if b.detected > b.truth {
                return Err((f("detected"), "exceeds truth".into()));
            }
            if b.p_detect > 0.0 && b.hits.is_empty() {
                return Err((f("hits"), "empty, but p_detect > 0".into()));
            }
            for (h, hit) in b.hits.iter().enumerate() {
                for (v, ((lo, hi), name)) in hit.iter().zip(HIT_LIMITS.iter().zip(HIT_NAMES)) {
                    if !(v.is_finite() && v >= lo && v <= hi) {
                        return Err((
                            format!("detections[{i}].hits[{h}] ({name})"),
                            format!("{v} is outside [{lo}, {hi}]"),
                        ));
                    }
                }
            }
        }
        let fp = &self.false_positives;
        if fp.per_frame_by_range.len() != self.range_bins() {
            return bad(
                "false_positives.per_frame_by_range",
                "needs one rate per range bin",
            );
        }
        if !fp
            .per_frame_by_range
            .iter()
            .all(|x| x.is_finite() && *x >= 0.0 && *x < 1000.0)
        {
            return bad(
                "false_positives.per_frame_by_range",
                "rates must be finite, >= 0 and < 1000",
            );
        }
        let f = |n: &str| format!("false_positives.{n}");
        for (n, q) in [("l_m", &fp.l_m), ("w_m", &fp.w_m), ("h_m", &fp.h_m)] {
            quant(f(n), q, 0.01, 30.0)?;
        }
        quant(f("z_m"), &fp.z_m, -30.0, 30.0)?;
        quant(f("score"), &fp.score, 0.0, 1.0)?;
        if !self.match_distance_m.is_finite() || self.match_distance_m <= 0.0 {
            return bad("match_distance_m", "must be > 0");
        }
        if !self.fov_deg.is_finite() || self.fov_deg <= 0.0 || self.fov_deg > 360.0 {
            return bad("fov_deg", "must be in (0, 360]");
        }
        Ok(())
    }

    /// A detector's list for the truth in `seen` (vehicle frame), into `out` (cleared first):
    /// each seen object detected with its bin's probability, its box moved by the bin's
    /// errors, and false positives by range. The same `seen` and `seed` give the same list;
    /// allocates nothing once `out` has grown. Scores lie in (0, 1].
    pub fn sample(&self, seen: &[SeenTruth], seed: u64, out: &mut Vec<Detection>) {
        out.clear();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let probs = &self.quantile_probs[..];
        for s in seen {
            let b = self.bin(s.range_m, s.visible_fraction);
            if rng.random::<f32>() >= b.p_detect {
                continue;
            }
            let t = &s.box_m;
            let r = t.center_m.truncate().length();
            let u_los = if r > 1e-3 {
                t.center_m.truncate() / r
            } else {
                glam::Vec2::X
            };
            let n = glam::Vec2::new(-u_los.y, u_los.x);
            let Some(hit) = pick(&b.hits, &mut rng) else {
                continue;
            };
            let [along, across, dz, l, w, h, yaw_residual, score] = *hit;
            let c = t.center_m.truncate() + u_los * along + n * across;
            let size = glam::Vec3::new(t.size_m.x * l, t.size_m.y * w, t.size_m.z * h)
                .max(glam::Vec3::splat(0.1));
            let flip = if rng.random::<f32>() < b.p_flip {
                PI
            } else {
                0.0
            };
            let yaw = wrap_angle_rad_f32(t.yaw_rad + flip + yaw_residual);
            out.push(Detection::new(
                Box3d::new(glam::Vec3::new(c.x, c.y, t.center_m.z + dz), size, yaw),
                clamp_score(score),
            ));
        }
        let fp = &self.false_positives;
        let half = 0.5 * self.fov_deg.to_radians();
        let center = self.fov_center_deg.to_radians();
        for (r, &rate) in fp.per_frame_by_range.iter().enumerate() {
            if rate <= 0.0 {
                continue;
            }
            let count = poisson(rate, &mut rng);
            let (r0, r1) = (self.range_edges_m[r], self.range_edges_m[r + 1]);
            for _ in 0..count {
                let range = r0 + (r1 - r0) * rng.random::<f32>();
                let bearing = center + half * (2.0 * rng.random::<f32>() - 1.0);
                let size = glam::Vec3::new(
                    fp.l_m.sample(probs, &mut rng),
                    fp.w_m.sample(probs, &mut rng),
                    fp.h_m.sample(probs, &mut rng),
                )
                .max(glam::Vec3::splat(0.1));
                let yaw = wrap_angle_rad_f32(2.0 * PI * rng.random::<f32>());
                let z = fp.z_m.sample(probs, &mut rng);
                let score = fp.score.sample(probs, &mut rng);
                out.push(Detection::new(
                    Box3d::new(
                        glam::Vec3::new(range * bearing.cos(), range * bearing.sin(), z),
                        size,
                        yaw,
                    ),
                    clamp_score(score),
                ));
            }
        }
    }
}

/// A Poisson draw of mean `lambda` (rand_distr's; 0 for a mean ≤ 0 or not finite, which
/// rand_distr refuses).
pub fn poisson(lambda: f32, rng: &mut impl Rng) -> u32 {
    match rand_distr::Poisson::new(f64::from(lambda)) {
        Ok(d) => d.sample(rng).min(f64::from(u32::MAX)) as u32,
        Err(_) => 0,
    }
}

/// Pretty JSON with every array of plain numbers on one line (a hit, the bin edges), so the
/// file reads one hit per line instead of one number per line.
fn inline_number_arrays(pretty: &str) -> String {
    let lines: Vec<&str> = pretty.lines().collect();
    let is_number = |l: &str| {
        let t = l.trim().trim_end_matches(',');
        !t.is_empty() && t.parse::<f64>().is_ok()
    };
    let mut out = String::with_capacity(pretty.len());
    let mut i = 0;
    while i < lines.len() {
        let line = lines[i];
        if line.trim_end().ends_with('[') {
            // Only numbers up to the closing bracket?
            let mut j = i + 1;
            while j < lines.len() && is_number(lines[j]) {
                j += 1;
            }
            if j > i + 1 && j < lines.len() && lines[j].trim().trim_end_matches(',') == "]" {
                out.push_str(line.trim_end());
                let nums: Vec<&str> = lines[i + 1..j]
                    .iter()
                    .map(|l| l.trim().trim_end_matches(','))
                    .collect();
                out.push_str(&nums.join(", "));
                out.push_str(lines[j].trim());
                out.push('\n');
                i = j + 1;
                continue;
            }
        }
        out.push_str(line);
        out.push('\n');
        i += 1;
    }
    out.pop();
    out
}

/// One of `hits`, uniformly.
fn pick<'a>(hits: &'a [Hit], rng: &mut impl Rng) -> Option<&'a Hit> {
    if hits.is_empty() {
        None
    } else {
        Some(&hits[rng.random_range(0..hits.len())])
    }
}

/// A score in (0, 1], as the detector's sigmoid gives.
fn clamp_score(s: f32) -> f32 {
    if s.is_finite() {
        s.clamp(1e-3, 1.0)
    } else {
        1e-3
    }
}

#[cfg(test)]
mod tests;
