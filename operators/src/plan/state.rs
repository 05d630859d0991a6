//! [`PlanState`]: the plan's segments, counts and steps, and the revision of one time.

use foldhash::{HashMap, HashMapExt};
use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};

use jointplan_schemas::{
    EntityId, EntityNames, Hypothesis, JointEvidence, Plan, PlanStep, RobotId,
};

use super::coupling::{self, CouplingParams, Motion, Tick};
use super::evidence::EvidenceCache;
use super::steps::{build_steps, diff_by_start, first_difference, overlapping};
use crate::segment::SegKey;

/// The plan's state: segment members and confidence counts, and each robot's steps.
///
/// A revision rebuilds, for each robot whose segments or counts changed, only the
/// steps from the first changed segment on (the steps before it, their ends included,
/// depend on earlier segments alone), and finds joint partners again only for steps
/// that overlap a changed step in its cluster: the partners of a step depend on the
/// steps of its own cluster that overlap it alone.
///
/// Robots are numbered as they are first seen; every per-tick structure is indexed by
/// that number (a robot's [`RobotId`] is looked up once per update, as a hash of a
/// `u32`). Names come with [`PlanState::name`]; what the output's order depends on
/// (revisions, partner lists, the plan) follows the names' order.
#[derive(Debug)]
pub struct PlanState {
    /// The index of each robot.
    ids: HashMap<RobotId, u32>,
    /// Per robot id: its name and state.
    robots: Vec<RobotState>,
    /// Robot ids in the order of their names, and each id's place in it.
    by_name: Vec<u32>,
    rank: Vec<u32>,
    /// Per cluster, the robots with steps in it, and how many.
    members: HashMap<u32, BTreeMap<u32, usize>>,
    /// Per robot changed since the last revision, what changed.
    dirty: HashMap<u32, Dirty>,
    /// Coupling evidence already worked out, by robot pair and span.
    evidence: RefCell<EvidenceCache>,
    /// The names of the objects robots' motion ticks are at.
    objects: EntityNames,
    coupling: CouplingParams,
    max_gap_ns: i64,
    /// No assignment of a tick before this time (ns) changes any more: see
    /// [`PlanState::seal`].
    sealed_ns: Option<i64>,
}

/// One robot's part of the plan's state.
#[derive(Debug, Default)]
struct RobotState {
    name: String,
    /// Its segments by `(start_ns, cluster)`.
    segments: BTreeMap<(i64, u32), SegState>,
    /// Its motion ticks in time order, for coupling.
    motion: Vec<Tick>,
    /// The gaps in its ticks longer than `max_gap_ns`: `(last tick before, first tick
    /// after)`.
    gaps: BTreeSet<(i64, i64)>,
    plan: RobotPlan,
}

/// A robot silent for longer than this between two ticks has left and come back, ms:
/// its steps end at its last tick before the silence (see [`PlanState::with_max_gap`]).
pub const DEFAULT_MAX_GAP_MS: u64 = 5_000;

/// What changed of a robot since the last revision.
#[derive(Debug)]
enum Dirty {
    /// These segments' ticks or counts.
    Segs(BTreeSet<(i64, u32)>),
    /// Its gaps, which cut every segment: all of it.
    All,
}

/// One segment's member ticks (with their multiplicities) and confidence counts.
#[derive(Debug, Default)]
struct SegState {
    ticks: BTreeMap<i64, isize>,
    counts: [i64; 5],
}

impl SegState {
    fn is_empty(&self) -> bool {
        self.ticks.is_empty() && self.counts.iter().all(|&c| c == 0)
    }

    /// Drops the member ticks before `before` that no summary reads: of those, a
    /// summary (see [`PlanState::seal`]) reads the first, the last, and the last before
    /// and first after each of the robot's `gaps`; a gap that comes later begins at
    /// the robot's last tick, the last here.
    fn fold(&mut self, before: i64, gaps: &BTreeSet<(i64, i64)>) {
        let sealed: Vec<i64> = self.ticks.range(..before).map(|(&t, _)| t).collect();
        let (Some(&first), Some(&last)) = (sealed.first(), sealed.last()) else {
            return;
        };
        if sealed.len() <= 2 {
            return;
        }
        let mut keep: BTreeSet<i64> = BTreeSet::from([first, last]);
        for &(a, b) in gaps.range((first, i64::MIN)..) {
            if a > last {
                break;
            }
            let i = sealed.partition_point(|&t| t <= a);
            keep.extend(i.checked_sub(1).map(|i| sealed[i]));
            keep.extend(sealed.get(sealed.partition_point(|&t| t < b)).copied());
        }
        for t in sealed {
            if !keep.contains(&t) {
                self.ticks.remove(&t);
            }
        }
    }
}

/// One segment of a robot as the steps are built from it, in the order of building.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub(super) struct SegSummary {
    pub(super) first: i64,
    pub(super) last: i64,
    pub(super) start: i64,
    pub(super) cluster: u32,
    pub(super) counts: [i64; 5],
}

