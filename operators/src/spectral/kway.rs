//! k-way spectral clustering: Ng–Jordan–Weiss embedding, k by eigengap,
//! k-means++ with a fixed seed.
//!
//! 1. Build the affinity of all samples once (no recursion).
//! 2. Take the `k_max + 1` smallest eigenvalues `λ₁ ≤ … ` of `L_sym`
//!    (largest of `D^{-1/2} W D^{-1/2}`), and choose the `k ∈ 1..=k_max`
//!    with the largest gap `λ_{k+1} - λ_k` (lowest `k` on ties).
//! 3. Embed sample `i` as row `i` of the first `k` eigenvectors, scaled to
//!    unit length (NJW; zero rows stay zero).
//! 4. k-means++ seeding from [`SplitMix64`](super::rng) with the configured
//!    seed, then Lloyd iterations until no assignment changes (at most
//!    [`KMEANS_MAX_ITER`]). Ties go to the lowest centre; an emptied cluster
//!    keeps its centre. Clusters that end up empty are not counted in `k`.

use faer::{Mat, MatRef};

use super::affinity::{build_affinity, Affinity, EventLink, Sample};
use super::cluster::{canonical_labels, Clustering};
use super::eigen::{smallest_eigenpairs, EigenMethod};
use super::laplacian::DegreeNormalization;
use super::params::SpectralParams;
use super::rng::SplitMix64;

/// Upper bound on Lloyd iterations.
pub const KMEANS_MAX_ITER: usize = 100;

/// The `k ∈ 1..=k_max` maximising `values[k] - values[k-1]` (`values` the
/// ascending eigenvalues of `L_sym`); 1 when fewer than two values.
#[must_use]
pub fn eigengap_k(values: &[f64], k_max: usize) -> usize {
    let mut best = (1, f64::NEG_INFINITY);
    for k in 1..=k_max.min(values.len().saturating_sub(1)) {
        let gap = values[k] - values[k - 1];
        if gap > best.1 {
            best = (k, gap);
        }
    }
    best.0
}

