//! The bridge process of one host: iceoryx2 inside the host, zenoh between hosts.
//! Not the fuzz harness of the same name (tests/fuzz's `bridge`).
//!
//! Two threads, each with its own iceoryx2 node (ports are `!Send`):
//! - **out** waits on the local services that leave this host (edge: frame tick and global
//!   map; vehicle k: its object list), signs each sample into an [`envelope`] and puts it on
//!   its zenoh key expression;
//! - **in** takes what zenoh delivers (edge: every vehicle's list; vehicle: tick and map),
//!   verifies the signature and the counter, applies the injected delay and loss, maps the
//!   sender's CLOCK_MONOTONIC stamps onto this host's clock (through CLOCK_REALTIME) and
//!   publishes the sample on the local iceoryx2 service of the same name.
//!
//! What crosses is a fixed table ([`crossing_services`]): point clouds are not in it, so
//! they cannot leave their host; the out thread still measures the local cloud size
//! (`raw_cloud_bytes_per_frame`) to set the crossing bytes beside it. Stats go to a JSON file
//! every second and at exit. A malformed, forged or replayed message is counted and dropped;
//! nothing a peer sends ends the bridge.

use crate::codec::{self, StampMap};
use crate::envelope::{
    self, Channel, EDGE_SENDER, Keyring, RejectCounts, Verified, Verifier, sender_name,
};
pub use crate::link::{
    BridgeStats, Crossing, Injected, LinkLatency, Traffic, crossing_services, key_expr, real_now_ns,
};
use crate::link::{STOP, Sealer, Shared};
use anyhow::Context;
use ed25519_dalek::SigningKey;
use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use invs_msgs::{
    FrameHeader, FrameTick, GLOBAL_MAP_CAPACITY, MapHeader, MapObject, OBJECT_LIST_CAPACITY,
    ObjectMsg,
};
use invs_scenario::{HostRole, NetworkConfig};
use invs_transport::{self as transport, Domain, WaitSetContext};
use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use zenoh::Wait;

/// Who this bridge is.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    pub net: NetworkConfig,
    /// Intelligent vehicles K of the system (the edge subscribes to each one's list).
    pub vehicles: u32,
    pub domain: Domain,
    /// Where the stats JSON goes (rewritten every second).
    pub stats: Option<PathBuf>,
    /// Fault injection (tests): every N-th list also goes out forged, replayed and unsigned.
    pub inject_bad_every: u32,
    /// Live FL (`[learning] enabled`): also relay g, the uploads and their acks ([`crate::fl`]).
    pub learning: bool,
    /// The injected delay and loss end at this CLOCK_REALTIME (ns): the link heals; 0 = never.
    pub impair_until_realtime_ns: u64,
    /// The scenario's frame period (ns): the ROS 2 markers' lifetime ([`crate::ros2`]).
    pub frame_period_ns: u64,
    /// Multi-edge runs, the edge host: its link to the cloud ([`crate::cloud`]), carried by
    /// the FL thread.
    pub cloud: Option<crate::cloud::CloudLinkOptions>,
}

/// A message zenoh delivered, with this host's monotonic clock read in the callback.
struct Arrival {
    bytes: Vec<u8>,
    recv_mono_ns: u64,
    /// Which crossing it came in on (index into the table).
    crossing: usize,
}

fn zenoh_config(net: &NetworkConfig) -> anyhow::Result<zenoh::Config> {
    let mut c = if net.zenoh_config.is_empty() {
        zenoh::Config::default()
    } else {
        zenoh::Config::from_file(&net.zenoh_config).map_err(|e| {
            anyhow::anyhow!("cannot read the zenoh config {}: {e}", net.zenoh_config)
        })?
    };
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
    };
    set(&mut c, "mode", "\"peer\"".into())?;
    // Only the endpoints of [network]: no multicast or gossip discovery, so traffic goes
    // exactly where the config says.
    set(&mut c, "scouting/multicast/enabled", "false".into())?;
    set(&mut c, "scouting/gossip/enabled", "false".into())?;
    set(
        &mut c,
        "listen/endpoints",
        serde_json::to_string(&net.listen)?,
    )?;
    set(
        &mut c,
        "connect/endpoints",
        serde_json::to_string(&net.connect)?,
    )?;
    // zenoh's peer default (no connect timeout, no exit on failure) connects in the
    // background and retries, so a vehicle host that starts before the edge (or outlives an
    // edge restart) connects by itself; a connect timeout of 0 would try once only.
    set(&mut c, "connect/exit_on_failure", "false".into())?;
    set(
        &mut c,
        "connect/retry",
        r#"{"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}"#.into(),
    )?;
    Ok(c)
}

