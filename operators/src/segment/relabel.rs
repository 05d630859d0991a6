//! From classes to steps, a region of the history at a time, and settled windows.
//!
//! Steps are cut from each robot's classes (the stitched labels of its ticks): short
//! runs merged, each tick's behaviour, one cluster per phase (`phases.rs`). Each of
//! these rules reaches a bounded way in time from a tick (a run, a behaviour window, a
//! phase), so the history is relabelled by region, not whole:
//!
//! - Once the window after it is complete, a window is *settled*: its ticks are
//!   relabelled over a region that begins a margin (the longest reach of the rules:
//!   `min_phase_s`, `min_step_s`, `behaviour_window_s`) before the window and ends
//!   with the window after it, and their steps never change again.
//! - A re-clustering relabels the region from the first window not settled (and the
//!   margin before it) to the newest tick, and a step that goes on from a settled
//!   tick (same class, same behaviour) keeps its start and id.
//!
//! So a re-clustering's relabel costs at most two windows and the margin, however long
//! the run, and the settled ticks' labels are all that is kept of them. A batch run
//! settles its windows the same way, one after another (at the input's end every window
//! is complete), so a run re-clustered every few seconds ends with the steps of one
//! re-clustering at its end, whatever the order of the re-clusterings. The rules
//! compare classes, not cluster ids: a class depends only on the data, an id also on
//! when its class was first emitted. An input for a settled window (or the one after
//! it) unsettles it and every later one ([`Segmenter::unsettle`]).

use foldhash::{HashMap, HashMapExt, HashSet};
use std::collections::BTreeMap;

use super::labels::{behaviour_labels, merge_short_runs};
use super::phases::{merge_phases, Labelled};
use super::segmenter::Segmenter;
use super::window::{window_of, Window};
use super::Emitted;

/// One robot's labels over a region: the class and behaviour of its ticks
/// `first..first + classes.len()`.
#[derive(Debug)]
pub(super) struct RegionLabels {
    robot: String,
    first: usize,
    classes: Vec<u32>,
    behaviour: Vec<u32>,
}

/// The part of a region whose steps are emitted: its ticks `lo..hi`.
struct Part {
    labels: RegionLabels,
    lo: usize,
    hi: usize,
}

impl Part {
    fn class_and_behaviour(&self, i: usize) -> (u32, u32) {
        let k = i - self.labels.first;
        (self.labels.classes[k], self.labels.behaviour[k])
    }
}

impl Segmenter {
    /// How far before a region its relabel reads: the longest reach of the step rules.
    pub(super) fn margin_ns(&self) -> i64 {
        let p = &self.params;
        let s = p.min_phase_s.max(p.min_step_s).max(p.behaviour_window_s);
        (s.max(0.0) * 1e9) as i64
    }

    /// Settles the windows that can be, then emits the steps of the ticks after them.
    ///
    /// `starts`: the start of every window, in order; `complete(j)`: window `j` takes
    /// no more input; `open`: per robot, the classes of its ticks after its kept
    /// classes.
    pub(super) fn settle_and_emit(
        &mut self,
        starts: &[i64],
        complete: impl Fn(usize) -> bool,
        open: &BTreeMap<String, Vec<u32>>,
        out: &mut Emitted,
    ) {
        if starts.is_empty() {
            return;
        }
        let mut s = self.settled.min(starts.len() - 1);
        while s + 1 < starts.len() && complete(s + 1) {
            let to = starts.get(s + 2).copied().unwrap_or(i64::MAX);
            let region = self.relabel(starts[s], to, open);
            self.emit(region, starts[s], starts[s + 1], Some(s), out);
            s += 1;
            self.stats.windows_settled += 1;
        }
        self.settled = s;
        let region = self.relabel(starts[s], i64::MAX, open);
        self.stats.last_relabelled = region.iter().map(|r| r.classes.len()).sum();
        self.emit(region, starts[s], i64::MAX, None, out);
    }