/// One robot's segments and steps (joint partners set), and the index of each step's
/// first segment.
#[derive(Debug, Default)]
struct RobotPlan {
    segs: Vec<SegSummary>,
    /// The summaries of each segment, as they are in `segs`.
    by_seg: BTreeMap<(i64, u32), Vec<SegSummary>>,
    steps: Vec<PlanStep>,
    first_seg: Vec<usize>,
}

impl Default for PlanState {
    fn default() -> Self {
        Self::new(CouplingParams::default())
    }
}

impl PlanState {
    /// An empty plan whose joint steps are judged with `coupling`.
    pub fn new(coupling: CouplingParams) -> Self {
        Self::with_max_gap(coupling, DEFAULT_MAX_GAP_MS)
    }

    /// An empty plan whose joint steps are judged with `coupling`, and in which no step
    /// spans a silence of its robot longer than `max_gap_ms` (the robot left, or its
    /// stream stopped, and came back): a step ends at the robot's last tick before such
    /// a silence, and the next begins at its first tick after it.
    pub fn with_max_gap(coupling: CouplingParams, max_gap_ms: u64) -> Self {
        Self {
            ids: HashMap::new(),
            robots: Vec::new(),
            by_name: Vec::new(),
            rank: Vec::new(),
            members: HashMap::new(),
            dirty: HashMap::new(),
            evidence: RefCell::new(EvidenceCache::default()),
            objects: EntityNames::default(),
            coupling,
            max_gap_ns: i64::try_from(max_gap_ms.saturating_mul(1_000_000)).unwrap_or(i64::MAX),
            sealed_ns: None,
        }
    }

    /// Names object `object` `name`, for evidence that reports it (the first name
    /// given for an id stays).
    pub fn name_object(&mut self, object: EntityId, name: &str) {
        if !self.objects.contains(object) {
            self.objects.insert(object, name);
        }
    }

    /// Names robot `robot` `name`. The pipeline names each robot before its first
    /// update; a robot updated before it is named is called by its id (`#n`) until
    /// it is, as long as none of its steps has gone out. A robot keeps the name its
    /// steps went out with.
    pub fn name(&mut self, robot: RobotId, name: &str) {
        let Some(&id) = self.ids.get(&robot) else {
            self.create(robot, name.to_owned());
            return;
        };
        let state = &self.robots[id as usize];
        if state.name != name && state.plan.steps.is_empty() {
            let at = self.rank[id as usize] as usize;
            self.by_name.remove(at);
            for (i, &r) in self.by_name.iter().enumerate().skip(at) {
                self.rank[r as usize] = i as u32;
            }
            self.robots[id as usize].name = name.to_owned();
            self.place(id);
        }
    }

    /// The index of `robot`, numbered now if it is new.
    fn id(&mut self, robot: RobotId) -> u32 {
        match self.ids.get(&robot) {
            Some(&id) => id,
            None => self.create(robot, robot.to_string()),
        }
    }

    /// Numbers a new robot.
    fn create(&mut self, robot: RobotId, name: String) -> u32 {
        let id = u32::try_from(self.robots.len()).unwrap_or(u32::MAX);
        self.ids.insert(robot, id);
        self.robots.push(RobotState {
            name,
            ..RobotState::default()
        });
        self.rank.resize(self.robots.len(), 0);
        self.place(id);
        id
    }

    /// Puts robot `id` (not in `by_name`) in its place in the names' order.
    fn place(&mut self, id: u32) {
        let name = self.robots[id as usize].name.as_str();
        let at = self
            .by_name
            .partition_point(|&r| self.robots[r as usize].name.as_str() < name);
        self.by_name.insert(at, id);
        for (i, &r) in self.by_name.iter().enumerate().skip(at) {
            self.rank[r as usize] = i as u32;
        }
    }

    /// Records one robot tick's motion. Motion is evidence for the steps overlapping
    /// its time; it arrives with the tick's assignment, which marks the robot changed.
    pub fn moved(&mut self, m: Motion) {
        let id = self.id(m.robot);
        let t = m.t_ns;
        let robot = &mut self.robots[id as usize];
        let track = &mut robot.motion;
        coupling::insert(track, Tick::of(m));
        self.evidence.get_mut().tick_at(t);
        // The gap the tick fell into, if any, is now two (or none).
        let i = track.partition_point(|k| k.t_ns < t);
        let before = i.checked_sub(1).map(|j| track[j].t_ns);
        let after = track.get(i + 1).map(|k| k.t_ns);
        let gaps = &mut robot.gaps;
        let mut changed = false;
        if let (Some(a), Some(b)) = (before, after) {
            changed |= gaps.remove(&(a, b));
        }
        for (a, b) in [(before, Some(t)), (Some(t), after)] {
            if let (Some(a), Some(b)) = (a, b) {
                if b - a > self.max_gap_ns {
                    changed |= gaps.insert((a, b));
                }
            }
        }
        if changed {
            self.dirty.insert(id, Dirty::All);
        }
    }

