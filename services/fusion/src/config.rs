//! `[fusion]` section.

use invs_config::{FieldError, Validate, check_positive, check_range};
use serde::{Deserialize, Serialize};

/// How the three-stage fusion scores a fused object from its members' confidences p.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScoreRule {
    /// q = Σ γ·p with γ = p / Σp (the paper's q_m).
    #[default]
    WeightedMean,
    /// q = max p (what the authors' released code does).
    Max,
    /// q = 1 − Π(1 − p): independent votes, more members → more confident.
    NoisyOr,
    /// q = 1 − Π(1 − p·o), o = the gate's IoU (`average_gate`) of the member with the most
    /// confident one (1 for itself): a vote counts as much as it agrees with the box, so
    /// members that saw the object differently do not make a poor box confident.
    Agreement,
}

/// What DBSCAN measures between two world-frame objects (stage 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Association {
    /// The authors' clustering space without its seam: √(Δx² + Δy² + Δz² + Δl² + Δw² + Δh² + δ²)
    /// in metres and radians, δ = the axial heading difference in [0, π/2]. Boxes ~90° apart
    /// (length ↔ width) never share a cluster.
    #[default]
    Box,
    /// BEV centres only (the first system's rule).
    Centre,
}

impl Association {
    pub const ALL: [Association; 2] = [Association::Box, Association::Centre];

    pub fn name(self) -> &'static str {
        match self {
            Association::Box => "box",
            Association::Centre => "centre",
        }
    }
}

impl std::fmt::Display for Association {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Association {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Association::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| format!("unknown association '{s}' (expected box or centre)"))
    }
}

/// Which overlap the three-stage average's gate (`average_min_iou`) measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum AverageGate {
    /// Rotated IoU of the ground-plane footprints.
    #[default]
    #[serde(rename = "bev")]
    Bev,
    /// 3D IoU: a member whose height or ground level disagrees with the most confident one's
    /// stays out of the average even when the footprints agree.
    #[serde(rename = "3d")]
    ThreeD,
}

impl AverageGate {
    /// The name in config files.
    pub fn name(self) -> &'static str {
        match self {
            AverageGate::Bev => "bev",
            AverageGate::ThreeD => "3d",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// DBSCAN neighbourhood radius (m in the `association` distance), inclusive (`d ≤ eps`).
    pub eps_m: f64,
    /// The distance DBSCAN clusters with.
    pub association: Association,
    /// DBSCAN: neighbours (the point itself included) a core point needs. 1 = no noise.
    pub min_samples: u32,
    /// Pruning δ: drop a box whose 3D IoU with a kept, higher-scored box exceeds this.
    pub prune_iou: f64,
    /// Fused score of the three-stage method (the baselines have their own, fixed rules).
    pub score_rule: ScoreRule,
    /// Three-stage: only members whose BEV IoU with the cluster's most confident member is at
    /// least this enter the score-weighted average (and the score): a member ~40° off in
    /// heading is another estimate, not noise around the same box. 0 = every member (the
    /// paper's average).
    pub average_min_iou: f64,
    /// The overlap `average_min_iou` is measured in.
    pub average_gate: AverageGate,
    /// Objects with any size above this (m) are rejected as corrupt.
    pub max_box_size_m: f64,
    /// Objects whose centre has a coordinate beyond ±this (m), in the sender's or in the world
    /// frame, are rejected as corrupt.
    pub max_abs_coord_m: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            eps_m: 1.5,
            association: Association::Box,
            min_samples: 1,
            prune_iou: 0.1,
            score_rule: ScoreRule::WeightedMean,
            average_min_iou: 0.0,
            average_gate: AverageGate::Bev,
            max_box_size_m: 30.0,
            max_abs_coord_m: 100_000.0,
        }
    }
}

impl Validate for FusionConfig {
    fn validate(&self, s: &str) -> Result<(), FieldError> {
        check_positive(s, "eps_m", self.eps_m)?;
        check_range(s, "eps_m", self.eps_m, 1e-3, 100.0)?;
        check_range(s, "min_samples", self.min_samples, 1, 1000)?;
        check_range(s, "prune_iou", self.prune_iou, 0.0, 1.0)?;
        check_range(s, "average_min_iou", self.average_min_iou, 0.0, 1.0)?;
        check_positive(s, "max_box_size_m", self.max_box_size_m)?;
        check_range(s, "max_box_size_m", self.max_box_size_m, 0.1, 1000.0)?;
        check_positive(s, "max_abs_coord_m", self.max_abs_coord_m)?;
        check_range(s, "max_abs_coord_m", self.max_abs_coord_m, 1.0, 1e7)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_bad_values_name_the_field() {
        assert!(FusionConfig::default().validate("fusion").is_ok());
        let c = FusionConfig {
            eps_m: 0.0,
            ..Default::default()
        };
        assert_eq!(c.validate("fusion").unwrap_err().path, "fusion.eps_m");
        let c = FusionConfig {
            prune_iou: 1.5,
            ..Default::default()
        };
        assert_eq!(c.validate("fusion").unwrap_err().path, "fusion.prune_iou");
        let c = FusionConfig {
            max_abs_coord_m: f64::NAN,
            ..Default::default()
        };
        assert_eq!(
            c.validate("fusion").unwrap_err().path,
            "fusion.max_abs_coord_m"
        );
    }

    #[test]
    fn score_rule_names() {
        #[derive(Deserialize)]
        struct W {
            r: ScoreRule,
        }
        let w: W = serde_json::from_str(r#"{"r":"noisy-or"}"#).unwrap();
        assert_eq!(w.r, ScoreRule::NoisyOr);
        let w: W = serde_json::from_str(r#"{"r":"agreement"}"#).unwrap();
        assert_eq!(w.r, ScoreRule::Agreement);
        let w: W = serde_json::from_str(r#"{"r":"weighted-mean"}"#).unwrap();
        assert_eq!(w.r, ScoreRule::WeightedMean);
    }

    #[test]
    fn average_gate_names() {
        #[derive(Deserialize)]
        struct W {
            g: AverageGate,
        }
        let w: W = serde_json::from_str(r#"{"g":"3d"}"#).unwrap();
        assert_eq!(w.g, AverageGate::ThreeD);
        let w: W = serde_json::from_str(r#"{"g":"bev"}"#).unwrap();
        assert_eq!(w.g, AverageGate::Bev);
        assert!(serde_json::from_str::<W>(r#"{"g":"3D"}"#).is_err());
        for g in [AverageGate::Bev, AverageGate::ThreeD] {
            let json = format!(r#"{{"g":"{}"}}"#, g.name());
            assert_eq!(serde_json::from_str::<W>(&json).unwrap().g, g);
        }
    }
}
