//! The entry point: cluster samples into group segments.

use serde::{Deserialize, Serialize};

use super::affinity::{EventLink, Sample};
use super::kway::kway_cluster;
use super::ncut::recursive_ncut;
use super::params::{SpectralMode, SpectralParams};

/// Result of [`cluster`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Clustering {
    /// One label per input sample, in `0..k`. Labels are numbered in order of
    /// each cluster's earliest sample (by time, then input position): label 0
    /// holds the earliest sample, label 1 the earliest sample not in cluster
    /// 0, and so on. Deterministic.
    pub labels: Vec<u32>,
    /// Number of clusters (0 only for empty input).
    pub k: usize,
    /// Recursive mode: Ncut of each accepted split, in the order they were
    /// made. k-way mode: the k-way Ncut of the partition (empty if `k = 1`).
    pub ncut_values: Vec<f64>,
}

/// Clusters `samples` (with `events` adding affinity between the entities
/// they link) by normalised spectral clustering, choosing the number of
/// clusters itself: by the Ncut validity threshold in
/// [`SpectralMode::Recursive`], by the eigengap in [`SpectralMode::KWay`].
///
/// Infallible and panic-free by design: invalid parameters fall back to their
/// defaults field by field ([`SpectralParams::sanitized`]; use
/// [`SpectralParams::validate`] to reject them instead), non-finite
/// coordinates and times are sanitised, and a cluster whose eigensolve fails
/// is left unsplit. Empty input gives `k = 0`; one sample, `k = 1`.
/// Deterministic: the same input and parameters give the same labels.
#[must_use]
pub fn cluster(samples: &[Sample], events: &[EventLink], params: &SpectralParams) -> Clustering {
    match params.mode {
        SpectralMode::Recursive => recursive_ncut(samples, events, params),
        SpectralMode::KWay { k_max } => kway_cluster(samples, events, params, k_max),
    }
}

/// Renumbers `raw` cluster ids so clusters appear in order of their earliest
/// sample (time, then index); returns the labels and their count.
pub(crate) fn canonical_labels(samples: &[Sample], raw: &[usize]) -> (Vec<u32>, usize) {
    let n = raw.len().min(samples.len());
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&a, &b| samples[a].t.total_cmp(&samples[b].t).then(a.cmp(&b)));
    let mut map: std::collections::HashMap<usize, u32> = std::collections::HashMap::new();
    let mut labels = vec![0u32; n];
    for &i in &order {
        let next = map.len() as u32;
        labels[i] = *map.entry(raw[i]).or_insert(next);
    }
    (labels, map.len())
}
