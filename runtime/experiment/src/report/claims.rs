//! results.md's "The paper's claims, checked": each claim of the paper with the numbers of one
//! run and a verdict. A claim of "beats" holds only where it holds in BEV and in 3D (all
//! vehicles, R40); a missing number counts as 0.

use super::model::Results;
use crate::scheme::Scheme::{self, *};
use invs_eval::Bin;
use std::fmt::Write as _;

/// The section, claims 1 to 5 in the paper's order.
pub(super) fn claims(s: &mut String, r: &Results) {
    let _ = writeln!(s, "## The paper's claims, checked\n");
    three_stage_beats_mean_and_max(s, r);
    fl_beats_no_fl(s, r);
    fl_fusion_beats_the_rest(s, r);
    edfl_fusion_close_to_perfect(s, r);
    radar_order(s, r);
}

fn verdict(b: bool) -> &'static str {
    if b { "**holds**" } else { "**does not hold**" }
}

/// AP ×100 over all vehicles, 0 where there is none.
fn all(r: &Results, k: Scheme, three_d: bool) -> f64 {
    r.ap(k, "all", three_d).unwrap_or(0.0)
}

/// AP_3D ×100 in one bin, 0 where there is none.
fn bin_3d(r: &Results, k: Scheme, bin: &str) -> f64 {
    r.bin(k, bin, true).unwrap_or(0.0)
}

/// In BEV and in 3D.
fn both(f: &dyn Fn(bool) -> bool) -> bool {
    f(false) && f(true)
}

/// 1. Three-stage beats mean and max-score.
fn three_stage_beats_mean_and_max(s: &mut String, r: &Results) {
    let a = |k: Scheme, d: bool| all(r, k, d);
    let holds =
        both(&|d| a(ThreeStage, d) > a(MeanFusion, d) && a(ThreeStage, d) > a(MaxScoreFusion, d));
    let bins_won = Bin::BREAKDOWN
        .iter()
        .filter(|b| {
            let v = |k: Scheme| bin_3d(r, k, b.name());
            v(ThreeStage) >= v(MeanFusion) && v(ThreeStage) >= v(MaxScoreFusion)
        })
        .count();
    let _ = writeln!(
        s,
        "1. *Three-stage fusion beats mean and max-score fusion* — {}: all vehicles AP_BEV {:.1} vs \
         {:.1} (mean) / {:.1} (max-score); AP_3D {:.1} vs {:.1} / {:.1}. Best of the three fusion \
         methods in {}/8 bins (AP_3D).",
        verdict(holds),
        a(ThreeStage, false),
        a(MeanFusion, false),
        a(MaxScoreFusion, false),
        a(ThreeStage, true),
        a(MeanFusion, true),
        a(MaxScoreFusion, true),
        bins_won
    );
}

/// 2. FL beats no FL.
fn fl_beats_no_fl(s: &mut String, r: &Results) {
    let a = |k: Scheme, d: bool| all(r, k, d);
    let edfl = both(&|d| a(Edfl, d) > a(NoFusion, d));
    let perfect = both(&|d| a(PerfectFl, d) > a(NoFusion, d));
    let _ = writeln!(
        s,
        "2. *EDFL and perfect FL beat no FL* — EDFL {}, perfect FL {}: AP_BEV {:.1} (EDFL) / {:.1} \
         (perfect) vs {:.1} (no FL); AP_3D {:.1} / {:.1} vs {:.1}.",
        verdict(edfl),
        verdict(perfect),
        a(Edfl, false),
        a(PerfectFl, false),
        a(NoFusion, false),
        a(Edfl, true),
        a(PerfectFl, true),
        a(NoFusion, true)
    );
}

/// 3. FL-based fusion beats the rest.
fn fl_fusion_beats_the_rest(s: &mut String, r: &Results) {
    let a = |k: Scheme, d: bool| all(r, k, d);
    let rest = [
        NoFusion,
        Edfl,
        PerfectFl,
        MeanFusion,
        MaxScoreFusion,
        ThreeStage,
    ];
    let best_rest = |d: bool| rest.iter().map(|&k| a(k, d)).fold(f64::MIN, f64::max);
    let perfect = both(&|d| a(PerfectFlFusion, d) > best_rest(d));
    let edfl = both(&|d| a(EdflFusion, d) > best_rest(d));
    let _ = writeln!(
        s,
        "3. *FL-based fusion beats every other scheme* — perfect-FL fusion {}, EDFL fusion {}: AP_BEV \
         {:.1} / {:.1} vs best other {:.1}; AP_3D {:.1} / {:.1} vs {:.1}.",
        verdict(perfect),
        verdict(edfl),
        a(PerfectFlFusion, false),
        a(EdflFusion, false),
        best_rest(false),
        a(PerfectFlFusion, true),
        a(EdflFusion, true),
        best_rest(true)
    );
}

