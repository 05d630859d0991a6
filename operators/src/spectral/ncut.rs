//! Recursive 2-way normalised cuts (Shi & Malik), the number of clusters
//! chosen by a validity threshold.
//!
//! One step, on the samples of one cluster:
//! 1. **Re-normalise**: rebuild the cluster's affinity from its own samples,
//!    so its time spans `τ ∈ [0, 1]` again and its local scales are
//!    recomputed ([`best_split`] calls [`build_affinity`]).
//! 2. If the graph (edges heavier than [`EDGE_EPS`]) falls apart into
//!    connected components, split between components: Ncut ≈ 0, and the
//!    Fiedler vector of a disconnected graph is not unique. Components are
//!    taken in order of their earliest sample and cut at the most balanced
//!    place that leaves `min_cluster_size` samples on both sides.
//! 3. Otherwise (or if no such component split exists) take the largest
//!    component, compute its Fiedler vector `y = D^{-1/2} v₂` (`v₂` the
//!    second eigenvector of `L_sym`), and sweep the threshold over the sorted
//!    values of `y`, keeping the one of least
//!    `Ncut(A, B) = cut(A, B) / assoc(A, V) + cut(A, B) / assoc(B, V)`
//!    among thresholds that leave `min_cluster_size` samples on both sides
//!    and fall between distinct values of `y` (so equal samples stay
//!    together). Other components join the side closest in mean time.
//!
//! The driver [`recursive_ncut`] splits best-first: among the current
//! clusters it splits the one whose best cut has the lowest Ncut, as long as
//! that Ncut is below `max_ncut` and there are fewer than `max_clusters`
//! clusters. A cluster's best cut depends only on its own samples, so without
//! the cap the result equals depth-first recursion; with it, the weakest cuts
//! are the ones dropped. An eigensolver failure leaves that cluster unsplit.

use super::affinity::{build_affinity, normalized_times, Affinity, EventLink, Sample};
use super::cluster::{canonical_labels, Clustering};
use super::eigen::{smallest_eigenpairs, EigenMethod};
use super::laplacian::DegreeNormalization;
use super::params::SpectralParams;

/// Affinities at or below this count as absent when looking for connected
/// components. Far below a meaningful affinity (1e-8 is `exp(-18.4)`), far
/// above rounding noise, so the Fiedler vector is computed on a graph whose
/// spectral gap the dense solver resolves.
pub const EDGE_EPS: f64 = 1e-8;

/// A 2-way split of a cluster's samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    /// Indices (into the slice that was split) on one side, ascending.
    pub left: Vec<usize>,
    /// Indices on the other side, ascending.
    pub right: Vec<usize>,
    /// Normalised cut of the split, in `[0, 2]`.
    pub ncut: f64,
}

/// `c / a` with `0 / 0 = 0` (an empty-volume side with no cut costs nothing).
fn ratio(cut: f64, assoc: f64) -> f64 {
    if assoc > 0.0 {
        cut / assoc
    } else if cut > 0.0 {
        f64::INFINITY
    } else {
        0.0
    }
}

/// `Ncut(A, B)` of the partition `in_a` / not `in_a` of `aff`'s nodes.
/// `in_a` shorter than `n` counts the missing nodes as outside `A`.
#[must_use]
pub fn ncut_value(aff: &Affinity, in_a: &[bool]) -> f64 {
    let side = |i: usize| in_a.get(i).copied().unwrap_or(false);
    let (mut cut, mut assoc_a, mut assoc_b) = (0.0, 0.0, 0.0);
    for i in 0..aff.n() {
        let a = side(i);
        aff.for_each_in_row(i, |j, w| {
            if a {
                assoc_a += w;
            } else {
                assoc_b += w;
            }
            if a && !side(j) {
                cut += w;
            }
        });
    }
    ratio(cut, assoc_a) + ratio(cut, assoc_b)
}

