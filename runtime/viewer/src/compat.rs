//! The Foxglove WebSocket protocol under its first name. The `foxglove` crate's server
//! negotiates it as `foxglove.sdk.v1` (and `foxglove.sdk.v1.1`) only; `foxglove.sdk.v1` is the
//! protocol `foxglove.websocket.v1` renamed, and Lichtblick before its 2025-12 release,
//! clients built on `@foxglove/ws-protocol` and plain scripts still offer the old name alone.
//!
//! So the live view listens here, on the user's address: each connection's upgrade request
//! has an offered `foxglove.websocket.v1` renamed `foxglove.sdk.v1` (when it offers no
//! `foxglove.sdk.*`), the reply's chosen subprotocol renamed back, and from then on the bytes
//! go both ways unchanged to the crate's server on a loopback port. The relay holds one
//! buffer per direction: a client that reads slowly stops the relay's writes, the crate's
//! server then finds that client's queue full and drops its oldest messages — the only place
//! a slow client is paid for.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

pub(crate) const OLD_NAME: &str = "foxglove.websocket.v1";
pub(crate) const NEW_NAME: &str = "foxglove.sdk.v1";
/// Longest HTTP head (request or reply) relayed.
const MAX_HEAD: usize = 16 << 10;

/// The front: accepts clients on its address until dropped.
pub(crate) struct Front {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Front {
    /// Listens on `addr` and relays each client to `inner`.
    pub fn start(addr: SocketAddr, inner: SocketAddr) -> std::io::Result<Self> {
        let listener = TcpListener::bind(addr)?;
        let addr = listener.local_addr()?;
        // Polled, so a stop is noticed without a connection to wake `accept`.
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let s = Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("view-front".into())
            .spawn(move || accept_loop(&listener, inner, &s))?;
        Ok(Self {
            addr,
            stop,
            thread: Some(thread),
        })
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for Front {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn accept_loop(listener: &TcpListener, inner: SocketAddr, stop: &AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((client, peer)) => {
                let r = std::thread::Builder::new()
                    .name("view-relay".into())
                    .spawn(move || {
                        if let Err(e) = relay(client, inner) {
                            tracing::info!(%peer, "live view client: {e}");
                        }
                    });
                if let Err(e) = r {
                    tracing::warn!("cannot relay a live view client: {e}");
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!("live view accept: {e}");
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }
}

/// Reads an HTTP head (through the blank line); the bytes after it come back too.
fn read_head(s: &mut TcpStream) -> std::io::Result<(Vec<u8>, Vec<u8>)> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let rest = buf.split_off(end + 4);
            return Ok((buf, rest));
        }
        if buf.len() > MAX_HEAD {
            return Err(std::io::Error::other("HTTP head too long"));
        }
        let n = s.read(&mut chunk)?;
        if n == 0 {
            return Err(std::io::Error::other("closed before the HTTP head ended"));
        }
        buf.extend_from_slice(&chunk[..n]);
    }
}

/// The head with each `Sec-WebSocket-Protocol` header's `from` token replaced by `to`
/// (`only_if_absent`: unless a token starting with it is already offered); whether it did.
pub(crate) fn rename_subprotocol(
    head: &str,
    from: &str,
    to: &str,
    only_if_absent: Option<&str>,
) -> (String, bool) {
    let mut renamed = false;
    let lines: Vec<String> = head
        .split("\r\n")
        .map(|line| {
            let Some((name, value)) = line.split_once(':') else {
                return line.to_string();
            };
            if !name.trim().eq_ignore_ascii_case("sec-websocket-protocol") {
                return line.to_string();
            }
            let tokens: Vec<&str> = value.split(',').map(str::trim).collect();
            if only_if_absent.is_some_and(|p| tokens.iter().any(|t| t.starts_with(p)))
                || !tokens.contains(&from)
            {
                return line.to_string();
            }
            renamed = true;
            let tokens: Vec<&str> = tokens
                .into_iter()
                .map(|t| if t == from { to } else { t })
                .collect();
            format!("{name}: {}", tokens.join(", "))
        })
        .collect();
    (lines.join("\r\n"), renamed)
}

fn relay(mut client: TcpStream, inner: SocketAddr) -> std::io::Result<()> {
    client.set_nonblocking(false)?;
    client.set_nodelay(true)?;
    let mut server = TcpStream::connect(inner)?;
    server.set_nodelay(true)?;
    let (head, rest) = read_head(&mut client)?;
    let head = String::from_utf8_lossy(&head);
    let (head, renamed) = rename_subprotocol(&head, OLD_NAME, NEW_NAME, Some("foxglove.sdk."));
    server.write_all(head.as_bytes())?;
    server.write_all(&rest)?;
    let (reply, rest) = read_head(&mut server)?;
    let reply = String::from_utf8_lossy(&reply);
    let reply = if renamed {
        rename_subprotocol(&reply, NEW_NAME, OLD_NAME, None).0
    } else {
        reply.into_owned()
    };
    client.write_all(reply.as_bytes())?;
    client.write_all(&rest)?;
    // Client → server (subscriptions) on a thread of its own; server → client here.
    let (mut c_in, mut s_out) = (client.try_clone()?, server.try_clone()?);
    let up = std::thread::Builder::new()
        .name("view-relay-up".into())
        .spawn(move || {
            let _ = std::io::copy(&mut c_in, &mut s_out);
            let _ = s_out.shutdown(Shutdown::Both);
            let _ = c_in.shutdown(Shutdown::Both);
        })?;
    let r = std::io::copy(&mut server, &mut client);
    let _ = client.shutdown(Shutdown::Both);
    let _ = server.shutdown(Shutdown::Both);
    let _ = up.join();
    r.map(drop)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_old_name_is_offered_as_the_new_and_answered_as_the_old() {
        let req =
            "GET / HTTP/1.1\r\nHost: x\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n";
        let (r, renamed) = rename_subprotocol(req, OLD_NAME, NEW_NAME, Some("foxglove.sdk."));
        assert!(renamed);
        assert!(
            r.contains("Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n"),
            "{r}"
        );
        assert!(r.ends_with("\r\n\r\n") && r.starts_with("GET / HTTP/1.1\r\nHost: x\r\n"));
        let reply =
            "HTTP/1.1 101 Switching Protocols\r\nsec-websocket-protocol: foxglove.sdk.v1\r\n\r\n";
        let (r, _) = rename_subprotocol(reply, NEW_NAME, OLD_NAME, None);
        assert!(
            r.contains("sec-websocket-protocol: foxglove.websocket.v1\r\n"),
            "{r}"
        );
    }

    #[test]
    fn a_client_offering_the_new_name_is_left_alone() {
        for offer in [
            "foxglove.sdk.v1",
            "foxglove.websocket.v1, foxglove.sdk.v1.1",
            "other",
        ] {
            let req = format!("GET / HTTP/1.1\r\nsec-websocket-protocol: {offer}\r\n\r\n");
            let (r, renamed) = rename_subprotocol(&req, OLD_NAME, NEW_NAME, Some("foxglove.sdk."));
            assert!(!renamed, "{offer}");
            assert_eq!(r, req);
        }
    }
}
