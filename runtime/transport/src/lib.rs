//! The INVS runtime's transport, the floor every node, the recorder, the replayer and the
//! bridge stand on (iceoryx2 and invs-msgs only): one domain (prefix) per run, the services of
//! `docs/messages.md` with one shared QoS definition for both sides (`Qos`), the layout check,
//! stale-resource reclaim and the "one runtime per prefix" rule. The typed operations nodes send
//! and receive with are in `ports.rs`; set-up failures keep iceoryx2's typed errors
//! ([`Iox2Error`]). Beside it: the clock seam ([`clock`]), the replayer's clock across processes
//! ([`replay_clock`]), the runtime's node names ([`node_names`]) and the wait/stop rule
//! ([`should_stop`]), run ids ([`run_id`]) and the one SIGINT/SIGTERM handler of the processes that poll a stop flag
//! ([`stop_signal`]).

use iceoryx2::node::{NodeCreationFailure, NodeListFailure, NodeView};
use iceoryx2::port::listener::ListenerCreateError;
use iceoryx2::port::notifier::NotifierCreateError;
use iceoryx2::port::publisher::PublisherCreateError;
use iceoryx2::port::subscriber::SubscriberCreateError;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::builder::request_response::{
    RequestResponseOpenError, RequestResponseOpenOrCreateError,
};
use iceoryx2::service::port_factory::client::ClientCreateError;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::server::ServerCreateError;
use iceoryx2::service::service_name::ServiceNameError;
use iceoryx2::waitset::{WaitSetAttachmentError, WaitSetCreateError, WaitSetRunError};
use invs_msgs::{
    FlStatus, FrameHeader, FrameTick, GlobalMap, LAYOUT_ATTRIBUTE, LAYOUT_HASH, MAX_FL_VEHICLES,
    MapHeader, ModelHeader, ObjectList, PhaseMsg, Point, ReplayClock, SeenList, TRAIN_QUEUE_FRAMES,
    TeacherList, TruthList, UploadAck, UploadHeader, layout_attribute_value, names,
};

pub mod clock;
pub mod limits;
pub mod node_names;
mod ports;
pub mod replay_clock;
pub mod run_id;
pub mod stop_signal;
pub use ports::{
    Accept, Inlet, Loan, Newest, Outlet, SampleError, SliceWriter, Stamped, ZeroValid,
};

/// The iceoryx2 service flavour every port of the runtime uses: inter-process shared memory.
pub type IpcService = ipc::Service;

/// Subscribers per data service: the consumer, the runtime's monitor and spares for outside
/// clients (`iox2 service subscribe`, Python).
pub const MAX_SUBSCRIBERS: usize = 5;
/// A restarted node opens a second publisher while the dead one is not yet reclaimed.
pub const MAX_PUBLISHERS: usize = 2;
/// Nodes per service: its publisher and consumers, restarts, the monitor, a recorder and
/// outside clients. Per-vehicle services have a handful; the shared ones (the global map and
/// model, the upload service) every vehicle with live FL, at most [`MAX_FL_VEHICLES`].
pub const MAX_NODES: usize = 24;

macro_rules! iox2_error {
    ($($v:ident($t:ty)),* $(,)?) => {
        /// A set-up failure of iceoryx2, as iceoryx2 typed it (every one is a `Copy` enum).
        /// Displays as the enum's `Debug`, e.g. `PublishSubscribeOpenError(DoesNotExist)`.
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub enum Iox2Error {
            $($v($t),)*
        }
        $(impl From<$t> for Iox2Error {
            fn from(e: $t) -> Self {
                Iox2Error::$v(e)
            }
        })*
        impl core::fmt::Display for Iox2Error {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                match self {
                    $(Iox2Error::$v(e) => write!(f, "{e:?}"),)*
                }
            }
        }
    };
}

iox2_error!(
    Name(SemanticStringError),
    ServiceName(ServiceNameError),
    Node(NodeCreationFailure),
    List(NodeListFailure),
    ServiceList(iceoryx2::service::ServiceListError),
    PubSub(PublishSubscribeOpenOrCreateError),
    Event(EventOpenOrCreateError),
    RequestResponse(RequestResponseOpenOrCreateError),
    Publisher(PublisherCreateError),
    Subscriber(SubscriberCreateError),
    Notifier(NotifierCreateError),
    Listener(ListenerCreateError),
    Server(ServerCreateError),
    Client(ClientCreateError),
    WaitSetCreate(WaitSetCreateError),
    Attach(WaitSetAttachmentError),
    Wait(WaitSetRunError),
);

impl std::error::Error for Iox2Error {}

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("invalid iceoryx2 prefix {prefix:?}: {detail}")]
    Prefix { prefix: String, detail: String },
    #[error("cannot create iceoryx2 node {name:?}: {source}")]
    Node { name: String, source: Iox2Error },
    #[error(
        "service {service:?} was created by a peer built with a different message layout \
         (this build: invs.layout={ours}, peer: invs.layout={theirs}); rebuild every node from \
         the same invs-msgs"
    )]
    LayoutMismatch {
        service: String,
        ours: String,
        theirs: String,
    },
    #[error(
        "service {service:?} exists with different payload types (a peer built from another \
         message layout, or another program using this iceoryx2 prefix): {source}"
    )]
    IncompatibleTypes { service: String, source: Iox2Error },
    #[error("cannot open service {service:?}: {source}")]
    Service { service: String, source: Iox2Error },
    #[error("cannot create a port on {service:?}: {source}")]
    Port { service: String, source: Iox2Error },
    #[error(
        "another INVS runtime is already running with iceoryx2 prefix {prefix:?} (node {node:?}, \
         pid {pid}); stop it or choose another prefix with --prefix"
    )]
    AlreadyRunning {
        prefix: String,
        node: String,
        pid: i32,
    },
    #[error("cannot list iceoryx2 nodes: {0}")]
    List(Iox2Error),
    #[error("cannot list iceoryx2 services: {0}")]
    ServiceList(Iox2Error),
    /// A WaitSet could not be created, attached to or waited on; `what` says which.
    #[error("{what}: {source}")]
    WaitSet {
        what: &'static str,
        source: Iox2Error,
    },
    #[error(transparent)]
    Sample(#[from] SampleError),
}

