//! Scores a plan against ground truth: frame-wise action accuracy, segmental edit
//! score, joint-action detection (joint Push found; precision and recall of joint
//! pairs frame by frame) and the adjusted Rand index of clusters against ground-truth
//! groups.
//!
//! Ground truth is read here, for scoring only; nothing in this module is an input
//! to the recognizer.

use std::collections::{BTreeMap, HashMap};

use jointplan_schemas::{Hypothesis, Plan, PlanStep};
use serde::{Deserialize, Serialize};

use crate::sim::TruthRow;

/// Scores of one plan against one ground truth.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Fraction of truth rows whose time the plan labels with the true action.
    pub frame_accuracy: f64,
    /// Segmental edit score in [0, 100]: 100 · (1 − Levenshtein / longer length) of the
    /// per-robot action sequences, averaged over robots.
    pub edit_score: f64,
    /// Adjusted Rand index of the plan's clusters against ground-truth groups.
    pub adjusted_rand_index: f64,
    /// Every pair of robots that truly pushes jointly has a Push step marked joint
    /// with the other, overlapping the true joint push in time.
    pub joint_push_found: bool,
    /// Every robot's plan begins with Search.
    pub begins_with_search: bool,
    /// Every robot's plan ends with Dock.
    pub ends_with_dock: bool,
    /// Rows scored.
    pub rows: usize,
    /// Frame accuracy per true action.
    pub per_action_accuracy: BTreeMap<String, f64>,
    /// Joint pairs: over the frames of the truth and every pair of robots there, the
    /// fraction of pairs the plan calls joint (the steps of both at that frame name
    /// each other) that truly act together (1 when the plan calls none).
    pub joint_precision: f64,
    /// The same with the one-sided reading: a pair is called joint at a frame when
    /// either robot's step then names the other, over the whole step.
    pub joint_precision_one_sided: f64,
    /// The fraction of pairs that truly act together that the plan calls joint (1 when
    /// none do).
    pub joint_recall: f64,
    /// Frame-pairs the plan calls joint, and those that truly are.
    pub joint_pairs: (u64, u64),
    /// Plan steps joint with more robots than the largest true coalition their robot
    /// is in during the step.
    pub oversized_joint_steps: usize,
    /// Plan steps per true segment (a run of one action of one robot), over all
    /// robots: 1 when the plan is as fragmented as the truth, more when it splits
    /// segments.
    pub steps_per_segment: f64,
}

