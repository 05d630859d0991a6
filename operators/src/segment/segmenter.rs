//! The segmentation state, its per-tick update and its re-clusterings.

use foldhash::{HashMap, HashMapExt};
use std::collections::BTreeMap;
use std::time::Instant;

use jointplan_schemas::{EntityId, RobotId};

use crate::events::Tag;

use super::tracks::Tracks;
use super::window::{ms_of, window_of, Frozen, LinkCache, Window, WindowProblem};
use super::{input_time, Emitted, SegKey, SegmentInput, SegmentParams, SegmentStats};
use serde::{Deserialize, Serialize};

use crate::spectral::{self, Clustering, EventLink, Sample, SpectralParams};

/// One robot's ticks, their coherences and their assignments.
#[derive(Debug, Default)]
pub(super) struct RobotTrack {
    /// The robot's id.
    pub(super) id: RobotId,
    /// Poses `(t_ns, x, y)`, in time order.
    pub(super) ticks: Vec<(i64, f64, f64)>,
    /// Coherences of each tick, aligned with `ticks`.
    pub(super) rows: Vec<[bool; 5]>,
    /// Coherences that arrived before their tick's pose.
    pub(super) early: BTreeMap<i64, [bool; 5]>,
    /// The segment each tick is assigned to, `(start_ns, cluster)`, aligned with `ticks`.
    pub(super) assigned: Vec<(i64, u32)>,
    /// The class of each tick of a kept window: a prefix of `ticks`.
    pub(super) classes: Vec<u32>,
    /// The final class and behaviour of each tick of a settled window: a prefix of
    /// `classes` (see `relabel.rs`).
    pub(super) settled: Vec<(u32, u32)>,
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

/// The clusterings of a [`Reclustering`]'s windows (per window, one per interaction
/// group), from [`Reclustering::solve`].
#[derive(Debug)]
pub struct Solved {
    clusterings: Vec<Vec<Clustering>>,
    wall_ns: u64,
}

/// One interaction group's clustering problem, as it goes to the worker that solves
/// it: `index` numbers the groups of one re-clustering (windows in order, groups in
/// order within each), so the segmenter puts the answers back in place wherever they
/// were solved.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupJob {
    /// The group's number within its re-clustering.
    pub index: u32,
    /// Its entities' samples.
    pub samples: Vec<Sample>,
    /// Its event links.
    pub links: Vec<EventLink>,
}

/// A [`GroupJob`]'s clustering, on its way back to the segmenter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupSolved {
    /// The job's `index`.
    pub index: u32,
    /// Its clustering.
    pub clustering: Clustering,
}

impl GroupJob {
    /// Clusters the group.
    pub fn solve(&self, params: &SpectralParams) -> GroupSolved {
        GroupSolved {
            index: self.index,
            clustering: spectral::cluster(&self.samples, &self.links, params),
        }
    }
}

/// Solves `jobs` on up to `threads` threads (largest problems first, each taken by
/// whichever thread is free; the result does not depend on the number), in `jobs`'
/// order.
pub fn solve_all(jobs: &[GroupJob], params: &SpectralParams, threads: usize) -> Vec<GroupSolved> {
    let threads = threads.clamp(1, jobs.len().max(1));
    if threads == 1 {
        return jobs.iter().map(|j| j.solve(params)).collect();
    }
    let mut order: Vec<usize> = (0..jobs.len()).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(jobs[i].samples.len()));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<Vec<(usize, GroupSolved)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(&i) = order.get(k) else { break };
                        done.push((i, jobs[i].solve(params)));
                    }
                    done
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            .collect()
    });
    let mut flat: Vec<(usize, GroupSolved)> = results.into_iter().flatten().collect();
    flat.sort_by_key(|(i, _)| *i);
    flat.into_iter().map(|(_, s)| s).collect()
}

impl Reclustering {
    /// Splits every window into its interaction groups (the groups' grid and
    /// union–find: worth a thread of its own at many robots).
    pub fn split(&mut self) {
        for w in &mut self.windows {
            w.split();
        }
    }