/// The crossings this host sends (out) and receives (in), as indices into the table.
fn split(role: HostRole, me: u32, table: &[Crossing]) -> (Vec<usize>, Vec<usize>) {
    let mut out = Vec::new();
    let mut inp = Vec::new();
    for (i, c) in table.iter().enumerate() {
        let up = c.channel == Channel::Objects;
        match role {
            HostRole::Edge => {
                if up {
                    inp.push(i)
                } else {
                    out.push(i)
                }
            }
            HostRole::Vehicle => {
                if up {
                    if c.vehicle == Some(me) {
                        out.push(i)
                    }
                } else {
                    inp.push(i)
                }
            }
            HostRole::Single => {}
        }
    }
    (out, inp)
}

/// `invs-runtime node bridge`: runs until SIGINT/SIGTERM.
pub fn run(opts: BridgeOptions) -> anyhow::Result<BridgeStats> {
    let net = &opts.net;
    anyhow::ensure!(
        net.role != HostRole::Single,
        "[network] role = \"single\" has nothing to bridge: set role = \"edge\" or \"vehicle\" \
         (or --role)"
    );
    anyhow::ensure!(
        net.role != HostRole::Vehicle || net.vehicle_id < opts.vehicles,
        "[network] vehicle_id = {} but the scenario has {} intelligent vehicles",
        net.vehicle_id,
        opts.vehicles
    );
    invs_transport::stop_signal::raise_on_stop_signals(&STOP)
        .context("cannot install the SIGINT/SIGTERM handler")?;
    let me = match net.role {
        HostRole::Vehicle => net.vehicle_id,
        _ => EDGE_SENDER,
    };
    let host = sender_name(me);
    let (key, ring) = load_keys(&opts, &host)?;

    let table = crossing_services(opts.vehicles);
    let (out_idx, in_idx) = split(net.role, me, &table);
    let shared = Arc::new(Mutex::new(Shared {
        stats: BridgeStats {
            host: host.clone(),
            role: format!("{:?}", net.role).to_lowercase(),
            injected: Injected {
                delay_ms: net.delay_ms,
                loss: net.loss,
                until_realtime_ns: opts.impair_until_realtime_ns,
                ..Default::default()
            },
            ..Default::default()
        },
        latency: BTreeMap::new(),
        fl_rejected: RejectCounts::default(),
        cloud_rejected: RejectCounts::default(),
    }));

    let session = zenoh::open(zenoh_config(net)?)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot open the zenoh session: {e}"))?;
    tracing::info!(host = %host, listen = ?net.listen, connect = ?net.connect, "zenoh session open");
    let (subscribers, rx) = subscribe(&session, &net.key_prefix, &table, &in_idx)?;
    let publishers = declare_publishers(&session, &net.key_prefix, &table, &out_idx)?;
    let (fl_key, fl_ring) = (key.clone(), ring.clone());
    let threads = Threads {
        inbound: spawn_inbound(&opts, &table, &shared, ring, rx)?,
        outbound: spawn_outbound(&opts, me, &table, &shared, key, publishers)?,
        fl: opts
            .learning
            .then(|| spawn_fl(&opts, me, &session, &shared, fl_key, fl_ring))
            .transpose()?,
    };
    tracing::info!(host = %host, out = out_idx.len(), r#in = in_idx.len(), fl = opts.learning, "bridge ready");

    // `[network.ros2]`: the map (and lists) as ROS 2 topics, on a zenoh session of its own.
    let ros2 = net
        .ros2
        .enabled
        .then(|| {
            let ros2 = crate::ros2::Ros2Options {
                cfg: net.ros2.clone(),
                domain: opts.domain.clone(),
                vehicles: opts.vehicles,
                // A vehicle host has its own list; the edge host every vehicle's.
                own_vehicle: (net.role == HostRole::Vehicle).then_some(net.vehicle_id),
                frame_period_ns: opts.frame_period_ns,
                // Its counts go to the log; the stats file is the bridge's.
                stats: None,
            };
            crate::ros2::spawn(ros2, &STOP)
        })
        .transpose()?;

    let write_stats = |s: &BridgeStats| {
        if let Some(p) = &opts.stats {
            let tmp = p.with_extension("json.tmp");
            if let Ok(b) = serde_json::to_vec_pretty(s) {
                let _ = std::fs::write(&tmp, b).and_then(|_| std::fs::rename(&tmp, p));
            }
        }
    };
    let mut ticks = 0u64;
    while !STOP.load(Ordering::SeqCst) && threads.running() {
        std::thread::sleep(Duration::from_millis(100));
        ticks += 1;
        // Peers at once while they connect (the orchestrator waits for them), then each second.
        if ticks.is_multiple_of(10) || ticks < 100 {
            let peers = session.info().peers_zid().wait().count();
            let mut snap = shared.lock().map(|s| s.snapshot()).unwrap_or_default();
            snap.connected_peers = peers;
            write_stats(&snap);
        }
    }
    STOP.store(true, Ordering::SeqCst);
    let (r_in, r_out, r_fl) = threads.join()?;
    if let Some(t) = ros2 {
        // Its failure is logged there; the bridge's own links do not depend on it.
        let _ = t.join();
    }
    drop(subscribers);
    let _ = session.close().wait();
    let snap = shared.lock().map(|s| s.snapshot()).unwrap_or_default();
    write_stats(&snap);
    r_in.context("bridge in thread")?;
    r_out.context("bridge out thread")?;
    if let Some(r) = r_fl {
        r.context("bridge FL thread")?;
    }
    Ok(snap)
}

/// This host's secret key and the public keys of the peers it accepts: the edge accepts every
/// vehicle; a vehicle accepts the edge only.
fn load_keys(opts: &BridgeOptions, host: &str) -> anyhow::Result<(SigningKey, Keyring)> {
    let net = &opts.net;
    let keys_dir = PathBuf::from(&net.keys_dir);
    let secret_path = if net.secret_key.is_empty() {
        keys_dir.join(format!("{host}.key"))
    } else {
        PathBuf::from(&net.secret_key)
    };
    let key = envelope::load_secret(&secret_path)?;
    let peers: Vec<u32> = match net.role {
        HostRole::Edge => (0..opts.vehicles).collect(),
        _ => vec![EDGE_SENDER],
    };
    Ok((key, Keyring::load(&keys_dir, peers)?))
}

/// A zenoh subscriber per incoming crossing, each feeding the in thread's queue.
fn subscribe(
    session: &zenoh::Session,
    key_prefix: &str,
    table: &[Crossing],
    in_idx: &[usize],
) -> anyhow::Result<(
    Vec<zenoh::pubsub::Subscriber<()>>,
    std::sync::mpsc::Receiver<Arrival>,
)> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<Arrival>(1024);
    let mut subscribers = Vec::new();
    for &i in in_idx {
        let ke = key_expr(key_prefix, &table[i].service);
        let tx = tx.clone();
        let sub = session
            .declare_subscriber(&ke)
            .callback(move |sample| {
                let recv_mono_ns = invs_msgs::mono_now_ns();
                // A full queue drops (the in thread is stalled): never block zenoh.
                let _ = tx.try_send(Arrival {
                    bytes: sample.payload().to_bytes().into_owned(),
                    recv_mono_ns,
                    crossing: i,
                });
            })
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot subscribe to {ke}: {e}"))?;
        subscribers.push(sub);
    }
    Ok((subscribers, rx))
}

