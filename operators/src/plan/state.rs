//! [`PlanState`]: the plan's segments, counts and steps, and the revision of one time.

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet, HashMap};

use jointplan_schemas::{Hypothesis, JointEvidence, Plan, PlanStep};

use super::coupling::{self, CouplingParams, EvidenceCache, Motion, Tick};
use super::steps::{build_steps, diff_by_start, first_difference, overlapping};
use crate::segment::SegKey;

/// The plan's state: segment members and confidence counts, and each robot's steps.
///
/// A revision rebuilds, for each robot whose segments or counts changed, only the
/// steps from the first changed segment on (the steps before it, their ends included,
/// depend on earlier segments alone), and finds joint partners again only for steps
/// that overlap a changed step in its cluster: the partners of a step depend on the
/// steps of its own cluster that overlap it alone.
#[derive(Debug)]
pub struct PlanState {
    /// Per robot, its segments by `(start_ns, cluster)`.
    segments: BTreeMap<String, BTreeMap<(i64, u32), SegState>>,
    robots: BTreeMap<String, RobotPlan>,
    /// Per cluster, the robots with steps in it, and how many.
    members: HashMap<u32, BTreeMap<String, usize>>,
    /// Per robot changed since the last revision, what changed.
    dirty: BTreeMap<String, Dirty>,
    /// Per robot, its motion ticks in time order, for coupling, and a small id for it.
    motion: BTreeMap<String, (u32, Vec<Tick>)>,
    /// Coupling evidence already worked out, by robot pair and span.
    evidence: RefCell<EvidenceCache>,
    /// Per robot, the gaps in its ticks longer than `max_gap_ns`: `(last tick before,
    /// first tick after)`.
    gaps: BTreeMap<String, BTreeSet<(i64, i64)>>,
    coupling: CouplingParams,
    max_gap_ns: i64,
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
            segments: BTreeMap::new(),
            robots: BTreeMap::new(),
            members: HashMap::new(),
            dirty: BTreeMap::new(),
            motion: BTreeMap::new(),
            evidence: RefCell::new(EvidenceCache::default()),
            gaps: BTreeMap::new(),
            coupling,
            max_gap_ns: i64::try_from(max_gap_ms.saturating_mul(1_000_000)).unwrap_or(i64::MAX),
        }
    }

    /// Records one robot tick's motion. Motion is evidence for the steps overlapping
    /// its time; it arrives with the tick's assignment, which marks the robot changed.
    pub fn moved(&mut self, m: Motion) {
        if !self.motion.contains_key(&m.robot) {
            let id = u32::try_from(self.motion.len()).unwrap_or(u32::MAX);
            self.motion.insert(m.robot.clone(), (id, Vec::new()));
        }
        let robot = m.robot.clone();
        let t = m.t_ns;
        if let Some((_, track)) = self.motion.get_mut(&robot) {
            coupling::insert(track, Tick::from(m));
            self.evidence.get_mut().tick_at(t);
            // The gap the tick fell into, if any, is now two (or none).
            let i = track.partition_point(|k| k.t_ns < t);
            let before = i.checked_sub(1).map(|j| track[j].t_ns);
            let after = track.get(i + 1).map(|k| k.t_ns);
            let gaps = self.gaps.entry(robot.clone()).or_default();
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
                self.dirty.insert(robot, Dirty::All);
            }
        }
    }

    /// The evidence that `step` is joint with robot `other`'s steps, if it is: of the
    /// coupled steps of `other` in its cluster that overlap it (with its action, when
    /// the parameters ask for that), the longest overlap.
    fn partner(&self, step: &PlanStep, other: &str, steps: &[PlanStep]) -> Option<JointEvidence> {
        let (Some((me, mine)), Some((them, theirs))) =
            (self.motion.get(&step.robot), self.motion.get(other))
        else {
            // A robot with no motion is coupled to nobody.
            return None;
        };
        let mut cache = self.evidence.borrow_mut();
        overlapping(steps, step)
            .map(|i| &steps[i])
            .filter(|s| !self.coupling.same_action || s.action == step.action)
            .filter_map(|s| {
                let span = (step.start_ns.max(s.start_ns), step.end_ns.min(s.end_ns));
                cache.evidence(
                    (&step.robot, *me, mine),
                    (other, *them, theirs),
                    span,
                    other,
                    &self.coupling,
                )
            })
            .max_by(|a, b| a.overlap_ns.cmp(&b.overlap_ns).then(b.cmp(a)))
    }

    fn touch(&mut self, seg: &SegKey) {
        if !self.dirty.contains_key(&seg.0) {
            self.dirty
                .insert(seg.0.clone(), Dirty::Segs(BTreeSet::new()));
        }
        if let Some(Dirty::Segs(keys)) = self.dirty.get_mut(&seg.0) {
            keys.insert((seg.1, seg.2));
        }
    }

    /// The state of segment `seg`, created if new.
    fn seg_mut(&mut self, seg: &SegKey) -> &mut SegState {
        if !self.segments.contains_key(&seg.0) {
            self.segments.insert(seg.0.clone(), BTreeMap::new());
        }
        let Some(segs) = self.segments.get_mut(&seg.0) else {
            unreachable!("inserted above")
        };
        segs.entry((seg.1, seg.2)).or_default()
    }

    /// Drops segment `seg` once it has neither members nor counts.
    fn drop_if_empty(&mut self, seg: &SegKey) {
        if let Some(segs) = self.segments.get_mut(&seg.0) {
            if segs.get(&(seg.1, seg.2)).is_some_and(SegState::is_empty) {
                segs.remove(&(seg.1, seg.2));
            }
            if segs.is_empty() {
                self.segments.remove(&seg.0);
            }
        }
    }

    /// Applies an assignment update.
    pub fn assign(&mut self, tick: (String, i64), seg: SegKey, diff: isize) {
        self.touch(&seg);
        let ticks = &mut self.seg_mut(&seg).ticks;
        let e = ticks.entry(tick.1).or_default();
        *e += diff;
        if *e == 0 {
            ticks.remove(&tick.1);
        }
        self.drop_if_empty(&seg);
    }

    /// Applies a confidence update: `count` of `(seg, h)` with difference `diff`.
    pub fn count(&mut self, key: (SegKey, Hypothesis), count: isize, diff: isize) {
        self.touch(&key.0);
        self.seg_mut(&key.0).counts[key.1.index()] += (count * diff) as i64;
        self.drop_if_empty(&key.0);
    }

    /// The summaries of one segment of `robot`: one per run of its ticks between the
    /// robot's gaps, in time order (none if the segment has no ticks).
    fn seg_summaries(&self, robot: &str, (start, cluster): (i64, u32)) -> Vec<SegSummary> {
        let Some(seg) = self
            .segments
            .get(robot)
            .and_then(|s| s.get(&(start, cluster)))
        else {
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
        let no_gaps = BTreeSet::new();
        let gaps = self.gaps.get(robot).unwrap_or(&no_gaps);
        let mut run_first = first;
        for &(a, b) in gaps.range((first, i64::MIN)..) {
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
    fn update_segs(&mut self, robot: &str, dirty: Dirty) -> Option<usize> {
        let keys = match dirty {
            Dirty::All => {
                let by_seg: BTreeMap<(i64, u32), Vec<SegSummary>> = self
                    .segments
                    .get(robot)
                    .into_iter()
                    .flat_map(|s| s.keys())
                    .map(|&k| (k, self.seg_summaries(robot, k)))
                    .filter(|(_, summaries)| !summaries.is_empty())
                    .collect();
                // In the order steps are built from them.
                let mut segs: Vec<SegSummary> = by_seg.values().flatten().cloned().collect();
                segs.sort_unstable();
                let rp = self.robots.entry(robot.to_string()).or_default();
                let d = first_difference(&rp.segs, &segs);
                rp.segs = segs;
                rp.by_seg = by_seg;
                return d;
            }
            Dirty::Segs(keys) => keys,
        };
        let fresh: Vec<((i64, u32), Vec<SegSummary>)> = keys
            .into_iter()
            .map(|k| (k, self.seg_summaries(robot, k)))
            .collect();
        let rp = self.robots.entry(robot.to_string()).or_default();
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
        // Per robot, the steps from the first changed segment on: old and new.
        let mut tails: Vec<(String, usize, Vec<PlanStep>)> = Vec::new();
        for (robot, dirty) in std::mem::take(&mut self.dirty) {
            let Some(d) = self.update_segs(&robot, dirty) else {
                continue;
            };
            let rp = self.robots.entry(robot.clone()).or_default();
            // The step holding segment d - 1 ends where segment d starts.
            let s = rp.first_seg.partition_point(|&f| f < d).saturating_sub(1);
            let i0 = rp.first_seg.get(s).copied().unwrap_or(0);
            let old_tail = rp.steps.split_off(s);
            rp.first_seg.truncate(s);
            let gap = self.max_gap_ns;
            build_steps(&robot, &rp.segs, i0, gap, &mut rp.steps, &mut rp.first_seg);
            for step in &old_tail {
                if let Some(robots) = self.members.get_mut(&step.cluster) {
                    if let Some(n) = robots.get_mut(&robot) {
                        *n -= 1;
                        if *n == 0 {
                            robots.remove(&robot);
                        }
                    }
                    if robots.is_empty() {
                        self.members.remove(&step.cluster);
                    }
                }
            }
            for step in &rp.steps[s..] {
                let robots = self.members.entry(step.cluster).or_default();
                if let Some(n) = robots.get_mut(&robot) {
                    *n += 1;
                } else {
                    robots.insert(robot.clone(), 1);
                }
            }
            tails.push((robot, s, old_tail));
        }
        if tails.is_empty() {
            return (Vec::new(), Vec::new());
        }

        // Steps whose partners may have changed: every new step, and every step that
        // overlaps a changed step, old or new, in its cluster.
        // Only robots with a step in a cluster can overlap a step there: look them up
        // by cluster, so the cost follows the clusters' sizes, not the fleet's. Every
        // step whose partners may change is in a cluster of a changed step.
        let mut changed: Vec<u32> = tails
            .iter()
            .flat_map(|(robot, s, old)| {
                old.iter()
                    .chain(&self.robots[robot].steps[*s..])
                    .map(|step| step.cluster)
            })
            .collect();
        changed.sort_unstable();
        changed.dedup();
        let members: HashMap<u32, Vec<(&str, &RobotPlan)>> = changed
            .into_iter()
            .filter_map(|c| {
                let robots = self.members.get(&c)?;
                let plans = robots.keys().map(|r| (r.as_str(), &self.robots[r]));
                Some((c, plans.collect()))
            })
            .collect();
        let in_cluster = |c: u32| members.get(&c).map_or(&[][..], Vec::as_slice);
        let mut affected: BTreeSet<(&str, usize)> = BTreeSet::new();
        for (robot, s, old_tail) in &tails {
            let new_tail = &self.robots[robot].steps[*s..];
            for i in 0..new_tail.len() {
                affected.insert((robot.as_str(), s + i));
            }
            for step in old_tail.iter().chain(new_tail) {
                for &(other, rp) in in_cluster(step.cluster) {
                    for i in overlapping(&rp.steps, step) {
                        affected.insert((other, i));
                    }
                }
            }
        }
        // A new step takes its partners; a step before its robot's tail is retracted
        // and added again when its partners changed.
        let tail_from: BTreeMap<&str, usize> =
            tails.iter().map(|(r, s, _)| (r.as_str(), *s)).collect();
        let mut partners: Vec<(String, usize, bool, Vec<JointEvidence>)> = Vec::new();
        for (robot, i) in affected {
            let step = &self.robots[robot].steps[i];
            let with: Vec<JointEvidence> = in_cluster(step.cluster)
                .iter()
                .filter(|(other, _)| *other != robot)
                .filter_map(|(other, rp)| self.partner(step, other, &rp.steps))
                .collect();
            let in_tail = tail_from.get(robot).is_some_and(|&s| i >= s);
            if in_tail || with != step.joint {
                partners.push((robot.to_string(), i, in_tail, with));
            }
        }
        let (mut retracted, mut added) = (Vec::new(), Vec::new());
        for (robot, i, in_tail, with) in partners {
            let Some(rp) = self.robots.get_mut(&robot) else {
                continue;
            };
            let step = &mut rp.steps[i];
            if !in_tail {
                retracted.push(step.clone());
            }
            step.joint_with = with.iter().map(|e| e.robot.clone()).collect();
            step.joint = with;
            if !in_tail {
                added.push(step.clone());
            }
        }
        for (robot, s, old_tail) in &tails {
            diff_by_start(old_tail, &self.robots[robot].steps[*s..], |was, step| {
                if was {
                    retracted.push(step.clone());
                } else {
                    added.push(step.clone());
                }
            });
        }
        self.robots.retain(|_, rp| !rp.segs.is_empty());
        (retracted, added)
    }

    /// The plan as of the updates applied so far.
    pub fn plan(&mut self) -> Plan {
        self.revise();
        let mut plan = Plan::empty();
        plan.steps = self
            .robots
            .values()
            .flat_map(|rp| rp.steps.iter().cloned())
            .collect();
        plan.refresh_summary();
        plan
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointplan_schemas::Revision;

    fn seg(robot: &str, start: i64, cluster: u32) -> SegKey {
        (robot.to_string(), start, cluster)
    }

    /// A robot tick's motion at `(x, 0)`, at object `near`.
    fn motion(robot: &str, t_ns: i64, x: f64, near: Option<&str>) -> Motion {
        Motion {
            robot: robot.to_string(),
            t_ns,
            x,
            y: 0.0,
            theta: 0.0,
            v: 0.0,
            near: near.map(str::to_string),
        }
    }

    #[test]
    fn joint_steps_share_a_cluster_overlap_and_an_object() {
        let mut s = PlanState::default();
        for t in [0, 10, 20, 30] {
            s.assign(("a".into(), t), seg("a", 0, 1), 1);
            s.assign(("b".into(), t + 5), seg("b", 5, 1), 1);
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
            let mut s = PlanState::with_max_gap(CouplingParams::default(), gap_ms);
            for &t in &times {
                s.assign(("a".into(), t), seg("a", 0, 1), 1);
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
        let mut s = PlanState::default();
        for &t in &times {
            let key = if t < 10_000 * ms {
                seg("a", 0, 1)
            } else {
                seg("a", 22_000 * ms, 2)
            };
            s.assign(("a".into(), t), key, 1);
            s.moved(motion("a", t, 0.0, None));
        }
        assert_eq!(spans(&mut s), [(0, 9_500 * ms), (22_000 * ms, 26_500 * ms)]);
    }

    #[test]
    fn same_cluster_and_overlap_without_coupling_is_not_joint() {
        let mut s = PlanState::default();
        for t in [0, 10, 20, 30] {
            s.assign(("a".into(), t), seg("a", 0, 1), 1);
            s.assign(("b".into(), t), seg("b", 0, 1), 1);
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
            let mut s = PlanState::new(coupling.clone());
            for r in 0..4 {
                let robot = format!("r{r}");
                let mut start = 0;
                for t in 0..60 {
                    if rng.next_f64() < 0.15 {
                        start = t * 10;
                    }
                    let cluster = (start / 10 % 3) as u32;
                    s.assign((robot.clone(), t * 10), seg(&robot, start, cluster), 1);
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
        let mut live = PlanState::default();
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
                    let old = old.clone();
                    let new = seg(&robot, tt, (rng.next_f64() * 4.0) as u32);
                    live.assign((robot.clone(), tt), old.clone(), -1);
                    log.push((true, old, tt, -1));
                    live.assign((robot.clone(), tt), new.clone(), 1);
                    log.push((true, new.clone(), tt, 1));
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
                live.assign((robot.clone(), t), sg.clone(), 1);
                log.push((true, sg.clone(), t, 1));
                let h = (rng.next_f64() * 5.0) as usize;
                live.count((sg.clone(), Hypothesis::ALL[h]), 1, 1);
                log.push((false, sg.clone(), h as i64, 1));
                slot.insert(sg);
            }
            let mut fresh = PlanState::default();
            for m in &moves {
                fresh.moved(m.clone());
            }
            for (is_assign, sg, x, d) in &log {
                if *is_assign {
                    fresh.assign((sg.0.clone(), *x), sg.clone(), *d);
                } else {
                    fresh.count((sg.clone(), Hypothesis::ALL[*x as usize]), 1, *d);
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
    fn retraction_moves_a_boundary() {
        let mut s = PlanState::default();
        for t in 0..4 {
            s.assign(("a".into(), t), seg("a", 0, 1), 1);
        }
        s.count((seg("a", 0, 1), Hypothesis::Search), 4, 1);
        // Re-clustering: ticks 2 and 3 move to a new step with Dock.
        for t in 2..4 {
            s.assign(("a".into(), t), seg("a", 0, 1), -1);
            s.assign(("a".into(), t), seg("a", 2, 2), 1);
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