/// 4. EDFL fusion close to perfect-FL fusion, notably in LR and LO.
fn edfl_fusion_close_to_perfect(s: &mut String, r: &Results) {
    let a = |k: Scheme, d: bool| all(r, k, d);
    let gap = |b: &str| bin_3d(r, PerfectFlFusion, b) - bin_3d(r, EdflFusion, b);
    let gap_all = [
        a(PerfectFlFusion, false) - a(EdflFusion, false),
        a(PerfectFlFusion, true) - a(EdflFusion, true),
    ];
    let others: Vec<f64> = Bin::BREAKDOWN
        .iter()
        .map(|b| b.name())
        .filter(|n| *n != "LR" && *n != "LO")
        .map(gap)
        .collect();
    let mean_other = others.iter().sum::<f64>() / others.len().max(1) as f64;
    let close = gap_all.iter().all(|g| g.abs() <= 5.0);
    let notably = gap("LR") <= mean_other && gap("LO") <= mean_other;
    let bins_txt: Vec<String> = Bin::BREAKDOWN
        .iter()
        .map(|b| format!("{} {:+.1}", b.name(), gap(b.name())))
        .collect();
    let _ = writeln!(
        s,
        "4. *EDFL fusion comes close to perfect-FL fusion (within 5 AP points on all vehicles), \
         notably in LR and LO (gap there ≤ the mean gap of the other six bins)* — close: {}, notably \
         in LR and LO: {}. Gap perfect − EDFL fusion: AP_BEV {:+.1}, AP_3D {:+.1}; per bin (AP_3D): {}; \
         mean of the other six {:+.1}.",
        verdict(close),
        verdict(notably),
        gap_all[0],
        gap_all[1],
        bins_txt.join(", "),
        mean_other
    );
}

/// 5. The radar: perfect-FL fusion outermost, no fusion innermost.
fn radar_order(s: &mut String, r: &Results) {
    let outer = Bin::BREAKDOWN
        .iter()
        .filter(|b| {
            let v = |k: Scheme| bin_3d(r, k, b.name());
            Scheme::ALL.iter().all(|&k| v(PerfectFlFusion) >= v(k))
        })
        .count();
    let inner = Bin::BREAKDOWN
        .iter()
        .filter(|b| {
            let v = |k: Scheme| bin_3d(r, k, b.name());
            Scheme::ALL.iter().all(|&k| v(NoFusion) <= v(k))
        })
        .count();
    let _ = writeln!(
        s,
        "5. *Radar: perfect-FL fusion is the outermost line, no fusion/no FL the innermost* — {}: \
         perfect-FL fusion is highest in {}/8 bins, no fusion lowest in {}/8 bins (AP_3D).\n",
        verdict(outer == 8 && inner == 8),
        outer,
        inner
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::fixture;

    /// The five claim lines of `r`.
    fn lines(r: &Results) -> Vec<String> {
        let mut s = String::new();
        claims(&mut s, r);
        let l: Vec<String> = s
            .lines()
            .filter(|l| l.starts_with(|c: char| c.is_ascii_digit()))
            .map(str::to_string)
            .collect();
        assert_eq!(l.len(), 5, "{s}");
        l
    }

    #[test]
    fn every_claim_holds_on_the_fixture() {
        let l = lines(&fixture::results());
        assert!(l.iter().all(|l| !l.contains("does not hold")), "{l:#?}");
        let held: Vec<usize> = l.iter().map(|l| l.matches("**holds**").count()).collect();
        assert_eq!(held, [1, 2, 2, 2, 1]);
        assert!(l[0].contains("AP_BEV 50.0 vs 45.0 (mean) / 44.0 (max-score); AP_3D 33.0 vs 30.0 / 29.0. Best of the three fusion methods in 8/8 bins"), "{}", l[0]);
        assert!(
            l[2].contains("vs best other 50.0; AP_3D 42.0 / 40.0 vs 33.0."),
            "{}",
            l[2]
        );
        assert!(
            l[3].contains("AP_BEV +2.0, AP_3D +2.0; per bin (AP_3D): SR +3.0, MR +3.0, LR +1.0,"),
            "{}",
            l[3]
        );
        assert!(l[3].ends_with("mean of the other six +3.0."), "{}", l[3]);
        assert!(l[4].contains("highest in 8/8 bins, no fusion lowest in 8/8 bins"));
    }

    /// Three-stage ahead in BEV but behind mean fusion in 3D: not a win.
    #[test]
    fn a_win_in_one_view_only_does_not_hold() {
        let mut r = fixture::results();
        fixture::set_all(&mut r, ThreeStage, true, 0.295);
        let l = lines(&r);
        assert!(
            l[0].contains("— **does not hold**: all vehicles AP_BEV 50.0"),
            "{}",
            l[0]
        );
        assert!(l[1..].iter().all(|l| !l.contains("does not hold")));
    }

    /// EDFL fusion 10 points under perfect-FL fusion in BEV, level with three-stage: neither
    /// close nor ahead of the rest; a tie is not a win.
    #[test]
    fn a_gap_over_five_points_is_not_close() {
        let mut r = fixture::results();
        fixture::set_all(&mut r, EdflFusion, false, 0.50);
        let l = lines(&r);
        assert!(
            l[2].contains("perfect-FL fusion **holds**, EDFL fusion **does not hold**"),
            "{}",
            l[2]
        );
        assert!(
            l[3].contains("close: **does not hold**, notably in LR and LO: **holds**"),
            "{}",
            l[3]
        );
        assert!(l[3].contains("AP_BEV +10.0, AP_3D +2.0"), "{}", l[3]);
    }

    /// A scheme missing from results.json counts as 0: perfect-FL fusion is then nowhere
    /// outermost and never ahead.
    #[test]
    fn a_missing_scheme_counts_as_zero() {
        let mut r = fixture::results();
        r.schemes.remove(PerfectFlFusion.key());
        let l = lines(&r);
        assert!(
            l[2].contains("perfect-FL fusion **does not hold**"),
            "{}",
            l[2]
        );
        assert!(l[4].contains("**does not hold**: perfect-FL fusion is highest in 0/8 bins"));
        // The other claims do not use it.
        assert!(!l[0].contains("does not hold") && !l[1].contains("does not hold"));
    }
}
