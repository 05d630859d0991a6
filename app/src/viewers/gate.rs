//! The front door of the Foxglove server: a TCP relay on the address the user asked
//! for, in front of the `foxglove` crate's server on an ephemeral loopback port.
//!
//! It reads each connection's HTTP upgrade request, checks the token ([`Access`]),
//! and relays bytes both ways unchanged. Towards the client, what the server sends
//! is read at once into a queue bounded in bytes and written from there: a client
//! that stops reading lets that queue grow, and when it passes its bound the client
//! is dropped and counted. The server's own per-client queue (counted in messages,
//! dropping the oldest) therefore never fills, and nothing in jointplan waits for a
//! slow viewer.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use super::access::{read_head, tune, Acceptor, Access};

/// What the gate counts.
#[derive(Debug, Default)]
pub struct GateStats {
    /// Connections relayed to the server.
    pub clients: AtomicU64,
    /// Clients dropped because they fell behind by more than the bound.
    pub dropped: AtomicU64,
    /// Bytes relayed to clients.
    pub bytes_out: AtomicU64,
}

/// A running gate; stops accepting when dropped.
#[derive(Debug)]
pub struct Gate {
    acceptor: Acceptor,
    /// Counters.
    pub stats: Arc<GateStats>,
}

impl Gate {
    /// Listens on `addr` and relays to `upstream`, each client's queue bounded by
    /// `bound` bytes.
    pub fn start(
        addr: SocketAddr,
        upstream: SocketAddr,
        access: Access,
        bound: usize,
    ) -> anyhow::Result<Self> {
        let stats = Arc::new(GateStats::default());
        let counters = Arc::clone(&stats);
        let acceptor = Acceptor::start(addr, "--foxglove", move |client, stop| {
            let (access, stats, stop) = (access.clone(), Arc::clone(&counters), Arc::clone(stop));
            let _ = std::thread::Builder::new()
                .name("foxglove-client".into())
                .spawn(move || relay(client, upstream, &access, bound, &stats, &stop));
        })?;
        Ok(Self { acceptor, stats })
    }

    /// The address it listens on.
    pub fn addr(&self) -> SocketAddr {
        self.acceptor.addr()
    }
}

#[derive(Default)]
struct Pending {
    chunks: VecDeque<Vec<u8>>,
    bytes: usize,
    /// The server side ended (or the client was dropped): nothing more comes.
    done: bool,
}

fn relay(
    mut client: TcpStream,
    upstream: SocketAddr,
    access: &Access,
    bound: usize,
    stats: &GateStats,
    stop: &AtomicBool,
) {
    let Ok((head, request)) = read_head(&mut client) else {
        let _ = client.write_all(b"HTTP/1.1 400 Bad Request\r\nConnection: close\r\n\r\n");
        return;
    };
    if !access.allows(&request) {
        let _ = client.write_all(
            b"HTTP/1.1 401 Unauthorized\r\nWWW-Authenticate: Bearer\r\nContent-Length: 0\r\n\
              Connection: close\r\n\r\n",
        );
        return;
    }
    let Ok(mut server) = TcpStream::connect(upstream) else {
        let _ = client.write_all(b"HTTP/1.1 503 Service Unavailable\r\nConnection: close\r\n\r\n");
        return;
    };
    let _ = server.set_nodelay(true);
    tune(&client);
    if server.write_all(&head).is_err() {
        return;
    }
    stats.clients.fetch_add(1, Ordering::Relaxed);
    let (Ok(mut client_in), Ok(client_kill), Ok(mut server_out), Ok(mut server_in)) = (
        client.try_clone(),
        client.try_clone(),
        server.try_clone(),
        server.try_clone(),
    ) else {
        return;
    };
    // Client to server: relayed as it comes (what a viewer sends is small).
    let up = std::thread::spawn(move || {
        let _ = std::io::copy(&mut client_in, &mut server_out);
        let _ = server_out.shutdown(Shutdown::Write);
    });
    // Server to client: read at once into the bounded queue ...
    let pending = Arc::new((Mutex::new(Pending::default()), Condvar::new()));
    let dropped = Arc::new(AtomicBool::new(false));
    let reader = {
        let (pending, dropped) = (Arc::clone(&pending), Arc::clone(&dropped));
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 64 << 10];
            loop {
                let n = match server_in.read(&mut buf) {
                    Ok(0) | Err(_) => 0,
                    Ok(n) => n,
                };
                let (lock, ready) = &*pending;
                let mut p = lock.lock().unwrap_or_else(|e| e.into_inner());
                if n == 0 || p.done {
                    p.done = true;
                    ready.notify_all();
                    break;
                }
                if p.bytes + n > bound {
                    dropped.store(true, Ordering::Relaxed);
                    p.done = true;
                    p.chunks.clear();
                    ready.notify_all();
                    // The writer may be blocked on the client: this ends its write.
                    let _ = client_kill.shutdown(Shutdown::Both);
                    break;
                }
                p.bytes += n;
                p.chunks.push_back(buf[..n].to_vec());
                ready.notify_all();
            }
            let _ = server_in.shutdown(Shutdown::Both);
        })
    };
    // ... and written from there.
    let (lock, ready) = &*pending;
    loop {
        let chunk = {
            let mut p = lock.lock().unwrap_or_else(|e| e.into_inner());
            loop {
                if let Some(c) = p.chunks.pop_front() {
                    p.bytes -= c.len();
                    break Some(c);
                }
                if p.done || stop.load(Ordering::Relaxed) {
                    break None;
                }
                p = ready
                    .wait_timeout(p, Duration::from_millis(200))
                    .map(|(g, _)| g)
                    .unwrap_or_else(|e| e.into_inner().0);
            }
        };
        let Some(chunk) = chunk else { break };
        if client.write_all(&chunk).is_err() {
            break;
        }
        stats
            .bytes_out
            .fetch_add(chunk.len() as u64, Ordering::Relaxed);
    }
    if dropped.load(Ordering::Relaxed) {
        stats.dropped.fetch_add(1, Ordering::Relaxed);
    }
    {
        let mut p = lock.lock().unwrap_or_else(|e| e.into_inner());
        p.done = true;
    }
    let _ = client.shutdown(Shutdown::Both);
    let _ = server.shutdown(Shutdown::Both);
    let _ = reader.join();
    let _ = up.join();
}
