//! `invs-runtime experiment --suite` end to end on a tiny suite (the smoke scenario, two seeds),
//! its resume and its refusals; and `--replot` on a published results.json, which must stay
//! byte-identical while results.md stays whole.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn experiment(args: &[&str], out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_invs-runtime"))
        .current_dir(workspace_root())
        .arg("experiment")
        .args(args)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("invs_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const TINY: &str = r#"
[suite]
name = "tiny"
seeds = [7, 8]
reserved_seeds = [9]

[[setting]]
name = "smoke"
config = "config/smoke.toml"
"#;

#[test]
fn a_tiny_suite_runs_pools_and_resumes() {
    let dir = temp("suite");
    let file = dir.join("tiny.toml");
    std::fs::write(&file, TINY).unwrap();
    let out = dir.join("out");
    let f = file.to_str().unwrap();
    let o = experiment(&["--suite", f], &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    for needle in [
        "[1/2] smoke seed 7: running",
        "[1/2] smoke seed 7: train frames (10)",
        "[1/2] smoke seed 7: test frames (30)",
        "[1/2] smoke seed 7: done in",
        "[2/2] smoke seed 8: running",
    ] {
        assert!(
            stderr.contains(needle),
            "progress lacks {needle:?}:\n{stderr}"
        );
    }
    for seed in [7, 8] {
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(format!("smoke/seed{seed}/results.json"))).unwrap(),
        )
        .unwrap();
        assert_eq!(r["run"]["seed"], seed);
        assert!(out.join(format!("smoke/seed{seed}/results.md")).is_file());
    }

    let text = std::fs::read_to_string(out.join("suite.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let st = &v["settings"][0];
    assert_eq!(st["name"], "smoke");
    assert_eq!(st["seeds"], serde_json::json!([7, 8]));
    // The pooled difference is the mean of the scenarios' own (results.json's jackknife).
    let scen = |seed: u64, a: &str, b: &str| -> f64 {
        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.join(format!("smoke/seed{seed}/results.json"))).unwrap(),
        )
        .unwrap();
        let p = r["jackknife"]["pairs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["a"] == a && p["b"] == b)
            .unwrap()
            .clone();
        p["bev"]["diff"].as_f64().unwrap()
    };
    let pairs = st["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 17, "every pair of claims 1-4, once");
    for p in pairs {
        let (a, b) = (p["a"].as_str().unwrap(), p["b"].as_str().unwrap());
        let pooled = &p["bev"]["pooled"];
        let mean = (scen(7, a, b) + scen(8, a, b)) / 2.0;
        assert!(
            (pooled["diff"].as_f64().unwrap() - mean).abs() < 1e-9,
            "{a} − {b}"
        );
        assert!(pooled["lo"].as_f64().unwrap() <= pooled["diff"].as_f64().unwrap());
        assert_eq!(pooled["scenarios"], 2);
    }
    let claims = st["claims"].as_array().unwrap();
    assert_eq!(claims.len(), 6);
    for c in claims {
        let verdict = c["verdict"].as_str().unwrap();
        assert!(
            ["holds", "tie", "fails", "mixed"].contains(&verdict),
            "two scenarios are judged: {c}"
        );
    }
    let md = std::fs::read_to_string(out.join("suite.md")).unwrap();
    for needle in [
        "# The paper's claims over the test scenarios: tiny",
        "## Setting `smoke` (`config/smoke.toml`), seeds 7, 8",
        "| 1. Three-stage fusion beats mean and max-score fusion |",
        "### a − b per scenario, AP_3D",
        "| seed 7 | seed 8 |",
    ] {
        assert!(md.contains(needle), "suite.md lacks {needle:?}:\n{md}");
    }

    // Resume: both scenarios are read, not rerun, and the suite comes out the same.
    let o = experiment(&["--suite", f], &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("[1/2] smoke seed 7: ") && stderr.contains("read, not rerun"),
        "{stderr}"
    );
    assert!(!stderr.contains("running"), "{stderr}");
    assert!(
        std::fs::read_to_string(out.join("suite.json")).unwrap() == text,
        "a resumed suite writes the same suite.json"
    );
    // A subset: one seed, not judged.
    let sub = dir.join("sub");
    std::fs::create_dir_all(sub.join("smoke")).unwrap();
    copy_dir(&out.join("smoke/seed8"), &sub.join("smoke/seed8"));
    let o = experiment(&["--suite", f, "--seeds", "8"], &sub);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sub.join("suite.json")).unwrap()).unwrap();
    assert_eq!(v["settings"][0]["seeds"], serde_json::json!([8]));
    assert_eq!(v["settings"][0]["claims"][0]["verdict"], "not_judged");

    // A results.json of another seed in a scenario's folder is refused, not silently used.
    std::fs::copy(
        out.join("smoke/seed7/results.json"),
        out.join("smoke/seed8/results.json"),
    )
    .unwrap();
    let o = experiment(&["--suite", f], &out);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("seed 7, not of config/smoke.toml seed 8"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, to.join(p.file_name().unwrap())).unwrap();
    }
}

