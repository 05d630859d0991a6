//! `jointplan serve`: keep the plan of a fleet that is running now.
//!
//! Zenoh's callbacks put every message and every token change on one queue (bounded
//! per robot: a robot that floods it loses messages, counted as rejections);
//! [`LiveSource`] takes them off on worker 0, runs them through [`Ingest`] and hands
//! the pipeline its records and frontier; [`Published`] numbers each revision the
//! plan operator emits, applies it to the plan it serves as the snapshot, and
//! publishes it. See the module docs of [`crate::live`] for the picture.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender, TryRecvError};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::Thread;
use std::time::{Duration, Instant};

use anyhow::Context;
use jointplan_dataflows::run::{run, LiveSink, RunOptions, RunOutput, SourceItem};
use jointplan_dataflows::Config;
use jointplan_schemas::{LivePlan, Observation, Plan, RejectCounts, RejectReason, Revision};
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use super::ingest::Ingest;
use super::keys::FleetKeys;
use super::log::{feed, feed_decoded, read_log, InputLog, LogEntry};
use super::messages::{PresenceEvent, ProgressMessage, RevisionMessage, SnapshotMessage};
use super::routes::RobotRoutes;
use super::session::Endpoints;
use crate::output::RevisionFile;
use crate::viewers::hub::Counts;
use crate::viewers::Viewers;

/// How `serve` runs.
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// The fleet's name, the second chunk of every key.
    pub fleet: String,
    /// Where to listen or connect.
    pub endpoints: Endpoints,
    /// Pipeline parameters; the detailed cadence is `segment.recluster_every_ms`.
    pub config: Config,
    /// Timely arguments (`-w`, and `-n/-p/-h` for a cluster); empty means one worker.
    /// In a cluster, process 0 is the server and the others are its peers (see
    /// [`serve`]).
    pub timely_args: Vec<String>,
    /// In a cluster, how long to wait for every peer to connect.
    pub connect_timeout: std::time::Duration,
    /// A robot silent this long no longer holds the frontier.
    pub idle_timeout: Duration,
    /// Stop once robots were seen and then, this long, none held a token and nothing
    /// came.
    pub until_idle: Option<Duration>,
    /// Messages a robot may have waiting before more of its messages are dropped.
    pub queue_per_robot: usize,
    /// Append every input to this MCAP input log.
    pub log: Option<PathBuf>,
    /// Rebuild the state from this input log first.
    pub resume: Option<PathBuf>,
    /// Append every revision, as it is published, to this `revisions.ndjson`.
    pub revisions_file: Option<PathBuf>,
    /// Viewers to keep up to date (the plan page, Foxglove).
    pub viewers: Option<Arc<Viewers>>,
    /// Told the frontier of each progress marker as soon as it is put on the network
    /// (`bench --live` times the server's publication with it).
    pub on_progress: Option<ProgressTap>,
}

/// A function told each progress marker's `frontier_ns` right after the marker is
/// put, on the thread that put it (worker 0's): keep it short.
#[derive(Clone)]
pub struct ProgressTap(pub Arc<dyn Fn(i64) + Send + Sync>);

impl std::fmt::Debug for ProgressTap {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ProgressTap")
    }
}

impl ServeOptions {
    /// Defaults for `fleet` on `endpoints`: 10 s idle timeout, no stop on idle.
    pub fn new(fleet: &str, endpoints: Endpoints, config: Config) -> Self {
        Self {
            fleet: fleet.to_string(),
            endpoints,
            config,
            timely_args: Vec::new(),
            connect_timeout: jointplan_dataflows::run::DEFAULT_CONNECT_TIMEOUT,
            idle_timeout: Duration::from_secs(10),
            until_idle: None,
            queue_per_robot: 10_000,
            log: None,
            resume: None,
            viewers: None,
            revisions_file: None,
            on_progress: None,
        }
    }
}

