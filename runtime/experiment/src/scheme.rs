//! Scheme names, once. A fusion method is [`invs_fusion::Method`] (spelled as in the config
//! and the CLI: `three-stage`, `mean`, `max-score`); [`Fusion`] adds "no fusion" (`none`, the
//! CLI's `fuse --method none`); [`Scheme`] is the paper's comparison — which model's detections
//! and which [`Fusion`] — spelled as the keys of `results.json` (`no_fusion`, `three_stage`,
//! …, fixed by the results already published).

use invs_fusion::Method;

/// Which map a vehicle ends up with on one set of local maps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Fusion {
    /// Its own detections only.
    None,
    /// The global map of this fusion method, in its frame.
    Method(Method),
}

impl Fusion {
    /// No fusion, then the baselines and the paper's method.
    pub const ALL: [Fusion; 4] = [
        Fusion::None,
        Fusion::Method(Method::Mean),
        Fusion::Method(Method::MaxScore),
        Fusion::Method(Method::ThreeStage),
    ];

    pub fn name(self) -> &'static str {
        match self {
            Fusion::None => "none",
            Fusion::Method(m) => m.name(),
        }
    }
}

impl std::fmt::Display for Fusion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Fusion {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "none" {
            return Ok(Fusion::None);
        }
        s.parse::<Method>().map(Fusion::Method).map_err(|_| {
            format!("unknown fusion '{s}' (expected none, three-stage, mean or max-score)")
        })
    }
}

/// The detector whose local maps a scheme uses: index into the experiment's model list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Model {
    Pretrained = 0,
    PerfectFl = 1,
    Edfl = 2,
}

impl Model {
    pub fn index(self) -> usize {
        self as usize
    }
}

/// The eight schemes of the paper's comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scheme {
    NoFusion,
    Edfl,
    PerfectFl,
    MeanFusion,
    MaxScoreFusion,
    ThreeStage,
    PerfectFlFusion,
    EdflFusion,
}

impl Scheme {
    /// In the paper's order.
    pub const ALL: [Scheme; 8] = [
        Scheme::NoFusion,
        Scheme::Edfl,
        Scheme::PerfectFl,
        Scheme::MeanFusion,
        Scheme::MaxScoreFusion,
        Scheme::ThreeStage,
        Scheme::PerfectFlFusion,
        Scheme::EdflFusion,
    ];

    /// The three fusion methods on the pretrained model's maps (the pose-noise sweep and the
    /// methods compared on the perfect-FL maps).
    pub const FUSION_METHODS: [Scheme; 3] = [
        Scheme::MeanFusion,
        Scheme::MaxScoreFusion,
        Scheme::ThreeStage,
    ];

    /// The key in `results.json`.
    pub fn key(self) -> &'static str {
        match self {
            Scheme::NoFusion => "no_fusion",
            Scheme::Edfl => "edfl",
            Scheme::PerfectFl => "perfect_fl",
            Scheme::MeanFusion => "mean_fusion",
            Scheme::MaxScoreFusion => "max_score_fusion",
            Scheme::ThreeStage => "three_stage",
            Scheme::PerfectFlFusion => "perfect_fl_fusion",
            Scheme::EdflFusion => "edfl_fusion",
        }
    }

    /// The name in tables and figures.
    pub fn label(self) -> &'static str {
        match self {
            Scheme::NoFusion => "No fusion / no FL",
            Scheme::Edfl => "EDFL",
            Scheme::PerfectFl => "Perfect FL",
            Scheme::MeanFusion => "Mean fusion",
            Scheme::MaxScoreFusion => "Max-score fusion",
            Scheme::ThreeStage => "Three-stage fusion",
            Scheme::PerfectFlFusion => "Perfect-FL fusion",
            Scheme::EdflFusion => "EDFL fusion",
        }
    }

    /// The key in `results.json`'s `fusion_on_perfect_fl` of this fused scheme's method run on
    /// the perfect-FL maps (`three_stage_perfect_fl`, …).
    pub fn on_perfect_fl_key(self) -> String {
        format!("{}_perfect_fl", self.key())
    }

    pub fn model(self) -> Model {
        match self {
            Scheme::NoFusion | Scheme::MeanFusion | Scheme::MaxScoreFusion | Scheme::ThreeStage => {
                Model::Pretrained
            }
            Scheme::PerfectFl | Scheme::PerfectFlFusion => Model::PerfectFl,
            Scheme::Edfl | Scheme::EdflFusion => Model::Edfl,
        }
    }

    pub fn fusion(self) -> Fusion {
        match self {
            Scheme::NoFusion | Scheme::Edfl | Scheme::PerfectFl => Fusion::None,
            Scheme::MeanFusion => Fusion::Method(Method::Mean),
            Scheme::MaxScoreFusion => Fusion::Method(Method::MaxScore),
            Scheme::ThreeStage | Scheme::PerfectFlFusion | Scheme::EdflFusion => {
                Fusion::Method(Method::ThreeStage)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn results_keys_stay_as_published() {
        let keys: Vec<&str> = Scheme::ALL.iter().map(|s| s.key()).collect();
        assert_eq!(
            keys,
            [
                "no_fusion",
                "edfl",
                "perfect_fl",
                "mean_fusion",
                "max_score_fusion",
                "three_stage",
                "perfect_fl_fusion",
                "edfl_fusion"
            ]
        );
        for s in Scheme::FUSION_METHODS {
            assert_eq!(s.model(), Model::Pretrained);
            assert!(matches!(s.fusion(), Fusion::Method(_)));
        }
    }

    #[test]
    fn fusion_is_spelled_as_the_cli_and_the_config() {
        for f in Fusion::ALL {
            assert_eq!(f.name().parse::<Fusion>(), Ok(f));
        }
        assert_eq!(
            Fusion::Method(Method::ThreeStage).to_string(),
            "three-stage"
        );
        assert!("three_stage".parse::<Fusion>().is_err());
    }
}
