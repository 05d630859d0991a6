//! Interaction groups: which entities of a window can share a cluster at all.
//!
//! Two entities of a window interact when they come within `interaction_radius_m` of
//! each other at nearly the same time (samples at most `dt` seconds apart), or when an
//! event links them (a robot sees another robot, or sees an object: robots that see
//! the same object are then joined through it). The connected components of that graph
//! are the window's *groups*. Entities of different groups never share a cluster (the
//! affinity between them is all but zero anyway: they are far apart and never see
//! each other), so each group is clustered alone and the cost of a re-clustering
//! follows the groups' sizes, not the fleet's.
//!
//! The search is a uniform grid over time bins of `dt` and space cells of the radius:
//! a sample meets only the samples of the 27 neighbouring bins and cells, so it costs
//! O(samples) for fleets spread over an arena (and a sort of the samples by cell). The
//! cells are runs of the sorted samples, not a map of lists: no allocation per cell,
//! and each pair of neighbouring cells is met once.

use crate::spectral::{EventLink, Sample};

/// A union–find over `0..n` (union by lower root, with path halving), so that the
/// representative of a set is its lowest member.
#[derive(Debug, Clone)]
pub(crate) struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    /// `n` singletons.
    pub(crate) fn new(n: usize) -> Self {
        Self {
            parent: (0..n as u32).collect(),
        }
    }

    /// The lowest member of `i`'s set.
    pub(crate) fn root(&mut self, mut i: u32) -> u32 {
        while self.parent[i as usize] != i {
            let p = self.parent[i as usize];
            self.parent[i as usize] = self.parent[p as usize];
            i = self.parent[i as usize];
        }
        i
    }

    /// Joins the sets of `a` and `b`.
    pub(crate) fn union(&mut self, a: u32, b: u32) {
        let (ra, rb) = (self.root(a), self.root(b));
        if ra != rb {
            self.parent[ra.max(rb) as usize] = ra.min(rb);
        }
    }
}