/// Connected components over edges heavier than `min_weight`: a component
/// id per node (components numbered by their lowest node) and the count.
#[must_use]
pub fn connected_components(aff: &Affinity, min_weight: f64) -> (Vec<usize>, usize) {
    let n = aff.n();
    let mut comp = vec![usize::MAX; n];
    let mut count = 0;
    let mut stack = Vec::new();
    for root in 0..n {
        if comp[root] != usize::MAX {
            continue;
        }
        comp[root] = count;
        stack.push(root);
        while let Some(i) = stack.pop() {
            aff.for_each_in_row(i, |j, w| {
                if w > min_weight && comp[j] == usize::MAX {
                    comp[j] = count;
                    stack.push(j);
                }
            });
        }
        count += 1;
    }
    (comp, count)
}

/// Sweeps a threshold over sorted `y` and returns the side `{i : y_i ≤ θ}`
/// of least Ncut, with at least `min_size` nodes on each side, cutting only
/// between values of `y` that differ by more than `1e-10` of its range.
/// `O(n²)` for dense, `O(nnz)` for sparse affinities.
#[must_use]
pub fn sweep_split(
    aff: &Affinity,
    degrees: &[f64],
    y: &[f64],
    min_size: usize,
) -> Option<(Vec<bool>, f64)> {
    let n = aff.n();
    let min_size = min_size.max(1);
    if y.len() != n || degrees.len() != n || n < 2 * min_size {
        return None;
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&a, &b| y[a].total_cmp(&y[b]).then(a.cmp(&b)));
    let range = y[order[n - 1]] - y[order[0]];
    if !(range.is_finite() && range > 0.0) {
        return None;
    }
    let tie = 1e-10 * range;
    let vol: f64 = degrees.iter().sum();
    let mut in_a = vec![false; n];
    let (mut cut, mut assoc) = (0.0f64, 0.0f64);
    let mut best: Option<(usize, f64)> = None;
    for p in 0..n - 1 {
        let i = order[p];
        aff.for_each_in_row(i, |j, w| {
            if j != i {
                if in_a[j] {
                    cut -= w;
                } else {
                    cut += w;
                }
            }
        });
        in_a[i] = true;
        assoc += degrees[i];
        let size_a = p + 1;
        if size_a < min_size || n - size_a < min_size || y[order[p + 1]] - y[i] <= tie {
            continue;
        }
        let c = cut.max(0.0);
        let value = ratio(c, assoc) + ratio(c, (vol - assoc).max(0.0));
        if best.is_none_or(|(_, b)| value < b) {
            best = Some((p, value));
        }
    }
    let (p, _) = best?;
    let mut side = vec![false; n];
    for &i in &order[..=p] {
        side[i] = true;
    }
    // The incremental cut drifts by rounding; report the exact value.
    let value = ncut_value(aff, &side);
    Some((side, value))
}

fn split_from_side(aff: &Affinity, side: Vec<bool>) -> Split {
    let ncut = ncut_value(aff, &side);
    let (mut left, mut right) = (Vec::new(), Vec::new());
    for (i, &a) in side.iter().enumerate() {
        if a {
            left.push(i);
        } else {
            right.push(i);
        }
    }
    Split { left, right, ncut }
}

