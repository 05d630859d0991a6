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
//! Beside them go the tallies of coherent ticks, `((SegKey, Hypothesis), ±1)`, which
//! the confidence count sums (a tick's tally moves with its step; a revised
//! coherence flips it), and seals (see below).
//!
//! # Forgetting
//!
//! With `SegmentParams::retain_ms` (the pipeline sets it from HAMMER's reach), after
//! each re-clustering the segmenter drops what no input still to come can change: an
//! input at `t` unsettles at most the window before its own, so everything before
//! that window's relabel margin (settled ticks but the last of each robot, sightings,
//! events) is read by no later re-clustering. It then seals that window's start: no
//! assignment of an earlier tick changes again, which lets the plan fold its own
//! per-tick state. An input that would reach further back is dropped and counted
//! (`SegmentStats::beyond_reach`). A run keeps about `retain_ms` plus two windows
//! and the margin, however long it is.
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
//! # Interaction groups
//!
//! Within a window, entities that come within `interaction_radius_m` of each other,
//! see each other or see one object form an interaction group (the connected
//! components of that graph; see `groups.rs`), and each group is clustered alone:
//! robots that never meet never share a cluster, and the cost of a re-clustering
//! follows the sizes of the groups, not of the fleet. Groups merge and split from one
//! window to the next as robots meet and part. The groups of one re-clustering are
//! independent problems, exchanged to every worker by number and solved there (on
//! `solve_threads` threads per worker; see `operator.rs` and `solve.rs`); a window of
//! one group is the problem of the whole window, unchanged.
//!
//! Windows are joined by their robots: a window's cluster continues the class of the
//! previous window that most robots move from straight into it at the edge (one to
//! one); other clusters start new classes. Steps are then cut where a robot's class or
//! behaviour changes. That relabel reads only the windows not yet settled: once the
//! window after it is complete, a window's steps are final (`relabel.rs`), so a
//! re-clustering's cost does not grow with the length of the run.
//!
//! # A thread per re-clustering
//!
//! A boundary's re-clustering has three parts: [`Segmenter::begin_recluster`] makes
//! each open window's problem (samples and event links), [`Reclustering::solve`] runs
//! the spectral clustering and touches no segmenter state, and
//! [`Segmenter::finish_recluster`] applies the result. The operator splits the
//! windows into groups on a thread, sends the groups out to be solved where their
//! numbers send them ([`Reclustering::take_jobs`], [`GroupJob`]) and holds the
//! boundary's capability meanwhile; it takes no input until every answer is back (a
//! `SyncActivator` wakes the worker when the split is done; the answers come through
//! a feedback edge), so the output is that of [`Segmenter::recluster`], while the
//! operators before it go on with later ticks.
//!
//! Cluster ids stay stable across re-clusterings: a class of a settled tick keeps its
//! id, other classes are matched to old ids by the number of observations they share
//! (greedy, largest overlap first), and a class with no match gets a fresh id. Ties are
//! broken by class and id, and the step rules compare classes, not ids, so the steps
//! depend only on the data, never on arrival order or worker count.
//!
//! Reconstructed choices (each a [`SegmentParams`] field): the window and its length;
//! observations take the label of the nearest sample (in time) of their own entity;
//! cluster runs and behaviour runs shorter than `min_step_s` are merged into the
//! preceding run; the behaviour of a tick is the hypothesis most often coherent within
//! `behaviour_window_s` of it; within a run of one behaviour, cluster runs shorter than
//! `min_phase_s` join their neighbour, and a run with none that long takes one cluster,
//! the one with the most time over the overlapping runs of that behaviour that share
//! a cluster with it (so pushers get the same). Durations become tick counts with each robot's
//! median tick length, so a 10 Hz demonstration is cut as a 2 Hz one is.
//!
//! # Layout
//!
//! `operator.rs` holds the timely operator [`segment`] and its loop through
//! `solve.rs`, the operator that solves interaction groups on every worker;
//! `segmenter.rs` the [`Segmenter`] state, its `push` and the three parts of a
//! re-clustering; `forget.rs` what is forgotten and sealed after one; `tracks.rs` the robots' tracks, by id and in the names' order;
//! `window.rs` the windows of event time and each window's clustering problem;
//! `labels.rs` what turns a window's labels into classes (windows stitched together,
//! [`merge_short_runs`], behaviour labels); `phases.rs` one cluster per phase of one
//! behaviour, chosen alike by robots acting together; `relabel.rs` steps from classes
//! over the windows not settled, stable cluster ids, and settling.

use foldhash::HashMap;
use std::collections::BTreeMap;