/// A zenoh publisher per outgoing crossing, with its index into the table.
fn declare_publishers(
    session: &zenoh::Session,
    key_prefix: &str,
    table: &[Crossing],
    out_idx: &[usize],
) -> anyhow::Result<Vec<(usize, zenoh::pubsub::Publisher<'static>)>> {
    let mut publishers = Vec::new();
    for &i in out_idx {
        let ke = key_expr(key_prefix, &table[i].service);
        let p = session
            .declare_publisher(ke.clone())
            // Real-time data: drop under congestion rather than block, and no batching.
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .express(true)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot declare the publisher {ke}: {e}"))?;
        publishers.push((i, p));
    }
    Ok(publishers)
}

/// The bridge's threads: in, out, and FL when learning is on.
struct Threads {
    inbound: Handle,
    outbound: Handle,
    fl: Option<Handle>,
}

/// What each thread ended with.
type ThreadResults = (
    anyhow::Result<()>,
    anyhow::Result<()>,
    Option<anyhow::Result<()>>,
);

type Handle = std::thread::JoinHandle<anyhow::Result<()>>;

/// The in thread ([`inbound`]).
fn spawn_inbound(
    opts: &BridgeOptions,
    table: &[Crossing],
    shared: &Arc<Mutex<Shared>>,
    ring: Keyring,
    rx: std::sync::mpsc::Receiver<Arrival>,
) -> std::io::Result<Handle> {
    let shared = Arc::clone(shared);
    let domain = opts.domain.clone();
    let table = table.to_vec();
    let net = opts.net.clone();
    let until = opts.impair_until_realtime_ns;
    std::thread::Builder::new()
        .name("bridge-in".into())
        .spawn(move || {
            inbound(
                &domain,
                &table,
                &net,
                until,
                Verifier::new(ring),
                rx,
                &shared,
            )
        })
}

