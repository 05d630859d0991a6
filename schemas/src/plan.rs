//! Keeping a plan up to date with its revisions.
//!
//! [`Plan::apply`] edits the steps and recomputes the summary (robots, clusters,
//! span, coalitions) from every step: simple, and right for a plan read once.
//! [`LivePlan`] is for a plan that takes a revision every tick for hours (the
//! served snapshot, the viewers, a supervisor): it keeps per-robot, per-cluster and
//! start/end counts beside the plan, so a revision costs about its own size plus
//! the step edits, and when a revision touches a joint step only the coalitions it
//! can reach are worked out again, from the joint steps that end after the change's
//! reach (`JointIndex`), so a plan of hours costs no more per revision than one of
//! minutes. The two give equal plans; a test holds
//! them equal over random revisions.

use std::collections::{BTreeMap, BTreeSet};
use std::ops::Deref;

use serde::{Serialize, Serializer};

use crate::coalitions::{coalitions, components, joint_steps, order};
use crate::records::{Coalition, Plan, PlanStep, Revision};

/// A step's place in a plan: robot, then start.
fn key(s: &PlanStep) -> (&str, i64) {
    (s.robot.as_str(), s.start_ns)
}

/// Applies `revision` to `steps`, sorted by [`key`] (retractions first, an added step
/// after kept steps of its key). Returns which retractions found their step: a
/// retraction of a step not in the plan changes nothing.
fn edit_steps(steps: &mut Vec<PlanStep>, revision: &Revision) -> Vec<bool> {
    // A large revision (every robot's current step, in a fleet) is applied in one
    // pass instead of one removal and insertion at a time.
    if revision.retracted.len() + revision.added.len() > 16 {
        edit_in_one_pass(steps, revision)
    } else {
        edit_one_by_one(steps, revision)
    }
}

/// [`edit_steps`], each retraction and addition on its own: a binary search and a
/// shift of the steps after it.
fn edit_one_by_one(steps: &mut Vec<PlanStep>, revision: &Revision) -> Vec<bool> {
    let mut found = Vec::with_capacity(revision.retracted.len());
    for r in &revision.retracted {
        let from = steps.partition_point(|s| key(s) < key(r));
        let to = steps.partition_point(|s| key(s) <= key(r));
        let at = (from..to).find(|&i| &steps[i] == r);
        if let Some(i) = at {
            steps.remove(i);
        }
        found.push(at.is_some());
    }
    for a in &revision.added {
        let at = steps.partition_point(|s| key(s) <= key(a));
        steps.insert(at, a.clone());
    }
    found
}

/// [`edit_steps`] in one pass: every retracted and added step's place is found by a
/// binary search among the old steps, then the steps between those places are moved
/// over in runs, so the steps are compared only near the edits.
fn edit_in_one_pass(steps: &mut Vec<PlanStep>, revision: &Revision) -> Vec<bool> {
    // The old steps retracted, each the first equal one of its key not yet taken.
    let mut dropped: BTreeSet<usize> = BTreeSet::new();
    let mut found = Vec::with_capacity(revision.retracted.len());
    for r in &revision.retracted {
        let from = steps.partition_point(|s| key(s) < key(r));
        let to = steps.partition_point(|s| key(s) <= key(r));
        let at = (from..to).find(|&i| !dropped.contains(&i) && &steps[i] == r);
        if let Some(i) = at {
            dropped.insert(i);
        }
        found.push(at.is_some());
    }
    // Each added step goes before the first old step of a later key; added steps of
    // one key keep their order.
    let mut added: Vec<(usize, &PlanStep)> = revision
        .added
        .iter()
        .map(|a| (steps.partition_point(|s| key(s) <= key(a)), a))
        .collect();
    added.sort_by(|a, b| key(a.1).cmp(&key(b.1)));
    let mut out: Vec<PlanStep> = Vec::with_capacity(steps.len() - dropped.len() + added.len());
    let mut old = std::mem::take(steps).into_iter();
    let mut at = 0usize;
    let mut adds = added.into_iter().peekable();
    let mut drops = dropped.into_iter().peekable();
    loop {
        let next_add = adds.peek().map(|&(p, _)| p);
        let next_drop = drops.peek().copied();
        let Some(to) = next_add.into_iter().chain(next_drop).min() else {
            break;
        };
        out.extend(old.by_ref().take(to - at));
        at = to;
        if next_add == Some(to) {
            if let Some((_, a)) = adds.next() {
                out.push(a.clone());
            }
        } else if drops.next().is_some() {
            old.next();
            at += 1;
        }
    }
    out.extend(old);
    *steps = out;
    found
}

