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
    /// made. k-way mode: for each label, the Ncut of that cluster against the
    /// rest (empty if `k = 1`).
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
    let mut map: foldhash::HashMap<usize, u32> = foldhash::HashMap::default();
    let mut labels = vec![0u32; n];
    for &i in &order {
        let next = map.len() as u32;
        labels[i] = *map.entry(raw[i]).or_insert(next);
    }
    (labels, map.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use jointplan_schemas::rng::SplitMix64;
    use proptest::prelude::*;

    fn random_samples(seed: u64, n: usize) -> Vec<Sample> {
        let mut rng = SplitMix64::new(seed);
        (0..n)
            .map(|i| Sample {
                entity: (i % 3) as u32,
                x: rng.next_f64() * 10.0,
                y: rng.next_f64() * 10.0,
                t: (i / 3) as f64,
            })
            .collect()
    }

    #[test]
    fn degenerate_inputs() {
        for p in [
            SpectralParams::default(),
            SpectralParams {
                mode: SpectralMode::KWay { k_max: 5 },
                ..SpectralParams::default()
            },
        ] {
            let empty = cluster(&[], &[], &p);
            assert_eq!((empty.k, empty.labels.len()), (0, 0));
            let one = cluster(
                &[Sample {
                    entity: 0,
                    x: 1.0,
                    y: 2.0,
                    t: 3.0,
                }],
                &[],
                &p,
            );
            assert_eq!((one.k, one.labels.clone()), (1, vec![0]));
            let same = vec![
                Sample {
                    entity: 0,
                    x: 1.0,
                    y: 2.0,
                    t: 3.0
                };
                50
            ];
            let c = cluster(
                &same,
                &[EventLink {
                    a: 0,
                    b: 0,
                    t: 3.0,
                    importance: 1.0,
                }],
                &p,
            );
            assert_eq!(c.k, 1);
            assert!(c.labels.iter().all(|&l| l == 0));
            // Duplicates of two distinct points, at one instant.
            let mut two = vec![
                Sample {
                    entity: 0,
                    x: 0.0,
                    y: 0.0,
                    t: 0.0
                };
                30
            ];
            two.extend(vec![
                Sample {
                    entity: 1,
                    x: 50.0,
                    y: 0.0,
                    t: 0.0
                };
                30
            ]);
            let c = cluster(&two, &[], &p);
            assert!(c.labels.iter().all(|&l| (l as usize) < c.k));
            assert!(c.labels[..30].iter().all(|&l| l == c.labels[0]));
            assert!(c.labels[30..].iter().all(|&l| l == c.labels[30]));
        }
    }

    #[test]
    fn deterministic_and_canonically_labelled() {
        let mut s = random_samples(3, 240);
        // Put an obvious temporal gap in, so there are several clusters.
        for x in &mut s[120..] {
            x.t += 500.0;
        }
        let p = SpectralParams::default();
        let a = cluster(&s, &[], &p);
        let b = cluster(&s, &[], &p);
        assert_eq!(a, b);
        assert!(a.k >= 2);
        // Label 0 holds the earliest sample; labels appear in time order.
        let mut seen = Vec::new();
        let mut order: Vec<usize> = (0..s.len()).collect();
        order.sort_by(|&i, &j| s[i].t.total_cmp(&s[j].t).then(i.cmp(&j)));
        for i in order {
            if !seen.contains(&a.labels[i]) {
                assert_eq!(a.labels[i] as usize, seen.len());
                seen.push(a.labels[i]);
            }
        }
        assert_eq!(seen.len(), a.k);
    }

    #[test]
    fn invalid_params_are_sanitised() {
        let p = SpectralParams {
            sigma_t: -1.0,
            n_s: 0,
            min_cluster_size: 0,
            max_clusters: 0,
            knn: 0,
            max_ncut: f64::NAN,
            ..SpectralParams::default()
        };
        let c = cluster(&random_samples(1, 60), &[], &p);
        assert!(c.k >= 1);
    }

    fn arb_sample() -> impl Strategy<Value = Sample> {
        (0u32..4, -5.0f64..5.0, -5.0f64..5.0, 0.0f64..100.0).prop_map(|(entity, x, y, t)| Sample {
            entity,
            x,
            y,
            t,
        })
    }

    fn arb_event() -> impl Strategy<Value = EventLink> {
        (0u32..4, 0u32..4, 0.0f64..100.0, 0.0f64..3.0).prop_map(|(a, b, t, importance)| EventLink {
            a,
            b,
            t,
            importance,
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn cluster_never_panics_and_labels_are_in_range(
            mut samples in prop::collection::vec(arb_sample(), 0..60),
            dup in 0usize..20,
            events in prop::collection::vec(arb_event(), 0..10),
            kway in any::<bool>(),
            min_cluster_size in 1usize..12,
            sparse in any::<bool>(),
        ) {
            // Duplicates on purpose.
            if let Some(&first) = samples.first() {
                samples.extend(std::iter::repeat_n(first, dup));
            }
            let p = SpectralParams {
                mode: if kway { SpectralMode::KWay { k_max: 6 } } else { SpectralMode::Recursive },
                min_cluster_size,
                dense_limit: if sparse { 0 } else { 1500 },
                ..SpectralParams::default()
            };
            let c = cluster(&samples, &events, &p);
            prop_assert_eq!(c.labels.len(), samples.len());
            prop_assert!(c.labels.iter().all(|&l| (l as usize) < c.k));
            prop_assert_eq!(c.k == 0, samples.is_empty());
            prop_assert!(c.ncut_values.iter().all(|v| v.is_finite() && *v >= 0.0));
            prop_assert_eq!(&c, &cluster(&samples, &events, &p));
        }
    }
}