/// The out thread ([`outbound`]).
fn spawn_outbound(
    opts: &BridgeOptions,
    me: u32,
    table: &[Crossing],
    shared: &Arc<Mutex<Shared>>,
    key: SigningKey,
    publishers: Vec<(usize, zenoh::pubsub::Publisher<'static>)>,
) -> std::io::Result<Handle> {
    let shared = Arc::clone(shared);
    let domain = opts.domain.clone();
    let table = table.to_vec();
    let role = opts.net.role;
    let bad_every = opts.inject_bad_every;
    std::thread::Builder::new()
        .name("bridge-out".into())
        .spawn(move || {
            outbound(
                &domain,
                &table,
                role,
                me,
                &key,
                &publishers,
                bad_every,
                &shared,
            )
        })
}

/// The FL thread ([`crate::fl`]), for the edge's or a vehicle's host.
fn spawn_fl(
    opts: &BridgeOptions,
    me: u32,
    session: &zenoh::Session,
    shared: &Arc<Mutex<Shared>>,
    key: SigningKey,
    ring: Keyring,
) -> std::io::Result<Handle> {
    let shared = Arc::clone(shared);
    let domain = opts.domain.clone();
    let session = session.clone();
    let key_prefix = opts.net.key_prefix.clone();
    let (vehicles, role) = (opts.vehicles, opts.net.role);
    let cloud = opts.cloud.clone();
    std::thread::Builder::new()
        .name("bridge-fl".into())
        .spawn(move || {
            let link = crate::fl::FlLink {
                domain: &domain,
                session: &session,
                key_prefix: &key_prefix,
                vehicles,
                me,
                key: &key,
                verifier: Verifier::new(ring),
                shared: &shared,
            };
            match role {
                HostRole::Edge => crate::fl::edge(link, cloud.as_ref()),
                _ => crate::fl::vehicle(link),
            }
        })
}

impl Threads {
    /// None of them has ended.
    fn running(&self) -> bool {
        !self.inbound.is_finished()
            && !self.outbound.is_finished()
            && self.fl.as_ref().is_none_or(|t| !t.is_finished())
    }

    /// Waits for each; an error only when one panicked.
    fn join(self) -> anyhow::Result<ThreadResults> {
        let r_in = self
            .inbound
            .join()
            .map_err(|_| anyhow::anyhow!("the bridge's in thread panicked"))?;
        let r_out = self
            .outbound
            .join()
            .map_err(|_| anyhow::anyhow!("the bridge's out thread panicked"))?;
        let r_fl = self
            .fl
            .map(|t| {
                t.join()
                    .map_err(|_| anyhow::anyhow!("the bridge's FL thread panicked"))
            })
            .transpose()?;
        Ok((r_in, r_out, r_fl))
    }
}

/// A local service the out thread forwards.
enum In {
    Objects(transport::ObjectsInlet),
    Tick(transport::TickInlet),
    Map(transport::MapInlet),
}

/// Local iceoryx2 samples → signed envelopes on zenoh.
#[allow(clippy::too_many_arguments)]
fn outbound(
    domain: &Domain,
    table: &[Crossing],
    role: HostRole,
    me: u32,
    key: &SigningKey,
    publishers: &[(usize, zenoh::pubsub::Publisher<'static>)],
    bad_every: u32,
    shared: &Mutex<Shared>,
) -> anyhow::Result<()> {
    let node = domain.node("bridge_out", false)?;
    let mut inlets = Vec::new();
    for (i, p) in publishers {
        let c = &table[*i];
        let inlet = match c.channel {
            Channel::Objects => {
                In::Objects(transport::objects_inlet(&node, c.vehicle.unwrap_or(0))?)
            }
            Channel::Tick => In::Tick(transport::tick_inlet(&node)?),
            Channel::GlobalMap => In::Map(transport::map_inlet(&node)?),
            other => anyhow::bail!("{other:?} is not a frame-path crossing"),
        };
        inlets.push((c, p, inlet));
    }
    // The vehicle's own cloud, read here only to count its size: it is never forwarded.
    let cloud = match role {
        HostRole::Vehicle => Some(transport::points_inlet(&node, me)?),
        _ => None,
    };
    let ws = transport::waitset(false)?;
    let mut guards = Vec::new();
    for (_, _, inlet) in &inlets {
        let l = match inlet {
            In::Objects(x) => x.listener(),
            In::Tick(x) => x.listener(),
            In::Map(x) => x.listener(),
        };
        guards.push(
            ws.attach_notification(l)
                .or_ws("cannot attach a bridge listener")?,
        );
    }
    if let Some(c) = &cloud {
        guards.push(
            ws.attach_notification(c.listener())
                .or_ws("cannot attach the cloud listener")?,
        );
    }
    let mut fwd = Forwarder {
        seal: Sealer::new(me, key),
        hdr: Vec::with_capacity(core::mem::size_of::<MapHeader>()),
        body: Vec::with_capacity(32 * 1024),
        lists_sent: 0,
        last_good: Vec::new(),
        bad_every,
    };
    while !STOP.load(Ordering::SeqCst) {
        ws.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(100),
        )
        .or_ws("bridge WaitSet failed")?;
        if let Some(c) = &cloud {
            count_cloud(c, shared);
        }
        for (c, p, inlet) in &inlets {
            fwd.forward(c, p, inlet, shared);
        }
    }
    Ok(())
}

/// Counts the vehicle's clouds that arrived and their bytes (never forwarded).
fn count_cloud(c: &transport::PointsInlet, shared: &Mutex<Shared>) {
    let (mut frames, mut bytes) = (0u64, 0u64);
    let _ = c.for_each(|s| {
        frames += 1;
        bytes += s.user_header().count as u64 * core::mem::size_of::<invs_msgs::Point>() as u64;
    });
    if frames > 0 {
        let mut g = shared.lock().expect("stats lock");
        g.stats.raw_cloud_frames += frames;
        g.stats.raw_cloud_bytes += bytes;
    }
}

/// The out thread's state between samples: the sealer, reused encode buffers, and for fault
/// injection the lists sent and the last genuine envelope.
struct Forwarder<'a> {
    seal: Sealer<'a>,
    hdr: Vec<u8>,
    body: Vec<u8>,
    lists_sent: u64,
    last_good: Vec<u8>,
    bad_every: u32,
}

impl Forwarder<'_> {
    /// Every sample waiting on `inlet`: its header's bytes + only its valid elements, signed,
    /// put on `p`, and counted.
    fn forward(
        &mut self,
        c: &Crossing,
        p: &zenoh::pubsub::Publisher<'static>,
        inlet: &In,
        shared: &Mutex<Shared>,
    ) {
        let Self {
            seal,
            hdr,
            body,
            lists_sent,
            last_good,
            bad_every,
        } = self;
        let mut sent = Vec::new();
        match inlet {
            In::Objects(x) => {
                let _ = x.for_each(|s| {
                    let h = *s.user_header();
                    let n = (h.count as usize).min(OBJECT_LIST_CAPACITY);
                    hdr.clear();
                    hdr.extend_from_slice(codec::bytes_of(&[h]));
                    body.clear();
                    body.extend_from_slice(codec::bytes_of(&s.payload().objects[..n]));
                    let env = seal.seal(c.channel, hdr, body);
                    sent.push((env.len(), p.put(env).wait().is_ok()));
                    *lists_sent += 1;
                    if *bad_every > 0 && lists_sent.is_multiple_of(*bad_every as u64) {
                        inject_bad(p, env, last_good);
                    }
                    last_good.clear();
                    last_good.extend_from_slice(env);
                });
            }
            In::Tick(x) => {
                let _ = x.for_each(|s| {
                    hdr.clear();
                    hdr.extend_from_slice(codec::bytes_of(&[*s.user_header()]));
                    body.clear();
                    body.extend_from_slice(codec::bytes_of(&[*s.payload()]));
                    let env = seal.seal(c.channel, hdr, body);
                    sent.push((env.len(), p.put(env).wait().is_ok()));
                });
            }
            In::Map(x) => {
                let _ = x.for_each(|s| {
                    let m = s.payload();
                    let n = (m.count as usize).min(GLOBAL_MAP_CAPACITY);
                    hdr.clear();
                    hdr.extend_from_slice(codec::map_header_bytes(s.user_header()));
                    body.clear();
                    body.extend_from_slice(codec::bytes_of(&m.objects[..n]));
                    let env = seal.seal(c.channel, hdr, body);
                    sent.push((env.len(), p.put(env).wait().is_ok()));
                });
            }
        }
        if !sent.is_empty() {
            let mut g = shared.lock().expect("stats lock");
            for (len, ok) in sent {
                g.stats.sent.entry(c.service.clone()).or_default().add(len);
                if c.channel == Channel::Tick {
                    g.stats.ticks += 1;
                }
                if !ok {
                    g.stats.send_failures += 1;
                }
            }
        }
    }
}