    /// Unsettles the windows an input at `t_ns` could change: a window's steps read
    /// its own ticks, the next window's and the margin before it, so an input in window
    /// `i` unsettles window `i - 1` and every later one.
    pub(super) fn unsettle(&mut self, t_ns: i64) {
        if self.settled == 0 {
            return;
        }
        let (Some(w), Some(t0)) = (self.params.window_ms.filter(|&w| w > 0), self.origin_ms) else {
            return;
        };
        let i = window_of(t_ns, w as i64, t0);
        if i > self.settled as i64 {
            return;
        }
        let s = usize::try_from(i - 1).unwrap_or(0);
        let start = Window::of(s as i64, w as i64, t0).start_ns;
        for track in self.robots.values_mut() {
            let keep = track.ticks.partition_point(|t| t.0 < start);
            track.settled.truncate(keep);
        }
        self.fixed.retain(|_, &mut (_, at)| at < s);
        self.settled = s;
        self.stats.windows_unsettled += 1;
    }

    /// Each robot's final classes and behaviours over its ticks in
    /// `[from_ns - margin, to_ns)`.
    fn relabel(
        &self,
        from_ns: i64,
        to_ns: i64,
        open: &BTreeMap<String, Vec<u32>>,
    ) -> Vec<RegionLabels> {
        let lo_ns = from_ns.saturating_sub(self.margin_ns());
        let p = &self.params;
        let mut names: Vec<(String, usize)> = Vec::new();
        let mut labelled: Vec<Labelled> = Vec::new();
        for (robot, track) in self.robots.iter() {
            let first = track.ticks.partition_point(|t| t.0 < lo_ns);
            let end = track.ticks.partition_point(|t| t.0 < to_ns);
            if first >= end {
                continue;
            }
            let kept = track.classes.len();
            let rest = open.get(robot).map_or(&[][..], Vec::as_slice);
            let mut clusters: Vec<u32> = (first..end)
                .map(|i| match i.checked_sub(kept) {
                    None => track.classes[i],
                    Some(j) => rest.get(j).copied().unwrap_or(u32::MAX),
                })
                .collect();
            let ticks = &track.ticks[first..end];
            let tick_s = median_tick_s(ticks);
            // At most the region's length: a longer window or run changes nothing.
            let len = ticks.len();
            let n_ticks = |s: f64| ((s / tick_s).round() as usize).clamp(1, len);
            let min_run = n_ticks(p.min_step_s);
            merge_short_runs(&mut clusters, min_run);
            let behaviour = if p.refine_by_behaviour {
                let mut b =
                    behaviour_labels(&track.rows[first..end], n_ticks(p.behaviour_window_s));
                merge_short_runs(&mut b, min_run);
                b
            } else {
                vec![0; len]
            };
            labelled.push(Labelled {
                clusters,
                behaviour,
                min_phase: n_ticks(p.min_phase_s),
                times: ticks.iter().map(|t| t.0).collect(),
                tick_ns: (tick_s * 1e9).round() as i64,
            });
            names.push((robot.clone(), first));
        }
        if p.refine_by_behaviour {
            merge_phases(&mut labelled);
        }
        names
            .into_iter()
            .zip(labelled)
            .map(|((robot, first), l)| RegionLabels {
                robot,
                first,
                classes: l.clusters,
                behaviour: l.behaviour,
            })
            .collect()
    }