/// Names the WaitSet step that failed, keeping iceoryx2's error typed.
pub trait WaitSetContext<T> {
    fn or_ws(self, what: &'static str) -> Result<T, TransportError>;
}

impl<T, E: Into<Iox2Error>> WaitSetContext<T> for Result<T, E> {
    fn or_ws(self, what: &'static str) -> Result<T, TransportError> {
        self.map_err(|e| TransportError::WaitSet {
            what,
            source: e.into(),
        })
    }
}

/// How often a replayed node's WaitSet returns without a step, in real time: only to notice a
/// termination request; such a wake-up changes nothing.
pub const REPLAY_POLL: std::time::Duration = std::time::Duration::from_millis(500);

/// Result of one WaitSet wake-up: whether the loop should end.
///
/// `Interrupt` is not a stop: Linux returns EINTR from a blocking wait after SIGSTOP/SIGCONT
/// (job control, a debugger, a frozen cgroup) without any signal handler running, and iceoryx2
/// reports that as `Interrupt`. A real SIGINT/SIGTERM is caught by iceoryx2's handler, and the
/// next wait returns `TerminationRequest`.
pub fn should_stop(r: &iceoryx2::waitset::WaitSetRunResult) -> bool {
    use iceoryx2::waitset::WaitSetRunResult as R;
    matches!(r, R::TerminationRequest | R::StopRequest)
}

/// A WaitSet of this transport; `handle_signals` as for [`Domain::node`].
pub fn waitset(handle_signals: bool) -> Result<WaitSet<IpcService>, TransportError> {
    let mode = if handle_signals {
        SignalHandlingMode::HandleTerminationRequests
    } else {
        SignalHandlingMode::Disabled
    };
    WaitSetBuilder::new()
        .signal_handling_mode(mode)
        .create::<IpcService>()
        .or_ws("cannot create a WaitSet")
}

/// Attachment id → the index of the port it was attached for (the order of the guards), sorted
/// so that a WaitSet callback finds each fired attachment by binary search: no scan of K ports,
/// no allocation.
pub struct AttachmentIndex(Vec<(iceoryx2::waitset::WaitSetAttachmentId<IpcService>, usize)>);

impl AttachmentIndex {
    /// Index i is the i-th of `guards`.
    pub fn new<'g, 'w: 'g, 'a: 'g>(
        guards: impl IntoIterator<Item = &'g iceoryx2::waitset::WaitSetGuard<'w, 'a, IpcService>>,
    ) -> Self {
        let mut ids: Vec<_> = guards
            .into_iter()
            .enumerate()
            .map(|(i, g)| (iceoryx2::waitset::WaitSetAttachmentId::from_guard(g), i))
            .collect();
        ids.sort_by(|a, b| a.0.cmp(&b.0));
        Self(ids)
    }

    /// The index of attachment `id`, or None when it is none of the guards'.
    pub fn get(&self, id: &iceoryx2::waitset::WaitSetAttachmentId<IpcService>) -> Option<usize> {
        self.0
            .binary_search_by(|(x, _)| x.cmp(id))
            .ok()
            .map(|i| self.0[i].1)
    }
}

/// One iceoryx2 domain: a config with its own `global.prefix`.
#[derive(Debug, Clone)]
pub struct Domain {
    pub prefix: String,
    pub config: iceoryx2::config::Config,
}

impl Domain {
    /// Where the nodes of this prefix keep state that must outlive a node's restart (the
    /// edge's final global model): a folder per prefix under the system's temp dir, removed
    /// by the orchestrator at the start and the end of a run.
    pub fn state_dir(&self) -> std::path::PathBuf {
        std::env::temp_dir().join("invs-state").join(&self.prefix)
    }

    pub fn new(prefix: &str) -> Result<Self, TransportError> {
        let bad = |detail: String| TransportError::Prefix {
            prefix: prefix.to_string(),
            detail,
        };
        if prefix.is_empty()
            || !prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.')
        {
            return Err(bad("use 1-64 characters of [A-Za-z0-9_.-]".into()));
        }
        if prefix.len() > 64 {
            return Err(bad("longer than 64 characters".into()));
        }
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(|e| bad(format!("{e:?}")))?;
        Ok(Self {
            prefix: prefix.to_string(),
            config,
        })
    }

    /// A node of this domain. Signals (SIGINT/SIGTERM) end the node's WaitSets unless
    /// `handle_signals` is false (the orchestrator handles them itself).
    pub fn node(
        &self,
        name: &str,
        handle_signals: bool,
    ) -> Result<Node<IpcService>, TransportError> {
        let err = |e: Iox2Error| TransportError::Node {
            name: name.to_string(),
            source: e,
        };
        let node_name = NodeName::new(name).map_err(|e| err(e.into()))?;
        let mode = if handle_signals {
            SignalHandlingMode::HandleTerminationRequests
        } else {
            SignalHandlingMode::Disabled
        };
        NodeBuilder::new()
            .name(&node_name)
            .config(&self.config)
            .signal_handling_mode(mode)
            .create::<IpcService>()
            .map_err(|e| err(e.into()))
    }

