//! Live viewers: Foxglove over WebSocket and a plan page over HTTP, for `serve` and
//! for a paced `replay`.
//!
//! ```text
//!   run (worker 0) ── revision, progress ──► Hub ──► Stream (per page, ≤ N bytes) ──► GET /events
//!   input ─── accepted observation ──────►  │  └──► GET /plan.json (snapshot)
//!                                           └────► Foxglove channels ──► Gate (per client, ≤ N bytes) ──► ws://
//! ```
//!
//! The run only appends to bounded queues: a viewer that falls behind is dropped
//! (counted) and resyncs from a snapshot when it comes back; ingestion never waits
//! for it. Both listeners bind loopback unless a token guards them ([`access`]).

pub mod access;
pub mod foxglove;
pub mod gate;
pub mod http;
pub mod hub;
pub mod scene;

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

use std::time::{Duration, Instant};

use jointplan_dataflows::run::{LiveSink, SourceItem};
use jointplan_schemas::live::PresenceEvent;
use jointplan_schemas::{Observation, RejectCounts, Revision, TaskMap};

use access::{check_bind, Access};
use foxglove::FoxgloveViewer;
use http::HttpServer;
use hub::{Counts, Hub};

/// The default bound of each viewer's queue, bytes.
pub const DEFAULT_QUEUE_BYTES: usize = 4 << 20;

/// Which viewers to start.
#[derive(Clone, Debug)]
pub struct ViewerOptions {
    /// Serve the plan page here.
    pub http: Option<SocketAddr>,
    /// Serve Foxglove's WebSocket protocol here.
    pub foxglove: Option<SocketAddr>,
    /// Requests must carry this token (required for an address other than loopback).
    pub token: Option<String>,
    /// Each client's queue holds at most this many bytes; past it the client is
    /// dropped.
    pub queue_bytes: usize,
}

impl Default for ViewerOptions {
    fn default() -> Self {
        Self {
            http: None,
            foxglove: None,
            token: None,
            queue_bytes: DEFAULT_QUEUE_BYTES,
        }
    }
}

impl ViewerOptions {
    /// Whether any viewer is asked for.
    pub fn any(&self) -> bool {
        self.http.is_some() || self.foxglove.is_some()
    }

    /// Checks the bind rule for every listener asked for.
    pub fn check(&self) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.queue_bytes >= 1024,
            "--viewer-queue must be at least 1 KiB"
        );
        if let Some(a) = self.http {
            check_bind("--http", a, self.token.as_deref())?;
        }
        if let Some(a) = self.foxglove {
            check_bind("--foxglove", a, self.token.as_deref())?;
        }
        Ok(())
    }
}

/// The running viewers.
#[derive(Debug)]
pub struct Viewers {
    /// The state they are served from.
    pub hub: Arc<Hub>,
    access: Access,
    http: Option<HttpServer>,
    foxglove: Option<FoxgloveViewer>,
}

impl Viewers {
    /// Starts what `options` asks for.
    pub fn start(options: &ViewerOptions, task: Option<TaskMap>) -> anyhow::Result<Self> {
        options.check()?;
        let hub = Arc::new(Hub::new(options.queue_bytes, task));
        let access = Access::new(options.token.as_deref());
        let http = match options.http {
            Some(a) => Some(HttpServer::start(a, Arc::clone(&hub), access.clone())?),
            None => None,
        };
        let foxglove = match options.foxglove {
            Some(a) => Some(FoxgloveViewer::start(
                a,
                &hub,
                access.clone(),
                options.queue_bytes,
            )?),
            None => None,
        };
        Ok(Self {
            hub,
            access,
            http,
            foxglove,
        })
    }

    /// Where the page is served.
    pub fn http_addr(&self) -> Option<SocketAddr> {
        self.http.as_ref().map(HttpServer::addr)
    }

    /// Where Foxglove connects.
    pub fn foxglove_addr(&self) -> Option<SocketAddr> {
        self.foxglove.as_ref().map(FoxgloveViewer::addr)
    }

    /// The ids of the Foxglove server's plan channels.
    pub fn foxglove_channel_ids(&self) -> Vec<u64> {
        self.foxglove
            .as_ref()
            .map_or_else(Vec::new, FoxgloveViewer::channel_ids)
    }

    /// Lines saying where to look, for the start of a run.
    pub fn banner(&self) -> Vec<String> {
        let token = if self.access.guarded() {
            "?token=…"
        } else {
            ""
        };
        let mut lines = Vec::new();
        if let Some(a) = self.http_addr() {
            lines.push(format!("plan page: http://{a}/{token}"));
        }
        if let Some(a) = self.foxglove_addr() {
            lines.push(format!("Foxglove: ws://{a}/{token}"));
        }
        lines
    }