    /// Emits the steps of the regions' ticks in `[from_ns, until_ns)`: classes matched
    /// to cluster ids, steps cut where class or behaviour changes, and the differences
    /// against what was emitted pushed. With `settle = Some(w)` the ticks are window
    /// `w`'s and their steps final.
    fn emit(
        &mut self,
        regions: Vec<RegionLabels>,
        from_ns: i64,
        until_ns: i64,
        settle: Option<usize>,
        out: &mut Emitted,
    ) {
        let mut parts: Vec<Part> = Vec::with_capacity(regions.len());
        for labels in regions {
            let Some(track) = self.robots.get(&labels.robot) else {
                continue;
            };
            let lo = track
                .ticks
                .partition_point(|t| t.0 < from_ns)
                .max(labels.first);
            let hi = track
                .ticks
                .partition_point(|t| t.0 < until_ns)
                .min(labels.first + labels.classes.len());
            if lo < hi {
                parts.push(Part { labels, lo, hi });
            }
        }
        let ids = self.cluster_ids(&parts);
        for part in parts {
            let robot = &part.labels.robot;
            let Some(track) = self.robots.get_mut(robot) else {
                continue;
            };
            // A step going on from the last settled tick keeps its start (and id).
            let mut prev = part
                .lo
                .checked_sub(1)
                .and_then(|i| track.settled.get(i).map(|&cb| (cb, track.assigned[i].0)));
            let mut key = None;
            for i in part.lo..part.hi {
                let cb = part.class_and_behaviour(i);
                let start = match prev {
                    Some((was, start)) if was == cb => start,
                    _ => track.ticks[i].0,
                };
                prev = Some((cb, start));
                let k = (start, ids.get(&cb.0).copied().unwrap_or(0));
                let old = track.assigned[i];
                if old != k {
                    let at = (track.id, track.ticks[i].0);
                    let (was, now) = ((track.id, old.0, old.1), (track.id, k.0, k.1));
                    out.assignments.push(((at, was), -1));
                    out.assignments.push(((at, now), 1));
                    out.tally(was, &track.rows[i], -1);
                    out.tally(now, &track.rows[i], 1);
                    self.stats.updates += 1;
                    track.assigned[i] = k;
                }
                if let Some(w) = settle {
                    if track.settled.len() == i {
                        track.settled.push(cb);
                    }
                    self.fixed.entry(cb.0).or_insert((k.1, w));
                }
                key = Some(k);
            }
            if let (Some((start_ns, cluster)), true) = (key, part.hi == track.ticks.len()) {
                self.last_segment
                    .insert(track.id, (track.id, start_ns, cluster));
            }
        }
    }

    /// Cluster ids of the parts' classes: a class of a settled tick keeps its id; the
    /// others are matched to the id they overlap most in the assignment last emitted
    /// (greedy, largest overlap first, ties by class and id; ids of settled classes
    /// are not taken again), and classes with no match get fresh ids, in class order.
    fn cluster_ids(&mut self, parts: &[Part]) -> HashMap<u32, u32> {
        let mut ids: HashMap<u32, u32> = HashMap::new();
        let mut overlap: BTreeMap<(u32, u32), u64> = BTreeMap::new();
        for part in parts {
            let Some(track) = self.robots.get(&part.labels.robot) else {
                continue;
            };
            // Counted by runs: classes and ids change seldom from one tick to the next.
            let mut run: Option<((u32, u32), u64)> = None;
            for i in part.lo..part.hi {
                let class = part.class_and_behaviour(i).0;
                if let Some(&(id, _)) = self.fixed.get(&class) {
                    ids.insert(class, id);
                    continue;
                }
                let key = (class, track.assigned[i].1);
                match &mut run {
                    Some((k, count)) if *k == key => *count += 1,
                    _ => {
                        if let Some((k, count)) = run.replace((key, 1)) {
                            *overlap.entry(k).or_default() += count;
                        }
                    }
                }
            }
            if let Some((k, count)) = run {
                *overlap.entry(k).or_default() += count;
            }
        }
        let mut taken: HashSet<u32> = self.fixed.values().map(|&(id, _)| id).collect();
        let mut pairs: Vec<((u32, u32), u64)> = overlap.into_iter().collect();
        pairs.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let mut fresh: Vec<u32> = Vec::new();
        for &((class, old), _) in &pairs {
            if ids.contains_key(&class) || !taken.insert(old) {
                fresh.push(class);
                continue;
            }
            ids.insert(class, old);
        }
        fresh.retain(|c| !ids.contains_key(c));
        fresh.sort_unstable();
        fresh.dedup();
        for class in fresh {
            ids.insert(class, self.next_cluster);
            self.next_cluster += 1;
        }
        ids
    }
}

/// The median interval between ticks, s (0.5 s with fewer than two ticks).
fn median_tick_s(ticks: &[(i64, f64, f64)]) -> f64 {
    let mut gaps: Vec<i64> = ticks.windows(2).map(|w| w[1].0 - w[0].0).collect();
    if gaps.is_empty() {
        return 0.5;
    }
    let mid = gaps.len() / 2;
    let (_, m, _) = gaps.select_nth_unstable(mid);
    (*m as f64 * 1e-9).max(1e-3)
}
