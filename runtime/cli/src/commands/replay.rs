//! `invs-runtime replay R.mcap [--rate 1.0|max] [--only edge|vehicle_K] [--verify]
//! [--weights W] [--prefix P]`: publishes the recorded inputs of one node into iceoryx2, runs the
//! real node on them (`node --replay-clock`, a child process) with a manual clock the replay
//! drives, and compares its outputs with the recorded ones (invs_replay::driver).
//! `--set fusion.FIELD=V` (and `--config FILE`, whose [fusion] section is taken) replays the
//! edge with other fusion settings on top of the recording's config: a what-if.
//! Not the experiment's source-data replay during FL (invs-experiment's `replay`).
//!
//! `invs-runtime replay --points BAG|KITTI_DIR …` runs a vehicle node on real LiDAR instead
//! (replay_points.rs); there `--config` (default config/crossroad.toml) and `--set` give the
//! node's whole config (detector weights and thresholds).

use anyhow::Context;
use invs_record::reader::Recording;
use invs_replay::driver::{self as replay, Only, ReplayOptions};
use std::path::{Path, PathBuf};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recording (`invs-runtime --record` or `invs-runtime record`).
    #[arg(required_unless_present = "points")]
    pub recording: Option<PathBuf>,
    /// Pace: a multiple of the recorded pace (1.0 = as recorded), or `max`.
    #[arg(long, default_value = "1.0", value_parser = parse_rate)]
    pub rate: Rate,
    /// The node to replay: `edge` (fusion) or `vehicle_K` (detector).
    #[arg(long, default_value = "edge")]
    pub only: Only,
    /// Exit non-zero unless every replayed output is identical to the recorded one.
    #[arg(long, conflicts_with = "points")]
    pub verify: bool,
    /// A vehicle's detector weights instead of the recorded ones (compare models on
    /// identical clouds).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// iceoryx2 prefix the replay runs under (default: a fresh one per replay, so no running
    /// system is touched); outside clients may subscribe there.
    #[arg(long)]
    pub prefix: Option<String>,
    #[command(flatten)]
    pub lidar: super::replay_points::PointsArgs,
}

#[derive(Debug, Clone, Copy)]
pub struct Rate(Option<f64>);

fn parse_rate(s: &str) -> Result<Rate, String> {
    if s == "max" {
        return Ok(Rate(None));
    }
    match s.parse::<f64>() {
        Ok(r) if r.is_finite() && r > 0.0 => Ok(Rate(Some(r))),
        _ => Err(format!(
            "{s:?}: a positive number (1.0 = recorded pace) or `max`"
        )),
    }
}

/// `config`: the `--config` given (None: none); `set`: the `--set` overrides.
pub fn run(
    args: Args,
    config: Option<&Path>,
    set: &[invs_scenario::Override],
) -> anyhow::Result<()> {
    let recording = match (&args.recording, &args.lidar.points) {
        (_, Some(points)) => {
            return super::replay_points::run(
                &args.lidar,
                points,
                args.weights.as_deref(),
                args.prefix.clone(),
                config,
            );
        }
        (Some(r), None) => r.clone(),
        (None, None) => anyhow::bail!("replay needs a recording (or --points BAG|KITTI_DIR)"),
    };
    anyhow::ensure!(
        args.weights.is_none() || args.only != Only::Edge,
        "--weights replaces a vehicle's detector; use it with --only vehicle_K"
    );
    // The recording's config, then FILE's [fusion] section, then each --set.
    let (mut overrides, mut config_note) = (Vec::new(), None);
    if let Some(file) = config {
        let (cfg, path) = invs_scenario::Config::load(file)?;
        overrides = fusion_section(&cfg)
            .with_context(|| format!("the [fusion] section of {}", path.display()))?;
        config_note = Some(format!(
            "--config {}: its [fusion] section replaced the recording's; the rest of the config \
             is the recording's (the replay feeds the recorded inputs)",
            path.display()
        ));
    }
    overrides.extend(set.iter().cloned());
    let any_override = !overrides.is_empty();
    let rec = Recording::read(&recording)?;
    let o = replay::replay(
        &rec,
        &ReplayOptions {
            only: args.only,
            rate: args.rate.0,
            weights: args.weights.clone(),
            exe: std::env::current_exe().context("cannot find the invs-runtime executable")?,
            prefix: args.prefix.clone(),
            overrides,
        },
    )?;
    for d in &o.differences {
        println!("  differs: {d}");
    }
    for n in config_note.iter().chain(&o.notes) {
        println!("  note: {n}");
    }
    if any_override && o.overridden.is_empty() {
        println!("  note: the fusion settings given are the recorded ones: nothing overridden");
    }
    println!("{}", o.summary_line());
    if args.verify && o.identical != o.frames {
        anyhow::bail!(
            "replay differs from the recording in {} of {} {}{}",
            o.frames - o.identical,
            o.frames,
            o.what,
            o.overridden_note()
        );
    }
    if args.verify && o.frames == 0 {
        anyhow::bail!("nothing to verify: the recording has no {}", o.what);
    }
    Ok(())
}

/// Every field of `cfg`'s [fusion] section as a `fusion.FIELD=VALUE` override.
fn fusion_section(cfg: &invs_scenario::Config) -> anyhow::Result<Vec<invs_scenario::Override>> {
    let toml::Value::Table(t) = toml::Value::try_from(&cfg.fusion)? else {
        anyhow::bail!("it does not serialise as a TOML table");
    };
    Ok(t.into_iter()
        .map(|(k, value)| invs_scenario::Override {
            key: format!("fusion.{k}"),
            value,
        })
        .collect())
}