/// Sorts `steps` by [`key`] unless they are already.
fn sort_steps(steps: &mut [PlanStep]) {
    if !steps.is_sorted_by(|a, b| key(a) <= key(b)) {
        steps.sort_by(|a, b| key(a).cmp(&key(b)));
    }
}

impl Plan {
    /// Applies a revision to this plan's steps (retractions first), keeping steps
    /// sorted by robot, then start time, and recomputes the summary.
    pub fn apply(&mut self, revision: &Revision) {
        sort_steps(&mut self.steps);
        let _ = edit_steps(&mut self.steps, revision);
        self.refresh_summary();
    }

    /// Recomputes robots, cluster count, time span and coalitions from the steps.
    pub fn refresh_summary(&mut self) {
        let mut robots: Vec<&str> = self.steps.iter().map(|s| s.robot.as_str()).collect();
        robots.sort_unstable();
        robots.dedup();
        let robots: Vec<String> = robots.into_iter().map(str::to_string).collect();
        let mut clusters: Vec<u32> = self.steps.iter().map(|s| s.cluster).collect();
        clusters.sort_unstable();
        clusters.dedup();
        self.robots = robots;
        self.clusters = clusters.len() as u32;
        self.start_ns = self.steps.iter().map(|s| s.start_ns).min().unwrap_or(0);
        self.end_ns = self.steps.iter().map(|s| s.end_ns).max().unwrap_or(0);
        self.total_time_s = (self.end_ns - self.start_ns) as f64 * 1e-9;
        self.coalitions = coalitions(&joint_steps(&self.steps));
    }
}

/// How many of a plan's steps have each value of one field.
#[derive(Clone, Debug, Default)]
struct Tally<K: Ord>(BTreeMap<K, usize>);

impl<K: Ord> Tally<K> {
    fn add(&mut self, k: K) {
        *self.0.entry(k).or_default() += 1;
    }

    fn remove(&mut self, k: &K) {
        if let Some(n) = self.0.get_mut(k) {
            *n -= 1;
            if *n == 0 {
                self.0.remove(k);
            }
        }
    }
}

/// Per robot, cluster, start and end, how many of a plan's steps have it.
#[derive(Clone, Debug, Default)]
struct Counts {
    robots: Tally<String>,
    clusters: Tally<u32>,
    starts: Tally<i64>,
    ends: Tally<i64>,
}

impl Counts {
    fn add(&mut self, s: &PlanStep) {
        self.robots.add(s.robot.clone());
        self.clusters.add(s.cluster);
        self.starts.add(s.start_ns);
        self.ends.add(s.end_ns);
    }

    fn remove(&mut self, s: &PlanStep) {
        self.robots.remove(&s.robot);
        self.clusters.remove(&s.cluster);
        self.starts.remove(&s.start_ns);
        self.ends.remove(&s.end_ns);
    }
}

