//! The coalitions of a plan: which robots act jointly, from when to when, derived from
//! the joint steps (see [`Plan::coalitions`](crate::Plan)).

use std::collections::{BTreeMap, BTreeSet};

use crate::records::{Coalition, Hypothesis, PlanStep};

/// The coalitions of a plan's steps (sorted by robot, then start): the connected
/// components of the graph whose edges join two steps that name each other in
/// `joint_with` and overlap in time. Only steps with a `joint_with` can be in one, so
/// `steps` may be those alone (as [`joint_steps`] gives them).
pub(crate) fn coalitions(steps: &[&PlanStep]) -> Vec<Coalition> {
    components(steps).into_iter().map(|(c, _)| c).collect()
}

/// [`coalitions`], each with the earliest start and the latest end of its steps.
pub(crate) fn components(steps: &[&PlanStep]) -> Vec<(Coalition, (i64, i64))> {
    // Each robot's steps are one run of `steps`.
    let mut runs: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    for (i, s) in steps.iter().enumerate() {
        runs.entry(s.robot.as_str())
            .and_modify(|r| r.1 = i + 1)
            .or_insert((i, i + 1));
    }
    let mut parent: Vec<usize> = (0..steps.len()).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    // Per edge: the two steps and their overlap.
    let mut edges: Vec<(usize, usize, i64, i64)> = Vec::new();
    for (i, a) in steps.iter().enumerate() {
        for other in &a.joint_with {
            if other.as_str() <= a.robot.as_str() {
                continue;
            }
            let Some(&(lo, hi)) = runs.get(other.as_str()) else {
                continue;
            };
            let theirs = &steps[lo..hi];
            let from = lo + theirs.partition_point(|b| b.end_ns <= a.start_ns);
            for (j, b) in steps.iter().enumerate().take(hi).skip(from) {
                if b.start_ns >= a.end_ns {
                    break;
                }
                if b.joint_with.contains(&a.robot) {
                    edges.push((i, j, a.start_ns.max(b.start_ns), a.end_ns.min(b.end_ns)));
                }
            }
        }
    }
    for &(i, j, _, _) in &edges {
        let (ri, rj) = (root(&mut parent, i), root(&mut parent, j));
        if ri != rj {
            parent[ri.max(rj)] = ri.min(rj);
        }
    }
    #[derive(Default)]
    struct Acc<'a> {
        robots: BTreeSet<&'a str>,
        start: i64,
        end: i64,
        steps: BTreeSet<usize>,
    }
    let mut comps: BTreeMap<usize, Acc<'_>> = BTreeMap::new();
    for &(i, j, s, e) in &edges {
        let r = root(&mut parent, i);
        let acc = comps.entry(r).or_insert_with(|| Acc {
            start: s,
            end: e,
            ..Acc::default()
        });
        acc.start = acc.start.min(s);
        acc.end = acc.end.max(e);
        for k in [i, j] {
            acc.robots.insert(steps[k].robot.as_str());
            acc.steps.insert(k);
        }
    }
    let mut out: Vec<(Coalition, (i64, i64))> = comps
        .into_values()
        .map(|acc| {
            let extent = acc.steps.iter().fold((i64::MAX, i64::MIN), |(a, b), &k| {
                (a.min(steps[k].start_ns), b.max(steps[k].end_ns))
            });
            // The action covering most of the steps' time within the coalition's span,
            // and the object named most often (ties: the earlier action, the lower id).
            let mut time = [0i64; 5];
            let mut objects: BTreeMap<&str, usize> = BTreeMap::new();
            for &k in &acc.steps {
                let s = steps[k];
                time[s.action.index()] += s.end_ns.min(acc.end) - s.start_ns.max(acc.start);
                for e in &s.joint {
                    if let Some(o) = &e.object {
                        *objects.entry(o.as_str()).or_default() += 1;
                    }
                }
            }
            let mut best = 0;
            for h in 1..5 {
                if time[h] > time[best] {
                    best = h;
                }
            }
            let object = objects
                .iter()
                .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
                .map(|(o, _)| (*o).to_string());
            let coalition = Coalition {
                robots: acc.robots.into_iter().map(str::to_string).collect(),
                start_ns: acc.start,
                end_ns: acc.end,
                action: Hypothesis::ALL[best],
                object,
            };
            (coalition, extent)
        })
        .collect();
    out.sort_by(|(a, _), (b, _)| order(a, b));
    out
}

/// The order of a plan's coalitions: by start, then robots.
pub(crate) fn order(a: &Coalition, b: &Coalition) -> std::cmp::Ordering {
    (a.start_ns, &a.robots).cmp(&(b.start_ns, &b.robots))
}

/// The steps of `steps` that name another robot in `joint_with`, in their order.
pub(crate) fn joint_steps(steps: &[PlanStep]) -> Vec<&PlanStep> {
    steps.iter().filter(|s| !s.joint_with.is_empty()).collect()
}
