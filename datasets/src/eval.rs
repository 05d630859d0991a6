//! Scores a plan against ground truth: frame-wise action accuracy, segmental edit
//! score, joint-action detection and the adjusted Rand index of clusters against
//! ground-truth groups.
//!
//! Ground truth is read here, for scoring only; nothing in this module is an input
//! to the recognizer.

use std::collections::{BTreeMap, HashMap};

use jointplan_schemas::{Hypothesis, Plan};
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
    let mut begins = true;
    let mut ends = true;
    for (robot, rows) in &robots {
        let mut rows = rows.clone();
        rows.sort_by_key(|r| r.t_ns);
        let truth_seq = collapse(rows.iter().map(|r| r.action));
        let plan_seq = collapse(plan.steps_of(robot).map(|s| s.action));
        edit_sum += edit_score(&truth_seq, &plan_seq);
        begins &= plan_seq.first() == Some(&Hypothesis::Search);
        ends &= plan_seq.last() == Some(&Hypothesis::Dock);
    }
    let edit_score = if robots.is_empty() {
        0.0
    } else {
        edit_sum / robots.len() as f64
    };

    Scores {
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
