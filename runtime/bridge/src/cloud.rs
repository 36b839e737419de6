//! The cloud of a multi-edge run (`invs-runtime multihost --edges N`): N edges, each with its
//! own fleet and FL rounds, and one cloud host that averages the edges' models.
//!
//! - **The edge host's side** ([`EdgeCloudRelay`], run by the edge bridge's FL thread): the
//!   edge's model for a cloud round (iceoryx2 [`transport::CLOUD_UPLOAD`]) goes to the cloud
//!   signed with the edge's cloud-link key; the cloud's answer comes back on
//!   [`transport::CLOUD_MODEL`]; a heartbeat (the edge node alive on its host) every 250 ms.
//! - **The cloud host** ([`run`]): no world, no vehicles, no iceoryx2; one zenoh session that
//!   listens for the edges, verifies each message, and runs [`FlServer`] rounds over the edges —
//!   FedAvg weighted by each edge's samples, each upload validated (decodes, finite, norm bound)
//!   as a vehicle's is at the edge. A round opens with its first upload and closes when every
//!   edge answered or is gone (no heartbeat for 1 s, as a vehicle host at its edge), or after
//!   `[learning] cloud_timeout_s`, with the edges that answered; then the cloud model goes down
//!   to every edge (empty when the round kept the previous model).
//!
//! Keys: `cloud.key/.pub` and `edge_<e>.key/.pub` in one folder ([`keygen`]); on the cloud link
//! edge e is sender e and the cloud [`CLOUD_SENDER`]. What crosses is model traffic: reliable,
//! blocking on congestion, counted per key as the FL traffic is.

use crate::envelope::{self, CLOUD_SENDER, Channel, Keyring, RejectCounts, Verifier};
use crate::link::{
    HEARTBEAT_EVERY, HEARTBEAT_TIMEOUT, STOP, Sealer, Shared, Traffic, key_expr, real_now_ns,
};
use crate::model_link::{Arrival, drain, model_publisher, node_alive, subscribe_keys, take_models};
use ed25519_dalek::SigningKey;
use invs_learning::{FlServer, GlobalModel, LearningConfig, RoundPolicy, RoundStatus, wire};
use invs_msgs::ModelHeader;
use invs_transport::{self as transport, Domain};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::Ordering;
use std::time::Duration;
use zenoh::Wait;

/// The cloud host's zenoh port.
pub const CLOUD_PORT: u16 = 7448;
/// `ModelHeader::purpose` of the cloud exchange on the edge host (as invs-nodes' `fl_edge`).
const MODEL_CLOUD: u32 = 3;

/// Name of edge e on the cloud link (its key files, the cloud's reports).
pub fn edge_name(e: u32) -> String {
    format!("edge_{e}")
}

/// The key of edge e's uploads.
pub fn upload_key(key_prefix: &str, e: u32) -> String {
    key_expr(key_prefix, &format!("{}/model", edge_name(e)))
}

/// The key of edge e's heartbeat.
pub fn alive_key(key_prefix: &str, e: u32) -> String {
    key_expr(key_prefix, &format!("{}/alive", edge_name(e)))
}

/// The key of the cloud's model (one put, every edge subscribes).
pub fn model_key(key_prefix: &str) -> String {
    key_expr(key_prefix, "cloud/model")
}

/// Writes `cloud.key/.pub` and `edge_<e>.key/.pub` for edges 0..edges into `dir`.
pub fn keygen(dir: &Path, edges: u32) -> Result<(), envelope::KeyError> {
    // envelope::keygen writes edge.* and vehicle_<k>.*; the cloud link's names are its own.
    let tmp = dir.join(".gen");
    envelope::keygen(&tmp, edges)?;
    let mv = |from: String, to: String| {
        for ext in ["key", "pub"] {
            let (a, b) = (
                tmp.join(format!("{from}.{ext}")),
                dir.join(format!("{to}.{ext}")),
            );
            std::fs::rename(&a, &b)
                .map_err(|source| envelope::KeyError::Write { path: b, source })?;
        }
        Ok::<(), envelope::KeyError>(())
    };
    mv("edge".into(), "cloud".into())?;
    for e in 0..edges {
        mv(envelope::sender_name(e), edge_name(e))?;
    }
    let _ = std::fs::remove_dir_all(&tmp);
    Ok(())
}