    /// Nodes of this domain: `(name, pid, alive)`.
    pub fn list_nodes(&self) -> Result<Vec<(String, i32, bool)>, TransportError> {
        let mut out = Vec::new();
        Node::<IpcService>::list(&self.config, |state| {
            let (view, alive) = match &state {
                NodeState::Alive(v) => (Some(v.details().clone()), true),
                NodeState::Dead(v) => (Some(v.details().clone()), false),
                _ => (None, false),
            };
            if let Some(Some(d)) = view {
                out.push((d.name().to_string(), d.process_id().value(), alive));
            }
            CallbackProgression::Continue
        })
        .map_err(|e| TransportError::List(e.into()))?;
        Ok(out)
    }

    /// Removes the resources of dead nodes of this domain; returns how many were reclaimed.
    pub fn reclaim_stale(&self) -> Result<usize, TransportError> {
        let mut dead = Vec::new();
        Node::<IpcService>::list(&self.config, |state| {
            if let NodeState::Dead(v) = state {
                dead.push(v);
            }
            CallbackProgression::Continue
        })
        .map_err(|e| TransportError::List(e.into()))?;
        let mut n = 0;
        for v in dead {
            let name = v
                .details()
                .as_ref()
                .map(|d| d.name().to_string())
                .unwrap_or_default();
            match v.try_remove_stale_resources() {
                Ok(()) => {
                    tracing::info!(node = %name, "reclaimed stale iceoryx2 resources of a dead node");
                    n += 1;
                }
                Err(e) => tracing::warn!(node = %name, "cannot reclaim a dead node: {e:?}"),
            }
        }
        Ok(n)
    }

    /// Fails with [`TransportError::AlreadyRunning`] when a live node (other than this process)
    /// matches `pred` — e.g. any node for the orchestrator, the same node name for `node`.
    pub fn refuse_if_running(&self, pred: impl Fn(&str) -> bool) -> Result<(), TransportError> {
        let me = std::process::id() as i32;
        for (name, pid, alive) in self.list_nodes()? {
            if alive && pid != me && pred(&name) {
                return Err(TransportError::AlreadyRunning {
                    prefix: self.prefix.clone(),
                    node: name,
                    pid,
                });
            }
        }
        Ok(())
    }
}

fn service_name(name: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(name).map_err(|e| TransportError::Service {
        service: name.to_string(),
        source: e.into(),
    })
}

fn layout_verifier(hash: u64) -> AttributeVerifier {
    let key = AttributeKey::new(LAYOUT_ATTRIBUTE.as_bytes()).expect("static key is valid");
    let value =
        AttributeValue::new(layout_attribute_value(hash).as_bytes()).expect("16 hex digits");
    AttributeVerifier::new()
        .require(&key, &value)
        .expect("one attribute fits")
}

/// The `invs.layout` value the existing service was created with, for the error message.
fn existing_layout(
    domain_cfg: &iceoryx2::config::Config,
    name: &ServiceName,
    pattern: MessagingPattern,
) -> String {
    let key = AttributeKey::new(LAYOUT_ATTRIBUTE.as_bytes()).expect("static key is valid");
    match IpcService::details(name, domain_cfg, pattern) {
        Ok(Some(d)) => d
            .static_details
            .attributes()
            .key_value(&key, 0)
            .map(|v| v.to_string())
            .unwrap_or_else(|| "<none>".into()),
        _ => "<unknown>".into(),
    }
}

/// How a failed open tells a layout or type mismatch (matched on iceoryx2's typed variants).
trait OpenFailure: Into<Iox2Error> {
    const PATTERN: MessagingPattern;
    fn incompatible_attributes(&self) -> bool;
    fn incompatible_types(&self) -> bool;
}

impl OpenFailure for PublishSubscribeOpenOrCreateError {
    const PATTERN: MessagingPattern = MessagingPattern::PublishSubscribe;
    fn incompatible_attributes(&self) -> bool {
        *self == Self::PublishSubscribeOpenError(PublishSubscribeOpenError::IncompatibleAttributes)
    }
    fn incompatible_types(&self) -> bool {
        *self == Self::PublishSubscribeOpenError(PublishSubscribeOpenError::IncompatibleTypes)
    }
}

impl OpenFailure for RequestResponseOpenOrCreateError {
    const PATTERN: MessagingPattern = MessagingPattern::RequestResponse;
    fn incompatible_attributes(&self) -> bool {
        *self == Self::RequestResponseOpenError(RequestResponseOpenError::IncompatibleAttributes)
    }
    fn incompatible_types(&self) -> bool {
        *self
            == Self::RequestResponseOpenError(
                RequestResponseOpenError::IncompatibleRequestOrResponseType,
            )
    }
}

fn map_open_error<E: OpenFailure>(
    node: &Node<IpcService>,
    name: &str,
    sn: &ServiceName,
    e: E,
) -> TransportError {
    let service = name.to_string();
    if e.incompatible_attributes() {
        TransportError::LayoutMismatch {
            service,
            ours: layout_attribute_value(my_layout_hash()),
            theirs: existing_layout(node.config(), sn, E::PATTERN),
        }
    } else if e.incompatible_types() {
        TransportError::IncompatibleTypes {
            service,
            source: e.into(),
        }
    } else {
        TransportError::Service {
            service,
            source: e.into(),
        }
    }
}