    /// The evidence that `step` (of robot `me`) is joint with robot `other`'s steps, if
    /// it is: of the coupled steps of `other` in its cluster that overlap it (with its
    /// action, when the parameters ask for that), the longest overlap.
    fn partner(&self, me: u32, step: &PlanStep, other: u32) -> Option<JointEvidence> {
        let (mine, theirs) = (&self.robots[me as usize], &self.robots[other as usize]);
        if mine.motion.is_empty() || theirs.motion.is_empty() {
            // A robot with no motion is coupled to nobody.
            return None;
        }
        let steps = &theirs.plan.steps;
        let mut cache = self.evidence.borrow_mut();
        overlapping(steps, step)
            .map(|i| &steps[i])
            .filter(|s| !self.coupling.same_action || s.action == step.action)
            .filter_map(|s| {
                let span = (step.start_ns.max(s.start_ns), step.end_ns.min(s.end_ns));
                cache.evidence(
                    (&mine.name, me, &mine.motion),
                    (&theirs.name, other, &theirs.motion),
                    span,
                    &theirs.name,
                    &self.coupling,
                    &self.objects,
                )
            })
            .max_by(|a, b| a.overlap_ns.cmp(&b.overlap_ns).then(b.cmp(a)))
    }

    /// The robot of `seg`, marked changed in that segment.
    fn touch(&mut self, seg: &SegKey) -> u32 {
        let id = self.id(seg.0);
        if let Dirty::Segs(keys) = self
            .dirty
            .entry(id)
            .or_insert_with(|| Dirty::Segs(BTreeSet::new()))
        {
            keys.insert((seg.1, seg.2));
        }
        id
    }

    /// Drops segment `key` of robot `id` once it has neither members nor counts.
    fn drop_if_empty(&mut self, id: u32, key: (i64, u32)) {
        let segs = &mut self.robots[id as usize].segments;
        if segs.get(&key).is_some_and(SegState::is_empty) {
            segs.remove(&key);
        }
    }

    /// Applies an assignment update.
    pub fn assign(&mut self, tick: (RobotId, i64), seg: SegKey, diff: isize) {
        let id = self.touch(&seg);
        let key = (seg.1, seg.2);
        let ticks = &mut self.robots[id as usize]
            .segments
            .entry(key)
            .or_default()
            .ticks;
        let e = ticks.entry(tick.1).or_default();
        *e += diff;
        if *e == 0 {
            ticks.remove(&tick.1);
        }
        self.drop_if_empty(id, key);
    }

    /// Applies a confidence update: `count` of `(seg, h)` with difference `diff`.
    pub fn count(&mut self, key: (SegKey, Hypothesis), count: isize, diff: isize) {
        let id = self.touch(&key.0);
        let seg = (key.0 .1, key.0 .2);
        self.robots[id as usize]
            .segments
            .entry(seg)
            .or_default()
            .counts[key.1.index()] += (count * diff) as i64;
        self.drop_if_empty(id, seg);
    }

    /// Folds what no later revision reads, once no assignment of a tick before `t_ns`
    /// changes any more (the segmenter has settled and forgotten them).
    ///
    /// Only summaries with ticks at or after `t_ns` change from here on, so each
    /// robot's steps are rebuilt at most from the step holding its last summary
    /// before `t_ns`, and joint evidence is asked for spans within rebuilt steps: the
    /// motion before the earliest such step over all robots is dropped, and of the
    /// member ticks before `t_ns` only those the summaries read are kept. So memory
    /// follows the steps still open to revision (a robot that left keeps its last
    /// step's motion, and with it everyone's since), not the length of the run.
    pub fn seal(&mut self, t_ns: i64) {
        if self.sealed_ns.is_some_and(|s| s >= t_ns) {
            return;
        }
        self.sealed_ns = Some(t_ns);
        let keep_from = self
            .robots
            .iter()
            .filter_map(|r| {
                let rp = &r.plan;
                let j = rp
                    .segs
                    .iter()
                    .position(|s| s.last >= t_ns)
                    .unwrap_or(rp.segs.len());
                let s = rp.first_seg.partition_point(|&f| f < j).saturating_sub(1);
                rp.steps.get(s).map(|step| step.start_ns)
            })
            .fold(t_ns, i64::min);
        for robot in &mut self.robots {
            for seg in robot.segments.values_mut() {
                seg.fold(t_ns, &robot.gaps);
            }
            let d = robot.motion.partition_point(|m| m.t_ns < keep_from);
            robot.motion.drain(..d);
        }
    }