/// The edge host's link to the cloud (its bridge's `--cloud-*` options).
#[derive(Debug, Clone)]
pub struct CloudLinkOptions {
    /// The folder of [`keygen`]'s files.
    pub keys_dir: PathBuf,
    /// This edge's index among the run's edges.
    pub edge_index: u32,
    /// The cloud link's zenoh key prefix (the same on every edge and the cloud).
    pub key_prefix: String,
    /// Fault injection (tests): once this many cloud models came down, the edge host takes
    /// its link to the cloud down (`ip link set cloud0 down` in its namespace); 0: never.
    pub link_down_after: u32,
}

/// Header of a [`Channel::CloudUpload`] envelope: the cloud round.
fn upload_header(round: u32) -> [u8; 4] {
    round.to_le_bytes()
}

/// Header of a [`Channel::CloudModel`] envelope (public for the fuzz harness of what crosses
/// hosts).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ModelAnswer {
    pub round: u32,
    pub aggregated: bool,
    /// Bit e: edge e's model was averaged.
    pub accepted_mask: u32,
}

impl ModelAnswer {
    fn encode(&self) -> [u8; 12] {
        let mut b = [0u8; 12];
        b[..4].copy_from_slice(&self.round.to_le_bytes());
        b[4..8].copy_from_slice(&(self.aggregated as u32).to_le_bytes());
        b[8..].copy_from_slice(&self.accepted_mask.to_le_bytes());
        b
    }

    /// None unless exactly 12 bytes.
    pub fn decode(b: &[u8]) -> Option<Self> {
        let u = |i: usize| Some(u32::from_le_bytes(b.get(i..i + 4)?.try_into().ok()?));
        (b.len() == 12).then_some(())?;
        Some(Self {
            round: u(0)?,
            aggregated: u(4)? == 1,
            accepted_mask: u(8)?,
        })
    }
}

/// The edge host's side of the cloud link, stepped by its bridge's FL thread.
pub(crate) struct EdgeCloudRelay<'a> {
    e: u32,
    shared: &'a Mutex<Shared>,
    seal: Sealer<'a>,
    verifier: Verifier,
    upload_pub: zenoh::pubsub::Publisher<'static>,
    alive_pub: zenoh::pubsub::Publisher<'static>,
    rx: std::sync::mpsc::Receiver<Arrival>,
    _sub: Vec<zenoh::pubsub::Subscriber<()>>,
    up: transport::ModelInlet,
    down: transport::ModelOutlet,
    /// (run id, FL session) of the edge's last upload: the answer is published with them.
    last: Option<(u64, u64)>,
    /// Cloud models relayed, and when to take the link down (fault injection; 0: never).
    answers: u32,
    link_down_after: u32,
    next_beat: u64,
    domain: &'a Domain,
}

