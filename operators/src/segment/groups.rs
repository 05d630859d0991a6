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
//! O(samples) for fleets spread over an arena.

use foldhash::{HashMap, HashMapExt};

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
        let key = |s: &Sample| {
            (
                (s.t / dt).floor() as i64,
                (s.x / radius_m).floor() as i64,
                (s.y / radius_m).floor() as i64,
            )
        };
        let mut grid: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
        for (i, s) in samples.iter().enumerate() {
            if s.x.is_finite() && s.y.is_finite() && s.t.is_finite() {
                grid.entry(key(s)).or_default().push(i as u32);
            }
        }
        for (&(bt, bx, by), members) in &grid {
            for dtb in -1..=1 {
                for dx in -1..=1 {
                    for dy in -1..=1 {
                        let Some(others) = grid.get(&(bt + dtb, bx + dx, by + dy)) else {
                            continue;
                        };
                        for &i in members {
                            let a = &samples[i as usize];
                            for &j in others {
                                let b = &samples[j as usize];
                                if a.entity == b.entity
                                    || (a.entity as usize) >= n
                                    || (b.entity as usize) >= n
                                {
                                    continue;
                                }
                                if (a.t - b.t).abs() <= dt
                                    && (a.x - b.x).powi(2) + (a.y - b.y).powi(2) <= r2
                                {
                                    uf.union(a.entity, b.entity);
                                }
                            }
                        }
                    }
                }
            }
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
        for _ in 0..20 {
            let n = 12usize;
            let samples: Vec<Sample> = (0..300)
                .map(|_| Sample {
                    entity: (rng.next_f64() * n as f64) as u32,
                    x: rng.next_f64() * 30.0 - 15.0,
                    y: rng.next_f64() * 30.0 - 15.0,
                    t: rng.next_f64() * 20.0,
                })
                .collect();
            let mut uf = UnionFind::new(n);
            for a in &samples {
                for b in &samples {
                    if a.entity != b.entity
                        && (a.t - b.t).abs() <= 1.5
                        && (a.x - b.x).hypot(a.y - b.y) <= 2.5
                    {
                        uf.union(a.entity, b.entity);
                    }
                }
            }
            let want: Vec<u32> = (0..n as u32).map(|e| uf.root(e)).collect();
            assert_eq!(groups(n, &samples, &[], 2.5, 1.5), want);
        }
    }
}
