//! Federated learning across hosts: the global model g down, the uploads w_k up and the
//! edge's answers back, each a signed envelope, plus a heartbeat per vehicle host so the
//! edge's rounds know which vehicles live (the same liveness rule as on one host).
//! Not the FL rounds (invs-learning) nor the offline FL experiment (invs-experiment's `fl`).
//!
//! On one host the vehicle is a client of the edge's upload server (iceoryx2
//! request-response). Across hosts the request-response is split in two pub-sub crossings
//! with an answer: the vehicle host's bridge is the upload **server** on its host, puts each
//! request on `…/invs/edge/fl_upload/vehicle_<k>`, and answers the vehicle when the edge's
//! ack comes back on `…/vehicle_<k>/ack`; the edge host's bridge is a **client** of the real
//! edge (one client per vehicle: a client has one request in flight) and relays its answer.
//! g is put once per broadcast and published on every vehicle host with history 1, so a
//! vehicle restarted on its host gets the latest g at once, as on one host.
//!
//! What crosses here is model traffic, not the 20 Hz path: reliable, blocking on congestion
//! rather than dropping (a lost upload costs a round), not express, and counted apart from the
//! per-frame bytes (`fl_sent` / `fl_received`). Injected delay and loss (`--delay-ms`,
//! `--loss`) stand for a bad per-frame radio link and are not applied to it: zenoh's reliable
//! channel over TCP retransmits what a real link would lose.

use crate::codec::{self, StampMap};
use crate::envelope::{Channel, EDGE_SENDER, Verified, Verifier};
use crate::link::{HEARTBEAT_EVERY, HEARTBEAT_TIMEOUT, STOP, Sealer, Shared, real_now_ns};
use crate::model_link::{Arrival, drain, model_publisher, node_alive, subscribe_keys, take_models};
use ed25519_dalek::SigningKey;
use invs_msgs::{ModelHeader, UploadAck, UploadHeader, names};
use invs_transport::{self as transport, Domain};
use std::sync::Mutex;
use std::sync::atomic::Ordering;
use std::time::Duration;
use zenoh::Wait;

/// One FL crossing: the channel and the name its zenoh key is made of (under the run's key
/// prefix), for vehicle k or for every vehicle host (`None`: the model).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FlCrossing {
    pub channel: Channel,
    pub name: String,
    pub vehicle: Option<u32>,
}

/// Every FL crossing of a system of K vehicles (the frame path's are
/// [`crate::link::crossing_services`]).
pub fn fl_crossings(k: u32) -> Vec<FlCrossing> {
    let mut v = vec![FlCrossing {
        channel: Channel::Model,
        name: names::GLOBAL_MODEL.into(),
        vehicle: None,
    }];
    for k in 0..k {
        let c = |channel, name: String| FlCrossing {
            channel,
            name,
            vehicle: Some(k),
        };
        v.push(c(Channel::Upload, format!("{}/vehicle_{k}", names::UPLOAD)));
        v.push(c(
            Channel::UploadAck,
            format!("{}/vehicle_{k}/ack", names::UPLOAD),
        ));
        v.push(c(Channel::Alive, format!("invs/bridge/vehicle_{k}/alive")));
    }
    v
}

fn find(table: &[FlCrossing], channel: Channel, vehicle: Option<u32>) -> &FlCrossing {
    table
        .iter()
        .find(|c| c.channel == channel && c.vehicle == vehicle)
        .expect("every FL crossing is in the table")
}

/// The sending half of one host's FL traffic: signs, puts and counts.
struct Out<'a> {
    seal: Sealer<'a>,
    shared: &'a Mutex<Shared>,
}

impl Out<'_> {
    fn put(
        &mut self,
        p: &zenoh::pubsub::Publisher<'static>,
        c: &FlCrossing,
        header: &[u8],
        payload: &[u8],
    ) {
        let env = self.seal.seal(c.channel, header, payload);
        let ok = p.put(env).wait().is_ok();
        let len = env.len();
        let mut g = self.shared.lock().expect("stats lock");
        g.stats.fl_sent.entry(c.name.clone()).or_default().add(len);
        if !ok {
            g.stats.send_failures += 1;
        }
    }
}

/// Counts a received envelope and its refusal, if any.
fn received(shared: &Mutex<Shared>, c: &FlCrossing, a: &Arrival, verifier: &Verifier) {
    let mut g = shared.lock().expect("stats lock");
    g.stats
        .fl_received
        .entry(c.name.clone())
        .or_default()
        .add(a.bytes.len());
    g.fl_rejected = verifier.rejected;
}

