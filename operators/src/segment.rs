//! Segments every robot's observations into plan steps: spatio-temporal affinity over
//! the resampled trajectories in each window of event time, spectral clustering, and a
//! split where the recognised behaviour changes. The "detailed" refresh of the plan.
//!
//! Input is one stream of [`SegmentInput`]: robot poses, sightings of tracked objects
//! (boxes), events and coherences, all exchanged to worker 0 (one interacting group;
//! the key is a constant). Output is a differential collection of assignments
//! `((robot, t_ns), SegKey)` with `SegKey = (robot, start_ns, cluster)`:
//!
//! - every pose at time `t` is assigned at once, at `t`, to its robot's current last
//!   segment (the "sparse" per-tick update);
//! - at every re-clustering boundary `B` (multiples of `recluster_every_ms` of event
//!   time, or only when the input ends when it is `None`), once the frontier has passed
//!   `B`, everything seen so far is re-clustered and the assignments that changed are
//!   retracted and re-added at time `B`. The input's end is a boundary too.
//!
//! # Windows
//!
//! Clustering runs per window of `window_ms` of event time (default 300 s), counted
//! from the first robot tick; `None` makes the whole history one window. In a window
//! each trajectory is resampled to `N_T` samples, and in the window still filling, to
//! `N_T` times the part of the window that has passed, so the samples come at one rate
//! and the cost of a re-clustering is bounded by one window's, however long the run.
//! A window whose every clustered input has arrived (the frontier passed its end) is
//! clustered for the last time and kept: later re-clusterings cluster only the windows
//! after it. Its result is the same as clustering it afresh, so the final revision
//! still equals one batch over the whole log, and the plan at a boundary equals a fresh
//! run over the observations up to it (tests hold both). An input that arrives for a
//! kept window after all reopens it and every window after it.
//!
//! Windows are joined by their robots: a window's cluster continues the class of the
//! previous window that most robots move from straight into it at the edge (one to
//! one); other clusters start new classes. Steps are then cut where a robot's class or
//! behaviour changes, over the whole history.
//!
//! # A thread per re-clustering
//!
//! A boundary's re-clustering has three parts: [`Segmenter::begin_recluster`] makes
//! each open window's problem (samples and event links), [`Reclustering::solve`] runs
//! the spectral clustering and touches no segmenter state, and
//! [`Segmenter::finish_recluster`] applies the result. The operator runs `solve` on a
//! thread and holds the boundary's capability meanwhile; it takes no input until the
//! result is back (a `SyncActivator` wakes the worker), so the output is that of
//! [`Segmenter::recluster`], while the operators before it go on with later ticks.
//!
//! Cluster ids stay stable across re-clusterings: new classes are matched to old ids
//! by the number of observations they share (greedy, largest overlap first), and a new
//! class with no match gets a fresh id. Ties are broken by label and id, so the result
//! depends only on the data, never on arrival order or worker count.
//!
//! Reconstructed choices (each a [`SegmentParams`] field): the window and its length;
//! observations take the label of the nearest sample (in time) of their own entity;
//! cluster runs and behaviour runs shorter than `min_step_ticks` are merged into the
//! preceding run; the behaviour of a tick is the hypothesis most often coherent within
//! `behaviour_window_ticks` of it.

use std::borrow::Cow;
use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::rc::Rc;
use std::time::Instant;

use timely::dataflow::channels::pact::Exchange;
use timely::dataflow::operators::generic::Operator;
use timely::dataflow::operators::Capability;
use timely::dataflow::StreamVec;

use jointplan_schemas::{Coherence, Event, Hypothesis, ObjectKind, Percept, PoseRecord};
use serde::{Deserialize, Serialize};

use crate::resample::resample;
use crate::spectral::{self, Clustering, EventLink, Sample, SpectralParams};

/// A plan step's identity: robot, start time (ns) and cluster id.
pub type SegKey = (String, i64, u32);

/// A robot tick: `(robot, t_ns)`.
pub type Tick = (String, i64);

/// An assignment update: `((robot, t_ns), segment)` and its difference.
pub type AssignmentUpdate = ((Tick, SegKey), isize);

/// An assignment update as a differential `(data, time, diff)` triple.
pub type AssignmentTriple = ((Tick, SegKey), u64, isize);

/// What the segmenter consumes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum SegmentInput {
    /// A robot pose.
    Pose(PoseRecord),
    /// A sighting of a tracked object.
    Object(Percept),
    /// A tagged event.
    Event(Event),
    /// A coherence.
    Coherence(Coherence),
}

/// Parameters of segmentation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SegmentParams {
    /// Re-cluster every this many ms of event time; `None` re-clusters only at the end.
    pub recluster_every_ms: Option<u64>,
    /// Cluster per window of this many ms of event time, counted from the first robot
    /// tick; `None` clusters the whole history as one window. Reconstructed: 300 000,
    /// longer than a typical demonstration (which then is one window, as in the
    /// original method), short enough to bound the cost of live re-clustering of long
    /// runs. See the module docs.
    pub window_ms: Option<u64>,
    /// `N_T`: samples per trajectory (confirmed: 100); with windows, per trajectory
    /// through a whole window.
    pub n_t: usize,
    /// Spectral clustering parameters.
    pub spectral: SpectralParams,
    /// Split cluster runs where the recognised behaviour changes.
    pub refine_by_behaviour: bool,
    /// Half-width, in ticks, of the window over which coherences are counted to name
    /// a tick's behaviour.
    pub behaviour_window_ticks: usize,
    /// Runs shorter than this many ticks are merged into the preceding run.
    pub min_step_ticks: usize,
    /// Object kinds tracked as clustered entities besides the robots.
    pub object_entities: Vec<ObjectKind>,
}

impl Default for SegmentParams {
    fn default() -> Self {
        Self {
            recluster_every_ms: Some(5_000),
            window_ms: Some(300_000),
            n_t: 100,
            spectral: SpectralParams::default(),
            refine_by_behaviour: true,
            behaviour_window_ticks: 3,
            min_step_ticks: 6,
            object_entities: vec![ObjectKind::Box],
        }
    }
}