    /// Every group's problem (after [`Reclustering::split`]), numbered in order; the
    /// re-clustering keeps what applying their clusterings needs.
    pub fn take_jobs(&mut self) -> Vec<GroupJob> {
        let mut jobs = Vec::new();
        for w in &mut self.windows {
            for g in 0..w.groups.len() {
                let (samples, links) = w.take_group(g);
                jobs.push(GroupJob {
                    index: u32::try_from(jobs.len()).unwrap_or(u32::MAX),
                    samples,
                    links,
                });
            }
        }
        jobs
    }

    /// The spectral parameters the jobs are solved with.
    pub fn spectral(&self) -> &SpectralParams {
        &self.spectral
    }

    /// The clusterings of [`Reclustering::take_jobs`]'s problems, by index (a missing
    /// one is empty), as [`Segmenter::finish_recluster`] takes them; `wall_ns`: how
    /// long they took.
    pub fn solved(&self, solved: Vec<GroupSolved>, wall_ns: u64) -> Solved {
        let mut flat: Vec<Option<Clustering>> = Vec::new();
        flat.resize_with(self.windows.iter().map(|w| w.groups.len()).sum(), || None);
        for s in solved {
            if let Some(slot) = flat.get_mut(s.index as usize) {
                *slot = Some(s.clustering);
            }
        }
        let mut flat = flat.into_iter();
        let clusterings = self
            .windows
            .iter()
            .map(|w| {
                (0..w.groups.len())
                    .map(|_| flat.next().flatten().unwrap_or_default())
                    .collect()
            })
            .collect();
        Solved {
            clusterings,
            wall_ns,
        }
    }

    /// Clusters every interaction group of every window, on up to `threads` threads
    /// (each group on one thread; the result does not depend on the number). The
    /// windows are split into their interaction groups first.
    pub fn solve_on(&mut self, threads: usize) -> Solved {
        let started = Instant::now();
        self.split();
        let jobs = self.take_jobs();
        let solved = solve_all(&jobs, &self.spectral, threads);
        self.solved(solved, started.elapsed().as_nanos() as u64)
    }

    /// Clusters every interaction group of every window on this thread.
    pub fn solve(&mut self) -> Solved {
        self.solve_on(1)
    }
}

/// The segmentation state: everything seen so far, and the assignment last emitted.
#[derive(Debug)]
pub struct Segmenter {
    pub(super) params: SegmentParams,
    pub(super) robots: Tracks,
    pub(super) objects: BTreeMap<EntityId, Vec<(i64, f64, f64)>>,
    pub(super) events: Vec<Tag>,
    pub(super) link_cache: LinkCache,
    /// Judgements of robots with no pose yet.
    pub(super) orphans: HashMap<RobotId, BTreeMap<i64, [bool; 5]>>,
    pub(super) last_segment: HashMap<RobotId, SegKey>,
    pub(super) next_cluster: u32,
    /// The ms of the first robot tick: windows are counted from it.
    pub(super) origin_ms: Option<i64>,
    /// Windows whose clustering is kept, in time order.
    frozen: Vec<Frozen>,
    /// The next class a window's clustering allocates after the kept windows.
    next_class: u32,
    /// The number of settled windows (the first ones; see `relabel.rs`).
    pub(super) settled: usize,
    /// The cluster id of each class of a settled tick, and the window it was settled in.
    pub(super) fixed: HashMap<u32, (u32, usize)>,
    /// An input before this time (ns) could change what is forgotten: it is dropped
    /// and counted (see `forget.rs`).
    pub(super) forgotten_ns: Option<i64>,
    pub(super) stats: SegmentStats,
}