static LAYOUT_OVERRIDE: std::sync::OnceLock<u64> = std::sync::OnceLock::new();

/// Fault injection for the layout-mismatch test: makes this process claim another layout hash
/// (service attribute and headers), as a peer built from a different invs-msgs would.
pub fn set_layout_override(hash: u64) {
    let _ = LAYOUT_OVERRIDE.set(hash);
}

fn layout_override() -> Option<u64> {
    LAYOUT_OVERRIDE.get().copied()
}

/// The layout hash this process stamps into headers.
pub fn my_layout_hash() -> u64 {
    layout_override().unwrap_or(LAYOUT_HASH)
}

/// Subscribers of the services every vehicle reads (the global model; the global map, which
/// EDFL vehicles read for their labels): every vehicle of live FL (at most
/// [`MAX_FL_VEHICLES`]; without FL no vehicle reads them), a restarted one before its dead
/// predecessor is reclaimed, the monitor and outside clients.
pub const MODEL_MAX_SUBSCRIBERS: usize = MAX_FL_VEHICLES + 3;
/// Clients of the upload service (one per vehicle of live FL, plus restarts).
pub const UPLOAD_MAX_CLIENTS: usize = MAX_FL_VEHICLES + 3;
/// Subscribers of a vehicle's training services: the vehicle and a restarted one (no monitor,
/// no clients: each holds a queue of [`TRAIN_QUEUE_FRAMES`] clouds of shared memory).
pub const TRAIN_SUBSCRIBERS: usize = 2;

/// A data service's QoS, the same on both sides (docs/messages.md).
#[derive(Debug, Clone, Copy)]
struct Qos {
    history: usize,
    subscribers: usize,
    /// The largest subscriber buffer the service allows.
    max_buffer: usize,
}

/// Per-frame data: no history, the newest 2 samples per subscriber.
const FRAME: Qos = Qos {
    history: 0,
    subscribers: MAX_SUBSCRIBERS,
    max_buffer: 2,
};
/// State that a (re)started reader needs at once (phase, FL status): history 1.
const LATEST: Qos = Qos {
    history: 1,
    ..FRAME
};
/// The global map: every vehicle reads it, EDFL vehicles with a deep queue.
const MAP: Qos = Qos {
    history: 1,
    subscribers: MODEL_MAX_SUBSCRIBERS,
    max_buffer: TRAIN_QUEUE_FRAMES,
};
/// The global model g: every vehicle reads it.
const MODEL: Qos = Qos {
    history: 1,
    subscribers: MODEL_MAX_SUBSCRIBERS,
    max_buffer: 2,
};
/// A vehicle's training services: its own deep queue.
const TRAIN: Qos = Qos {
    history: 0,
    subscribers: TRAIN_SUBSCRIBERS,
    max_buffer: TRAIN_QUEUE_FRAMES,
};

macro_rules! open_pubsub {
    ($node:expr, $name:expr, $payload:ty, $header:ty, $qos:expr) => {{
        let (name, qos): (&str, Qos) = ($name, $qos);
        let sn = service_name(name)?;
        $node
            .service_builder(&sn)
            .publish_subscribe::<$payload>()
            .user_header::<$header>()
            .max_publishers(MAX_PUBLISHERS)
            .max_subscribers(qos.subscribers)
            .max_nodes(MAX_NODES)
            .history_size(qos.history)
            .subscriber_max_buffer_size(qos.max_buffer)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create_with_attributes(&layout_verifier(my_layout_hash()))
            .map_err(|e| map_open_error($node, name, &sn, e))?
    }};
}

fn open_event(
    node: &Node<IpcService>,
    name: &str,
) -> Result<EventFactory<IpcService>, TransportError> {
    let sn = service_name(name)?;
    node.service_builder(&sn)
        .event()
        .max_notifiers(MAX_PUBLISHERS + 1)
        .max_listeners(MODEL_MAX_SUBSCRIBERS)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .map_err(|e| TransportError::Service {
            service: name.to_string(),
            source: e.into(),
        })
}

fn port_err(name: &str, e: impl Into<Iox2Error>) -> TransportError {
    TransportError::Port {
        service: name.to_string(),
        source: e.into(),
    }
}

// One loaned sample per publisher: every node sends a sample before it loans the next.
macro_rules! outlet {
    // A slice service, loans of up to `$max_len` elements first (PowerOfTwo grows them).
    ($node:expr, $name:expr, [$elem:ty], $header:ty, $qos:expr, $max_len:expr) => {
        outlet!(@ $node, $name, [$elem], $header, $qos, |b| b
            .initial_max_slice_len(($max_len).max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo))
    };
    ($node:expr, $name:expr, $payload:ty, $header:ty, $qos:expr) => {
        outlet!(@ $node, $name, $payload, $header, $qos, |b| b)
    };
    (@ $node:expr, $name:expr, $payload:ty, $header:ty, $qos:expr, |$pb:ident| $cfg:expr) => {{
        let name: String = $name;
        let data = open_pubsub!($node, &name, $payload, $header, $qos);
        let event = open_event($node, &name)?;
        let $pb = data.publisher_builder();
        let publisher = $cfg
            .max_loaned_samples(1)
            .create()
            .map_err(|e| port_err(&name, e))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| port_err(&name, e))?;
        Ok(Outlet {
            publisher,
            notifier,
            name,
            _data: data,
            _event: event,
        })
    }};
}

