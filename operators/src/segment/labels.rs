//! From a window's labels to classes: windows stitched by their robots; short runs
//! merged, and each tick's behaviour (used by `relabel.rs`).

use std::collections::BTreeMap;

use jointplan_schemas::Hypothesis;

use super::segmenter::Segmenter;
use super::window::{Window, WindowLabels};

impl Segmenter {
    /// Turns one window's labels into classes, appended to `open`. A label continues
    /// the class of the previous window that most robots move from, at the window's
    /// edge, straight into it (one to one, most robots first, then the lower class and
    /// label); other labels get new classes from `next_class`, in label order. Returns
    /// the next free class. The whole history's labels are its classes.
    pub(super) fn stitch(
        &self,
        window: &Window,
        labels: WindowLabels,
        mut next_class: u32,
        open: &mut BTreeMap<String, Vec<u32>>,
    ) -> u32 {
        if window.len_ns.is_none() {
            for (robot, _, l) in labels {
                open.entry(robot).or_default().extend(l);
            }
            return next_class;
        }
        let previous_start = window.start_ns.saturating_sub(window.len_ns.unwrap_or(0));
        let mut moves: BTreeMap<(u32, u32), u64> = BTreeMap::new();
        for (robot, first, l) in &labels {
            let (Some(track), Some(&label), Some(before)) =
                (self.robots.get(robot), l.first(), first.checked_sub(1))
            else {
                continue;
            };
            if track.ticks[before].0 < previous_start {
                continue;
            }
            let class = match before.checked_sub(track.classes.len()) {
                None => track.classes.get(before).copied(),
                Some(i) => open.get(robot).and_then(|o| o.get(i).copied()),
            };
            if let Some(class) = class {
                *moves.entry((class, label)).or_default() += 1;
            }
        }
        let mut moves: Vec<((u32, u32), u64)> = moves.into_iter().collect();
        moves.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut class_of: BTreeMap<u32, u32> = BTreeMap::new();
        let mut continued: foldhash::HashSet<u32> = Default::default();
        for ((class, label), _) in moves {
            if !class_of.contains_key(&label) && continued.insert(class) {
                class_of.insert(label, class);
            }
        }
        let mut fresh: Vec<u32> = labels
            .iter()
            .flat_map(|(_, _, l)| l.iter().copied())
            .filter(|l| !class_of.contains_key(l))
            .collect();
        fresh.sort_unstable();
        fresh.dedup();
        for label in fresh {
            class_of.insert(label, next_class);
            next_class += 1;
        }
        for (robot, _, l) in labels {
            open.entry(robot)
                .or_default()
                .extend(l.iter().map(|l| class_of[l]));
        }
        next_class
    }
}

/// Index of the time in a sorted slice nearest to `t` (earlier one on ties).
pub(super) fn nearest_index(times: &[i64], t: i64) -> usize {
    match times.binary_search(&t) {
        Ok(i) => i,
        Err(0) => 0,
        Err(i) if i >= times.len() => times.len().saturating_sub(1),
        Err(i) => {
            if t - times[i - 1] <= times[i] - t {
                i - 1
            } else {
                i
            }
        }
    }
}

/// Replaces runs shorter than `min_run` by the value of the preceding run (the first
/// run, if short, by the following one).
pub fn merge_short_runs(values: &mut [u32], min_run: usize) {
    if values.is_empty() || min_run <= 1 {
        return;
    }
    // On the runs themselves, `(value, length)`: a merged run joins its neighbours of
    // the same value, so the list is always the runs of the values it stands for.
    let mut runs: Vec<(u32, usize)> = Vec::new();
    for &v in values.iter() {
        match runs.last_mut() {
            Some((value, len)) if *value == v => *len += 1,
            _ => runs.push((v, 1)),
        }
    }
    while runs.len() > 1 {
        // Merge the shortest short run first, so results do not depend on scan order.
        let Some((idx, _)) = runs
            .iter()
            .enumerate()
            .filter(|(_, r)| r.1 < min_run)
            .min_by_key(|(i, r)| (r.1, *i))
        else {
            break;
        };
        let fill = if idx == 0 { runs[1].0 } else { runs[idx - 1].0 };
        runs[idx].0 = fill;
        if runs.get(idx + 1).is_some_and(|r| r.0 == fill) {
            runs[idx].1 += runs[idx + 1].1;
            runs.remove(idx + 1);
        }
        if idx > 0 && runs[idx - 1].0 == fill {
            runs[idx - 1].1 += runs[idx].1;
            runs.remove(idx);
        }
    }
    let mut at = 0;
    for (value, len) in runs {
        values[at..at + len].fill(value);
        at += len;
    }
}

