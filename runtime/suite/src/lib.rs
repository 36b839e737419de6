//! The paper's claims over several test scenarios (DESIGN.md §8, issue 29): a suite file names
//! the settings (scenario files) and the test seeds; every (setting, seed) runs the experiment
//! once (`--set scenario.seed=S`), into `DIR/<setting>/seed<S>/`; `suite.json` and `suite.md`
//! pool each claim's paired difference over the seeds of a setting.
//!
//! # The interval: scenarios, then frame blocks
//!
//! Scenario s gives a − b as its R40 difference d_s (AP points, all vehicles) and the
//! delete-one-block jackknife standard error σ_s of that difference over its test frames
//! ([`invs_experiment::jackknife`], blocks of consecutive frames, paired: both schemes lose the same
//! block). The pooled difference is the plain mean D = Σ d_s / S: every test scenario counts
//! the same, as the paper's "all vehicles" pools vehicles. Its 95 % interval is
//! D ± max(t(S−1) · SE_between, 1.96 · SE_within), where
//!
//! - SE_between = sd(d_s) / √S, with Student's t on S − 1 degrees of freedom: each d_s carries
//!   its scenario's own effect *and* its frame noise, so the spread of the d_s over scenarios
//!   estimates both at once (the two-stage sampling result) — the interval speaks for scenarios
//!   like these, not only for these five;
//! - SE_within = √(Σ σ_s²) / S: frame noise alone, known from each scenario's jackknife. Five
//!   scenarios estimate SE_between poorly; when they happen to agree more closely than their
//!   own frames allow, the frame noise is the floor (the idea of the modified Knapp–Hartung
//!   interval of random-effects meta-analysis, here with equal weights).
//!
//! In simulation (five scenarios, known truth; the test `the_interval_covers_the_truth`) this
//! covers the true mean difference 95–98 % of the time, from pure frame noise to a scenario
//! spread four times the frame noise.
//!
//! Why not a two-level bootstrap (resample scenarios, then blocks within each): with five
//! scenarios a resample can only recombine five values, and a percentile interval of their mean
//! is too narrow by √(4/5) and by the normal-vs-t quantile (≈ 2.78 vs 1.96 at 4 degrees of
//! freedom) — it would call claims held that five scenarios cannot carry. Within a scenario a
//! resample of frames inflates AP (see [`invs_experiment::jackknife`]). Deterministic, no seed needed.
//!
//! # Verdicts
//!
//! "a beats b" holds in a view (BEV or 3D) where the interval lies above 0, is a tie where it
//! holds 0, fails where it lies below. "Close" (EDFL fusion vs perfect-FL fusion) holds where
//! the interval lies inside ±[`CLOSE_MARGIN_POINTS`], fails where it lies wholly outside, else
//! tie. A pair whose BEV and 3D verdicts differ is **mixed**: a method that wins in one view and
//! not in the other has not won (DESIGN.md §8). A claim of several pairs ("beats mean and
//! max-score"): fails if one of its pairs fails, holds if all hold, else mixed if one is mixed,
//! else tie. Fewer than two scenarios: **not judged** (no claim is called held on one).

pub mod ladder;

use indicatif::{MultiProgress, ProgressDrawTarget, TermLike};
use invs_experiment::report::{self, Results};
use invs_experiment::scheme::Scheme::{self, *};
use invs_scenario::{Config, Override};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// "EDFL fusion comes close to perfect-FL fusion": within this many AP points (the margin
/// results.md's claim 4 uses on one scenario).
pub const CLOSE_MARGIN_POINTS: f64 = 5.0;