// `$buffer`: this subscriber's buffer (at most the service's `max_buffer`).
macro_rules! inlet {
    ($node:expr, $name:expr, $payload:ty, $header:ty, $qos:expr, $buffer:expr) => {{
        let name: String = $name;
        let data = open_pubsub!($node, &name, $payload, $header, $qos);
        let event = open_event($node, &name)?;
        let subscriber = data
            .subscriber_builder()
            .buffer_size($buffer)
            .create()
            .map_err(|e| port_err(&name, e))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(|e| port_err(&name, e))?;
        Ok(Inlet {
            subscriber,
            listener,
            name,
            _data: data,
            _event: event,
        })
    }};
}

pub type PointsOutlet = Outlet<[Point], FrameHeader>;
pub type PointsInlet = Inlet<[Point], FrameHeader>;
pub type ObjectsOutlet = Outlet<ObjectList, FrameHeader>;
pub type ObjectsInlet = Inlet<ObjectList, FrameHeader>;
pub type MapOutlet = Outlet<GlobalMap, MapHeader>;
pub type MapInlet = Inlet<GlobalMap, MapHeader>;
pub type TickOutlet = Outlet<FrameTick, FrameHeader>;
pub type TickInlet = Inlet<FrameTick, FrameHeader>;
pub type SeenOutlet = Outlet<SeenList, FrameHeader>;
pub type SeenInlet = Inlet<SeenList, FrameHeader>;
pub type TruthOutlet = Outlet<TruthList, FrameHeader>;
pub type TruthInlet = Inlet<TruthList, FrameHeader>;
pub type TeacherOutlet = Outlet<TeacherList, FrameHeader>;
pub type TeacherInlet = Inlet<TeacherList, FrameHeader>;
pub type PhaseOutlet = Outlet<PhaseMsg, FrameHeader>;
pub type PhaseInlet = Inlet<PhaseMsg, FrameHeader>;
pub type FlStatusOutlet = Outlet<FlStatus, FrameHeader>;
pub type FlStatusInlet = Inlet<FlStatus, FrameHeader>;
pub type ReplayClockOutlet = Outlet<ReplayClock, ()>;
pub type ReplayClockInlet = Inlet<ReplayClock, ()>;
pub type ModelOutlet = Outlet<[u8], ModelHeader>;
pub type ModelInlet = Inlet<[u8], ModelHeader>;
pub type UploadFactory = iceoryx2::service::port_factory::request_response::PortFactory<
    IpcService,
    [u8],
    UploadHeader,
    UploadAck,
    (),
>;
pub type UploadClient =
    iceoryx2::port::client::Client<IpcService, [u8], UploadHeader, UploadAck, ()>;
pub type UploadServer =
    iceoryx2::port::server::Server<IpcService, [u8], UploadHeader, UploadAck, ()>;
pub type UploadPending =
    iceoryx2::pending_response::PendingResponse<IpcService, [u8], UploadHeader, UploadAck, ()>;
/// An upload request a server holds until it answers.
pub type UploadActive =
    iceoryx2::active_request::ActiveRequest<IpcService, [u8], UploadHeader, UploadAck, ()>;

/// Vehicle k's cloud publisher, sized for `max_points` points per scan.
pub fn points_outlet(
    node: &Node<IpcService>,
    k: u32,
    max: usize,
) -> Result<PointsOutlet, TransportError> {
    outlet!(node, names::points(k), [Point], FrameHeader, FRAME, max)
}

pub fn points_inlet(node: &Node<IpcService>, k: u32) -> Result<PointsInlet, TransportError> {
    inlet!(node, names::points(k), [Point], FrameHeader, FRAME, 2)
}

pub fn objects_outlet(node: &Node<IpcService>, k: u32) -> Result<ObjectsOutlet, TransportError> {
    outlet!(node, names::objects(k), ObjectList, FrameHeader, FRAME)
}

pub fn objects_inlet(node: &Node<IpcService>, k: u32) -> Result<ObjectsInlet, TransportError> {
    inlet!(node, names::objects(k), ObjectList, FrameHeader, FRAME, 2)
}

/// What noise-model vehicle k could see, the world's side (instead of its cloud).
pub fn seen_outlet(node: &Node<IpcService>, k: u32) -> Result<SeenOutlet, TransportError> {
    outlet!(node, names::seen(k), SeenList, FrameHeader, FRAME)
}

pub fn seen_inlet(node: &Node<IpcService>, k: u32) -> Result<SeenInlet, TransportError> {
    inlet!(node, names::seen(k), SeenList, FrameHeader, FRAME, 2)
}

/// Opens vehicle k's object-list service claiming another message layout, as a peer built
/// from other sources would (the chaos soak's rogue publisher): the open must be refused with
/// [`TransportError::LayoutMismatch`]; `Ok` means it was not.
pub fn open_objects_claiming_layout(
    node: &Node<IpcService>,
    k: u32,
    layout_hash: u64,
) -> Result<(), TransportError> {
    let name = names::objects(k);
    let sn = service_name(&name)?;
    node.service_builder(&sn)
        .publish_subscribe::<ObjectList>()
        .user_header::<FrameHeader>()
        .open_or_create_with_attributes(&layout_verifier(layout_hash))
        .map(drop)
        .map_err(|e| map_open_error(node, &name, &sn, e))
}

pub fn map_outlet(node: &Node<IpcService>) -> Result<MapOutlet, TransportError> {
    outlet!(node, names::GLOBAL_MAP.into(), GlobalMap, MapHeader, MAP)
}

/// The global map with the usual 2-sample buffer (monitor, clients).
pub fn map_inlet(node: &Node<IpcService>) -> Result<MapInlet, TransportError> {
    inlet!(node, names::GLOBAL_MAP.into(), GlobalMap, MapHeader, MAP, 2)
}

