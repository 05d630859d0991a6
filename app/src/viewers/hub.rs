//! The state every viewer is served from, and the bounded queue of each live stream.
//!
//! The run hands the hub every revision (numbered, as the plan channels number
//! them), every move of the frontier, the input counts and the fleet's presence.
//! The hub keeps the plan as served ([`View`]), a short history of recent revisions
//! (so that a client that reconnects with `Last-Event-ID` gets what it missed), and
//! one [`Stream`] per connected page.
//!
//! A stream is a queue of ready-made server-sent-event frames bounded in bytes. The
//! run never waits for a client: a push that would take a queue past its bound
//! drops that client instead (its connection is closed, it is counted, and a
//! browser's `EventSource` reconnects on its own and resyncs). Subscribing takes the
//! snapshot and registers the stream under one lock, so a new client sees every
//! revision after its snapshot exactly once.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::Duration;

use jointplan_schemas::live::{PresenceEvent, RevisionMessage};
use jointplan_schemas::{Coalition, LivePlan, Observation, RejectCounts, Revision, TaskMap};
use serde::Serialize;

/// Input counts as the page shows them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Counts {
    /// Records read.
    pub read: u64,
    /// Records accepted.
    pub accepted: u64,
    /// Records rejected.
    pub rejected: u64,
}

impl Counts {
    /// Adds a reader's or a robot's counts.
    pub fn add(&mut self, c: &RejectCounts) {
        self.read += c.read();
        self.accepted += c.accepted();
        self.rejected += c.rejected();
    }
}

/// The plan as served, with what the page shows beside it.
#[derive(Clone, Debug, Default, Serialize)]
pub struct View {
    /// The last revision applied (0: none yet).
    pub seq: u64,
    /// Nothing earlier than this (ns) will change.
    pub frontier_ns: i64,
    /// The run is over: the plan is final.
    pub complete: bool,
    /// The plan, every revision up to `seq` applied.
    pub plan: LivePlan,
    /// Joins and leaves so far.
    pub presence: Vec<PresenceEvent>,
    /// The input so far.
    pub counts: Counts,
    /// The task map, if the run has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub task: Option<TaskMap>,
}

/// Something that follows the hub's changes as they happen (the Foxglove server),
/// called with the hub locked, so it sees them in order and never between a
/// change and the view that includes it.
pub trait Follower: Send + Sync {
    /// A revision was applied; `view` includes it.
    fn revision(&self, view: &View, revision: &RevisionMessage);
    /// An observation was accepted.
    fn observation(&self, view: &View, observation: &Observation);
}

/// What the hub counts about its clients.
#[derive(Debug, Default)]
pub struct HubStats {
    /// Streams opened.
    pub streams: AtomicU64,
    /// Streams dropped because their queue went past its bound.
    pub dropped: AtomicU64,
    /// Reconnecting streams served from the recent history.
    pub resumed: AtomicU64,
    /// Reconnecting streams that had to start again from a snapshot.
    pub resynced: AtomicU64,
}

/// Why [`Stream::next`] returned without a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Next {
    /// Nothing came in the time given.
    Timeout,
    /// The client fell behind by more than its bound and is dropped.
    Dropped,
    /// The hub is closing.
    Closed,
}

#[derive(Debug, Default)]
struct Queue {
    frames: VecDeque<Arc<str>>,
    bytes: usize,
    dropped: bool,
    closed: bool,
}

/// One client's queue of server-sent-event frames, bounded in bytes.
#[derive(Debug)]
pub struct Stream {
    queue: Mutex<Queue>,
    ready: Condvar,
    bound: usize,
}

impl Stream {
    fn new(bound: usize) -> Self {
        Self {
            queue: Mutex::new(Queue::default()),
            ready: Condvar::new(),
            bound,
        }
    }

    fn lock(&self) -> MutexGuard<'_, Queue> {
        self.queue.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Queues a frame; `false` if the client is (now) dropped. A frame always goes
    /// into an empty queue, however large, so a snapshot bigger than the bound still
    /// reaches a client that keeps up.
    fn push(&self, frame: &Arc<str>) -> bool {
        let mut q = self.lock();
        if q.dropped || q.closed {
            return false;
        }
        if !q.frames.is_empty() && q.bytes + frame.len() > self.bound {
            q.dropped = true;
            q.frames.clear();
            q.bytes = 0;
            self.ready.notify_all();
            return false;
        }
        q.bytes += frame.len();
        q.frames.push_back(Arc::clone(frame));
        self.ready.notify_all();
        true
    }