use jointplan_schemas::{EntityId, Hypothesis, ObjectKind, PoseRecord, RobotId};
use serde::{Deserialize, Serialize};

use crate::events::Tag;
use crate::hammer::Judgement;
use crate::memory::Seen;
use crate::spectral::SpectralParams;

mod forget;
mod groups;
mod labels;
mod operator;
mod phases;
mod relabel;
mod segmenter;
mod solve;
mod tracks;
mod window;

pub use labels::merge_short_runs;
pub use operator::{segment, Segmented};
pub use segmenter::{GroupJob, GroupSolved, Reclustering, Segmenter, Solved};

/// A plan step's identity: robot, start time (ns) and cluster id.
pub type SegKey = (RobotId, i64, u32);

/// A robot tick: `(robot, t_ns)`.
pub type Tick = (RobotId, i64);

/// An assignment update: `((robot, t_ns), segment)` and its difference.
pub type AssignmentUpdate = ((Tick, SegKey), isize);

/// An assignment update as a differential `(data, time, diff)` triple.
pub type AssignmentTriple = ((Tick, SegKey), u64, isize);

/// A coherent tick's tally: `(step, hypothesis)` and its difference. A tick whose
/// hypothesis is coherent counts `+1` for its step; when its step or its coherence
/// changes, the tally is retracted (and re-added where it now belongs).
pub type TallyUpdate = ((SegKey, Hypothesis), isize);

/// A tally as a differential `(data, time, diff)` triple.
pub type TallyTriple = ((SegKey, Hypothesis), u64, isize);

/// What the segmenter emits for one input or one re-clustering.
#[derive(Debug, Default)]
pub struct Emitted {
    /// Assignment changes of ticks to steps.
    pub assignments: Vec<AssignmentUpdate>,
    /// Tally changes of coherent ticks per step and hypothesis.
    pub tallies: Vec<TallyUpdate>,
    /// A new seal: no assignment of a tick before this time (ns) changes any more.
    pub sealed: Option<i64>,
}

impl Emitted {
    /// Nothing emitted.
    pub fn is_empty(&self) -> bool {
        self.assignments.is_empty() && self.tallies.is_empty() && self.sealed.is_none()
    }

    /// Tallies `diff` for each hypothesis coherent in `row`, for step `key`.
    fn tally(&mut self, key: SegKey, row: &[bool; 5], diff: isize) {
        for h in Hypothesis::ALL {
            if row[h.index()] {
                self.tallies.push(((key, h), diff));
            }
        }
    }
}

/// What the segmenter consumes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum SegmentInput {
    /// A robot pose (the record names the robot; the id is its key).
    Pose(RobotId, PoseRecord),
    /// A sighting of a tracked object at `t_ns` by robot `observer` (its entity).
    Object {
        /// The tick's time, ns.
        t_ns: i64,
        /// The observing robot, as an entity.
        observer: EntityId,
        /// What it saw.
        seen: Seen,
    },
    /// A tagged event.
    Event(Tag),
    /// A coherence.
    Coherence(Judgement),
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
    /// Half-width of the window over which coherences are counted to name a tick's
    /// behaviour, s (in ticks of the robot's median tick length, at least one).
    pub behaviour_window_s: f64,
    /// Behaviour and cluster runs shorter than this are merged into the preceding run, s.
    pub min_step_s: f64,
    /// Within one run of one behaviour, cluster runs shorter than this are merged into
    /// their neighbour, s: a step changes cluster only where the robot's part in the
    /// plan changes for a while, not where a window edge or a brief meeting falls.
    pub min_phase_s: f64,
    /// Object kinds tracked as clustered entities besides the robots.
    pub object_entities: Vec<ObjectKind>,
    /// Entities of a window that come within this distance of each other (m), see
    /// each other or see one object form an interaction group, and each group is
    /// clustered alone; `None` clusters each window as one group. Reconstructed: 3 m,
    /// beyond the ~2 m at which robots recognise objects and each other.
    pub interaction_radius_m: Option<f64>,
    /// Threads that solve one re-clustering's group problems (at least 1); a run
    /// gives each worker no more than the cores per worker of its process
    /// (`jointplan_dataflows::run::solve_threads`).
    pub solve_threads: usize,
    /// How far before a re-clustering's horizon an input still to come may reach, ms
    /// (a judgement reaches [`HammerParams::reach_s`](crate::hammer::HammerParams::reach_s)
    /// back): what lies further back than any such input could unsettle is forgotten
    /// (see `Segmenter::forget`), so the segmenter's memory does not grow with the run.
    /// `None` keeps everything. The pipeline sets it from HAMMER's parameters.
    #[serde(skip)]
    pub retain_ms: Option<u64>,
}

