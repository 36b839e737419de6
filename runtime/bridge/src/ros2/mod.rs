//! The global map (and optionally every vehicle's object list) as ROS 2 topics over zenoh, by
//! rmw_zenoh's conventions ([`rmw`]), so a ROS 2 node on `rmw_zenoh_cpp` subscribes to
//! `/invs/global_map` (`visualization_msgs/msg/MarkerArray`) like any other topic and
//! `ros2 topic list` / `ros2 node list` show it (`[network.ros2]`, off by default).
//!
//! One thread reads the host's local iceoryx2 services (the map; the lists it has: all of them
//! on the edge or one-host system, its own on a vehicle host), encodes each sample as the CDR
//! MarkerArray of invs-record's `ros2` profile (the same boxes a `--record-profile ros2` bag
//! holds; the lists turned into the `world` frame with the pose their header carries, since no
//! `/tf` is published here), and puts it on the topic's key expression with rmw_zenoh's
//! attachment. Stamps are the frame's capture time on CLOCK_REALTIME (ROS time).
//!
//! It has a zenoh session of its own, apart from the signed links between hosts: ROS 2 messages
//! are not signed, and the ROS 2 graph (by default the local `rmw_zenohd` router at
//! `tcp/localhost:7447`) is not the hosts' network.

pub mod rmw;
pub mod type_hash;

use crate::link::{STOP, real_now_ns};
use anyhow::Context;
use iceoryx2::prelude::*;
use invs_msgs::{GLOBAL_MAP_CAPACITY, OBJECT_LIST_CAPACITY, ObjectMsg, PoseMsg};
use invs_record::cdr::CdrWriter;
use invs_scenario::network::Ros2Config;
use invs_transport::{self as transport, Domain, WaitSetContext};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use zenoh::Wait;

/// The ROS 2 type every topic here carries.
pub const MARKER_ARRAY: &str = "visualization_msgs/msg/MarkerArray";

/// The QoS the topics are offered with: reliable, volatile, keep last 10 (rclcpp's default
/// profile); a late subscriber gets the next frame, 50 ms later.
pub const QOS: rmw::Qos = rmw::Qos {
    reliable: true,
    transient_local: false,
    depth: 10,
};

/// What the ROS 2 side of a bridge publishes.
#[derive(Debug, Clone)]
pub struct Ros2Options {
    pub cfg: Ros2Config,
    pub domain: Domain,
    /// Intelligent vehicles K of the system.
    pub vehicles: u32,
    /// The lists this host has: `None` every vehicle's (edge, one host), `Some(k)` vehicle k's.
    pub own_vehicle: Option<u32>,
    /// Frame period (ns): a marker lives two of them, so a box whose object is gone vanishes.
    pub frame_period_ns: u64,
    /// Where [`Ros2Stats`] go (JSON, once the topics are declared, then every second).
    pub stats: Option<std::path::PathBuf>,
}

/// Messages and bytes put on one topic.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TopicStats {
    pub key_expr: String,
    pub messages: u64,
    pub bytes: u64,
    pub send_failures: u64,
}

/// What the ROS 2 side did, by topic name.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Ros2Stats {
    pub domain_id: u32,
    pub zid: String,
    pub node_token: String,
    pub type_hash: String,
    pub topics: BTreeMap<String, TopicStats>,
}

/// One ROS 2 topic: its zenoh publisher, liveliness token, GID and sequence.
struct Topic {
    name: String,
    publisher: zenoh::pubsub::Publisher<'static>,
    _token: zenoh::liveliness::LivelinessToken,
    gid: [u8; 16],
    /// The next message's sequence number (rmw_zenoh's start at 1).
    sequence: i64,
}

impl Topic {
    fn put(&mut self, cdr: &[u8], stats: &mut Ros2Stats) {
        let att = rmw::attachment(self.sequence, real_now_ns() as i64, &self.gid);
        self.sequence += 1;
        let ok = self
            .publisher
            .put(cdr.to_vec())
            .attachment(att.to_vec())
            .wait()
            .is_ok();
        let s = stats.topics.entry(self.name.clone()).or_default();
        s.messages += 1;
        s.bytes += cdr.len() as u64;
        s.send_failures += u64::from(!ok);
    }
}

fn session_config(cfg: &Ros2Config) -> anyhow::Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
    };
    // rmw_zenoh's session defaults: a peer that finds the others through the router (gossip),
    // no multicast.
    set("mode", "\"peer\"".into())?;
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "true".into())?;
    set("listen/endpoints", serde_json::to_string(&cfg.listen)?)?;
    set("connect/endpoints", serde_json::to_string(&cfg.connect)?)?;
    // The router may start after the bridge, or restart: keep trying, never give up.
    set("connect/exit_on_failure", "false".into())?;
    set(
        "connect/retry",
        r#"{"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}"#.into(),
    )?;
    Ok(c)
}