/// A plan's joint steps by end, and the earliest start and latest end of each
/// coalition's steps: what lets [`LivePlan`] work out again only the coalitions a
/// revision can reach.
///
/// Edges of the coalition graph join steps that overlap in time. So a coalition whose
/// steps all end before every changed joint step starts is neither joined nor split
/// by the change. Going back from the earliest changed start `T` to the earliest start
/// of any coalition with a step ending after it (and again, until nothing moves), the
/// joint steps ending after that time hold every coalition the change can reach,
/// whole; the coalitions before it stay as they were. That reading needs each robot's
/// joint steps disjoint in time, as a plan's steps are; a plan whose are not is
/// worked out whole, every time.
#[derive(Clone, Debug, Default)]
struct JointIndex {
    /// The joint steps' `(end, robot, start)`, and how many steps have each: the
    /// steps themselves are the plan's.
    by_end: BTreeMap<(i64, String, i64), usize>,
    /// Per robot, its joint steps' spans by start (and how many share one).
    spans: BTreeMap<String, BTreeMap<i64, (i64, usize)>>,
    /// Whether every robot's joint steps have been disjoint in time.
    disjoint: bool,
    /// Per coalition of the plan (in its order), its steps' earliest start and
    /// latest end.
    extents: Vec<(i64, i64)>,
}

impl JointIndex {
    fn new(plan: &Plan) -> Self {
        let mut index = Self {
            disjoint: true,
            ..Self::default()
        };
        for s in plan.steps.iter().filter(|s| !s.joint_with.is_empty()) {
            index.add(s);
        }
        index.extents = components(&joint_steps(&plan.steps))
            .into_iter()
            .map(|(_, e)| e)
            .collect();
        index
    }

    fn add(&mut self, s: &PlanStep) {
        let spans = self.spans.entry(s.robot.clone()).or_default();
        let before = spans.range(..=s.start_ns).next_back();
        let after = spans.range(s.start_ns..).next();
        if before.is_some_and(|(_, &(end, _))| end > s.start_ns)
            || after.is_some_and(|(&start, _)| start < s.end_ns)
        {
            self.disjoint = false;
        }
        let e = spans.entry(s.start_ns).or_insert((s.end_ns, 0));
        e.0 = e.0.max(s.end_ns);
        e.1 += 1;
        *self
            .by_end
            .entry((s.end_ns, s.robot.clone(), s.start_ns))
            .or_default() += 1;
    }

    fn remove(&mut self, s: &PlanStep) {
        let key = (s.end_ns, s.robot.clone(), s.start_ns);
        let Some(n) = self.by_end.get_mut(&key) else {
            return;
        };
        *n -= 1;
        if *n == 0 {
            self.by_end.remove(&key);
        }
        if let Some(spans) = self.spans.get_mut(&s.robot) {
            if let Some(e) = spans.get_mut(&s.start_ns) {
                e.1 -= 1;
                if e.1 == 0 {
                    spans.remove(&s.start_ns);
                }
            }
        }
    }

    /// The plan's coalitions after a revision whose changed joint steps start at
    /// `from` or later, given those before it (`old`).
    fn coalitions(&mut self, old: Vec<Coalition>, from: i64, steps: &[PlanStep]) -> Vec<Coalition> {
        if !self.disjoint {
            let found = components(&joint_steps(steps));
            self.extents = found.iter().map(|(_, e)| *e).collect();
            return found.into_iter().map(|(c, _)| c).collect();
        }
        let mut cut = from;
        loop {
            let back = self
                .extents
                .iter()
                .filter(|(_, end)| *end > cut)
                .map(|(start, _)| start.saturating_sub(1))
                .min();
            match back {
                Some(b) if b < cut => cut = b,
                _ => break,
            }
        }
        // Each robot's joint steps are disjoint, so a key names one joint step.
        let mut reach: Vec<&PlanStep> = self
            .by_end
            .range((cut.saturating_add(1), String::new(), i64::MIN)..)
            .filter_map(|((end, robot, start), _)| {
                let at = (robot.as_str(), *start);
                let from = steps.partition_point(|s| key(s) < at);
                steps[from..]
                    .iter()
                    .take_while(|s| key(s) == at)
                    .find(|s| s.end_ns == *end && !s.joint_with.is_empty())
            })
            .collect();
        reach.sort_by(|a, b| key(a).cmp(&key(b)));
        let mut out: Vec<(Coalition, (i64, i64))> = old
            .into_iter()
            .zip(std::mem::take(&mut self.extents))
            .filter(|(_, (_, end))| *end <= cut)
            .collect();
        out.extend(components(&reach));
        out.sort_by(|(a, _), (b, _)| order(a, b));
        self.extents = out.iter().map(|(_, e)| *e).collect();
        out.into_iter().map(|(c, _)| c).collect()
    }
}