/// An EDFL vehicle's global map: a queue of [`TRAIN_QUEUE_FRAMES`], so the map of every
/// training frame reaches its labeller even while the detector is busy.
pub fn map_label_inlet(node: &Node<IpcService>) -> Result<MapInlet, TransportError> {
    let n = TRAIN_QUEUE_FRAMES;
    inlet!(node, names::GLOBAL_MAP.into(), GlobalMap, MapHeader, MAP, n)
}

pub fn tick_outlet(node: &Node<IpcService>) -> Result<TickOutlet, TransportError> {
    outlet!(node, names::TICK.into(), FrameTick, FrameHeader, FRAME)
}

pub fn tick_inlet(node: &Node<IpcService>) -> Result<TickInlet, TransportError> {
    inlet!(node, names::TICK.into(), FrameTick, FrameHeader, FRAME, 2)
}

pub fn truth_outlet(node: &Node<IpcService>) -> Result<TruthOutlet, TransportError> {
    outlet!(node, names::TRUTH.into(), TruthList, FrameHeader, FRAME)
}

pub fn truth_inlet(node: &Node<IpcService>) -> Result<TruthInlet, TransportError> {
    inlet!(node, names::TRUTH.into(), TruthList, FrameHeader, FRAME, 2)
}

/// The world's per-vehicle teacher truth (perfect-FL labels; training frames only).
pub fn teacher_outlet(node: &Node<IpcService>, k: u32) -> Result<TeacherOutlet, TransportError> {
    outlet!(node, names::teacher(k), TeacherList, FrameHeader, TRAIN)
}

/// Vehicle k's teacher lists, queued like its training clouds.
pub fn teacher_inlet(node: &Node<IpcService>, k: u32) -> Result<TeacherInlet, TransportError> {
    let n = TRAIN_QUEUE_FRAMES;
    inlet!(node, names::teacher(k), TeacherList, FrameHeader, TRAIN, n)
}

/// Vehicle k's training clouds (a copy of its cloud on each training frame), for `max` points.
pub fn train_points_outlet(
    node: &Node<IpcService>,
    k: u32,
    max: usize,
) -> Result<PointsOutlet, TransportError> {
    outlet!(
        node,
        names::train_points(k),
        [Point],
        FrameHeader,
        TRAIN,
        max
    )
}

/// Vehicle k's training clouds, a queue of [`TRAIN_QUEUE_FRAMES`].
pub fn train_points_inlet(node: &Node<IpcService>, k: u32) -> Result<PointsInlet, TransportError> {
    let n = TRAIN_QUEUE_FRAMES;
    inlet!(node, names::train_points(k), [Point], FrameHeader, TRAIN, n)
}

pub fn phase_outlet(node: &Node<IpcService>) -> Result<PhaseOutlet, TransportError> {
    outlet!(node, names::PHASE.into(), PhaseMsg, FrameHeader, LATEST)
}

pub fn phase_inlet(node: &Node<IpcService>) -> Result<PhaseInlet, TransportError> {
    inlet!(node, names::PHASE.into(), PhaseMsg, FrameHeader, LATEST, 2)
}

/// A replay's clock steps (replayer → replayed node); history 1, so a step is never lost to a
/// subscriber that connects late.
pub fn replay_clock_outlet(node: &Node<IpcService>) -> Result<ReplayClockOutlet, TransportError> {
    outlet!(node, names::REPLAY_CLOCK.into(), ReplayClock, (), LATEST)
}

pub fn replay_clock_inlet(node: &Node<IpcService>) -> Result<ReplayClockInlet, TransportError> {
    inlet!(node, names::REPLAY_CLOCK.into(), ReplayClock, (), LATEST, 2)
}

/// The replayed node's answers: the last clock step it has handled.
pub fn replay_done_outlet(node: &Node<IpcService>) -> Result<ReplayClockOutlet, TransportError> {
    outlet!(node, names::REPLAY_DONE.into(), ReplayClock, (), LATEST)
}

pub fn replay_done_inlet(node: &Node<IpcService>) -> Result<ReplayClockInlet, TransportError> {
    inlet!(node, names::REPLAY_DONE.into(), ReplayClock, (), LATEST, 2)
}

pub fn fl_status_outlet(node: &Node<IpcService>) -> Result<FlStatusOutlet, TransportError> {
    outlet!(node, names::FL_STATUS.into(), FlStatus, FrameHeader, LATEST)
}

pub fn fl_status_inlet(node: &Node<IpcService>) -> Result<FlStatusInlet, TransportError> {
    inlet!(
        node,
        names::FL_STATUS.into(),
        FlStatus,
        FrameHeader,
        LATEST,
        2
    )
}

/// The edge's global-model broadcast, sized for `max_bytes` (the encoded model).
pub fn model_outlet(
    node: &Node<IpcService>,
    max_bytes: usize,
) -> Result<ModelOutlet, TransportError> {
    model_outlet_on(node, names::GLOBAL_MODEL, max_bytes)
}

/// Multi-edge runs: `[u8]` (an `INVM` update: the edge's g and its round's samples) +
/// ModelHeader, from the edge to its host's bridge, which puts it to the cloud.
pub const CLOUD_UPLOAD: &str = "invs/edge/cloud_upload";
/// Multi-edge runs: `[u8]` (the cloud's `INVM` global model) + ModelHeader, from the edge
/// host's bridge to the edge.
pub const CLOUD_MODEL: &str = "invs/edge/cloud_model";