/// What a serve run produced.
#[derive(Debug)]
pub struct ServeOutput {
    /// The pipeline's output: final plan, revisions, counts.
    pub run: RunOutput,
    /// The plan as served (every published revision applied); equals `run.plan`.
    pub served: Plan,
    /// Revisions published.
    pub published: u64,
    /// Per robot: read = accepted + rejected, by reason.
    pub per_robot: Vec<(String, RejectCounts)>,
    /// Messages on keys naming no robot.
    pub unknown_key: RejectCounts,
    /// Joins and leaves.
    pub presence: Vec<PresenceEvent>,
    /// Entries taken from the input log given to `--resume`.
    pub resumed: u64,
    /// Why `revisions_file` could not be written, if it could not.
    pub revisions_error: Option<String>,
}

/// What the Zenoh callbacks hand to the dataflow's thread.
enum Inbound {
    /// An observation message, through [`Ingest::decode`] on the callback's thread.
    Message {
        robot: Option<String>,
        payload: Vec<u8>,
        decoded: Box<Result<Observation, RejectReason>>,
    },
    /// A robot's token appeared (`up`) or went away.
    Presence { robot: String, up: bool },
}

/// Per-robot queue bound, shared by the callback (which counts up and drops) and
/// the source (which counts down and reports the drops).
#[derive(Default)]
struct Queues {
    waiting: HashMap<String, usize>,
    dropped: HashMap<String, u64>,
}

/// The plan as served: what a snapshot holds.
struct ServedState {
    seq: u64,
    complete: bool,
    frontier_ns: i64,
    plan: LivePlan,
    presence: Vec<PresenceEvent>,
}

/// The run's [`LiveSink`]: numbers, applies and publishes revisions and progress.
pub struct Published {
    state: Arc<Mutex<ServedState>>,
    revisions: Publisher<'static>,
    progress: Publisher<'static>,
    viewers: Option<Arc<Viewers>>,
    record: Option<Mutex<Record>>,
    on_progress: Option<ProgressTap>,
}

/// `revisions.ndjson` as the revisions are published: handed to the file at least
/// every [`FLUSH_EVERY`], and the first error kept (the service goes on).
struct Record {
    file: RevisionFile,
    flushed: Instant,
    error: Option<String>,
}

/// How often the revisions written reach the file.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

impl Record {
    fn append(&mut self, revision: &Revision) {
        if self.error.is_none() {
            if let Err(e) = self.file.append(revision) {
                self.error = Some(format!("{e:#}"));
            }
        }
    }

    fn flush(&mut self, now: bool) {
        if self.error.is_none() && (now || self.flushed.elapsed() >= FLUSH_EVERY) {
            self.flushed = Instant::now();
            if let Err(e) = self.file.flush() {
                self.error = Some(format!("{e:#}"));
            }
        }
    }
}

impl Published {
    fn publish(&self, publisher: &Publisher<'static>, body: Vec<u8>) {
        // A subscriber that cannot keep up makes the server wait rather than miss a
        // revision; one that misses some anyway sees a gap in `seq` and resyncs.
        let _ = publisher.put(body).wait();
    }
}

impl LiveSink for Published {
    fn revision(&self, revision: &Revision) {
        let Ok(mut state) = self.state.lock() else {
            return;
        };
        state.seq += 1;
        state.plan.apply(revision);
        state.frontier_ns = state.frontier_ns.max(revision.t_ns);
        // Under the state's lock: viewers see revisions in `seq` order.
        if let Some(v) = &self.viewers {
            v.revision(state.seq, revision);
        }
        if let Some(Ok(mut record)) = self.record.as_ref().map(Mutex::lock) {
            record.append(revision);
        }
        let msg = RevisionMessage {
            seq: state.seq,
            frontier_ns: revision.t_ns,
            t_ns: revision.t_ns,
            retracted: revision.retracted.clone(),
            added: revision.added.clone(),
        };
        if let Ok(body) = serde_json::to_vec(&msg) {
            self.publish(&self.revisions, body);
        }
    }

