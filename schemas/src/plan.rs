//! Keeping a plan up to date with its revisions.
//!
//! [`Plan::apply`] edits the steps and recomputes the summary (robots, clusters,
//! span, coalitions) from every step: simple, and right for a plan read once.
//! [`LivePlan`] is for a plan that takes a revision every tick for hours (the
//! served snapshot, the viewers, a supervisor): it keeps per-robot, per-cluster and
//! start/end counts beside the plan, so a revision costs about its own size plus
//! the step edits, and the coalitions are recomputed only when a revision touches a
//! joint step, from the joint steps alone. The two give equal plans; a test holds
//! them equal over random revisions.

use std::collections::{BTreeMap, BTreeSet};
use std::ops::Deref;

use serde::{Serialize, Serializer};

use crate::coalitions::{coalitions, joint_steps};
use crate::records::{Plan, PlanStep, Revision};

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

/// A plan kept up to date revision after revision, at the cost of each revision
/// rather than of the whole plan (see the module docs). Reads go through
/// [`Deref`] to the [`Plan`]; it serializes as the plan.
#[derive(Clone, Debug)]
pub struct LivePlan {
    plan: Plan,
    counts: Counts,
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
        Self { plan, counts }
    }

    /// Applies `revision`: the steps as [`Plan::apply`] edits them, the summary from
    /// the counts. Returns whether the coalitions may have changed (the revision
    /// touched a joint step).
    pub fn apply(&mut self, revision: &Revision) -> bool {
        let found = edit_steps(&mut self.plan.steps, revision);
        for (s, _) in revision.retracted.iter().zip(found).filter(|(_, f)| *f) {
            self.counts.remove(s);
        }
        for s in &revision.added {
            self.counts.add(s);
        }
        let (plan, counts) = (&mut self.plan, &self.counts);
        if !plan.robots.iter().eq(counts.robots.0.keys()) {
            plan.robots = counts.robots.0.keys().cloned().collect();
        }
        plan.clusters = counts.clusters.0.len() as u32;
        plan.start_ns = counts.starts.0.keys().next().copied().unwrap_or(0);
        plan.end_ns = counts.ends.0.keys().next_back().copied().unwrap_or(0);
        plan.total_time_s = (plan.end_ns - plan.start_ns) as f64 * 1e-9;
        let joint = revision
            .retracted
            .iter()
            .chain(&revision.added)
            .any(|s| !s.joint_with.is_empty());
        if joint {
            plan.coalitions = coalitions(&joint_steps(&plan.steps));
        }
        joint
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
            let revision = Revision {
                t_ns: round,
                wall_ns: 0,
                retracted,
                added,
            };
            whole.apply(&revision);
            live.apply(&revision);
            assert_eq!(live.plan(), &whole, "after revision {round}");
            largest = largest.max(whole.steps.len());
        }
        assert!(largest > 40, "the plan grew: {largest} steps at most");
        assert!(!whole.coalitions.is_empty(), "some steps formed coalitions");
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