/// Scores `plan` against `truth`.
pub fn score(plan: &Plan, truth: &[TruthRow]) -> Scores {
    let mut correct = 0usize;
    let mut per: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    let mut predicted_labels = Vec::with_capacity(truth.len());
    let mut true_labels = Vec::with_capacity(truth.len());
    let mut group_ids: HashMap<&str, usize> = HashMap::new();
    for row in truth {
        let step = plan.action_at(&row.robot, row.t_ns);
        let ok = step.is_some_and(|s| s.action == row.action);
        correct += usize::from(ok);
        let e = per.entry(row.action.as_str().to_string()).or_default();
        e.0 += usize::from(ok);
        e.1 += 1;
        predicted_labels.push(step.map_or(u64::MAX, |s| u64::from(s.cluster)));
        let n = group_ids.len();
        true_labels.push(*group_ids.entry(row.group.as_str()).or_insert(n) as u64);
    }
    let frame_accuracy = if truth.is_empty() {
        0.0
    } else {
        correct as f64 / truth.len() as f64
    };

    // Per-robot action sequences.
    let mut robots: BTreeMap<&str, Vec<&TruthRow>> = BTreeMap::new();
    for row in truth {
        robots.entry(row.robot.as_str()).or_default().push(row);
    }
    let mut edit_sum = 0.0;
    let (mut plan_steps, mut true_segments) = (0usize, 0usize);
    let mut begins = true;
    let mut ends = true;
    for (robot, rows) in &robots {
        let mut rows = rows.clone();
        rows.sort_by_key(|r| r.t_ns);
        let truth_seq = collapse(rows.iter().map(|r| r.action));
        let plan_seq = collapse(plan.steps_of(robot).map(|s| s.action));
        plan_steps += plan.steps_of(robot).count();
        true_segments += truth_seq.len();
        edit_sum += edit_score(&truth_seq, &plan_seq);
        begins &= plan_seq.first() == Some(&Hypothesis::Search);
        ends &= plan_seq.last() == Some(&Hypothesis::Dock);
    }
    let edit_score = if robots.is_empty() {
        0.0
    } else {
        edit_sum / robots.len() as f64
    };

    let joint = joint_pairs(plan, truth);
    Scores {
        joint_precision: joint.precision(),
        joint_precision_one_sided: if joint.one_sided == 0 {
            1.0
        } else {
            joint.one_sided_both as f64 / joint.one_sided as f64
        },
        joint_recall: joint.recall(),
        joint_pairs: (joint.predicted, joint.truly),
        oversized_joint_steps: oversized_joint_steps(plan, truth),
        steps_per_segment: plan_steps as f64 / true_segments.max(1) as f64,
        frame_accuracy,
        edit_score,
        adjusted_rand_index: adjusted_rand_index(&true_labels, &predicted_labels),
        joint_push_found: joint_push_found(plan, truth),
        begins_with_search: begins && !robots.is_empty(),
        ends_with_dock: ends && !robots.is_empty(),
        rows: truth.len(),
        per_action_accuracy: per
            .into_iter()
            .map(|(k, (c, n))| (k, c as f64 / n.max(1) as f64))
            .collect(),
    }
}

fn collapse(seq: impl Iterator<Item = Hypothesis>) -> Vec<Hypothesis> {
    let mut out: Vec<Hypothesis> = Vec::new();
    for h in seq {
        if out.last() != Some(&h) {
            out.push(h);
        }
    }
    out
}

/// 100 · (1 − Levenshtein(a, b) / max(|a|, |b|)).
pub fn edit_score(a: &[Hypothesis], b: &[Hypothesis]) -> f64 {
    let n = a.len().max(b.len());
    if n == 0 {
        return 100.0;
    }
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, x) in a.iter().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, y) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + usize::from(x != y))
                .min(prev[j + 1] + 1)
                .min(cur[j] + 1);
        }
        prev = cur;
    }
    100.0 * (1.0 - prev[b.len()] as f64 / n as f64)
}

/// The adjusted Rand index (Hubert & Arabie) of two labellings of the same items.
pub fn adjusted_rand_index(a: &[u64], b: &[u64]) -> f64 {
    let n = a.len().min(b.len());
    if n < 2 {
        return 1.0;
    }
    let mut table: HashMap<(u64, u64), u64> = HashMap::new();
    let mut rows: HashMap<u64, u64> = HashMap::new();
    let mut cols: HashMap<u64, u64> = HashMap::new();
    for i in 0..n {
        *table.entry((a[i], b[i])).or_default() += 1;
        *rows.entry(a[i]).or_default() += 1;
        *cols.entry(b[i]).or_default() += 1;
    }
    let c2 = |x: u64| (x * x.saturating_sub(1)) as f64 / 2.0;
    let index: f64 = table.values().map(|&v| c2(v)).sum();
    let sum_a: f64 = rows.values().map(|&v| c2(v)).sum();
    let sum_b: f64 = cols.values().map(|&v| c2(v)).sum();
    let expected = sum_a * sum_b / c2(n as u64);
    let max = 0.5 * (sum_a + sum_b);
    if (max - expected).abs() < 1e-12 {
        return 1.0;
    }
    (index - expected) / (max - expected)
}

/// Counts of frame-pairs: `(a, b, t)` with both robots in the truth at `t`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct JointPairs {
    /// Pairs the plan calls joint at their frame.
    pub predicted: u64,
    /// Pairs that truly act together (share a group) at their frame.
    pub truly: u64,
    /// Pairs both.
    pub both: u64,
    /// Pairs of which either robot's step names the other.
    pub one_sided: u64,
    /// Of those, pairs that truly act together.
    pub one_sided_both: u64,
}

