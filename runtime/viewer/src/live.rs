//! The Foxglove WebSocket server and its channels: every view channel of the run advertised
//! from the start (a client sees them before the first frame), each sample encoded by
//! [`Views::encode`] only when a client subscribes to one of its channels. The server listens
//! on loopback; clients connect through the [`Front`] on the user's address, which also
//! accepts the protocol's old name.

use crate::compat::Front;
use crate::{ViewerError, ViewerOptions};
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, WebSocketServerHandle};
use invs_record::Stream;
use invs_record::view::{self, Views};
use std::collections::HashMap;
use std::net::{Ipv4Addr, SocketAddr};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Logs the clients' comings and goings; counts them.
#[derive(Default)]
struct Clients {
    connected: AtomicU64,
}

impl ServerListener for Clients {
    fn on_client_connect(&self) {
        let n = self.connected.fetch_add(1, Ordering::Relaxed) + 1;
        tracing::info!(clients_so_far = n, "live view: a client connected");
    }
    fn on_client_disconnect(&self) {
        tracing::info!("live view: a client disconnected");
    }
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        tracing::debug!(client = ?client.id(), topic = channel.topic(), "subscribed");
    }
    fn on_unsubscribe(&self, client: Client, channel: ChannelView) {
        tracing::debug!(client = ?client.id(), topic = channel.topic(), "unsubscribed");
    }
}

pub(crate) struct Live {
    // Owns the channels; dropped last.
    _ctx: Arc<Context>,
    server: WebSocketServerHandle,
    front: Front,
    by_topic: HashMap<String, Arc<RawChannel>>,
    by_stream: HashMap<Stream, Vec<Arc<RawChannel>>>,
    views: Views,
    clients: Arc<Clients>,
}

impl Live {
    pub fn start(opts: &ViewerOptions) -> Result<Self, ViewerError> {
        let ctx = Context::new();
        let mut by_topic = HashMap::new();
        for (topic, kind) in view::channels(opts.vehicles) {
            let ch = ChannelBuilder::new(topic.clone())
                .context(&ctx)
                .message_encoding(kind.message_encoding())
                .schema(kind.schema())
                .build_raw()
                .map_err(|e| ViewerError::Channel {
                    topic: topic.clone(),
                    detail: e.to_string(),
                })?;
            by_topic.insert(topic, ch);
        }
        let mut by_stream = HashMap::new();
        for k in 0..opts.vehicles {
            for s in [Stream::Points(k), Stream::Objects(k)] {
                by_stream.insert(s, channels_of(&by_topic, s));
            }
        }
        for s in [Stream::GlobalMap, Stream::Truth] {
            by_stream.insert(s, channels_of(&by_topic, s));
        }
        let clients = Arc::new(Clients::default());
        let server = ctx
            .websocket_server()
            .name(format!("invs-runtime {}", env!("CARGO_PKG_VERSION")))
            .bind(Ipv4Addr::LOCALHOST.to_string(), 0)
            .message_backlog_size(opts.backlog.max(1))
            .listener(clients.clone())
            .start_blocking()
            .map_err(|e| ViewerError::Serve {
                addr: opts.addr,
                detail: e.to_string(),
            })?;
        let inner = SocketAddr::from((Ipv4Addr::LOCALHOST, server.port()));
        let front = match Front::start(opts.addr, inner) {
            Ok(f) => f,
            Err(e) => {
                server.stop().wait_blocking();
                return Err(ViewerError::Serve {
                    addr: opts.addr,
                    detail: e.to_string(),
                });
            }
        };
        Ok(Self {
            _ctx: ctx,
            server,
            front,
            by_topic,
            by_stream,
            views: Views::new(opts.rate_hz),
            clients,
        })
    }

    pub fn addr(&self) -> SocketAddr {
        self.front.addr()
    }

    /// Encodes one raw sample and hands its view messages to the server (which queues them
    /// per subscribed client); how many were handed over (0: nobody watches its channels).
    pub fn send(&mut self, s: Stream, log_ns: u64, header: &[u8], payload: &[u8]) -> usize {
        let watched = self
            .by_stream
            .get(&s)
            .is_some_and(|chs| chs.iter().any(|c| c.has_sinks()));
        if !watched {
            return 0;
        }
        let mut n = 0;
        for m in self.views.encode(s, header, payload) {
            if let Some(ch) = self.by_topic.get(&m.topic) {
                ch.log_with_meta(&m.data, PartialMetadata::with_log_time(log_ns));
                n += 1;
            }
        }
        n
    }

    /// Stops the server (closing every client's connection); how many clients connected.
    pub fn stop(self) -> u64 {
        // The server's end closes the relays' inner sockets, then the front stops accepting.
        self.server.stop().wait_blocking();
        drop(self.front);
        self.clients.connected.load(Ordering::Relaxed)
    }
}

fn channels_of(by_topic: &HashMap<String, Arc<RawChannel>>, s: Stream) -> Vec<Arc<RawChannel>> {
    view::channels_of(s)
        .into_iter()
        .filter_map(|(t, _)| by_topic.get(&t).cloned())
        .collect()
}