    /// The next frame, waiting at most `timeout` for one.
    pub fn next(&self, timeout: Duration) -> Result<Arc<str>, Next> {
        let mut q = self.lock();
        loop {
            if q.dropped {
                return Err(Next::Dropped);
            }
            if let Some(frame) = q.frames.pop_front() {
                q.bytes -= frame.len();
                return Ok(frame);
            }
            if q.closed {
                return Err(Next::Closed);
            }
            let (guard, wait) = self
                .ready
                .wait_timeout(q, timeout)
                .unwrap_or_else(|e| e.into_inner());
            q = guard;
            if wait.timed_out() && q.frames.is_empty() && !q.dropped && !q.closed {
                return Err(Next::Timeout);
            }
        }
    }

    /// Bytes waiting.
    pub fn waiting(&self) -> usize {
        self.lock().bytes
    }

    fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    /// Whether the hub dropped this client for falling behind.
    pub fn was_dropped(&self) -> bool {
        self.lock().dropped
    }
}

/// How much recent history a reconnecting client can be served from.
const RECENT_FRAMES: usize = 4096;
const RECENT_BYTES: usize = 16 << 20;

struct Inner {
    view: View,
    recent: VecDeque<(u64, Arc<str>)>,
    recent_bytes: usize,
    streams: Vec<Arc<Stream>>,
    followers: Vec<Arc<dyn Follower>>,
    /// The coalitions streams last heard of (revisions do not carry them).
    coalitions_sent: Vec<Coalition>,
}

/// The hub: see the module docs.
pub struct Hub {
    inner: Mutex<Inner>,
    bound: usize,
    /// Client counts.
    pub stats: HubStats,
}

impl std::fmt::Debug for Hub {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Hub").field("bound", &self.bound).finish()
    }
}

/// A server-sent-event frame.
fn frame(id: Option<u64>, event: &str, data: &str) -> Arc<str> {
    let mut s = String::with_capacity(data.len() + event.len() + 32);
    if let Some(id) = id {
        s.push_str(&format!("id: {id}\n"));
    }
    s.push_str("event: ");
    s.push_str(event);
    s.push_str("\ndata: ");
    s.push_str(data);
    s.push_str("\n\n");
    s.into()
}

#[derive(Serialize)]
struct ProgressData<'a> {
    seq: u64,
    frontier_ns: i64,
    complete: bool,
    counts: &'a Counts,
}