fn subscribe(
    session: &zenoh::Session,
    key_prefix: &str,
    table: &[FlCrossing],
    wanted: impl Fn(&FlCrossing) -> bool,
    tx: std::sync::mpsc::SyncSender<Arrival>,
) -> anyhow::Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    let keys = table
        .iter()
        .enumerate()
        .filter(|(_, c)| wanted(c))
        .map(|(i, c)| (i, crate::link::key_expr(key_prefix, &c.name)));
    subscribe_keys(session, keys, tx)
}

fn publisher(
    session: &zenoh::Session,
    key_prefix: &str,
    c: &FlCrossing,
) -> anyhow::Result<zenoh::pubsub::Publisher<'static>> {
    model_publisher(session, crate::link::key_expr(key_prefix, &c.name))
}

/// Verifies `a` and checks it comes from whom its key says (vehicle k on vehicle k's keys,
/// the edge on the model and the acks); a refusal is counted.
fn verify<'a>(
    verifier: &mut Verifier,
    shared: &Mutex<Shared>,
    c: &FlCrossing,
    a: &'a Arrival,
) -> Option<Verified<'a>> {
    let from = match c.channel {
        Channel::Upload | Channel::Alive => c.vehicle.unwrap_or(EDGE_SENDER),
        _ => EDGE_SENDER,
    };
    let v = match verifier.verify(&a.bytes) {
        Ok(v) if v.sender == from && v.channel == c.channel => Some(v),
        Ok(_) => {
            verifier.rejected.forged += 1;
            None
        }
        Err(e) => {
            tracing::debug!(key = %c.name, "rejected: {e}");
            None
        }
    };
    received(shared, c, a, verifier);
    v
}

fn map_now(v: &Verified<'_>) -> StampMap {
    StampMap::new(
        v.sent_realtime_ns,
        v.sent_mono_ns,
        real_now_ns(),
        invs_msgs::mono_now_ns(),
    )
}

/// What both roles' FL threads are given.
pub(crate) struct FlLink<'a> {
    pub domain: &'a Domain,
    pub session: &'a zenoh::Session,
    pub key_prefix: &'a str,
    pub vehicles: u32,
    pub me: u32,
    pub key: &'a SigningKey,
    pub verifier: Verifier,
    pub shared: &'a Mutex<Shared>,
}

/// The edge host: g out to every vehicle host, uploads in to the edge, its acks back, and a
/// stand-in node per live remote vehicle; in a multi-edge run also its link to the cloud
/// ([`crate::cloud`]).
pub(crate) fn edge(
    mut l: FlLink<'_>,
    cloud: Option<&crate::cloud::CloudLinkOptions>,
) -> anyhow::Result<()> {
    let table = fl_crossings(l.vehicles);
    let (tx, rx) = std::sync::mpsc::sync_channel::<Arrival>(256);
    let _subs = subscribe(
        l.session,
        l.key_prefix,
        &table,
        |c| matches!(c.channel, Channel::Upload | Channel::Alive),
        tx,
    )?;
    let model_c = find(&table, Channel::Model, None).clone();
    let model_pub = publisher(l.session, l.key_prefix, &model_c)?;
    let ack_pubs = (0..l.vehicles)
        .map(|k| {
            publisher(
                l.session,
                l.key_prefix,
                find(&table, Channel::UploadAck, Some(k)),
            )
        })
        .collect::<anyhow::Result<Vec<_>>>()?;

    let node = l.domain.node("bridge_fl", false)?;
    let model_in = transport::model_inlet(&node)?;
    let mut relay = EdgeRelay::new(&l, &node)?;
    let cloud_key = cloud
        .map(|c| {
            crate::envelope::load_secret(
                &c.keys_dir
                    .join(format!("{}.key", crate::cloud::edge_name(c.edge_index))),
            )
        })
        .transpose()?;
    let mut cloud_relay = match (cloud, &cloud_key) {
        (Some(c), Some(k)) => Some(crate::cloud::EdgeCloudRelay::open(
            c, l.session, &node, l.domain, k, l.shared,
        )?),
        _ => None,
    };
    let mut out = Out {
        seal: Sealer::new(l.me, l.key),
        shared: l.shared,
    };
    tracing::info!(vehicles = l.vehicles, "FL relay ready (edge host)");
    while !STOP.load(Ordering::SeqCst) {
        let Some(arrivals) = drain(&rx, Duration::from_millis(10)) else {
            break;
        };
        for a in &arrivals {
            let c = &table[a.key];
            let Some(k) = c.vehicle else { continue };
            let Some(v) = verify(&mut l.verifier, l.shared, c, a) else {
                continue;
            };
            match c.channel {
                Channel::Alive => relay.heartbeat(k, &v)?,
                Channel::Upload => relay.upload(k, &v),
                _ => {}
            }
        }
        relay.answer(&table, &ack_pubs, &mut out);
        // Every broadcast of g, once to every vehicle host.
        for (h, bytes) in take_models(&model_in) {
            out.put(&model_pub, &model_c, codec::bytes_of(&[h]), &bytes);
            tracing::info!(
                version = h.version,
                purpose = h.purpose,
                bytes = bytes.len(),
                "global model sent to the vehicle hosts"
            );
        }
        relay.expire_silent();
        if let Some(c) = cloud_relay.as_mut() {
            c.step();
        }
    }
    Ok(())
}

