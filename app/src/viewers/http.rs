//! The live plan page over HTTP: `GET /` the page, `GET /plan.json` the snapshot,
//! `GET /events` the server-sent event stream (first the snapshot, then revisions
//! in `seq` order; a reconnecting client's `Last-Event-ID` gets what it missed).
//!
//! One thread accepts, one thread serves each connection (at most
//! [`MAX_CONNECTIONS`]); a stream's thread writes what its [`Stream`] queue holds
//! and nothing else, so the run only ever appends to queues and never waits on a
//! socket. Writes time out: a client that stops reading is dropped either by its
//! queue's bound or by the timeout, whichever comes first.

use std::io::Write;
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

use super::access::{read_head, tune, Acceptor, Access, Request};
use super::hub::{Hub, Next};

/// The page: one file, no remote resources.
pub const PAGE: &str = include_str!("page.html");

/// Connections served at once; more get 503.
pub const MAX_CONNECTIONS: usize = 256;
/// A write that blocks this long ends its connection.
const WRITE_TIMEOUT: Duration = Duration::from_secs(10);
/// A quiet stream sends a comment this often, so proxies keep it open.
const KEEPALIVE: Duration = Duration::from_secs(15);

/// What the HTTP server counts.
#[derive(Debug, Default)]
pub struct HttpStats {
    /// Requests read.
    pub requests: AtomicU64,
    /// Requests turned away because too many connections were open.
    pub busy: AtomicU64,
    /// Streams ended because a write timed out (the client stopped reading).
    pub write_timeouts: AtomicU64,
    /// Streams the client closed.
    pub closed: AtomicU64,
}

/// A running HTTP server; stops when dropped.
#[derive(Debug)]
pub struct HttpServer {
    acceptor: Acceptor,
    /// Counters.
    pub stats: Arc<HttpStats>,
}

impl HttpServer {
    /// Binds `addr` and serves `hub`, requests checked by `access`.
    pub fn start(addr: SocketAddr, hub: Arc<Hub>, access: Access) -> anyhow::Result<Self> {
        let stats = Arc::new(HttpStats::default());
        let open = Arc::new(AtomicUsize::new(0));
        let counters = Arc::clone(&stats);
        let acceptor = Acceptor::start(addr, "--http", move |stream, stop| {
            if open.load(Ordering::Relaxed) >= MAX_CONNECTIONS {
                counters.busy.fetch_add(1, Ordering::Relaxed);
                let _ = respond(stream, 503, "text/plain", b"busy\n", &[]);
                return;
            }
            open.fetch_add(1, Ordering::Relaxed);
            let (hub, access, stats, open2, stop) = (
                Arc::clone(&hub),
                access.clone(),
                Arc::clone(&counters),
                Arc::clone(&open),
                Arc::clone(stop),
            );
            let spawned = std::thread::Builder::new()
                .name("http".into())
                .spawn(move || {
                    serve(stream, &hub, &access, &stats, &stop);
                    open2.fetch_sub(1, Ordering::Relaxed);
                });
            if spawned.is_err() {
                open.fetch_sub(1, Ordering::Relaxed);
                counters.busy.fetch_add(1, Ordering::Relaxed);
            }
        })?;
        Ok(Self { acceptor, stats })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.acceptor.addr()
    }
}

fn respond(
    mut stream: TcpStream,
    status: u16,
    content_type: &str,
    body: &[u8],
    extra: &[(&str, &str)],
) -> std::io::Result<()> {
    let reason = match status {
        200 => "OK",
        400 => "Bad Request",
        401 => "Unauthorized",
        404 => "Not Found",
        405 => "Method Not Allowed",
        503 => "Service Unavailable",
        _ => "",
    };
    let _ = stream.set_write_timeout(Some(WRITE_TIMEOUT));
    let mut head = format!(
        "HTTP/1.1 {status} {reason}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\n\
         Cache-Control: no-store\r\nConnection: close\r\n",
        body.len()
    );
    for (k, v) in extra {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    stream.write_all(head.as_bytes())?;
    stream.write_all(body)?;
    stream.flush()
}

/// The page's policy: its own inline script and style, nothing from elsewhere.
const PAGE_POLICY: &str = "default-src 'self'; script-src 'unsafe-inline'; \
                           style-src 'unsafe-inline'; img-src 'self' data:";

fn serve(mut stream: TcpStream, hub: &Hub, access: &Access, stats: &HttpStats, stop: &AtomicBool) {
    let request = match read_head(&mut stream) {
        Ok((_, r)) => r,
        Err(why) => {
            let _ = respond(
                stream,
                400,
                "text/plain",
                format!("{why}\n").as_bytes(),
                &[],
            );
            return;
        }
    };
    stats.requests.fetch_add(1, Ordering::Relaxed);
    if request.method != "GET" {
        let _ = respond(
            stream,
            405,
            "text/plain",
            b"only GET\n",
            &[("Allow", "GET")],
        );
        return;
    }
    if !access.allows(&request) {
        let _ = respond(
            stream,
            401,
            "text/plain",
            b"a token is required: ?token=TOKEN or Authorization: Bearer TOKEN\n",
            &[("WWW-Authenticate", "Bearer")],
        );
        return;
    }
    let _ = match request.path.as_str() {
        "/" | "/index.html" => respond(
            stream,
            200,
            "text/html; charset=utf-8",
            PAGE.as_bytes(),
            &[("Content-Security-Policy", PAGE_POLICY)],
        ),
        "/plan.json" => respond(
            stream,
            200,
            "application/json",
            hub.snapshot_json().as_bytes(),
            &[],
        ),
        "/events" => {
            events(stream, &request, hub, stats, stop);
            Ok(())
        }
        _ => respond(stream, 404, "text/plain", b"not found\n", &[]),
    };
}

fn events(
    mut stream: TcpStream,
    request: &Request,
    hub: &Hub,
    stats: &HttpStats,
    stop: &AtomicBool,
) {
    let last = request
        .header("last-event-id")
        .or_else(|| request.query("last_event_id"))
        .and_then(|v| v.trim().parse::<u64>().ok());
    let _ = stream.set_write_timeout(Some(WRITE_TIMEOUT));
    tune(&stream);
    let head = "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\n\
                Connection: keep-alive\r\nX-Accel-Buffering: no\r\n\r\nretry: 1000\n\n";
    if stream.write_all(head.as_bytes()).is_err() {
        return;
    }
    let queue = hub.subscribe(last);
    loop {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let frame = match queue.next(KEEPALIVE) {
            Ok(frame) => frame,
            Err(Next::Timeout) => Arc::from(": keepalive\n\n"),
            Err(Next::Dropped | Next::Closed) => break,
        };
        if let Err(e) = stream.write_all(frame.as_bytes()) {
            // Counted once: a client the hub dropped while this write was blocked is
            // already counted as slow.
            if !queue.was_dropped() {
                let counter = match e.kind() {
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => {
                        &stats.write_timeouts
                    }
                    _ => &stats.closed,
                };
                counter.fetch_add(1, Ordering::Relaxed);
            }
            break;
        }
    }
    hub.unsubscribe(&queue);
    let _ = stream.shutdown(std::net::Shutdown::Both);
}
