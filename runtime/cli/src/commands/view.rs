//! `invs-runtime view --prefix P [--addr ADDR]`: the live view of a running system for
//! Foxglove and Lichtblick — an outside client of its services serving the Foxglove WebSocket
//! protocol with the recording's view channels (invs_viewer), until Ctrl-C / SIGTERM or
//! `--duration`. `--config` must be the running system's scenario (K, rate).
//! `invs-runtime --config FILE --view` starts this as a child process of the run.

use anyhow::Context;
use invs_realtime::run::orchestrator::parse_duration;
use invs_transport::Domain;
use invs_viewer::ViewerOptions;
use std::io::Write as _;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

// The line `view` prints on stdout once it serves (the `--view` run waits for it).
use invs_realtime::run::viewer_child::READY_PREFIX;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// iceoryx2 prefix of the running system (default: `[runtime] prefix`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Address to serve the Foxglove WebSocket protocol on (port 0: any free port).
    #[arg(long, value_name = "ADDR", default_value = invs_viewer::DEFAULT_ADDR)]
    pub addr: SocketAddr,
    /// Messages a client's queue holds; the server drops the oldest for a slower client.
    #[arg(long, value_name = "N", default_value_t = invs_viewer::DEFAULT_BACKLOG)]
    pub backlog: usize,
    /// Lower this process's priority by N (nice) so it yields the CPU to the nodes.
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub nice: i32,
    /// Stop after this long (default: until Ctrl-C / SIGTERM).
    #[arg(long, value_parser = parse_duration)]
    pub duration: Option<Duration>,
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    // First, before any thread starts: they all inherit it (the server's included).
    invs_viewer::lower_priority(args.nice);
    let (cfg, _) = super::load_config(config)?;
    let prefix = args.prefix.unwrap_or_else(|| cfg.runtime.prefix.clone());
    let domain = Domain::new(&prefix)?;
    let mut opts = ViewerOptions::new(
        args.addr,
        cfg.traffic.intelligent_vehicles,
        cfg.scenario.rate_hz,
    );
    opts.backlog = args.backlog;
    let stop = Arc::new(AtomicBool::new(false));
    if let Some(d) = args.duration {
        let s = Arc::clone(&stop);
        std::thread::spawn(move || {
            std::thread::sleep(d);
            s.store(true, Ordering::SeqCst);
        });
    }
    let s = invs_viewer::serve(&domain, &opts, &stop, |addr| {
        println!(
            "{READY_PREFIX}{addr} (prefix {prefix:?}, {} vehicles): open it in Foxglove or \
             Lichtblick (Open connection → Foxglove WebSocket); Ctrl-C stops",
            opts.vehicles
        );
        let _ = std::io::stdout().flush();
    })
    .with_context(|| format!("live view of prefix {prefix:?} on {}", args.addr))?;
    eprintln!(
        "live view ended: {} clients, {} samples taken ({} unwatched, {} passed over for a \
         newer one), {} messages served",
        s.clients, s.samples, s.unwatched, s.older_skipped, s.messages
    );
    Ok(())
}