/// The group of each of `n` entities: the lowest entity index of its group.
///
/// `samples` are the window's samples (entity, position, time in seconds); `dt` is
/// the time within which two samples are "at the same time" (the samples' spacing);
/// `links` are the window's event links.
pub(crate) fn groups(
    n: usize,
    samples: &[Sample],
    links: &[EventLink],
    radius_m: f64,
    dt: f64,
) -> Vec<u32> {
    let mut uf = UnionFind::new(n);
    for l in links {
        if (l.a as usize) < n && (l.b as usize) < n {
            uf.union(l.a, l.b);
        }
    }
    if radius_m > 0.0 && radius_m.is_finite() && dt > 0.0 && dt.is_finite() {
        let r2 = radius_m * radius_m;
        // Each sample's cell, and the samples sorted by cell: a cell is a run of them.
        let mut cells: Vec<((i64, i64, i64), u32)> = samples
            .iter()
            .enumerate()
            .filter(|(_, s)| {
                s.x.is_finite() && s.y.is_finite() && s.t.is_finite() && (s.entity as usize) < n
            })
            .map(|(i, s)| {
                let key = (
                    (s.t / dt).floor() as i64,
                    (s.x / radius_m).floor() as i64,
                    (s.y / radius_m).floor() as i64,
                );
                (key, i as u32)
            })
            .collect();
        cells.sort_unstable();
        let mut pair = |i: u32, j: u32| {
            let (a, b) = (&samples[i as usize], &samples[j as usize]);
            if a.entity != b.entity
                && (a.t - b.t).abs() <= dt
                && (a.x - b.x).powi(2) + (a.y - b.y).powi(2) <= r2
            {
                uf.union(a.entity, b.entity);
            }
        };
        // Where each of the five later rows (see below) begins for the cell at hand: the
        // rows move up the sorted cells as the cells do, so each only walks forward.
        let mut from = [0usize; 5];
        let mut start = 0;
        while start < cells.len() {
            let (bt, bx, by) = cells[start].0;
            let mut end = start + 1;
            while end < cells.len() && cells[end].0 == (bt, bx, by) {
                end += 1;
            }
            // Pairs within the cell, then with the neighbouring cells that sort after
            // it (each pair of cells is met once, from the one that sorts first): the
            // next cell of this row, and three of each later row.
            for i in start..end {
                for j in i + 1..end {
                    pair(cells[i].1, cells[j].1);
                }
            }
            // Saturating: a cell at the end of the keys' range has no neighbour past it
            // (the saturated key is its own, and only later keys are searched).
            let (t1, x0, x1) = (
                bt.saturating_add(1),
                bx.saturating_sub(1),
                bx.saturating_add(1),
            );
            let (y0, y1) = (by.saturating_sub(1), by.saturating_add(1));
            let rows = [
                (bt, bx, y1, y1),
                (bt, x1, y0, y1),
                (t1, x0, y0, y1),
                (t1, bx, y0, y1),
                (t1, x1, y0, y1),
            ];
            for (k, (t, x, lo, hi)) in rows.into_iter().enumerate() {
                let at = &mut from[k];
                *at = (*at).max(end);
                while *at < cells.len() && cells[*at].0 < (t, x, lo) {
                    *at += 1;
                }
                for other in cells[*at..].iter().take_while(|c| c.0 <= (t, x, hi)) {
                    for own in &cells[start..end] {
                        pair(own.1, other.1);
                    }
                }
            }
            start = end;
        }
    }
    (0..n as u32).map(|e| uf.root(e)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(entity: u32, x0: f64, y: f64, n: usize) -> Vec<Sample> {
        (0..n)
            .map(|k| Sample {
                entity,
                x: x0 + k as f64 * 0.1,
                y,
                t: k as f64,
            })
            .collect()
    }

    #[test]
    fn far_apart_entities_are_separate_groups_and_close_ones_join() {
        let mut samples = line(0, 0.0, 0.0, 20);
        samples.extend(line(1, 0.0, 2.0, 20)); // 2 m from entity 0
        samples.extend(line(2, 0.0, 50.0, 20)); // far away
        samples.extend(line(3, 0.0, 54.0, 20)); // 4 m from entity 2
        let g = groups(4, &samples, &[], 3.0, 1.0);
        assert_eq!(g, vec![0, 0, 2, 3]);
    }

    #[test]
    fn events_join_and_being_in_one_place_at_other_times_does_not() {
        // Entity 1 passes where entity 0 was, but 10 s later.
        let mut samples = line(0, 0.0, 0.0, 5);
        samples.extend((0..5).map(|k| Sample {
            entity: 1,
            x: k as f64 * 0.1,
            y: 0.0,
            t: 10.0 + k as f64,
        }));
        samples.extend(line(2, 0.0, 80.0, 5));
        assert_eq!(groups(3, &samples, &[], 3.0, 1.0), vec![0, 1, 2]);
        // Entity 2 sees entity 0.
        let link = EventLink {
            a: 2,
            b: 0,
            t: 1.0,
            importance: 1.0,
        };
        assert_eq!(groups(3, &samples, &[link], 3.0, 1.0), vec![0, 1, 0]);
    }

    #[test]
    fn grid_search_equals_all_pairs() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(3);
        // (entities, samples, arena side m, time span s, grid step of the coordinates
        // (0: none; 0.5 puts samples on cell and bin edges)).
        let settings = [
            (12usize, 300usize, 30.0, 20.0, 0.0),
            (80, 400, 120.0, 40.0, 0.0),
            (40, 600, 12.0, 6.0, 0.5),
            (60, 500, 60.0, 30.0, 0.5),
        ];
        let mut split = 0;
        for (n, count, side, span, step) in settings {
            let snap = |v: f64| {
                if step > 0.0 {
                    (v / step).round() * step
                } else {
                    v
                }
            };
            for _ in 0..10 {
                let samples: Vec<Sample> = (0..count)
                    .map(|_| Sample {
                        entity: (rng.next_f64() * n as f64) as u32,
                        x: snap(rng.next_f64() * side - side / 2.0),
                        y: snap(rng.next_f64() * side - side / 2.0),
                        t: snap(rng.next_f64() * span),
                    })
                    .collect();
                let mut uf = UnionFind::new(n);
                for a in &samples {
                    for b in &samples {
                        if a.entity != b.entity
                            && (a.t - b.t).abs() <= 1.5
                            && (a.x - b.x).powi(2) + (a.y - b.y).powi(2) <= 2.5 * 2.5
                        {
                            uf.union(a.entity, b.entity);
                        }
                    }
                }
                let want: Vec<u32> = (0..n as u32).map(|e| uf.root(e)).collect();
                assert_eq!(groups(n, &samples, &[], 2.5, 1.5), want);
                let mut roots = want.clone();
                roots.sort_unstable();
                roots.dedup();
                split += usize::from(roots.len() > 1 && roots.len() < n);
            }
        }
        // The cases are not all one group, nor all singletons.
        assert!(split >= 10, "only {split} cases with more than one group");
    }
}