/// Per tick: the index of the hypothesis most often coherent within `w` ticks.
/// Ties prefer Push, Approach, Dock, Search, then Idle; ticks with no coherent
/// hypothesis nearby keep the previous tick's behaviour.
pub(super) fn behaviour_labels(rows: &[[bool; 5]], w: usize) -> Vec<u32> {
    const PRIORITY: [Hypothesis; 5] = [
        Hypothesis::Push,
        Hypothesis::Approach,
        Hypothesis::Dock,
        Hypothesis::Search,
        Hypothesis::Idle,
    ];
    let n = rows.len();
    let mut prefix = vec![[0u32; 5]; n + 1];
    for i in 0..n {
        for h in 0..5 {
            prefix[i + 1][h] = prefix[i][h] + u32::from(rows[i][h]);
        }
    }
    let mut out = Vec::with_capacity(n);
    let mut prev = Hypothesis::Idle.index() as u32;
    for i in 0..n {
        let lo = i.saturating_sub(w);
        let hi = (i + w + 1).min(n);
        let mut best: Option<(u32, Hypothesis)> = None;
        for h in PRIORITY {
            let c = prefix[hi][h.index()] - prefix[lo][h.index()];
            if c > 0 && best.is_none_or(|(bc, _)| c > bc) {
                best = Some((c, h));
            }
        }
        if let Some((_, h)) = best {
            prev = h.index() as u32;
        }
        out.push(prev);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rule of [`merge_short_runs`] as written: find the runs again after every
    /// merge.
    fn merge_short_runs_one_at_a_time(values: &mut [u32], min_run: usize) {
        if values.is_empty() || min_run <= 1 {
            return;
        }
        loop {
            let mut runs: Vec<(usize, usize)> = Vec::new();
            let mut s = 0;
            for i in 1..=values.len() {
                if i == values.len() || values[i] != values[s] {
                    runs.push((s, i));
                    s = i;
                }
            }
            if runs.len() <= 1 {
                return;
            }
            // Merge the shortest short run first, so results do not depend on scan order.
            let Some((idx, &(a, b))) = runs
                .iter()
                .enumerate()
                .filter(|(_, r)| r.1 - r.0 < min_run)
                .min_by_key(|(i, r)| (r.1 - r.0, *i))
            else {
                return;
            };
            let fill = if idx == 0 {
                values[runs[1].0]
            } else {
                values[runs[idx - 1].0]
            };
            for v in &mut values[a..b] {
                *v = fill;
            }
        }
    }

    #[test]
    fn merging_runs_equals_merging_one_at_a_time() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(3);
        for _ in 0..500 {
            let n = (rng.next_f64() * 60.0) as usize;
            let mut values = Vec::with_capacity(n);
            while values.len() < n {
                let v = (rng.next_f64() * 4.0) as u32;
                let len = 1 + (rng.next_f64() * 8.0) as usize;
                values.extend(std::iter::repeat_n(v, len.min(n - values.len())));
            }
            let min_run = (rng.next_f64() * 7.0) as usize;
            let (mut fast, mut slow) = (values.clone(), values.clone());
            merge_short_runs(&mut fast, min_run);
            merge_short_runs_one_at_a_time(&mut slow, min_run);
            assert_eq!(fast, slow, "{values:?} min_run {min_run}");
        }
    }

    #[test]
    fn short_runs_are_absorbed() {
        let mut v = vec![1, 1, 1, 2, 1, 1, 3, 3, 3];
        merge_short_runs(&mut v, 2);
        assert_eq!(v, vec![1, 1, 1, 1, 1, 1, 3, 3, 3]);
        let mut v = vec![5, 1, 1, 1];
        merge_short_runs(&mut v, 2);
        assert_eq!(v, vec![1, 1, 1, 1]);
    }

    #[test]
    fn nearest_sample() {
        let t = [0, 10, 20];
        assert_eq!(nearest_index(&t, -5), 0);
        assert_eq!(nearest_index(&t, 14), 1);
        assert_eq!(nearest_index(&t, 16), 2);
        assert_eq!(nearest_index(&t, 99), 2);
    }
}
