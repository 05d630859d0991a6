//! Who may connect: the bind rule (loopback, or a token), the token check every
//! request goes through, and the one HTTP request head both listeners read.

use std::io::Read;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::Context;

/// The largest request head read (request line and headers).
pub const MAX_HEAD: usize = 16 << 10;
/// How long a client may take to send its request head.
pub const HEAD_TIMEOUT: Duration = Duration::from_secs(5);

/// The kernel's send buffer of a viewer's socket. Set, rather than left to grow, so
/// that what a client that stops reading holds up is this plus its queue's bound,
/// not several megabytes more.
pub const SEND_BUFFER: usize = 64 << 10;

/// Gives a viewer's socket the send buffer [`SEND_BUFFER`] and no Nagle delay.
pub fn tune(stream: &TcpStream) {
    let _ = socket2::SockRef::from(stream).set_send_buffer_size(SEND_BUFFER);
    let _ = stream.set_nodelay(true);
}

/// A listening socket and the thread that accepts on it, until dropped. Each
/// connection is handed to `on_connection` (blocking mode) on the accepting thread,
/// with the flag that says the listener is stopping.
#[derive(Debug)]
pub struct Acceptor {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Acceptor {
    /// Binds `addr` (`flag` names the option in errors) and starts accepting.
    pub fn start(
        addr: SocketAddr,
        flag: &str,
        on_connection: impl Fn(TcpStream, &Arc<AtomicBool>) + Send + 'static,
    ) -> anyhow::Result<Self> {
        let listener =
            TcpListener::bind(addr).with_context(|| format!("cannot listen on {addr} ({flag})"))?;
        let addr = listener.local_addr()?;
        // Non-blocking, so the thread sees the stop flag within a poll.
        listener.set_nonblocking(true)?;
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name(format!("accept {flag}"))
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        match listener.accept() {
                            Ok((stream, _)) => {
                                let _ = stream.set_nonblocking(false);
                                on_connection(stream, &stop);
                            }
                            Err(_) => std::thread::sleep(Duration::from_millis(20)),
                        }
                    }
                })?
        };
        Ok(Self {
            addr,
            stop,
            thread: Some(thread),
        })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for Acceptor {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Refuses a listener on an address other than loopback unless a token guards it.
pub fn check_bind(what: &str, addr: SocketAddr, token: Option<&str>) -> anyhow::Result<()> {
    if !addr.ip().is_loopback() && token.is_none() {
        anyhow::bail!(
            "{what} on {addr} would be reachable from other machines: give --token TOKEN \
             (or --token-file FILE), or bind a loopback address such as 127.0.0.1"
        );
    }
    Ok(())
}

/// The token requests must carry, and the count of those that did not.
#[derive(Clone, Debug, Default)]
pub struct Access {
    token: Option<Arc<str>>,
    unauthorized: Arc<AtomicU64>,
}

impl Access {
    /// Requests need `token` (`None`: every request is let in).
    pub fn new(token: Option<&str>) -> Self {
        Self {
            token: token.map(Arc::from),
            unauthorized: Arc::default(),
        }
    }

    /// Whether the request carries the token, as `Authorization: Bearer TOKEN` or as
    /// the query parameter `token` (a browser's `EventSource` and WebSocket cannot
    /// set headers). Counts a refusal.
    pub fn allows(&self, request: &Request) -> bool {
        let Some(expected) = &self.token else {
            return true;
        };
        let bearer = request
            .header("authorization")
            .and_then(|h| h.strip_prefix("Bearer "))
            .map(str::trim);
        let given = bearer.or_else(|| request.query("token"));
        let ok = given.is_some_and(|g| same(g.as_bytes(), expected.as_bytes()));
        if !ok {
            self.unauthorized.fetch_add(1, Ordering::Relaxed);
        }
        ok
    }

    /// Requests refused for a missing or wrong token.
    pub fn unauthorized(&self) -> u64 {
        self.unauthorized.load(Ordering::Relaxed)
    }

    /// Whether a token is required.
    pub fn guarded(&self) -> bool {
        self.token.is_some()
    }
}

/// Compares in time independent of where the inputs differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A request head.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Request {
    /// `GET`, …
    pub method: String,
    /// The path, without the query.
    pub path: String,
    /// Query parameters, percent-decoded.
    pub query: Vec<(String, String)>,
    /// Headers, names in lower case.
    pub headers: Vec<(String, String)>,
}

