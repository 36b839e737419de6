//! `invs-runtime node world|vehicle --id K|edge`: one node of the real-time system, so the same
//! system can be started by hand in several terminals or containers (same `--prefix`).

use invs_nodes::{self as nodes, NodeContext};
use invs_transport::{Domain, set_layout_override};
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
        /// Multi-host, the edge host: publish the ticks and the truth but no clouds (each
        /// vehicle host makes its own).
        #[arg(long, conflicts_with = "follow")]
        no_clouds: bool,
        /// Multi-host, vehicle K's host: no frame clock; follow the frame ticks that cross
        /// from the edge host and publish vehicle K's cloud only.
        #[arg(long, value_name = "K")]
        follow: Option<u32>,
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
    /// Noise-model vehicles A..B in one process (`[runtime] detector = "noise-model"`,
    /// synthetic load): each its own node and services, lists from the detector's error model.
    Fleet {
        /// Vehicles A to B − 1 (`A..B`), or one vehicle K.
        #[arg(long, value_name = "A..B", value_parser = nodes::fleet::parse_range)]
        vehicles: std::ops::Range<u32>,
    },
    /// Multi-host: this host's bridge (zenoh between hosts, signed; `[network]`).
    Bridge(BridgeArgs),
    /// Multi-edge (`multihost --edges N`): the cloud host, averaging the edges' models every
    /// `[learning] cloud_every_rounds` edge rounds (invs-bridge's `cloud`).
    Cloud(CloudArgs),
}

/// `node cloud`: the cloud host's zenoh side and its rounds.
#[derive(Debug, clap::Args)]
pub struct CloudArgs {
    /// Edges of the run (their keys `edge_<e>.pub` are in --keys).
    #[arg(long)]
    pub edges: u32,
    /// zenoh endpoint to listen on (repeatable), e.g. tcp/10.232.0.1:7448.
    #[arg(long, required = true)]
    pub listen: Vec<String>,
    /// Folder with `cloud.key` and every `edge_<e>.pub`.
    #[arg(long)]
    pub keys: std::path::PathBuf,
    /// The cloud link's zenoh key prefix (the edges' `--cloud-key-prefix`).
    #[arg(long)]
    pub key_prefix: String,
    /// Write the cloud's rounds and traffic to this JSON file every second.
    #[arg(long)]
    pub stats: Option<std::path::PathBuf>,
}

