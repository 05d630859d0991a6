//! Runs the plan pipeline over a source of observations on timely workers.
//!
//! Worker 0 of process 0 reads the source and feeds the input; the pipeline exchanges
//! per-robot work among all workers (threads `-w`, processes `-n`, in timely's own
//! cluster mode). The input's time is the latest event time seen, in milliseconds,
//! less the allowed lateness; a record older than that is rejected as late. The run
//! returns the final plan, every revision, and counts that reconcile:
//! `read = accepted + rejected`.
//!
//! All of that is gathered on worker 0: the plan is built there, and the counts and
//! exports of the other workers are sent to it. In a cluster (`-n` > 1) the process of
//! worker 0 (`-p 0`) returns the run's output and every other process returns an empty
//! one, with [`RunOutput::primary`] false. Every process builds the same dataflow, so
//! each needs the whole configuration (the task map too), but only process 0 reads
//! its source.

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use jointplan_operators::segment::SegmentStats;
use jointplan_schemas::{
    Assignment, Coherence, Event, Observation, Percept, Plan, PoseRecord, RejectCounts,
    RejectReason, Revision, RobotId,
};
use timely::dataflow::operators::core::{Exchange, Inspect, Probe};
use timely::dataflow::operators::vec::Map;
use timely::dataflow::{InputHandleVec, ProbeHandle};

use crate::catch_up::{CatchUp, Histogram};
use crate::config::Config;
use crate::names::admit_names;
pub use crate::names::MAX_NAMES;
use crate::pipeline::{build, Handles};
use crate::Error;

/// One item from a source: an observation, or a record the reader already rejected;
/// from a live source also the frontier it promises and pauses in its input.
#[derive(Clone, Debug)]
pub enum SourceItem {
    /// A decoded observation.
    Observation(Observation),
    /// A record the reader could not accept.
    Rejected(RejectReason),
    /// Live input ([`RunOptions::live`]): no observation in this time's millisecond
    /// (ns) or before will come; the records buffered up to it enter the dataflow, and
    /// the input moves past its millisecond.
    Frontier(i64),
    /// Live input: nothing is waiting now. The driver parks the worker (timely's
    /// `step_or_park`) until an activation, such as a re-clustering's thread being
    /// done, or at most [`LIVE_IDLE_PARK`], then steps the dataflow so that the work
    /// in flight reaches the output. The source's `next` runs on the worker's thread:
    /// a source that unparks that thread when input arrives is taken at once.
    Idle,
}

/// Where a live run sends its output as it is produced, on worker 0.
pub trait LiveSink: Send + Sync {
    /// A revision of the plan, in the order the plan operator emits them.
    fn revision(&self, revision: &Revision);
    /// The output frontier moved: no revision earlier than `frontier_ms` will come.
    /// `None`: the run is complete.
    fn progress(&self, frontier_ms: Option<u64>);
}

/// Options of a run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Pipeline parameters.
    pub config: Config,
    /// Timely arguments (`-w`, `-n`, `-p`, `-h`); empty means one worker thread.
    pub timely_args: Vec<String>,
    /// Keep every intermediate stream for export.
    pub export: bool,
    /// Replay pacing: event seconds per wall second (`None`: as fast as possible).
    pub speed: Option<f64>,
    /// Bring the plan up to date after every input tick, as in live use, and time each
    /// tick (see [`RunOutput::ticks`]).
    pub sync_every_tick: bool,
    /// A live run: records enter the dataflow when the source's
    /// [`SourceItem::Frontier`] passes them (not by the allowed lateness), and every
    /// revision and every move of the output frontier goes to the sink as it happens.
    pub live: Option<Arc<dyn LiveSink>>,
    /// A sink that sees every revision and every move of the output frontier as they
    /// happen, without changing how records enter (a paced replay watched through the
    /// viewers). The output frontier is reported as the replay waits on the clock.
    pub watch: Option<Arc<dyn LiveSink>>,
    /// In a cluster, how long this process waits for every peer to connect before it
    /// gives up with one line naming them (timely alone would retry for ever).
    pub connect_timeout: Duration,
    /// Keep every revision in [`RunOutput::revisions`]. A long live run whose sink
    /// writes them out as they come sets this false: an hour of a fleet's revisions is
    /// tens of megabytes that nothing would read again.
    pub keep_revisions: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            config: Config::default(),
            timely_args: Vec::new(),
            export: false,
            speed: None,
            sync_every_tick: false,
            live: None,
            watch: None,
            connect_timeout: DEFAULT_CONNECT_TIMEOUT,
            keep_revisions: true,
        }
    }
}