/// The edge host's state between FL messages: a client of the edge per remote vehicle, the
/// upload each awaits an answer to, and each vehicle's stand-in node and last heartbeat.
struct EdgeRelay<'a> {
    domain: &'a Domain,
    shared: &'a Mutex<Shared>,
    // Fields drop in this order: stand-ins, then the pending answers before their clients.
    stand_in: Vec<Option<iceoryx2::node::Node<transport::IpcService>>>,
    last_alive: Vec<u64>,
    pending: Vec<Option<(UploadHeader, transport::UploadPending)>>,
    clients: Vec<(transport::UploadFactory, transport::UploadClient)>,
}

impl<'a> EdgeRelay<'a> {
    fn new(
        l: &FlLink<'a>,
        node: &iceoryx2::node::Node<transport::IpcService>,
    ) -> anyhow::Result<Self> {
        // One client per remote vehicle: a client has one request in flight, and the vehicles'
        // uploads of a round overlap. PowerOfTwo grows the first loan to the model's size.
        let clients = (0..l.vehicles)
            .map(|_| transport::upload_client(node, 1 << 20))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            domain: l.domain,
            shared: l.shared,
            clients,
            pending: (0..l.vehicles).map(|_| None).collect(),
            stand_in: (0..l.vehicles).map(|_| None).collect(),
            last_alive: vec![0u64; l.vehicles as usize],
        })
    }

    /// Vehicle k's heartbeat: its node lives (a stand-in node appears) or is gone.
    fn heartbeat(&mut self, k: u32, v: &Verified<'_>) -> anyhow::Result<()> {
        if v.payload == [1] {
            self.last_alive[k as usize] = invs_msgs::mono_now_ns();
            if self.stand_in[k as usize].is_none() {
                let name = invs_transport::node_names::remote_vehicle_node_name(k);
                self.stand_in[k as usize] = Some(self.domain.node(&name, false)?);
                tracing::info!(vehicle = k, "remote vehicle alive");
            }
        } else if self.stand_in[k as usize].take().is_some() {
            tracing::info!(vehicle = k, "remote vehicle's node is gone");
        }
        Ok(())
    }

    /// Vehicle k's upload, relayed to the edge through k's client.
    fn upload(&mut self, k: u32, v: &Verified<'_>) {
        let Some(h) = codec::read::<UploadHeader>(v.header)
            .filter(|h| h.vehicle_id == k && !v.payload.is_empty())
        else {
            self.shared.lock().expect("stats lock").stats.undecodable += 1;
            return;
        };
        let h = UploadHeader {
            send_ns: map_now(v).map(h.send_ns),
            ..h
        };
        let client = &self.clients[k as usize].1;
        let sent = client
            .loan_slice_uninit(v.payload.len())
            .map_err(|e| format!("{e:?}"))
            .and_then(|mut req| {
                *req.user_header_mut() = h;
                req.write_from_slice(v.payload)
                    .send()
                    .map_err(|e| format!("{e:?}"))
            });
        match sent {
            // A newer upload of the same vehicle supersedes one not answered.
            Ok(p) => self.pending[k as usize] = Some((h, p)),
            Err(e) => {
                tracing::warn!(vehicle = k, "cannot relay an upload to the edge: {e}");
                self.shared.lock().expect("stats lock").stats.send_failures += 1;
            }
        }
    }

    /// The edge's answers, back to their vehicles.
    fn answer(
        &mut self,
        table: &[FlCrossing],
        ack_pubs: &[zenoh::pubsub::Publisher<'static>],
        out: &mut Out<'_>,
    ) {
        for (k, slot) in self.pending.iter_mut().enumerate() {
            let Some((h, p)) = slot else { continue };
            match p.receive() {
                Ok(Some(ack)) => {
                    let ack: UploadAck = *ack.payload();
                    let c = find(table, Channel::UploadAck, Some(k as u32));
                    out.put(
                        &ack_pubs[k],
                        c,
                        codec::bytes_of(&[*h]),
                        codec::bytes_of(&[ack]),
                    );
                    *slot = None;
                }
                Ok(None) => {}
                Err(e) => {
                    tracing::warn!(vehicle = k, "the edge's answer failed: {e:?}");
                    *slot = None;
                }
            }
        }
    }

    /// A vehicle silent past the heartbeat timeout is taken for gone (its stand-in ends).
    fn expire_silent(&mut self) {
        let now = invs_msgs::mono_now_ns();
        for (k, slot) in self.stand_in.iter_mut().enumerate() {
            if slot.is_some()
                && now.saturating_sub(self.last_alive[k]) > HEARTBEAT_TIMEOUT.as_nanos() as u64
            {
                *slot = None;
                tracing::info!(vehicle = k, "remote vehicle silent; taken for gone");
            }
        }
    }
}