impl Hub {
    /// A hub whose streams hold at most `bound` bytes each.
    pub fn new(bound: usize, task: Option<TaskMap>) -> Self {
        Self {
            inner: Mutex::new(Inner {
                view: View {
                    task,
                    ..View::default()
                },
                recent: VecDeque::new(),
                recent_bytes: 0,
                streams: Vec::new(),
                followers: Vec::new(),
                coalitions_sent: Vec::new(),
            }),
            bound: bound.max(1),
            stats: HubStats::default(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Adds a follower of every later change.
    pub fn follow(&self, follower: Arc<dyn Follower>) {
        self.lock().followers.push(follower);
    }

    /// Runs `f` on the current view, with the hub locked (nothing changes meanwhile).
    pub fn with_view<R>(&self, f: impl FnOnce(&View) -> R) -> R {
        f(&self.lock().view)
    }

    /// The snapshot as JSON: the view.
    pub fn snapshot_json(&self) -> String {
        serde_json::to_string(&self.lock().view).unwrap_or_else(|_| "{}".into())
    }

    /// Revision `seq`: applies it and sends it to every stream and follower.
    pub fn revision(&self, seq: u64, revision: &Revision) {
        let msg = RevisionMessage {
            seq,
            frontier_ns: revision.t_ns,
            t_ns: revision.t_ns,
            retracted: revision.retracted.clone(),
            added: revision.added.clone(),
        };
        let Ok(data) = serde_json::to_string(&msg) else {
            return;
        };
        let f = frame(Some(seq), "revision", &data);
        let mut inner = self.lock();
        inner.view.seq = seq;
        let joint_changed = inner.view.plan.apply(revision);
        inner.view.frontier_ns = inner.view.frontier_ns.max(revision.t_ns);
        inner.recent_bytes += f.len();
        inner.recent.push_back((seq, Arc::clone(&f)));
        while inner.recent.len() > RECENT_FRAMES || inner.recent_bytes > RECENT_BYTES {
            match inner.recent.pop_front() {
                Some((_, old)) => inner.recent_bytes -= old.len(),
                None => break,
            }
        }
        self.broadcast(&mut inner, &f);
        if joint_changed && inner.view.plan.coalitions != inner.coalitions_sent {
            inner.coalitions_sent = inner.view.plan.coalitions.clone();
            if let Ok(data) = serde_json::to_string(&inner.coalitions_sent) {
                self.broadcast(&mut inner, &frame(None, "coalitions", &data));
            }
        }
        let Inner {
            view, followers, ..
        } = &*inner;
        for follower in followers {
            follower.revision(view, &msg);
        }
    }

    /// The output frontier moved (`complete`: the run is over).
    pub fn progress(&self, frontier_ns: i64, complete: bool) {
        let mut inner = self.lock();
        inner.view.frontier_ns = inner.view.frontier_ns.max(frontier_ns);
        inner.view.complete |= complete;
        self.send_progress(&mut inner);
    }

    fn send_progress(&self, inner: &mut Inner) {
        let data = ProgressData {
            seq: inner.view.seq,
            frontier_ns: inner.view.frontier_ns,
            complete: inner.view.complete,
            counts: &inner.view.counts,
        };
        if let Ok(data) = serde_json::to_string(&data) {
            self.broadcast(inner, &frame(None, "progress", &data));
        }
    }

    /// The input counts and the fleet's presence, as of now. Streams hear of a
    /// change in either at once (counts ride on a progress event).
    pub fn status(&self, counts: Counts, presence: &[PresenceEvent]) {
        let mut inner = self.lock();
        if inner.view.counts != counts {
            inner.view.counts = counts;
            self.send_progress(&mut inner);
        }
        if inner.view.presence.as_slice() != presence {
            inner.view.presence = presence.to_vec();
            if let Ok(data) = serde_json::to_string(&inner.view.presence) {
                self.broadcast(&mut inner, &frame(None, "presence", &data));
            }
        }
    }

    /// An accepted observation, for followers that draw the scene.
    pub fn observation(&self, observation: &Observation) {
        let inner = self.lock();
        for follower in &inner.followers {
            follower.observation(&inner.view, observation);
        }
    }

    fn broadcast(&self, inner: &mut Inner, f: &Arc<str>) {
        inner.streams.retain(|s| {
            if s.push(f) {
                return true;
            }
            if s.was_dropped() {
                self.stats.dropped.fetch_add(1, Ordering::Relaxed);
            }
            false
        });
    }

    /// A new stream. `last_event_id`: the last revision a reconnecting client has;
    /// it gets the revisions after it if the recent history still holds them all,
    /// else (and for a new client) the snapshot first.
    pub fn subscribe(&self, last_event_id: Option<u64>) -> Arc<Stream> {
        let stream = Arc::new(Stream::new(self.bound));
        let mut inner = self.lock();
        self.stats.streams.fetch_add(1, Ordering::Relaxed);
        let seq = inner.view.seq;
        let resumable = last_event_id.filter(|&id| {
            id <= seq
                && (id == seq
                    || inner
                        .recent
                        .front()
                        .is_some_and(|(first, _)| *first <= id + 1))
        });
        match resumable {
            Some(id) => {
                self.stats.resumed.fetch_add(1, Ordering::Relaxed);
                for (s, f) in &inner.recent {
                    if *s > id {
                        stream.push(f);
                    }
                }
                if let Ok(data) = serde_json::to_string(&inner.view.presence) {
                    stream.push(&frame(None, "presence", &data));
                }
                if let Ok(data) = serde_json::to_string(&inner.view.plan.coalitions) {
                    stream.push(&frame(None, "coalitions", &data));
                }
            }
            None => {
                if last_event_id.is_some() {
                    self.stats.resynced.fetch_add(1, Ordering::Relaxed);
                }
                if let Ok(data) = serde_json::to_string(&inner.view) {
                    stream.push(&frame(Some(seq), "snapshot", &data));
                }
            }
        }
        let data = ProgressData {
            seq,
            frontier_ns: inner.view.frontier_ns,
            complete: inner.view.complete,
            counts: &inner.view.counts,
        };
        if let Ok(data) = serde_json::to_string(&data) {
            stream.push(&frame(None, "progress", &data));
        }
        inner.streams.push(Arc::clone(&stream));
        stream
    }

    /// Forgets a stream whose client went away.
    pub fn unsubscribe(&self, stream: &Arc<Stream>) {
        self.lock().streams.retain(|s| !Arc::ptr_eq(s, stream));
    }

    /// Streams connected now.
    pub fn streams(&self) -> usize {
        self.lock().streams.len()
    }

    /// Ends every stream (the server is stopping).
    pub fn close(&self) {
        let mut inner = self.lock();
        for s in inner.streams.drain(..) {
            s.close();
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use jointplan_schemas::{Confidence, Hypothesis, PlanStep};

    /// A one-second step of `robot` from `start_s`, cluster 0.
    pub(crate) fn step(robot: &str, start_s: i64, action: Hypothesis) -> PlanStep {
        PlanStep {
            robot: robot.into(),
            start_ns: start_s * 1_000_000_000,
            end_ns: (start_s + 1) * 1_000_000_000,
            action,
            cluster: 0,
            joint_with: Vec::new(),
            confidence: Confidence::default(),
            joint: Vec::new(),
        }
    }

    fn revision(t_s: i64, added: Vec<PlanStep>, retracted: Vec<PlanStep>) -> Revision {
        Revision {
            t_ns: t_s * 1_000_000_000,
            wall_ns: 0,
            retracted,
            added,
        }
    }

    /// Revision `seq`: one step of r1 from second `seq`.
    fn add(hub: &Hub, seq: u64, action: Hypothesis) {
        let t = seq as i64;
        hub.revision(seq, &revision(t, vec![step("r1", t, action)], vec![]));
    }

    fn drain(stream: &Stream) -> Vec<String> {
        let mut out = Vec::new();
        while let Ok(f) = stream.next(Duration::from_millis(1)) {
            out.push(f.to_string());
        }
        out
    }

    fn event_of(frame: &str) -> &str {
        frame
            .lines()
            .find_map(|l| l.strip_prefix("event: "))
            .unwrap_or("")
    }

    #[test]
    fn a_new_stream_gets_the_snapshot_then_every_later_revision_once() {
        let hub = Hub::new(1 << 20, None);
        hub.revision(
            1,
            &revision(1, vec![step("r1", 0, Hypothesis::Search)], vec![]),
        );
        let s = hub.subscribe(None);
        hub.revision(
            2,
            &revision(2, vec![step("r2", 0, Hypothesis::Idle)], vec![]),
        );
        let frames = drain(&s);
        let events: Vec<&str> = frames.iter().map(|f| event_of(f)).collect();
        assert_eq!(events, ["snapshot", "progress", "revision"]);
        assert!(frames[0].starts_with("id: 1\n"), "{}", frames[0]);
        assert!(frames[0].contains("\"r1\""));
        assert!(!frames[0].contains("\"r2\""));
        assert!(frames[2].starts_with("id: 2\n"));
        assert_eq!(hub.with_view(|v| v.plan.steps.len()), 2);
    }

    #[test]
    fn a_reconnecting_stream_gets_what_it_missed_or_a_snapshot() {
        let hub = Hub::new(1 << 20, None);
        for seq in 1..=5 {
            add(&hub, seq, Hypothesis::Search);
        }
        let frames = drain(&hub.subscribe(Some(3)));
        let ids: Vec<&str> = frames
            .iter()
            .filter(|f| event_of(f) == "revision")
            .filter_map(|f| f.lines().next())
            .collect();
        assert_eq!(ids, ["id: 4", "id: 5"]);
        assert_eq!(hub.stats.resumed.load(Ordering::Relaxed), 1);
        // An id from the future (another run) cannot be resumed.
        let frames = drain(&hub.subscribe(Some(99)));
        assert_eq!(event_of(&frames[0]), "snapshot");
        assert_eq!(hub.stats.resynced.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn a_stream_past_its_bound_is_dropped_and_the_others_go_on() {
        let hub = Hub::new(2_000, None);
        let slow = hub.subscribe(None);
        let fast = hub.subscribe(None);
        for seq in 1..=40 {
            add(&hub, seq, Hypothesis::Push);
            // The fast client reads as it goes; the slow one never does.
            drain(&fast);
            assert!(fast.waiting() <= 2_000);
        }
        assert_eq!(slow.next(Duration::from_millis(1)), Err(Next::Dropped));
        assert_eq!(hub.stats.dropped.load(Ordering::Relaxed), 1);
        assert_eq!(hub.streams(), 1);
        hub.close();
        assert_eq!(fast.next(Duration::from_millis(1)), Err(Next::Closed));
    }

    #[test]
    fn changes_in_presence_and_counts_reach_streams_once() {
        let hub = Hub::new(1 << 20, None);
        let s = hub.subscribe(None);
        drain(&s);
        let join = PresenceEvent {
            robot: "r1".into(),
            event: jointplan_schemas::live::Presence::Join,
            t_ns: Some(5),
            cause: None,
        };
        let counts = Counts {
            read: 3,
            accepted: 2,
            rejected: 1,
        };
        hub.status(counts, std::slice::from_ref(&join));
        // Nothing changed: nothing is sent.
        hub.status(counts, std::slice::from_ref(&join));
        hub.progress(7_000_000, false);
        let frames = drain(&s);
        let events: Vec<&str> = frames.iter().map(|f| event_of(f)).collect();
        assert_eq!(events, ["progress", "presence", "progress"]);
        assert!(frames[0].contains("\"read\":3"), "{}", frames[0]);
        assert!(frames[2].contains("\"frontier_ns\":7000000"));
    }
}