/// A model-typed service of another name (`[u8]` + ModelHeader, the model's QoS): the edge's
/// exchange with the cloud ([`CLOUD_UPLOAD`], [`CLOUD_MODEL`]).
pub fn model_outlet_on(
    node: &Node<IpcService>,
    name: &str,
    max_bytes: usize,
) -> Result<ModelOutlet, TransportError> {
    outlet!(node, name.into(), [u8], ModelHeader, MODEL, max_bytes)
}

/// The subscriber of [`model_outlet_on`]'s service `name`.
pub fn model_inlet_on(node: &Node<IpcService>, name: &str) -> Result<ModelInlet, TransportError> {
    inlet!(node, name.into(), [u8], ModelHeader, MODEL, 2)
}

/// A vehicle's subscription to g; history 1, so a (re)started vehicle gets the latest g at once.
pub fn model_inlet(node: &Node<IpcService>) -> Result<ModelInlet, TransportError> {
    inlet!(
        node,
        names::GLOBAL_MODEL.into(),
        [u8],
        ModelHeader,
        MODEL,
        2
    )
}

fn upload_service(node: &Node<IpcService>) -> Result<UploadFactory, TransportError> {
    let name = names::UPLOAD;
    let sn = service_name(name)?;
    node.service_builder(&sn)
        .request_response::<[u8], UploadAck>()
        .request_user_header::<UploadHeader>()
        .max_clients(UPLOAD_MAX_CLIENTS)
        .max_servers(MAX_PUBLISHERS)
        .max_nodes(MAX_NODES)
        .max_active_requests_per_client(1)
        .max_response_buffer_size(1)
        .enable_fire_and_forget_requests(false)
        .open_or_create_with_attributes(&layout_verifier(my_layout_hash()))
        .map_err(|e| map_open_error(node, name, &sn, e))
}

/// The edge's end of the upload service.
pub fn upload_server(
    node: &Node<IpcService>,
) -> Result<(UploadFactory, UploadServer), TransportError> {
    let svc = upload_service(node)?;
    let server = svc
        .server_builder()
        .create()
        .map_err(|e| port_err(names::UPLOAD, e))?;
    Ok((svc, server))
}