impl Default for SegmentParams {
    fn default() -> Self {
        Self {
            recluster_every_ms: Some(5_000),
            window_ms: Some(300_000),
            n_t: 100,
            spectral: SpectralParams::default(),
            refine_by_behaviour: true,
            behaviour_window_s: 1.5,
            min_step_s: 3.0,
            min_phase_s: 30.0,
            object_entities: vec![ObjectKind::Box],
            interaction_radius_m: Some(3.0),
            solve_threads: 2,
            retain_ms: None,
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
    /// Interaction groups of the last window clustered.
    pub last_groups: usize,
    /// Samples clustered by the last re-clustering.
    pub last_samples: usize,
    /// Assignment updates emitted.
    pub updates: u64,
    /// Windows whose clustering is kept because no input can change them any more.
    pub windows_kept: u64,
    /// Kept windows reopened because an input arrived for them after all.
    pub windows_reopened: u64,
    /// Robot ticks relabelled by the last re-clustering (its windows not settled).
    pub last_relabelled: usize,
    /// Windows settled: their steps final (see `relabel.rs`).
    pub windows_settled: u64,
    /// Times settled windows were unsettled because an input arrived for them after all.
    pub windows_unsettled: u64,
    /// Robot ticks forgotten: settled, and further back than any input could reach.
    pub ticks_forgotten: u64,
    /// Inputs dropped because they reached further back than what is kept (none
    /// while every input keeps to `SegmentParams::retain_ms`).
    pub beyond_reach: u64,
}

/// An input's event time, ns.
fn input_time(i: &SegmentInput) -> i64 {
    match i {
        SegmentInput::Pose(_, p) => p.t_ns,
        SegmentInput::Object { t_ns, .. } => *t_ns,
        SegmentInput::Event(e) => e.t_ns,
        SegmentInput::Coherence(c) => c.t_ns,
    }
}

/// The robots' names in order, so that inputs sort in the names' order without
/// comparing strings: each robot has its rank among the names seen so far.
#[derive(Debug, Default)]
pub(crate) struct NameOrder {
    by_name: BTreeMap<String, RobotId>,
    rank: HashMap<RobotId, u32>,
}

impl NameOrder {
    /// Learns the names of the robots whose poses are among `inputs` (ranks are worked
    /// out again once per new name: robots are few, ticks many).
    fn learn(&mut self, inputs: &[SegmentInput]) {
        let mut new = false;
        for input in inputs {
            if let SegmentInput::Pose(id, p) = input {
                if !self.rank.contains_key(id) {
                    self.by_name.insert(p.robot.clone(), *id);
                    self.rank.insert(*id, 0);
                    new = true;
                }
            }
        }
        if new {
            for (i, id) in self.by_name.values().enumerate() {
                self.rank.insert(*id, i as u32);
            }
        }
    }

    /// The order of inputs: a total order, so that arrival order (which differs with
    /// the number of workers) never changes the result; a revision after the
    /// judgement it revises. Poses go in the names' order (a robot's first pose takes
    /// the next cluster id), never in the ids' (which follow arrival); sightings and
    /// events in their entities' (the ids of the names); coherences of different
    /// robots do not depend on each other's order.
    fn key(&self, i: &SegmentInput) -> (i64, u8, u32, EntityId, EntityId, RobotId, usize, bool) {
        let none = EntityId(0);
        match i {
            SegmentInput::Pose(id, p) => {
                let rank = self.rank.get(id).copied().unwrap_or(u32::MAX);
                (p.t_ns, 0, rank, none, none, RobotId(0), 0, false)
            }
            SegmentInput::Object {
                t_ns,
                observer,
                seen,
            } => (*t_ns, 1, 0, *observer, seen.object, RobotId(0), 0, false),
            SegmentInput::Event(e) => (e.t_ns, 2, 0, e.observer, e.subject, RobotId(0), 0, false),
            SegmentInput::Coherence(c) => {
                let h = c.hypothesis.index();
                (c.t_ns, 3, 0, none, none, c.robot, h, c.revised)
            }
        }
    }

    /// Sorts inputs into their order ([`NameOrder::key`]), learning their robots'
    /// names first.
    pub(crate) fn sort(&mut self, inputs: &mut [SegmentInput]) {
        self.learn(inputs);
        inputs.sort_by_key(|i| self.key(i));
    }
}

/// Sorts inputs by [`NameOrder::key`], with the names among them.
#[cfg(test)]
fn sort_inputs(inputs: &mut [SegmentInput]) {
    NameOrder::default().sort(inputs);
}
