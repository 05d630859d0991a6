//! One cluster per phase, chosen alike by the robots acting together.
//!
//! Within a run of one behaviour (a *phase*) the clustering may change cluster; a
//! change shorter than `min_phase_s` is not a step of its own. A phase with a cluster
//! run at least that long keeps it, shorter runs joining their neighbours
//! ([`merge_short_runs`]). A phase with none takes one cluster, whole. Robots acting
//! together cross the same cluster changes, but their phases begin and end a little
//! apart, so a choice each robot made alone (the cluster it has most of) could differ
//! between two pushers when their push is split almost evenly between two clusters,
//! and their push would not be joint. So the choice is made per group of phases:
//! phases of one behaviour that overlap in time and share a cluster are one group (the
//! connected components of that relation), and each phase takes, among its own
//! clusters, the one with the most time over its group (ties: the lower class; a
//! class depends only on the data, so live and batch runs choose alike).

use std::collections::BTreeMap;

use super::labels::merge_short_runs;

/// One robot's labels per tick, as the phase choice reads and changes them.
#[derive(Debug)]
pub(super) struct Labelled {
    /// Cluster id per tick.
    pub clusters: Vec<u32>,
    /// Behaviour (hypothesis index) per tick.
    pub behaviour: Vec<u32>,
    /// `min_phase_s` in this robot's ticks.
    pub min_phase: usize,
    /// Tick times, ns.
    pub times: Vec<i64>,
    /// The robot's median tick, ns: what one tick weighs.
    pub tick_ns: i64,
}

/// A phase whose cluster is to be chosen.
#[derive(Debug)]
struct Phase {
    robot: usize,
    ticks: std::ops::Range<usize>,
    span: (i64, i64),
    behaviour: u32,
    /// Time in each cluster, ns, by cluster id.
    time: BTreeMap<u32, i64>,
}

/// Within every robot's phases, merges cluster runs shorter than its `min_phase`, and
/// gives each phase without a run that long one cluster, chosen per group (see the
/// module docs).
pub(super) fn merge_phases(robots: &mut [Labelled]) {
    let mut phases: Vec<Phase> = Vec::new();
    for (r, l) in robots.iter_mut().enumerate() {
        let n = l.behaviour.len().min(l.clusters.len()).min(l.times.len());
        let mut start = 0;
        for i in 1..=n {
            if i < n && l.behaviour[i] == l.behaviour[start] {
                continue;
            }
            let run = &mut l.clusters[start..i];
            if longest_run(run) >= l.min_phase {
                merge_short_runs(run, l.min_phase);
            } else {
                let mut time = BTreeMap::new();
                for &c in run.iter() {
                    *time.entry(c).or_insert(0) += l.tick_ns;
                }
                phases.push(Phase {
                    robot: r,
                    ticks: start..i,
                    span: (l.times[start], l.times[i - 1]),
                    behaviour: l.behaviour[start],
                    time,
                });
            }
            start = i;
        }
    }

    // Groups: per behaviour and cluster, the phases in order of their start; one
    // overlapping the span covered so far joins its group.
    let mut parent: Vec<usize> = (0..phases.len()).collect();
    let mut by_key: BTreeMap<(u32, u32), Vec<usize>> = BTreeMap::new();
    for (p, phase) in phases.iter().enumerate() {
        for &c in phase.time.keys() {
            by_key.entry((phase.behaviour, c)).or_default().push(p);
        }
    }
    for list in by_key.values_mut() {
        list.sort_by_key(|&p| (phases[p].span.0, phases[p].robot));
        let mut group: Option<(usize, i64)> = None;
        for &p in list.iter() {
            let (t0, t1) = phases[p].span;
            group = match group {
                Some((q, end)) if t0 <= end => {
                    union(&mut parent, q, p);
                    Some((q, end.max(t1)))
                }
                _ => Some((p, t1)),
            };
        }
    }
    let mut totals: BTreeMap<(usize, u32), i64> = BTreeMap::new();
    for (p, phase) in phases.iter().enumerate() {
        let root = find(&mut parent, p);
        for (&c, &t) in &phase.time {
            *totals.entry((root, c)).or_insert(0) += t;
        }
    }
    for (p, phase) in phases.iter().enumerate() {
        let root = find(&mut parent, p);
        // The most time over the group; on ties the lower class.
        let mut best: Option<(i64, u32)> = None;
        for &c in phase.time.keys() {
            let t = totals[&(root, c)];
            if best.is_none_or(|(bt, _)| t > bt) {
                best = Some((t, c));
            }
        }
        if let Some((_, c)) = best {
            robots[phase.robot].clusters[phase.ticks.clone()].fill(c);
        }
    }
}

