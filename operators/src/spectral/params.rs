//! Parameters of spectral clustering, loadable from config with serde.
//!
//! Every field is named after the quantity in the method description. The
//! sources confirm `N_S = 8` and `σ_T = 0.1` (and that σ_S and σ_T exist);
//! every other value is reconstructed, and documented as such, so it can be
//! swapped without touching code.

use serde::{Deserialize, Serialize};

use super::error::{Result, SpectralError};

/// How the number of clusters is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum SpectralMode {
    /// Recursive 2-way normalised cuts (Shi & Malik): each cluster is
    /// re-normalised and split while its best cut is below
    /// [`SpectralParams::max_ncut`]. Reconstructed; the default.
    #[default]
    Recursive,
    /// k-way Ng–Jordan–Weiss embedding with k chosen by the largest eigengap
    /// among `1..=k_max`, then k-means++ (fixed seed) and Lloyd iterations.
    KWay {
        /// Largest number of clusters the eigengap may choose.
        k_max: usize,
    },
}

/// Parameters of [`cluster`](super::cluster).
///
/// `Default` gives the values below; with `#[serde(default)]` a config only
/// needs the fields it changes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SpectralParams {
    /// `N_S`: the local spatial scale σ_i of a sample is its distance to its
    /// `n_s`-th nearest neighbour in space. **Confirmed**: 8.
    pub n_s: usize,
    /// `σ_T`: temporal scale, in units of the normalised time τ ∈ [0, 1] of
    /// the cluster being split, so 0.1 is a tenth of its span.
    /// **Confirmed**: 0.1 (the [0, 1] normalisation is reconstructed).
    pub sigma_t: f64,
    /// `σ_S`: one global spatial scale in metres, so `σ_i σ_j = σ_S²`.
    /// `None` (the default) uses the self-tuning local scales instead.
    /// The parameter is confirmed; its default is reconstructed.
    pub sigma_s: Option<f64>,
    /// Floor of the local scales in metres, so coinciding samples (σ_i = 0)
    /// do not divide by zero. Reconstructed: 1e-6 m, far below odometry noise.
    pub min_sigma_s: f64,
    /// Validity threshold: a 2-way split is accepted only if its normalised
    /// cut is below this value (Ncut ∈ [0, 2]). Reconstructed: 0.02.
    ///
    /// Why 0.02: with `N_T = 100` samples per entity, cutting *continuous*
    /// activity in two is never cheap, because neighbouring samples on both
    /// sides of the cut stay similar: the best cut of a stationary blob, of a
    /// steady straight drive, or of several entities milling in one place
    /// costs Ncut ≈ 0.025–0.065. Real structure is at least an order of
    /// magnitude cheaper: a pause between phases, a change of place or
    /// speed, robots meeting or parting give Ncut ≈ 1e-7–1e-2. 0.02 sits
    /// below the first regime with some margin (see the `ncut_scale` test in
    /// `ncut.rs`, which pins these numbers).
    pub max_ncut: f64,
    /// Neither side of an accepted split may have fewer samples. Reconstructed:
    /// 10, i.e. `N_S + 2`, so each part still has a full `N_S` neighbourhood
    /// when its local scales are recomputed, and a tenth of one entity's
    /// `N_T = 100` samples.
    pub min_cluster_size: usize,
    /// Upper bound on the number of clusters. In recursive mode the best
    /// (lowest Ncut) splits are taken first, so the cap drops the weakest
    /// ones. Reconstructed: 32, well above the handful of group actions per
    /// demonstration.
    pub max_clusters: usize,
    /// Recursive normalised cuts or k-way embedding. Reconstructed:
    /// [`SpectralMode::Recursive`].
    pub mode: SpectralMode,
    /// Up to this many samples the affinity is a dense matrix and its
    /// eigenpairs come from a full dense eigendecomposition (`O(n³)`, about
    /// 0.3 s at n = 1000); above it the affinity is sparse (temporal band of
    /// `3 σ_T` intersected with the `knn` strongest neighbours) and faer's
    /// matrix-free partial eigensolver is used. Reconstructed: 1500 (a dense
    /// 1500² matrix is 18 MB).
    pub dense_limit: usize,
    /// Neighbours kept per sample in the sparse affinity (before
    /// symmetrisation). Reconstructed: 16 = `2 N_S`, so every sample's
    /// scale-defining neighbourhood is in the graph.
    pub knn: usize,
    /// Seed of k-means++ and of the partial eigensolver's start vector; the
    /// same seed gives the same labels.
    pub seed: u64,
}