    /// The summaries of one segment of `robot`: one per run of its ticks between the
    /// robot's gaps, in time order (none if the segment has no ticks).
    fn seg_summaries(robot: &RobotState, (start, cluster): (i64, u32)) -> Vec<SegSummary> {
        let Some(seg) = robot.segments.get(&(start, cluster)) else {
            return Vec::new();
        };
        let (Some((&first, _)), Some((&last, _))) =
            (seg.ticks.first_key_value(), seg.ticks.last_key_value())
        else {
            return Vec::new();
        };
        let summary = |first, last| SegSummary {
            first,
            last,
            start,
            cluster,
            counts: seg.counts,
        };
        let mut out = Vec::new();
        let mut run_first = first;
        for &(a, b) in robot.gaps.range((first, i64::MIN)..) {
            if b > last {
                break;
            }
            let before = seg.ticks.range(run_first..=a).next_back();
            let after = seg.ticks.range(b..).next();
            if let (Some((&before, _)), Some((&after, _))) = (before, after) {
                out.push(summary(run_first, before));
                run_first = after;
            }
        }
        out.push(summary(run_first, last));
        out
    }

    /// Brings `robot`'s segment summaries up to date after `dirty`; returns the first
    /// index from which they may differ from before (`None`: unchanged).
    fn update_segs(robot: &mut RobotState, dirty: Dirty) -> Option<usize> {
        let keys = match dirty {
            Dirty::All => {
                let by_seg: BTreeMap<(i64, u32), Vec<SegSummary>> = robot
                    .segments
                    .keys()
                    .map(|&k| (k, Self::seg_summaries(robot, k)))
                    .filter(|(_, summaries)| !summaries.is_empty())
                    .collect();
                // In the order steps are built from them.
                let mut segs: Vec<SegSummary> = by_seg.values().flatten().cloned().collect();
                segs.sort_unstable();
                let rp = &mut robot.plan;
                let d = first_difference(&rp.segs, &segs);
                rp.segs = segs;
                rp.by_seg = by_seg;
                return d;
            }
            Dirty::Segs(keys) => keys,
        };
        let fresh: Vec<((i64, u32), Vec<SegSummary>)> = keys
            .into_iter()
            .map(|k| (k, Self::seg_summaries(robot, k)))
            .collect();
        let rp = &mut robot.plan;
        // Edits at or after `d` only: the summaries before it are as they were.
        let mut d: Option<usize> = None;
        for (key, new) in fresh {
            let old = rp.by_seg.get(&key).map_or(&[][..], Vec::as_slice);
            if old == new.as_slice() {
                continue;
            }
            for s in old {
                if let Ok(i) = rp.segs.binary_search(s) {
                    rp.segs.remove(i);
                    d = Some(d.map_or(i, |d| d.min(i)));
                }
            }
            for s in &new {
                let i = rp.segs.binary_search(s).unwrap_or_else(|i| i);
                rp.segs.insert(i, s.clone());
                d = Some(d.map_or(i, |d| d.min(i)));
            }
            if new.is_empty() {
                rp.by_seg.remove(&key);
            } else {
                rp.by_seg.insert(key, new);
            }
        }
        d
    }

