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

/// Dense clusters above this many samples get their Fiedler vector by Lanczos
/// iteration ([`super::lanczos`]); smaller ones by a full decomposition, which is as
/// cheap there.
pub const LANCZOS_MIN: usize = 48;

/// When both sides of an accepted split have at least this many samples, their best
/// splits are searched on two threads.
pub const PARALLEL_MIN: usize = 96;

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

/// `Σ a_i b_i` with four accumulators (vectorises; fixed order, so repeatable).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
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
    if let Affinity::Dense(m) = aff {
        // Column by column (W is symmetric), with B as a 0/1 mask: vectorises.
        let n = m.ncols();
        let in_b: Vec<f64> = (0..n).map(|j| f64::from(u8::from(!side(j)))).collect();
        for i in 0..n {
            let col = m.col_as_slice(i);
            let d: f64 = col.iter().sum();
            if side(i) {
                assoc_a += d;
                cut += dot(col, &in_b);
            } else {
                assoc_b += d;
            }
        }
        return ratio(cut, assoc_a) + ratio(cut, assoc_b);
    }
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
    if let Affinity::Dense(m) = aff {
        // Each visited node scans only the nodes not reached yet: in the usual,
        // well connected graph the first few columns reach almost every node,
        // so this costs far less than reading all `n²` weights.
        let mut unvisited: Vec<usize> = (0..n).collect();
        let mut keep = Vec::with_capacity(n);
        let mut next = 0;
        while next < unvisited.len() {
            let root = unvisited[next];
            next += 1;
            comp[root] = count;
            stack.push(root);
            while let Some(i) = stack.pop() {
                let col = m.col_as_slice(i);
                keep.clear();
                for &j in &unvisited[next..] {
                    if col[j] > min_weight {
                        comp[j] = count;
                        stack.push(j);
                    } else {
                        keep.push(j);
                    }
                }
                unvisited.truncate(next);
                unvisited.extend_from_slice(&keep);
            }
            count += 1;
        }
        return (comp, count);
    }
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
    // Dense: +1 outside A, -1 inside, so moving i into A changes the cut by
    // Σ_{j ≠ i} sign_j W_ij, a vectorised dot product.
    let mut sign = if matches!(aff, Affinity::Dense(_)) {
        vec![1.0f64; n]
    } else {
        Vec::new()
    };
    for p in 0..n - 1 {
        let i = order[p];
        match aff {
            Affinity::Dense(m) => {
                let col = m.col_as_slice(i);
                cut += dot(col, &sign) - sign[i] * col[i];
                sign[i] = -1.0;
            }
            Affinity::Sparse(_) => aff.for_each_in_row(i, |j, w| {
                if j != i {
                    if in_a[j] {
                        cut -= w;
                    } else {
                        cut += w;
                    }
                }
            }),
        }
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
    split_with(side, ncut)
}