impl<'a> EdgeCloudRelay<'a> {
    pub(crate) fn open(
        o: &CloudLinkOptions,
        session: &zenoh::Session,
        node: &iceoryx2::node::Node<transport::IpcService>,
        domain: &'a Domain,
        key: &'a SigningKey,
        shared: &'a Mutex<Shared>,
    ) -> anyhow::Result<Self> {
        let mut ring = Keyring::default();
        ring.insert(
            CLOUD_SENDER,
            envelope::load_public(&o.keys_dir.join("cloud.pub"))?,
        );
        let (tx, rx) = std::sync::mpsc::sync_channel(16);
        let sub = subscribe_keys(session, [(0, model_key(&o.key_prefix))], tx)?;
        Ok(Self {
            e: o.edge_index,
            shared,
            seal: Sealer::new(o.edge_index, key),
            verifier: Verifier::new(ring),
            upload_pub: model_publisher(session, upload_key(&o.key_prefix, o.edge_index))?,
            alive_pub: model_publisher(session, alive_key(&o.key_prefix, o.edge_index))?,
            rx,
            _sub: sub,
            up: transport::model_inlet_on(node, transport::CLOUD_UPLOAD)?,
            // The cloud's model is the edge's size: PowerOfTwo grows the first loan to it.
            down: transport::model_outlet_on(node, transport::CLOUD_MODEL, 1 << 20)?,
            last: None,
            answers: 0,
            link_down_after: o.link_down_after,
            next_beat: 0,
            domain,
        })
    }

    fn count(&self, sent: bool, name: String, len: usize) {
        let mut g = self.shared.lock().expect("stats lock");
        let m = if sent {
            &mut g.stats.fl_sent
        } else {
            &mut g.stats.fl_received
        };
        m.entry(name).or_default().add(len);
    }

    /// The edge's uploads up, the cloud's answers down, the heartbeat when due.
    pub(crate) fn step(&mut self) {
        for (h, bytes) in take_models(&self.up) {
            self.last = Some((h.run_id, h.fl_session));
            let env = self
                .seal
                .seal(Channel::CloudUpload, &upload_header(h.version), &bytes);
            let (len, ok) = (env.len(), self.upload_pub.put(env).wait().is_ok());
            self.count(true, format!("{}/model", edge_name(self.e)), len);
            if !ok {
                self.shared.lock().expect("stats lock").stats.send_failures += 1;
            }
            tracing::info!(
                cloud_round = h.version,
                bytes = len,
                "edge model sent to the cloud"
            );
        }
        let arrivals: Vec<Arrival> = self.rx.try_iter().collect();
        for a in arrivals {
            self.count(false, "cloud/model".into(), a.bytes.len());
            let v = match self.verifier.verify(&a.bytes) {
                Ok(v) if v.sender == CLOUD_SENDER && v.channel == Channel::CloudModel => v,
                Ok(_) => {
                    self.verifier.rejected.forged += 1;
                    self.note_rejected();
                    continue;
                }
                Err(e) => {
                    tracing::warn!("cloud message rejected: {e}");
                    self.note_rejected();
                    continue;
                }
            };
            let (Some(ans), Some((run_id, fl_session))) =
                (ModelAnswer::decode(v.header), self.last)
            else {
                self.shared.lock().expect("stats lock").stats.undecodable += 1;
                continue;
            };
            let h = ModelHeader {
                layout_hash: transport::my_layout_hash(),
                run_id,
                send_ns: invs_msgs::mono_now_ns(),
                fl_session,
                version: ans.round,
                purpose: MODEL_CLOUD,
                rounds: ans.accepted_mask,
                lr: 0.0,
                num_bytes: v.payload.len() as u32,
                _reserved: 0,
            };
            if let Err(e) = self.down.send_slice(v.payload, h) {
                tracing::warn!("cannot publish the cloud model: {e}");
            }
            tracing::info!(
                cloud_round = ans.round,
                aggregated = ans.aggregated,
                accepted_mask = ans.accepted_mask,
                "cloud model received"
            );
            self.answers += 1;
            if self.answers == self.link_down_after {
                // A real link failure, at a known point: before this edge's next upload.
                let st = std::process::Command::new("ip")
                    .args(["link", "set", "cloud0", "down"])
                    .status();
                tracing::warn!(ok = ?st.map(|s| s.success()), "fault injection: the link to the cloud is down");
            }
        }
        let now = invs_msgs::mono_now_ns();
        if now >= self.next_beat {
            self.next_beat = now + HEARTBEAT_EVERY.as_nanos() as u64;
            let alive = node_alive(self.domain, "edge");
            let env = self.seal.seal(Channel::Alive, &[], &[alive as u8]);
            let len = env.len();
            let _ = self.alive_pub.put(env).wait();
            self.count(true, format!("{}/alive", edge_name(self.e)), len);
        }
    }