/// How long a process of a cluster waits for its peers by default.
pub const DEFAULT_CONNECT_TIMEOUT: Duration = Duration::from_secs(120);

impl std::fmt::Debug for dyn LiveSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LiveSink")
    }
}

/// Intermediate streams, kept when exporting.
#[derive(Clone, Debug, Default)]
pub struct Exports {
    /// Poses.
    pub poses: Vec<PoseRecord>,
    /// Remembered objects.
    pub percepts: Vec<Percept>,
    /// Events.
    pub events: Vec<Event>,
    /// Coherences.
    pub coherences: Vec<Coherence>,
    /// The final assignment of ticks to clusters.
    pub assignments: Vec<Assignment>,
}

/// What a run produced.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// The final plan.
    pub plan: Plan,
    /// Every revision, in event-time order; empty unless
    /// [`RunOptions::keep_revisions`].
    pub revisions: Vec<Revision>,
    /// How many revisions the run produced, kept or not.
    pub revision_count: u64,
    /// Records read, accepted and rejected by reason.
    pub counts: RejectCounts,
    /// Segmentation counters.
    pub stats: SegmentStats,
    /// Wall time of the run.
    pub wall: Duration,
    /// Intermediate streams, when asked for.
    pub exports: Option<Exports>,
    /// With `sync_every_tick`: per input tick, the wall time to bring the plan up to
    /// date and whether the tick re-clustered.
    pub ticks: Vec<TickTiming>,
    /// A live run: how long the output took to pass each move of the input's
    /// frontier (see [`crate::catch_up`]).
    pub catch_up: Histogram,
    /// Whether this process ran worker 0, which holds everything above. False on the
    /// processes of a cluster other than process 0, whose output is empty.
    pub primary: bool,
}

/// The cost of one input tick in a synchronised run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TickTiming {
    /// Event time reached, ms.
    pub t_ms: u64,
    /// Wall time from sending the tick to the plan being current, ns.
    pub wall_ns: u64,
    /// Whether a re-clustering ran in it.
    pub reclustered: bool,
}

#[derive(Default)]
struct WorkerResult {
    plan: Option<Plan>,
    revisions: Vec<Revision>,
    revision_count: u64,
    counts: RejectCounts,
    stats: Option<SegmentStats>,
    exports: Exports,
    /// Net multiplicity of each `(entity, t_ns, cluster)` assignment, when exporting.
    assigned: BTreeMap<(RobotId, i64, u32), isize>,
    ticks: Vec<TickTiming>,
    catch_up: Histogram,
}

/// Without `sync_every_tick`, the driver steps the dataflow once per this many input
/// times: seldom, so that operators see many times per activation, where timely and
/// differential are efficient...
const STEP_EVERY_ADVANCES: u64 = 64;

/// ...but more often with a re-clustering cadence: a boundary's re-clustering is
/// solved on a thread, and the segmenter takes the next boundary's only when the
/// dataflow is stepped after it is done (on MRCLAM Dataset 7, with 0.5 s ticks and a
/// 5 s cadence, 64 lets the boundaries pile up to the end, 4 keeps the thread busy).
const STEP_EVERY_ADVANCES_WITH_CADENCE: u64 = 4;