/// Rows of the first `k` columns of `vectors`, each scaled to unit length.
#[must_use]
pub fn njw_embedding(vectors: MatRef<'_, f64>, k: usize) -> Mat<f64> {
    let k = k.min(vectors.ncols());
    let mut u = vectors.subcols(0, k).to_owned();
    for i in 0..u.nrows() {
        let norm = (0..k).map(|j| u[(i, j)] * u[(i, j)]).sum::<f64>().sqrt();
        if norm > 0.0 {
            for j in 0..k {
                u[(i, j)] /= norm;
            }
        }
    }
    u
}

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// k-means++ then Lloyd on the rows of `points`; a cluster index in `0..k`
/// per row (all 0 when `k ≤ 1`). Deterministic for a given `seed`.
#[must_use]
pub fn kmeans(points: MatRef<'_, f64>, k: usize, seed: u64, max_iter: usize) -> Vec<usize> {
    let (n, d) = (points.nrows(), points.ncols());
    let k = k.min(n);
    if k <= 1 || d == 0 {
        return vec![0; n];
    }
    let clean = |v: f64| if v.is_finite() { v } else { 0.0 };
    // Row-major copy, so each point is a contiguous slice.
    let data: Vec<f64> = (0..n)
        .flat_map(|i| (0..d).map(move |j| clean(points[(i, j)])))
        .collect();
    let row = |i: usize| &data[i * d..(i + 1) * d];
    let mut rng = SplitMix64::new(seed);
    let mut centres: Vec<f64> = Vec::with_capacity(k * d);
    centres.extend_from_slice(row(rng.next_below(n)));
    let mut nearest: Vec<f64> = (0..n).map(|i| sq_dist(row(i), &centres[..d])).collect();
    for _ in 1..k {
        let total: f64 = nearest.iter().sum();
        let pick = if total > 0.0 && total.is_finite() {
            let r = rng.next_f64() * total;
            let mut acc = 0.0;
            let mut chosen = None;
            for (i, &w) in nearest.iter().enumerate() {
                acc += w;
                if acc > r && w > 0.0 {
                    chosen = Some(i);
                    break;
                }
            }
            // Rounding can leave r just above the running sum: take the
            // last point with positive weight.
            chosen
                .or_else(|| nearest.iter().rposition(|&w| w > 0.0))
                .unwrap_or(0)
        } else {
            0
        };
        let start = centres.len();
        centres.extend_from_slice(row(pick));
        for (i, best) in nearest.iter_mut().enumerate() {
            *best = best.min(sq_dist(row(i), &centres[start..start + d]));
        }
    }
    let mut labels = vec![usize::MAX; n];
    let mut sums = vec![0.0; k * d];
    let mut counts = vec![0usize; k];
    for _ in 0..max_iter.max(1) {
        let mut changed = false;
        for (i, label) in labels.iter_mut().enumerate() {
            let mut best = (0, f64::INFINITY);
            for c in 0..k {
                let dist = sq_dist(row(i), &centres[c * d..(c + 1) * d]);
                if dist < best.1 {
                    best = (c, dist);
                }
            }
            if *label != best.0 {
                *label = best.0;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        sums.iter_mut().for_each(|s| *s = 0.0);
        counts.iter_mut().for_each(|c| *c = 0);
        for (i, &c) in labels.iter().enumerate() {
            counts[c] += 1;
            for (s, &x) in sums[c * d..(c + 1) * d].iter_mut().zip(row(i)) {
                *s += x;
            }
        }
        for c in 0..k {
            if counts[c] > 0 {
                for j in 0..d {
                    centres[c * d + j] = sums[c * d + j] / counts[c] as f64;
                }
            }
        }
    }
    labels
        .iter()
        .map(|&l| if l == usize::MAX { 0 } else { l })
        .collect()
}

/// k-way normalised cut `Σ_c cut(c, V∖c) / assoc(c, V)` of `labels`.
#[must_use]
pub fn kway_ncut(aff: &Affinity, labels: &[usize]) -> f64 {
    let k = labels.iter().copied().max().map_or(0, |m| m + 1);
    let (mut cut, mut assoc) = (vec![0.0; k], vec![0.0; k]);
    for (i, &li) in labels.iter().enumerate().take(aff.n()) {
        aff.for_each_in_row(i, |j, w| {
            assoc[li] += w;
            if labels.get(j).is_some_and(|&lj| lj != li) {
                cut[li] += w;
            }
        });
    }
    cut.iter()
        .zip(&assoc)
        .map(|(&c, &a)| if a > 0.0 { c / a } else { 0.0 })
        .sum()
}

/// k-way clustering of `samples` (see the module doc) with `k ≤ k_max` and
/// `k ≤ max_clusters`. `ncut_values` holds the k-way Ncut of the result,
/// or nothing when `k = 1`. An eigensolver failure gives one cluster.
#[must_use]
pub fn kway_cluster(
    samples: &[Sample],
    events: &[EventLink],
    params: &SpectralParams,
    k_max: usize,
) -> Clustering {
    let p = params.sanitized();
    let n = samples.len();
    if n == 0 {
        return Clustering::default();
    }
    let k_max = k_max.max(1).min(p.max_clusters).min(n);
    let aff = build_affinity(samples, events, &p);
    let norm = DegreeNormalization::new(&aff);
    let wanted = (k_max + 1).min(n);
    let method = if n > p.full_eigen_limit {
        EigenMethod::Partial
    } else {
        EigenMethod::Full
    };
    let pairs = smallest_eigenpairs(&aff, &norm, wanted, method, p.seed).or_else(|e| {
        if method == EigenMethod::Partial && n <= p.dense_limit {
            smallest_eigenpairs(&aff, &norm, wanted, EigenMethod::Full, p.seed)
        } else {
            Err(e)
        }
    });
    let raw = match pairs {
        Ok(pairs) => {
            let k = eigengap_k(&pairs.values, k_max);
            let u = njw_embedding(pairs.vectors.as_ref(), k);
            kmeans(u.as_ref(), k, p.seed, KMEANS_MAX_ITER)
        }
        Err(_) => vec![0; n],
    };
    let (labels, k) = canonical_labels(samples, &raw);
    let ncut_values = if k > 1 {
        let as_usize: Vec<usize> = labels.iter().map(|&l| l as usize).collect();
        vec![kway_ncut(&aff, &as_usize)]
    } else {
        Vec::new()
    };
    Clustering {
        labels,
        k,
        ncut_values,
    }
}