/// Counters of the segmenter's work.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SegmentStats {
    /// Re-clusterings run.
    pub reclusterings: u64,
    /// Wall time spent re-clustering, ns.
    pub recluster_wall_ns: u64,
    /// Clusters found by the last re-clustering.
    pub last_k: usize,
    /// Samples clustered by the last re-clustering.
    pub last_samples: usize,
    /// Assignment updates emitted.
    pub updates: u64,
    /// Windows whose clustering is kept because no input can change them any more.
    pub windows_kept: u64,
    /// Kept windows reopened because an input arrived for them after all.
    pub windows_reopened: u64,
}

#[derive(Debug, Default)]
struct RobotTrack {
    /// Poses `(t_ns, x, y)`, in time order.
    ticks: Vec<(i64, f64, f64)>,
    /// Coherences of each tick, aligned with `ticks`.
    rows: Vec<[bool; 5]>,
    /// Coherences that arrived before their tick's pose.
    early: BTreeMap<i64, [bool; 5]>,
    /// The segment each tick is assigned to, `(start_ns, cluster)`, aligned with `ticks`.
    assigned: Vec<(i64, u32)>,
    /// The class of each tick of a kept window: a prefix of `ticks`.
    classes: Vec<u32>,
}

/// A window of event time: the ticks, sightings and events it holds.
#[derive(Clone, Copy, Debug)]
struct Window {
    index: i64,
    /// Origin of the samples' time.
    origin_ns: i64,
    /// Inputs at or after this time belong to the window...
    start_ns: i64,
    /// ...and before this one.
    end_ns: i64,
    /// The last event-time ms the window holds; `None` for the whole history.
    end_ms: Option<i64>,
    /// Its length, to scale the samples of trajectories that cover part of it.
    len_ns: Option<i64>,
}

impl Window {
    fn whole(origin_ns: i64) -> Self {
        Self {
            index: 0,
            origin_ns,
            start_ns: i64::MIN,
            end_ns: i64::MAX,
            end_ms: None,
            len_ns: None,
        }
    }

    /// Window `i` of `w` ms from `t0` ms holds event-time ms `[t0 + i w, t0 + (i + 1) w)`.
    fn of(i: i64, w: i64, t0: i64) -> Self {
        let ns = |m: i64| m.saturating_mul(1_000_000);
        let start = t0.saturating_add(i.saturating_mul(w));
        Self {
            index: i,
            origin_ns: ns(start),
            start_ns: ns(start),
            end_ns: ns(start.saturating_add(w)),
            end_ms: Some(start.saturating_add(w) - 1),
            len_ns: Some(ns(w)),
        }
    }

    /// The part of a time-sorted slice inside the window.
    fn slice<'a, T>(&self, items: &'a [T], t: impl Fn(&T) -> i64) -> (usize, &'a [T]) {
        let lo = items.partition_point(|x| t(x) < self.start_ns);
        let hi = items.partition_point(|x| t(x) < self.end_ns);
        (lo, &items[lo..hi.max(lo)])
    }
}

/// Event-time ms of a time stamp, as timely times are.
fn ms_of(t_ns: i64) -> i64 {
    t_ns.div_euclid(1_000_000)
}

/// The window (of `w` ms from `t0` ms) holding time `t_ns`.
fn window_of(t_ns: i64, w: i64, t0: i64) -> i64 {
    (ms_of(t_ns) - t0).div_euclid(w)
}

/// A point of a trajectory: `(t_ns, x, y)`.
type Point = (i64, f64, f64);

/// A window whose clustering is kept.
#[derive(Clone, Copy, Debug)]
struct Frozen {
    index: i64,
    start_ns: i64,
    /// The first class the window's clustering allocated.
    class_start: u32,
}

/// One window's clustering: per robot, the index of its first tick in the window and
/// the labels of its ticks there.
type WindowLabels = Vec<(String, usize, Vec<u32>)>;

/// One window's clustering problem (made by the segmenter, solved anywhere).
#[derive(Debug)]
struct WindowProblem {
    window: Window,
    samples: Vec<Sample>,
    links: Vec<EventLink>,
    robots: Vec<RobotSamples>,
}

/// A robot's ticks in a window and its entity's samples there.
#[derive(Debug)]
struct RobotSamples {
    robot: String,
    /// Index of its first tick in the window.
    first: usize,
    /// Times of its ticks in the window.
    ticks: Vec<i64>,
    /// Index of its entity's first sample.
    offset: usize,
    /// Times of its entity's samples.
    sample_times: Vec<i64>,
}

impl WindowProblem {
    /// Each robot tick takes the label of its entity's nearest sample.
    fn labels(self, clustering: &Clustering) -> WindowLabels {
        self.robots
            .into_iter()
            .map(|r| {
                let labels = r
                    .ticks
                    .iter()
                    .map(|&t| {
                        let i = nearest_index(&r.sample_times, t);
                        clustering.labels.get(r.offset + i).copied().unwrap_or(0)
                    })
                    .collect();
                (r.robot, r.first, labels)
            })
            .collect()
    }
}

/// A re-clustering in progress: the problems of the windows not kept, made by
/// [`Segmenter::begin_recluster`]. [`Reclustering::solve`] is the costly part and
/// touches no segmenter state, so it may run on another thread while the segmenter
/// waits; [`Segmenter::finish_recluster`] applies its result.
#[derive(Debug)]
pub struct Reclustering {
    horizon_ms: Option<i64>,
    windows: Vec<WindowProblem>,
    spectral: SpectralParams,
    wall_ns: u64,
}

/// The clusterings of a [`Reclustering`]'s windows, from [`Reclustering::solve`].
#[derive(Debug)]
pub struct Solved {
    clusterings: Vec<Clustering>,
    wall_ns: u64,
}

impl Reclustering {
    /// Clusters every window.
    pub fn solve(&self) -> Solved {
        let started = Instant::now();
        let clusterings = self
            .windows
            .iter()
            .map(|w| spectral::cluster(&w.samples, &w.links, &self.spectral))
            .collect();
        Solved {
            clusterings,
            wall_ns: started.elapsed().as_nanos() as u64,
        }
    }
}

/// The event links of earlier re-clusterings. Events only ever arrive, so while the
/// entities (and their order) and the time origin stay the same, the links of the
/// events seen before are unchanged and only the new events need linking.
#[derive(Debug, Default)]
struct LinkCache {
    entities: Vec<String>,
    t0: i64,
    events_linked: usize,
    links: Vec<EventLink>,
}