/// Fault injection: after a genuine list, the same list forged (a header byte altered after
/// signing), the previous list replayed as it was, and the list unsigned.
fn inject_bad(p: &zenoh::pubsub::Publisher<'static>, good: &[u8], previous: &[u8]) {
    let mut forged = good.to_vec();
    forged[envelope::FIXED_BYTES + 8] ^= 0x40;
    let _ = p.put(forged).wait();
    if !previous.is_empty() {
        let _ = p.put(previous.to_vec()).wait();
    }
    let mut unsigned = good.to_vec();
    unsigned[6] = 0;
    unsigned[7] = 0;
    let _ = p.put(unsigned).wait();
}

/// A local service the in thread publishes on.
enum Out {
    Objects(transport::ObjectsOutlet),
    Tick(transport::TickOutlet),
    Map(transport::MapOutlet),
}

/// Verified zenoh messages → local iceoryx2 samples, after the injected delay and loss.
fn inbound(
    domain: &Domain,
    table: &[Crossing],
    net: &NetworkConfig,
    impair_until_realtime_ns: u64,
    verifier: Verifier,
    rx: std::sync::mpsc::Receiver<Arrival>,
    shared: &Mutex<Shared>,
) -> anyhow::Result<()> {
    let node = domain.node("bridge_in", false)?;
    let role = net.role;
    let me = net.vehicle_id;
    let (_, in_idx) = split(role, me, table);
    let mut outlets: Vec<Option<Out>> = (0..table.len()).map(|_| None).collect();
    for &i in &in_idx {
        let c = &table[i];
        outlets[i] = Some(match c.channel {
            Channel::Objects => {
                Out::Objects(transport::objects_outlet(&node, c.vehicle.unwrap_or(0))?)
            }
            Channel::Tick => Out::Tick(transport::tick_outlet(&node)?),
            Channel::GlobalMap => Out::Map(transport::map_outlet(&node)?),
            other => anyhow::bail!("{other:?} is not a frame-path crossing"),
        });
    }
    let mut impair = Impairment {
        delay_ns: (net.delay_ms * 1e6) as u64,
        loss: net.loss,
        until_realtime_ns: impair_until_realtime_ns,
        rng: 0x9E37_79B9_7F4A_7C15u64 ^ real_now_ns(),
    };
    let mut deliver = Delivery {
        table,
        outlets,
        verifier,
        shared,
        receiver: if role == HostRole::Edge {
            EDGE_SENDER
        } else {
            me
        },
        objects: vec![ObjectMsg::default(); OBJECT_LIST_CAPACITY],
        map_objects: vec![MapObject::default(); GLOBAL_MAP_CAPACITY],
    };
    let mut pending: VecDeque<(u64, Arrival)> = VecDeque::new();
    while !STOP.load(Ordering::SeqCst) {
        let wait = match pending.front() {
            Some((due, _)) => Duration::from_nanos(due.saturating_sub(invs_msgs::mono_now_ns())),
            None => Duration::from_millis(100),
        };
        match rx.recv_timeout(wait) {
            Ok(a) => {
                if let Some(due) = impair.due(a.recv_mono_ns, shared) {
                    pending.push_back((due, a));
                }
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        }
        let now = invs_msgs::mono_now_ns();
        while pending.front().is_some_and(|(due, _)| *due <= now) {
            let (_, a) = pending.pop_front().expect("checked");
            deliver.deliver(&a);
        }
    }
    Ok(())
}

/// The injected delay and loss of the per-frame link, until it heals.
struct Impairment {
    delay_ns: u64,
    loss: f64,
    /// CLOCK_REALTIME (ns) at which the link heals; 0 = never.
    until_realtime_ns: u64,
    rng: u64,
}

impl Impairment {
    /// When a message received at `recv_mono_ns` is due to be published; None when the
    /// injected loss drops it. Counts both.
    fn due(&mut self, recv_mono_ns: u64, shared: &Mutex<Shared>) -> Option<u64> {
        let impaired = self.until_realtime_ns == 0 || real_now_ns() < self.until_realtime_ns;
        let delay_ns = if impaired { self.delay_ns } else { 0 };
        // Loss first (the message never arrived), then the delay queue.
        if impaired && self.loss > 0.0 {
            self.rng = transport::run_id::splitmix64(self.rng);
            if (self.rng >> 11) as f64 / (1u64 << 53) as f64 <= self.loss {
                shared.lock().expect("stats lock").stats.injected.dropped += 1;
                return None;
            }
        }
        if delay_ns > 0 {
            shared.lock().expect("stats lock").stats.injected.delayed += 1;
        }
        Some(recv_mono_ns + delay_ns)
    }
}

/// The in thread's publishing side: the outlet per crossing, the verifier, and reused decode
/// buffers.
struct Delivery<'a> {
    table: &'a [Crossing],
    outlets: Vec<Option<Out>>,
    verifier: Verifier,
    shared: &'a Mutex<Shared>,
    /// This host as the latency table's links name it.
    receiver: u32,
    objects: Vec<ObjectMsg>,
    map_objects: Vec<MapObject>,
}