/// A vehicle's end of the upload service, sized for `max_bytes` per upload.
pub fn upload_client(
    node: &Node<IpcService>,
    max_bytes: usize,
) -> Result<(UploadFactory, UploadClient), TransportError> {
    let svc = upload_service(node)?;
    let client = svc
        .client_builder()
        .initial_max_slice_len(max_bytes.max(1))
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| port_err(names::UPLOAD, e))?;
    Ok((svc, client))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unique_prefix(tag: &str) -> String {
        format!(
            "invs_ut_{tag}_{}_{}_",
            std::process::id(),
            invs_msgs::mono_now_ns() % 1_000_000
        )
    }

    #[test]
    fn prefix_is_validated() {
        assert!(Domain::new("ok_prefix_").is_ok());
        let e = Domain::new("bad/prefix").unwrap_err().to_string();
        assert!(e.contains("bad/prefix"), "{e}");
        assert!(Domain::new("").is_err());
    }

    #[test]
    fn points_round_trip_through_shared_memory() {
        let d = Domain::new(&unique_prefix("pts")).unwrap();
        let node = d.node("ut_points", false).unwrap();
        let out = points_outlet(&node, 0, 1000).unwrap();
        let inp = points_inlet(&node, 0).unwrap();
        for frame in [3, 4] {
            // 600 points written in order; the rest of the 1000-point loan is zero-filled.
            let (mut s, n) = out
                .loan_slice_with(1000, |w| {
                    for i in 0..2000 {
                        if !w.push(Point::new(i as f32, 0.0, 0.0, 1.0)) || i == 599 {
                            break;
                        }
                    }
                    w.len()
                })
                .unwrap();
            assert_eq!(n, 600);
            *s.user_header_mut() = FrameHeader {
                count: n as u32,
                ..FrameHeader::new(7, frame, 11)
            };
            assert_eq!(s.send(), Ok(1));
        }
        let got = inp.receive_newest().unwrap();
        assert_eq!(got.older, 1, "frame 3 was stale");
        let r = got.sample.expect("the newest sample");
        assert_eq!(r.user_header().frame, 4);
        assert_eq!(r.user_header().layout_hash, LAYOUT_HASH);
        assert_eq!(r.payload().len(), 1000);
        assert_eq!(r.payload()[599].x_m, 599.0);
        assert_eq!(r.payload()[999], Point::default());
        drop(r);
        assert!(inp.receive_newest().unwrap().sample.is_none());
    }

    #[test]
    fn zeroed_loans_and_the_accept_check() {
        let d = Domain::new(&unique_prefix("acc")).unwrap();
        let node = d.node("ut_accept", false).unwrap();
        let out = objects_outlet(&node, 0).unwrap();
        let inp = objects_inlet(&node, 0).unwrap();
        for (run, layout) in [(5, LAYOUT_HASH), (6, LAYOUT_HASH), (5, LAYOUT_HASH ^ 1)] {
            let mut s = out.loan_zeroed().unwrap();
            assert_eq!(s.payload().count, 0);
            assert_eq!(s.payload().objects[255].score, 0.0);
            s.payload_mut().count = 1;
            *s.user_header_mut() = FrameHeader {
                layout_hash: layout,
                ..FrameHeader::new(run, 1, 0)
            };
            s.send().unwrap();
            // The 2-sample buffer keeps the newest; read after each send.
            let mut seen = Vec::new();
            let n = inp
                .for_each_accepted(&Accept::run(5), |s| seen.push(s.user_header().run_id))
                .unwrap();
            assert_eq!(n, seen.len());
            assert_eq!(
                seen,
                if run == 5 && layout == LAYOUT_HASH {
                    vec![5]
                } else {
                    vec![]
                }
            );
        }
        let mut any = Accept::any_run();
        let h = |run| FrameHeader::new(run, 0, 0);
        assert!(any.admits(&h(9)) && any.admits(&h(10)));
        assert!(any.admits_adopting(&h(9)), "adopts run 9");
        assert!(!any.admits_adopting(&h(10)));
        assert_eq!(any.run_id, 9);
        let foreign = FrameHeader {
            layout_hash: LAYOUT_HASH ^ 1,
            ..h(9)
        };
        assert!(!any.admits(&foreign));
    }

    #[test]
    fn a_peer_with_another_layout_is_refused() {
        let d = Domain::new(&unique_prefix("lay")).unwrap();
        let node = d.node("ut_layout", false).unwrap();
        let _ours = objects_outlet(&node, 0).unwrap();
        // Open the same service claiming another layout, as a differently built peer would.
        let sn = service_name(&names::objects(0)).unwrap();
        let e = node
            .service_builder(&sn)
            .publish_subscribe::<ObjectList>()
            .user_header::<FrameHeader>()
            .open_or_create_with_attributes(&layout_verifier(LAYOUT_HASH ^ 1))
            .unwrap_err();
        let mapped = map_open_error(&node, &names::objects(0), &sn, e);
        let msg = mapped.to_string();
        assert!(
            matches!(mapped, TransportError::LayoutMismatch { .. }),
            "{msg}"
        );
        assert!(msg.contains(&layout_attribute_value(LAYOUT_HASH)), "{msg}");
    }

    #[test]
    fn model_broadcast_history_and_upload_round_trip() {
        let d = Domain::new(&unique_prefix("fl")).unwrap();
        let node = d.node("ut_fl", false).unwrap();
        let out = model_outlet(&node, 4096).unwrap();
        let bytes: Vec<u8> = (0..3000u32).map(|i| (i % 251) as u8).collect();
        let h = ModelHeader {
            version: 3,
            ..Default::default()
        };
        out.send_slice(&bytes, h).unwrap();
        // A subscriber that comes later (a restarted vehicle) still gets the latest g.
        let late = model_inlet(&node).unwrap();
        assert!(!late.has_samples());
        out.offer_history();
        assert!(late.has_samples());
        let r = late
            .receive_newest()
            .unwrap()
            .sample
            .expect("history delivers g");
        assert_eq!(r.user_header().version, 3);
        assert_eq!(r.payload(), &bytes[..]);

        let (_s, server) = upload_server(&node).unwrap();
        let (_c, client) = upload_client(&node, 2048).unwrap();
        let mut req = client.loan_slice_uninit(2000).unwrap();
        req.user_header_mut().vehicle_id = 1;
        let pending = req.write_from_fn(|i| i as u8).send().unwrap();
        let active = server.receive().unwrap().expect("request arrives");
        assert_eq!(active.payload().len(), 2000);
        assert_eq!(active.user_header().vehicle_id, 1);
        active
            .send_copy(UploadAck {
                round: 0,
                accepted: 1,
                reject_code: 0,
                update_norm: 0.5,
            })
            .unwrap();
        let ack = pending.receive().unwrap().expect("ack arrives");
        assert_eq!(ack.payload().accepted, 1);
    }

    /// The shared services are sized for the largest FL fleet (K = MAX_FL_VEHICLES): every vehicle
    /// reads g and the global map from its own node, with the edge publishing, the monitor
    /// and a restarted vehicle (its dead predecessor not yet reclaimed) subscribed too.
    #[test]
    fn shared_services_take_the_largest_fleet_with_a_restart_and_the_monitor() {
        let d = Domain::new(&unique_prefix("fleet")).unwrap();
        let edge = d.node("ut_edge", false).unwrap();
        let _map_out = map_outlet(&edge).unwrap();
        let _model_out = model_outlet(&edge, 1024).unwrap();
        let (_s, _server) = upload_server(&edge).unwrap();
        // K vehicles, one restarted vehicle, the monitor (maps only).
        let mut held = Vec::new();
        for v in 0..=MAX_FL_VEHICLES {
            let node = d.node(&format!("ut_vehicle_{v}"), false).unwrap();
            let map = map_label_inlet(&node).unwrap_or_else(|e| panic!("vehicle {v}: map: {e}"));
            let model = model_inlet(&node).unwrap_or_else(|e| panic!("vehicle {v}: g: {e}"));
            let up = upload_client(&node, 1024).unwrap_or_else(|e| panic!("vehicle {v}: {e}"));
            held.push((node, map, model, up));
        }
        let monitor = d.node("ut_monitor", false).unwrap();
        let _m = map_inlet(&monitor).expect("the monitor's map subscription");
    }

    #[test]
    fn nodes_are_listed_and_a_second_runtime_is_refused() {
        let d = Domain::new(&unique_prefix("run")).unwrap();
        let _node = d.node("ut_first", false).unwrap();
        let nodes = d.list_nodes().unwrap();
        assert!(nodes.iter().any(|(n, _, alive)| n == "ut_first" && *alive));
        // Our own node never counts as "another runtime".
        d.refuse_if_running(|_| true).unwrap();
        assert_eq!(d.reclaim_stale().unwrap(), 0);
    }
}