/// The segmentation state: everything seen so far, and the assignment last emitted.
#[derive(Debug)]
pub struct Segmenter {
    params: SegmentParams,
    robots: BTreeMap<String, RobotTrack>,
    objects: BTreeMap<String, Vec<(i64, f64, f64)>>,
    events: Vec<Event>,
    link_cache: LinkCache,
    last_segment: HashMap<String, SegKey>,
    next_cluster: u32,
    /// Windows whose clustering is kept, in time order.
    frozen: Vec<Frozen>,
    /// The next class a window's clustering allocates after the kept windows.
    next_class: u32,
    stats: SegmentStats,
}

impl Segmenter {
    /// A new segmenter.
    pub fn new(params: SegmentParams) -> Self {
        Self {
            params,
            robots: BTreeMap::new(),
            objects: BTreeMap::new(),
            events: Vec::new(),
            link_cache: LinkCache::default(),
            last_segment: HashMap::new(),
            next_cluster: 0,
            frozen: Vec::new(),
            next_class: 0,
            stats: SegmentStats::default(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &SegmentParams {
        &self.params
    }

    /// Work counters.
    pub fn stats(&self) -> &SegmentStats {
        &self.stats
    }

    /// Consumes one input (in time order), pushing the per-tick assignment updates.
    pub fn push(&mut self, input: SegmentInput, out: &mut Vec<AssignmentUpdate>) {
        match &input {
            SegmentInput::Pose(p) => self.reopen(p.t_ns),
            SegmentInput::Object(o) => self.reopen(o.t_ns),
            SegmentInput::Event(e) => self.reopen(e.t_ns),
            SegmentInput::Coherence(_) => {}
        }
        match input {
            SegmentInput::Pose(p) => {
                let track = self.robots.entry(p.robot.clone()).or_default();
                if track.ticks.last().is_some_and(|last| last.0 >= p.t_ns) {
                    return;
                }
                track.ticks.push((p.t_ns, p.x, p.y));
                track
                    .rows
                    .push(track.early.remove(&p.t_ns).unwrap_or_default());
                let key = match self.last_segment.get(&p.robot) {
                    Some(k) => k.clone(),
                    None => {
                        let k = (p.robot.clone(), p.t_ns, self.next_cluster);
                        self.next_cluster += 1;
                        self.last_segment.insert(p.robot.clone(), k.clone());
                        k
                    }
                };
                track.assigned.push((key.1, key.2));
                out.push((((p.robot, p.t_ns), key), 1));
                self.stats.updates += 1;
            }
            SegmentInput::Object(o) => {
                if self.params.object_entities.contains(&o.kind) && o.in_view {
                    self.objects
                        .entry(o.object_id)
                        .or_default()
                        .push((o.t_ns, o.x, o.y));
                }
            }
            SegmentInput::Event(e) => {
                if self.events.last().is_none_or(|last| last.t_ns <= e.t_ns) {
                    self.events.push(e);
                } else {
                    // Out of time order: keep the list sorted, and link afresh.
                    let at = self.events.partition_point(|x| x.t_ns <= e.t_ns);
                    self.events.insert(at, e);
                    self.link_cache = LinkCache::default();
                }
            }
            SegmentInput::Coherence(c) => {
                let track = self.robots.entry(c.robot).or_default();
                let row = match track.ticks.binary_search_by_key(&c.t_ns, |t| t.0) {
                    Ok(i) => &mut track.rows[i],
                    Err(_) => track.early.entry(c.t_ns).or_default(),
                };
                row[c.hypothesis.index()] = c.coherent;
            }
        }
    }

    /// Windows are counted from the first robot tick's ms.
    fn origin_ms(&self) -> Option<i64> {
        self.robots
            .values()
            .filter_map(|r| r.ticks.first().map(|t| ms_of(t.0)))
            .min()
    }

    /// Reopens the kept windows from the one holding `t_ns` on. Clustered inputs come
    /// in time order and windows are kept only once later inputs are promised, so this
    /// is a guard: it keeps the result that of the data, whatever the order.
    fn reopen(&mut self, t_ns: i64) {
        let (Some(w), Some(last)) = (self.params.window_ms.filter(|&w| w > 0), self.frozen.last())
        else {
            return;
        };
        let Some(t0) = self.origin_ms() else {
            return;
        };
        let i = window_of(t_ns, w as i64, t0);
        if i > last.index {
            return;
        }
        let k = self.frozen.partition_point(|f| f.index < i);
        let first = self.frozen[k];
        self.frozen.truncate(k);
        self.next_class = first.class_start;
        for track in self.robots.values_mut() {
            let keep = track.ticks.partition_point(|t| t.0 < first.start_ns);
            track.classes.truncate(keep);
        }
        self.stats.windows_reopened += 1;
    }

    /// The clustering problem of one window: every entity's part of it resampled, its
    /// events linked, and what maps the samples' labels back to the robots' ticks.
    fn prepare_window(&mut self, window: &Window) -> WindowProblem {
        let secs = |t: i64| (t - window.origin_ns) as f64 * 1e-9;
        let n_t = self.params.n_t;
        // Samples per trajectory: N_T in a window that is over; in the window still
        // filling, N_T times the part of it that has passed (the newest robot tick),
        // so its clustering grows with it instead of costing a whole window's at once.
        let n = match window.len_ns {
            Some(len) if len > 0 => {
                let newest = self
                    .robots
                    .values()
                    .filter_map(|r| window.slice(&r.ticks, |t| t.0).1.last().map(|t| t.0))
                    .max()
                    .unwrap_or(window.start_ns);
                let passed = (newest - window.start_ns) as f64 / len as f64;
                ((n_t as f64 * passed).ceil() as usize).clamp(2.min(n_t), n_t)
            }
            _ => n_t,
        };
        let samples_for = |_: &[(i64, f64, f64)]| n;

        // Entities: robots first, then tracked objects.
        let mut entity_index: HashMap<&str, u32> = HashMap::new();
        let mut entity_names: Vec<&str> = Vec::new();
        let mut samples = Vec::new();
        let mut sample_times: Vec<Vec<i64>> = Vec::new();
        let mut sample_offset = Vec::new();
        let mut robot_ticks: Vec<(&str, usize, &[Point])> = Vec::new();
        // Robot ticks are in time order (`push` keeps them so); sightings may not be.
        let objects: Vec<(&String, Cow<'_, [Point]>)> = self
            .objects
            .iter()
            .map(|(n, o)| {
                if o.windows(2).all(|w| w[0].0 <= w[1].0) {
                    (n, Cow::Borrowed(o.as_slice()))
                } else {
                    let mut sorted = o.clone();
                    sorted.sort_by_key(|s| s.0);
                    (n, Cow::Owned(sorted))
                }
            })
            .collect();
        for (name, track, is_robot) in self
            .robots
            .iter()
            .map(|(n, r)| (n, r.ticks.as_slice(), true))
            .chain(objects.iter().map(|(n, o)| (*n, o.as_ref(), false)))
        {
            let (first, part) = window.slice(track, |s| s.0);
            let rs = resample(part, samples_for(part));
            if rs.is_empty() {
                continue;
            }
            if is_robot {
                robot_ticks.push((name.as_str(), first, part));
            }
            let e = sample_times.len() as u32;
            entity_index.insert(name.as_str(), e);
            entity_names.push(name.as_str());
            sample_offset.push(samples.len());
            sample_times.push(rs.iter().map(|s| s.0).collect());
            samples.extend(rs.iter().map(|&(t, x, y)| Sample {
                entity: e,
                x,
                y,
                t: secs(t),
            }));
        }
        // Events only ever arrive, in time order: while the window's entities and
        // origin stay the same, the links made before are kept and only new events
        // are linked.
        let (events_from, events) = window.slice(&self.events, |e| e.t_ns);
        let events_to = events_from + events.len();
        let cache = &mut self.link_cache;
        if cache.t0 != window.origin_ns
            || cache.events_linked < events_from
            || cache.events_linked > events_to
            || cache.entities.len() != entity_names.len()
            || cache
                .entities
                .iter()
                .zip(&entity_names)
                .any(|(a, b)| a != b)
        {
            cache.entities = entity_names.iter().map(|n| (*n).to_string()).collect();
            cache.t0 = window.origin_ns;
            cache.events_linked = events_from;
            cache.links.clear();
        }
        cache.links.extend(
            self.events[cache.events_linked..events_to]
                .iter()
                .filter_map(|ev| {
                    let a = *entity_index.get(ev.observer.as_str())?;
                    let b = *entity_index.get(ev.subject.as_str())?;
                    Some(EventLink {
                        a,
                        b,
                        t: secs(ev.t_ns),
                        importance: ev.importance,
                    })
                }),
        );
        cache.events_linked = events_to;
        let robots = robot_ticks
            .into_iter()
            .map(|(name, first, ticks)| {
                let e = entity_index[name] as usize;
                RobotSamples {
                    robot: name.to_string(),
                    first,
                    ticks: ticks.iter().map(|t| t.0).collect(),
                    offset: sample_offset[e],
                    sample_times: std::mem::take(&mut sample_times[e]),
                }
            })
            .collect();
        WindowProblem {
            window: *window,
            samples,
            links: cache.links.clone(),
            robots,
        }
    }

    /// Turns one window's labels into classes, appended to `open`. A label continues
    /// the class of the previous window that most robots move from, at the window's
    /// edge, straight into it (one to one, most robots first, then the lower class and
    /// label); other labels get new classes from `next_class`, in label order. Returns
    /// the next free class. The whole history's labels are its classes.
    fn stitch(
        &self,
        window: &Window,
        labels: WindowLabels,
        mut next_class: u32,
        open: &mut BTreeMap<String, Vec<u32>>,
    ) -> u32 {
        if window.len_ns.is_none() {
            for (robot, _, l) in labels {
                open.entry(robot).or_default().extend(l);
            }
            return next_class;
        }
        let previous_start = window.start_ns.saturating_sub(window.len_ns.unwrap_or(0));
        let mut moves: BTreeMap<(u32, u32), u64> = BTreeMap::new();
        for (robot, first, l) in &labels {
            let (Some(track), Some(&label), Some(before)) =
                (self.robots.get(robot), l.first(), first.checked_sub(1))
            else {
                continue;
            };
            if track.ticks[before].0 < previous_start {
                continue;
            }
            let class = match before.checked_sub(track.classes.len()) {
                None => track.classes.get(before).copied(),
                Some(i) => open.get(robot).and_then(|o| o.get(i).copied()),
            };
            if let Some(class) = class {
                *moves.entry((class, label)).or_default() += 1;
            }
        }
        let mut moves: Vec<((u32, u32), u64)> = moves.into_iter().collect();
        moves.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut class_of: BTreeMap<u32, u32> = BTreeMap::new();
        let mut continued: std::collections::HashSet<u32> = Default::default();
        for ((class, label), _) in moves {
            if !class_of.contains_key(&label) && continued.insert(class) {
                class_of.insert(label, class);
            }
        }
        let mut fresh: Vec<u32> = labels
            .iter()
            .flat_map(|(_, _, l)| l.iter().copied())
            .filter(|l| !class_of.contains_key(l))
            .collect();
        fresh.sort_unstable();
        fresh.dedup();
        for label in fresh {
            class_of.insert(label, next_class);
            next_class += 1;
        }
        for (robot, _, l) in labels {
            open.entry(robot)
                .or_default()
                .extend(l.iter().map(|l| class_of[l]));
        }
        next_class
    }

    /// Re-clusters everything seen so far and pushes the assignment changes.
    ///
    /// `horizon_ms`: every clustered input (pose, tracked object, event) still to come
    /// has an event time after this many ms, so windows that end before it are
    /// complete and their clustering is kept. `None` keeps nothing (the input's end).
    pub fn recluster(&mut self, horizon_ms: Option<i64>, out: &mut Vec<AssignmentUpdate>) {
        if let Some(job) = self.begin_recluster(horizon_ms) {
            let solved = job.solve();
            self.finish_recluster(job, solved, out);
        }
    }

    /// The first part of [`Segmenter::recluster`]: the clustering problems of the
    /// windows not kept (`None` before the first robot tick). No input may be pushed
    /// before [`Segmenter::finish_recluster`].
    pub fn begin_recluster(&mut self, horizon_ms: Option<i64>) -> Option<Reclustering> {
        let started = Instant::now();
        let first_ns = self
            .robots
            .values()
            .filter_map(|r| r.ticks.first().map(|t| t.0))
            .min()?;
        let last_ns = self
            .robots
            .values()
            .filter_map(|r| r.ticks.last().map(|t| t.0))
            .max()
            .unwrap_or(first_ns);

        // The windows to cluster: those not kept from earlier re-clusterings.
        let windows: Vec<Window> = match self.params.window_ms.filter(|&w| w > 0) {
            None => vec![Window::whole(first_ns)],
            Some(w) => {
                let w = w as i64;
                let from = self.frozen.last().map_or(0, |f| f.index + 1);
                let t0 = ms_of(first_ns);
                (from..=window_of(last_ns, w, t0))
                    .map(|i| Window::of(i, w, t0))
                    .collect()
            }
        };
        let windows = windows.iter().map(|w| self.prepare_window(w)).collect();
        Some(Reclustering {
            horizon_ms,
            windows,
            spectral: self.params.spectral,
            wall_ns: started.elapsed().as_nanos() as u64,
        })
    }

    /// The last part of [`Segmenter::recluster`]: applies the clusterings, keeps the
    /// windows that are complete, and pushes the assignment changes.
    pub fn finish_recluster(
        &mut self,
        job: Reclustering,
        solved: Solved,
        out: &mut Vec<AssignmentUpdate>,
    ) {
        let started = Instant::now();
        let horizon_ms = job.horizon_ms;
        // Classes of the ticks of windows not kept, per robot.
        let mut open: BTreeMap<String, Vec<u32>> = BTreeMap::new();
        let mut next_class = self.next_class;
        for (problem, clustering) in job.windows.into_iter().zip(&solved.clusterings) {
            self.stats.last_k = clustering.k;
            self.stats.last_samples = problem.samples.len();
            let window = problem.window;
            let labels = problem.labels(clustering);
            next_class = self.stitch(&window, labels, next_class, &mut open);
            let complete = match (horizon_ms, window.end_ms) {
                (Some(h), Some(end)) => end <= h,
                _ => false,
            };
            if complete {
                for (robot, classes) in std::mem::take(&mut open) {
                    if let Some(track) = self.robots.get_mut(&robot) {
                        track.classes.extend(classes);
                    }
                }
                self.frozen.push(Frozen {
                    index: window.index,
                    start_ns: window.start_ns,
                    class_start: self.next_class,
                });
                self.next_class = next_class;
                self.stats.windows_kept += 1;
            }
        }

        // Raw labels per robot tick: the class of its window's clustering.
        let robot_names: Vec<String> = self.robots.keys().cloned().collect();
        let mut raw: Vec<(String, Vec<u32>)> = Vec::new();
        for name in robot_names {
            let track = &self.robots[&name];
            let mut labels = track.classes.clone();
            if let Some(rest) = open.remove(&name) {
                labels.extend(rest);
            }
            labels.resize(track.ticks.len(), u32::MAX);
            raw.push((name, labels));
        }

        // Stable ids: match labels to the ids they overlap most.
        let mut overlap: BTreeMap<(u32, u32), u64> = BTreeMap::new();
        for (robot, labels) in &raw {
            let track = &self.robots[robot];
            // Counted by runs: labels and ids change seldom from one tick to the next.
            let mut run: Option<((u32, u32), u64)> = None;
            for (&label, old) in labels.iter().zip(&track.assigned) {
                match &mut run {
                    Some((key, count)) if *key == (label, old.1) => *count += 1,
                    _ => {
                        if let Some((key, count)) = run.replace(((label, old.1), 1)) {
                            *overlap.entry(key).or_default() += count;
                        }
                    }
                }
            }
            if let Some((key, count)) = run {
                *overlap.entry(key).or_default() += count;
            }
        }
        let mut pairs: Vec<((u32, u32), u64)> = overlap.into_iter().collect();
        pairs.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut stable: HashMap<u32, u32> = HashMap::new();
        let mut taken: std::collections::HashSet<u32> = std::collections::HashSet::new();
        for ((label, old), _) in pairs {
            if stable.contains_key(&label) || taken.contains(&old) {
                continue;
            }
            stable.insert(label, old);
            taken.insert(old);
        }
        let mut fresh: Vec<u32> = Vec::new();
        for (_, labels) in &raw {
            // Once per run of equal labels.
            let mut last = None;
            for &l in labels {
                if last != Some(l) && !stable.contains_key(&l) {
                    fresh.push(l);
                }
                last = Some(l);
            }
        }
        fresh.sort_unstable();
        fresh.dedup();
        for label in fresh {
            stable.insert(label, self.next_cluster);
            self.next_cluster += 1;
        }

        // Segments per robot, and the differences against what was emitted.
        let min_run = self.params.min_step_ticks.max(1);
        for (robot, labels) in raw {
            let Some(track) = self.robots.get_mut(&robot) else {
                continue;
            };
            let mut clusters: Vec<u32> = labels
                .iter()
                .map(|l| stable.get(l).copied().unwrap_or(0))
                .collect();
            merge_short_runs(&mut clusters, min_run);
            let behaviour = if self.params.refine_by_behaviour {
                let mut b = behaviour_labels(track, self.params.behaviour_window_ticks);
                merge_short_runs(&mut b, min_run);
                b
            } else {
                vec![0; clusters.len()]
            };
            let mut start = 0usize;
            let mut last_key = None;
            for i in 0..track.ticks.len() {
                if i > 0 && (clusters[i] != clusters[i - 1] || behaviour[i] != behaviour[i - 1]) {
                    start = i;
                }
                let key = (track.ticks[start].0, clusters[i]);
                let old = track.assigned[i];
                if old != key {
                    let at = (robot.clone(), track.ticks[i].0);
                    out.push(((at.clone(), (robot.clone(), old.0, old.1)), -1));
                    out.push(((at, (robot.clone(), key.0, key.1)), 1));
                    self.stats.updates += 1;
                    track.assigned[i] = key;
                }
                last_key = Some(key);
            }
            if let Some((start_ns, cluster)) = last_key {
                self.last_segment
                    .insert(robot.clone(), (robot, start_ns, cluster));
            }
        }
        self.stats.reclusterings += 1;
        self.stats.recluster_wall_ns +=
            job.wall_ns + solved.wall_ns + started.elapsed().as_nanos() as u64;
    }
}

/// Index of the time in a sorted slice nearest to `t` (earlier one on ties).
fn nearest_index(times: &[i64], t: i64) -> usize {
    match times.binary_search(&t) {
        Ok(i) => i,
        Err(0) => 0,
        Err(i) if i >= times.len() => times.len().saturating_sub(1),
        Err(i) => {
            if t - times[i - 1] <= times[i] - t {
                i - 1
            } else {
                i
            }
        }
    }
}

/// Replaces runs shorter than `min_run` by the value of the preceding run (the first
/// run, if short, by the following one).
pub fn merge_short_runs(values: &mut [u32], min_run: usize) {
    if values.is_empty() || min_run <= 1 {
        return;
    }
    // On the runs themselves, `(value, length)`: a merged run joins its neighbours of
    // the same value, so the list is always the runs of the values it stands for.
    let mut runs: Vec<(u32, usize)> = Vec::new();
    for &v in values.iter() {
        match runs.last_mut() {
            Some((value, len)) if *value == v => *len += 1,
            _ => runs.push((v, 1)),
        }
    }
    while runs.len() > 1 {
        // Merge the shortest short run first, so results do not depend on scan order.
        let Some((idx, _)) = runs
            .iter()
            .enumerate()
            .filter(|(_, r)| r.1 < min_run)
            .min_by_key(|(i, r)| (r.1, *i))
        else {
            break;
        };
        let fill = if idx == 0 { runs[1].0 } else { runs[idx - 1].0 };
        runs[idx].0 = fill;
        if runs.get(idx + 1).is_some_and(|r| r.0 == fill) {
            runs[idx].1 += runs[idx + 1].1;
            runs.remove(idx + 1);
        }
        if idx > 0 && runs[idx - 1].0 == fill {
            runs[idx - 1].1 += runs[idx].1;
            runs.remove(idx);
        }
    }
    let mut at = 0;
    for (value, len) in runs {
        values[at..at + len].fill(value);
        at += len;
    }
}

/// Per tick: the index of the hypothesis most often coherent within `w` ticks.
/// Ties prefer Push, Approach, Dock, Search, then Idle; ticks with no coherent
/// hypothesis nearby keep the previous tick's behaviour.
fn behaviour_labels(track: &RobotTrack, w: usize) -> Vec<u32> {
    const PRIORITY: [Hypothesis; 5] = [
        Hypothesis::Push,
        Hypothesis::Approach,
        Hypothesis::Dock,
        Hypothesis::Search,
        Hypothesis::Idle,
    ];
    let rows = &track.rows;
    let n = rows.len();
    let mut prefix = vec![[0u32; 5]; n + 1];
    for i in 0..n {
        for h in 0..5 {
            prefix[i + 1][h] = prefix[i][h] + u32::from(rows[i][h]);
        }
    }
    let mut out = Vec::with_capacity(n);
    let mut prev = Hypothesis::Idle.index() as u32;
    for i in 0..n {
        let lo = i.saturating_sub(w);
        let hi = (i + w + 1).min(n);
        let mut best: Option<(u32, Hypothesis)> = None;
        for h in PRIORITY {
            let c = prefix[hi][h.index()] - prefix[lo][h.index()];
            if c > 0 && best.is_none_or(|(bc, _)| c > bc) {
                best = Some((c, h));
            }
        }
        if let Some((_, h)) = best {
            prev = h.index() as u32;
        }
        out.push(prev);
    }
    out
}

/// Runs the [`Segmenter`] as an operator (see the module docs for its time semantics).
/// `stats` is updated after every re-clustering.
pub fn segment<'scope>(
    input: StreamVec<'scope, u64, SegmentInput>,
    params: SegmentParams,
    stats: Rc<RefCell<SegmentStats>>,
) -> StreamVec<'scope, u64, AssignmentTriple> {
    let cadence = params.recluster_every_ms.filter(|&c| c > 0);
    let scope = input.scope();
    input.unary_frontier(
        Exchange::new(|_: &SegmentInput| 0u64),
        "Segment",
        move |_cap, info| {
            let mut seg = Segmenter::new(params);
            let mut pending: BTreeMap<u64, (Capability<u64>, Vec<SegmentInput>)> = BTreeMap::new();
            let mut boundaries: BTreeMap<u64, Capability<u64>> = BTreeMap::new();
            let mut final_cap: Option<Capability<u64>> = None;
            let mut dirty = false;
            let mut out: Vec<AssignmentUpdate> = Vec::new();
            // The re-clustering of a boundary, solved on a thread while the rest of
            // the dataflow goes on; this operator takes no input until it is back.
            let mut in_flight: Option<InFlight> = None;
            // Made here, on the worker's thread: it wakes this thread.
            let activator = scope.worker().sync_activator_for(info.address.to_vec());
            move |(input, frontier), output| {
                input.for_each_stamp(|cap, data| {
                    let (Some(&t), Some(owned)) =
                        (cap.least(), cap.retain_least(output.output_index()))
                    else {
                        return;
                    };
                    match cadence {
                        Some(every) => {
                            let b = t.div_ceil(every).saturating_mul(every);
                            boundaries.entry(b).or_insert_with(|| owned.delayed(&b));
                        }
                        None => {
                            if final_cap.as_ref().is_none_or(|c| *c.time() < t) {
                                final_cap = Some(owned.delayed(&t));
                            }
                        }
                    }
                    let e = pending.entry(t).or_insert_with(|| (owned, Vec::new()));
                    for d in data {
                        e.1.append(d);
                    }
                });
                loop {
                    if let Some(flight) = in_flight.take() {
                        let (job, solved) = match flight.result.try_recv() {
                            Ok(result) => result,
                            Err(std::sync::mpsc::TryRecvError::Empty) => {
                                in_flight = Some(flight);
                                break;
                            }
                            // The thread ended without a result: it panicked.
                            Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                                match flight.thread.join() {
                                    Err(e) => std::panic::resume_unwind(e),
                                    Ok(()) => unreachable!("the thread sends before it ends"),
                                }
                            }
                        };
                        seg.finish_recluster(job, solved, &mut out);
                        *stats.borrow_mut() = seg.stats().clone();
                        let b = *flight.cap.time();
                        if !out.is_empty() {
                            output
                                .session(&flight.cap)
                                .give_iterator(out.drain(..).map(|(d, r)| (d, b, r)));
                        }
                    }
                    let next_data = pending
                        .first_key_value()
                        .map(|(t, _)| *t)
                        .filter(|t| !frontier.less_equal(t));
                    let next_boundary = boundaries
                        .first_key_value()
                        .map(|(b, _)| *b)
                        .filter(|b| !frontier.less_equal(b));
                    match (next_data, next_boundary) {
                        (Some(t), b) if b.is_none_or(|b| t <= b) => {
                            let Some((cap, mut records)) = pending.remove(&t) else {
                                break;
                            };
                            sort_inputs(&mut records);
                            for r in records {
                                seg.push(r, &mut out);
                            }
                            dirty = true;
                            if !out.is_empty() {
                                output
                                    .session(&cap)
                                    .give_iterator(out.drain(..).map(|(d, r)| (d, t, r)));
                            }
                        }
                        (_, Some(b)) => {
                            let Some(cap) = boundaries.remove(&b) else {
                                break;
                            };
                            if !dirty {
                                continue;
                            }
                            dirty = false;
                            if let Some(job) = seg.begin_recluster(i64::try_from(b).ok()) {
                                let activator = activator.clone();
                                let (send, result) = std::sync::mpsc::sync_channel(1);
                                let thread = std::thread::Builder::new()
                                    .name("jointplan-recluster".into())
                                    .spawn(move || {
                                        let solved = job.solve();
                                        // The result first, then wake the worker (it may
                                        // be parked). Errors mean the dataflow is gone.
                                        let _ = send.send((job, solved));
                                        let _ = activator.activate();
                                    });
                                match thread {
                                    Ok(thread) => {
                                        in_flight = Some(InFlight {
                                            cap,
                                            result,
                                            thread,
                                        });
                                    }
                                    // No thread to be had: solve it here.
                                    Err(_) => {
                                        seg.recluster(i64::try_from(b).ok(), &mut out);
                                        *stats.borrow_mut() = seg.stats().clone();
                                        if !out.is_empty() {
                                            output.session(&cap).give_iterator(
                                                out.drain(..).map(|(d, r)| (d, b, r)),
                                            );
                                        }
                                    }
                                }
                            }
                        }
                        _ => break,
                    }
                }
                if frontier.is_empty() && in_flight.is_none() {
                    if let Some(cap) = final_cap.take() {
                        if dirty {
                            seg.recluster(None, &mut out);
                            dirty = false;
                            *stats.borrow_mut() = seg.stats().clone();
                        }
                        let t = *cap.time();
                        if !out.is_empty() {
                            output
                                .session(&cap)
                                .give_iterator(out.drain(..).map(|(d, r)| (d, t, r)));
                        }
                    }
                }
            }
        },
    )
}

/// A boundary's re-clustering being solved on a thread.
struct InFlight {
    cap: Capability<u64>,
    result: std::sync::mpsc::Receiver<(Reclustering, Solved)>,
    thread: std::thread::JoinHandle<()>,
}

fn input_time(i: &SegmentInput) -> (i64, u8, &str, &str, usize) {
    // A total order, so that arrival order (which differs with the number of workers)
    // never changes the result.
    match i {
        SegmentInput::Pose(p) => (p.t_ns, 0, &p.robot, "", 0),
        SegmentInput::Object(o) => (o.t_ns, 1, &o.robot, &o.object_id, 0),
        SegmentInput::Event(e) => (e.t_ns, 2, &e.observer, &e.subject, 0),
        SegmentInput::Coherence(c) => (c.t_ns, 3, &c.robot, "", c.hypothesis.index()),
    }
}

/// Sorts inputs by [`input_time`].
fn sort_inputs(inputs: &mut [SegmentInput]) {
    inputs.sort_by(|a, b| input_time(a).cmp(&input_time(b)));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two robots that meet, part and meet again over `secs` seconds at 2 Hz, seeing
    /// each other while together, with a coherence per tick.
    fn meetings(secs: i64) -> Vec<SegmentInput> {
        let mut out = Vec::new();
        for k in 0..secs * 2 {
            let t_ns = 1_000_000_000_000 + k * 500_000_000;
            let phase = (k as f64 * 0.05).sin();
            for (i, robot) in ["a", "b"].into_iter().enumerate() {
                let side = if i == 0 { 1.0 } else { -1.0 };
                let x = side * 4.0 * phase.abs() + (k as f64 * 0.3).cos() * 0.2;
                let y = (k as f64 * 0.01).sin() * 3.0 + side * 0.1;
                out.push(SegmentInput::Pose(PoseRecord {
                    robot: robot.into(),
                    t_ns,
                    x,
                    y,
                    theta: 0.0,
                    v: 0.1,
                    omega: 0.0,
                }));
                out.push(SegmentInput::Coherence(Coherence {
                    robot: robot.into(),
                    t_ns,
                    hypothesis: if phase.abs() < 0.3 {
                        Hypothesis::Approach
                    } else {
                        Hypothesis::Search
                    },
                    coherent: true,
                }));
                if phase.abs() < 0.3 {
                    out.push(SegmentInput::Event(Event {
                        t_ns,
                        kind: "SEESROBOT".into(),
                        observer: robot.into(),
                        subject: if i == 0 { "b".into() } else { "a".into() },
                        importance: 1.0,
                    }));
                }
            }
        }
        sort_inputs(&mut out);
        out
    }

    fn params(window_ms: Option<u64>) -> SegmentParams {
        SegmentParams {
            window_ms,
            ..SegmentParams::default()
        }
    }

    /// Each robot tick's step as `(start_ns, cluster)`, cluster ids renamed in order of
    /// first appearance (ids depend on the order of re-clusterings, steps do not).
    fn steps_of(seg: &Segmenter) -> Vec<(String, Vec<(i64, u32)>)> {
        let mut names: HashMap<u32, u32> = HashMap::new();
        seg.robots
            .iter()
            .map(|(r, track)| {
                let steps = track
                    .assigned
                    .iter()
                    .map(|&(start, c)| {
                        let n = names.len() as u32;
                        (start, *names.entry(c).or_insert(n))
                    })
                    .collect();
                (r.clone(), steps)
            })
            .collect()
    }

    /// Feeds `inputs` re-clustering every `every_ms` of event time, as the operator
    /// does: a boundary's inputs first, then the re-clustering with that horizon.
    fn live(inputs: &[SegmentInput], params: SegmentParams, every_ms: i64) -> Segmenter {
        let mut seg = Segmenter::new(params);
        let mut out = Vec::new();
        let mut boundary = None;
        for input in inputs {
            let ms = input_time(input).0.div_euclid(1_000_000);
            let b = (ms + every_ms - 1).div_euclid(every_ms) * every_ms;
            if let Some(prev) = boundary.filter(|&p| p < b) {
                seg.recluster(Some(prev), &mut out);
            }
            boundary = Some(b);
            seg.push(input.clone(), &mut out);
        }
        seg.recluster(None, &mut out);
        seg
    }

    fn batch(inputs: &[SegmentInput], params: SegmentParams) -> Segmenter {
        let mut seg = Segmenter::new(params);
        let mut out = Vec::new();
        for input in inputs {
            seg.push(input.clone(), &mut out);
        }
        seg.recluster(None, &mut out);
        seg
    }

    #[test]
    fn kept_windows_give_the_batch_result() {
        let inputs = meetings(150);
        let p = params(Some(40_000));
        let live = live(&inputs, p.clone(), 5_000);
        let once = batch(&inputs, p);
        assert!(live.stats.reclusterings > 25, "{:?}", live.stats);
        assert_eq!(live.stats.windows_kept, 3, "windows of 40 s in 150 s");
        assert_eq!(once.stats.windows_kept, 0, "the end keeps nothing");
        assert_eq!(steps_of(&live), steps_of(&once));
        // Windows that are over are not clustered again: the last re-clustering
        // clustered the open window only (its newest tick 29.5 s into 40: 74 samples
        // per robot).
        assert_eq!(live.stats.last_samples, 2 * 74);
    }

    #[test]
    fn the_whole_history_is_one_window() {
        let inputs = meetings(150);
        let live = live(&inputs, params(None), 5_000);
        let once = batch(&inputs, params(None));
        assert_eq!(live.stats.windows_kept, 0);
        assert_eq!(live.stats.last_samples, 2 * 100);
        assert_eq!(steps_of(&live), steps_of(&once));
    }

    #[test]
    fn steps_cross_window_edges_only_by_carried_clusters() {
        // At each window's edge a robot's step either goes on (its cluster carried
        // over into the next window) or a new step starts exactly there.
        let inputs = meetings(150);
        let w = batch(&inputs, params(Some(40_000)));
        for (_, steps) in steps_of(&w) {
            assert!(
                steps.windows(2).all(|p| p[0].0 <= p[1].0),
                "starts in order"
            );
        }
        let edges: Vec<i64> = (1..4)
            .map(|i| 1_000_000_000_000 + i * 40_000_000_000)
            .collect();
        let track = &w.robots["a"];
        for edge in edges {
            let i = track.ticks.partition_point(|t| t.0 < edge);
            let (before, after) = (track.assigned[i - 1], track.assigned[i]);
            // Either a new step starts at the edge, or the step goes on.
            assert!(
                after.0 == edge || after == before,
                "at {edge}: {before:?} then {after:?}"
            );
        }
    }

    #[test]
    fn an_input_for_a_kept_window_reopens_it() {
        let inputs = meetings(120);
        let p = params(Some(40_000));
        let mut seg = live(&inputs, p.clone(), 5_000);
        assert!(seg.stats.windows_kept >= 2);
        // An event inside the first window, after it was kept.
        let late = SegmentInput::Event(Event {
            t_ns: 1_000_000_000_000 + 10_000_000_000,
            kind: "SEESROBOT".into(),
            observer: "a".into(),
            subject: "b".into(),
            importance: 1.0,
        });
        let mut out = Vec::new();
        seg.push(late.clone(), &mut out);
        assert_eq!(seg.stats.windows_reopened, 1);
        assert!(
            seg.frozen.is_empty(),
            "the first window and all after it reopen"
        );
        seg.recluster(None, &mut out);
        let mut all = inputs.clone();
        all.push(late);
        sort_inputs(&mut all);
        assert_eq!(steps_of(&seg), steps_of(&batch(&all, p)));
    }

    /// The rule of [`merge_short_runs`] as written: find the runs again after every
    /// merge.
    fn merge_short_runs_one_at_a_time(values: &mut [u32], min_run: usize) {
        if values.is_empty() || min_run <= 1 {
            return;
        }
        loop {
            let mut runs: Vec<(usize, usize)> = Vec::new();
            let mut s = 0;
            for i in 1..=values.len() {
                if i == values.len() || values[i] != values[s] {
                    runs.push((s, i));
                    s = i;
                }
            }
            if runs.len() <= 1 {
                return;
            }
            // Merge the shortest short run first, so results do not depend on scan order.
            let Some((idx, &(a, b))) = runs
                .iter()
                .enumerate()
                .filter(|(_, r)| r.1 - r.0 < min_run)
                .min_by_key(|(i, r)| (r.1 - r.0, *i))
            else {
                return;
            };
            let fill = if idx == 0 {
                values[runs[1].0]
            } else {
                values[runs[idx - 1].0]
            };
            for v in &mut values[a..b] {
                *v = fill;
            }
        }
    }

    #[test]
    fn merging_runs_equals_merging_one_at_a_time() {
        let mut rng = crate::spectral::rng::SplitMix64::new(3);
        for _ in 0..500 {
            let n = (rng.next_f64() * 60.0) as usize;
            let mut values = Vec::with_capacity(n);
            while values.len() < n {
                let v = (rng.next_f64() * 4.0) as u32;
                let len = 1 + (rng.next_f64() * 8.0) as usize;
                values.extend(std::iter::repeat_n(v, len.min(n - values.len())));
            }
            let min_run = (rng.next_f64() * 7.0) as usize;
            let (mut fast, mut slow) = (values.clone(), values.clone());
            merge_short_runs(&mut fast, min_run);
            merge_short_runs_one_at_a_time(&mut slow, min_run);
            assert_eq!(fast, slow, "{values:?} min_run {min_run}");
        }
    }

    #[test]
    fn short_runs_are_absorbed() {
        let mut v = vec![1, 1, 1, 2, 1, 1, 3, 3, 3];
        merge_short_runs(&mut v, 2);
        assert_eq!(v, vec![1, 1, 1, 1, 1, 1, 3, 3, 3]);
        let mut v = vec![5, 1, 1, 1];
        merge_short_runs(&mut v, 2);
        assert_eq!(v, vec![1, 1, 1, 1]);
    }

    #[test]
    fn nearest_sample() {
        let t = [0, 10, 20];
        assert_eq!(nearest_index(&t, -5), 0);
        assert_eq!(nearest_index(&t, 14), 1);
        assert_eq!(nearest_index(&t, 16), 2);
        assert_eq!(nearest_index(&t, 99), 2);
    }
}