    fn note_rejected(&self) {
        self.shared.lock().expect("stats lock").cloud_rejected = self.verifier.rejected;
    }
}

/// What the cloud host runs with.
#[derive(Debug, Clone)]
pub struct CloudOptions {
    pub edges: u32,
    /// zenoh endpoints to listen on (`tcp/10.232.0.1:7448`).
    pub listen: Vec<String>,
    pub keys_dir: PathBuf,
    pub key_prefix: String,
    /// `[learning]`: validation, `cloud_timeout_s`.
    pub learning: LearningConfig,
    /// w⁰, the model every edge starts from (`[detector] weights`).
    pub initial: GlobalModel,
    pub stats: Option<PathBuf>,
}

/// One edge's model in a cloud round.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EdgeUpload {
    pub edge: u32,
    pub samples: u64,
    pub update_norm: f32,
    /// Since the round opened (its first upload), s.
    pub arrived_s: f64,
}

/// One cloud round as the cloud saw it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct CloudRound {
    pub round: u32,
    /// `aggregated` or `kept_previous`.
    pub status: String,
    pub accepted: Vec<EdgeUpload>,
    /// (edge, reason) of every refused model (malformed, not finite, norm, wrong round).
    pub rejected: Vec<(u32, String)>,
    /// Edges whose model was not averaged (refused, gone or late).
    pub missing: Vec<u32>,
    /// Edges taken for gone (no heartbeat) when the round closed.
    pub gone: Vec<u32>,
    /// First upload → the cloud model put (s).
    pub round_s: f64,
    pub global_delta_norm: f32,
    /// Bytes of the cloud model's envelope (sent once, to every edge).
    pub model_bytes: u64,
}

/// The cloud host's stats file.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct CloudStats {
    pub edges: u32,
    pub rounds: Vec<CloudRound>,
    pub sent: BTreeMap<String, Traffic>,
    pub received: BTreeMap<String, Traffic>,
    pub rejected: RejectCounts,
    pub connected_peers: usize,
    pub written_realtime_ns: u64,
}

/// The open cloud round's bookkeeping beside the server's.
struct Open {
    t0_ns: u64,
    answered: u32,
    accepted: Vec<EdgeUpload>,
    /// Refusals before the server saw the model (decode, round).
    refused: Vec<(u32, String)>,
}

