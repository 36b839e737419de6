//! The zenoh plumbing of model traffic that the FL link (fl.rs) and the cloud link (cloud.rs)
//! share: keyed subscriptions into one queue, the blocking publisher, draining the queue,
//! copying models out of an inlet, and the heartbeat's liveness check.

use invs_msgs::ModelHeader;
use invs_transport::{self as transport, Domain};
use std::time::Duration;
use zenoh::Wait;

/// A message zenoh delivered on an FL or cloud key.
pub(crate) struct Arrival {
    pub(crate) bytes: Vec<u8>,
    /// Index into the caller's table of keys.
    pub(crate) key: usize,
}

/// Subscribes to each (index, key): what arrives on a key is queued as an [`Arrival`] with
/// its index.
pub(crate) fn subscribe_keys(
    session: &zenoh::Session,
    keys: impl IntoIterator<Item = (usize, String)>,
    tx: std::sync::mpsc::SyncSender<Arrival>,
) -> anyhow::Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    keys.into_iter()
        .map(|(i, ke)| {
            let tx = tx.clone();
            session
                .declare_subscriber(&ke)
                .callback(move |sample| {
                    // A full queue drops (the thread is stalled): never block zenoh.
                    let _ = tx.try_send(Arrival {
                        bytes: sample.payload().to_bytes().into_owned(),
                        key: i,
                    });
                })
                .wait()
                .map_err(|e| anyhow::anyhow!("cannot subscribe to {ke}: {e}"))
        })
        .collect()
}

/// A publisher for model traffic: zenoh's default reliability (reliable) with blocking
/// instead of dropping.
pub(crate) fn model_publisher(
    session: &zenoh::Session,
    ke: String,
) -> anyhow::Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(ke.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare the publisher {ke}: {e}"))
}

/// Whether the node `name` lives on this host (what a heartbeat carries).
pub(crate) fn node_alive(domain: &Domain, name: &str) -> bool {
    domain
        .list_nodes()
        .map(|v| v.iter().any(|(n, _, a)| *a && n == name))
        .unwrap_or(false)
}

/// Every model queued on `inlet`, copied out (header, the header's `num_bytes` of payload).
pub(crate) fn take_models(inlet: &transport::ModelInlet) -> Vec<(ModelHeader, Vec<u8>)> {
    let mut models = Vec::new();
    let _ = inlet.for_each(|s| {
        let h = *s.user_header();
        let n = (h.num_bytes as usize).min(s.payload().len());
        models.push((h, s.payload()[..n].to_vec()));
    });
    models
}

/// Takes what arrived within `wait` (at least one message, then whatever else is queued).
pub(crate) fn drain(
    rx: &std::sync::mpsc::Receiver<Arrival>,
    wait: Duration,
) -> Option<Vec<Arrival>> {
    let first = match rx.recv_timeout(wait) {
        Ok(a) => a,
        Err(std::sync::mpsc::RecvTimeoutError::Timeout) => return Some(Vec::new()),
        Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return None,
    };
    let mut v = vec![first];
    v.extend(rx.try_iter());
    Some(v)
}