fn split_with(side: Vec<bool>, ncut: f64) -> Split {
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
    let method = match core_aff {
        Affinity::Sparse(_) => EigenMethod::Partial,
        Affinity::Dense(_) if m > LANCZOS_MIN => EigenMethod::Lanczos,
        Affinity::Dense(_) => EigenMethod::Full,
    };
    let pairs = match smallest_eigenpairs(core_aff, &norm, 2, method, p.seed) {
        Ok(e) => e,
        Err(_)
            if method == EigenMethod::Lanczos
                || (method == EigenMethod::Partial && m <= p.dense_limit) =>
        {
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
    let (core_side, core_ncut) = sweep_split(core_aff, &norm.degrees, &y, min_size)?;
    let Some(core_nodes) = core_nodes else {
        // The core is the whole graph: the sweep's exact Ncut is the split's.
        return Some(split_with(core_side, core_ncut));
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
        let (left, right) = if split.left.len().min(split.right.len()) >= PARALLEL_MIN {
            // Each side's best split depends only on its own samples: find both at
            // once, on two threads. The result is the same as one after the other.
            std::thread::scope(|scope| {
                let right = scope.spawn(|| {
                    let mut buf = Vec::with_capacity(split.right.len());
                    Leaf::new(split.right, samples, events, &p, &mut buf)
                });
                let left = Leaf::new(split.left, samples, events, &p, &mut buf);
                let right = right
                    .join()
                    .unwrap_or_else(|e| std::panic::resume_unwind(e));
                (left, right)
            })
        } else {
            let right = Leaf::new(split.right, samples, events, &p, &mut buf);
            let left = Leaf::new(split.left, samples, events, &p, &mut buf);
            (left, right)
        };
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
mod tests {
    use super::*;
    use jointplan_schemas::rng::SplitMix64;

    pub(super) fn noise(rng: &mut SplitMix64, a: f64) -> f64 {
        (rng.next_f64() - 0.5) * 2.0 * a
    }

    /// Two robots at home bases 30 m apart, driving (5 s) to meet, pushing
    /// side by side for 30 s, driving back and idling at home again.
    /// 1 sample/s, 100 s, 200 samples; entity e's sample at t is `e * 100 + t`.
    pub(super) fn joint_scenario(rng: &mut SplitMix64) -> Vec<Sample> {
        let mut out = Vec::new();
        for e in 0..2u32 {
            let side = if e == 0 { -1.0 } else { 1.0 };
            let home = (side * 15.0, 0.0);
            let meet = (0.0, side * 0.3);
            for i in 0..100 {
                let t = f64::from(i);
                let lerp = |a: (f64, f64), b: (f64, f64), u: f64| {
                    (a.0 + (b.0 - a.0) * u, a.1 + (b.1 - a.1) * u)
                };
                let wander = (home.0 + (t / 5.0).cos(), home.1 + (t / 5.0).sin());
                let (x, y) = match i {
                    0..35 => wander,
                    35..40 => lerp(wander, meet, (t - 34.0) / 6.0),
                    40..70 => (meet.0 + (t - 40.0) * 0.1, meet.1),
                    70..75 => lerp((meet.0 + 3.0, meet.1), wander, (t - 69.0) / 6.0),
                    _ => wander,
                };
                out.push(Sample {
                    entity: e,
                    x: x + noise(rng, 0.05),
                    y: y + noise(rng, 0.05),
                    t,
                });
            }
        }
        out
    }

    fn blob(
        rng: &mut SplitMix64,
        entity: u32,
        cx: f64,
        cy: f64,
        r: f64,
        n: usize,
        t0: f64,
    ) -> Vec<Sample> {
        (0..n)
            .map(|i| Sample {
                entity,
                x: cx + noise(rng, r),
                y: cy + noise(rng, r),
                t: t0 + i as f64 * 0.5,
            })
            .collect()
    }

    fn params() -> SpectralParams {
        SpectralParams::default()
    }

    #[test]
    fn ncut_value_of_a_small_graph() {
        // Two triangles (weight 1) joined by one edge of weight 0.1.
        let mut w = faer::Mat::<f64>::zeros(6, 6);
        let mut link = |a: usize, b: usize, v: f64| {
            w[(a, b)] = v;
            w[(b, a)] = v;
        };
        for (a, b) in [(0, 1), (1, 2), (0, 2), (3, 4), (4, 5), (3, 5)] {
            link(a, b, 1.0);
        }
        link(2, 3, 0.1);
        let aff = Affinity::Dense(w);
        let side = [true, true, true, false, false, false];
        // cut = 0.1, assoc(A) = assoc(B) = 6.1.
        assert!((ncut_value(&aff, &side) - 2.0 * 0.1 / 6.1).abs() < 1e-15);
        assert_eq!(ncut_value(&aff, &[false; 6]), 0.0);
        let (comp, count) = connected_components(&aff, 0.5);
        assert_eq!(count, 2);
        assert_eq!(comp, vec![0, 0, 0, 1, 1, 1]);
        // The sweep over a vector separating the triangles finds that cut.
        let degrees = aff.degrees();
        let y = [-1.0, -0.9, -0.8, 0.8, 0.9, 1.0];
        let (got, value) = sweep_split(&aff, &degrees, &y, 1).unwrap();
        assert_eq!(got, side.to_vec());
        assert!((value - 2.0 * 0.1 / 6.1).abs() < 1e-12);
        // Sizes are enforced; a constant vector gives no candidate.
        assert!(sweep_split(&aff, &degrees, &y, 4).is_none());
        assert!(sweep_split(&aff, &degrees, &[0.5; 6], 1).is_none());
    }

    #[test]
    fn two_blobs_apart_in_space_give_two_clusters() {
        let mut rng = SplitMix64::new(1);
        let mut s = blob(&mut rng, 0, 0.0, 0.0, 0.5, 100, 0.0);
        s.extend(blob(&mut rng, 1, 10.0, 0.0, 0.5, 100, 0.0));
        let c = recursive_ncut(&s, &[], &params());
        assert_eq!(c.k, 2, "{:?}", c.ncut_values);
        assert!(c.labels[..100].iter().all(|&l| l == c.labels[0]));
        assert!(c.labels[100..].iter().all(|&l| l == c.labels[100]));
        assert_ne!(c.labels[0], c.labels[100]);
        assert_eq!(c.ncut_values.len(), 1);
        assert!(c.ncut_values[0] < 1e-6);
    }

    #[test]
    fn one_place_two_phases_far_apart_in_time_split_in_time() {
        let mut rng = SplitMix64::new(2);
        let mut s = blob(&mut rng, 0, 3.0, 4.0, 0.3, 50, 0.0);
        s.extend(blob(&mut rng, 0, 3.0, 4.0, 0.3, 50, 100.0));
        let c = recursive_ncut(&s, &[], &params());
        assert_eq!(c.k, 2, "{:?}", c.ncut_values);
        assert!(c.labels[..50].iter().all(|&l| l == 0));
        assert!(c.labels[50..].iter().all(|&l| l == 1));
    }

    #[test]
    fn a_single_tight_blob_stays_one_cluster() {
        let mut rng = SplitMix64::new(3);
        for (entities, n) in [(1u32, 100usize), (1, 200), (2, 200), (4, 400)] {
            let s: Vec<Sample> = (0..n)
                .map(|i| Sample {
                    entity: i as u32 % entities,
                    x: noise(&mut rng, 0.2),
                    y: noise(&mut rng, 0.2),
                    t: (i as u32 / entities) as f64 * 0.5,
                })
                .collect();
            let c = recursive_ncut(&s, &[], &params());
            assert_eq!(
                c.k, 1,
                "{entities} entities, {n} samples: {:?}",
                c.ncut_values
            );
            assert!(c.labels.iter().all(|&l| l == 0));
            assert!(c.ncut_values.is_empty());
        }
    }

    #[test]
    fn joint_phase_samples_of_both_entities_share_a_cluster() {
        let s = joint_scenario(&mut SplitMix64::new(4));
        let events: Vec<EventLink> = (41..69)
            .map(|t| EventLink {
                a: 0,
                b: 1,
                t: f64::from(t),
                importance: 1.0,
            })
            .collect();
        for ev in [&[][..], &events[..]] {
            let c = recursive_ncut(&s, ev, &params());
            let joint = c.labels[50];
            for t in 42..68 {
                assert_eq!(c.labels[t], joint, "entity 0 at t={t}");
                assert_eq!(c.labels[100 + t], joint, "entity 1 at t={t}");
            }
            // A cluster of its own: neither robot's time at home is in it,
            // and the two homes are apart.
            for t in (0..30).chain(80..100) {
                assert_ne!(c.labels[t], joint);
                assert_ne!(c.labels[100 + t], joint);
            }
            assert_ne!(c.labels[10], c.labels[110]);
            assert!(c.k >= 3 && c.k <= 6, "k = {}", c.k);
        }
    }

    #[test]
    fn ncut_scale() {
        // Pins the two regimes `max_ncut` separates (see its doc).
        let mut rng = SplitMix64::new(5);
        let best = |s: &[Sample]| best_split(s, &[], &params()).map_or(f64::INFINITY, |b| b.ncut);
        let continuous = [
            blob(&mut rng, 0, 0.0, 0.0, 0.2, 100, 0.0),
            blob(&mut rng, 0, 0.0, 0.0, 0.2, 200, 0.0),
            (0..100)
                .map(|i| Sample {
                    entity: 0,
                    x: i as f64 * 0.1 + noise(&mut rng, 0.02),
                    y: noise(&mut rng, 0.02),
                    t: i as f64 * 0.5,
                })
                .collect(),
            (0..200)
                .map(|i| Sample {
                    entity: i % 2,
                    x: noise(&mut rng, 0.5),
                    y: noise(&mut rng, 0.5),
                    t: f64::from(i / 2),
                })
                .collect::<Vec<_>>(),
        ];
        for s in &continuous {
            let v = best(s);
            assert!(v > 0.022 && v < 0.08, "continuous activity cut at {v}");
        }
        let mut gap = blob(&mut rng, 0, 0.0, 0.0, 0.2, 50, 0.0);
        gap.extend(blob(&mut rng, 0, 0.0, 0.0, 0.2, 50, 100.0));
        let move_then_stop: Vec<Sample> = (0..100)
            .map(|i| {
                let x = if i < 50 { f64::from(i) * 0.1 } else { 5.0 };
                Sample {
                    entity: 0,
                    x: x + noise(&mut rng, 0.01),
                    y: noise(&mut rng, 0.01),
                    t: f64::from(i),
                }
            })
            .collect();
        for s in [&gap, &move_then_stop, &joint_scenario(&mut rng)] {
            let v = best(s);
            assert!(v < 0.005, "structure cut at {v}");
        }
    }

    #[test]
    fn caps_and_sizes_are_respected() {
        let mut rng = SplitMix64::new(6);
        let mut s = Vec::new();
        for b in 0..6 {
            s.extend(blob(&mut rng, b, 20.0 * f64::from(b), 0.0, 0.3, 40, 0.0));
        }
        let all = recursive_ncut(&s, &[], &params());
        assert_eq!(all.k, 6);
        let capped = recursive_ncut(
            &s,
            &[],
            &SpectralParams {
                max_clusters: 4,
                ..params()
            },
        );
        assert_eq!(capped.k, 4);
        assert_eq!(capped.ncut_values.len(), 3);
        let big = recursive_ncut(
            &s,
            &[],
            &SpectralParams {
                min_cluster_size: 100,
                ..params()
            },
        );
        let mut sizes = vec![0usize; big.k];
        for &l in &big.labels {
            sizes[l as usize] += 1;
        }
        assert!(sizes.iter().all(|&n| n >= 100), "{sizes:?}");
    }

    #[test]
    fn sparse_path_finds_the_same_structure() {
        // Above `dense_limit`, sparse affinity and partial eigensolver.
        let mut rng = SplitMix64::new(7);
        let mut s = Vec::new();
        for (e, (x, t0)) in [(0.0, 0.0), (8.0, 0.0), (0.0, 200.0)]
            .into_iter()
            .enumerate()
        {
            s.extend(blob(&mut rng, e as u32, x, 0.0, 1.0, 150, t0));
        }
        let p = SpectralParams {
            dense_limit: 100,
            ..params()
        };
        let c = recursive_ncut(&s, &[], &p);
        assert_eq!(c.k, 3, "{:?}", c.ncut_values);
        for b in 0..3 {
            let l = c.labels[b * 150];
            assert!(c.labels[b * 150..(b + 1) * 150].iter().all(|&x| x == l));
        }
    }
}