/// A plan kept up to date revision after revision, at the cost of each revision
/// rather than of the whole plan (see the module docs). Reads go through
/// [`Deref`] to the [`Plan`]; it serializes as the plan.
#[derive(Clone, Debug)]
pub struct LivePlan {
    plan: Plan,
    counts: Counts,
    joint: JointIndex,
}

impl Default for LivePlan {
    fn default() -> Self {
        Self::new(Plan::empty())
    }
}

impl LivePlan {
    /// Takes over `plan` (its steps sorted by robot, then start, and its summary
    /// recomputed).
    pub fn new(mut plan: Plan) -> Self {
        sort_steps(&mut plan.steps);
        plan.refresh_summary();
        let mut counts = Counts::default();
        for s in &plan.steps {
            counts.add(s);
        }
        let joint = JointIndex::new(&plan);
        Self {
            plan,
            counts,
            joint,
        }
    }

    /// Applies `revision`: the steps as [`Plan::apply`] edits them, the summary from
    /// the counts. Returns whether the coalitions may have changed (the revision
    /// touched a joint step).
    pub fn apply(&mut self, revision: &Revision) -> bool {
        let found = edit_steps(&mut self.plan.steps, revision);
        for (s, _) in revision.retracted.iter().zip(found).filter(|(_, f)| *f) {
            self.counts.remove(s);
            if !s.joint_with.is_empty() {
                self.joint.remove(s);
            }
        }
        for s in &revision.added {
            self.counts.add(s);
            if !s.joint_with.is_empty() {
                self.joint.add(s);
            }
        }
        let (plan, counts) = (&mut self.plan, &self.counts);
        if !plan.robots.iter().eq(counts.robots.0.keys()) {
            plan.robots = counts.robots.0.keys().cloned().collect();
        }
        plan.clusters = counts.clusters.0.len() as u32;
        plan.start_ns = counts.starts.0.keys().next().copied().unwrap_or(0);
        plan.end_ns = counts.ends.0.keys().next_back().copied().unwrap_or(0);
        plan.total_time_s = (plan.end_ns - plan.start_ns) as f64 * 1e-9;
        let from = revision
            .retracted
            .iter()
            .chain(&revision.added)
            .filter(|s| !s.joint_with.is_empty())
            .map(|s| s.start_ns)
            .min();
        if let Some(from) = from {
            let old = std::mem::take(&mut plan.coalitions);
            plan.coalitions = self.joint.coalitions(old, from, &plan.steps);
        }
        from.is_some()
    }

    /// The plan.
    pub fn plan(&self) -> &Plan {
        &self.plan
    }
}

impl Deref for LivePlan {
    type Target = Plan;

    fn deref(&self) -> &Plan {
        &self.plan
    }
}

impl From<Plan> for LivePlan {
    fn from(plan: Plan) -> Self {
        Self::new(plan)
    }
}

impl PartialEq for LivePlan {
    fn eq(&self, other: &LivePlan) -> bool {
        self.plan == other.plan
    }
}