type BoxedSource = Box<dyn Iterator<Item = SourceItem> + Send>;
type SharedSource = Arc<Mutex<Option<BoxedSource>>>;

/// A live run steps the dataflow at most this many times after each input frontier
/// for its output to catch up.
const LIVE_CATCH_UP_STEPS: usize = 64;

/// The longest a live run's worker sleeps when its source is idle
/// ([`SourceItem::Idle`]) before asking the source again.
pub const LIVE_IDLE_PARK: Duration = Duration::from_millis(5);

/// Items per chunk that the reader thread hands to worker 0.
const PREFETCH_CHUNK: usize = 256;

/// Chunks the reader thread may read ahead of the dataflow.
const PREFETCH_DEPTH: usize = 16;

/// `source`, read on a thread of its own (`jointplan:read`) a few chunks ahead of
/// its consumer, so that decoding overlaps the dataflow's work. The items and their
/// order are those of `source`. If the thread cannot be started, `source` itself.
fn prefetched(source: BoxedSource) -> Box<dyn Iterator<Item = SourceItem>> {
    let (tx, rx) = std::sync::mpsc::sync_channel::<Vec<SourceItem>>(PREFETCH_DEPTH);
    // The source moves to the thread only if it starts; otherwise it comes back.
    let slot = Arc::new(Mutex::new(Some(source)));
    let theirs = Arc::clone(&slot);
    let spawned = std::thread::Builder::new()
        .name("jointplan:read".into())
        .spawn(move || {
            let Some(source) = theirs.lock().ok().and_then(|mut s| s.take()) else {
                return;
            };
            let mut chunk = Vec::with_capacity(PREFETCH_CHUNK);
            for item in source {
                chunk.push(item);
                if chunk.len() == PREFETCH_CHUNK {
                    let full = std::mem::replace(&mut chunk, Vec::with_capacity(PREFETCH_CHUNK));
                    if tx.send(full).is_err() {
                        return;
                    }
                }
            }
            if !chunk.is_empty() {
                let _ = tx.send(chunk);
            }
        });
    match spawned {
        Ok(_) => Box::new(rx.into_iter().flatten()),
        Err(_) => match slot.lock().ok().and_then(|mut s| s.take()) {
            Some(source) => source,
            None => Box::new(std::iter::empty()),
        },
    }
}

/// The threads each worker solves a re-clustering's group problems on: the
/// configured number, but no more than the cores each of the process's `workers`
/// has to itself (at least 1). More would only contend with the other workers for
/// the same cores; the solve's result does not depend on the number of threads.
pub fn solve_threads(configured: usize, cores: usize, workers: usize) -> usize {
    configured.min(cores / workers.max(1)).max(1)
}

