//! invs-viewer: the live view of a running system for Foxglove and Lichtblick.
//!
//! An outside client of the run's services, as the recorder is (`invs-runtime view --prefix P`,
//! or the child process `invs-runtime --config FILE --view` starts): one more subscriber on
//! each vehicle's cloud and object list, the truth and the global map, serving the Foxglove
//! WebSocket protocol (the `foxglove` crate's server, subprotocol `foxglove.websocket.v1`) with
//! the recording's view channels — the same messages, made by the same functions
//! ([`invs_record::view::Views::encode`]). The crate's server negotiates the protocol as
//! `foxglove.sdk.v1`; clients offering its first name `foxglove.websocket.v1` (Lichtblick,
//! ws-protocol clients) are served too (`compat.rs`).
//!
//! Off the real-time path by construction:
//! - its own process, niced, so a viewer never shares a node's address space or locks;
//! - its subscribers hold the services' bounded buffers (2 samples; the global map's the
//!   deeper one every map subscriber has) with safe overflow: a publisher overwrites the
//!   oldest sample a slow subscriber left and never waits for it; the viewer takes only the
//!   newest sample of each service per wake-up;
//! - nothing is encoded for a channel no client subscribes to;
//! - each client's queue holds [`ViewerOptions::backlog`] messages; the server drops the
//!   oldest for a client that reads slowly (and disconnects one whose control queue fills),
//!   so a slow, absent or vanished viewer costs the viewer process memory at most, never a
//!   publisher a wait.

mod compat;
mod live;
mod ports;

use iceoryx2::prelude::*;
use invs_transport::{self as transport, Domain, TransportError, WaitSetContext};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Where the live view listens unless told otherwise (Foxglove's default).
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";
/// Messages a client's queue holds before the oldest are dropped: 256 is about 14 frames of
/// a 5-vehicle crossroad (18 messages a frame), ~33 MB of clouds at most per client.
pub const DEFAULT_BACKLOG: usize = 256;

/// What to serve, and where.
#[derive(Debug, Clone)]
pub struct ViewerOptions {
    pub addr: SocketAddr,
    /// Intelligent vehicles of the run (K): their clouds, transforms and local maps.
    pub vehicles: u32,
    /// Frames per second; the deadline of the latency figures is one period.
    pub rate_hz: f64,
    /// A client's queue, in messages (see [`DEFAULT_BACKLOG`]).
    pub backlog: usize,
}

impl ViewerOptions {
    pub fn new(addr: SocketAddr, vehicles: u32, rate_hz: f64) -> Self {
        Self {
            addr,
            vehicles,
            rate_hz,
            backlog: DEFAULT_BACKLOG,
        }
    }
}

/// What a live view did, for its last words.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Summary {
    /// Samples taken (the newest of a service at a wake-up).
    pub samples: u64,
    /// Samples passed over for a newer one of the same service.
    pub older_skipped: u64,
    /// Samples not encoded: no client subscribed to their channels.
    pub unwatched: u64,
    /// View messages handed to the server.
    pub messages: u64,
    /// Clients that connected.
    pub clients: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("cannot serve the live view on {addr}: {detail}")]
    Serve { addr: SocketAddr, detail: String },
    #[error("cannot make the live view's channel {topic}: {detail}")]
    Channel { topic: String, detail: String },
}

/// Serves the live view of `domain`'s run until SIGINT/SIGTERM or `stop`; `ready` gets the
/// address the server listens on (its port when `opts.addr`'s is 0) once the subscribers are
/// open and the server accepts clients.
pub fn serve(
    domain: &Domain,
    opts: &ViewerOptions,
    stop: &AtomicBool,
    ready: impl FnOnce(SocketAddr),
) -> Result<Summary, ViewerError> {
    let node = domain.node("viewer", true)?;
    let ports = ports::Ports::open(&node, opts.vehicles)?;
    let ws = transport::waitset(true)?;
    let _guards = ports
        .listeners()
        .into_iter()
        .map(|l| ws.attach_notification(l))
        .collect::<Result<Vec<_>, _>>()
        .or_ws("cannot attach a live-view listener")?;
    let mut live = live::Live::start(opts)?;
    ready(live.addr());
    tracing::info!(addr = %live.addr(), prefix = %domain.prefix, "live view serving");
    let mut sum = Summary::default();
    while !stop.load(Ordering::Relaxed) {
        let r = ws
            .wait_and_process_once_with_timeout(
                |_| CallbackProgression::Continue,
                Duration::from_millis(50),
            )
            .or_ws("live-view WaitSet failed");
        match r {
            Ok(r) if transport::should_stop(&r) => break,
            Ok(_) => {}
            Err(e) => {
                tracing::warn!("{e}");
                std::thread::sleep(Duration::from_millis(5));
            }
        }
        sum.older_skipped += ports.take_newest(|stream, log_ns, header, payload| {
            sum.samples += 1;
            match live.send(stream, log_ns, header, payload) {
                0 => sum.unwatched += 1,
                n => sum.messages += n as u64,
            }
        });
    }
    sum.clients = live.stop();
    Ok(sum)
}

/// Lowers this process's priority by `by` (nice), before it starts threads: they inherit it.
/// A raise the process may not make is only a lost preference, never an error.
pub fn lower_priority(by: i32) {
    if by <= 0 {
        return;
    }
    // SAFETY: plain system calls on this thread's own priority.
    unsafe {
        *libc::__errno_location() = 0;
        let own = libc::getpriority(libc::PRIO_PROCESS, 0);
        if *libc::__errno_location() == 0 {
            libc::setpriority(libc::PRIO_PROCESS, 0, (own + by).clamp(-20, 19));
        }
    }
}
