//! `invs-runtime record --prefix P --out R.mcap`: attaches to a running system as an outside
//! client and records every service into an MCAP file until Ctrl-C or `--duration`
//! (invs_replay::recorder). `--config` must be the running system's scenario (K, rates).

use anyhow::Context;
use invs_realtime::run::orchestrator::parse_duration;
use invs_replay::recorder::{self, RecorderOptions};
use invs_transport::Domain;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// iceoryx2 prefix of the running system (default: `[runtime] prefix`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// MCAP file to write.
    #[arg(long, value_name = "R.mcap")]
    pub out: PathBuf,
    /// Stop after this long (default: until Ctrl-C / SIGTERM).
    #[arg(long, value_parser = parse_duration)]
    pub duration: Option<Duration>,
    /// Record the clouds of every N-th frame only (0: none).
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub clouds: u32,
    /// Raw channels only (no Foxglove view channels).
    #[arg(long)]
    pub no_views: bool,
    /// What the recording holds besides the raw channels: `invs` (Foxglove views, protobuf) or
    /// `ros2` (ROS 2 messages in CDR, written as the rosbag2 folder OUT minus `.mcap`).
    #[arg(long, value_name = "PROFILE", default_value = "invs", value_parser = str::parse::<invs_record::Profile>)]
    pub profile: invs_record::Profile,
    /// Fault injection (tests): stamp this message layout hash (hex) into the recording, as a
    /// build from other invs-msgs would.
    #[arg(long, hide = true, value_parser = parse_hex)]
    pub layout_hash_override: Option<u64>,
}

fn parse_hex(s: &str) -> Result<u64, String> {
    u64::from_str_radix(s.trim_start_matches("0x"), 16).map_err(|e| format!("{s:?}: {e}"))
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    let prefix = args.prefix.unwrap_or_else(|| cfg.runtime.prefix.clone());
    let domain = Domain::new(&prefix)?;
    let mut opts =
        RecorderOptions::new(&args.out, &cfg, &path, &prefix, 0).with_clouds_every(args.clouds);
    opts.meta.views = !args.no_views;
    let mut opts = opts.with_profile(args.profile);
    if let Some(h) = args.layout_hash_override {
        opts.meta.layout = invs_msgs_layout(h);
    }
    let stop = Arc::new(AtomicBool::new(false));
    if let Some(d) = args.duration {
        let s = Arc::clone(&stop);
        std::thread::spawn(move || {
            std::thread::sleep(d);
            s.store(true, Ordering::SeqCst);
        });
    }
    eprintln!(
        "recording prefix {prefix:?} into {} (Ctrl-C stops)",
        args.out.display()
    );
    let r = recorder::record_foreground(&domain, &opts, &stop)
        .with_context(|| format!("recording {}", args.out.display()))?;
    println!(
        "recorded {}: {} messages, {:.1} MB, {} samples dropped",
        r.path,
        r.messages.values().sum::<u64>(),
        r.bytes as f64 / 1e6,
        r.dropped
    );
    for (topic, n) in &r.messages {
        println!("  {topic}: {n}");
    }
    if let Some(e) = r.error {
        anyhow::bail!("{e}");
    }
    Ok(())
}

fn invs_msgs_layout(h: u64) -> String {
    format!("{h:016x}")
}
