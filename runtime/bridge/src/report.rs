//! report.json's `network` section, from the stats files the hosts' bridges wrote.
//! Not the run report (invs-realtime's `report`) nor the experiment's (invs-experiment's).

use crate::envelope::RejectCounts;
use crate::link::{BridgeStats, LinkLatency};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// What the report says about time across hosts.
pub const CLOCK_NOTE: &str = "cross-host stamps on CLOCK_REALTIME, assumed synchronised by \
    PTP/chrony; each bridge maps the sender's CLOCK_MONOTONIC stamps onto its own host's; the \
    deadline is judged on the edge host's clock";

#[derive(Debug, Clone, Serialize)]
pub struct HostEntry {
    pub name: String,
    pub namespace: String,
    pub address: String,
    pub iceoryx2_prefix: String,
}

/// Bytes per frame of one host: what it put on zenoh and what it took from it, per frame
/// tick (envelopes: header + valid elements + 112 B of envelope and signature; zenoh's and
/// TCP's framing not counted).
#[derive(Debug, Clone, Default, Serialize)]
pub struct HostBytes {
    pub frames: u64,
    pub sent_bytes_per_frame: f64,
    pub received_bytes_per_frame: f64,
    /// A vehicle host: its LiDAR cloud per frame (16 B per point), which stays on the host.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub raw_cloud_bytes_per_frame: Option<f64>,
    pub sent: BTreeMap<String, crate::link::Traffic>,
    pub received: BTreeMap<String, crate::link::Traffic>,
}

/// Live FL's traffic of one host (g, w_k, acks, heartbeats), per key; not in the per-frame
/// bytes: it crosses while the world is paused.
#[derive(Debug, Clone, Default, Serialize)]
pub struct HostFlTraffic {
    pub sent_bytes: u64,
    pub received_bytes: u64,
    pub sent: BTreeMap<String, crate::link::Traffic>,
    pub received: BTreeMap<String, crate::link::Traffic>,
}

#[derive(Debug, Clone, Serialize)]
pub struct NetworkReport {
    pub transport: &'static str,
    pub zenoh: &'static str,
    pub clock: &'static str,
    pub hosts: Vec<HostEntry>,
    pub bytes_per_frame: BTreeMap<String, HostBytes>,
    /// Live FL only (empty without it).
    pub fl_traffic: BTreeMap<String, HostFlTraffic>,
    pub point_cloud_bytes_crossing_hosts: u64,
    /// Per link `sender->receiver`: bridge put → published on the receiving host,
    /// CLOCK_REALTIME (µs).
    pub latency: BTreeMap<String, LinkLatency>,
    /// Messages refused by the receiving bridges, summed, and per receiving host.
    pub rejected: RejectCounts,
    pub rejected_by_host: BTreeMap<String, RejectCounts>,
    pub undecodable: u64,
    pub injected: BTreeMap<String, crate::link::Injected>,
    /// Hosts whose bridge wrote no stats (it never started, or died before its first write).
    pub missing_stats: Vec<String>,
}

/// The stats file of host `name` under `dir`.
pub fn stats_path(dir: &Path, name: &str) -> std::path::PathBuf {
    dir.join(format!("bridge_{name}.json"))
}

/// Builds the section from `dir/bridge_<host>.json` of every host in `hosts`.
pub fn build(dir: &Path, hosts: Vec<HostEntry>) -> NetworkReport {
    let mut r = NetworkReport {
        transport: "zenoh",
        zenoh: "1.10 (TCP, peer mode; frame path express, drop on congestion; FL model traffic \
            reliable, blocking on congestion)",
        clock: CLOCK_NOTE,
        hosts: Vec::new(),
        bytes_per_frame: BTreeMap::new(),
        fl_traffic: BTreeMap::new(),
        point_cloud_bytes_crossing_hosts: 0,
        latency: BTreeMap::new(),
        rejected: RejectCounts::default(),
        rejected_by_host: BTreeMap::new(),
        undecodable: 0,
        injected: BTreeMap::new(),
        missing_stats: Vec::new(),
    };
    let read = |name: &str| -> Option<BridgeStats> {
        let b = std::fs::read(stats_path(dir, name)).ok()?;
        serde_json::from_slice(&b).ok()
    };
    let edge_frames = read("edge").map(|s| s.ticks).unwrap_or(0);
    for h in &hosts {
        let Some(s) = read(&h.name) else {
            r.missing_stats.push(h.name.clone());
            continue;
        };
        // Per frame of the edge's clock for the edge, of the ticks it received for a vehicle.
        let frames = if h.name == "edge" {
            edge_frames
        } else {
            s.ticks
        };
        let per = |bytes: u64| {
            if frames > 0 {
                bytes as f64 / frames as f64
            } else {
                0.0
            }
        };
        let sent: u64 = s.sent.values().map(|t| t.bytes).sum();
        let recv: u64 = s.received.values().map(|t| t.bytes).sum();
        r.bytes_per_frame.insert(
            h.name.clone(),
            HostBytes {
                frames,
                sent_bytes_per_frame: per(sent),
                received_bytes_per_frame: per(recv),
                raw_cloud_bytes_per_frame: (s.raw_cloud_frames > 0)
                    .then(|| s.raw_cloud_bytes as f64 / s.raw_cloud_frames as f64),
                sent: s.sent.clone(),
                received: s.received.clone(),
            },
        );
        if !s.fl_sent.is_empty() || !s.fl_received.is_empty() {
            r.fl_traffic.insert(
                h.name.clone(),
                HostFlTraffic {
                    sent_bytes: s.fl_sent.values().map(|t| t.bytes).sum(),
                    received_bytes: s.fl_received.values().map(|t| t.bytes).sum(),
                    sent: s.fl_sent.clone(),
                    received: s.fl_received.clone(),
                },
            );
        }
        r.point_cloud_bytes_crossing_hosts += s.point_cloud_bytes_crossing_hosts;
        r.latency.extend(s.links.clone());
        let rj = s.rejected;
        r.rejected = r.rejected.plus(&rj);
        r.rejected_by_host.insert(h.name.clone(), rj);
        r.undecodable += s.undecodable;
        r.injected.insert(h.name.clone(), s.injected);
    }
    r.hosts = hosts;
    r
}