#[test]
fn the_suite_refuses_what_it_cannot_honour() {
    let dir = temp("suite_refusals");
    let file = dir.join("tiny.toml");
    std::fs::write(&file, TINY).unwrap();
    let f = file.to_str().unwrap();
    let out = dir.join("out");
    let err = |args: &[&str]| {
        let o = experiment(args, &out);
        assert!(!o.status.success(), "{args:?}");
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let e = err(&["--suite", f, "--seeds", "9"]);
    assert!(
        e.contains("--seeds 9: not a test seed of this suite"),
        "{e}"
    );
    let e = err(&["--suite", f, "--settings", "kitti"]);
    assert!(
        e.contains("--settings kitti: no such setting (the file has smoke)"),
        "{e}"
    );
    let e = err(&["--suite", f, "--set", "scenario.seed=3"]);
    assert!(e.contains("the suite sets scenario.seed itself"), "{e}");
    let e = err(&["--suite", f, "--weights", "weights/pretrained.safetensors"]);
    assert!(e.contains("cannot be used with"), "{e}");
    std::fs::write(&file, TINY.replace("seeds = [7, 8]", "seeds = [7, 9]")).unwrap();
    let e = err(&["--suite", f]);
    assert!(
        e.contains("suite.seeds[1]: 9 is one of suite.reserved_seeds"),
        "{e}"
    );
    std::fs::write(
        &file,
        TINY.replace("config/smoke.toml", "config/no_such.toml"),
    )
    .unwrap();
    let e = err(&["--suite", f]);
    assert!(
        e.contains("setting smoke (config/no_such.toml), seed 7"),
        "{e}"
    );
    assert!(!out.join("smoke").exists(), "nothing ran");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A published run: replot must not rewrite results.json (not even a float's last digit) and
/// must keep every part of results.md, notes given to an earlier `--replot --notes` included.
#[test]
fn replot_leaves_a_published_results_json_byte_identical() {
    let dir = temp("replot");
    let src = workspace_root().join("results/crossroad");
    for f in ["results.json", "results.md"] {
        std::fs::copy(src.join(f), dir.join(f)).unwrap();
    }
    let json = std::fs::read(dir.join("results.json")).unwrap();
    let md_before = std::fs::read_to_string(dir.join("results.md")).unwrap();
    let o = experiment(&["--replot"], &dir);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        std::fs::read(dir.join("results.json")).unwrap() == json,
        "results.json rewritten"
    );
    let md = std::fs::read_to_string(dir.join("results.md")).unwrap();
    let notes = invs_experiment::report::notes_in_markdown(&md_before)
        .expect("the published results.md has notes");
    assert!(
        notes.len() > 1000,
        "the whole notes section: {} bytes",
        notes.len()
    );
    assert_eq!(invs_experiment::report::notes_in_markdown(&md), Some(notes));
    let headings = |s: &str| -> Vec<String> {
        s.lines()
            .filter(|l| l.starts_with("## "))
            .map(String::from)
            .collect()
    };
    assert_eq!(headings(&md), headings(&md_before));
    // Again: the same bytes (nothing drifts from one replot to the next).
    let o = experiment(&["--replot"], &dir);
    assert!(o.status.success());
    assert_eq!(std::fs::read_to_string(dir.join("results.md")).unwrap(), md);
    assert!(std::fs::read(dir.join("results.json")).unwrap() == json);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `--jobs 2` runs the two scenarios side by side and writes the same files as one at a time:
/// each scenario's results.json (timings aside) and the suite's pooled claims.
#[test]
fn two_jobs_give_what_one_job_gives() {
    let dir = temp("suite_jobs");
    let file = dir.join("tiny.toml");
    std::fs::write(&file, TINY).unwrap();
    let f = file.to_str().unwrap();
    let (one, two) = (dir.join("one"), dir.join("two"));
    let o = experiment(&["--suite", f, "--threads", "1"], &one);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = experiment(&["--suite", f, "--threads", "1", "--jobs", "2"], &two);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(
        stderr.contains("[1/2] smoke seed 7: done in")
            && stderr.contains("[2/2] smoke seed 8: done in"),
        "{stderr}"
    );
    let without_timings = |p: PathBuf| {
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
        v["run"]["timings"] = serde_json::Value::Null;
        for (_, fl) in v["fl"].as_object_mut().unwrap() {
            fl["train_s"] = serde_json::Value::Null;
        }
        if let Some(c) = v["ladder"]["centralised_training"].as_object_mut() {
            c.insert("train_s".into(), serde_json::Value::Null);
        }
        v
    };
    for seed in [7, 8] {
        let rel = format!("smoke/seed{seed}/results.json");
        assert_eq!(
            without_timings(one.join(&rel)),
            without_timings(two.join(&rel)),
            "{rel}"
        );
    }
    let claims = |d: &Path| {
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("suite.json")).unwrap()).unwrap();
        (
            v["settings"][0]["pairs"].clone(),
            v["settings"][0]["claims"].clone(),
        )
    };
    assert_eq!(claims(&one), claims(&two));
}