fn find(parent: &mut [usize], mut p: usize) -> usize {
    while parent[p] != p {
        parent[p] = parent[parent[p]];
        p = parent[p];
    }
    p
}

/// Joins two groups under the lower root, so groups do not depend on the order of
/// joining.
fn union(parent: &mut [usize], a: usize, b: usize) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    parent[ra.max(rb)] = ra.min(rb);
}

/// The length of the longest run of equal values.
fn longest_run(values: &[u32]) -> usize {
    let (mut best, mut len) = (0, 0);
    for (i, v) in values.iter().enumerate() {
        len = if i > 0 && values[i - 1] == *v {
            len + 1
        } else {
            1
        };
        best = best.max(len);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(parts: &[(u32, usize)]) -> Vec<u32> {
        parts
            .iter()
            .flat_map(|&(c, n)| std::iter::repeat_n(c, n))
            .collect()
    }

    /// A robot at 2 Hz from `t0_s` on.
    fn robot(clusters: Vec<u32>, behaviour: Vec<u32>, t0_s: f64, min_phase: usize) -> Labelled {
        let step = 500_000_000;
        let t0 = (t0_s * 1e9) as i64;
        Labelled {
            times: (0..clusters.len() as i64).map(|i| t0 + i * step).collect(),
            clusters,
            behaviour,
            min_phase,
            tick_ns: step,
        }
    }

    /// Two pushers cross the same cluster change, but their Push begins and ends a
    /// little apart, and each alone has more of another cluster: the group's choice
    /// is the same for both.
    #[test]
    fn robots_acting_together_take_the_same_cluster_for_a_phase() {
        let first = run(&[(3, 2), (4, 16), (5, 15)]);
        let second = run(&[(3, 4), (4, 12), (5, 17)]);
        let mut robots = vec![
            robot(first.clone(), vec![0; first.len()], 0.0, 40),
            robot(second.clone(), vec![0; second.len()], -1.0, 40),
        ];
        merge_phases(&mut robots);
        let chosen: Vec<u32> = robots.iter().map(|r| r.clusters[0]).collect();
        assert_eq!(chosen, vec![5, 5], "{robots:?}");
        for r in &robots {
            assert!(r.clusters.iter().all(|&c| c == r.clusters[0]), "{r:?}");
        }
        // Alone, each takes the cluster it has most of.
        let mut alone = vec![robot(first.clone(), vec![0; first.len()], 0.0, 40)];
        merge_phases(&mut alone);
        assert!(alone[0].clusters.iter().all(|&c| c == 4), "{alone:?}");
    }

    /// Phases of other behaviours, or apart in time, are not one group.
    #[test]
    fn only_overlapping_phases_of_one_behaviour_choose_together() {
        let first = run(&[(4, 16), (5, 15)]);
        let second = run(&[(4, 12), (5, 17)]);
        let other_behaviour = vec![
            robot(first.clone(), vec![0; first.len()], 0.0, 40),
            robot(second.clone(), vec![1; second.len()], 0.0, 40),
        ];
        let later = vec![
            robot(first.clone(), vec![0; first.len()], 0.0, 40),
            robot(second.clone(), vec![0; second.len()], 100.0, 40),
        ];
        for mut robots in [other_behaviour, later] {
            merge_phases(&mut robots);
            assert_eq!(robots[0].clusters[0], 4);
            assert_eq!(robots[1].clusters[0], 5);
        }
    }

    /// A run as long as a phase stands, shorter ones join their neighbours; each
    /// behaviour's run is a phase of its own.
    #[test]
    fn long_runs_stand_and_behaviours_split_phases() {
        let mut robots = vec![robot(run(&[(3, 2), (4, 30), (5, 6)]), vec![0; 38], 0.0, 30)];
        merge_phases(&mut robots);
        assert!(robots[0].clusters.iter().all(|&c| c == 4));
        let mut robots = vec![robot(
            run(&[(1, 5), (2, 3), (2, 10)]),
            run(&[(0, 8), (1, 10)]),
            0.0,
            30,
        )];
        merge_phases(&mut robots);
        assert_eq!(robots[0].clusters, run(&[(1, 8), (2, 10)]));
    }
}
