//! k-way spectral clustering: Ng–Jordan–Weiss embedding, k by eigengap,
//! k-means++ with a fixed seed.
//!
//! 1. Build the affinity of all samples once (no recursion).
//! 2. Take the `k_max + 1` smallest eigenvalues `λ₁ ≤ … ` of `L_sym`
//!    (largest of `D^{-1/2} W D^{-1/2}`), and rank `k ∈ 1..=k_max` by the
//!    gap `λ_{k+1} - λ_k` (largest first, lowest `k` on ties).
//! 3. For each ranked `k > 1`, until `k = 1` comes up: embed sample `i` as
//!    row `i` of the first `k` eigenvectors, scaled to unit length (NJW;
//!    zero rows stay zero), and run k-means++ (seeded
//!    `SplitMix64`) then Lloyd iterations until no assignment
//!    changes (at most [`KMEANS_MAX_ITER`]; ties go to the lowest centre, an
//!    emptied cluster keeps its centre).
//! 4. Accept the first partition that passes the same validity measure as
//!    the recursive mode: every cluster, cut off from the rest, has
//!    `Ncut(C, V∖C) < max_ncut` ([`one_vs_rest_ncuts`]). Otherwise one
//!    cluster. Without this check the eigengap of structureless data (one
//!    blob, one steady drive) still picks some `k > 1`, because the spectrum
//!    of a chain-like graph has no gap and grows with `k`.
//!
//! Clusters that end up empty are not counted in `k`.

use faer::{Mat, MatRef};

use super::affinity::{build_affinity, Affinity, EventLink, Sample};
use super::cluster::{canonical_labels, Clustering};
use super::eigen::{smallest_eigenpairs, EigenMethod};
use super::laplacian::DegreeNormalization;
use super::params::SpectralParams;
use jointplan_schemas::rng::SplitMix64;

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

/// `k` ranked by eigengap `values[k] - values[k-1]`, largest first (lowest
/// `k` on ties), for `k ∈ 1..=k_max` (`values` ascending eigenvalues of
/// `L_sym`); just `[1]` when fewer than two values.
#[must_use]
pub fn eigengap_ranking(values: &[f64], k_max: usize) -> Vec<usize> {
    let top = k_max.min(values.len().saturating_sub(1));
    if top == 0 {
        return vec![1];
    }
    let mut ks: Vec<usize> = (1..=top).collect();
    ks.sort_by(|&a, &b| {
        let ga = values[a] - values[a - 1];
        let gb = values[b] - values[b - 1];
        gb.total_cmp(&ga).then(a.cmp(&b))
    });
    ks
}

/// For each cluster `c` of `labels` (ids `0..=max`), the 2-way normalised
/// cut of `c` against all other samples:
/// `cut(c, V∖c) / assoc(c, V) + cut(c, V∖c) / assoc(V∖c, V)`, 0 for an empty
/// or isolated side.
#[must_use]
pub fn one_vs_rest_ncuts(aff: &Affinity, labels: &[usize]) -> Vec<f64> {
    let k = labels.iter().copied().max().map_or(0, |m| m + 1);
    let (mut cut, mut assoc) = (vec![0.0; k], vec![0.0; k]);
    let mut vol = 0.0;
    for (i, &li) in labels.iter().enumerate().take(aff.n()) {
        aff.for_each_in_row(i, |j, w| {
            assoc[li] += w;
            vol += w;
            if labels.get(j).is_some_and(|&lj| lj != li) {
                cut[li] += w;
            }
        });
    }
    let ratio = |c: f64, a: f64| if a > 0.0 { c / a } else { 0.0 };
    cut.iter()
        .zip(&assoc)
        .map(|(&c, &a)| ratio(c, a) + ratio(c, (vol - a).max(0.0)))
        .collect()
}

