//! Spectral clustering kernels: spatio-temporal affinity, normalised
//! Laplacian, eigensolvers, recursive normalised cuts and k-way clustering.
//!
//! Plain functions on plain data, no timely types; the clustering operator
//! wraps [`cluster`]. The method (Takacs & Demiris, as used by Martins &
//! Demiris) is described in `DESIGN.md`, "spectral clustering"; which parts
//! are confirmed and which reconstructed is documented on each
//! [`SpectralParams`] field.
//!
//! Data flow of one call:
//!
//! ```text
//! samples, events ──affinity──▶ W ──laplacian──▶ D^{-1/2} W D^{-1/2} ──eigen──▶ eigenpairs
//!                                                  │
//!        Recursive: ncut (Fiedler sweep, re-normalise each cluster, recurse while Ncut < max_ncut)
//!        KWay:      kway (NJW embedding, eigengap k, k-means++)
//! ```
//!
//! Modules:
//! * [`affinity`]: [`Sample`], [`EventLink`], dense and sparse affinities.
//! * [`laplacian`]: degree normalisation and the matrix-free operator.
//! * [`eigen`]: dense and partial (Krylov–Schur) eigensolvers, via faer.
//! * [`lanczos`]: the Fiedler pair of a dense affinity by Lanczos iteration.
//! * [`ncut`]: recursive 2-way normalised cuts.
//! * [`kway`]: Ng–Jordan–Weiss k-way clustering.
//!
//! # Examples
//!
//! ```
//! use jointplan_operators::spectral::{cluster, Sample, SpectralParams};
//!
//! // Two robots idling 20 m apart for 50 s, with some sensor jitter.
//! let jitter = |i: u64| (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f64 / 16_777_216.0 * 0.1;
//! let samples: Vec<Sample> = (0..100u64)
//!     .map(|i| Sample {
//!         entity: (i % 2) as u32,
//!         x: 20.0 * (i % 2) as f64 + jitter(i),
//!         y: jitter(i + 1000),
//!         t: (i / 2) as f64,
//!     })
//!     .collect();
//! let c = cluster(&samples, &[], &SpectralParams::default());
//! assert_eq!(c.k, 2);
//! assert_eq!(c.labels[0], 0);
//! assert_eq!(c.labels[1], 1);
//! ```

pub mod affinity;
mod cluster;
pub mod eigen;
mod error;
pub mod kway;
pub mod lanczos;
pub mod laplacian;
pub mod ncut;
mod params;
mod scales;

pub use affinity::{build_affinity, Affinity, EventLink, Sample, SparseAffinity};
pub use cluster::{cluster, Clustering};
pub use error::{Result, SpectralError};
pub use params::{SpectralMode, SpectralParams};
