//! Builds the joint action plan from segments and confidences, and emits each change
//! as a revision.
//!
//! Inputs are two differential collections, both exchanged to worker 0 (the plan is
//! small and needs the view of every robot): assignments `((robot, t_ns), segment)` and
//! confidences `((segment, hypothesis), count)`. Updates are stashed by time; once the
//! frontier of both inputs has passed a time `t`, its updates are applied, the plan is
//! rebuilt and compared with the previous one, and a [`Revision`] with the steps
//! retracted and added is emitted at `t` (none when nothing changed). So the revision
//! at `t` is the plan of every observation up to `t`.
//!
//! Plan rules: per robot, steps are its segments in time order; a step ends where the
//! next begins (the last ends at the robot's last observation), so steps never overlap
//! and cover the robot's observed span. Each step's action is the hypothesis with the
//! highest confidence; consecutive steps of one robot with the same action and
//! cluster are one step. Steps of different robots in one cluster that overlap in
//! time are joint actions (`joint_with`).
//!
//! # Examples
//!
//! ```
//! use jointplan_operators::plan::PlanState;
//! use jointplan_schemas::Hypothesis;
//!
//! let mut state = PlanState::default();
//! let seg = ("r1".to_string(), 0i64, 3u32);
//! state.assign(("r1".into(), 0), seg.clone(), 1);
//! state.assign(("r1".into(), 500), seg.clone(), 1);
//! state.count((seg, Hypothesis::Search), 2, 1);
//! let plan = state.plan();
//! assert_eq!(plan.steps[0].action, Hypothesis::Search);
//! assert_eq!((plan.steps[0].start_ns, plan.steps[0].end_ns), (0, 500));
//! ```

use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};
use std::rc::Rc;
use std::time::Instant;

use jointplan_schemas::{Confidence, Hypothesis, Plan, PlanStep, Revision};
use timely::dataflow::channels::pact::Exchange;
use timely::dataflow::operators::generic::Operator;
use timely::dataflow::operators::Capability;
use timely::dataflow::StreamVec;

use crate::segment::{AssignmentTriple, SegKey};

/// A confidence update as a differential `(data, time, diff)` triple.
pub type CountTriple = (((SegKey, Hypothesis), isize), u64, isize);

/// The plan's state: segment members and confidence counts, and each robot's steps
/// as last built (rebuilt only for robots whose segments or counts changed since).
#[derive(Debug, Default)]
pub struct PlanState {
    members: BTreeMap<SegKey, BTreeMap<i64, isize>>,
    counts: BTreeMap<SegKey, [i64; 5]>,
    steps: BTreeMap<String, Vec<PlanStep>>,
    dirty: BTreeSet<String>,
}

impl PlanState {
    fn touch(&mut self, robot: &str) {
        if !self.dirty.contains(robot) {
            self.dirty.insert(robot.to_string());
        }
    }

    /// Applies an assignment update.
    pub fn assign(&mut self, tick: (String, i64), seg: SegKey, diff: isize) {
        self.touch(&seg.0);
        let m = self.members.entry(seg.clone()).or_default();
        let e = m.entry(tick.1).or_default();
        *e += diff;
        if *e == 0 {
            m.remove(&tick.1);
        }
        if m.is_empty() {
            self.members.remove(&seg);
        }
    }

    /// Applies a confidence update: `count` of `(seg, h)` with difference `diff`.
    pub fn count(&mut self, key: (SegKey, Hypothesis), count: isize, diff: isize) {
        self.touch(&key.0 .0);
        let c = self.counts.entry(key.0.clone()).or_default();
        c[key.1.index()] += (count * diff) as i64;
        if c.iter().all(|&v| v == 0) {
            self.counts.remove(&key.0);
        }
    }

    /// One robot's steps from its segments (joint partners not yet set).
    fn robot_steps(&self, robot: &str) -> Vec<PlanStep> {
        let lo = (robot.to_string(), i64::MIN, 0u32);
        let hi = (robot.to_string(), i64::MAX, u32::MAX);
        let mut segs: Vec<(i64, i64, &SegKey)> = self
            .members
            .range(lo..=hi)
            .filter_map(|(seg, members)| {
                let (&first, _) = members.first_key_value()?;
                let (&last, _) = members.last_key_value()?;
                Some((first, last, seg))
            })
            .collect();
        segs.sort();
        let mut robot_steps: Vec<PlanStep> = Vec::new();
        for i in 0..segs.len() {
            let (start, last, seg) = segs[i];
            let end = segs.get(i + 1).map_or(last, |next| next.0);
            let counts = self.counts.get(seg).copied().unwrap_or_default();
            let conf = Confidence::from_counts(counts.map(|c| c.max(0) as u64));
            let action = conf.argmax();
            match robot_steps.last_mut() {
                Some(prev) if prev.action == action && prev.cluster == seg.2 => {
                    prev.end_ns = end;
                    let mut c = prev.confidence.counts();
                    for (k, v) in conf.counts().iter().enumerate() {
                        c[k] += v;
                    }
                    prev.confidence = Confidence::from_counts(c);
                }
                _ => robot_steps.push(PlanStep {
                    robot: robot.to_string(),
                    start_ns: start,
                    end_ns: end,
                    action,
                    cluster: seg.2,
                    joint_with: Vec::new(),
                    confidence: conf,
                }),
            }
        }
        robot_steps
    }