/// `invs-runtime node cloud`: runs until SIGINT/SIGTERM.
pub fn run(o: CloudOptions) -> anyhow::Result<CloudStats> {
    anyhow::ensure!(
        (1..=32).contains(&o.edges),
        "the cloud takes 1 to 32 edges, not {}",
        o.edges
    );
    invs_transport::stop_signal::raise_on_stop_signals(&STOP)
        .map_err(|e| anyhow::anyhow!("cannot install the SIGINT/SIGTERM handler: {e}"))?;
    let key = envelope::load_secret(&o.keys_dir.join("cloud.key"))?;
    let mut ring = Keyring::default();
    for e in 0..o.edges {
        ring.insert(
            e,
            envelope::load_public(&o.keys_dir.join(format!("{}.pub", edge_name(e))))?,
        );
    }
    let mut zc = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v)
            .map_err(|e| anyhow::anyhow!("zenoh config {k} = {v}: {e}"))
    };
    set(&mut zc, "mode", "\"peer\"".into())?;
    set(&mut zc, "scouting/multicast/enabled", "false".into())?;
    set(&mut zc, "scouting/gossip/enabled", "false".into())?;
    set(
        &mut zc,
        "listen/endpoints",
        serde_json::to_string(&o.listen)?,
    )?;
    let session = zenoh::open(zc)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot open the zenoh session: {e}"))?;
    // Keys 0..E: uploads of edge e; E..2E: heartbeats.
    let keys: Vec<String> = (0..o.edges)
        .map(|e| upload_key(&o.key_prefix, e))
        .chain((0..o.edges).map(|e| alive_key(&o.key_prefix, e)))
        .collect();
    let (tx, rx) = std::sync::mpsc::sync_channel(256);
    let _subs = subscribe_keys(&session, keys.into_iter().enumerate(), tx)?;
    let model_pub = model_publisher(&session, model_key(&o.key_prefix))?;
    tracing::info!(edges = o.edges, listen = ?o.listen, "cloud ready");

    let mut cloud = Cloud {
        edges: o.edges,
        server: FlServer::new(
            o.initial.clone(),
            o.learning.aggregator(),
            o.learning.validation(),
            RoundPolicy {
                min_clients: 1,
                accept_failures: true,
                round_timeout: Duration::from_secs_f64(o.learning.cloud_timeout_s),
            },
        )
        .streaming(true),
        verifier: Verifier::new(ring),
        seal: Sealer::new(CLOUD_SENDER, &key),
        last_alive: vec![0; o.edges as usize],
        open: None,
        stats: CloudStats {
            edges: o.edges,
            ..Default::default()
        },
        bytes: Vec::new(),
    };
    let write = |s: &CloudStats| {
        if let Some(p) = &o.stats {
            let tmp = p.with_extension("json.tmp");
            if let Ok(b) = serde_json::to_vec_pretty(s) {
                let _ = std::fs::write(&tmp, b).and_then(|_| std::fs::rename(&tmp, p));
            }
        }
    };
    let mut last_write = 0u64;
    while !STOP.load(Ordering::SeqCst) {
        let Some(arrivals) = drain(&rx, Duration::from_millis(20)) else {
            break;
        };
        for a in &arrivals {
            cloud.arrival(a);
        }
        if let Some(ans) = cloud.maybe_close(invs_msgs::mono_now_ns())? {
            let env = cloud
                .seal
                .seal(Channel::CloudModel, &ans.encode(), &cloud.bytes);
            let len = env.len();
            if model_pub.put(env).wait().is_err() {
                tracing::warn!("cannot put the cloud model");
            }
            cloud
                .stats
                .sent
                .entry("cloud/model".into())
                .or_default()
                .add(len);
            if let Some(r) = cloud.stats.rounds.last_mut() {
                r.model_bytes = len as u64;
            }
        }
        let now = invs_msgs::mono_now_ns();
        if now.saturating_sub(last_write) > 1_000_000_000 {
            last_write = now;
            cloud.stats.connected_peers = session.info().peers_zid().wait().count();
            cloud.stats.written_realtime_ns = real_now_ns();
            write(&cloud.stats);
        }
    }
    cloud.stats.written_realtime_ns = real_now_ns();
    write(&cloud.stats);
    let _ = session.close().wait();
    Ok(cloud.stats)
}

/// The cloud's state between messages.
struct Cloud<'a> {
    edges: u32,
    server: FlServer,
    verifier: Verifier,
    seal: Sealer<'a>,
    last_alive: Vec<u64>,
    open: Option<Open>,
    stats: CloudStats,
    bytes: Vec<u8>,
}