/// Best 2-way split of an already built affinity (steps 2–3 of the module
/// doc); `tau` are the nodes' normalised times. `None` if no split leaves
/// `min_cluster_size` on both sides or the eigensolver fails.
#[must_use]
pub fn best_split_of(aff: &Affinity, tau: &[f64], params: &SpectralParams) -> Option<Split> {
    let p = params.sanitized();
    let n = aff.n();
    let min_size = p.min_cluster_size;
    if n < 2 * min_size || tau.len() != n {
        return None;
    }
    let (comp, count) = connected_components(aff, EDGE_EPS);
    // Components as (earliest τ, first node, members).
    let mut comps: Vec<(f64, usize, Vec<usize>)> = Vec::new();
    if count > 1 {
        let mut members: Vec<Vec<usize>> = vec![Vec::new(); count];
        for (i, &c) in comp.iter().enumerate() {
            members[c].push(i);
        }
        comps = members
            .into_iter()
            .map(|m| {
                let t0 = m.iter().map(|&i| tau[i]).fold(f64::INFINITY, f64::min);
                (t0, m[0], m)
            })
            .collect();
        comps.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut best: Option<(usize, usize)> = None;
        let mut size_a = 0;
        for (q, c) in comps.iter().enumerate().take(comps.len() - 1) {
            size_a += c.2.len();
            let size_b = n - size_a;
            if size_a >= min_size && size_b >= min_size {
                let imbalance = size_a.abs_diff(size_b);
                if best.is_none_or(|(_, b)| imbalance < b) {
                    best = Some((q, imbalance));
                }
            }
        }
        if let Some((q, _)) = best {
            let mut side = vec![false; n];
            for c in &comps[..=q] {
                for &i in &c.2 {
                    side[i] = true;
                }
            }
            return Some(split_from_side(aff, side));
        }
    }
    // Spectral split of the largest component (the whole graph if connected).
    let core_pos =
        (0..comps.len()).max_by(|&a, &b| comps[a].2.len().cmp(&comps[b].2.len()).then(b.cmp(&a)));
    let restricted;
    let (core_aff, core_nodes): (&Affinity, Option<&[usize]>) = match core_pos {
        Some(c) => {
            restricted = aff.restrict(&comps[c].2);
            (&restricted, Some(&comps[c].2))
        }
        None => (aff, None),
    };
    let m = core_aff.n();
    if m < 2 * min_size {
        return None;
    }
    let norm = DegreeNormalization::new(core_aff);
    let method = if m > p.full_eigen_limit {
        EigenMethod::Partial
    } else {
        EigenMethod::Full
    };
    let pairs = match smallest_eigenpairs(core_aff, &norm, 2, method, p.seed) {
        Ok(e) => e,
        Err(_) if method == EigenMethod::Partial && m <= p.dense_limit => {
            smallest_eigenpairs(core_aff, &norm, 2, EigenMethod::Full, p.seed).ok()?
        }
        Err(_) => return None,
    };
    if pairs.values.len() < 2 {
        return None;
    }
    let y: Vec<f64> = (0..m)
        .map(|i| norm.inv_sqrt_degrees[i] * pairs.vectors[(i, 1)])
        .collect();
    let (core_side, _) = sweep_split(core_aff, &norm.degrees, &y, min_size)?;
    let Some(core_nodes) = core_nodes else {
        return Some(split_from_side(aff, core_side));
    };
    let mut side = vec![false; n];
    let (mut sum, mut cnt) = ([0.0f64; 2], [0usize; 2]);
    for (k, &i) in core_nodes.iter().enumerate() {
        side[i] = core_side[k];
        let s = usize::from(!core_side[k]);
        sum[s] += tau[i];
        cnt[s] += 1;
    }
    let mean = |s: usize| sum[s] / cnt[s].max(1) as f64;
    for (c, (_, _, members)) in comps.iter().enumerate() {
        if Some(c) == core_pos {
            continue;
        }
        let t = members.iter().map(|&i| tau[i]).sum::<f64>() / members.len() as f64;
        let to_a = (t - mean(0)).abs() <= (t - mean(1)).abs();
        for &i in members {
            side[i] = to_a;
        }
    }
    Some(split_from_side(aff, side))
}

/// Best 2-way split of `samples`, after re-normalising them: their affinity
/// is rebuilt from scratch (time re-normalised to `[0, 1]`, local scales
/// recomputed, events re-binned). The Ncut is *not* compared with
/// `max_ncut` here.
#[must_use]
pub fn best_split(
    samples: &[Sample],
    events: &[EventLink],
    params: &SpectralParams,
) -> Option<Split> {
    let p = params.sanitized();
    if samples.len() < 2 * p.min_cluster_size {
        return None;
    }
    let aff = build_affinity(samples, events, &p);
    best_split_of(&aff, &normalized_times(samples), &p)
}

/// One cluster of the recursion: its samples (indices into the input) and
/// its best split, in the same indices.
struct Leaf {
    nodes: Vec<usize>,
    split: Option<Split>,
}