    /// The changes to the plan since the last call: `(retracted, added)` steps.
    pub fn revise(&mut self) -> (Vec<PlanStep>, Vec<PlanStep>) {
        self.evidence.get_mut().next_generation();
        // Per robot (in name order), the steps from the first changed segment on: old
        // and new.
        let mut dirty: Vec<(u32, Dirty)> = self.dirty.drain().collect();
        dirty.sort_unstable_by_key(|&(id, _)| self.rank[id as usize]);
        let mut tails: Vec<(u32, usize, Vec<PlanStep>)> = Vec::new();
        for (id, dirty) in dirty {
            let robot = &mut self.robots[id as usize];
            let Some(d) = Self::update_segs(robot, dirty) else {
                continue;
            };
            let rp = &mut robot.plan;
            // The step holding segment d - 1 ends where segment d starts.
            let s = rp.first_seg.partition_point(|&f| f < d).saturating_sub(1);
            let i0 = rp.first_seg.get(s).copied().unwrap_or(0);
            let old_tail = rp.steps.split_off(s);
            rp.first_seg.truncate(s);
            let gap = self.max_gap_ns;
            build_steps(
                &robot.name,
                &rp.segs,
                i0,
                gap,
                &mut rp.steps,
                &mut rp.first_seg,
            );
            for step in &old_tail {
                if let Some(robots) = self.members.get_mut(&step.cluster) {
                    if let Some(n) = robots.get_mut(&id) {
                        *n -= 1;
                        if *n == 0 {
                            robots.remove(&id);
                        }
                    }
                    if robots.is_empty() {
                        self.members.remove(&step.cluster);
                    }
                }
            }
            for step in &rp.steps[s..] {
                *self
                    .members
                    .entry(step.cluster)
                    .or_default()
                    .entry(id)
                    .or_default() += 1;
            }
            tails.push((id, s, old_tail));
        }
        if tails.is_empty() {
            return (Vec::new(), Vec::new());
        }

        // Steps whose partners may have changed: every new step, and every step that
        // overlaps a changed step, old or new, in its cluster.
        // Only robots with a step in a cluster can overlap a step there: look them up
        // by cluster, so the cost follows the clusters' sizes, not the fleet's. Every
        // step whose partners may change is in a cluster of a changed step.
        let steps_of = |id: u32| &self.robots[id as usize].plan.steps;
        let mut changed: Vec<u32> = tails
            .iter()
            .flat_map(|&(id, s, ref old)| {
                old.iter()
                    .chain(&steps_of(id)[s..])
                    .map(|step| step.cluster)
            })
            .collect();
        changed.sort_unstable();
        changed.dedup();
        // Each cluster's robots in name order.
        let members: HashMap<u32, Vec<u32>> = changed
            .into_iter()
            .filter_map(|c| {
                let mut robots: Vec<u32> = self.members.get(&c)?.keys().copied().collect();
                robots.sort_unstable_by_key(|&r| self.rank[r as usize]);
                Some((c, robots))
            })
            .collect();
        let in_cluster = |c: u32| members.get(&c).map_or(&[][..], Vec::as_slice);
        // By (rank, step index): in name order.
        let mut affected: BTreeSet<(u32, usize)> = BTreeSet::new();
        for &(id, s, ref old_tail) in &tails {
            let new_tail = &steps_of(id)[s..];
            let rank = self.rank[id as usize];
            for i in 0..new_tail.len() {
                affected.insert((rank, s + i));
            }
            for step in old_tail.iter().chain(new_tail) {
                for &other in in_cluster(step.cluster) {
                    for i in overlapping(steps_of(other), step) {
                        affected.insert((self.rank[other as usize], i));
                    }
                }
            }
        }
        // A new step takes its partners; a step before its robot's tail is retracted
        // and added again when its partners changed.
        let tail_from: HashMap<u32, usize> = tails.iter().map(|&(r, s, _)| (r, s)).collect();
        let mut partners: Vec<(u32, usize, bool, Vec<JointEvidence>)> = Vec::new();
        for (rank, i) in affected {
            let id = self.by_name[rank as usize];
            let step = &steps_of(id)[i];
            let with: Vec<JointEvidence> = in_cluster(step.cluster)
                .iter()
                .filter(|&&other| other != id)
                .filter_map(|&other| self.partner(id, step, other))
                .collect();
            let in_tail = tail_from.get(&id).is_some_and(|&s| i >= s);
            if in_tail || with != step.joint {
                partners.push((id, i, in_tail, with));
            }
        }
        let (mut retracted, mut added) = (Vec::new(), Vec::new());
        for (id, i, in_tail, with) in partners {
            let step = &mut self.robots[id as usize].plan.steps[i];
            if !in_tail {
                retracted.push(step.clone());
            }
            step.joint_with = with.iter().map(|e| e.robot.clone()).collect();
            step.joint = with;
            if !in_tail {
                added.push(step.clone());
            }
        }
        for (id, s, old_tail) in &tails {
            let new_tail = &self.robots[*id as usize].plan.steps[*s..];
            diff_by_start(old_tail, new_tail, |was, step| {
                if was {
                    retracted.push(step.clone());
                } else {
                    added.push(step.clone());
                }
            });
        }
        (retracted, added)
    }