/// The topic of vehicle k's list.
pub fn vehicle_topic(cfg: &Ros2Config, k: u32) -> String {
    cfg.vehicle_list_topic.replace("{k}", &k.to_string())
}

/// A local iceoryx2 service read here, with the index of its topic.
enum Source {
    Map(transport::MapInlet),
    Objects(u32, transport::ObjectsInlet),
}

/// Publishes until `stop` is set; what it put, by topic.
pub fn run(opts: &Ros2Options, stop: &AtomicBool) -> anyhow::Result<Ros2Stats> {
    let cfg = &opts.cfg;
    let type_hash = type_hash::marker_array().context("the MarkerArray type hash")?;
    let dds_type = rmw::dds_type_name(MARKER_ARRAY);
    let session = zenoh::open(session_config(cfg)?)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot open the ROS 2 zenoh session: {e}"))?;
    let zid = session.zid().to_string();
    let node_token = rmw::node_token(cfg.domain_id, &zid, 0, &cfg.node_name);
    let _node = session
        .liveliness()
        .declare_token(node_token.clone())
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the node token {node_token}: {e}"))?;
    let mut stats = Ros2Stats {
        domain_id: cfg.domain_id,
        zid: zid.clone(),
        node_token,
        type_hash: type_hash.clone(),
        topics: BTreeMap::new(),
    };

    let mut names = vec![cfg.global_map_topic.clone()];
    let lists: Vec<u32> = match (cfg.vehicle_lists, opts.own_vehicle) {
        (false, _) => Vec::new(),
        (true, None) => (0..opts.vehicles).collect(),
        (true, Some(k)) => vec![k],
    };
    names.extend(lists.iter().map(|&k| vehicle_topic(cfg, k)));
    let mut topics = Vec::new();
    for (i, name) in names.iter().enumerate() {
        let key = rmw::topic_key_expr(cfg.domain_id, name, &dds_type, &type_hash);
        let entity = rmw::PublisherEntity {
            domain_id: cfg.domain_id,
            zid: &zid,
            node_id: 0,
            // Entity ids count up within the context, the node's own being 0.
            entity_id: i as u32 + 1,
            node: &cfg.node_name,
            topic: name,
            dds_type: &dds_type,
            type_hash: &type_hash,
            qos: QOS,
        };
        let token = entity.token();
        let publisher = session
            .declare_publisher(key.clone())
            // Real-time data: drop under congestion rather than block (rmw_zenoh does the
            // same for KEEP_LAST).
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot declare the publisher {key}: {e}"))?;
        let _token = session
            .liveliness()
            .declare_token(token.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot declare the token {token}: {e}"))?;
        stats.topics.insert(
            name.clone(),
            TopicStats {
                key_expr: key.clone(),
                ..Default::default()
            },
        );
        tracing::info!(topic = %name, key = %key, token = %token, "ROS 2 topic");
        topics.push(Topic {
            name: name.clone(),
            publisher,
            _token,
            gid: rmw::gid(&token),
            sequence: 1,
        });
    }

    let node = opts.domain.node("bridge_ros2", false)?;
    let mut sources = vec![Source::Map(transport::map_inlet(&node)?)];
    for &k in &lists {
        sources.push(Source::Objects(k, transport::objects_inlet(&node, k)?));
    }
    let ws = transport::waitset(false)?;
    let mut guards = Vec::new();
    for s in &sources {
        let l = match s {
            Source::Map(x) => x.listener(),
            Source::Objects(_, x) => x.listener(),
        };
        guards.push(
            ws.attach_notification(l)
                .or_ws("cannot attach a ROS 2 listener")?,
        );
    }
    tracing::info!(domain_id = cfg.domain_id, zid = %zid, topics = topics.len(), "ROS 2 publisher ready");

    let write_stats = |s: &Ros2Stats| {
        if let Some(p) = &opts.stats {
            let tmp = p.with_extension("json.tmp");
            if let Ok(b) = serde_json::to_vec_pretty(s) {
                let _ = std::fs::write(&tmp, b).and_then(|_| std::fs::rename(&tmp, p));
            }
        }
    };
    write_stats(&stats);
    let mut last_write = std::time::Instant::now();
    let lifetime_ns = 2 * opts.frame_period_ns;
    let mut w = CdrWriter::new();
    let mut world = vec![ObjectMsg::default(); OBJECT_LIST_CAPACITY];
    let ns: Vec<String> = (0..opts.vehicles.max(1))
        .map(|k| format!("vehicle_{k}"))
        .collect();
    while !stop.load(Ordering::SeqCst) {
        ws.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(100),
        )
        .or_ws("ROS 2 WaitSet failed")?;
        for (i, s) in sources.iter().enumerate() {
            let topic = &mut topics[i];
            match s {
                Source::Map(x) => {
                    let _ = x.for_each(|s| {
                        let m = s.payload();
                        let n = (m.count as usize).min(GLOBAL_MAP_CAPACITY);
                        let stamp = realtime_of(s.user_header().capture_ns);
                        invs_record::global_map_markers(
                            &mut w,
                            stamp,
                            lifetime_ns,
                            &m.objects[..n],
                        );
                        topic.put(w.as_bytes(), &mut stats);
                    });
                }
                Source::Objects(k, x) => {
                    let _ = x.for_each(|s| {
                        let h = s.user_header();
                        let l = s.payload();
                        let n = (l.count as usize).min(OBJECT_LIST_CAPACITY);
                        for (o, src) in world.iter_mut().zip(&l.objects[..n]) {
                            *o = to_world(&h.world_from_vehicle, src);
                        }
                        invs_record::local_map_markers(
                            &mut w,
                            realtime_of(h.capture_ns),
                            lifetime_ns,
                            *k,
                            "world",
                            &ns[*k as usize],
                            &world[..n],
                        );
                        topic.put(w.as_bytes(), &mut stats);
                    });
                }
            }
        }
        if last_write.elapsed() >= Duration::from_secs(1) {
            write_stats(&stats);
            last_write = std::time::Instant::now();
        }
    }
    write_stats(&stats);
    drop(guards);
    drop(topics);
    let _ = session.close().wait();
    Ok(stats)
}