/// Runs the pipeline over `source`.
pub fn run<I>(source: I, options: RunOptions) -> Result<RunOutput, Error>
where
    I: Iterator<Item = SourceItem> + Send + 'static,
{
    options.config.validate()?;
    let started = Instant::now();
    let shared: SharedSource = Arc::new(Mutex::new(Some(Box::new(source))));
    let (timely_config, cluster) = crate::cluster::timely_config(&options.timely_args)?;
    let threads = match &timely_config.communication {
        timely::CommunicationConfig::Cluster { threads, .. } => *threads,
        timely::CommunicationConfig::Process(n) | timely::CommunicationConfig::ProcessBinary(n) => {
            *n
        }
        timely::CommunicationConfig::Thread => 1,
    };
    let connecting = cluster.as_ref().map(|c| {
        crate::cluster::watch_connections(c);
        crate::cluster::ConnectGuard::arm(c, options.connect_timeout)
    });
    let first_worker = cluster.as_ref().map_or(0, |c| c.process * threads);
    let export_requested = options.export;
    let mut options = options;
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    options.config.segment.solve_threads =
        solve_threads(options.config.segment.solve_threads, cores, threads);
    let options = Arc::new(options);
    let guards = timely::execute(timely_config, move |worker| {
        let handles = Handles {
            started,
            ..Handles::default()
        };
        let result = Rc::new(RefCell::new(WorkerResult::default()));
        let mut input = InputHandleVec::<u64, (RobotId, Observation)>::new();
        let probe = ProbeHandle::new();
        let export = options.export;
        worker.dataflow::<u64, _, _>(|scope| {
            let out = build(input.to_stream(scope), &options.config, &handles, export);
            let r = Rc::clone(&result);
            let sink = options.live.clone();
            let watch = options.watch.clone();
            let keep = options.keep_revisions;
            out.revisions
                .inspect(move |rev| {
                    if let Some(sink) = &sink {
                        sink.revision(rev);
                    }
                    if let Some(watch) = &watch {
                        watch.revision(rev);
                    }
                    let mut r = r.borrow_mut();
                    r.revision_count += 1;
                    if keep {
                        r.revisions.push(rev.clone());
                    }
                })
                .probe_with(&probe);
            // Counts and exports are gathered on worker 0, so that one process holds
            // them all; an accepted record is counted there as a unit, not sent whole.
            let r = Rc::clone(&result);
            out.accepted
                .map(|_| ())
                .exchange(|_| 0)
                .inspect(move |_| r.borrow_mut().counts.accept())
                .probe_with(&probe);
            let r = Rc::clone(&result);
            out.rejected
                .exchange(|_| 0)
                .inspect(move |rej| r.borrow_mut().counts.reject(&rej.reason))
                .probe_with(&probe);
            // Exports are probed too: the run ends only once worker 0 has them all.
            if let (true, Some(poses), Some(percepts)) = (export, out.poses, out.percepts) {
                let r = Rc::clone(&result);
                poses
                    .exchange(|_| 0)
                    .inspect(move |x| r.borrow_mut().exports.poses.push(x.clone()))
                    .probe_with(&probe);
                // Objects are named on worker 0, from the names the driver let in.
                let r = Rc::clone(&result);
                let (robots, entities) = (Rc::clone(&handles.robots), Rc::clone(&handles.entities));
                percepts
                    .exchange(|_| 0)
                    .inspect(move |(robot, t_ns, seen)| {
                        let (robots, entities) = (robots.borrow(), entities.borrow());
                        let robot = robots.name(*robot).unwrap_or_default();
                        let object = entities.name(seen.object).unwrap_or_default();
                        let percept = seen.percept(robot, *t_ns, object);
                        r.borrow_mut().exports.percepts.push(percept);
                    })
                    .probe_with(&probe);
                let r = Rc::clone(&result);
                let entities = Rc::clone(&handles.entities);
                let table = options.config.events.clone();
                out.events
                    .exchange(|_| 0)
                    .inspect(move |tag| {
                        let event = table.event(tag, &entities.borrow());
                        r.borrow_mut().exports.events.push(event);
                    })
                    .probe_with(&probe);
                let r = Rc::clone(&result);
                let names = Rc::clone(&handles.robots);
                out.coherences
                    .exchange(|_| 0)
                    .inspect(move |x| {
                        let names = names.borrow();
                        let name = names.name(x.robot).unwrap_or_default();
                        r.borrow_mut().exports.coherences.push(x.named(name));
                    })
                    .probe_with(&probe);
                let r = Rc::clone(&result);
                out.assignments
                    .inner
                    .exchange(|_| 0)
                    .inspect(move |((tick, seg), _t, diff)| {
                        // A map, not a list: a re-clustering retracts thousands of
                        // assignments, and each must find its match at once.
                        let a = &mut r.borrow_mut().assigned;
                        let key = (tick.0, tick.1, seg.2);
                        let m = a.entry(key).or_default();
                        *m += diff;
                        if *m == 0 {
                            a.remove(&key);
                        }
                    })
                    .probe_with(&probe);
            }
        });

        if worker.index() == 0 {
            let source = shared.lock().ok().and_then(|mut s| s.take());
            // Paced replay waits on the clock anyway; otherwise read ahead on a thread.
            // A live source hands over each record as it comes, never in chunks.
            let source: Option<Box<dyn Iterator<Item = SourceItem>>> = match options.speed {
                _ if options.live.is_some() => {
                    source.map(|s| s as Box<dyn Iterator<Item = SourceItem>>)
                }
                Some(s) if s > 0.0 => source.map(|s| s as Box<dyn Iterator<Item = SourceItem>>),
                _ => source.map(prefetched),
            };
            let lateness = options.config.allowed_lateness_ms;
            let mut reader_counts = RejectCounts::default();
            let mut max_ms: u64 = 0;
            let mut first_event: Option<(i64, Instant)> = None;
            let cadence = options
                .config
                .segment
                .recluster_every_ms
                .is_some_and(|c| c > 0);
            let step_every = if cadence {
                STEP_EVERY_ADVANCES_WITH_CADENCE
            } else {
                STEP_EVERY_ADVANCES
            };
            // Each robot's last time, by id: the source is where robots get their ids.
            let mut last_t_ns: Vec<Option<i64>> = Vec::new();
            // Records wait here until the watermark (latest time less the lateness)
            // passes them, then enter the dataflow in time order at their own time.
            let mut buffer: BTreeMap<u64, Vec<(RobotId, Observation)>> = BTreeMap::new();
            let mut advances: u64 = 0;
            let mut release = |upto: u64,
                               buffer: &mut BTreeMap<u64, Vec<(RobotId, Observation)>>,
                               input: &mut InputHandleVec<u64, (RobotId, Observation)>,
                               worker: &mut timely::worker::Worker| {
                while let Some(entry) = buffer.first_entry() {
                    if *entry.key() > upto {
                        break;
                    }
                    let t = *entry.key();
                    let mut batch = entry.remove();
                    if t > *input.time() {
                        if options.sync_every_tick {
                            let before = handles.stats.borrow().reclusterings;
                            let tick_started = Instant::now();
                            input.advance_to(t);
                            // With a cadence the plan catches up with the input at every
                            // tick; in batch mode the segmenter holds its output back to
                            // the end, so waiting for the probe would never return.
                            if cadence {
                                worker.step_while(|| probe.less_than(input.time()));
                            } else {
                                worker.step();
                            }
                            let reclustered = handles.stats.borrow().reclusterings != before;
                            result.borrow_mut().ticks.push(TickTiming {
                                t_ms: t,
                                wall_ns: tick_started.elapsed().as_nanos() as u64,
                                reclustered,
                            });
                        } else {
                            input.advance_to(t);
                            // Let the dataflow catch up now and then, not at every tick.
                            advances += 1;
                            if advances.is_multiple_of(step_every) {
                                worker.step();
                            }
                        }
                    }
                    input.send_batch(&mut batch);
                }
            };
            let live = options.live.clone();
            let mut reported: Option<u64> = None;
            let mut watched: Option<u64> = None;
            let mut catch_up = CatchUp::default();
            let mut report_progress =
                |worker: &mut timely::worker::Worker, upto: u64, catch_up: &mut CatchUp| {
                    if let Some(sink) = &live {
                        // Progress crosses the pipeline's operators over several steps:
                        // step until the output has caught up (bounded, since a
                        // re-clustering on its thread may hold it back; the source's next
                        // idle poll steps again).
                        for _ in 0..LIVE_CATCH_UP_STEPS {
                            worker.step();
                            if !probe.less_equal(&upto) {
                                break;
                            }
                        }
                        let now = probe.with_frontier(|f| f.first().copied());
                        if now.is_some() && now != reported {
                            reported = now;
                            sink.progress(now);
                            catch_up.reached(now, Instant::now());
                        }
                    }
                };
            for item in source.into_iter().flatten() {
                let obs = match item {
                    SourceItem::Observation(o) => o,
                    SourceItem::Rejected(reason) => {
                        reader_counts.reject(&reason);
                        continue;
                    }
                    SourceItem::Frontier(t_ns) => {
                        // Nothing in the frontier's millisecond or before will come: the
                        // input moves past it, so that its revisions go out now, not when
                        // the next record comes.
                        let upto = u64::try_from(t_ns / 1_000_000).unwrap_or(0);
                        catch_up.moved(upto, Instant::now());
                        release(upto, &mut buffer, &mut input, worker);
                        if *input.time() <= upto {
                            input.advance_to(upto + 1);
                        }
                        report_progress(worker, *input.time() - 1, &mut catch_up);
                        continue;
                    }
                    SourceItem::Idle => {
                        worker.step_or_park(Some(LIVE_IDLE_PARK));
                        report_progress(worker, input.time().saturating_sub(1), &mut catch_up);
                        continue;
                    }
                };
                let t_ms = match u64::try_from(obs.t_ns / 1_000_000) {
                    Ok(t) => t,
                    Err(_) => {
                        reader_counts.reject(&RejectReason::Malformed {
                            what: "negative time stamp".into(),
                        });
                        continue;
                    }
                };
                // Records name objects by the hash of their names: a name whose hash
                // another name holds would be that other object, so it is refused.
                let admitted = admit_names(&mut handles.entities.borrow_mut(), &obs, MAX_NAMES);
                if let Err(reason) = admitted {
                    reader_counts.reject(&reason);
                    continue;
                }
                // A robot's own stream must move forward; skew between robots is what
                // the lateness allows for.
                let id = handles.robots.borrow_mut().intern(&obs.robot);
                if last_t_ns.len() <= id.index() {
                    last_t_ns.resize(id.index() + 1, None);
                }
                match last_t_ns[id.index()] {
                    Some(last) if obs.t_ns < last => {
                        reader_counts.reject(&RejectReason::TimeWentBackwards);
                        continue;
                    }
                    Some(last) if obs.t_ns == last => {
                        reader_counts.reject(&RejectReason::DuplicateTimestamp);
                        continue;
                    }
                    _ => {}
                }
                if t_ms < *input.time() {
                    reader_counts.reject(&RejectReason::Late);
                    continue;
                }
                last_t_ns[id.index()] = Some(obs.t_ns);
                if let Some(speed) = options.speed.filter(|s| *s > 0.0) {
                    let (t0, w0) = *first_event.get_or_insert((obs.t_ns, Instant::now()));
                    let due =
                        Duration::from_secs_f64(((obs.t_ns - t0) as f64 * 1e-9 / speed).max(0.0));
                    while w0.elapsed() < due {
                        worker.step_or_park(Some(due - w0.elapsed()));
                    }
                    if let Some(watch) = &options.watch {
                        let now = probe.with_frontier(|f| f.first().copied());
                        if now.is_some() && now != watched {
                            watched = now;
                            watch.progress(now);
                        }
                    }
                }
                buffer.entry(t_ms).or_default().push((id, obs));
                max_ms = max_ms.max(t_ms);
                // A live source says itself when records may enter.
                if options.live.is_none() {
                    release(
                        max_ms.saturating_sub(lateness),
                        &mut buffer,
                        &mut input,
                        worker,
                    );
                }
            }
            release(u64::MAX, &mut buffer, &mut input, worker);
            let mut r = result.borrow_mut();
            r.counts.merge(&reader_counts);
            r.catch_up = catch_up.done;
        }
        drop(input);
        while !probe.done() {
            worker.step_or_park(None);
        }
        if worker.index() == 0 {
            for sink in options.live.iter().chain(options.watch.iter()) {
                sink.progress(None);
            }
        }
        let mut r = std::mem::take(&mut *result.borrow_mut());
        let names = handles.robots.borrow();
        for ((robot, t_ns, cluster), m) in std::mem::take(&mut r.assigned) {
            let entity = names.name(robot).unwrap_or_default();
            for _ in 0..m.max(0) {
                r.exports.assignments.push(Assignment {
                    entity: entity.to_owned(),
                    t_ns,
                    cluster,
                });
            }
        }
        if worker.index() == 0 {
            r.plan = Some(handles.plan.borrow_mut().plan());
            r.stats = Some(handles.stats.borrow().clone());
        }
        (
            r.plan,
            (r.revisions, r.revision_count),
            r.counts,
            r.stats,
            r.exports,
            (r.ticks, r.catch_up),
        )
    })
    .map_err(|message| Error::Start {
        process: cluster
            .as_ref()
            .map_or_else(|| "timely".to_string(), |c| c.describe(c.process)),
        message,
    })?;
    // Every connection is up: timely returns from `execute` only then.
    drop(connecting);

    let mut out = RunOutput {
        plan: Plan::empty(),
        revisions: Vec::new(),
        revision_count: 0,
        counts: RejectCounts::default(),
        stats: SegmentStats::default(),
        wall: Duration::ZERO,
        exports: None,
        ticks: Vec::new(),
        catch_up: Histogram::default(),
        primary: false,
    };
    let mut exports = Exports::default();
    for (index, result) in guards.join().into_iter().enumerate() {
        let (plan, (revisions, revision_count), counts, stats, ex, (ticks, catch_up)) = result
            .map_err(|message| Error::Worker {
                worker: first_worker + index,
                message,
            })?;
        out.ticks.extend(ticks);
        out.catch_up.merge(&catch_up);
        // Only worker 0 returns a plan (see the module docs).
        if let Some(p) = plan {
            out.plan = p;
            out.primary = true;
        }
        if let Some(s) = stats {
            out.stats = s;
        }
        out.revisions.extend(revisions);
        out.revision_count += revision_count;
        out.counts.merge(&counts);
        exports.poses.extend(ex.poses);
        exports.percepts.extend(ex.percepts);
        exports.events.extend(ex.events);
        exports.coherences.extend(ex.coherences);
        exports.assignments.extend(ex.assignments);
    }
    out.revisions.sort_by_key(|r| r.t_ns);
    if export_requested {
        exports
            .poses
            .sort_by(|a, b| (&a.robot, a.t_ns).cmp(&(&b.robot, b.t_ns)));
        exports.percepts.sort_by(|a, b| {
            (&a.robot, a.t_ns, &a.object_id).cmp(&(&b.robot, b.t_ns, &b.object_id))
        });
        exports.events.sort_by(|a, b| {
            (a.t_ns, &a.observer, &a.subject).cmp(&(b.t_ns, &b.observer, &b.subject))
        });
        // A revision after the judgement it revises.
        exports.coherences.sort_by(|a, b| {
            (&a.robot, a.t_ns, a.hypothesis, a.revised).cmp(&(
                &b.robot,
                b.t_ns,
                b.hypothesis,
                b.revised,
            ))
        });
        exports
            .assignments
            .sort_by(|a, b| (&a.entity, a.t_ns).cmp(&(&b.entity, b.t_ns)));
        out.exports = Some(exports);
    }
    out.wall = started.elapsed();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::solve_threads;

    #[test]
    fn each_worker_solves_on_the_cores_it_has_to_itself() {
        // One worker on 2 cores keeps the configured 2; two share them, one each.
        assert_eq!(solve_threads(2, 2, 1), 2);
        assert_eq!(solve_threads(2, 2, 2), 1);
        // More workers than cores still solve, on one thread each.
        assert_eq!(solve_threads(2, 2, 4), 1);
        // Never more than configured, however many cores.
        assert_eq!(solve_threads(2, 16, 2), 2);
        assert_eq!(solve_threads(8, 16, 2), 8);
        assert_eq!(solve_threads(1, 1, 0), 1);
    }
}