impl Default for SpectralParams {
    fn default() -> Self {
        Self {
            n_s: 8,
            sigma_t: 0.1,
            sigma_s: None,
            min_sigma_s: 1e-6,
            max_ncut: 0.02,
            min_cluster_size: 10,
            max_clusters: 32,
            mode: SpectralMode::Recursive,
            dense_limit: 1500,
            knn: 16,
            seed: 0x6A6F_696E_7470_6C61,
        }
    }
}

fn positive_finite(name: &'static str, value: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(SpectralError::InvalidParameter {
            name,
            value,
            reason: "must be finite and > 0",
        })
    }
}

fn at_least_one(name: &'static str, value: usize) -> Result<()> {
    if value >= 1 {
        Ok(())
    } else {
        Err(SpectralError::InvalidParameter {
            name,
            value: value as f64,
            reason: "must be >= 1",
        })
    }
}

impl SpectralParams {
    /// Checks every field; use it when loading a config to reject bad values
    /// instead of silently falling back to defaults as
    /// [`sanitized`](Self::sanitized) does.
    ///
    /// # Errors
    /// [`SpectralError::InvalidParameter`] naming the first bad field.
    pub fn validate(&self) -> Result<()> {
        at_least_one("n_s", self.n_s)?;
        positive_finite("sigma_t", self.sigma_t)?;
        if let Some(s) = self.sigma_s {
            positive_finite("sigma_s", s)?;
        }
        positive_finite("min_sigma_s", self.min_sigma_s)?;
        if !(self.max_ncut.is_finite() && self.max_ncut >= 0.0) {
            return Err(SpectralError::InvalidParameter {
                name: "max_ncut",
                value: self.max_ncut,
                reason: "must be finite and >= 0",
            });
        }
        at_least_one("min_cluster_size", self.min_cluster_size)?;
        at_least_one("max_clusters", self.max_clusters)?;
        if let SpectralMode::KWay { k_max } = self.mode {
            at_least_one("k_max", k_max)?;
        }
        at_least_one("knn", self.knn)?;
        Ok(())
    }

    /// A copy with every invalid field (see [`validate`](Self::validate))
    /// replaced by its default, so the kernels never see a zero scale or a
    /// NaN threshold. [`cluster`](super::cluster) calls this.
    #[must_use]
    pub fn sanitized(&self) -> Self {
        let d = Self::default();
        let pos = |v: f64, dv: f64| if v.is_finite() && v > 0.0 { v } else { dv };
        let one = |v: usize, dv: usize| if v >= 1 { v } else { dv };
        Self {
            n_s: one(self.n_s, d.n_s),
            sigma_t: pos(self.sigma_t, d.sigma_t),
            sigma_s: self.sigma_s.filter(|s| s.is_finite() && *s > 0.0),
            min_sigma_s: pos(self.min_sigma_s, d.min_sigma_s),
            max_ncut: if self.max_ncut.is_finite() && self.max_ncut >= 0.0 {
                self.max_ncut
            } else {
                d.max_ncut
            },
            min_cluster_size: one(self.min_cluster_size, d.min_cluster_size),
            max_clusters: one(self.max_clusters, d.max_clusters),
            mode: match self.mode {
                SpectralMode::KWay { k_max } => SpectralMode::KWay {
                    k_max: k_max.max(1),
                },
                SpectralMode::Recursive => SpectralMode::Recursive,
            },
            dense_limit: self.dense_limit,
            knn: one(self.knn, d.knn),
            seed: self.seed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_confirmed_values_hold() {
        let p = SpectralParams::default();
        assert!(p.validate().is_ok());
        assert_eq!(p.n_s, 8);
        assert_eq!(p.sigma_t, 0.1);
        assert_eq!(p.sanitized(), p);
    }

    #[test]
    fn invalid_fields_are_reported_and_sanitised() {
        let p = SpectralParams {
            sigma_t: 0.0,
            max_ncut: f64::NAN,
            sigma_s: Some(-1.0),
            ..SpectralParams::default()
        };
        assert!(matches!(
            p.validate(),
            Err(SpectralError::InvalidParameter {
                name: "sigma_t",
                ..
            })
        ));
        let s = p.sanitized();
        assert!(s.validate().is_ok());
        assert_eq!(s.sigma_t, 0.1);
        assert_eq!(s.sigma_s, None);
    }
}