/// k-way clustering of `samples` (see the module doc) with `k ≤ k_max` and
/// `k ≤ max_clusters`. `ncut_values` holds [`one_vs_rest_ncuts`] of the
/// result, label by label, or nothing when `k = 1`. An eigensolver failure
/// gives one cluster.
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
    let method = if matches!(aff, Affinity::Sparse(_)) {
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
    let mut raw = vec![0; n];
    if let Ok(pairs) = pairs {
        for k in eigengap_ranking(&pairs.values, k_max) {
            if k <= 1 {
                break;
            }
            let u = njw_embedding(pairs.vectors.as_ref(), k);
            let candidate = kmeans(u.as_ref(), k, p.seed, KMEANS_MAX_ITER);
            if one_vs_rest_ncuts(&aff, &candidate)
                .iter()
                .all(|&v| v < p.max_ncut)
            {
                raw = candidate;
                break;
            }
        }
    }
    let (labels, k) = canonical_labels(samples, &raw);
    let ncut_values = if k > 1 {
        let as_usize: Vec<usize> = labels.iter().map(|&l| l as usize).collect();
        one_vs_rest_ncuts(&aff, &as_usize)
    } else {
        Vec::new()
    };
    Clustering {
        labels,
        k,
        ncut_values,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blobs(centres: &[(f64, f64)], per: usize, seed: u64) -> Vec<Sample> {
        let mut rng = SplitMix64::new(seed);
        let mut out = Vec::new();
        for (b, &(cx, cy)) in centres.iter().enumerate() {
            for i in 0..per {
                out.push(Sample {
                    entity: b as u32,
                    x: cx + rng.next_f64() - 0.5,
                    y: cy + rng.next_f64() - 0.5,
                    t: i as f64,
                });
            }
        }
        out
    }

    #[test]
    fn eigengap_picks_the_largest_gap() {
        assert_eq!(eigengap_k(&[0.0, 0.0, 0.0, 0.9, 1.0], 4), 3);
        assert_eq!(eigengap_k(&[0.0, 0.5, 0.6], 5), 1);
        assert_eq!(eigengap_k(&[0.0], 5), 1);
        assert_eq!(eigengap_k(&[], 5), 1);
        // k_max bounds the choice.
        assert_eq!(eigengap_k(&[0.0, 0.05, 0.2, 0.9], 2), 2);
        assert_eq!(eigengap_ranking(&[0.0, 0.05, 0.2, 0.9], 3), vec![3, 2, 1]);
        assert_eq!(eigengap_ranking(&[0.0], 3), vec![1]);
    }

    #[test]
    fn eigengap_picks_three_on_three_separated_blobs() {
        let s = blobs(&[(0.0, 0.0), (20.0, 0.0), (0.0, 20.0)], 60, 1);
        let c = kway_cluster(&s, &[], &SpectralParams::default(), 8);
        assert_eq!(c.k, 3);
        for b in 0..3 {
            let l = c.labels[b * 60];
            assert!(c.labels[b * 60..(b + 1) * 60].iter().all(|&x| x == l));
        }
        assert_eq!(c.ncut_values.len(), 3);
        assert!(c.ncut_values.iter().all(|&v| v < 1e-6));
        // The same through the entry point and mode switch.
        let p = SpectralParams {
            mode: crate::spectral::SpectralMode::KWay { k_max: 8 },
            ..SpectralParams::default()
        };
        assert_eq!(crate::spectral::cluster(&s, &[], &p), c);
    }

    #[test]
    fn kmeans_is_deterministic_and_separates_points() {
        let pts = Mat::from_fn(
            8,
            2,
            |i, j| if (i < 4) == (j == 0) { 1.0 } else { 0.0 } + i as f64 * 1e-3,
        );
        let a = kmeans(pts.as_ref(), 2, 9, KMEANS_MAX_ITER);
        assert_eq!(a, kmeans(pts.as_ref(), 2, 9, KMEANS_MAX_ITER));
        assert!(a[..4].iter().all(|&l| l == a[0]));
        assert!(a[4..].iter().all(|&l| l == a[4]));
        assert_ne!(a[0], a[4]);
        // Degenerate inputs.
        assert_eq!(
            kmeans(Mat::<f64>::zeros(0, 2).as_ref(), 3, 0, 10),
            Vec::<usize>::new()
        );
        assert_eq!(kmeans(Mat::<f64>::zeros(5, 2).as_ref(), 3, 0, 10).len(), 5);
        assert_eq!(kmeans(pts.as_ref(), 1, 0, 10), vec![0; 8]);
    }

    #[test]
    fn embedding_rows_are_unit_or_zero() {
        let v = Mat::from_fn(3, 3, |i, j| if i == 2 { 0.0 } else { (i + j) as f64 });
        let u = njw_embedding(v.as_ref(), 2);
        assert_eq!(u.ncols(), 2);
        for i in 0..2 {
            assert!(((u[(i, 0)].powi(2) + u[(i, 1)].powi(2)) - 1.0).abs() < 1e-15);
        }
        assert_eq!((u[(2, 0)], u[(2, 1)]), (0.0, 0.0));
    }

    #[test]
    fn kway_on_a_single_blob_is_one_cluster() {
        let s = blobs(&[(0.0, 0.0)], 100, 2);
        let c = kway_cluster(&s, &[], &SpectralParams::default(), 8);
        assert_eq!(c.k, 1);
        assert!(c.ncut_values.is_empty());
    }
}