impl Delivery<'_> {
    /// Verifies `a`, publishes it locally and counts it (bytes, outcome, link latency).
    fn deliver(&mut self, a: &Arrival) {
        let c = &self.table[a.crossing];
        let Some(out) = &self.outlets[a.crossing] else {
            return;
        };
        let v = match self.verifier.verify(&a.bytes) {
            Ok(v) => v,
            Err(e) => {
                tracing::debug!(service = %c.service, "rejected: {e}");
                self.shared.lock().expect("stats lock").stats.rejected = self.verifier.rejected;
                return;
            }
        };
        // A list on vehicle k's key must be signed by k; the tick and map by the edge.
        let expected = c.vehicle.unwrap_or(EDGE_SENDER);
        if v.sender != expected || v.channel != c.channel {
            self.verifier.rejected.forged += 1;
            self.shared.lock().expect("stats lock").stats.rejected = self.verifier.rejected;
            return;
        }
        let published = publish(out, &v, expected, &mut self.objects, &mut self.map_objects);
        let mut g = self.shared.lock().expect("stats lock");
        g.stats
            .received
            .entry(c.service.clone())
            .or_default()
            .add(a.bytes.len());
        match published {
            None => g.stats.undecodable += 1,
            Some(false) => g.stats.send_failures += 1,
            Some(true) => {
                if c.channel == Channel::Tick {
                    g.stats.ticks += 1;
                }
            }
        }
        let link = format!("{}->{}", sender_name(v.sender), sender_name(self.receiver));
        // Put on the sending host → published on this one (an injected delay included),
        // both on CLOCK_REALTIME.
        let us = real_now_ns().saturating_sub(v.sent_realtime_ns) / 1000;
        g.latency
            .entry(link)
            .or_insert_with(|| Histogram::new_with_max(60_000_000, 3).expect("valid bounds"))
            .saturating_record(us.max(1));
    }
}

