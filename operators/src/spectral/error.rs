//! Errors of the spectral kernels.
//!
//! [`cluster`](super::cluster) itself is infallible: it sanitises its
//! parameters and treats a failed eigensolve as "this cluster is not split".
//! The lower-level kernels (eigensolvers, parameter validation, sparse export)
//! report what went wrong with this enum instead.

/// What can go wrong in the spectral kernels.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum SpectralError {
    /// A [`SpectralParams`](super::SpectralParams) field is out of range.
    #[error("invalid spectral parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// Field name, as spelled in the config.
        name: &'static str,
        /// The rejected value (integers are converted to `f64`).
        value: f64,
        /// What the field must satisfy.
        reason: &'static str,
    },
    /// A matrix or operator that must be square is not.
    #[error("matrix is not square ({nrows} x {ncols})")]
    NotSquare {
        /// Number of rows.
        nrows: usize,
        /// Number of columns.
        ncols: usize,
    },
    /// A matrix handed to an eigensolver holds NaN or infinite entries.
    #[error("matrix holds non-finite entries")]
    NonFinite,
    /// The dense self-adjoint eigendecomposition reached its iteration limit.
    #[error("dense eigendecomposition of a {n} x {n} matrix did not converge")]
    EigenNoConvergence {
        /// Matrix dimension.
        n: usize,
    },
    /// The partial (Krylov–Schur) eigensolver stopped before converging on
    /// every requested eigenpair.
    #[error("partial eigensolver converged {converged} of {requested} eigenpairs")]
    PartialNotConverged {
        /// Eigenpairs asked for.
        requested: usize,
        /// Eigenpairs that reached the tolerance.
        converged: usize,
    },
    /// The partial eigensolver needs more rows than its Krylov subspace.
    #[error("partial eigensolver needs n > {min_n}, got n = {n}; use the dense solver")]
    TooSmallForPartial {
        /// Operator dimension.
        n: usize,
        /// Largest dimension the partial solver cannot handle.
        min_n: usize,
    },
    /// The eigensolver workspace could not be allocated.
    #[error("could not allocate eigensolver workspace")]
    Allocation,
    /// faer rejected the sparse matrix built from the affinity triplets.
    #[error("faer could not build the sparse affinity matrix")]
    SparseCreation,
}

/// Result type of the spectral kernels.
pub type Result<T, E = SpectralError> = core::result::Result<T, E>;