/// Vehicle k's host: the upload server for its vehicle, g published on the host, heartbeats.
pub(crate) fn vehicle(mut l: FlLink<'_>) -> anyhow::Result<()> {
    let k = l.me;
    let table = fl_crossings(l.vehicles);
    let (tx, rx) = std::sync::mpsc::sync_channel::<Arrival>(64);
    let _subs = subscribe(
        l.session,
        l.key_prefix,
        &table,
        |c| {
            c.channel == Channel::Model || (c.channel == Channel::UploadAck && c.vehicle == Some(k))
        },
        tx,
    )?;
    let upload_c = find(&table, Channel::Upload, Some(k)).clone();
    let alive_c = find(&table, Channel::Alive, Some(k)).clone();
    let upload_pub = publisher(l.session, l.key_prefix, &upload_c)?;
    let alive_pub = publisher(l.session, l.key_prefix, &alive_c)?;

    let node = l.domain.node("bridge_fl", false)?;
    let model_out = transport::model_outlet(&node, 1 << 20)?;
    let (_svc, server) = transport::upload_server(&node)?;
    let mut active: Option<(UploadHeader, transport::UploadActive)> = None;
    let mut out = Out {
        seal: Sealer::new(l.me, l.key),
        shared: l.shared,
    };
    let own = invs_transport::node_names::NodeKind::Vehicle(k).name();
    let mut next_beat = 0u64;
    tracing::info!(vehicle = k, "FL relay ready (vehicle host)");
    while !STOP.load(Ordering::SeqCst) {
        let Some(arrivals) = drain(&rx, Duration::from_millis(10)) else {
            break;
        };
        for a in &arrivals {
            let c = &table[a.key];
            let Some(v) = verify(&mut l.verifier, l.shared, c, a) else {
                continue;
            };
            let map = map_now(&v);
            let ok = match c.channel {
                Channel::Model => codec::read::<ModelHeader>(v.header)
                    .filter(|h| h.num_bytes as usize == v.payload.len())
                    .map(|h| {
                        let h = ModelHeader {
                            send_ns: map.map(h.send_ns),
                            ..h
                        };
                        if let Err(e) = model_out.send_slice(v.payload, h) {
                            tracing::warn!("cannot publish the global model: {e}");
                        }
                        tracing::info!(version = h.version, "global model received");
                    }),
                Channel::UploadAck => codec::read::<UploadHeader>(v.header)
                    .zip(codec::read::<UploadAck>(v.payload))
                    .map(|(h, ack)| {
                        // Only the answer to the request still open reaches the vehicle.
                        let open = active.as_ref().is_some_and(|(a, _)| {
                            (a.fl_session, a.round) == (h.fl_session, h.round)
                        });
                        if open
                            && let Some((_, req)) = active.take()
                            && let Err(e) = req.send_copy(ack)
                        {
                            tracing::warn!("cannot answer the vehicle's upload: {e:?}");
                        }
                    }),
                _ => Some(()),
            };
            if ok.is_none() {
                l.shared.lock().expect("stats lock").stats.undecodable += 1;
            }
        }
        while let Some(req) = server
            .receive()
            .map_err(|e| anyhow::anyhow!("upload server failed: {e:?}"))?
        {
            let h = *req.user_header();
            out.put(&upload_pub, &upload_c, codec::bytes_of(&[h]), req.payload());
            tracing::info!(
                round = h.round,
                bytes = req.payload().len(),
                "upload sent to the edge"
            );
            active = Some((h, req));
        }
        let now = invs_msgs::mono_now_ns();
        if now >= next_beat {
            next_beat = now + HEARTBEAT_EVERY.as_nanos() as u64;
            let alive = node_alive(l.domain, &own);
            out.put(&alive_pub, &alive_c, &[], &[alive as u8]);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fl_crossings_carry_no_cloud_and_each_vehicle_has_its_own_keys() {
        let t = fl_crossings(3);
        assert!(t.iter().all(|c| !c.name.contains("points")), "{t:?}");
        assert_eq!(t.len(), 1 + 3 * 3);
        let mut names: Vec<&str> = t.iter().map(|c| c.name.as_str()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), t.len(), "one key per crossing: {t:?}");
        for frame in crate::link::crossing_services(3) {
            assert!(t.iter().all(|c| c.name != frame.service), "{frame:?}");
        }
        assert_eq!(
            find(&t, Channel::UploadAck, Some(2)).name,
            "invs/edge/fl_upload/vehicle_2/ack"
        );
    }
}