/// `node bridge`: what the command line changes of `[network]`, and the fault injection.
#[derive(Debug, clap::Args)]
pub struct BridgeArgs {
    /// This host's role, overriding `[network] role`.
    #[arg(long, value_enum)]
    pub role: Option<BridgeRole>,
    /// The vehicle of this host (role vehicle), overriding `[network] vehicle_id`.
    #[arg(long)]
    pub id: Option<u32>,
    /// Write the bridge's stats (bytes, latency, rejections) to this JSON file every second.
    #[arg(long)]
    pub stats: Option<std::path::PathBuf>,
    /// zenoh endpoint to listen on, replacing `[network] listen` (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// zenoh endpoint to connect to, replacing `[network] connect` (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// Delay added to every message this host receives (ms), replacing `[network] delay_ms`.
    #[arg(long)]
    pub delay_ms: Option<f64>,
    /// Fraction of received messages dropped, replacing `[network] loss`.
    #[arg(long)]
    pub loss: Option<f64>,
    /// Fault injection (tests): after every N-th list also send it forged, replayed and
    /// unsigned.
    #[arg(long, hide = true, default_value_t = 0)]
    pub inject_bad_every: u32,
    /// The injected delay and loss end at this CLOCK_REALTIME (ns since the epoch): the
    /// link heals (`multihost --impair-for`); 0 = they last.
    #[arg(long, default_value_t = 0)]
    pub impair_until_realtime_ns: u64,
    /// Publish the global map (and with `[network.ros2] vehicle_lists` the lists) as ROS 2
    /// topics by rmw_zenoh's conventions (`[network.ros2] enabled`); with `[network] role =
    /// "single"` the bridge does only this.
    #[arg(long)]
    pub ros2: bool,
    /// Multi-edge, the edge host: the folder with this edge's cloud-link key
    /// (`edge_<e>.key`) and `cloud.pub`; the cloud's endpoint goes in --connect.
    #[arg(long, requires_all = ["edge_index", "cloud_key_prefix"])]
    pub cloud_keys: Option<std::path::PathBuf>,
    /// Multi-edge: this edge's index among the run's edges.
    #[arg(long)]
    pub edge_index: Option<u32>,
    /// Multi-edge: the cloud link's zenoh key prefix.
    #[arg(long)]
    pub cloud_key_prefix: Option<String>,
    /// Fault injection (tests): take the link to the cloud down once N cloud models came.
    #[arg(long, hide = true, default_value_t = 0)]
    pub inject_cloud_link_down_after: u32,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum BridgeRole {
    Edge,
    Vehicle,
}

fn parse_hex(s: &str) -> Result<u64, String> {
    u64::from_str_radix(s.trim_start_matches("0x"), 16).map_err(|e| format!("{s:?}: {e}"))
}

pub fn run(config: &Path, args: Args) -> anyhow::Result<()> {
    let ctx = context(config, &args)?;
    match args.role {
        Role::World {
            first_seq,
            repeat,
            no_clouds,
            follow,
        } => {
            let cfg = ctx.cfg.clone();
            match follow {
                Some(k) => {
                    nodes::world::run_follower(&ctx, k, || nodes::sim_world::make(&cfg))?;
                }
                None => {
                    let opts = nodes::world::WorldOptions {
                        first_seq,
                        repeat,
                        no_clouds,
                    };
                    nodes::world::run(&ctx, opts, || nodes::sim_world::make(&cfg))?;
                }
            }
        }
        Role::Bridge(b) => bridge(&ctx, b)?,
        Role::Cloud(c) => cloud(&ctx, c)?,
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
        Role::Fleet { vehicles } => nodes::fleet::run(&ctx, vehicles)?,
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

/// The node's config (with `--vehicles`), its domain (refused when a node of its name runs
/// there) and, with `--replay-clock`, the replayer's clock.
fn context(config: &Path, args: &Args) -> anyhow::Result<NodeContext> {
    let (cfg, path) = super::load_config(config)?;
    let cfg = match args.vehicles {
        Some(k) => invs_realtime::run::orchestrator::with_vehicles(&cfg, &path, k)?,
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
        Role::Fleet { vehicles } => format!("vehicle_{}", vehicles.start),
        Role::Bridge(_) => "bridge_out".to_string(),
        Role::Cloud(_) => "cloud".to_string(),
    };
    // One node of each name per domain; what a dead one left behind is reclaimed first.
    domain.refuse_if_running(|n| n == name)?;
    domain.reclaim_stale()?;
    let ctx = NodeContext::new(cfg, domain, args.run_id);
    if !args.replay_clock {
        return Ok(ctx);
    }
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
    Ok(ctx.following_replay())
}

/// `node bridge`: `[network]` with the command line's changes, validated, then the bridge.
fn bridge(ctx: &NodeContext, b: BridgeArgs) -> anyhow::Result<()> {
    let BridgeArgs {
        role,
        id,
        stats,
        listen,
        connect,
        delay_ms,
        loss,
        inject_bad_every,
        impair_until_realtime_ns,
        cloud_keys,
        edge_index,
        cloud_key_prefix,
        inject_cloud_link_down_after,
        ros2,
    } = b;
    let mut net = ctx.cfg.network.clone();
    if !listen.is_empty() {
        net.listen = listen;
    }
    if !connect.is_empty() {
        net.connect = connect;
    }
    if let Some(d) = delay_ms {
        net.delay_ms = d;
    }
    if let Some(l) = loss {
        net.loss = l;
    }
    {
        use invs_config::Validate;
        net.validate("network")
            .map_err(|e| anyhow::anyhow!("invalid bridge option: {e}"))?;
    }
    match role {
        Some(BridgeRole::Edge) => net.role = invs_scenario::HostRole::Edge,
        Some(BridgeRole::Vehicle) => net.role = invs_scenario::HostRole::Vehicle,
        None => {}
    }
    if let Some(k) = id {
        net.vehicle_id = k;
    }
    net.ros2.enabled |= ros2;
    let frame_period_ns = (1e9 / ctx.cfg.scenario.rate_hz) as u64;
    if net.role == invs_scenario::HostRole::Single && net.ros2.enabled {
        return ros2_only(ctx, net, stats, frame_period_ns);
    }
    let s = invs_bridge::bridge::run(invs_bridge::bridge::BridgeOptions {
        net,
        vehicles: ctx.cfg.traffic.intelligent_vehicles,
        domain: ctx.domain.clone(),
        stats,
        inject_bad_every,
        learning: ctx.cfg.learning.enabled,
        impair_until_realtime_ns,
        frame_period_ns,
        cloud: cloud_keys.map(|keys_dir| invs_bridge::cloud::CloudLinkOptions {
            keys_dir,
            edge_index: edge_index.unwrap_or(0),
            key_prefix: cloud_key_prefix.unwrap_or_default(),
            link_down_after: inject_cloud_link_down_after,
        }),
    })?;
    eprintln!(
        "bridge {}: {} ticks, {} messages rejected",
        s.host,
        s.ticks,
        s.rejected.total()
    );
    Ok(())
}

/// `node cloud`: w⁰ from `[detector] weights`, then the cloud's rounds until SIGTERM.
fn cloud(ctx: &NodeContext, c: CloudArgs) -> anyhow::Result<()> {
    let cfg = &ctx.cfg;
    let det = invs_perception::Detector::from_weights(
        &cfg.detector.weights,
        invs_perception::DecodeParams::from_config(&cfg.detector),
    )
    .map_err(|e| {
        anyhow::anyhow!(
            "the cloud cannot load w⁰ {}: {e}",
            cfg.detector.weights.display()
        )
    })?;
    let initial = invs_learning::perception::global_from_params(det.net.params())?;
    let s = invs_bridge::cloud::run(invs_bridge::cloud::CloudOptions {
        edges: c.edges,
        listen: c.listen,
        keys_dir: c.keys,
        key_prefix: c.key_prefix,
        learning: cfg.learning.clone(),
        initial,
        stats: c.stats,
    })?;
    eprintln!(
        "cloud: {} rounds, {} messages rejected",
        s.rounds.len(),
        s.rejected.total()
    );
    Ok(())
}

/// `node bridge --ros2` on a one-host system: the ROS 2 topics only, until SIGINT/SIGTERM.
fn ros2_only(
    ctx: &NodeContext,
    net: invs_scenario::NetworkConfig,
    stats: Option<std::path::PathBuf>,
    frame_period_ns: u64,
) -> anyhow::Result<()> {
    let s = invs_bridge::ros2::run_host(&invs_bridge::ros2::Ros2Options {
        cfg: net.ros2,
        domain: ctx.domain.clone(),
        vehicles: ctx.cfg.traffic.intelligent_vehicles,
        own_vehicle: None,
        frame_period_ns,
        stats,
    })?;
    let put: Vec<String> = s
        .topics
        .iter()
        .map(|(t, n)| format!("{t} {}", n.messages))
        .collect();
    eprintln!("bridge ros2 (domain {}): {}", s.domain_id, put.join(", "));
    Ok(())
}
