//! `invs-runtime experiment`: the paper's comparison of fusion and FL schemes, end to end
//! (see [`invs_experiment`]). Writes `results.json`, `results.md`, `ap_by_vehicle.png` and
//! `bins_radar.png` (and `pose_noise.png` with `--robustness`) into `--out`; with `--suite`, one
//! such folder per (setting, seed) and `suite.json` / `suite.md` over them.

use anyhow::{Context, bail};
use indicatif::MultiProgress;
use invs_experiment::{self as experiment, Options, report};
use invs_suite as suite;
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Also run the robustness figures: a poisoned client (NaN; ×100 with FedAvg and with the
    /// coordinate median) and the pose-noise sweep on the three fusion methods.
    #[arg(long)]
    pub robustness: bool,
    /// Pose-noise σ values of the sweep (metres for x/y and degrees for yaw at once).
    #[arg(long, value_delimiter = ',', default_value = "0,0.2,0.4,0.6")]
    pub noise_sigmas: Vec<f64>,
    /// The vehicle (1-based) that uploads the poisoned model.
    #[arg(long, default_value_t = 1)]
    pub poison_vehicle: usize,
    /// Worker threads (detection, FL runs).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Overrides `detector.weights` (e.g. the sedan-only stress case,
    /// `weights/pretrained_sedans.safetensors`).
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Overrides `learning.lr` (peak lr of the first round's local training).
    #[arg(long)]
    pub lr: Option<f32>,
    /// Overrides `learning.lr_final` (peak lr of the last round).
    #[arg(long)]
    pub lr_final: Option<f32>,
    /// A markdown file saying which choices were made on the validation scenario and how; it
    /// goes into results.json and results.md. With --replot it goes into results.md only (a
    /// choice written down after the run), and results.json keeps the run's notes.
    #[arg(long, value_name = "FILE")]
    pub notes: Option<PathBuf>,
    /// Only redraw results.md and the figures from an existing DIR/results.json (results.json
    /// is left as it is; without --notes, results.md keeps its "Choices made on validation").
    #[arg(long)]
    pub replot: bool,
    /// Run the experiment for every (setting, seed) of a suite file (e.g.
    /// config/suites/test_suite.toml) into DIR/<setting>/seed<S>/, then write DIR/suite.json and
    /// DIR/suite.md: each claim pooled over the seeds with a 95 % interval over scenarios and
    /// frame blocks. A scenario whose results.json exists is read, not rerun. --config is not
    /// read; --set applies to every scenario.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["replot", "weights", "lr", "lr_final", "notes"])]
    pub suite: Option<PathBuf>,
    /// With --suite: only these settings (by name).
    #[arg(long, value_delimiter = ',', requires = "suite")]
    pub settings: Option<Vec<String>>,
    /// With --suite: only these of its seeds.
    #[arg(long, value_delimiter = ',', requires = "suite")]
    pub seeds: Option<Vec<u64>>,
    /// With --suite: scenarios run at the same time, each with --threads threads (on two
    /// cores: `--jobs 2 --threads 1`, the two FL runs of a scenario then in turn).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64), requires = "suite")]
    pub jobs: u32,
    /// Skip the ladder's extra rungs: centralised fine-tuning (`learning.centralised_epochs`
    /// epochs on all vehicles' perfect labels pooled) and the oracle (`learning.oracle_weights`).
    /// The ladder then shows source, EDFL and perfect FL, its ratios undefined.
    #[arg(long)]
    pub no_ladder: bool,
    /// Only the training frames and their labels: writes DIR/labels.json (the EDFL labels
    /// against the perfect ones, per body type too) and prints it, and DIR/label_pairs.jsonl
    /// (each perfect label beside the EDFL label that overlaps it most) — a label rule's
    /// effect in a minute, before a full run.
    #[arg(long, conflicts_with_all = ["replot", "suite", "robustness"])]
    pub labels_only: bool,
    /// Also write every trained model into this folder (`perfect_fl.safetensors`,
    /// `edfl.safetensors`, …, `centralised.safetensors`), to inspect one with
    /// `invs-runtime train --eval-only FILE --errors`.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["replot", "suite", "labels_only"])]
    pub save_models: Option<PathBuf>,
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    if args.replot {
        let p = args.out.join("results.json");
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        let mut r: report::Results =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?;
        if let Some(n) = &args.notes {
            r.run.notes = Some(read_notes(n)?);
        } else if let Some(n) = std::fs::read_to_string(args.out.join("results.md"))
            .ok()
            .and_then(|md| report::notes_in_markdown(&md))
        {
            r.run.notes = Some(n);
        }
        report::write_report(&r, &args.out)?;
        println!("redrew {}", args.out.display());
        return Ok(());
    }
    if args.poison_vehicle == 0 {
        bail!("--poison-vehicle is 1-based (1 = the first intelligent vehicle)");
    }
    if let Some(s) = args
        .noise_sigmas
        .iter()
        .find(|s| !s.is_finite() || **s < 0.0)
    {
        bail!("--noise-sigmas: {s} is not a non-negative number");
    }
    if let Some(file) = &args.suite {
        return run_suite(file, &args);
    }
    let (mut cfg, cfg_path) = super::load_config(config)?;
    if let Some(w) = &args.weights {
        cfg.detector.weights = w.clone();
    }
    if let Some(lr) = args.lr {
        cfg.learning.lr = lr;
    }
    if let Some(lr) = args.lr_final {
        cfg.learning.lr_final = lr;
    }
    if args.lr.is_some() || args.lr_final.is_some() {
        use invs_config::Validate;
        cfg.learning
            .validate("learning")
            .map_err(|e| anyhow::anyhow!("--lr/--lr-final: {e}"))?;
    }
    let opts = Options {
        robustness: args.robustness,
        noise_sigmas: args.noise_sigmas,
        poison_vehicle: args.poison_vehicle - 1,
        threads: args.threads.max(1),
        config_path: cfg_path.display().to_string(),
        notes: args.notes.as_deref().map(read_notes).transpose()?,
        ladder: !args.no_ladder,
        save_models: args.save_models.clone(),
    };
    let mp = MultiProgress::new();
    if args.labels_only {
        let (r, pairs) = experiment::labels_only(&cfg, &opts, &mp)?;
        mp.clear().ok();
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        let path = args.out.join("labels.json");
        std::fs::write(&path, serde_json::to_string_pretty(&r)?)
            .with_context(|| format!("writing {}", path.display()))?;
        write_label_pairs(&args.out.join("label_pairs.jsonl"), &pairs)?;
        println!(
            "labels of {} -> {}: EDFL {} against perfect {}; precision / recall {:.1} / {:.1} % at \
             BEV IoU > 0.7, {:.1} / {:.1} % at > 0.5, {:.1} / {:.1} % at 3D IoU > 0.7",
            cfg.scenario.name,
            path.display(),
            r.edfl_labels,
            r.perfect_labels,
            100.0 * r.edfl_label_precision_07,
            100.0 * r.edfl_label_recall_07,
            100.0 * r.edfl_label_precision_05,
            100.0 * r.edfl_label_recall_05,
            100.0 * r.edfl_label_precision_3d_07,
            100.0 * r.edfl_label_recall_3d_07,
        );
        if r.edfl_refined + r.edfl_refine_few_points + r.edfl_refine_not_one_object > 0 {
            println!(
                "  refined on the vehicles' points: {} changed, {} with too few points, {} on no single vehicle; \
                 {} lengths measured, {} labels lengthened from them",
                r.edfl_refined,
                r.edfl_refine_few_points,
                r.edfl_refine_not_one_object,
                r.edfl_size_prior_shapes,
                r.edfl_lengthened
            );
            if r.edfl_reoriented > 0 {
                println!(
                    "  of the changed, {} first turned to the heading their points show",
                    r.edfl_reoriented
                );
            }
        }
        if r.edfl_discovered > 0 {
            println!(
                "  discovered on the vehicles' points: {} labels, {} kept; {} joined to the label they continue",
                r.edfl_discovered, r.edfl_discovered_kept, r.edfl_discovered_merged
            );
        }
        for (kind, k) in &r.edfl_recall_by_kind {
            let pct = |n: u64| 100.0 * n as f64 / k.perfect.max(1) as f64;
            println!(
                "  {kind:<6} {:>5} perfect labels, covered {:.1} % at BEV IoU > 0.1, {:.1} % at > 0.5, {:.1} % at > 0.7",
                k.perfect,
                pct(k.covered_01),
                pct(k.covered_05),
                pct(k.covered_07)
            );
        }
        return Ok(());
    }
    let results = experiment::run(&cfg, &opts, &mp)?;
    mp.clear().ok();
    report::write_all(&results, &args.out)?;
    let all = |k: &str| {
        results
            .schemes
            .get(k)
            .and_then(|m| m.get("all"))
            .map(|e| (e.bev_r40.unwrap_or(0.0), e.three_d_r40.unwrap_or(0.0)))
            .unwrap_or_default()
    };
    println!(
        "experiment {} done in {:.0} s -> {}",
        results.run.scenario,
        results.run.timings.total_s,
        args.out.display()
    );
    for s in experiment::scheme::Scheme::ALL {
        let (b, d) = all(s.key());
        let name = s.label();
        println!(
            "  {name:<20} all: AP_BEV {:5.1}  AP_3D {:5.1}",
            100.0 * b,
            100.0 * d
        );
    }
    if let Some(l) = &results.ladder {
        let pct = experiment::ladder::ratio_cell;
        println!(
            "  ladder: closed gap alone BEV {} / 3D {}, fused BEV {} / 3D {}; FL efficiency alone \
             BEV {} / 3D {}, fused BEV {} / 3D {}",
            pct(l.closed_gap.alone.bev),
            pct(l.closed_gap.alone.three_d),
            pct(l.closed_gap.fused.bev),
            pct(l.closed_gap.fused.three_d),
            pct(l.fl_efficiency.alone.bev),
            pct(l.fl_efficiency.alone.three_d),
            pct(l.fl_efficiency.fused.bev),
            pct(l.fl_efficiency.fused.three_d),
        );
    }
    Ok(())
}

fn run_suite(file: &Path, args: &Args) -> anyhow::Result<()> {
    let suite =
        suite::Suite::load(file)?.select(args.settings.as_deref(), args.seeds.as_deref())?;
    let ro = suite::RunOptions {
        experiment: Options {
            robustness: args.robustness,
            noise_sigmas: args.noise_sigmas.clone(),
            poison_vehicle: args.poison_vehicle - 1,
            threads: args.threads.max(1),
            ladder: !args.no_ladder,
            ..Options::default()
        },
        overrides: super::overrides(),
        progress: std::sync::Arc::new(|line: &str| eprintln!("{line}")),
        jobs: args.jobs as usize,
    };
    let r =
        suite::run(&suite, &args.out, &ro).with_context(|| format!("suite {}", file.display()))?;
    println!(
        "suite {} done -> {} and {}",
        r.suite,
        args.out.join("suite.json").display(),
        args.out.join("suite.md").display()
    );
    for st in &r.settings {
        println!("  {} ({} scenarios):", st.name, st.scenarios.len());
        for c in &st.claims {
            println!("    {:<3} {:<70} {}", c.id, c.claim, c.verdict.word());
        }
    }
    Ok(())
}

fn read_notes(p: &Path) -> anyhow::Result<String> {
    std::fs::read_to_string(p).with_context(|| format!("reading --notes {}", p.display()))
}

/// One JSON object per line, per perfect label (`experiment --labels-only`).
fn write_label_pairs(path: &Path, pairs: &[experiment::labels::LabelPair]) -> anyhow::Result<()> {
    use std::io::Write;
    let write = || -> anyhow::Result<()> {
        let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
        for p in pairs {
            serde_json::to_writer(&mut w, p)?;
            w.write_all(b"\n")?;
        }
        w.flush()?;
        Ok(())
    };
    write().with_context(|| format!("writing {}", path.display()))
}
