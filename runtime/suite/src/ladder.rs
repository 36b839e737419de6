//! The ladder over a setting's scenarios (DESIGN.md §7): source · EDFL · perfect FL · oracle per
//! scenario, and how much of the source-to-oracle gap EDFL and perfect FL close when the
//! scenarios are pooled. Not to be confused with invs-experiment's `ladder` (one scenario's
//! rungs, trained and scored there): this one only reads them from each results.json.
//!
//! The pooled closed gap is a ratio of means, Σ(EDFL − source) / Σ(oracle − source) over the
//! scenarios, not a mean of ratios: a scenario whose gap is small would otherwise swing it
//! (a 2-point gap closed by 1 point weighs as much as a 40-point gap closed by 20).

use invs_experiment::ladder::{RatioPair, RungScores, gain_ratio};
use invs_experiment::report::Results;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// One scenario's rungs (AP as fractions, as in results.json).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LadderRow {
    pub seed: u64,
    pub source: RungScores,
    pub edfl: RungScores,
    pub perfect_fl: RungScores,
    /// `None` where that scenario ran without an oracle.
    pub oracle: Option<RungScores>,
}

/// The ladder of a setting: one row per scenario that has one, and the pooled ratios.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LadderSummary {
    pub rows: Vec<LadderRow>,
    /// Σ(EDFL − source) / Σ(oracle − source): the detector alone, and the fused maps.
    pub closed_gap_alone: RatioPair,
    pub closed_gap_fused: RatioPair,
    /// The same for perfect FL (the paper's budget with perfect labels).
    pub perfect_fl_gap_alone: RatioPair,
    pub perfect_fl_gap_fused: RatioPair,
}

/// One view of a rung: the detector alone or the fused maps, BEV or 3D.
fn view(x: &RungScores, fused: bool, three_d: bool) -> Option<f64> {
    let ap = if fused { &x.fused } else { &x.alone };
    if three_d { ap.three_d_r40 } else { ap.bev_r40 }
}

/// Σ over rows of `a − source` divided by Σ of `oracle − source`, in one view; `None` unless
/// every row has all three values and an oracle.
fn pooled(
    rows: &[LadderRow],
    rung: fn(&LadderRow) -> &RungScores,
    fused: bool,
    three_d: bool,
) -> Option<f64> {
    if rows.is_empty() {
        return None;
    }
    let n = rows.len() as f64;
    let (mut a, mut s, mut o) = (0.0, 0.0, 0.0);
    for r in rows {
        a += view(rung(r), fused, three_d)?;
        s += view(&r.source, fused, three_d)?;
        o += view(r.oracle.as_ref()?, fused, three_d)?;
    }
    gain_ratio(Some(a / n), Some(s / n), Some(o / n))
}

fn pair(rows: &[LadderRow], rung: fn(&LadderRow) -> &RungScores, fused: bool) -> RatioPair {
    RatioPair {
        bev: pooled(rows, rung, fused, false),
        three_d: pooled(rows, rung, fused, true),
    }
}

/// The setting's ladder from its scenarios (`(seed, results)`); `None` when none has one.
pub fn summary(scenarios: &[(u64, Results)]) -> Option<LadderSummary> {
    let rows: Vec<LadderRow> = scenarios
        .iter()
        .filter_map(|(seed, r)| {
            let l = r.ladder.as_ref()?;
            Some(LadderRow {
                seed: *seed,
                source: l.source,
                edfl: l.edfl,
                perfect_fl: l.perfect_fl,
                oracle: l.oracle,
            })
        })
        .collect();
    if rows.is_empty() {
        return None;
    }
    let edfl: fn(&LadderRow) -> &RungScores = |r| &r.edfl;
    let perfect: fn(&LadderRow) -> &RungScores = |r| &r.perfect_fl;
    Some(LadderSummary {
        closed_gap_alone: pair(&rows, edfl, false),
        closed_gap_fused: pair(&rows, edfl, true),
        perfect_fl_gap_alone: pair(&rows, perfect, false),
        perfect_fl_gap_fused: pair(&rows, perfect, true),
        rows,
    })
}

fn pts(v: Option<f64>) -> String {
    v.map_or("–".into(), |x| format!("{:.1}", 100.0 * x))
}

/// A rung's "BEV / 3D" cell, alone or fused; "– / –" without the rung.
fn bev_3d(x: Option<&RungScores>, fused: bool) -> String {
    let one = |three_d| pts(x.and_then(|x| view(x, fused, three_d)));
    format!("{} / {}", one(false), one(true))
}

fn pct(p: &RatioPair) -> String {
    let one = |v: Option<f64>| v.map_or("–".into(), |x| format!("{:.0} %", 100.0 * x));
    format!("{} / {}", one(p.bev), one(p.three_d))
}