impl Leaf {
    fn new(
        nodes: Vec<usize>,
        samples: &[Sample],
        events: &[EventLink],
        p: &SpectralParams,
        buf: &mut Vec<Sample>,
    ) -> Self {
        let mut split = None;
        if nodes.len() >= 2 * p.min_cluster_size {
            buf.clear();
            buf.extend(nodes.iter().map(|&i| samples[i]));
            split = best_split(buf, events, p).map(|s| Split {
                left: s.left.iter().map(|&i| nodes[i]).collect(),
                right: s.right.iter().map(|&i| nodes[i]).collect(),
                ncut: s.ncut,
            });
        }
        Self { nodes, split }
    }
}

/// Recursive normalised-cut clustering of `samples` (see the module doc).
/// `ncut_values` lists the accepted splits' Ncut in the order they were made.
#[must_use]
pub fn recursive_ncut(
    samples: &[Sample],
    events: &[EventLink],
    params: &SpectralParams,
) -> Clustering {
    let p = params.sanitized();
    let n = samples.len();
    if n == 0 {
        return Clustering::default();
    }
    let mut buf = Vec::with_capacity(n);
    let mut leaves = vec![Leaf::new((0..n).collect(), samples, events, &p, &mut buf)];
    let mut ncut_values = Vec::new();
    while leaves.len() < p.max_clusters {
        let mut best: Option<(usize, f64)> = None;
        for (li, leaf) in leaves.iter().enumerate() {
            if let Some(s) = &leaf.split {
                if s.ncut < p.max_ncut && best.is_none_or(|(_, b)| s.ncut < b) {
                    best = Some((li, s.ncut));
                }
            }
        }
        let Some((li, value)) = best else { break };
        let Some(split) = leaves.remove(li).split else {
            break;
        };
        ncut_values.push(value);
        let right = Leaf::new(split.right, samples, events, &p, &mut buf);
        let left = Leaf::new(split.left, samples, events, &p, &mut buf);
        leaves.insert(li, right);
        leaves.insert(li, left);
    }
    let mut raw = vec![0usize; n];
    for (li, leaf) in leaves.iter().enumerate() {
        for &i in &leaf.nodes {
            raw[i] = li;
        }
    }
    let (labels, k) = canonical_labels(samples, &raw);
    Clustering {
        labels,
        k,
        ncut_values,
    }
}

#[cfg(test)]
mod explore {
    use super::*;
    use crate::spectral::rng::SplitMix64;

    fn noise(rng: &mut SplitMix64, a: f64) -> f64 {
        (rng.next_f64() - 0.5) * 2.0 * a
    }

