//! Segments every robot's observations into plan steps: spatio-temporal affinity over
//! the resampled trajectories of everything seen so far (one window: the whole
//! history), spectral clustering, and a split where the recognised behaviour changes.
//! The "detailed" refresh of the plan.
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
//! Cluster ids stay stable across re-clusterings: new clusters are matched to old ids
//! by the number of observations they share (greedy, largest overlap first), and a new
//! cluster with no match gets a fresh id. Ties are broken by label and id, so the result
//! depends only on the data, never on arrival order or worker count.
//!
//! Reconstructed choices (each a [`SegmentParams`] field): observations take the label
//! of the nearest sample (in time) of their own entity; cluster runs and behaviour runs
//! shorter than `min_step_ticks` are merged into the preceding run; the behaviour of a
//! tick is the hypothesis most often coherent within `behaviour_window_ticks` of it.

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
use crate::spectral::{self, EventLink, Sample, SpectralParams};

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
    /// `N_T`: samples per trajectory (confirmed: 100).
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
            SegmentInput::Event(e) => self.events.push(e),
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

    /// Re-clusters everything seen so far and pushes the assignment changes.
    pub fn recluster(&mut self, out: &mut Vec<AssignmentUpdate>) {
        let started = Instant::now();
        let Some(t0) = self
            .robots
            .values()
            .filter_map(|r| r.ticks.first().map(|t| t.0))
            .min()
        else {
            return;
        };
        let secs = |t: i64| (t - t0) as f64 * 1e-9;

        // Entities: robots first, then tracked objects.
        let mut entity_index: HashMap<&str, u32> = HashMap::new();
        let mut entity_names: Vec<&str> = Vec::new();
        let mut samples = Vec::new();
        let mut sample_times: Vec<Vec<i64>> = Vec::new();
        let mut sample_offset = Vec::new();
        let robot_names: Vec<&String> = self.robots.keys().collect();
        for (name, track) in self
            .robots
            .iter()
            .map(|(n, r)| (n, r.ticks.as_slice()))
            .chain(self.objects.iter().map(|(n, o)| (n, o.as_slice())))
        {
            let mut sorted;
            let track = if track.windows(2).all(|w| w[0].0 <= w[1].0) {
                track
            } else {
                sorted = track.to_vec();
                sorted.sort_by_key(|s| s.0);
                sorted.as_slice()
            };
            let rs = resample(track, self.params.n_t);
            if rs.is_empty() {
                continue;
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
        let cache = &mut self.link_cache;
        if cache.t0 != t0
            || cache.entities.len() != entity_names.len()
            || cache
                .entities
                .iter()
                .zip(&entity_names)
                .any(|(a, b)| a != b)
        {
            cache.entities = entity_names.iter().map(|n| (*n).to_string()).collect();
            cache.t0 = t0;
            cache.events_linked = 0;
            cache.links.clear();
        }
        cache.links.extend(
            self.events[cache.events_linked.min(self.events.len())..]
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
        cache.events_linked = self.events.len();
        let links = &self.link_cache.links;
        let clustering = spectral::cluster(&samples, links, &self.params.spectral);
        self.stats.last_k = clustering.k;
        self.stats.last_samples = samples.len();

        // Raw labels per robot tick: the nearest sample of the same entity.
        let mut raw: Vec<(String, Vec<u32>)> = Vec::new();
        for name in &robot_names {
            let track = &self.robots[*name];
            let Some(&e) = entity_index.get(name.as_str()) else {
                continue;
            };
            let times = &sample_times[e as usize];
            let off = sample_offset[e as usize];
            let labels = track
                .ticks
                .iter()
                .map(|&(t, _, _)| {
                    let i = nearest_index(times, t);
                    clustering.labels.get(off + i).copied().unwrap_or(0)
                })
                .collect();
            raw.push(((*name).clone(), labels));
        }

        // Stable ids: match labels to the ids they overlap most.
        let mut overlap: BTreeMap<(u32, u32), u64> = BTreeMap::new();
        for (robot, labels) in &raw {
            let track = &self.robots[robot];
            for (&label, old) in labels.iter().zip(&track.assigned) {
                *overlap.entry((label, old.1)).or_default() += 1;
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
        let mut fresh: Vec<u32> = raw
            .iter()
            .flat_map(|(_, l)| l.iter().copied())
            .filter(|l| !stable.contains_key(l))
            .collect();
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
        self.stats.recluster_wall_ns += started.elapsed().as_nanos() as u64;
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
    input.unary_frontier(
        Exchange::new(|_: &SegmentInput| 0u64),
        "Segment",
        move |_cap, _info| {
            let mut seg = Segmenter::new(params);
            let mut pending: BTreeMap<u64, (Capability<u64>, Vec<SegmentInput>)> = BTreeMap::new();
            let mut boundaries: BTreeMap<u64, Capability<u64>> = BTreeMap::new();
            let mut final_cap: Option<Capability<u64>> = None;
            let mut dirty = false;
            let mut out: Vec<AssignmentUpdate> = Vec::new();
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
                            records.sort_by_cached_key(input_time);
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
                            if dirty {
                                seg.recluster(&mut out);
                                dirty = false;
                                *stats.borrow_mut() = seg.stats().clone();
                            }
                            if !out.is_empty() {
                                output
                                    .session(&cap)
                                    .give_iterator(out.drain(..).map(|(d, r)| (d, b, r)));
                            }
                        }
                        _ => break,
                    }
                }
                if frontier.is_empty() {
                    if let Some(cap) = final_cap.take() {
                        if dirty {
                            seg.recluster(&mut out);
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

fn input_time(i: &SegmentInput) -> (i64, u8, String, String, usize) {
    // A total order, so that arrival order (which differs with the number of workers)
    // never changes the result.
    match i {
        SegmentInput::Pose(p) => (p.t_ns, 0, p.robot.clone(), String::new(), 0),
        SegmentInput::Object(o) => (o.t_ns, 1, o.robot.clone(), o.object_id.clone(), 0),
        SegmentInput::Event(e) => (e.t_ns, 2, e.observer.clone(), e.subject.clone(), 0),
        SegmentInput::Coherence(c) => (
            c.t_ns,
            3,
            c.robot.clone(),
            String::new(),
            c.hypothesis.index(),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