/// Publishes `v` on `out` with the sender's stamps mapped onto this host's monotonic clock
/// (the delay injected here shows up as transit, as a slow link's would). None: it does not
/// decode (or a list is not `expected`'s); Some(sent).
fn publish(
    out: &Out,
    v: &Verified<'_>,
    expected: u32,
    objects: &mut [ObjectMsg],
    map_objects: &mut [MapObject],
) -> Option<bool> {
    let map = StampMap::new(
        v.sent_realtime_ns,
        v.sent_mono_ns,
        real_now_ns(),
        invs_msgs::mono_now_ns(),
    );
    match out {
        Out::Objects(o) => codec::read::<FrameHeader>(v.header)
            .filter(|h| h.vehicle_id == expected)
            .and_then(|h| {
                let n = codec::read_objects(&h, v.payload, objects)?;
                let mut s = o.loan_zeroed().ok()?;
                let p = s.payload_mut();
                p.count = n as u32;
                p.objects[..n].copy_from_slice(&objects[..n]);
                *s.user_header_mut() = FrameHeader {
                    capture_ns: map.map(h.capture_ns),
                    send_ns: map.map(h.send_ns),
                    ..h
                };
                Some(s.send().is_ok())
            }),
        Out::Tick(o) => codec::read::<FrameHeader>(v.header).and_then(|h| {
            let t = codec::read::<FrameTick>(v.payload)?;
            let h = FrameHeader {
                capture_ns: map.map(h.capture_ns),
                send_ns: map.map(h.send_ns),
                ..h
            };
            Some(o.send_value(t, h).is_ok())
        }),
        Out::Map(o) => codec::read_map_header(v.header).and_then(|h| {
            let n = codec::read_map_objects(v.payload, map_objects)?;
            let mut s = o.loan_zeroed().ok()?;
            let p = s.payload_mut();
            p.count = n as u32;
            p.objects[..n].copy_from_slice(&map_objects[..n]);
            *s.user_header_mut() = MapHeader {
                capture_ns: map.map(h.capture_ns),
                send_ns: map.map(h.send_ns),
                ..h
            };
            Some(s.send().is_ok())
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use invs_msgs::names;

    #[test]
    fn no_point_cloud_service_crosses_and_each_host_sends_its_own() {
        for k in [1, 5, 16] {
            let t = crossing_services(k);
            assert!(
                t.iter().all(|c| !c.service.contains("points")),
                "a cloud service in the crossing table: {t:?}"
            );
            let (out, inp) = split(HostRole::Edge, EDGE_SENDER, &t);
            assert_eq!((out.len(), inp.len()), (2, k as usize));
            let (out, inp) = split(HostRole::Vehicle, k - 1, &t);
            assert_eq!(out.len(), 1, "a vehicle sends its own list only");
            assert_eq!(t[out[0]].service, names::objects(k - 1));
            assert_eq!(inp.len(), 2, "tick and map");
        }
        assert_eq!(
            key_expr("invs/run1", &names::objects(2)),
            "invs/run1/invs/vehicle_2/objects"
        );
    }
}