    /// The plan as of the updates applied so far.
    pub fn plan(&mut self) -> Plan {
        for robot in std::mem::take(&mut self.dirty) {
            let built = self.robot_steps(&robot);
            if built.is_empty() {
                self.steps.remove(&robot);
            } else {
                self.steps.insert(robot, built);
            }
        }
        let mut steps: Vec<PlanStep> = self.steps.values().flatten().cloned().collect();
        // Joint actions: same cluster, other robot, overlapping in time. Within a
        // cluster, in order of start: a later step overlaps only while it starts
        // before this one ends.
        let mut by_cluster: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for (i, s) in steps.iter().enumerate() {
            by_cluster.entry(s.cluster).or_default().push(i);
        }
        let mut with: Vec<BTreeSet<&str>> = vec![BTreeSet::new(); steps.len()];
        for group in by_cluster.values_mut() {
            group.sort_by_key(|&i| (steps[i].start_ns, i));
            for (p, &a) in group.iter().enumerate() {
                for &b in &group[p + 1..] {
                    if steps[b].start_ns >= steps[a].end_ns {
                        break;
                    }
                    if steps[a].start_ns < steps[b].end_ns && steps[a].robot != steps[b].robot {
                        with[a].insert(steps[b].robot.as_str());
                        with[b].insert(steps[a].robot.as_str());
                    }
                }
            }
        }
        let joint: Vec<Vec<String>> = with
            .into_iter()
            .map(|w| w.into_iter().map(str::to_string).collect())
            .collect();
        for (s, j) in steps.iter_mut().zip(joint) {
            s.joint_with = j;
        }
        let mut plan = Plan::empty();
        plan.steps = steps;
        plan.refresh_summary();
        plan
    }
}

/// The difference between two plans' steps: `(retracted, added)`.
pub fn diff_steps(old: &[PlanStep], new: &[PlanStep]) -> (Vec<PlanStep>, Vec<PlanStep>) {
    let old_set: BTreeSet<&PlanStep> = old.iter().collect();
    let new_set: BTreeSet<&PlanStep> = new.iter().collect();
    (
        old_set.difference(&new_set).map(|s| (*s).clone()).collect(),
        new_set.difference(&old_set).map(|s| (*s).clone()).collect(),
    )
}

type AssignmentBatch = Vec<AssignmentTriple>;
type CountBatch = Vec<CountTriple>;