    fn progress(&self, frontier_ms: Option<u64>) {
        let Ok(mut state) = self.state.lock() else {
            return;
        };
        if let Some(ms) = frontier_ms {
            state.frontier_ns = state
                .frontier_ns
                .max(i64::try_from(ms.saturating_mul(1_000_000)).unwrap_or(i64::MAX));
        }
        state.complete |= frontier_ms.is_none();
        if let Some(v) = &self.viewers {
            v.progress(state.frontier_ns, state.complete);
        }
        if let Some(Ok(mut record)) = self.record.as_ref().map(Mutex::lock) {
            record.flush(state.complete);
        }
        let msg = ProgressMessage {
            seq: state.seq,
            frontier_ns: state.frontier_ns,
            complete: state.complete,
        };
        if let Ok(body) = serde_json::to_vec(&msg) {
            self.publish(&self.progress, body);
            if let Some(tap) = &self.on_progress {
                (tap.0)(msg.frontier_ns);
            }
        }
    }
}

/// The sending end of the live input's queue. The source's `next` runs on worker 0's
/// thread, which sleeps in timely's `step_or_park` while nothing is queued (see
/// [`SourceItem::Idle`]): a message queued wakes it, as a re-clustering's thread that
/// is done does, so neither waits for the other's poll.
#[derive(Clone)]
struct Inlet {
    tx: Sender<Inbound>,
    /// The thread that takes the queue, once its source has first been asked.
    worker: Arc<OnceLock<Thread>>,
}

impl Inlet {
    fn send(&self, inbound: Inbound) {
        if self.tx.send(inbound).is_ok() {
            if let Some(worker) = self.worker.get() {
                worker.unpark();
            }
        }
    }
}

/// The live input as a pipeline source: takes what is queued, and when nothing is,
/// says so ([`SourceItem::Idle`]), so that the driver lets the dataflow step and
/// sleeps until the next message or activation.
struct LiveSource {
    rx: Receiver<Inbound>,
    /// Shared with the [`Inlet`]: the thread a queued message wakes.
    worker: Arc<OnceLock<Thread>>,
    queues: Arc<Mutex<Queues>>,
    ingest: Arc<Mutex<Ingest>>,
    served: Arc<Mutex<ServedState>>,
    pending: VecDeque<SourceItem>,
    scratch: Vec<SourceItem>,
    stop: Arc<AtomicBool>,
    until_idle: Option<Duration>,
    log: Option<InputLog>,
    /// Stopping: hand over what is pending, take nothing new.
    stopping: bool,
    viewers: Option<Arc<Viewers>>,
    /// When the viewers last heard the counts and presence.
    status_sent: Option<Instant>,
    /// When robots were last checked for silence.
    idle_checked: Option<Instant>,
    /// Each robot's observation key, declared once the robot joins or is accepted.
    routes: RobotRoutes,
}

/// The input counts over every robot and the keys naming none.
fn totals(ingest: &Ingest) -> Counts {
    let mut counts = Counts::default();
    for c in ingest.counts().values().chain([ingest.unknown_key()]) {
        counts.add(c);
    }
    counts
}

/// How often the viewers hear the input counts and presence.
const STATUS_EVERY: Duration = Duration::from_millis(250);

/// How often the source looks for robots silent for the idle timeout.
const IDLE_CHECK_EVERY: Duration = Duration::from_millis(50);

impl LiveSource {
    fn take(&mut self, inbound: Inbound) {
        let now = Instant::now();
        let Ok(mut ingest) = self.ingest.lock() else {
            return;
        };
        match inbound {
            Inbound::Message {
                robot,
                payload,
                decoded,
            } => {
                if let Some(r) = &robot {
                    if let Ok(mut q) = self.queues.lock() {
                        if let Some(n) = q.waiting.get_mut(r) {
                            *n = n.saturating_sub(1);
                        }
                    }
                }
                let accepted = feed_decoded(
                    robot.as_deref(),
                    *decoded,
                    &mut ingest,
                    now,
                    &mut self.scratch,
                );
                if let (Some(r), Some(_)) = (&robot, accepted) {
                    self.routes.accepted(r);
                }
                let entry = LogEntry::Message { robot, payload };
                if let Some(log) = &mut self.log {
                    log.append(&entry, accepted);
                }
            }
            Inbound::Presence { robot, up } => {
                if up {
                    self.routes.joined(&robot);
                }
                let entry = LogEntry::Presence { robot, up };
                feed(&entry, &mut ingest, now, &mut self.scratch);
                if let Some(log) = &mut self.log {
                    log.append(&entry, None);
                }
            }
        }
        if let Some(v) = &self.viewers {
            for item in &self.scratch {
                if let SourceItem::Observation(o) = item {
                    v.observation(o);
                }
            }
        }
        self.pending.extend(self.scratch.drain(..));
    }