impl Request {
    /// A header's value.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    /// A query parameter's value.
    pub fn query(&self, name: &str) -> Option<&str> {
        self.query
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
}

fn percent_decode(s: &str) -> String {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        let hex = |b: u8| (b as char).to_digit(16);
        match bytes[i] {
            b'%' if i + 2 < bytes.len() => match (hex(bytes[i + 1]), hex(bytes[i + 2])) {
                (Some(h), Some(l)) => {
                    out.push((h * 16 + l) as u8);
                    i += 3;
                    continue;
                }
                _ => out.push(b'%'),
            },
            b'+' => out.push(b' '),
            b => out.push(b),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Parses a request head (up to and including the blank line).
pub fn parse_head(head: &[u8]) -> Result<Request, &'static str> {
    let text = std::str::from_utf8(head).map_err(|_| "the request head is not UTF-8")?;
    let mut lines = text.split("\r\n");
    let first = lines.next().ok_or("empty request")?;
    let mut parts = first.split(' ');
    let (Some(method), Some(target), Some(version)) = (parts.next(), parts.next(), parts.next())
    else {
        return Err("malformed request line");
    };
    if !version.starts_with("HTTP/1.") || parts.next().is_some() {
        return Err("malformed request line");
    }
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let query = query
        .split('&')
        .filter(|p| !p.is_empty())
        .map(|p| {
            let (k, v) = p.split_once('=').unwrap_or((p, ""));
            (percent_decode(k), percent_decode(v))
        })
        .collect();
    let mut headers = Vec::new();
    for line in lines {
        if line.is_empty() {
            break;
        }
        let (k, v) = line.split_once(':').ok_or("malformed header")?;
        headers.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
    }
    Ok(Request {
        method: method.to_string(),
        path: path.to_string(),
        query,
        headers,
    })
}

/// Reads a request head from `stream`: the raw bytes (to forward them as they came)
/// and the parsed request. Bytes after the head, if any came, are part of the raw
/// bytes too.
pub fn read_head(stream: &mut TcpStream) -> Result<(Vec<u8>, Request), &'static str> {
    stream
        .set_read_timeout(Some(HEAD_TIMEOUT))
        .map_err(|_| "cannot set a read timeout")?;
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 2048];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let request = parse_head(&buf[..end + 4])?;
            stream
                .set_read_timeout(None)
                .map_err(|_| "cannot clear the read timeout")?;
            return Ok((buf, request));
        }
        if buf.len() > MAX_HEAD {
            return Err("request head too large");
        }
        match stream.read(&mut chunk) {
            Ok(0) => return Err("connection closed before the request was complete"),
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(_) => return Err("no complete request in time"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_request_with_query_and_headers() {
        let r = parse_head(
            b"GET /events?token=a%2Fb&x HTTP/1.1\r\nHost: h\r\nLast-Event-ID: 12\r\n\r\n",
        )
        .expect("parses");
        assert_eq!(r.method, "GET");
        assert_eq!(r.path, "/events");
        assert_eq!(r.query("token"), Some("a/b"));
        assert_eq!(r.query("x"), Some(""));
        assert_eq!(r.header("last-event-id"), Some("12"));
        assert!(parse_head(b"GET\r\n\r\n").is_err());
        assert!(parse_head(b"GET / SMTP\r\n\r\n").is_err());
        assert!(parse_head(b"GET / HTTP/1.1\r\nno colon\r\n\r\n").is_err());
        // A truncated escape is kept as it came.
        assert_eq!(
            parse_head(b"GET /?token=%4 HTTP/1.1\r\n\r\n")
                .unwrap()
                .query("token"),
            Some("%4")
        );
    }

    #[test]
    fn the_token_is_checked_and_refusals_counted() {
        let open = Access::new(None);
        let guarded = Access::new(Some("s3cret"));
        let get = |head: &str| parse_head(head.as_bytes()).expect("parses");
        let bare = get("GET /plan.json HTTP/1.1\r\n\r\n");
        assert!(open.allows(&bare));
        assert!(!guarded.allows(&bare));
        assert!(!guarded.allows(&get("GET /plan.json?token=s3cre HTTP/1.1\r\n\r\n")));
        assert!(guarded.allows(&get("GET /plan.json?token=s3cret HTTP/1.1\r\n\r\n")));
        assert!(guarded.allows(&get(
            "GET /plan.json HTTP/1.1\r\nAuthorization: Bearer s3cret\r\n\r\n"
        )));
        assert_eq!(guarded.unauthorized(), 2);
        assert_eq!(open.unauthorized(), 0);
    }

    #[test]
    fn only_loopback_binds_without_a_token() {
        let local: SocketAddr = "127.0.0.1:8080".parse().expect("addr");
        let any: SocketAddr = "0.0.0.0:8080".parse().expect("addr");
        assert!(check_bind("--http", local, None).is_ok());
        let err = check_bind("--http", any, None).expect_err("refused");
        assert!(err.to_string().contains("--token"), "{err}");
        assert!(check_bind("--http", any, Some("t")).is_ok());
    }
}