    /// The plan as of the updates applied so far.
    pub fn plan(&mut self) -> Plan {
        self.revise();
        let mut plan = Plan::empty();
        plan.steps = self
            .by_name
            .iter()
            .flat_map(|&id| self.robots[id as usize].plan.steps.iter().cloned())
            .collect();
        plan.refresh_summary();
        plan
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointplan_schemas::Revision;

    /// The robots' ids in these tests: their places in `NAMES`.
    const NAMES: [&str; 7] = ["a", "b", "c", "r0", "r1", "r2", "r3"];

    fn rid(robot: &str) -> RobotId {
        RobotId(NAMES.iter().position(|n| *n == robot).unwrap_or(99) as u32)
    }

    /// `s` with every robot of these tests named, as the pipeline names robots before
    /// their first updates.
    fn named(mut s: PlanState) -> PlanState {
        for n in NAMES {
            s.name(rid(n), n);
        }
        for o in ["box1", "box2"] {
            s.name_object(EntityId::of(o), o);
        }
        s
    }

    fn seg(robot: &str, start: i64, cluster: u32) -> SegKey {
        (rid(robot), start, cluster)
    }

    /// A robot tick's motion at `(x, 0)`, at object `near`.
    fn motion(robot: &str, t_ns: i64, x: f64, near: Option<&str>) -> Motion {
        Motion {
            robot: rid(robot),
            t_ns,
            x,
            y: 0.0,
            theta: 0.0,
            v: 0.0,
            near: near.map(EntityId::of),
        }
    }

    #[test]
    fn joint_steps_share_a_cluster_overlap_and_an_object() {
        let mut s = named(PlanState::default());
        for t in [0, 10, 20, 30] {
            s.assign((rid("a"), t), seg("a", 0, 1), 1);
            s.assign((rid("b"), t + 5), seg("b", 5, 1), 1);
            s.moved(motion("a", t, 0.0, Some("box1")));
            s.moved(motion("b", t + 5, 0.6, Some("box1")));
        }
        s.count((seg("a", 0, 1), Hypothesis::Push), 4, 1);
        s.count((seg("b", 5, 1), Hypothesis::Push), 4, 1);
        let p = s.plan();
        assert_eq!(p.steps.len(), 2);
        assert_eq!(p.steps[0].joint_with, vec!["b".to_string()]);
        let e = &p.steps[0].joint[0];
        assert_eq!((e.robot.as_str(), e.overlap_ns), ("b", 25));
        assert_eq!(
            (e.mean_distance_mm, e.object.as_deref()),
            (600, Some("box1"))
        );
        assert_eq!(p.steps[1].joint_with, vec!["a".to_string()]);
        assert_eq!(p.clusters, 1);
        assert_eq!(p.coalitions.len(), 1);
        let c = &p.coalitions[0];
        assert_eq!(c.robots, vec!["a".to_string(), "b".to_string()]);
        assert_eq!((c.start_ns, c.end_ns, c.action), (5, 30, Hypothesis::Push));
        assert_eq!(c.object.as_deref(), Some("box1"));
    }

    /// The plan's steps as `(start_ns, end_ns)`.
    fn spans(s: &mut PlanState) -> Vec<(i64, i64)> {
        s.plan()
            .steps
            .iter()
            .map(|p| (p.start_ns, p.end_ns))
            .collect()
    }

    #[test]
    fn no_step_spans_a_robot_that_was_away() {
        // One robot, one segment: ticks every 0.5 s for 10 s, away for 12 s, back for
        // 5 s; the same action and cluster throughout.
        let ms = 1_000_000;
        let times: Vec<i64> = (0..20).chain(44..54).map(|k| k * 500 * ms).collect();
        for gap_ms in [DEFAULT_MAX_GAP_MS, 20_000] {
            let mut s = named(PlanState::with_max_gap(CouplingParams::default(), gap_ms));
            for &t in &times {
                s.assign((rid("a"), t), seg("a", 0, 1), 1);
                s.moved(motion("a", t, 0.0, None));
            }
            s.count((seg("a", 0, 1), Hypothesis::Search), 30, 1);
            let spans = spans(&mut s);
            if gap_ms == DEFAULT_MAX_GAP_MS {
                // The step before the silence ends at the last tick before it.
                assert_eq!(spans, [(0, 9_500 * ms), (22_000 * ms, 26_500 * ms)]);
            } else {
                assert_eq!(spans, [(0, 26_500 * ms)]);
            }
        }
        // A second segment after the silence: the first step still ends at its last
        // tick, not where the next begins.
        let mut s = named(PlanState::default());
        for &t in &times {
            let key = if t < 10_000 * ms {
                seg("a", 0, 1)
            } else {
                seg("a", 22_000 * ms, 2)
            };
            s.assign((rid("a"), t), key, 1);
            s.moved(motion("a", t, 0.0, None));
        }
        assert_eq!(spans(&mut s), [(0, 9_500 * ms), (22_000 * ms, 26_500 * ms)]);
    }

    #[test]
    fn same_cluster_and_overlap_without_coupling_is_not_joint() {
        let mut s = named(PlanState::default());
        for t in [0, 10, 20, 30] {
            s.assign((rid("a"), t), seg("a", 0, 1), 1);
            s.assign((rid("b"), t), seg("b", 0, 1), 1);
            // Far apart, at no common object: two robots searching one room.
            s.moved(motion("a", t, 0.0, None));
            s.moved(motion("b", t, 6.0, Some("box1")));
        }
        let p = s.plan();
        assert_eq!(p.steps.len(), 2);
        assert!(p
            .steps
            .iter()
            .all(|s| s.joint_with.is_empty() && s.joint.is_empty()));
        assert!(p.coalitions.is_empty());
    }

    #[test]
    fn joint_partners_of_coupled_robots_match_all_pairs() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(5);
        // Every robot always at one box: every same-cluster overlap is coupled.
        let coupling = CouplingParams {
            min_ticks: 1,
            ..CouplingParams::default()
        };
        for _ in 0..20 {
            let mut s = named(PlanState::new(coupling.clone()));
            for r in 0..4 {
                let robot = format!("r{r}");
                let mut start = 0;
                for t in 0..60 {
                    if rng.next_f64() < 0.15 {
                        start = t * 10;
                    }
                    let cluster = (start / 10 % 3) as u32;
                    s.assign((rid(&robot), t * 10), seg(&robot, start, cluster), 1);
                    s.moved(motion(&robot, t * 10, 0.0, Some("box1")));
                }
            }
            let p = s.plan();
            for a in &p.steps {
                let want: BTreeSet<&str> = p
                    .steps
                    .iter()
                    .filter(|b| {
                        b.robot != a.robot
                            && b.cluster == a.cluster
                            && b.start_ns < a.end_ns
                            && a.start_ns < b.end_ns
                    })
                    .map(|b| b.robot.as_str())
                    .collect();
                let got: BTreeSet<&str> = a.joint_with.iter().map(String::as_str).collect();
                assert_eq!(got, want, "{a:?}");
            }
        }
    }