/// A CLOCK_MONOTONIC stamp of this host on CLOCK_REALTIME (ROS time), through both clocks
/// read now.
fn realtime_of(mono_ns: u64) -> u64 {
    let age = invs_msgs::mono_now_ns().saturating_sub(mono_ns);
    real_now_ns().saturating_sub(age)
}

/// An object of a vehicle's list (its sensor frame) in the world frame: `pose` is the
/// world ← vehicle transform the list's header carries (yaw about +z, then the offset).
pub fn to_world(pose: &PoseMsg, o: &ObjectMsg) -> ObjectMsg {
    let (s, c) = pose.yaw_rad.sin_cos();
    let [x, y, z] = o.center_m.map(f64::from);
    ObjectMsg {
        center_m: [
            (pose.x_m + c * x - s * y) as f32,
            (pose.y_m + s * x + c * y) as f32,
            (pose.z_m + z) as f32,
        ],
        yaw_rad: (f64::from(o.yaw_rad) + pose.yaw_rad) as f32,
        ..*o
    }
}

/// `invs-runtime node bridge --ros2` on a one-host system (`[network] role = "single"`): the
/// ROS 2 side alone, until SIGINT/SIGTERM.
pub fn run_host(opts: &Ros2Options) -> anyhow::Result<Ros2Stats> {
    invs_transport::stop_signal::raise_on_stop_signals(&STOP)
        .context("cannot install the SIGINT/SIGTERM handler")?;
    run(opts, &STOP)
}

/// The ROS 2 thread of an edge or vehicle host's bridge.
pub fn spawn(
    opts: Ros2Options,
    stop: &'static AtomicBool,
) -> std::io::Result<std::thread::JoinHandle<anyhow::Result<Ros2Stats>>> {
    std::thread::Builder::new()
        .name("bridge-ros2".into())
        .spawn(move || {
            let r = run(&opts, stop);
            match &r {
                Ok(s) => tracing::info!(topics = ?s.topics, "ROS 2 publisher stopped"),
                Err(e) => tracing::error!("ROS 2 publisher: {e:#}"),
            }
            r
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_list_enters_the_world_through_its_headers_pose() {
        let pose = PoseMsg {
            x_m: 10.0,
            y_m: -5.0,
            z_m: 2.5,
            yaw_rad: std::f64::consts::FRAC_PI_2,
        };
        let o = ObjectMsg {
            center_m: [4.0, 1.0, -1.0],
            size_m: [4.5, 1.9, 1.6],
            yaw_rad: 0.25,
            score: 0.8,
            id: 3,
            ..Default::default()
        };
        let w = to_world(&pose, &o);
        // (4, 1) turned 90° is (−1, 4).
        for (g, want) in w.center_m.iter().zip([9.0f32, -1.0, 1.5]) {
            assert!((g - want).abs() < 1e-5, "{:?}", w.center_m);
        }
        assert!((w.yaw_rad - (0.25 + std::f32::consts::FRAC_PI_2)).abs() < 1e-6);
        assert_eq!((w.size_m, w.score, w.id), (o.size_m, o.score, o.id));
    }

    #[test]
    fn topics_follow_the_config() {
        let cfg = Ros2Config::default();
        assert_eq!(vehicle_topic(&cfg, 3), "/invs/vehicle_3/local_map");
        assert_eq!(
            rmw::topic_key_expr(
                0,
                &cfg.global_map_topic,
                &rmw::dds_type_name(MARKER_ARRAY),
                &type_hash::marker_array().unwrap()
            ),
            "0/invs/global_map/visualization_msgs::msg::dds_::MarkerArray_/\
             RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf"
        );
    }
}