/// suite.md's ladder section of a setting.
pub fn markdown(s: &mut String, l: &LadderSummary) {
    let _ = writeln!(
        s,
        "### The ladder (all vehicles, AP_BEV / AP_3D R40)\n\n\
         Closed gap = (EDFL − source) / (oracle − source); pooled as Σ(EDFL − source) / \
         Σ(oracle − source) over the scenarios. The oracle is trained with truth in the \
         fleet's domain (`[learning] oracle_weights`).\n"
    );
    let _ = writeln!(
        s,
        "| seed | source alone | EDFL alone | perfect FL alone | oracle alone | closed gap alone | \
         source fused | EDFL fused | oracle fused | closed gap fused |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for r in &l.rows {
        let o = r.oracle.as_ref();
        let gap = |fused: bool| {
            let one = |three_d: bool| {
                gain_ratio(
                    view(&r.edfl, fused, three_d),
                    view(&r.source, fused, three_d),
                    o.and_then(|o| view(o, fused, three_d)),
                )
            };
            RatioPair {
                bev: one(false),
                three_d: one(true),
            }
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.seed,
            bev_3d(Some(&r.source), false),
            bev_3d(Some(&r.edfl), false),
            bev_3d(Some(&r.perfect_fl), false),
            bev_3d(o, false),
            pct(&gap(false)),
            bev_3d(Some(&r.source), true),
            bev_3d(Some(&r.edfl), true),
            bev_3d(o, true),
            pct(&gap(true)),
        );
    }
    let _ = writeln!(
        s,
        "\nPooled closed gap: EDFL {} alone, {} fused; perfect FL {} alone, {} fused.\n",
        pct(&l.closed_gap_alone),
        pct(&l.closed_gap_fused),
        pct(&l.perfect_fl_gap_alone),
        pct(&l.perfect_fl_gap_fused),
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_eval::ApPair;

    fn rung(alone_bev: f64, fused_bev: f64) -> RungScores {
        let ap = |v: f64| ApPair {
            bev_r40: Some(v),
            three_d_r40: Some(v / 2.0),
            ..ApPair::default()
        };
        RungScores {
            alone: ap(alone_bev),
            own_visible: ap(alone_bev),
            fused: ap(fused_bev),
        }
    }

    fn row(seed: u64, s: f64, e: f64, o: Option<f64>) -> LadderRow {
        LadderRow {
            seed,
            source: rung(s, s),
            edfl: rung(e, e),
            perfect_fl: rung(e, e),
            oracle: o.map(|o| rung(o, o)),
        }
    }

    /// A ratio of means: a 0.02 gap closed by 0.01 and a 0.40 gap closed by 0.20 pool to
    /// 0.21 / 0.42 = 50 %, not to the mean of 50 % and 50 %; and one scenario without an
    /// oracle leaves the pooled ratio undefined instead of quietly dropping it.
    #[test]
    fn the_pooled_gap_is_a_ratio_of_means() {
        let rows = [
            row(1, 0.50, 0.51, Some(0.52)),
            row(2, 0.10, 0.30, Some(0.50)),
        ];
        let edfl: fn(&LadderRow) -> &RungScores = |r| &r.edfl;
        let p = pair(&rows, edfl, false);
        assert!((p.bev.unwrap() - 0.5).abs() < 1e-12);
        assert!((p.three_d.unwrap() - 0.5).abs() < 1e-12);
        let rows = [
            row(1, 0.50, 0.51, Some(0.60)),
            row(2, 0.10, 0.30, Some(0.50)),
        ];
        // (0.01 + 0.20) / (0.10 + 0.40) = 0.42.
        assert!((pair(&rows, edfl, true).bev.unwrap() - 0.42).abs() < 1e-12);
        let rows = [row(1, 0.50, 0.51, None), row(2, 0.10, 0.30, Some(0.50))];
        assert_eq!(pair(&rows, edfl, false).bev, None);
    }

    #[test]
    fn the_markdown_has_a_row_per_scenario_and_the_pooled_line() {
        let rows = vec![
            row(7, 0.10, 0.20, Some(0.50)),
            row(8, 0.20, 0.30, Some(0.60)),
        ];
        let edfl: fn(&LadderRow) -> &RungScores = |r| &r.edfl;
        let l = LadderSummary {
            closed_gap_alone: pair(&rows, edfl, false),
            closed_gap_fused: pair(&rows, edfl, true),
            perfect_fl_gap_alone: pair(&rows, edfl, false),
            perfect_fl_gap_fused: pair(&rows, edfl, true),
            rows,
        };
        let mut s = String::new();
        markdown(&mut s, &l);
        assert!(
            s.contains(
                "| 7 | 10.0 / 5.0 | 20.0 / 10.0 | 20.0 / 10.0 | 50.0 / 25.0 | 25 % / 25 % |"
            ),
            "{s}"
        );
        assert!(
            s.contains("Pooled closed gap: EDFL 25 % / 25 % alone"),
            "{s}"
        );
    }
}