    #[test]
    fn revisions_equal_a_fresh_build_after_every_update() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(21);
        let mut live = named(PlanState::default());
        let mut applied = Plan::empty();
        let mut log: Vec<(bool, SegKey, i64, isize)> = Vec::new();
        let mut moves: Vec<Motion> = Vec::new();
        let mut joint_seen = false;
        let mut current: BTreeMap<(usize, i64), SegKey> = BTreeMap::new();
        for step in 0..400 {
            let r = (rng.next_f64() * 3.0) as usize;
            let robot = format!("r{r}");
            let t = (step / 3) as i64 * 10;
            if rng.next_f64() < 0.1 {
                // A re-clustering moves one earlier tick to another segment.
                if let Some((&(rr, tt), old)) = current.iter().find(|((rr, _), _)| *rr == r) {
                    let old = *old;
                    let new = seg(&robot, tt, (rng.next_f64() * 4.0) as u32);
                    live.assign((rid(&robot), tt), old, -1);
                    log.push((true, old, tt, -1));
                    live.assign((rid(&robot), tt), new, 1);
                    log.push((true, new, tt, 1));
                    current.insert((rr, tt), new);
                }
            } else if let std::collections::btree_map::Entry::Vacant(slot) = current.entry((r, t)) {
                let sg = seg(&robot, t - t % 50, (t / 50 % 3) as u32);
                // Robots sometimes at one of two boxes, so some overlaps are joint.
                let near = match (rng.next_f64() * 3.0) as usize {
                    0 => None,
                    1 => Some("box1"),
                    _ => Some("box2"),
                };
                let m = motion(&robot, t, r as f64 * 0.5, near);
                live.moved(m.clone());
                moves.push(m);
                live.assign((rid(&robot), t), sg, 1);
                log.push((true, sg, t, 1));
                let h = (rng.next_f64() * 5.0) as usize;
                live.count((sg, Hypothesis::ALL[h]), 1, 1);
                log.push((false, sg, h as i64, 1));
                slot.insert(sg);
            }
            let mut fresh = named(PlanState::default());
            for m in &moves {
                fresh.moved(m.clone());
            }
            for (is_assign, sg, x, d) in &log {
                if *is_assign {
                    fresh.assign((sg.0, *x), *sg, *d);
                } else {
                    fresh.count((*sg, Hypothesis::ALL[*x as usize]), 1, *d);
                }
            }
            // Each revision, applied to the plan before it, gives the fresh plan.
            let (retracted, added) = live.revise();
            applied.apply(&Revision {
                t_ns: 0,
                wall_ns: 0,
                retracted,
                added,
            });
            let want = fresh.plan();
            joint_seen |= want.steps.iter().any(|s| !s.joint.is_empty());
            assert_eq!(applied, want, "after update {step}");
            assert_eq!(live.plan(), want, "after update {step}");
        }
        assert!(joint_seen, "the updates made joint steps");
    }

    #[test]
    fn sealing_changes_no_revision() {
        // Two plans take the same updates, 2 Hz ticks of three robots over 25 s
        // segments whose cluster holds for 100 s (long steps, joint at a box), robot
        // r2 away twice for about 20 s (gaps, one inside a segment), and
        // re-clusterings that move recent ticks, some right after the seal; one is
        // sealed as it goes (ticks before the seal never move again, as the segmenter
        // promises). Their revisions are the same, and the sealed one keeps less.
        let mut rng = jointplan_schemas::rng::SplitMix64::new(8);
        let (mut sealed, mut whole) = (named(PlanState::default()), named(PlanState::default()));
        let ms = 1_000_000i64;
        let mut current: BTreeMap<(i64, usize), SegKey> = BTreeMap::new();
        let mut seal = i64::MIN;
        let mut joint = 0;
        let away = |i: i64| (310..345).contains(&i) || (905..950).contains(&i);
        for i in 0..1200i64 {
            let t = i * 500 * ms;
            for r in 0..3usize {
                if r == 2 && away(i) {
                    continue;
                }
                let robot = format!("r{r}");
                let sg = seg(
                    &robot,
                    t - t % (25_000 * ms),
                    (t / (100_000 * ms) % 3) as u32,
                );
                let near = (r < 2 && i % 200 < 120).then_some("box1");
                let m = motion(&robot, t, r as f64 * 0.5, near);
                let h = match (near, rng.next_f64() < 0.8) {
                    (Some(_), _) => Hypothesis::Push,
                    (None, true) => Hypothesis::Search,
                    (None, false) => Hypothesis::Idle,
                };
                for s in [&mut sealed, &mut whole] {
                    s.moved(m.clone());
                    s.assign((rid(&robot), t), sg, 1);
                    s.count((sg, h), 1, 1);
                }
                current.insert((t, r), sg);
            }
            if i % 10 == 9 {
                // A re-clustering moves a tick after the seal to another cluster:
                // a recent one, or one of the first ten after the seal.
                let from = if rng.next_f64() < 0.5 {
                    seal
                } else {
                    t - 60_000 * ms
                };
                let ticks: Vec<_> = current.range((from.max(seal), 0)..).take(30).collect();
                let k = (rng.next_f64() * ticks.len() as f64) as usize;
                if let Some((&(tt, r), &old)) = ticks.get(k) {
                    let new = (old.0, old.1, (old.2 + 1) % 4);
                    for s in [&mut sealed, &mut whole] {
                        s.assign((old.0, tt), old, -1);
                        s.assign((old.0, tt), new, 1);
                    }
                    current.insert((tt, r), new);
                }
            }
            let (a, b) = (sealed.revise(), whole.revise());
            assert_eq!(a, b, "at tick {i}");
            joint += a.1.iter().filter(|s| !s.joint.is_empty()).count();
            if i % 100 == 99 {
                seal = t - 90_000 * ms;
                sealed.seal(seal);
            }
        }
        assert!(joint > 0, "the updates made joint steps");
        assert_eq!(sealed.plan(), whole.plan());
        let size = |s: &PlanState| -> (usize, usize) {
            let ticks = s
                .robots
                .iter()
                .flat_map(|r| r.segments.values())
                .map(|g| g.ticks.len());
            (ticks.sum(), s.robots.iter().map(|r| r.motion.len()).sum())
        };
        let ((st, sm), (wt, wm)) = (size(&sealed), size(&whole));
        let all = 3 * 1200 - (345 - 310) - (950 - 905);
        assert_eq!((wt, wm), (all as usize, all as usize));
        assert!(st < wt / 3, "member ticks kept: {st} of {wt}");
        assert!(sm < wm / 2, "motion ticks kept: {sm} of {wm}");
    }

    /// Ids follow arrival, names give the order: robots numbered in one order and
    /// named in another come out in their names' order, each step under its robot's
    /// name.
    #[test]
    fn output_follows_names_not_ids() {
        let mut s = PlanState::default();
        let (first, second) = (RobotId(7), RobotId(3));
        for (robot, t) in [(first, 0), (second, 0), (first, 10), (second, 10)] {
            s.assign((robot, t), (robot, 0, 1), 1);
        }
        s.name(first, "b");
        s.name(second, "z");
        s.name(first, "a");
        let robots: Vec<String> = s.plan().steps.into_iter().map(|p| p.robot).collect();
        assert_eq!(robots, ["a", "z"]);
        // Once its steps are out, a robot keeps its name.
        s.name(first, "zz");
        let robots: Vec<String> = s.plan().steps.into_iter().map(|p| p.robot).collect();
        assert_eq!(robots, ["a", "z"]);
        let unnamed = RobotId(9);
        s.assign((unnamed, 20), (unnamed, 20, 1), 1);
        assert_eq!(
            s.plan().steps[0].robot,
            "#9",
            "an unnamed robot goes by its id"
        );
    }

    #[test]
    fn retraction_moves_a_boundary() {
        let mut s = named(PlanState::default());
        for t in 0..4 {
            s.assign((rid("a"), t), seg("a", 0, 1), 1);
        }
        s.count((seg("a", 0, 1), Hypothesis::Search), 4, 1);
        // Re-clustering: ticks 2 and 3 move to a new step with Dock.
        for t in 2..4 {
            s.assign((rid("a"), t), seg("a", 0, 1), -1);
            s.assign((rid("a"), t), seg("a", 2, 2), 1);
        }
        s.count((seg("a", 0, 1), Hypothesis::Search), 4, -1);
        s.count((seg("a", 0, 1), Hypothesis::Search), 2, 1);
        s.count((seg("a", 2, 2), Hypothesis::Dock), 2, 1);
        let p = s.plan();
        let acts: Vec<_> = p
            .steps
            .iter()
            .map(|s| (s.start_ns, s.end_ns, s.action))
            .collect();
        assert_eq!(
            acts,
            vec![(0, 2, Hypothesis::Search), (2, 3, Hypothesis::Dock)]
        );
    }
}