    fn housekeeping(&mut self) -> bool {
        let now = Instant::now();
        let drops: Vec<(String, u64)> = match self.queues.lock() {
            Ok(mut q) => q.dropped.drain().collect(),
            Err(_) => Vec::new(),
        };
        let Ok(mut ingest) = self.ingest.lock() else {
            return true;
        };
        for (robot, n) in drops {
            ingest.dropped(&robot, n, &mut self.scratch);
        }
        // Idle robots are looked for now and then, not after every message: a leave by
        // silence is seen at most `IDLE_CHECK_EVERY` after the idle timeout.
        if self
            .idle_checked
            .is_none_or(|t| now.duration_since(t) >= IDLE_CHECK_EVERY)
        {
            self.idle_checked = Some(now);
            ingest.tick(now, &mut self.scratch);
        }
        // Presence only grows: the snapshot's copy takes the new events, never the
        // whole history again.
        let presence = ingest.presence();
        if let Ok(mut s) = self.served.lock() {
            if s.presence.len() < presence.len() {
                let new = &presence[s.presence.len()..];
                s.presence.extend_from_slice(new);
            }
        }
        if let Some(v) = &self.viewers {
            if self
                .status_sent
                .is_none_or(|t| now.duration_since(t) >= STATUS_EVERY)
            {
                self.status_sent = Some(now);
                v.status(totals(&ingest), ingest.presence());
            }
        }
        if let Some(log) = &mut self.log {
            log.flush_if_due();
        }
        self.pending.extend(self.scratch.drain(..));
        let idle = self.until_idle.is_some_and(|q| ingest.idle_for(q, now));
        idle || self.stop.load(Ordering::Relaxed)
    }
}

impl Iterator for LiveSource {
    type Item = SourceItem;

    fn next(&mut self) -> Option<SourceItem> {
        self.worker.get_or_init(std::thread::current);
        loop {
            if let Some(item) = self.pending.pop_front() {
                return Some(item);
            }
            if self.stopping {
                return None;
            }
            match self.rx.try_recv() {
                Ok(inbound) => {
                    self.take(inbound);
                    // Take whatever else is waiting before the dataflow steps.
                    while let Ok(more) = self.rx.try_recv() {
                        self.take(more);
                    }
                    if self.housekeeping() {
                        return self.finish();
                    }
                }
                Err(TryRecvError::Empty) => {
                    if self.housekeeping() {
                        return self.finish();
                    }
                    if self.pending.is_empty() {
                        return Some(SourceItem::Idle);
                    }
                }
                Err(TryRecvError::Disconnected) => return self.finish(),
            }
        }
    }
}

impl LiveSource {
    fn finish(&mut self) -> Option<SourceItem> {
        self.stopping = true;
        // The viewers' last counts: everything taken.
        self.status_sent = None;
        if let Some(v) = &self.viewers {
            if let Ok(ingest) = self.ingest.lock() {
                v.status(totals(&ingest), ingest.presence());
            }
        }
        if let Some(log) = self.log.take() {
            log.close();
        }
        self.pending.pop_front()
    }
}