/// A suite file that cannot be used; `field` is the dotted path in the file.
#[derive(Debug, thiserror::Error)]
pub enum SuiteError {
    #[error("reading suite file {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("suite file {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("suite file {path}: {field}: {message}")]
    Invalid {
        path: PathBuf,
        field: String,
        message: String,
    },
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteFile {
    suite: SuiteSection,
    setting: Vec<Setting>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct SuiteSection {
    name: String,
    seeds: Vec<u64>,
    #[serde(default)]
    reserved_seeds: Vec<u64>,
}

/// One setting: a scenario file whose experiment runs on every seed of the suite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Setting {
    /// Folder name under the output folder: letters, digits, `_` and `-`.
    pub name: String,
    /// The scenario file, as `--config` takes it.
    pub config: PathBuf,
}

/// A parsed and validated suite file.
#[derive(Debug, Clone, PartialEq)]
pub struct Suite {
    pub path: PathBuf,
    pub name: String,
    /// The test seeds, in file order.
    pub seeds: Vec<u64>,
    /// Seeds that made training or validation data: none of them may be a test seed.
    pub reserved_seeds: Vec<u64>,
    pub settings: Vec<Setting>,
}

impl Suite {
    pub fn load(path: &Path) -> Result<Suite, SuiteError> {
        let text = std::fs::read_to_string(path).map_err(|source| SuiteError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    pub fn from_toml_str(text: &str, path: &Path) -> Result<Suite, SuiteError> {
        let f: SuiteFile = toml::from_str(text).map_err(|e| SuiteError::Parse {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let s = Suite {
            path: path.to_path_buf(),
            name: f.suite.name,
            seeds: f.suite.seeds,
            reserved_seeds: f.suite.reserved_seeds,
            settings: f.setting,
        };
        s.validate()?;
        Ok(s)
    }

    fn invalid(&self, field: impl Into<String>, message: impl Into<String>) -> SuiteError {
        SuiteError::Invalid {
            path: self.path.clone(),
            field: field.into(),
            message: message.into(),
        }
    }

    fn validate(&self) -> Result<(), SuiteError> {
        if self.name.trim().is_empty() {
            return Err(self.invalid("suite.name", "must not be empty"));
        }
        if self.seeds.is_empty() {
            return Err(self.invalid("suite.seeds", "lists no seed"));
        }
        let mut seen = BTreeSet::new();
        for (i, s) in self.seeds.iter().enumerate() {
            if !seen.insert(*s) {
                return Err(
                    self.invalid(format!("suite.seeds[{i}]"), format!("{s} is listed twice"))
                );
            }
            if self.reserved_seeds.contains(s) {
                return Err(self.invalid(
                    format!("suite.seeds[{i}]"),
                    format!("{s} is one of suite.reserved_seeds (training or validation data), not a test seed"),
                ));
            }
        }
        if self.settings.is_empty() {
            return Err(self.invalid("setting", "no [[setting]] table"));
        }
        let mut names = BTreeSet::new();
        for (i, st) in self.settings.iter().enumerate() {
            let ok = !st.name.is_empty()
                && st
                    .name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
            if !ok {
                return Err(self.invalid(
                    format!("setting[{i}].name"),
                    format!(
                        "'{}' must be letters, digits, '_' or '-' (it names a folder)",
                        st.name
                    ),
                ));
            }
            if !names.insert(st.name.as_str()) {
                return Err(self.invalid(
                    format!("setting[{i}].name"),
                    format!("'{}' is used twice", st.name),
                ));
            }
            if st.config.as_os_str().is_empty() {
                return Err(self.invalid(format!("setting[{i}].config"), "must not be empty"));
            }
        }
        Ok(())
    }

    /// The suite restricted to `settings` (by name) and `seeds` (both in the suite's order);
    /// `None` keeps all. A name or seed that is not in the file is an error: a subset may not
    /// bring in a seed that was not fixed beforehand.
    pub fn select(
        &self,
        settings: Option<&[String]>,
        seeds: Option<&[u64]>,
    ) -> Result<Suite, SuiteError> {
        let mut s = self.clone();
        if let Some(want) = settings {
            if let Some(n) = want
                .iter()
                .find(|n| !self.settings.iter().any(|x| &x.name == *n))
            {
                let have: Vec<&str> = self.settings.iter().map(|x| x.name.as_str()).collect();
                return Err(self.invalid(
                    "setting",
                    format!(
                        "--settings {n}: no such setting (the file has {})",
                        have.join(", ")
                    ),
                ));
            }
            s.settings.retain(|x| want.contains(&x.name));
        }
        if let Some(want) = seeds {
            if let Some(n) = want.iter().find(|n| !self.seeds.contains(n)) {
                return Err(self.invalid(
                    "suite.seeds",
                    format!(
                        "--seeds {n}: not a test seed of this suite ({:?})",
                        self.seeds
                    ),
                ));
            }
            s.seeds.retain(|x| want.contains(x));
        }
        Ok(s)
    }
}

// ---------------------------------------------------------------------------------------------
// Statistics.

/// Student's t, 97.5 % quantile, `df` degrees of freedom (≥ 1).
pub fn t975(df: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match df {
        0 => f64::INFINITY,
        1..=30 => T[df - 1],
        _ => {
            // Cornish–Fisher expansion around the normal quantile; < 0.001 off beyond 30.
            let (z, n) = (1.959_964_f64, df as f64);
            z + (z.powi(3) + z) / (4.0 * n)
                + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * n * n)
        }
    }
}

/// One scenario's a − b in one view: the R40 difference and its jackknife standard error (AP
/// points).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScenarioDiff {
    pub diff: f64,
    pub se: f64,
}

/// The pooled difference over scenarios and its 95 % interval (module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pooled {
    pub diff: f64,
    pub lo: f64,
    pub hi: f64,
    /// sd over scenarios / √S; `None` with one scenario.
    pub se_between: Option<f64>,
    /// √(Σ σ_s²) / S.
    pub se_within: f64,
    pub scenarios: usize,
}

/// Pools `d` (one entry per scenario); `None` when empty.
pub fn pool(d: &[ScenarioDiff]) -> Option<Pooled> {
    if d.is_empty() {
        return None;
    }
    let n = d.len() as f64;
    let diff = d.iter().map(|x| x.diff).sum::<f64>() / n;
    let se_within = d.iter().map(|x| x.se * x.se).sum::<f64>().sqrt() / n;
    let se_between = (d.len() >= 2).then(|| {
        let var = d.iter().map(|x| (x.diff - diff).powi(2)).sum::<f64>() / (n - 1.0);
        (var / n).sqrt()
    });
    let half = se_between
        .map_or(0.0, |b| t975(d.len() - 1) * b)
        .max(1.96 * se_within);
    Some(Pooled {
        diff,
        lo: diff - half,
        hi: diff + half,
        se_between,
        se_within,
        scenarios: d.len(),
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    Holds,
    Tie,
    Fails,
    /// BEV and 3D disagree.
    Mixed,
    /// Fewer than two scenarios, or a scenario without this pair.
    NotJudged,
}

impl Verdict {
    pub fn word(self) -> &'static str {
        match self {
            Verdict::Holds => "holds",
            Verdict::Tie => "tie",
            Verdict::Fails => "fails",
            Verdict::Mixed => "mixed",
            Verdict::NotJudged => "not judged",
        }
    }

    /// A pair's verdict from its two views.
    pub fn of_views(bev: Verdict, three_d: Verdict) -> Verdict {
        if bev == Verdict::NotJudged || three_d == Verdict::NotJudged {
            Verdict::NotJudged
        } else if bev == three_d {
            bev
        } else {
            Verdict::Mixed
        }
    }

    /// A claim's verdict from its pairs' (module docs).
    pub fn of_pairs(pairs: &[Verdict]) -> Verdict {
        if pairs.is_empty() || pairs.contains(&Verdict::NotJudged) {
            Verdict::NotJudged
        } else if pairs.contains(&Verdict::Fails) {
            Verdict::Fails
        } else if pairs.iter().all(|&v| v == Verdict::Holds) {
            Verdict::Holds
        } else if pairs.contains(&Verdict::Mixed) {
            Verdict::Mixed
        } else {
            Verdict::Tie
        }
    }
}

/// What a claim says about its pairs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kind {
    /// a beats b.
    Beats,
    /// a and b within ±margin AP points.
    Close { margin_points: f64 },
}

impl Kind {
    /// The verdict of one view's pooled interval.
    pub fn verdict(self, p: Option<&Pooled>) -> Verdict {
        let Some(p) = p.filter(|p| p.scenarios >= 2) else {
            return Verdict::NotJudged;
        };
        match self {
            Kind::Beats if p.lo > 0.0 => Verdict::Holds,
            Kind::Beats if p.hi < 0.0 => Verdict::Fails,
            Kind::Beats => Verdict::Tie,
            Kind::Close { margin_points: m } if p.lo > -m && p.hi < m => Verdict::Holds,
            Kind::Close { margin_points: m } if p.lo >= m || p.hi <= -m => Verdict::Fails,
            Kind::Close { .. } => Verdict::Tie,
        }
    }
}

/// One claim of the paper and the pairs (a, b) it compares.
#[derive(Debug, Clone)]
pub struct ClaimSpec {
    pub id: &'static str,
    pub text: &'static str,
    pub pairs: &'static [(Scheme, Scheme)],
    pub kind: Kind,
}

/// The claims results.md's "The paper's claims, checked" checks on one scenario (1–4; the
/// radar's ordering, 5, has no difference to pool).
pub const CLAIMS: [ClaimSpec; 6] = [
    ClaimSpec {
        id: "1",
        text: "Three-stage fusion beats mean and max-score fusion",
        pairs: &[(ThreeStage, MeanFusion), (ThreeStage, MaxScoreFusion)],
        kind: Kind::Beats,
    },
    ClaimSpec {
        id: "2a",
        text: "EDFL beats no FL",
        pairs: &[(Edfl, NoFusion)],
        kind: Kind::Beats,
    },
    ClaimSpec {
        id: "2b",
        text: "Perfect FL beats no FL",
        pairs: &[(PerfectFl, NoFusion)],
        kind: Kind::Beats,
    },
    ClaimSpec {
        id: "3a",
        text: "Perfect-FL fusion beats every other scheme",
        pairs: &[
            (PerfectFlFusion, ThreeStage),
            (PerfectFlFusion, MaxScoreFusion),
            (PerfectFlFusion, MeanFusion),
            (PerfectFlFusion, PerfectFl),
            (PerfectFlFusion, Edfl),
            (PerfectFlFusion, NoFusion),
        ],
        kind: Kind::Beats,
    },
    ClaimSpec {
        id: "3b",
        text: "EDFL fusion beats every other scheme",
        pairs: &[
            (EdflFusion, ThreeStage),
            (EdflFusion, MaxScoreFusion),
            (EdflFusion, MeanFusion),
            (EdflFusion, PerfectFl),
            (EdflFusion, Edfl),
            (EdflFusion, NoFusion),
        ],
        kind: Kind::Beats,
    },
    ClaimSpec {
        id: "4",
        text: "EDFL fusion comes close to perfect-FL fusion (within ±5 AP points)",
        pairs: &[(PerfectFlFusion, EdflFusion)],
        kind: Kind::Close {
            margin_points: CLOSE_MARGIN_POINTS,
        },
    },
];

// ---------------------------------------------------------------------------------------------
// suite.json.

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteReport {
    pub suite: String,
    pub file: String,
    /// How the intervals were made, in one line.
    pub method: String,
    pub settings: Vec<SettingReport>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SettingReport {
    pub name: String,
    pub config: String,
    pub seeds: Vec<u64>,
    /// In seed order.
    pub scenarios: Vec<ScenarioRow>,
    pub pairs: Vec<PairReport>,
    pub claims: Vec<ClaimReport>,
    /// Source · EDFL · perfect FL · oracle per scenario and the pooled closed gap (absent
    /// when no scenario ran the ladder).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ladder: Option<ladder::LadderSummary>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScenarioRow {
    pub seed: u64,
    /// Relative to the suite's output folder.
    pub dir: String,
    pub test_frames: String,
    pub wall_s: f64,
    /// Scheme → [AP_BEV, AP_3D] (R40 points), all vehicles.
    pub ap_all: BTreeMap<String, [Option<f64>; 2]>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewReport {
    /// One per scenario, in seed order; `None` where that results.json lacks the pair.
    pub per_scenario: Vec<Option<ScenarioDiff>>,
    /// `None` unless every scenario has the pair.
    pub pooled: Option<Pooled>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairReport {
    pub a: String,
    pub b: String,
    pub bev: ViewReport,
    pub three_d: ViewReport,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClaimPair {
    pub a: String,
    pub b: String,
    pub bev: Verdict,
    pub three_d: Verdict,
    pub verdict: Verdict,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClaimReport {
    pub id: String,
    pub claim: String,
    pub pairs: Vec<ClaimPair>,
    pub verdict: Verdict,
}

const METHOD: &str = "mean over scenarios of each scenario's R40 difference (all vehicles); 95 % \
    interval ± max(t(S-1) x sd/sqrt(S) over scenarios, 1.96 x sqrt(sum of the scenarios' \
    block-jackknife variances)/S); holds: above 0 in BEV and 3D";

fn view_of(results: &[&Results], a: &str, b: &str, three_d: bool) -> ViewReport {
    let per_scenario: Vec<Option<ScenarioDiff>> = results
        .iter()
        .map(|r| {
            let p = r
                .jackknife
                .as_ref()?
                .pairs
                .iter()
                .find(|p| p.a == a && p.b == b)?;
            let d = if three_d { &p.three_d } else { &p.bev };
            Some(ScenarioDiff {
                diff: d.diff,
                se: d.se,
            })
        })
        .collect();
    let all: Option<Vec<ScenarioDiff>> = per_scenario.iter().copied().collect();
    ViewReport {
        pooled: all.as_deref().and_then(pool),
        per_scenario,
    }
}

/// The pooled claims of one setting from its scenarios' results (`(seed, results)`, in seed
/// order).
pub fn setting_report(
    setting: &Setting,
    config: &str,
    scenarios: &[(u64, Results)],
) -> SettingReport {
    let results: Vec<&Results> = scenarios.iter().map(|(_, r)| r).collect();
    let mut pairs: Vec<PairReport> = Vec::new();
    for c in &CLAIMS {
        for (a, b) in c.pairs {
            if pairs.iter().any(|p| p.a == a.key() && p.b == b.key()) {
                continue;
            }
            pairs.push(PairReport {
                a: a.key().into(),
                b: b.key().into(),
                bev: view_of(&results, a.key(), b.key(), false),
                three_d: view_of(&results, a.key(), b.key(), true),
            });
        }
    }
    let claims = CLAIMS
        .iter()
        .map(|c| {
            let cp: Vec<ClaimPair> = c
                .pairs
                .iter()
                .map(|(a, b)| {
                    let p = pairs
                        .iter()
                        .find(|p| p.a == a.key() && p.b == b.key())
                        .expect("every claim's pair is in the table");
                    let bev = c.kind.verdict(p.bev.pooled.as_ref());
                    let three_d = c.kind.verdict(p.three_d.pooled.as_ref());
                    ClaimPair {
                        a: p.a.clone(),
                        b: p.b.clone(),
                        bev,
                        three_d,
                        verdict: Verdict::of_views(bev, three_d),
                    }
                })
                .collect();
            ClaimReport {
                id: c.id.into(),
                claim: c.text.into(),
                verdict: Verdict::of_pairs(&cp.iter().map(|p| p.verdict).collect::<Vec<_>>()),
                pairs: cp,
            }
        })
        .collect();
    let rows = scenarios
        .iter()
        .map(|(seed, r)| ScenarioRow {
            seed: *seed,
            dir: scenario_dir(setting, *seed),
            test_frames: r.run.test_frames.clone(),
            wall_s: r.run.timings.total_s,
            ap_all: Scheme::ALL
                .iter()
                .map(|s| {
                    let e = r.schemes.get(s.key()).and_then(|m| m.get("all"));
                    let pts = |v: Option<f64>| v.map(|x| 100.0 * x);
                    (
                        s.key().to_string(),
                        [
                            pts(e.and_then(|e| e.bev_r40)),
                            pts(e.and_then(|e| e.three_d_r40)),
                        ],
                    )
                })
                .collect(),
        })
        .collect();
    SettingReport {
        name: setting.name.clone(),
        config: config.to_string(),
        seeds: scenarios.iter().map(|(s, _)| *s).collect(),
        scenarios: rows,
        pairs,
        claims,
        ladder: ladder::summary(scenarios),
    }
}

/// `<setting>/seed<S>`, the scenario's folder under the suite's output folder.
pub fn scenario_dir(setting: &Setting, seed: u64) -> String {
    format!("{}/seed{seed}", setting.name)
}

// ---------------------------------------------------------------------------------------------
// suite.md.

fn label(key: &str) -> &str {
    Scheme::ALL
        .iter()
        .find(|s| s.key() == key)
        .map_or(key, |s| s.label())
}

fn interval(p: Option<&Pooled>) -> String {
    p.map_or("–".into(), |p| {
        format!("{:+.2} [{:+.2}, {:+.2}]", p.diff, p.lo, p.hi)
    })
}

fn bold_if(v: Verdict) -> String {
    match v {
        Verdict::Holds | Verdict::Fails => format!("**{}**", v.word()),
        _ => v.word().to_string(),
    }
}

pub fn markdown(r: &SuiteReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# The paper's claims over the test scenarios: {}\n",
        r.suite
    );
    let _ = writeln!(
        s,
        "`invs-runtime experiment --suite {}`: every setting's experiment on every test seed \
         (`--set scenario.seed=S`), each in `<setting>/seed<S>/` with its own results.md. For \
         each claim, the pooled paired difference a − b in AP points (R40, IoU 0.7, all \
         vehicles): the mean over the scenarios of each scenario's difference, with a 95 % \
         interval over scenarios and frame blocks — ± max(t(S−1) · SE over scenarios, 1.96 · SE \
         of the test frames), where the second is each scenario's delete-one-block jackknife \
         (blocks of consecutive test frames, both schemes losing the same block) pooled; see \
         the invs-suite crate's documentation (`runtime/suite/src/lib.rs`) for why. A claim **holds** where the interval lies above 0 in \
         BEV and in 3D, is a tie where it holds 0, **fails** where it lies below; mixed where \
         BEV and 3D disagree; \"close\" holds where the interval lies inside ±{} points. A claim \
         of several pairs fails if one fails and holds if all hold. One scenario is not judged.\n",
        r.file, CLOSE_MARGIN_POINTS
    );
    // Overview: claims × settings.
    let _ = write!(s, "| claim |");
    for st in &r.settings {
        let _ = write!(s, " {} ({} scenarios) |", st.name, st.scenarios.len());
    }
    let _ = writeln!(s);
    let _ = writeln!(s, "|---|{}", "---|".repeat(r.settings.len()));
    for (i, c) in CLAIMS.iter().enumerate() {
        let _ = write!(s, "| {}. {} |", c.id, c.text);
        for st in &r.settings {
            let _ = write!(
                s,
                " {} |",
                st.claims.get(i).map_or("–".into(), |c| bold_if(c.verdict))
            );
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(s);
    for st in &r.settings {
        setting_md(&mut s, st);
    }
    s
}

fn setting_md(s: &mut String, st: &SettingReport) {
    let seeds: Vec<String> = st.seeds.iter().map(|x| x.to_string()).collect();
    let _ = writeln!(
        s,
        "## Setting `{}` (`{}`), seeds {}\n",
        st.name,
        st.config,
        seeds.join(", ")
    );
    claims_md(s, st);
    ap_per_scenario_md(s, st);
    for three_d in [false, true] {
        diffs_per_scenario_md(s, st, three_d);
    }
    if let Some(l) = &st.ladder {
        ladder::markdown(s, l);
    }
    let wall: f64 = st.scenarios.iter().map(|r| r.wall_s).sum();
    let _ = writeln!(
        s,
        "Test frames {} per scenario; the experiments' wall time {:.0} s in all.\n",
        st.scenarios.first().map_or("–", |r| r.test_frames.as_str()),
        wall
    );
}

/// Each claim's pairs with their pooled intervals and verdicts.
fn claims_md(s: &mut String, st: &SettingReport) {
    let _ = writeln!(s, "### Claims\n");
    let _ = writeln!(
        s,
        "| claim | a − b | AP_BEV [95 %] | AP_3D [95 %] | pair | claim |"
    );
    let _ = writeln!(s, "|---|---|---:|---:|---|---|");
    for c in &st.claims {
        for (i, p) in c.pairs.iter().enumerate() {
            let pr = st.pairs.iter().find(|x| x.a == p.a && x.b == p.b);
            let _ = writeln!(
                s,
                "| {} | {} − {} | {} | {} | {} | {} |",
                if i == 0 {
                    format!("{}. {}", c.id, c.claim)
                } else {
                    String::new()
                },
                label(&p.a),
                label(&p.b),
                interval(pr.and_then(|x| x.bev.pooled.as_ref())),
                interval(pr.and_then(|x| x.three_d.pooled.as_ref())),
                if p.bev == p.three_d {
                    p.verdict.word().to_string()
                } else {
                    format!(
                        "{} (BEV {}, 3D {})",
                        p.verdict.word(),
                        p.bev.word(),
                        p.three_d.word()
                    )
                },
                if i == 0 {
                    bold_if(c.verdict)
                } else {
                    String::new()
                },
            );
        }
    }
    let _ = writeln!(s);
}

/// A table's head with one column per scenario between `first` and `last`.
fn seed_columns(s: &mut String, st: &SettingReport, first: &str, last: &str) {
    let _ = write!(s, "| {first} |");
    for r in &st.scenarios {
        let _ = write!(s, " seed {} |", r.seed);
    }
    let _ = writeln!(s, " {last} |");
    let _ = writeln!(s, "|---|{}---:|", "---:|".repeat(st.scenarios.len()));
}

/// Every scheme's AP on each scenario, and the mean where every scenario has it.
fn ap_per_scenario_md(s: &mut String, st: &SettingReport) {
    let _ = writeln!(
        s,
        "### AP per scenario (R40, all vehicles, AP_BEV / AP_3D)\n"
    );
    seed_columns(s, st, "scheme", "mean");
    let f = |v: Option<f64>| v.map_or("–".into(), |x| format!("{x:.1}"));
    for sc in Scheme::ALL {
        let _ = write!(s, "| {} |", sc.label());
        let mut sums = [0.0f64; 2];
        let mut n = 0usize;
        for r in &st.scenarios {
            let ap = r.ap_all.get(sc.key()).copied().unwrap_or([None, None]);
            let _ = write!(s, " {} / {} |", f(ap[0]), f(ap[1]));
            if let [Some(b), Some(d)] = ap {
                sums[0] += b;
                sums[1] += d;
                n += 1;
            }
        }
        if n == st.scenarios.len() && n > 0 {
            let _ = writeln!(
                s,
                " {:.1} / {:.1} |",
                sums[0] / n as f64,
                sums[1] / n as f64
            );
        } else {
            let _ = writeln!(s, " – |");
        }
    }
    let _ = writeln!(s);
}

/// Each pair's difference on each scenario in one view, then pooled.
fn diffs_per_scenario_md(s: &mut String, st: &SettingReport, three_d: bool) {
    let view = if three_d { "AP_3D" } else { "AP_BEV" };
    let _ = writeln!(
        s,
        "### a − b per scenario, {view} (R40 points; ± 1.96 × that scenario's jackknife SE)\n"
    );
    seed_columns(s, st, "a − b", "pooled [95 %]");
    for p in &st.pairs {
        let v = if three_d { &p.three_d } else { &p.bev };
        let _ = write!(s, "| {} − {} |", label(&p.a), label(&p.b));
        for d in &v.per_scenario {
            let _ = write!(
                s,
                " {} |",
                d.map_or("–".into(), |d| format!(
                    "{:+.2} ± {:.2}",
                    d.diff,
                    1.96 * d.se
                ))
            );
        }
        let _ = writeln!(s, " {} |", interval(v.pooled.as_ref()));
    }
    let _ = writeln!(s);
}

// ---------------------------------------------------------------------------------------------
// The driver.

/// How each scenario's experiment runs.
pub struct RunOptions<'a> {
    /// The experiment's options (threads, robustness); `config_path` and `notes` are set per
    /// scenario.
    pub experiment: invs_experiment::Options,
    /// `--set` overrides for every scenario (not `scenario.seed`: the suite sets it).
    pub overrides: &'a [Override],
    /// One line per scenario and phase.
    pub progress: Arc<dyn Fn(&str) + Send + Sync>,
    /// Scenarios run at the same time (each with `experiment.threads` threads).
    pub jobs: usize,
}

/// Runs every (setting, seed) of `suite` not already in `out` (a scenario whose results.json
/// exists there is read, not rerun: a suite can be resumed), then writes `suite.json` and
/// `suite.md` into `out`.
pub fn run(suite: &Suite, out: &Path, ro: &RunOptions<'_>) -> anyhow::Result<SuiteReport> {
    use anyhow::{Context, bail};
    if let Some(o) = ro.overrides.iter().find(|o| o.key == "scenario.seed") {
        bail!(
            "--set {}: the suite sets scenario.seed itself (use --seeds)",
            o.key
        );
    }
    // Every scenario file and its weights first, so a typo in the last setting does not
    // surface an hour in.
    let mut configs: Vec<Vec<(Config, String)>> = Vec::new();
    for st in &suite.settings {
        let mut per_seed = Vec::new();
        for &seed in &suite.seeds {
            let mut ovr = ro.overrides.to_vec();
            ovr.push(Override {
                key: "scenario.seed".into(),
                value: toml::Value::Integer(i64::try_from(seed).context("a seed above i64::MAX")?),
            });
            let (cfg, path) = Config::load_with(&st.config, &ovr).with_context(|| {
                format!("setting {} ({}), seed {seed}", st.name, st.config.display())
            })?;
            if !cfg.detector.weights.is_file() {
                bail!(
                    "setting {} ({}): detector.weights = {} does not exist",
                    st.name,
                    path.display(),
                    cfg.detector.weights.display()
                );
            }
            per_seed.push((cfg, path.display().to_string()));
        }
        configs.push(per_seed);
    }
    let total = suite.settings.len() * suite.seeds.len();
    let mut jobs = Vec::with_capacity(total);
    let mut config_paths = Vec::new();
    for (si, (st, per_seed)) in suite.settings.iter().zip(configs).enumerate() {
        config_paths.push(per_seed.first().map(|(_, p)| p.clone()).unwrap_or_default());
        for (&seed, (cfg, path)) in suite.seeds.iter().zip(per_seed) {
            jobs.push(Job {
                setting: si,
                seed,
                tag: format!("[{}/{total}] {} seed {seed}", jobs.len() + 1, st.name),
                dir: out.join(scenario_dir(st, seed)),
                cfg,
                path,
            });
        }
    }
    let mut results = run_jobs(&jobs, ro)?.into_iter();
    let mut settings = Vec::new();
    for (si, st) in suite.settings.iter().enumerate() {
        let scenarios: Vec<(u64, Results)> = jobs
            .iter()
            .filter(|j| j.setting == si)
            .map(|j| {
                (
                    j.seed,
                    results.next().expect("one result per job, in job order"),
                )
            })
            .collect();
        settings.push(setting_report(st, &config_paths[si], &scenarios));
    }
    let report = SuiteReport {
        suite: suite.name.clone(),
        file: suite.path.display().to_string(),
        method: METHOD.split_whitespace().collect::<Vec<_>>().join(" "),
        settings,
    };
    write(&report, out)?;
    Ok(report)
}

/// One (setting, seed) of a suite run.
struct Job {
    setting: usize,
    seed: u64,
    cfg: Config,
    /// The scenario file, as results.json records it.
    path: String,
    tag: String,
    dir: PathBuf,
}

/// Every job's results, in job order: `ro.jobs` scenarios at a time. The first failure stops
/// the workers taking new scenarios; the ones running finish and are kept on disk (a rerun
/// reads them).
fn run_jobs(jobs: &[Job], ro: &RunOptions<'_>) -> anyhow::Result<Vec<Results>> {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let slots: Vec<Mutex<Option<anyhow::Result<Results>>>> =
        jobs.iter().map(|_| Mutex::new(None)).collect();
    std::thread::scope(|s| {
        for _ in 0..ro.jobs.clamp(1, jobs.len().max(1)) {
            s.spawn(|| {
                while !failed.load(Ordering::Relaxed) {
                    let j = next.fetch_add(1, Ordering::Relaxed);
                    let Some(job) = jobs.get(j) else { break };
                    let r = scenario(job, ro);
                    if r.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    if let Ok(mut slot) = slots[j].lock() {
                        *slot = Some(r);
                    }
                }
            });
        }
    });
    let mut out = Vec::with_capacity(jobs.len());
    let mut not_run = None;
    for (job, slot) in jobs.iter().zip(slots) {
        match slot.into_inner().ok().flatten() {
            Some(r) => out.push(r?),
            None => not_run = not_run.or(Some(&job.tag)),
        }
    }
    match not_run {
        // Only after a failure does a job stay unrun, and that failure returned above.
        Some(tag) => anyhow::bail!("{tag}: not run"),
        None => Ok(out),
    }
}

/// One scenario's results: read from its results.json when it exists (a resumed suite), else
/// the experiment run and written there.
fn scenario(job: &Job, ro: &RunOptions<'_>) -> anyhow::Result<Results> {
    use anyhow::{Context, bail};
    let Job {
        seed,
        cfg,
        path,
        tag,
        dir,
        ..
    } = job;
    let json = dir.join("results.json");
    let read = || -> anyhow::Result<Results> {
        let text = std::fs::read_to_string(&json)
            .with_context(|| format!("reading {}", json.display()))?;
        serde_json::from_str(&text).with_context(|| {
            format!(
                "parsing {} (remove it to rerun this scenario)",
                json.display()
            )
        })
    };
    if json.exists() {
        let r = read()?;
        if r.run.seed != *seed || r.run.config != *path {
            bail!(
                "{} is of --config {} seed {}, not of {path} seed {seed}: remove it or choose \
                 another --out",
                json.display(),
                r.run.config,
                r.run.seed
            );
        }
        (ro.progress)(&format!(
            "{tag}: {} exists, read, not rerun",
            json.display()
        ));
        return Ok(r);
    }
    (ro.progress)(&format!("{tag}: running {path} --set scenario.seed={seed}"));
    let mut opts = ro.experiment.clone();
    opts.config_path = path.clone();
    opts.notes = None;
    let mp = phase_lines(tag, Arc::clone(&ro.progress));
    let r = invs_experiment::run(cfg, &opts, &mp).with_context(|| tag.clone())?;
    report::write_all(&r, dir)?;
    let t = &r.run.timings;
    (ro.progress)(&format!(
        "{tag}: done in {:.0} s (training frames {:.0} s, labels {:.0} s, FL {:.0} s, test \
         frames {:.0} s, scoring {:.0} s) -> {}",
        t.total_s,
        t.train_frames_s,
        t.labels_s,
        t.fl_s,
        t.test_frames_s,
        t.score_s,
        dir.display()
    ));
    // The suite is pooled from results.json as written, so that a resumed suite gives the
    // same bytes (a float read back can differ in its last digit).
    read()
}

/// `suite.json` and `suite.md` into `dir`.
pub fn write(r: &SuiteReport, dir: &Path) -> anyhow::Result<()> {
    use anyhow::Context;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let p = dir.join("suite.json");
    std::fs::write(&p, serde_json::to_string_pretty(r)? + "\n")
        .with_context(|| format!("writing {}", p.display()))?;
    let p = dir.join("suite.md");
    std::fs::write(&p, markdown(r)).with_context(|| format!("writing {}", p.display()))
}

/// A progress sink in place of a terminal: the experiment announces each phase as a progress
/// bar (`{name} [bar] pos/len …`, see `bar` in the crate root); the first time a bar with a
/// length is drawn, its name goes out as one line — so a suite that runs for an hour, on a
/// terminal or into a log file, says which scenario and phase it is in.
fn phase_lines(tag: &str, sink: Arc<dyn Fn(&str) + Send + Sync>) -> MultiProgress {
    let term = PhaseLines {
        tag: tag.to_string(),
        start: Instant::now(),
        seen: Mutex::new(BTreeSet::new()),
        sink,
    };
    MultiProgress::with_draw_target(ProgressDrawTarget::term_like(Box::new(term)))
}

struct PhaseLines {
    tag: String,
    start: Instant,
    seen: Mutex<BTreeSet<String>>,
    sink: Arc<dyn Fn(&str) + Send + Sync>,
}

impl std::fmt::Debug for PhaseLines {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PhaseLines")
            .field("tag", &self.tag)
            .finish()
    }
}

/// The phase's name and length from one drawn bar line.
fn parse_bar(line: &str) -> Option<(&str, u64)> {
    let (name, rest) = line.trim_start().split_once(" [")?;
    let (_, after) = rest.split_once("] ")?;
    let (_, len) = after.split_whitespace().next()?.split_once('/')?;
    Some((name.trim(), len.parse().ok()?))
}

impl PhaseLines {
    fn saw(&self, text: &str) {
        for line in text.lines() {
            let Some((name, len)) = parse_bar(line) else {
                continue;
            };
            if len == 0 {
                continue;
            }
            let new = self
                .seen
                .lock()
                .map(|mut s| s.insert(name.to_string()))
                .unwrap_or(false);
            if new {
                (self.sink)(&format!(
                    "{}: {name} ({len}), at {:.0} s",
                    self.tag,
                    self.start.elapsed().as_secs_f64()
                ));
            }
        }
    }
}

impl TermLike for PhaseLines {
    fn width(&self) -> u16 {
        240
    }
    fn move_cursor_up(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_down(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_right(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn move_cursor_left(&self, _: usize) -> std::io::Result<()> {
        Ok(())
    }
    fn write_line(&self, s: &str) -> std::io::Result<()> {
        self.saw(s);
        Ok(())
    }
    fn write_str(&self, s: &str) -> std::io::Result<()> {
        self.saw(s);
        Ok(())
    }
    fn clear_line(&self) -> std::io::Result<()> {
        Ok(())
    }
    fn flush(&self) -> std::io::Result<()> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn diffs(d: &[f64], se: f64) -> Vec<ScenarioDiff> {
        d.iter().map(|&diff| ScenarioDiff { diff, se }).collect()
    }

    /// splitmix64 and Box–Muller: a seeded normal stream for the coverage check.
    struct Normal(u64);
    impl Normal {
        fn uniform(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn next(&mut self) -> f64 {
            let u = self.uniform().max(1e-300);
            (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * self.uniform()).cos()
        }
    }

    #[test]
    fn known_answers_hold_tie_and_fail() {
        let beats = Kind::Beats;
        let up = pool(&diffs(&[2.1, 1.9, 2.0, 2.2, 1.8], 0.05)).unwrap();
        assert!((up.diff - 2.0).abs() < 1e-12);
        assert!(up.lo > 0.0, "{up:?}");
        assert_eq!(beats.verdict(Some(&up)), Verdict::Holds);
        let around = pool(&diffs(&[-1.0, 1.0, -0.5, 0.5, 0.0], 0.3)).unwrap();
        assert!(around.diff.abs() < 1e-12 && around.lo < 0.0 && around.hi > 0.0);
        assert_eq!(beats.verdict(Some(&around)), Verdict::Tie);
        let down = pool(&diffs(&[-2.1, -1.9, -2.0, -2.2, -1.8], 0.3)).unwrap();
        assert_eq!(beats.verdict(Some(&down)), Verdict::Fails);
        // Between-scenario spread: sd of [2.1, 1.9, 2.0, 2.2, 1.8] is 0.158, t(4) = 2.776.
        let b = up.se_between.unwrap();
        assert!((b - 0.158_113_883 / 5f64.sqrt()).abs() < 1e-6, "{b}");
        assert!(
            (up.hi - up.lo - 2.0 * 2.776 * b).abs() < 1e-9,
            "t interval: {up:?}"
        );
        // One scenario is never judged, however clear.
        let one = pool(&diffs(&[10.0], 0.1)).unwrap();
        assert_eq!(beats.verdict(Some(&one)), Verdict::NotJudged);
        assert_eq!(beats.verdict(None), Verdict::NotJudged);
        assert!(pool(&[]).is_none());
    }

    #[test]
    fn frame_noise_is_the_floor_when_the_scenarios_agree() {
        // Five identical differences: no spread over scenarios, but each has frame noise 1.
        let p = pool(&diffs(&[1.5; 5], 1.0)).unwrap();
        assert_eq!(p.se_between, Some(0.0));
        let half = 1.96 * 5f64.sqrt() / 5.0;
        assert!((p.hi - p.diff - half).abs() < 1e-12, "{p:?}");
        assert_eq!(Kind::Beats.verdict(Some(&p)), Verdict::Holds);
        // Large frame noise alone makes it a tie.
        let p = pool(&diffs(&[1.5; 5], 4.0)).unwrap();
        assert_eq!(Kind::Beats.verdict(Some(&p)), Verdict::Tie);
    }

    #[test]
    fn the_interval_covers_the_truth() {
        // d_s = μ + u_s + e_s, u_s ~ N(0, τ²) the scenario's own effect, e_s ~ N(0, σ_s²) its
        // frame noise with σ_s known to ±20 %: from pure frame noise to τ = 4σ.
        let mut rng = Normal(2026);
        for (tau, sigma) in [(0.0, 1.0), (1.0, 1.0), (4.0, 1.0), (1.0, 0.2)] {
            let (reps, mut covered) = (4000, 0);
            for _ in 0..reps {
                let d: Vec<ScenarioDiff> = (0..5)
                    .map(|_| {
                        let s = sigma * (0.6 + 0.8 * rng.uniform());
                        ScenarioDiff {
                            diff: 2.0 + tau * rng.next() + s * rng.next(),
                            se: s * (0.8 + 0.4 * rng.uniform()),
                        }
                    })
                    .collect();
                let p = pool(&d).unwrap();
                covered += usize::from(p.lo <= 2.0 && 2.0 <= p.hi);
            }
            let c = covered as f64 / reps as f64;
            assert!(
                (0.93..=0.995).contains(&c),
                "τ {tau}, σ {sigma}: coverage {c}"
            );
        }
    }

    #[test]
    fn every_claims_pair_is_in_the_jackknife() {
        for c in &CLAIMS {
            for p in c.pairs {
                assert!(
                    invs_experiment::jackknife::PAIRS.contains(p),
                    "claim {}: {p:?}",
                    c.id
                );
            }
        }
    }

    #[test]
    fn t_quantiles() {
        assert_eq!(t975(4), 2.776);
        assert!((t975(31) - 2.040).abs() < 1e-3, "{}", t975(31));
        assert!((t975(1000) - 1.962).abs() < 1e-3);
        assert!(t975(0).is_infinite());
    }

    #[test]
    fn verdict_rules() {
        use Verdict::*;
        assert_eq!(Verdict::of_views(Holds, Holds), Holds);
        assert_eq!(Verdict::of_views(Holds, Tie), Mixed);
        assert_eq!(Verdict::of_views(Fails, Holds), Mixed);
        assert_eq!(Verdict::of_views(Tie, NotJudged), NotJudged);
        assert_eq!(Verdict::of_pairs(&[Holds, Holds]), Holds);
        assert_eq!(Verdict::of_pairs(&[Holds, Fails]), Fails);
        assert_eq!(Verdict::of_pairs(&[Holds, Mixed]), Mixed);
        assert_eq!(Verdict::of_pairs(&[Holds, Tie]), Tie);
        assert_eq!(Verdict::of_pairs(&[Mixed, Fails]), Fails);
        assert_eq!(Verdict::of_pairs(&[]), NotJudged);
        let close = Kind::Close { margin_points: 5.0 };
        let p = |lo: f64, hi: f64| Pooled {
            diff: (lo + hi) / 2.0,
            lo,
            hi,
            se_between: Some(1.0),
            se_within: 1.0,
            scenarios: 5,
        };
        assert_eq!(close.verdict(Some(&p(-1.0, 3.0))), Holds);
        assert_eq!(close.verdict(Some(&p(2.0, 7.0))), Tie);
        assert_eq!(close.verdict(Some(&p(5.5, 9.0))), Fails);
        assert_eq!(close.verdict(Some(&p(-9.0, -6.0))), Fails);
        assert_eq!(serde_json::to_string(&NotJudged).unwrap(), "\"not_judged\"");
    }

    const GOOD: &str = r#"
[suite]
name = "t"
seeds = [1, 2, 3]
reserved_seeds = [7717]

[[setting]]
name = "same_domain"
config = "config/crossroad.toml"

[[setting]]
name = "kitti-cloud"
config = "config/crossroad_from_kitti.toml"
"#;

    fn parse(text: &str) -> Result<Suite, SuiteError> {
        Suite::from_toml_str(text, Path::new("s.toml"))
    }

    fn err(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn a_suite_file_parses_and_selects() {
        let s = parse(GOOD).unwrap();
        assert_eq!((s.name.as_str(), s.seeds.clone()), ("t", vec![1, 2, 3]));
        assert_eq!(
            s.settings[1].config,
            Path::new("config/crossroad_from_kitti.toml")
        );
        let sub = s
            .select(Some(&["kitti-cloud".to_string()]), Some(&[3, 1]))
            .unwrap();
        assert_eq!(sub.seeds, vec![1, 3], "the file's order");
        assert_eq!(sub.settings.len(), 1);
        let e = s
            .select(Some(&["kitti".to_string()]), None)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--settings kitti") && e.contains("same_domain, kitti-cloud"),
            "{e}"
        );
        let e = s.select(None, Some(&[4])).unwrap_err().to_string();
        assert!(e.contains("suite.seeds: --seeds 4: not a test seed"), "{e}");
    }

    #[test]
    fn suite_file_errors_name_the_field() {
        let e = err(&GOOD.replace("seeds = [1, 2, 3]", "seeds = [1, 2, 7717]"));
        assert!(
            e.contains("s.toml: suite.seeds[2]: 7717 is one of suite.reserved_seeds"),
            "{e}"
        );
        let e = err(&GOOD.replace("seeds = [1, 2, 3]", "seeds = [1, 2, 1]"));
        assert!(e.contains("suite.seeds[2]: 1 is listed twice"), "{e}");
        let e = err(&GOOD.replace("seeds = [1, 2, 3]", "seeds = []"));
        assert!(e.contains("suite.seeds: lists no seed"), "{e}");
        let e = err(&GOOD.replace("name = \"kitti-cloud\"", "name = \"kitti cloud\""));
        assert!(e.contains("setting[1].name: 'kitti cloud' must be"), "{e}");
        let e = err(&GOOD.replace("name = \"kitti-cloud\"", "name = \"same_domain\""));
        assert!(
            e.contains("setting[1].name: 'same_domain' is used twice"),
            "{e}"
        );
        let e = err(&GOOD.replace("config = \"config/crossroad.toml\"", "config = \"\""));
        assert!(e.contains("setting[0].config: must not be empty"), "{e}");
        let e = err(&GOOD.replace("reserved_seeds", "reserved_seed"));
        assert!(e.contains("unknown field `reserved_seed`"), "{e}");
        let e = err(&GOOD.replace("seeds = [1, 2, 3]", "seeds = [\"a\"]"));
        assert!(e.contains("suite.seeds") || e.contains("seeds"), "{e}");
        let e = err("[suite]\nname = \"t\"\nseeds = [1]\n");
        assert!(e.contains("missing field `setting`"), "{e}");
    }

    #[test]
    fn the_shipped_test_suite_parses() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/suites/test_suite.toml");
        let s = Suite::load(&p).unwrap();
        assert_eq!(s.seeds.len(), 5);
        assert_eq!(s.seeds[0], 2021, "the crossroad's own seed first");
        for v in [7717, 4242, 5151, 6161] {
            assert!(s.reserved_seeds.contains(&v), "{v} reserved");
        }
        let configs: Vec<&Path> = s.settings.iter().map(|x| x.config.as_path()).collect();
        assert_eq!(
            configs,
            [
                Path::new("config/crossroad.toml"),
                Path::new("config/crossroad_from_kitti.toml")
            ]
        );
    }

    #[test]
    fn a_drawn_bar_names_its_phase() {
        assert_eq!(
            parse_bar("          train frames [=====>   ] 3/170 (00:01<00:40)"),
            Some(("train frames", 170))
        );
        assert_eq!(
            parse_bar("         FL perfect_fl [>         ] 0/1200 (0s<0s)"),
            Some(("FL perfect_fl", 1200))
        );
        assert_eq!(
            parse_bar("replayed frames [   ] 0/0 ()"),
            Some(("replayed frames", 0))
        );
        assert_eq!(parse_bar("no bar here"), None);
        let lines = Arc::new(Mutex::new(Vec::<String>::new()));
        let sink = Arc::clone(&lines);
        let term = PhaseLines {
            tag: "s".into(),
            start: Instant::now(),
            seen: Mutex::new(BTreeSet::new()),
            sink: Arc::new(move |l: &str| sink.lock().unwrap().push(l.to_string())),
        };
        term.write_line("  test frames [=>] 1/20 x").unwrap();
        term.write_line("  test frames [==>] 2/20 x").unwrap();
        term.write_str("  replayed frames [] 0/0 x").unwrap();
        let got = lines.lock().unwrap().clone();
        assert_eq!(got.len(), 1, "{got:?}");
        assert!(got[0].starts_with("s: test frames (20)"), "{got:?}");
    }

    /// A setting of two scenarios, one claim of two pairs: the second pair holds in BEV only
    /// and the second scenario lacks EDFL fusion.
    fn setting() -> SettingReport {
        let view = |d: [Option<(f64, f64)>; 2]| {
            let per: Vec<Option<ScenarioDiff>> = d
                .iter()
                .map(|x| x.map(|(diff, se)| ScenarioDiff { diff, se }))
                .collect();
            let all: Option<Vec<ScenarioDiff>> = per.iter().copied().collect();
            ViewReport {
                pooled: all.as_deref().and_then(pool),
                per_scenario: per,
            }
        };
        let pairs = vec![
            PairReport {
                a: "three_stage".into(),
                b: "mean_fusion".into(),
                bev: view([Some((2.5, 0.5)), Some((2.5, 0.5))]),
                three_d: view([Some((2.0, 0.25)), Some((2.0, 0.25))]),
            },
            PairReport {
                a: "three_stage".into(),
                b: "max_score_fusion".into(),
                bev: view([Some((2.0, 0.5)), Some((2.0, 0.5))]),
                three_d: view([Some((1.0, 0.5)), None]),
            },
        ];
        let verdicts: Vec<(Verdict, Verdict)> = pairs
            .iter()
            .map(|p| {
                (
                    Kind::Beats.verdict(p.bev.pooled.as_ref()),
                    Kind::Beats.verdict(p.three_d.pooled.as_ref()),
                )
            })
            .collect();
        let cp: Vec<ClaimPair> = pairs
            .iter()
            .zip(&verdicts)
            .map(|(p, &(bev, three_d))| ClaimPair {
                a: p.a.clone(),
                b: p.b.clone(),
                bev,
                three_d,
                verdict: Verdict::of_views(bev, three_d),
            })
            .collect();
        let row = |seed: u64, edfl_fusion: Option<f64>| ScenarioRow {
            seed,
            dir: format!("s/seed{seed}"),
            test_frames: "20-39 (20 frames)".into(),
            wall_s: 100.0,
            ap_all: [
                ("edfl".to_string(), [Some(30.0 + seed as f64), Some(20.0)]),
                ("edfl_fusion".to_string(), [edfl_fusion, Some(25.0)]),
            ]
            .into_iter()
            .collect(),
        };
        SettingReport {
            name: "s".into(),
            config: "config/s.toml".into(),
            seeds: vec![1, 2],
            scenarios: vec![row(1, Some(40.0)), row(2, None)],
            claims: vec![ClaimReport {
                id: "1".into(),
                claim: "Three-stage fusion beats mean and max-score fusion".into(),
                verdict: Verdict::of_pairs(&cp.iter().map(|p| p.verdict).collect::<Vec<_>>()),
                pairs: cp,
            }],
            pairs,
            ladder: None,
        }
    }

    #[test]
    fn a_settings_markdown_has_its_tables_in_order() {
        let mut s = String::new();
        setting_md(&mut s, &setting());
        let heads = [
            "## Setting `s` (`config/s.toml`), seeds 1, 2",
            "### Claims",
            "### AP per scenario (R40, all vehicles, AP_BEV / AP_3D)",
            "### a − b per scenario, AP_BEV (R40 points; ± 1.96 × that scenario's jackknife SE)",
            "### a − b per scenario, AP_3D (R40 points; ± 1.96 × that scenario's jackknife SE)",
        ];
        let at: Vec<usize> = heads
            .iter()
            .map(|h| {
                s.find(&format!("{h}\n"))
                    .unwrap_or_else(|| panic!("{h}\n{s}"))
            })
            .collect();
        assert!(at.windows(2).all(|w| w[0] < w[1]), "{at:?}");
        // The first pair holds in both views; the second is not judged in 3D (a scenario
        // lacks it), so the claim is not judged either, and neither is bold.
        let claims = &s[at[1]..at[2]];
        assert!(
            claims.contains(
                "| 1. Three-stage fusion beats mean and max-score fusion | Three-stage fusion − \
                 Mean fusion | +2.50 [+1.81, +3.19] | +2.00 [+1.65, +2.35] | holds | not judged |"
            ),
            "{claims}"
        );
        assert!(
            claims.contains("| not judged (BEV holds, 3D not judged) |  |"),
            "{claims}"
        );
        // AP: the mean only where every scenario has both views.
        assert!(
            s.contains("\n| EDFL | 31.0 / 20.0 | 32.0 / 20.0 | 31.5 / 20.0 |\n"),
            "{s}"
        );
        assert!(
            s.contains("\n| EDFL fusion | 40.0 / 25.0 | – / 25.0 | – |\n"),
            "{s}"
        );
        assert!(
            s.contains("\n| No fusion / no FL | – / – | – / – | – |\n"),
            "{s}"
        );
        // Per scenario: ± 1.96 σ; "–" where the scenario lacks the pair, and then no pool.
        let d3 = &s[at[4]..];
        assert!(
            d3.contains("\n| Three-stage fusion − Max-score fusion | +1.00 ± 0.98 | – | – |\n"),
            "{d3}"
        );
        assert!(s.ends_with(
            "Test frames 20-39 (20 frames) per scenario; the experiments' wall time 200 s in all.\n\n"
        ));
    }
}