impl Segmenter {
    /// A new segmenter.
    pub fn new(params: SegmentParams) -> Self {
        Self {
            params,
            robots: Tracks::default(),
            objects: BTreeMap::new(),
            events: Vec::new(),
            link_cache: LinkCache::default(),
            orphans: HashMap::new(),
            last_segment: HashMap::new(),
            next_cluster: 0,
            origin_ms: None,
            frozen: Vec::new(),
            next_class: 0,
            settled: 0,
            fixed: HashMap::new(),
            forgotten_ns: None,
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

    /// Consumes one input (in time order), pushing the per-tick assignment updates and
    /// the tallies of coherent ticks that change.
    pub fn push(&mut self, input: SegmentInput, out: &mut Emitted) {
        let t_ns = input_time(&input);
        if self.forgotten_ns.is_some_and(|f| t_ns < f) {
            self.stats.beyond_reach += 1;
            return;
        }
        // Any input may change the steps of the settled window before its own; any but
        // a first judgement may change a kept window's clustering (a revised one may
        // fall in a kept window).
        self.unsettle(t_ns);
        if !matches!(&input, SegmentInput::Coherence(c) if !c.revised) {
            self.reopen(t_ns);
        }
        match input {
            SegmentInput::Pose(id, p) => {
                if !self.robots.has(id) {
                    let early = self.orphans.remove(&id).unwrap_or_default();
                    let track = RobotTrack {
                        id,
                        early,
                        ..RobotTrack::default()
                    };
                    self.robots.insert(id, &p.robot, track);
                }
                let Some(track) = self.robots.by_id_mut(id) else {
                    return;
                };
                if track.ticks.last().is_some_and(|last| last.0 >= p.t_ns) {
                    return;
                }
                track.ticks.push((p.t_ns, p.x, p.y));
                let ms = ms_of(p.t_ns);
                self.origin_ms = Some(self.origin_ms.map_or(ms, |o| o.min(ms)));
                let row = track.early.remove(&p.t_ns).unwrap_or_default();
                track.rows.push(row);
                let key = match self.last_segment.get(&id) {
                    Some(&k) => k,
                    None => {
                        let k = (id, p.t_ns, self.next_cluster);
                        self.next_cluster += 1;
                        self.last_segment.insert(id, k);
                        k
                    }
                };
                track.assigned.push((key.1, key.2));
                out.assignments.push((((id, p.t_ns), key), 1));
                out.tally(key, &row, 1);
                self.stats.updates += 1;
            }
            SegmentInput::Object { t_ns, seen: o, .. } => {
                if self.params.object_entities.contains(&o.kind) && o.in_view {
                    // Kept in time order, so a window finds its part by binary search.
                    let track = self.objects.entry(o.object).or_default();
                    let at = track.partition_point(|s| s.0 <= t_ns);
                    track.insert(at, (t_ns, o.x, o.y));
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
                // A robot's judgements come after its first pose (HAMMER judges a tick
                // once a later pose is in); should one come first, it waits for the
                // robot's track.
                let Some(track) = self.robots.by_id_mut(c.robot) else {
                    let row = self.orphans.entry(c.robot).or_default().entry(c.t_ns);
                    row.or_default()[c.hypothesis.index()] = c.coherent;
                    return;
                };
                let h = c.hypothesis.index();
                match track.ticks.binary_search_by_key(&c.t_ns, |t| t.0) {
                    Ok(i) => {
                        // The tick's step tallies the change of its coherence.
                        if track.rows[i][h] != c.coherent {
                            track.rows[i][h] = c.coherent;
                            let (start_ns, cluster) = track.assigned[i];
                            let step = (track.id, start_ns, cluster);
                            let diff = if c.coherent { 1 } else { -1 };
                            out.tallies.push(((step, c.hypothesis), diff));
                        }
                    }
                    Err(_) => track.early.entry(c.t_ns).or_default()[h] = c.coherent,
                }
            }
        }
    }

    /// Reopens the kept windows from the one holding `t_ns` on. Clustered inputs come
    /// in time order and windows are kept only once later inputs are promised, so this
    /// is a guard: it keeps the result that of the data, whatever the order.
    fn reopen(&mut self, t_ns: i64) {
        let (Some(w), Some(last)) = (self.params.window_ms.filter(|&w| w > 0), self.frozen.last())
        else {
            return;
        };
        let Some(t0) = self.origin_ms else {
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

    /// Re-clusters everything seen so far and pushes the assignment changes.
    ///
    /// `horizon_ms`: every clustered input (pose, tracked object, event) still to come
    /// has an event time after this many ms, so windows that end before it are
    /// complete and their clustering is kept. `None` keeps nothing (the input's end).
    pub fn recluster(&mut self, horizon_ms: Option<i64>, out: &mut Emitted) {
        if let Some(mut job) = self.begin_recluster(horizon_ms) {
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
                // The first tick ever (it may have been forgotten).
                let t0 = self.origin_ms.unwrap_or(ms_of(first_ns));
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
    pub fn finish_recluster(&mut self, job: Reclustering, solved: Solved, out: &mut Emitted) {
        let started = Instant::now();
        let horizon_ms = job.horizon_ms;
        // Classes of the ticks of windows not kept, per robot.
        let mut open: BTreeMap<String, Vec<u32>> = BTreeMap::new();
        let mut next_class = self.next_class;
        // The start of every window: the kept ones, then those just clustered.
        let starts: Vec<i64> = self
            .frozen
            .iter()
            .map(|f| f.start_ns)
            .chain(job.windows.iter().map(|p| p.window.start_ns))
            .collect();
        for (problem, clusterings) in job.windows.into_iter().zip(&solved.clusterings) {
            self.stats.last_k = clusterings.iter().map(|c| c.k).sum();
            self.stats.last_samples = problem.samples();
            self.stats.last_groups = clusterings.len();
            let window = problem.window;
            let labels = problem.labels(clusterings);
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

        // Steps of the windows that can be settled, then of the ticks after them.
        let kept = self.frozen.len();
        self.settle_and_emit(&starts, |j| j < kept || horizon_ms.is_none(), &open, out);
        if let Some(h) = horizon_ms {
            out.sealed = self.forget(h).or(out.sealed);
        }
        self.stats.reclusterings += 1;
        self.stats.recluster_wall_ns +=
            job.wall_ns + solved.wall_ns + started.elapsed().as_nanos() as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hammer::Judgement;
    use crate::segment::{input_time, sort_inputs};
    use jointplan_schemas::{Hypothesis, PoseRecord};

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
                let id = RobotId(i as u32);
                out.push(SegmentInput::Pose(
                    id,
                    PoseRecord {
                        robot: robot.into(),
                        t_ns,
                        x,
                        y,
                        theta: 0.0,
                        v: 0.1,
                        omega: 0.0,
                    },
                ));
                out.push(SegmentInput::Coherence(Judgement {
                    robot: id,
                    t_ns,
                    hypothesis: if phase.abs() < 0.3 {
                        Hypothesis::Approach
                    } else {
                        Hypothesis::Search
                    },
                    coherent: true,
                    revised: false,
                }));
                if phase.abs() < 0.3 {
                    out.push(SegmentInput::Event(Tag {
                        t_ns,
                        rule: 1,
                        observer: EntityId::of(robot),
                        subject: EntityId::of(if i == 0 { "b" } else { "a" }),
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
        live_emitting(inputs, params, every_ms).0
    }

    /// [`live`], and everything it emitted.
    fn live_emitting(
        inputs: &[SegmentInput],
        params: SegmentParams,
        every_ms: i64,
    ) -> (Segmenter, Emitted) {
        let mut seg = Segmenter::new(params);
        let mut out = Emitted::default();
        let mut boundary = None;
        for input in inputs {
            let ms = input_time(input).div_euclid(1_000_000);
            let b = (ms + every_ms - 1).div_euclid(every_ms) * every_ms;
            if let Some(prev) = boundary.filter(|&p| p < b) {
                seg.recluster(Some(prev), &mut out);
            }
            boundary = Some(b);
            seg.push(input.clone(), &mut out);
        }
        seg.recluster(None, &mut out);
        (seg, out)
    }

    /// Each robot tick's step in what was emitted, as [`steps_of`] gives them.
    fn emitted_steps(out: &Emitted) -> Vec<(RobotId, Vec<(i64, u32)>)> {
        let mut sum: BTreeMap<(crate::segment::Tick, SegKey), isize> = BTreeMap::new();
        for &(k, d) in &out.assignments {
            *sum.entry(k).or_default() += d;
        }
        let mut ticks: BTreeMap<RobotId, BTreeMap<i64, (i64, u32)>> = BTreeMap::new();
        for (((robot, t), (_, start, cluster)), n) in sum {
            if n != 0 {
                assert_eq!(n, 1, "a tick is in one step");
                let before = ticks.entry(robot).or_default().insert(t, (start, cluster));
                assert!(before.is_none(), "a tick is in one step");
            }
        }
        let mut names: HashMap<u32, u32> = HashMap::new();
        ticks
            .into_iter()
            .map(|(robot, steps)| {
                let steps = steps
                    .into_values()
                    .map(|(start, c)| {
                        let n = names.len() as u32;
                        (start, *names.entry(c).or_insert(n))
                    })
                    .collect();
                (robot, steps)
            })
            .collect()
    }

    fn batch(inputs: &[SegmentInput], params: SegmentParams) -> Segmenter {
        let mut seg = Segmenter::new(params);
        let mut out = Emitted::default();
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
    fn settled_windows_give_the_batch_result_and_bound_the_relabel() {
        // 15 windows of 40 s; the relabel of a re-clustering reads the windows not
        // settled (the last kept one and the open one) and 30 s before them.
        let inputs = meetings(600);
        let p = params(Some(40_000));
        let live = live(&inputs, p.clone(), 5_000);
        let once = batch(&inputs, p);
        assert_eq!(live.stats.windows_kept, 14);
        assert_eq!(live.settled, 14, "at the end every window but the last");
        assert_eq!(once.settled, 14, "a batch run settles them one by one");
        assert_eq!(steps_of(&live), steps_of(&once));
        // The last re-clustering: ticks from 30 s before window 14 to the end
        // (600 s), 2 Hz, 2 robots.
        assert_eq!(live.stats.last_relabelled, 2 * 2 * (600 - 14 * 40 + 30));
        // ... which the live run held to at every re-clustering.
        let mut seg = Segmenter::new(params(Some(40_000)));
        let mut out = Emitted::default();
        let mut most = 0;
        for (k, input) in inputs.iter().enumerate() {
            seg.push(input.clone(), &mut out);
            if k % 400 == 399 {
                // Later inputs come at this ms or after it.
                let horizon = input_time(input).div_euclid(1_000_000) - 1;
                seg.recluster(Some(horizon), &mut out);
                most = most.max(seg.stats.last_relabelled);
            }
        }
        // At most the margin, the last kept window and the open one, whole.
        assert!(most > 0);
        assert!(
            most <= 2 * (2 * (30 + 2 * 40) + 1),
            "relabelled {most} ticks at once"
        );
    }

    #[test]
    fn tallies_count_the_coherent_ticks_of_each_step() {
        // Coherences before their pose, revisions (one flips a tick back), and
        // re-clusterings that move ticks between steps: the tallies, summed, are the
        // count of each step's coherent ticks in the final state.
        let mut inputs = meetings(150);
        let (a, t) = (RobotId(0), 1_000_000_000_000 + 20 * 500_000_000);
        let judge = |t_ns, coherent, revised| {
            SegmentInput::Coherence(Judgement {
                robot: a,
                t_ns,
                hypothesis: Hypothesis::Dock,
                coherent,
                revised,
            })
        };
        inputs.extend([judge(t, true, true), judge(t + 500_000_000, true, true)]);
        inputs.extend([judge(t, false, true)]);
        sort_inputs(&mut inputs);
        let mut seg = Segmenter::new(params(Some(40_000)));
        let mut out = Emitted::default();
        let mut sums: HashMap<(SegKey, Hypothesis), isize> = HashMap::new();
        for (k, input) in inputs.iter().enumerate() {
            seg.push(input.clone(), &mut out);
            if k % 97 == 96 {
                let horizon = input_time(input).div_euclid(1_000_000) - 1;
                seg.recluster(Some(horizon), &mut out);
            }
            for (key, diff) in out.tallies.drain(..) {
                *sums.entry(key).or_default() += diff;
            }
        }
        seg.recluster(None, &mut out);
        for (key, diff) in out.tallies.drain(..) {
            *sums.entry(key).or_default() += diff;
        }
        sums.retain(|_, n| *n != 0);
        let mut expected: HashMap<(SegKey, Hypothesis), isize> = HashMap::new();
        for (_, track) in seg.robots.iter() {
            for (row, &(start, cluster)) in track.rows.iter().zip(&track.assigned) {
                for h in Hypothesis::ALL.into_iter().filter(|h| row[h.index()]) {
                    *expected.entry(((track.id, start, cluster), h)).or_default() += 1;
                }
            }
        }
        assert!(seg.stats.updates > 2 * 300, "ticks moved between steps");
        let docks: isize = sums
            .iter()
            .filter(|((k, h), _)| k.0 == a && *h == Hypothesis::Dock)
            .map(|(_, n)| n)
            .sum();
        assert_eq!(docks, 1, "one revision stands, one was taken back");
        assert_eq!(sums, expected);
    }

    #[test]
    fn forgetting_what_no_input_reaches_keeps_the_batch_result() {
        // 15 windows of 40 s; inputs reach 10 s back at most, so all but the last
        // three windows (and a margin) are forgotten as the run goes on.
        let inputs = meetings(600);
        let p = SegmentParams {
            retain_ms: Some(10_000),
            ..params(Some(40_000))
        };
        let (live, emitted) = live_emitting(&inputs, p.clone(), 5_000);
        let (once, all) = live_emitting(&inputs, params(Some(40_000)), 5_000);
        assert_eq!(
            once.stats.ticks_forgotten, 0,
            "nothing forgotten without a reach"
        );
        assert_eq!(emitted_steps(&emitted), emitted_steps(&all));
        assert_eq!(emitted_steps(&all), {
            let b = batch(&inputs, params(Some(40_000)));
            steps_of(&b)
                .into_iter()
                .enumerate()
                .map(|(i, (_, s))| (RobotId(i as u32), s))
                .collect::<Vec<_>>()
        });
        // Ticks of 2 robots at 2 Hz: the settled windows are forgotten but for about
        // the last three windows and the margin.
        assert_eq!(live.stats.beyond_reach, 0);
        let kept: usize = live.robots.values().map(|r| r.ticks.len()).sum();
        assert_eq!(kept + live.stats.ticks_forgotten as usize, 2 * 1200);
        assert!(kept <= 2 * 2 * (3 * 40 + 30 + 1), "kept {kept} ticks");
        assert!(live
            .events
            .first()
            .is_some_and(|e| e.t_ns > 1_000_000_000_000 + 400_000_000_000));

        // An input that reaches further back is dropped and counted, never applied.
        let mut seg = live;
        let mut out = Emitted::default();
        seg.push(
            SegmentInput::Coherence(Judgement {
                robot: RobotId(0),
                t_ns: 1_000_000_000_000 + 20_000_000_000,
                hypothesis: Hypothesis::Dock,
                coherent: true,
                revised: true,
            }),
            &mut out,
        );
        assert_eq!(seg.stats.beyond_reach, 1);
        assert!(out.is_empty());
        assert_eq!(seg.stats.windows_unsettled, 0);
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
        let track = w.robots.get("a").expect("robot a has a track");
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
        let late = SegmentInput::Event(Tag {
            t_ns: 1_000_000_000_000 + 10_000_000_000,
            rule: 1,
            observer: EntityId::of("a"),
            subject: EntityId::of("b"),
            importance: 1.0,
        });
        let mut out = Emitted::default();
        assert!(seg.settled >= 1);
        seg.push(late.clone(), &mut out);
        assert_eq!(seg.stats.windows_reopened, 1);
        assert_eq!(seg.stats.windows_unsettled, 1);
        assert_eq!(seg.settled, 0, "window 0 holds the input");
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
}