    /// One line of what the viewers saw, for the run summary.
    pub fn summary(&self) -> String {
        let s = &self.hub.stats;
        let mut parts = Vec::new();
        if let Some(h) = &self.http {
            parts.push(format!(
                "page: {} requests, {} streams ({} dropped as slow, {} closed by their client, \
                 {} resumed, {} resynced)",
                h.stats.requests.load(Ordering::Relaxed),
                s.streams.load(Ordering::Relaxed),
                s.dropped.load(Ordering::Relaxed) + h.stats.write_timeouts.load(Ordering::Relaxed),
                h.stats.closed.load(Ordering::Relaxed),
                s.resumed.load(Ordering::Relaxed),
                s.resynced.load(Ordering::Relaxed),
            ));
        }
        if let Some(f) = &self.foxglove {
            let g = f.stats();
            parts.push(format!(
                "Foxglove: {} clients ({} dropped as slow), {} bytes sent",
                g.clients.load(Ordering::Relaxed),
                g.dropped.load(Ordering::Relaxed),
                g.bytes_out.load(Ordering::Relaxed),
            ));
        }
        parts.push(format!(
            "{} refused without the token",
            self.access.unauthorized()
        ));
        format!("viewers: {}", parts.join("; "))
    }

    /// Slow clients dropped, over both kinds of viewer.
    pub fn dropped(&self) -> u64 {
        self.hub.stats.dropped.load(Ordering::Relaxed)
            + self
                .foxglove
                .as_ref()
                .map_or(0, |f| f.stats().dropped.load(Ordering::Relaxed))
    }

    /// Requests refused for the token.
    pub fn unauthorized(&self) -> u64 {
        self.access.unauthorized()
    }

    /// Revision `seq` of the plan.
    pub fn revision(&self, seq: u64, revision: &Revision) {
        self.hub.revision(seq, revision);
    }

    /// The output frontier moved.
    pub fn progress(&self, frontier_ns: i64, complete: bool) {
        self.hub.progress(frontier_ns, complete);
    }

    /// Input counts and presence, as of now.
    pub fn status(&self, counts: Counts, presence: &[PresenceEvent]) {
        self.hub.status(counts, presence);
    }

    /// An accepted observation.
    pub fn observation(&self, observation: &Observation) {
        self.hub.observation(observation);
    }

    /// The run is over: the page shows the run's own counts (the reader's and the
    /// pipeline's verdicts together).
    pub fn finish(&self, counts: &RejectCounts) {
        let presence = self.hub.with_view(|v| v.presence.clone());
        let mut total = Counts::default();
        total.add(counts);
        self.hub.status(total, &presence);
        self.hub.progress(0, true);
    }
}

/// Ends every page stream; the listeners stop as their fields drop.
impl Drop for Viewers {
    fn drop(&mut self) {
        self.hub.close();
    }
}

/// A file source watched by `viewers`: observations go to the scene as the replay
/// takes them, counts to the page every 250 ms; and the sink for
/// [`jointplan_dataflows::run::RunOptions::watch`]. Without viewers, the source as
/// it was and no sink.
pub fn watched<I>(
    source: I,
    viewers: Option<Arc<Viewers>>,
) -> (
    Box<dyn Iterator<Item = SourceItem> + Send>,
    Option<Arc<dyn LiveSink>>,
)
where
    I: Iterator<Item = SourceItem> + Send + 'static,
{
    let Some(viewers) = viewers else {
        return (Box::new(source), None);
    };
    let sink: Arc<dyn LiveSink> = Arc::new(ViewerSink::new(Arc::clone(&viewers)));
    let mut counts = Counts::default();
    let mut sent: Option<Instant> = None;
    let source = source.inspect(move |item| {
        match item {
            SourceItem::Observation(o) => {
                counts.read += 1;
                counts.accepted += 1;
                viewers.observation(o);
            }
            SourceItem::Rejected(_) => {
                counts.read += 1;
                counts.rejected += 1;
            }
            SourceItem::Frontier(_) | SourceItem::Idle => {}
        }
        if sent.is_none_or(|t| t.elapsed() >= Duration::from_millis(250)) {
            sent = Some(Instant::now());
            viewers.status(counts, &[]);
        }
    });
    (Box::new(source), Some(sink))
}

/// A [`LiveSink`] for a run that is not live (a paced replay): numbers the
/// revisions itself and hands them to the viewers.
#[derive(Debug)]
pub struct ViewerSink {
    viewers: Arc<Viewers>,
    seq: Mutex<u64>,
}

impl ViewerSink {
    /// A sink feeding `viewers`.
    pub fn new(viewers: Arc<Viewers>) -> Self {
        Self {
            viewers,
            seq: Mutex::new(0),
        }
    }
}

impl LiveSink for ViewerSink {
    fn revision(&self, revision: &Revision) {
        let mut seq = self.seq.lock().unwrap_or_else(|e| e.into_inner());
        *seq += 1;
        self.viewers.revision(*seq, revision);
    }

    fn progress(&self, frontier_ms: Option<u64>) {
        match frontier_ms {
            Some(ms) => self.viewers.progress(
                i64::try_from(ms.saturating_mul(1_000_000)).unwrap_or(i64::MAX),
                false,
            ),
            None => self.viewers.progress(0, true),
        }
    }
}