    #[test]
    #[ignore]
    fn print_scales() {
        let p = SpectralParams::default();
        let mut rng = SplitMix64::new(1);
        let report = |name: &str, s: Vec<Sample>| {
            let t0 = std::time::Instant::now();
            let b = best_split(&s, &[], &p).map(|s| (s.ncut, s.left.len(), s.right.len()));
            let c = recursive_ncut(&s, &[], &p);
            println!(
                "{name:40} n={:5} best={b:?} k={} ncuts={:?} {:?}",
                s.len(),
                c.k,
                c.ncut_values,
                t0.elapsed()
            );
        };
        for n in [50, 100, 200, 400] {
            let s = (0..n)
                .map(|i| Sample {
                    entity: 0,
                    x: noise(&mut rng, 0.2),
                    y: noise(&mut rng, 0.2),
                    t: i as f64 * 0.5,
                })
                .collect();
            report(&format!("stationary blob {n}"), s);
        }
        for e in [2usize, 4] {
            let s = (0..100 * e)
                .map(|i| Sample {
                    entity: (i % e) as u32,
                    x: noise(&mut rng, 0.5),
                    y: noise(&mut rng, 0.5),
                    t: (i / e) as f64 * 0.5,
                })
                .collect();
            report(&format!("{e} entities in one blob"), s);
        }
        for n in [100, 200] {
            let s = (0..n)
                .map(|i| Sample {
                    entity: 0,
                    x: i as f64 * 0.1 + noise(&mut rng, 0.02),
                    y: noise(&mut rng, 0.02),
                    t: i as f64 * 0.5,
                })
                .collect();
            report(&format!("straight line {n}"), s);
        }
        let s = (0..100)
            .map(|i| {
                let t = if i < 50 { i as f64 } else { 100.0 + i as f64 };
                Sample {
                    entity: 0,
                    x: noise(&mut rng, 0.2),
                    y: noise(&mut rng, 0.2),
                    t,
                }
            })
            .collect();
        report("time gap (2 phases same place)", s);
        let s = (0..100)
            .map(|i| {
                let x = if i < 50 { 0.0 } else { 5.0 };
                Sample {
                    entity: 0,
                    x: x + noise(&mut rng, 0.2),
                    y: noise(&mut rng, 0.2),
                    t: i as f64,
                }
            })
            .collect();
        report("jump in place, continuous time", s);
        let s = (0..100)
            .map(|i| {
                let x = if i < 50 { i as f64 * 0.1 } else { 5.0 };
                Sample {
                    entity: 0,
                    x: x + noise(&mut rng, 0.01),
                    y: noise(&mut rng, 0.01),
                    t: i as f64,
                }
            })
            .collect();
        report("move then stop", s);
        let s = (0..200)
            .map(|i| {
                let e = i % 2;
                Sample {
                    entity: e as u32,
                    x: 10.0 * e as f64 + noise(&mut rng, 0.3),
                    y: noise(&mut rng, 0.3),
                    t: (i / 2) as f64,
                }
            })
            .collect();
        report("two blobs apart", s);
        for n in [1000usize, 2000] {
            let e = 10;
            let s = (0..n)
                .map(|i| Sample {
                    entity: (i % e) as u32,
                    x: (i % e) as f64 * 3.0 + noise(&mut rng, 1.0) + (i / e) as f64 * 0.05,
                    y: noise(&mut rng, 1.0),
                    t: (i / e) as f64,
                })
                .collect();
            report(&format!("{e} entities walking {n}"), s);
        }
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::spectral::rng::SplitMix64;
    use std::time::Instant;

    #[test]
    #[ignore]
    fn time_pieces() {
        let p = SpectralParams::default();
        let mut rng = SplitMix64::new(1);
        for n in [300usize, 1000, 2000] {
            let e = 10;
            let s: Vec<Sample> = (0..n)
                .map(|i| Sample {
                    entity: (i % e) as u32,
                    x: (i % e) as f64 * 3.0 + rng.next_f64() + (i / e) as f64 * 0.05,
                    y: rng.next_f64(),
                    t: (i / e) as f64,
                })
                .collect();
            let t0 = Instant::now();
            let aff = build_affinity(&s, &[], &p);
            let t1 = Instant::now();
            let norm = DegreeNormalization::new(&aff);
            let full = if n <= 1500 {
                Some(smallest_eigenpairs(&aff, &norm, 2, EigenMethod::Full, 0).unwrap())
            } else {
                None
            };
            let t2 = Instant::now();
            let part = smallest_eigenpairs(&aff, &norm, 2, EigenMethod::Partial, 0).unwrap();
            let t3 = Instant::now();
            let y: Vec<f64> = (0..n)
                .map(|i| norm.inv_sqrt_degrees[i] * part.vectors[(i, 1)])
                .collect();
            let sw = sweep_split(&aff, &norm.degrees, &y, 10);
            let t4 = Instant::now();
            let k9 = smallest_eigenpairs(&aff, &norm, 9, EigenMethod::Partial, 0).unwrap();
            let t5 = Instant::now();
            println!("n={n} affinity {:?} full {:?} partial {:?} sweep {:?} partial9 {:?}  λ={:?} vs {:?} ncut={:?}", t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, full.map(|f| f.values), part.values, sw.map(|s| s.1));
            let _ = k9;
        }
    }
}