/// Declares the callbacks that feed `inlet`: observations (bounded per robot) and
/// tokens (with history: the robots already up come first).
fn listen(
    session: &Session,
    keys: &FleetKeys,
    inlet: Inlet,
    queues: Arc<Mutex<Queues>>,
    bound: usize,
) -> anyhow::Result<(zenoh::pubsub::Subscriber<()>, zenoh::pubsub::Subscriber<()>)> {
    let obs_inlet = inlet.clone();
    let obs_keys = keys.clone();
    let observations = session
        .declare_subscriber(keys.observations())
        .callback(move |sample| {
            let robot = obs_keys.robot_of(sample.key_expr().as_str());
            if let Some(robot) = robot {
                let Ok(mut q) = queues.lock() else { return };
                if q.waiting.get(robot).is_some_and(|&n| n >= bound) {
                    *q.dropped.entry(robot.to_string()).or_default() += 1;
                    return;
                }
                // A robot's name is copied only the first time it is seen.
                match q.waiting.get_mut(robot) {
                    Some(n) => *n += 1,
                    None => {
                        q.waiting.insert(robot.to_string(), 1);
                    }
                }
            }
            // Decoding here keeps it off the dataflow's thread.
            let payload = sample.payload().to_bytes().into_owned();
            let decoded = Box::new(Ingest::decode(robot, &payload));
            obs_inlet.send(Inbound::Message {
                robot: robot.map(str::to_string),
                payload,
                decoded,
            });
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", keys.observations()))?;
    let token_keys = keys.clone();
    let tokens = session
        .liveliness()
        .declare_subscriber(keys.tokens())
        .history(true)
        .callback(move |sample| {
            let Some(robot) = token_keys.robot_of(sample.key_expr().as_str()) else {
                return;
            };
            let robot = robot.to_string();
            inlet.send(match sample.kind() {
                SampleKind::Put => Inbound::Presence { robot, up: true },
                SampleKind::Delete => Inbound::Presence { robot, up: false },
            });
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot follow the tokens {}: {e}", keys.tokens()))?;
    Ok((observations, tokens))
}

/// Runs the service until `stop` is set (SIGINT, SIGTERM) or the fleet has been idle
/// for `until_idle`, and returns what it produced.
pub fn serve(options: ServeOptions, stop: Arc<AtomicBool>) -> anyhow::Result<ServeOutput> {
    let (_, cluster) = jointplan_dataflows::cluster::timely_config(&options.timely_args)?;
    if cluster.is_some_and(|c| c.process != 0) {
        return serve_peer(&options);
    }
    let keys = FleetKeys::new(&options.fleet)?;
    let session = options.endpoints.open()?;
    let state = Arc::new(Mutex::new(ServedState {
        seq: 0,
        complete: false,
        frontier_ns: 0,
        plan: LivePlan::default(),
        presence: Vec::new(),
    }));
    let declare = |key: String, express: bool| {
        session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .express(express)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot publish on {key}: {e}"))
    };
    let record = match &options.revisions_file {
        Some(path) => {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("cannot create {}", dir.display()))?;
            }
            Some(Mutex::new(Record {
                file: RevisionFile::create(path)?,
                flushed: Instant::now(),
                error: None,
            }))
        }
        None => None,
    };
    let sink = Arc::new(Published {
        state: Arc::clone(&state),
        revisions: declare(keys.revisions(), false)?,
        // A progress marker goes out at once (express: not held back to be batched),
        // and takes the revisions queued before it along: a subscriber has them as
        // soon as the server does.
        progress: declare(keys.progress(), true)?,
        viewers: options.viewers.clone(),
        record,
        on_progress: options.on_progress.clone(),
    });

    let ingest = Arc::new(Mutex::new(Ingest::new(options.idle_timeout)));
    let (tx, rx) = std::sync::mpsc::channel();
    let worker = Arc::new(OnceLock::new());
    let inlet = Inlet {
        tx,
        worker: Arc::clone(&worker),
    };
    // A resumed server first takes the log's complete prefix, judging each entry as
    // the first server did, and writes it again into the new log.
    let mut log = match &options.log {
        Some(path) => Some(InputLog::create(path, &keys, options.config.task.as_ref())?),
        None => None,
    };
    let mut pending = VecDeque::new();
    let mut resumed = 0;
    if let Some(path) = &options.resume {
        let prefix = read_log(path)?;
        resumed = prefix.len() as u64;
        let mut ing = ingest
            .lock()
            .map_err(|_| anyhow::anyhow!("ingest state poisoned"))?;
        let mut items = Vec::new();
        let now = Instant::now();
        for entry in &prefix {
            let accepted = feed(entry, &mut ing, now, &mut items);
            if let Some(log) = &mut log {
                log.append(entry, accepted);
            }
        }
        pending.extend(items);
    }
    if let Some(log) = &mut log {
        log.commit()?;
    }
    let queues = Arc::new(Mutex::new(Queues::default()));
    let (_observations, _tokens) = listen(
        &session,
        &keys,
        inlet,
        Arc::clone(&queues),
        options.queue_per_robot.max(1),
    )?;
    // The snapshot is declared last: a client that gets an answer knows the server
    // already listens for observations.
    let snap_state = Arc::clone(&state);
    let snap_key = keys.snapshot();
    let _snapshot = session
        .declare_queryable(keys.snapshot())
        .callback(move |query| {
            let body = match snap_state.lock() {
                Ok(s) => serde_json::to_vec(&SnapshotMessage {
                    seq: s.seq,
                    frontier_ns: s.frontier_ns,
                    complete: s.complete,
                    plan: s.plan.plan().clone(),
                    presence: s.presence.clone(),
                }),
                Err(_) => return,
            };
            if let Ok(body) = body {
                let _ = query.reply(snap_key.clone(), body).wait();
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot answer {}: {e}", keys.snapshot()))?;

    let source = LiveSource {
        rx,
        worker,
        queues,
        ingest: Arc::clone(&ingest),
        served: Arc::clone(&state),
        pending,
        scratch: Vec::new(),
        stop,
        until_idle: options.until_idle,
        log,
        stopping: false,
        viewers: options.viewers.clone(),
        status_sent: None,
        idle_checked: None,
        routes: RobotRoutes::start(&session, &keys)?,
    };
    let out = run(
        source,
        RunOptions {
            config: options.config.clone(),
            timely_args: options.timely_args.clone(),
            connect_timeout: options.connect_timeout,
            live: Some(sink.clone() as Arc<dyn LiveSink>),
            // Published (and written, if asked) as they come; not kept for ever.
            keep_revisions: false,
            ..RunOptions::default()
        },
    )
    .context("the pipeline failed")?;
    let (served, published) = {
        let s = state
            .lock()
            .map_err(|_| anyhow::anyhow!("served plan poisoned"))?;
        (s.plan.plan().clone(), s.seq)
    };
    let ingest = ingest
        .lock()
        .map_err(|_| anyhow::anyhow!("ingest state poisoned"))?;
    let revisions_error = sink.record.as_ref().and_then(|r| {
        let mut r = r.lock().ok()?;
        r.flush(true);
        r.error.clone()
    });
    // The last revisions and the final progress marker are on their way out.
    std::thread::sleep(Duration::from_millis(300));
    let _ = session.close().wait();
    Ok(ServeOutput {
        run: out,
        served,
        published,
        per_robot: ingest
            .counts()
            .iter()
            .map(|(r, c)| (r.clone(), c.clone()))
            .collect(),
        unknown_key: ingest.unknown_key().clone(),
        presence: ingest.presence().to_vec(),
        resumed,
        revisions_error,
    })
}

/// A process other than 0 of a served cluster (`-n N -p P`, `P > 0`): it runs its
/// workers' share of the pipeline (the robots exchanged to them) and nothing else. It
/// opens no Zenoh session and no files: process 0 holds the network, the ledger, the
/// input log and every output. It ends when process 0 ends its input.
fn serve_peer(options: &ServeOptions) -> anyhow::Result<ServeOutput> {
    let out = run(
        std::iter::empty(),
        RunOptions {
            config: options.config.clone(),
            timely_args: options.timely_args.clone(),
            connect_timeout: options.connect_timeout,
            keep_revisions: false,
            ..RunOptions::default()
        },
    )
    .context("the pipeline failed")?;
    Ok(ServeOutput {
        run: out,
        served: Plan::empty(),
        published: 0,
        per_robot: Vec::new(),
        unknown_key: RejectCounts::default(),
        presence: Vec::new(),
        resumed: 0,
        revisions_error: None,
    })
}