impl Serialize for LivePlan {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.plan.serialize(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::records::{Confidence, Hypothesis, JointEvidence};
    use crate::rng::SplitMix64;

    fn step(robot: &str, start_ns: i64, end_ns: i64, cluster: u32, joint: &[&str]) -> PlanStep {
        PlanStep {
            robot: robot.into(),
            start_ns,
            end_ns,
            action: Hypothesis::ALL[(start_ns as usize / 7) % 5],
            cluster,
            joint_with: joint.iter().map(|r| r.to_string()).collect(),
            confidence: Confidence::default(),
            joint: joint
                .iter()
                .map(|r| JointEvidence {
                    robot: r.to_string(),
                    overlap_ns: 1,
                    mean_distance_mm: 100,
                    object: cluster.is_multiple_of(2).then(|| format!("box{cluster}")),
                })
                .collect(),
        }
    }

    /// Applies the revision at `t_ns` to both plans and checks that they are equal.
    fn apply_both(
        whole: &mut Plan,
        live: &mut LivePlan,
        t_ns: i64,
        retracted: Vec<PlanStep>,
        added: Vec<PlanStep>,
    ) {
        let revision = Revision {
            t_ns,
            wall_ns: 0,
            retracted,
            added,
        };
        whole.apply(&revision);
        live.apply(&revision);
        assert_eq!(live.plan(), &*whole, "after the revision at {t_ns}");
    }

    /// Random revisions, small and large, on three robots: each retracts some of the
    /// plan's steps and adds new ones, some joint, some at the edges of the span.
    #[test]
    fn a_live_plan_equals_the_plan_recomputed_after_every_revision() {
        let mut rng = SplitMix64::new(11);
        let robots = ["a", "b", "c"];
        let mut whole = Plan::empty();
        let mut live = LivePlan::default();
        let mut largest = 0;
        for round in 0..400 {
            let mut retracted = Vec::new();
            let n = whole.steps.len();
            let take = if round % 25 == 24 {
                n
            } else {
                rng.next_below(3)
            };
            // Steps drawn with repeats: a step retracted twice is found once.
            for _ in 0..take.min(n) {
                retracted.push(whole.steps[rng.next_below(n)].clone());
            }
            if round % 5 == 0 {
                // A retraction of a step the plan does not have changes nothing.
                retracted.push(step("a", 5000 + round, 5001 + round, 9, &[]));
            }
            let mut added = Vec::new();
            let adds = if round % 25 == 24 {
                20
            } else {
                1 + rng.next_below(3)
            };
            for _ in 0..adds {
                let robot = robots[rng.next_below(3)];
                let start = rng.next_below(1000) as i64;
                let joint: Vec<&str> = match rng.next_below(4) {
                    0 => robots.iter().copied().filter(|&r| r != robot).collect(),
                    1 => vec![if robot == "a" { "b" } else { "a" }],
                    _ => Vec::new(),
                };
                added.push(step(
                    robot,
                    start,
                    start + 1 + rng.next_below(50) as i64,
                    rng.next_below(6) as u32,
                    &joint,
                ));
            }
            apply_both(&mut whole, &mut live, round, retracted, added);
            largest = largest.max(whole.steps.len());
        }
        assert!(largest > 40, "the plan grew: {largest} steps at most");
        assert!(!whole.coalitions.is_empty(), "some steps formed coalitions");
    }

    /// A plan as a pipeline grows one: each robot's steps disjoint and in time order,
    /// the last one extended or a new one begun every revision, now and then an
    /// older step's partners revised, so coalitions form, grow, merge, split and
    /// settle. The coalitions the live plan works out from the joint steps a revision
    /// can reach equal those of the whole plan, every time.
    #[test]
    fn a_live_plan_works_out_only_the_coalitions_a_revision_reaches_and_equals_the_whole() {
        let mut rng = SplitMix64::new(21);
        let robots = ["a", "b", "c", "d", "e"];
        let mut whole = Plan::empty();
        let mut live = LivePlan::default();
        // Each robot's steps, as the plan has them.
        let mut mine: Vec<Vec<PlanStep>> = vec![Vec::new(); robots.len()];
        let partners = |rng: &mut SplitMix64, me: usize| -> Vec<&str> {
            let n = if rng.next_below(3) == 0 {
                0
            } else {
                1 + rng.next_below(2)
            };
            let mut with: Vec<&str> = (0..n)
                .map(|_| robots[(me + 1 + rng.next_below(robots.len() - 1)) % robots.len()])
                .collect();
            with.sort_unstable();
            with.dedup();
            with
        };
        let mut settled = 0;
        for round in 1..=600i64 {
            let now = round * 10;
            let (mut retracted, mut added) = (Vec::new(), Vec::new());
            for (r, steps) in mine.iter_mut().enumerate() {
                match (steps.last().cloned(), rng.next_below(10)) {
                    (Some(last), 0..=6) => {
                        let mut grown = last.clone();
                        grown.end_ns = now;
                        retracted.push(last);
                        added.push(grown.clone());
                        *steps.last_mut().unwrap() = grown;
                    }
                    (last, _) => {
                        let start = last.map_or(now - 10, |l| l.end_ns);
                        let with = partners(&mut rng, r);
                        let new = step(robots[r], start, now, rng.next_below(3) as u32, &with);
                        added.push(new.clone());
                        steps.push(new);
                    }
                }
                if steps.len() > 2 && rng.next_below(20) == 0 {
                    // An older step's partners change.
                    let k = steps.len() - 2 - rng.next_below(steps.len().min(6) - 1);
                    let old = steps[k].clone();
                    let with = partners(&mut rng, r);
                    let new = step(robots[r], old.start_ns, old.end_ns, old.cluster, &with);
                    retracted.push(old);
                    added.push(new.clone());
                    steps[k] = new;
                }
            }
            apply_both(&mut whole, &mut live, now, retracted, added);
            settled = settled.max(
                whole
                    .coalitions
                    .iter()
                    .filter(|c| c.end_ns < now - 200)
                    .count(),
            );
        }
        assert!(live.joint.disjoint, "the steps stayed disjoint");
        assert_eq!(live.joint.extents.len(), whole.coalitions.len());
        assert!(settled > 20, "coalitions settled: {settled}");
    }

    /// Large revisions on steps with repeated keys and repeated steps: applied in one
    /// pass they give the steps that one retraction and addition at a time give.
    #[test]
    fn a_revision_applied_in_one_pass_equals_it_applied_step_by_step() {
        let mut rng = SplitMix64::new(5);
        let mut steps: Vec<PlanStep> = Vec::new();
        for round in 0..200 {
            let random_step = |rng: &mut SplitMix64| {
                let robot = ["a", "b", "c"][rng.next_below(3)];
                let start = rng.next_below(40) as i64;
                step(robot, start, start + 1, rng.next_below(2) as u32, &[])
            };
            let mut retracted: Vec<PlanStep> = Vec::new();
            if !steps.is_empty() {
                for _ in 0..rng.next_below(20) {
                    retracted.push(steps[rng.next_below(steps.len())].clone());
                }
            }
            // Some retractions of steps not in the plan.
            retracted.extend((0..rng.next_below(3)).map(|_| random_step(&mut rng)));
            let added: Vec<PlanStep> = (0..1 + rng.next_below(25))
                .map(|_| random_step(&mut rng))
                .collect();
            let revision = Revision {
                t_ns: round,
                wall_ns: 0,
                retracted,
                added,
            };
            let mut one_by_one = steps.clone();
            let found = edit_one_by_one(&mut one_by_one, &revision);
            assert_eq!(edit_in_one_pass(&mut steps, &revision), found);
            assert_eq!(steps, one_by_one, "after revision {round}");
        }
        assert!(steps.len() > 100, "the steps grew: {}", steps.len());
    }

    #[test]
    fn a_live_plan_taken_over_from_an_unsorted_plan_sorts_it() {
        let mut plan = Plan::empty();
        plan.steps = vec![step("b", 5, 9, 1, &[]), step("a", 0, 4, 2, &[])];
        let live = LivePlan::new(plan);
        let live = live.plan();
        assert_eq!(live.robots, vec!["a".to_string(), "b".to_string()]);
        assert_eq!((live.start_ns, live.end_ns, live.clusters), (0, 9, 2));
        assert_eq!(live.steps[0].robot, "a");
    }
}