/// Builds revisions from assignment and confidence updates. The latest plan is kept in
/// `snapshot`, which a reader may clone at any time for a full snapshot.
pub fn build_plan<'scope>(
    assignments: StreamVec<'scope, u64, AssignmentTriple>,
    counts: StreamVec<'scope, u64, CountTriple>,
    snapshot: Rc<RefCell<Plan>>,
    started: Instant,
) -> StreamVec<'scope, u64, Revision> {
    let to_zero_a = Exchange::new(|_: &AssignmentTriple| 0u64);
    let to_zero_c = Exchange::new(|_: &CountTriple| 0u64);
    assignments.binary_frontier(
        counts,
        to_zero_a,
        to_zero_c,
        "BuildPlan",
        move |_cap, _info| {
            let mut state = PlanState::default();
            let mut pending: BTreeMap<u64, (Capability<u64>, AssignmentBatch, CountBatch)> =
                BTreeMap::new();
            move |(input1, frontier1), (input2, frontier2), output| {
                input1.for_each_stamp(|cap, data| {
                    let (Some(&t), Some(c)) =
                        (cap.least(), cap.retain_least(output.output_index()))
                    else {
                        return;
                    };
                    let e = pending
                        .entry(t)
                        .or_insert_with(|| (c, Vec::new(), Vec::new()));
                    for d in data {
                        e.1.append(d);
                    }
                });
                input2.for_each_stamp(|cap, data| {
                    let (Some(&t), Some(c)) =
                        (cap.least(), cap.retain_least(output.output_index()))
                    else {
                        return;
                    };
                    let e = pending
                        .entry(t)
                        .or_insert_with(|| (c, Vec::new(), Vec::new()));
                    for d in data {
                        e.2.append(d);
                    }
                });
                // Updates carry their own times, which may be later than their stamp; regroup.
                let mut regroup: Vec<(u64, AssignmentBatch, CountBatch)> = Vec::new();
                for (&t, (_, a, c)) in pending.iter_mut() {
                    let late_a: AssignmentBatch = a.extract_if(.., |u| u.1 > t).collect();
                    let late_c: CountBatch = c.extract_if(.., |u| u.1 > t).collect();
                    if !late_a.is_empty() || !late_c.is_empty() {
                        regroup.push((t, late_a, late_c));
                    }
                }
                for (t, a, c) in regroup {
                    for u in a {
                        let cap = pending[&t].0.delayed(&u.1);
                        pending
                            .entry(u.1)
                            .or_insert_with(|| (cap, Vec::new(), Vec::new()))
                            .1
                            .push(u);
                    }
                    for u in c {
                        let cap = pending[&t].0.delayed(&u.1);
                        pending
                            .entry(u.1)
                            .or_insert_with(|| (cap, Vec::new(), Vec::new()))
                            .2
                            .push(u);
                    }
                }
                while let Some((&t, _)) = pending.first_key_value() {
                    if frontier1.less_equal(&t) || frontier2.less_equal(&t) {
                        break;
                    }
                    let Some((_, (cap, a, c))) = pending.pop_first() else {
                        break;
                    };
                    for ((tick, seg), _, diff) in a {
                        state.assign(tick, seg, diff);
                    }
                    for ((key, count), _, diff) in c {
                        state.count(key, count, diff);
                    }
                    let plan = state.plan();
                    let (retracted, added) = diff_steps(&snapshot.borrow().steps, &plan.steps);
                    if retracted.is_empty() && added.is_empty() {
                        continue;
                    }
                    *snapshot.borrow_mut() = plan;
                    output.session(&cap).give(Revision {
                        t_ns: (t as i64).saturating_mul(1_000_000),
                        wall_ns: started.elapsed().as_nanos() as u64,
                        retracted,
                        added,
                    });
                }
            }
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(robot: &str, start: i64, cluster: u32) -> SegKey {
        (robot.to_string(), start, cluster)
    }

    #[test]
    fn joint_steps_share_a_cluster_and_overlap() {
        let mut s = PlanState::default();
        for t in [0, 10, 20] {
            s.assign(("a".into(), t), seg("a", 0, 1), 1);
            s.assign(("b".into(), t + 5), seg("b", 5, 1), 1);
        }
        s.count((seg("a", 0, 1), Hypothesis::Push), 3, 1);
        s.count((seg("b", 5, 1), Hypothesis::Push), 3, 1);
        let p = s.plan();
        assert_eq!(p.steps.len(), 2);
        assert_eq!(p.steps[0].joint_with, vec!["b".to_string()]);
        assert_eq!(p.clusters, 1);
    }

    #[test]
    fn joint_partners_match_all_pairs() {
        let mut rng = crate::spectral::rng::SplitMix64::new(5);
        for _ in 0..20 {
            let mut s = PlanState::default();
            for r in 0..4 {
                let robot = format!("r{r}");
                let mut start = 0;
                for t in 0..60 {
                    if rng.next_f64() < 0.15 {
                        start = t * 10;
                    }
                    let cluster = (start / 10 % 3) as u32;
                    s.assign((robot.clone(), t * 10), seg(&robot, start, cluster), 1);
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
    fn cached_steps_equal_a_fresh_build_after_every_update() {
        let mut rng = crate::spectral::rng::SplitMix64::new(21);
        let mut live = PlanState::default();
        let mut log: Vec<(bool, SegKey, i64, isize)> = Vec::new();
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
                live.assign((robot.clone(), t), sg.clone(), 1);
                log.push((true, sg.clone(), t, 1));
                let h = (rng.next_f64() * 5.0) as usize;
                live.count((sg.clone(), Hypothesis::ALL[h]), 1, 1);
                log.push((false, sg.clone(), h as i64, 1));
                slot.insert(sg);
            }
            let mut fresh = PlanState::default();
            for (is_assign, sg, x, d) in &log {
                if *is_assign {
                    fresh.assign((sg.0.clone(), *x), sg.clone(), *d);
                } else {
                    fresh.count((sg.clone(), Hypothesis::ALL[*x as usize]), 1, *d);
                }
            }
            assert_eq!(live.plan(), fresh.plan(), "after update {step}");
        }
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
        let (r, a) = diff_steps(&p.steps, &p.steps);
        assert!(r.is_empty() && a.is_empty());
    }
}
