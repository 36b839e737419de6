//! What the bridge's two directions (bridge.rs), its FL link (fl.rs) and the cloud link
//! (cloud.rs) share: the stop flag, the heartbeat period and timeout, the cross-host clock, the crossing table and key expressions, the sealer of outgoing
//! messages and the stats both write to.

use crate::envelope::{self, Channel, Outgoing, RejectCounts};
use ed25519_dalek::SigningKey;
use hdrhistogram::Histogram;
use invs_msgs::names;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

/// Raised by SIGINT/SIGTERM ([`invs_transport::stop_signal`]) or when one direction ends.
pub(crate) static STOP: AtomicBool = AtomicBool::new(false);

/// A vehicle host (an edge host, on the cloud link) sends its heartbeat this often.
pub const HEARTBEAT_EVERY: Duration = Duration::from_millis(250);
/// The receiving side takes a sender for gone after this long without a heartbeat.
pub const HEARTBEAT_TIMEOUT: Duration = Duration::from_secs(1);

/// CLOCK_REALTIME in ns: the cross-host time base (assumed synchronised by PTP/chrony).
pub fn real_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// One direction of one service across hosts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Crossing {
    pub channel: Channel,
    /// The iceoryx2 service name (docs/messages.md), the same on both hosts.
    pub service: String,
    /// Vehicle k for a list, None for the edge's services.
    pub vehicle: Option<u32>,
}

/// Everything that crosses between the edge and K vehicle hosts: object lists up, the tick
/// and the global map down. The one table both directions and the cloud-count check use.
pub fn crossing_services(k: u32) -> Vec<Crossing> {
    let mut v: Vec<Crossing> = (0..k)
        .map(|k| Crossing {
            channel: Channel::Objects,
            service: names::objects(k),
            vehicle: Some(k),
        })
        .collect();
    v.push(Crossing {
        channel: Channel::Tick,
        service: names::TICK.into(),
        vehicle: None,
    });
    v.push(Crossing {
        channel: Channel::GlobalMap,
        service: names::GLOBAL_MAP.into(),
        vehicle: None,
    });
    v
}

/// The zenoh key expression of a service: `<key_prefix>/<service name>`.
pub fn key_expr(key_prefix: &str, service: &str) -> String {
    format!("{key_prefix}/{service}")
}

/// Messages and bytes (envelopes as put on zenoh, without zenoh's and TCP's framing).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Traffic {
    pub messages: u64,
    pub bytes: u64,
}

impl Traffic {
    pub(crate) fn add(&mut self, bytes: usize) {
        self.messages += 1;
        self.bytes += bytes as u64;
    }
}

/// One incoming link's latency: sender bridge put → published into this host's iceoryx2
/// (verified, decoded, after any injected delay), both on CLOCK_REALTIME (µs).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LinkLatency {
    pub messages: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub struct Injected {
    pub delay_ms: f64,
    pub loss: f64,
    pub dropped: u64,
    pub delayed: u64,
    /// When the faults end (CLOCK_REALTIME ns; 0: they last the whole run).
    #[serde(default)]
    pub until_realtime_ns: u64,
}

/// What `stats.json` holds.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct BridgeStats {
    pub host: String,
    pub role: String,
    /// Frame ticks this host saw (edge: sent; vehicle: received and published).
    pub ticks: u64,
    pub sent: BTreeMap<String, Traffic>,
    pub received: BTreeMap<String, Traffic>,
    /// Bytes of point clouds put on zenoh (0: clouds are not in the crossing table).
    pub point_cloud_bytes_crossing_hosts: u64,
    /// Local clouds seen on this host (vehicle): frames and raw bytes (16 B per point).
    pub raw_cloud_frames: u64,
    pub raw_cloud_bytes: u64,
    pub rejected: RejectCounts,
    /// Verified messages whose payload did not decode (lengths, counts).
    pub undecodable: u64,
    /// Local publish / zenoh put failures.
    pub send_failures: u64,
    pub links: BTreeMap<String, LinkLatency>,
    pub injected: Injected,
    /// zenoh peers this host's session is connected to (the edge: its vehicles).
    pub connected_peers: usize,
    /// Live FL's traffic (g, uploads, acks, heartbeats), apart from the per-frame bytes.
    pub fl_sent: BTreeMap<String, Traffic>,
    pub fl_received: BTreeMap<String, Traffic>,
    /// CLOCK_REALTIME when these stats were written.
    pub written_realtime_ns: u64,
}

#[derive(Default)]
pub(crate) struct Shared {
    pub(crate) stats: BridgeStats,
    pub(crate) latency: BTreeMap<String, Histogram<u64>>,
    /// The FL thread's verifier's refusals (its channels have their own counters).
    pub(crate) fl_rejected: RejectCounts,
    /// The edge host's cloud link's refusals (multi-edge runs; its own verifier).
    pub(crate) cloud_rejected: RejectCounts,
}

impl Shared {
    pub(crate) fn snapshot(&self) -> BridgeStats {
        let mut s = self.stats.clone();
        s.rejected = s
            .rejected
            .plus(&self.fl_rejected)
            .plus(&self.cloud_rejected);
        s.links = self
            .latency
            .iter()
            .map(|(k, h)| {
                let q = |p: f64| h.value_at_quantile(p) as f64;
                (
                    k.clone(),
                    LinkLatency {
                        messages: h.len(),
                        p50_us: q(0.5),
                        p99_us: q(0.99),
                        max_us: h.max() as f64,
                    },
                )
            })
            .collect();
        s.point_cloud_bytes_crossing_hosts = s
            .sent
            .iter()
            .filter(|(n, _)| n.contains("/points") || n.contains("train_points"))
            .map(|(_, t)| t.bytes)
            .sum();
        s.written_realtime_ns = real_now_ns();
        s
    }
}

/// Signs outgoing messages with this host's key and counter.
pub(crate) struct Sealer<'a> {
    counter: u64,
    me: u32,
    key: &'a SigningKey,
    buf: Vec<u8>,
}

impl<'a> Sealer<'a> {
    pub(crate) fn new(me: u32, key: &'a SigningKey) -> Self {
        Self {
            // Counters start at CLOCK_REALTIME, so a restarted bridge continues above what
            // its predecessor sent (receivers reject counters that do not grow).
            counter: real_now_ns(),
            me,
            key,
            buf: Vec::with_capacity(32 * 1024),
        }
    }

    pub(crate) fn seal(&mut self, channel: Channel, header: &[u8], payload: &[u8]) -> &[u8] {
        self.counter += 1;
        envelope::encode(
            &Outgoing {
                channel,
                sender: self.me,
                counter: self.counter,
                sent_realtime_ns: real_now_ns(),
                sent_mono_ns: invs_msgs::mono_now_ns(),
                header,
                payload,
            },
            Some(self.key),
            &mut self.buf,
        );
        &self.buf
    }
}