impl Cloud<'_> {
    /// Verifies and handles one message: edge e's heartbeat or its model.
    fn arrival(&mut self, a: &Arrival) {
        let edges = self.edges;
        let (e, alive) = if a.key < edges as usize {
            (a.key as u32, false)
        } else {
            (a.key as u32 - edges, true)
        };
        let name = if alive {
            format!("{}/alive", edge_name(e))
        } else {
            format!("{}/model", edge_name(e))
        };
        self.stats
            .received
            .entry(name)
            .or_default()
            .add(a.bytes.len());
        let want = if alive {
            Channel::Alive
        } else {
            Channel::CloudUpload
        };
        let v = match self.verifier.verify(&a.bytes) {
            Ok(v) if v.sender == e && v.channel == want => v,
            Ok(_) => {
                self.verifier.rejected.forged += 1;
                self.stats.rejected = self.verifier.rejected;
                return;
            }
            Err(err) => {
                tracing::warn!(edge = e, "rejected: {err}");
                self.stats.rejected = self.verifier.rejected;
                return;
            }
        };
        if alive {
            if v.payload == [1] {
                self.last_alive[e as usize] = invs_msgs::mono_now_ns();
            }
            return;
        }
        let round = v
            .header
            .try_into()
            .ok()
            .map(u32::from_le_bytes)
            .unwrap_or(u32::MAX);
        self.upload(e, round, v.payload, invs_msgs::mono_now_ns());
    }

    /// Edge e's model for cloud round `round`.
    fn upload(&mut self, e: u32, round: u32, payload: &[u8], now: u64) {
        if self.open.is_none() {
            if round != self.server.global().round {
                tracing::warn!(
                    edge = e,
                    round,
                    open = self.server.global().round,
                    "model for another cloud round refused"
                );
                return;
            }
            let all: Vec<u32> = (0..self.edges).collect();
            if self.server.open_round(&all).is_err() {
                return;
            }
            tracing::info!(round, "cloud round open");
            self.open = Some(Open {
                t0_ns: now,
                answered: 0,
                accepted: Vec::new(),
                refused: Vec::new(),
            });
        }
        let open = self.open.as_mut().expect("opened above");
        open.answered |= 1 << e;
        let manifest = std::sync::Arc::clone(&self.server.global().manifest);
        let u = match wire::decode_update(payload, &manifest) {
            Ok(u) => u,
            Err(err) => {
                tracing::warn!(edge = e, "edge model does not decode: {err}");
                open.refused.push((e, "malformed".into()));
                return;
            }
        };
        // The sender's key says which edge it is, whatever the update claims.
        let u = invs_learning::ModelUpdate { client_id: e, ..u };
        let samples = u.num_samples;
        match self.server.submit(u) {
            Ok(norm) => {
                tracing::info!(edge = e, round, samples, norm, "edge model accepted");
                open.accepted.push(EdgeUpload {
                    edge: e,
                    samples,
                    update_norm: norm,
                    arrived_s: (now - open.t0_ns) as f64 / 1e9,
                });
            }
            // The server keeps the refusal for the round's stats.
            Err(reason) => tracing::warn!(edge = e, round, %reason, "edge model rejected"),
        }
    }

    /// Edges without a heartbeat for [`HEARTBEAT_TIMEOUT`], as a mask.
    fn gone(&self, now: u64) -> u32 {
        (0..self.edges)
            .filter(|&e| {
                now.saturating_sub(self.last_alive[e as usize])
                    > HEARTBEAT_TIMEOUT.as_nanos() as u64
            })
            .fold(0, |m, e| m | 1 << e)
    }

    /// Closes the open round at `now_ns` when every edge answered or is gone, or at the
    /// timeout: the answer to put, with the cloud model in `self.bytes` (empty when the round
    /// kept the previous model).
    fn maybe_close(&mut self, now_ns: u64) -> anyhow::Result<Option<ModelAnswer>> {
        let Some(open) = &self.open else {
            return Ok(None);
        };
        let all = if self.edges >= 32 {
            u32::MAX
        } else {
            (1 << self.edges) - 1
        };
        let gone = self.gone(now_ns);
        let elapsed = Duration::from_nanos(now_ns.saturating_sub(open.t0_ns));
        if !(self.server.should_close(elapsed) || (open.answered | gone) & all == all) {
            return Ok(None);
        }
        let open = self.open.take().expect("checked");
        let stats = self.server.close_round()?;
        let aggregated = matches!(stats.status, RoundStatus::Aggregated);
        let accepted_mask = stats.accepted.iter().fold(0u32, |m, &(c, _)| m | 1 << c);
        if aggregated {
            wire::encode_global_into(self.server.global(), &mut self.bytes);
        } else {
            self.bytes.clear();
        }
        let mut rejected = open.refused.clone();
        rejected.extend(
            stats
                .rejected
                .iter()
                .map(|(c, r)| (*c, r.kind().as_str().to_string())),
        );
        let round = CloudRound {
            round: stats.round,
            status: if aggregated {
                "aggregated".into()
            } else {
                "kept_previous".into()
            },
            accepted: {
                let mut a: Vec<EdgeUpload> = open
                    .accepted
                    .into_iter()
                    .filter(|u| accepted_mask & (1 << u.edge) != 0)
                    .collect();
                // By edge, whatever the arrival order (arrived_s keeps it).
                a.sort_by_key(|u| u.edge);
                a
            },
            rejected,
            missing: stats.missing.clone(),
            gone: (0..self.edges).filter(|e| gone & (1 << e) != 0).collect(),
            round_s: now_ns.saturating_sub(open.t0_ns) as f64 / 1e9,
            global_delta_norm: stats.global_delta_norm,
            model_bytes: 0,
        };
        tracing::info!(
            round = round.round,
            status = %round.status,
            accepted = round.accepted.len(),
            missing = ?round.missing,
            gone = ?round.gone,
            round_s = round.round_s,
            "cloud round closed"
        );
        self.stats.rounds.push(round);
        Ok(Some(ModelAnswer {
            round: stats.round,
            aggregated,
            accepted_mask,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_answer_header_round_trips_and_a_short_one_is_refused() {
        let a = ModelAnswer {
            round: 3,
            aggregated: true,
            accepted_mask: 0b101,
        };
        assert_eq!(ModelAnswer::decode(&a.encode()), Some(a));
        assert_eq!(ModelAnswer::decode(&a.encode()[..8]), None);
    }

    #[test]
    fn keygen_writes_the_cloud_and_every_edge_and_they_sign_and_verify() {
        let dir = std::env::temp_dir().join(format!("invs_cloud_keys_{}", std::process::id()));
        keygen(&dir, 3).unwrap();
        for n in ["cloud", "edge_0", "edge_1", "edge_2"] {
            assert!(dir.join(format!("{n}.key")).exists(), "{n}");
            assert!(dir.join(format!("{n}.pub")).exists(), "{n}");
        }
        assert!(!dir.join(".gen").exists());
        let sk = envelope::load_secret(&dir.join("edge_2.key")).unwrap();
        let mut ring = Keyring::default();
        ring.insert(2, envelope::load_public(&dir.join("edge_2.pub")).unwrap());
        let mut v = Verifier::new(ring);
        let mut seal = Sealer::new(2, &sk);
        let env = seal.seal(Channel::CloudUpload, &upload_header(0), b"model");
        let got = v.verify(env).unwrap();
        assert_eq!((got.sender, got.channel), (2, Channel::CloudUpload));
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn cloud(edges: u32, key: &SigningKey) -> Cloud<'_> {
        use invs_learning::{Manifest, TensorSpec};
        let m = std::sync::Arc::new(
            Manifest::new(vec![TensorSpec {
                name: "w".into(),
                shape: vec![4],
            }])
            .unwrap(),
        );
        let g = GlobalModel::new(m, vec![0.0; 4]).unwrap();
        let learning = LearningConfig {
            cloud_timeout_s: 5.0,
            ..LearningConfig::default()
        };
        Cloud {
            edges,
            server: FlServer::new(
                g,
                learning.aggregator(),
                learning.validation(),
                RoundPolicy {
                    min_clients: 1,
                    accept_failures: true,
                    round_timeout: Duration::from_secs_f64(learning.cloud_timeout_s),
                },
            )
            .streaming(true),
            verifier: Verifier::new(Keyring::default()),
            seal: Sealer::new(CLOUD_SENDER, key),
            last_alive: vec![0; edges as usize],
            open: None,
            stats: CloudStats::default(),
            bytes: Vec::new(),
        }
    }

    fn model(c: &Cloud<'_>, e: u32, round: u32, samples: u64, value: f32) -> Vec<u8> {
        let m = std::sync::Arc::clone(&c.server.global().manifest);
        let u = invs_learning::ModelUpdate::from_flat(e, round, samples, m, vec![value; 4]);
        wire::encode_update(&u.unwrap())
    }

    const S: u64 = 1_000_000_000;

    #[test]
    fn a_round_averages_by_samples_refuses_nan_and_malformed_and_closes_without_a_gone_edge() {
        let key = envelope::test_key(CLOUD_SENDER);
        let mut c = cloud(4, &key);
        // Edges 0..3 alive at t = 10 s; edge 3 never heard of (gone).
        for e in 0..3 {
            c.last_alive[e] = 10 * S;
        }
        let (a, b) = (model(&c, 0, 0, 10, 1.0), model(&c, 1, 0, 30, 2.0));
        c.upload(0, 0, &a, 10 * S);
        assert!(c.maybe_close(10 * S).unwrap().is_none(), "edges 1, 2 alive");
        c.upload(1, 0, &b, 10 * S);
        let nan = model(&c, 2, 0, 5, f32::NAN);
        c.upload(2, 0, &nan, 10 * S);
        let ans = c
            .maybe_close(10 * S)
            .unwrap()
            .expect("every live edge answered");
        assert_eq!(
            ans,
            ModelAnswer {
                round: 0,
                aggregated: true,
                accepted_mask: 0b011
            }
        );
        // (10 · 1 + 30 · 2) / 40.
        let g = wire::decode_global(&c.bytes, &c.server.global().manifest).unwrap();
        assert_eq!(g.round, 1);
        assert!(g.params.iter().all(|&v| (v - 1.75).abs() < 1e-6), "{g:?}");
        let r = &c.stats.rounds[0];
        assert_eq!(r.missing, [2, 3]);
        assert_eq!(r.gone, [3]);
        assert_eq!(r.rejected.len(), 1, "{r:?}");
        assert_eq!(r.rejected[0].0, 2);

        // Round 1: a malformed model, an upload for another round (refused, opens nothing);
        // edge 0 alone, the others gone by now (no heartbeat for 2 s): aggregated.
        c.upload(1, 7, &model(&c, 1, 7, 3, 1.0), 12 * S);
        assert!(c.open.is_none());
        c.last_alive[0] = 12 * S;
        c.upload(1, 1, b"INVM junk", 12 * S);
        c.upload(0, 1, &model(&c, 0, 1, 10, 3.0), 12 * S);
        let ans = c.maybe_close(12 * S).unwrap().unwrap();
        assert_eq!((ans.round, ans.aggregated, ans.accepted_mask), (1, true, 1));
        assert_eq!(c.stats.rounds[1].rejected, [(1, "malformed".to_string())]);

        // Round 2: nobody valid before the timeout: kept previous, no model goes down.
        c.last_alive = vec![20 * S; 4];
        c.upload(3, 2, &model(&c, 3, 2, 1, f32::INFINITY), 20 * S);
        assert!(c.maybe_close(21 * S).unwrap().is_none());
        let ans = c
            .maybe_close(26 * S)
            .unwrap()
            .expect("the timeout closes it");
        assert!(!ans.aggregated);
        assert!(c.bytes.is_empty());
        assert_eq!(c.stats.rounds[2].status, "kept_previous");
    }

    #[test]
    fn the_cloud_link_keys_carry_no_cloud_of_points() {
        let p = "invs/cloud1";
        for k in [upload_key(p, 0), alive_key(p, 1), model_key(p)] {
            assert!(!k.contains("points"), "{k}");
            assert!(k.starts_with(p), "{k}");
        }
        assert_ne!(upload_key(p, 0), upload_key(p, 1));
    }
}
