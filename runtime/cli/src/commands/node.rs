//! `invs-runtime node world|vehicle --id K|edge`: one node of the real-time system, so the same
//! system can be started by hand in several terminals or containers (same `--prefix`).

use invs_realtime::nodes::{self, NodeContext};
use invs_realtime::transport::{Domain, set_layout_override};
use std::path::Path;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// iceoryx2 prefix of the run's domain (default: `[runtime] prefix`).
    #[arg(long)]
    pub prefix: Option<String>,
    /// Run id stamped by the world (0: the world picks one, the others adopt it).
    #[arg(long, default_value_t = 0)]
    pub run_id: u64,
    /// Intelligent vehicles K, overriding `[traffic] intelligent_vehicles` (every node of a
    /// system must be started with the same K).
    #[arg(long, value_name = "K")]
    pub vehicles: Option<u32>,
    /// Fault injection (tests): claim this message layout hash (hex), as a peer built from a
    /// different invs-msgs would.
    #[arg(long, hide = true, value_parser = parse_hex)]
    pub layout_hash_override: Option<u64>,
    /// Run on the clock of `invs-runtime replay` (its steps on `invs/replay/clock`) instead of
    /// CLOCK_MONOTONIC; the replay starts the node so (edge or vehicle).
    #[arg(long)]
    pub replay_clock: bool,
    #[command(subcommand)]
    pub role: Role,
}

#[derive(Debug, clap::Subcommand)]
pub enum Role {
    /// The world: frame clock, LiDAR clouds, frame ticks and ground truth.
    World {
        /// Frame sequence number of the first frame (a restarted world continues the count).
        #[arg(long, default_value_t = 0)]
        first_seq: u64,
        /// Start the scenario over when it ends.
        #[arg(long)]
        repeat: bool,
    },
    /// An intelligent vehicle: detector on its cloud, object list out.
    Vehicle {
        /// 0-based vehicle index.
        #[arg(long)]
        id: u32,
        /// Fault injection (tests): send malformed lists.
        #[arg(long, hide = true)]
        inject_malformed: bool,
        /// Fault injection (tests): upload the locally trained model with NaN values.
        #[arg(long, hide = true)]
        inject_nan_upload: bool,
        /// Fault injection (tests): a detector 150 ms slower per cloud.
        #[arg(long, hide = true)]
        inject_slow_detector: bool,
    },
    /// The edge: fuses the object lists into the global map.
    Edge,
}

fn parse_hex(s: &str) -> Result<u64, String> {
    u64::from_str_radix(s.trim_start_matches("0x"), 16).map_err(|e| format!("{s:?}: {e}"))
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let (cfg, path) = super::load_config(config)?;
    let cfg = match args.vehicles {
        Some(k) => invs_realtime::orchestrator::with_vehicles(&cfg, &path, k)?,
        None => cfg,
    };
    if let Some(h) = args.layout_hash_override {
        set_layout_override(h);
    }
    let prefix = args
        .prefix
        .clone()
        .unwrap_or_else(|| cfg.runtime.prefix.clone());
    let domain = Domain::new(&prefix)?;
    let name = match &args.role {
        Role::World { .. } => "world".to_string(),
        Role::Vehicle { id, .. } => format!("vehicle_{id}"),
        Role::Edge => "edge".to_string(),
    };
    // One node of each name per domain; what a dead one left behind is reclaimed first.
    domain.refuse_if_running(|n| n == name)?;
    domain.reclaim_stale()?;
    let mut ctx = NodeContext::new(cfg, domain, args.run_id);
    if args.replay_clock {
        match &args.role {
            Role::World { .. } => anyhow::bail!(
                "--replay-clock: the world is not replayed (a replay publishes its recorded samples)"
            ),
            // The fault sleeps on the node's clock, which only the replayer moves.
            Role::Vehicle {
                inject_slow_detector: true,
                ..
            } => anyhow::bail!("--replay-clock cannot be combined with --inject-slow-detector"),
            _ => {}
        }
        ctx = ctx.following_replay();
    }
    match args.role {
        Role::World { first_seq, repeat } => {
            let opts = nodes::world::WorldOptions { first_seq, repeat };
            let cfg = ctx.cfg.clone();
            nodes::world::run(&ctx, opts, || nodes::sim_world::make(&cfg))?;
        }
        Role::Vehicle {
            id,
            inject_malformed,
            inject_nan_upload,
            inject_slow_detector,
        } => nodes::vehicle::run(
            &ctx,
            id,
            nodes::vehicle::Faults {
                malformed: inject_malformed,
                nan_upload: inject_nan_upload,
                slow_detector: inject_slow_detector,
            },
        )?,
        Role::Edge => {
            let total = nodes::edge::run(&ctx)?;
            eprintln!(
                "edge: {} maps, {} late lists, {} rejected lists, {} rejected objects, {} skipped frames",
                total.maps,
                total.late_lists,
                total.rejected_lists,
                total.rejected_objects,
                total.skipped_frames
            );
        }
    }
    Ok(())
}