impl JointPairs {
    /// `both / predicted`, 1 when nothing is predicted.
    pub fn precision(&self) -> f64 {
        if self.predicted == 0 {
            1.0
        } else {
            self.both as f64 / self.predicted as f64
        }
    }
    /// `both / truly`, 1 when nothing is true.
    pub fn recall(&self) -> f64 {
        if self.truly == 0 {
            1.0
        } else {
            self.both as f64 / self.truly as f64
        }
    }
}

/// Each robot's steps, in time order, for look-ups by time.
fn steps_by_robot(plan: &Plan) -> HashMap<&str, Vec<&PlanStep>> {
    let mut by: HashMap<&str, Vec<&PlanStep>> = HashMap::new();
    for s in &plan.steps {
        by.entry(s.robot.as_str()).or_default().push(s);
    }
    for v in by.values_mut() {
        v.sort_by_key(|s| s.start_ns);
    }
    by
}

/// The step of `steps` (in time order) covering `t_ns`: the last that starts at or
/// before it, if it has not ended (as [`Plan::action_at`]).
fn step_at<'a>(steps: &[&'a PlanStep], t_ns: i64) -> Option<&'a PlanStep> {
    let i = steps.partition_point(|s| s.start_ns <= t_ns);
    let s = *steps.get(i.checked_sub(1)?)?;
    (t_ns <= s.end_ns).then_some(s)
}

/// A pair with the lesser name first.
fn unordered<'a>((a, b): (&'a str, &'a str)) -> (&'a str, &'a str) {
    if a < b {
        (a, b)
    } else {
        (b, a)
    }
}

/// Joint pairs of the plan against the truth, frame by frame: a pair is truly joint
/// when both robots' rows at that time name one group (robots share a group only
/// while acting together), and joint in the plan when the steps of both robots at
/// that time name each other in `joint_with` (the time of their coalition); the
/// one-sided counts take either naming the other.
pub fn joint_pairs(plan: &Plan, truth: &[TruthRow]) -> JointPairs {
    let steps = steps_by_robot(plan);
    let mut frames: BTreeMap<i64, Vec<&TruthRow>> = BTreeMap::new();
    for r in truth {
        frames.entry(r.t_ns).or_default().push(r);
    }
    let mut out = JointPairs::default();
    for (&t, rows) in &frames {
        let present: std::collections::HashSet<&str> =
            rows.iter().map(|r| r.robot.as_str()).collect();
        let mut groups: HashMap<&str, Vec<&str>> = HashMap::new();
        for r in rows {
            groups.entry(r.group.as_str()).or_default().push(&r.robot);
        }
        let mut truly: std::collections::HashSet<(&str, &str)> = Default::default();
        for members in groups.values_mut().filter(|m| m.len() >= 2) {
            members.sort_unstable();
            members.dedup();
            for (i, a) in members.iter().enumerate() {
                for b in &members[i + 1..] {
                    truly.insert((a, b));
                }
            }
        }
        // Ordered pairs (a names b) at this frame.
        let mut named: std::collections::HashSet<(&str, &str)> = Default::default();
        for r in rows {
            let Some(step) = steps.get(r.robot.as_str()).and_then(|s| step_at(s, t)) else {
                continue;
            };
            for other in step.joint_with.iter().map(String::as_str) {
                if present.contains(other) && other != r.robot {
                    named.insert((r.robot.as_str(), other));
                }
            }
        }
        let one_sided: std::collections::HashSet<(&str, &str)> =
            named.iter().map(|&p| unordered(p)).collect();
        let mutual: std::collections::HashSet<(&str, &str)> = named
            .iter()
            .filter(|(a, b)| named.contains(&(*b, *a)))
            .map(|&p| unordered(p))
            .collect();
        out.truly += truly.len() as u64;
        out.predicted += mutual.len() as u64;
        out.both += mutual.intersection(&truly).count() as u64;
        out.one_sided += one_sided.len() as u64;
        out.one_sided_both += one_sided.intersection(&truly).count() as u64;
    }
    out
}

/// Steps joint with more robots than the largest true group, less one, that their
/// robot belongs to at any frame of the step.
pub fn oversized_joint_steps(plan: &Plan, truth: &[TruthRow]) -> usize {
    // Per robot and frame: the size of its true group then.
    let mut size: HashMap<(&str, i64), usize> = HashMap::new();
    let mut members: HashMap<(&str, i64), std::collections::HashSet<&str>> = HashMap::new();
    for r in truth {
        members
            .entry((r.group.as_str(), r.t_ns))
            .or_default()
            .insert(&r.robot);
    }
    let mut frames: BTreeMap<&str, Vec<i64>> = BTreeMap::new();
    for r in truth {
        let n = members
            .get(&(r.group.as_str(), r.t_ns))
            .map_or(1, |m| m.len());
        size.insert((r.robot.as_str(), r.t_ns), n);
        frames.entry(r.robot.as_str()).or_default().push(r.t_ns);
    }
    for v in frames.values_mut() {
        v.sort_unstable();
    }
    plan.steps
        .iter()
        .filter(|s| !s.joint_with.is_empty())
        .filter(|s| {
            let Some(times) = frames.get(s.robot.as_str()) else {
                return true;
            };
            let lo = times.partition_point(|&t| t < s.start_ns);
            let hi = times.partition_point(|&t| t <= s.end_ns);
            let largest = times[lo..hi.max(lo)]
                .iter()
                .filter_map(|&t| size.get(&(s.robot.as_str(), t)))
                .max()
                .copied()
                .unwrap_or(1);
            s.joint_with.len() + 1 > largest
        })
        .count()
}

/// Whether, for every pair of robots that truly push one box together, the plan has a
/// Push step of each marked joint with the other and overlapping the true joint push.
pub fn joint_push_found(plan: &Plan, truth: &[TruthRow]) -> bool {
    // True joint pushes: group -> robot -> (first, last) time.
    let mut groups: BTreeMap<&str, BTreeMap<&str, (i64, i64)>> = BTreeMap::new();
    for r in truth.iter().filter(|r| r.action == Hypothesis::Push) {
        let e = groups
            .entry(r.group.as_str())
            .or_default()
            .entry(r.robot.as_str())
            .or_insert((r.t_ns, r.t_ns));
        e.0 = e.0.min(r.t_ns);
        e.1 = e.1.max(r.t_ns);
    }
    let mut any = false;
    for members in groups.values().filter(|m| m.len() >= 2) {
        for (robot, (t0, t1)) in members {
            any = true;
            for other in members.keys().filter(|o| *o != robot) {
                let found = plan.steps_of(robot).any(|s| {
                    s.action == Hypothesis::Push
                        && s.joint_with.iter().any(|j| j == other)
                        && s.start_ns <= *t1
                        && *t0 <= s.end_ns
                });
                if !found {
                    return false;
                }
            }
        }
    }
    any
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ari_of_identical_and_permuted_labels_is_one() {
        let a = [0, 0, 1, 1, 2, 2];
        let b = [5, 5, 3, 3, 9, 9];
        assert!((adjusted_rand_index(&a, &b) - 1.0).abs() < 1e-12);
        let c = [0, 1, 0, 1, 0, 1];
        assert!(adjusted_rand_index(&a, &c) < 0.1);
    }

    #[test]
    fn edit_score_counts_insertions() {
        use Hypothesis::*;
        assert_eq!(
            edit_score(&[Search, Push, Dock], &[Search, Push, Dock]),
            100.0
        );
        let s = edit_score(&[Search, Push, Dock], &[Search, Idle, Push, Dock]);
        assert!((s - 75.0).abs() < 1e-9);
    }
}
