//! Smallest eigenpairs of `L_sym` (equivalently, largest of
//! `N = D^{-1/2} W D^{-1/2}`).
//!
//! Two solvers, both deterministic:
//! * [`EigenMethod::Full`]: faer's dense self-adjoint eigendecomposition of
//!   `L_sym`, `O(n³)`, for small `n`.
//! * [`EigenMethod::Partial`]: faer's matrix-free Krylov–Schur (thick-restart
//!   Lanczos) solver on `(I + N) / 2`, `O(nnz)` per iteration, for large
//!   sparse `n`. The known eigenvector `D^{1/2} 1` is deflated, and faer is
//!   asked for one eigenpair at a time, each found one deflated in turn (see
//!   [`partial_largest`] for why). Start vectors come from a seeded
//!   `SplitMix64` stream, never from a global RNG. Falls back to `Full` when
//!   `n ≤ 64`, too small for the solver's Krylov subspace.
//!
//! The partial solver is not used on dense affinities: Gaussian affinities of
//! well-separated clusters have tightly clustered leading eigenvalues
//! (differences of 1e-6), where Lanczos needs hundreds of products and is no
//! faster than the full decomposition at n = 1000.
//!
//! Every eigenvector is sign-normalised (its entry of largest magnitude,
//! lowest index on ties, is positive), so results do not depend on the
//! solver's internal sign choice.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::solvers::SelfAdjointEigen;
use faer::matrix_free::eigen::{
    partial_self_adjoint_eigen, partial_self_adjoint_eigen_scratch, PartialEigenParams,
};
use faer::matrix_free::LinOp;
use faer::reborrow::ReborrowMut;
use faer::{Col, Mat, MatRef, Par, Side};

use super::affinity::Affinity;
use super::error::{Result, SpectralError};
use super::laplacian::{normalized_laplacian, DegreeNormalization, NormalizedOperator};
use jointplan_schemas::rng::SplitMix64;

/// Residual tolerance of the partial solver, on an operator of norm ≤ 1.
pub const PARTIAL_TOLERANCE: f64 = 1e-10;

/// Size of the diagonal jitter of the partial solver's operator (see
/// `Deflated`); eigenvalues of `L_sym` move by less than `2 × JITTER`.
pub const JITTER: f64 = 1e-10;

/// faer's partial solver keeps a Krylov subspace of at least this dimension
/// (`2 × MIN_DIM` in `faer::matrix_free::eigen`, for one eigenpair) and
/// needs `n` above it.
const PARTIAL_MIN_SUBSPACE: usize = 64;

/// Eigenvalues (ascending) and eigenvectors (columns, same order).
#[derive(Debug, Clone)]
pub struct EigenPairs {
    /// Eigenvalues, ascending.
    pub values: Vec<f64>,
    /// `n × values.len()` matrix of orthonormal eigenvectors.
    pub vectors: Mat<f64>,
}

/// Which eigensolver to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EigenMethod {
    /// Dense full eigendecomposition.
    Full,
    /// Matrix-free partial eigendecomposition (Krylov–Schur).
    Partial,
    /// Lanczos on the dense deflated `N` for the Fiedler pair only
    /// ([`super::lanczos::fiedler_pair`]); other `k`, and sparse affinities, use `Full`.
    Lanczos,
}

/// Flips each column so its entry of largest magnitude is positive.
fn normalize_signs(vectors: &mut Mat<f64>) {
    for j in 0..vectors.ncols() {
        let col = vectors.col_as_slice_mut(j);
        let mut best = 0.0f64;
        let mut sign = 1.0;
        for &v in col.iter() {
            if v.abs() > best {
                best = v.abs();
                sign = v.signum();
            }
        }
        if sign < 0.0 {
            col.iter_mut().for_each(|v| *v = -*v);
        }
    }
}

/// All eigenpairs of the symmetric matrix `a` (lower triangle read),
/// eigenvalues ascending.
///
/// # Errors
/// [`SpectralError::NotSquare`], [`SpectralError::NonFinite`], or
/// [`SpectralError::EigenNoConvergence`].
pub fn symmetric_eigen(a: MatRef<'_, f64>) -> Result<EigenPairs> {
    let n = a.nrows();
    if a.ncols() != n {
        return Err(SpectralError::NotSquare {
            nrows: n,
            ncols: a.ncols(),
        });
    }
    if !a.is_all_finite() {
        return Err(SpectralError::NonFinite);
    }
    if n <= 1 {
        // faer's workspace computation underflows `n - 1` for n = 0.
        return Ok(EigenPairs {
            values: (0..n).map(|i| a[(i, i)]).collect(),
            vectors: Mat::identity(n, n),
        });
    }
    let evd = SelfAdjointEigen::new(a, Side::Lower)
        .map_err(|_| SpectralError::EigenNoConvergence { n })?;
    let values: Vec<f64> = evd.S().column_vector().iter().copied().collect();
    let mut vectors = evd.U().to_owned();
    normalize_signs(&mut vectors);
    Ok(EigenPairs { values, vectors })
}

/// `x ↦ P (A + Ξ) P x` with `P = I - B Bᵀ` (`B` orthonormal columns) and `Ξ`
/// a tiny non-negative diagonal: `A` with the eigenvectors in `B` moved to
/// eigenvalue 0 (exactly, when they are eigenvectors of `A`).
///
/// `Ξ` (entries in `[0, JITTER)`, from the seeded PRNG) keeps the Krylov
/// subspace away from exact invariance, e.g. on blocks where `A` is a
/// multiple of the identity (isolated nodes): faer's reorthogonalisation
/// loop does not terminate on a zero Krylov vector.
#[derive(Debug)]
struct Deflated<'a> {
    inner: &'a dyn LinOp<f64>,
    basis: &'a [Vec<f64>],
    jitter: &'a [f64],
}

/// Removes the components along `basis` from every column of `m` (twice,
/// the classical "twice is enough" Gram–Schmidt).
fn project_out(basis: &[Vec<f64>], mut m: faer::MatMut<'_, f64>) {
    for _ in 0..2 {
        for b in basis {
            for j in 0..m.ncols() {
                let dot: f64 = b.iter().enumerate().map(|(i, &bi)| bi * m[(i, j)]).sum();
                for (i, &bi) in b.iter().enumerate() {
                    m[(i, j)] -= dot * bi;
                }
            }
        }
    }
}

impl LinOp<f64> for Deflated<'_> {
    fn apply_scratch(&self, rhs_ncols: usize, par: Par) -> faer::dyn_stack::StackReq {
        self.inner.apply_scratch(rhs_ncols, par)
    }

    fn nrows(&self) -> usize {
        self.inner.nrows()
    }

    fn ncols(&self) -> usize {
        self.inner.ncols()
    }

    fn apply(
        &self,
        mut out: faer::MatMut<'_, f64>,
        rhs: MatRef<'_, f64>,
        par: Par,
        stack: &mut MemStack,
    ) {
        let mut x = rhs.to_owned();
        project_out(self.basis, x.as_mut());
        self.inner.apply(out.rb_mut(), x.as_ref(), par, stack);
        for j in 0..x.ncols().min(out.ncols()) {
            for (i, &xi) in self.jitter.iter().enumerate() {
                out[(i, j)] += xi * x[(i, j)];
            }
        }
        project_out(self.basis, out);
    }

    fn conj_apply(
        &self,
        out: faer::MatMut<'_, f64>,
        rhs: MatRef<'_, f64>,
        par: Par,
        stack: &mut MemStack,
    ) {
        self.apply(out, rhs, par, stack);
    }
}

/// One run of faer's Krylov–Schur solver for the single eigenpair of largest
/// magnitude of `op`.
fn largest_one(op: &dyn LinOp<f64>, v0: &Col<f64>, tolerance: f64) -> Result<(f64, Vec<f64>)> {
    let n = op.nrows();
    let params = PartialEigenParams::default();
    let par = Par::Seq;
    let mut mem = MemBuffer::try_new(partial_self_adjoint_eigen_scratch(op, 1, par, params))
        .map_err(|_| SpectralError::Allocation)?;
    let mut vector = Mat::<f64>::zeros(n, 1);
    let mut value = [0.0];
    let info = partial_self_adjoint_eigen(
        vector.as_mut(),
        &mut value,
        op,
        v0.as_ref(),
        tolerance,
        par,
        MemStack::new(&mut mem),
        params,
    );
    if info.n_converged_eigen < 1 || !value[0].is_finite() {
        return Err(SpectralError::PartialNotConverged {
            requested: 1,
            converged: 0,
        });
    }
    Ok((value[0], vector.col_as_slice(0).to_vec()))
}

/// Eigenpairs `k` at a time: the largest-magnitude eigenpair of `op`
/// restricted to the complement of `basis`, appended to `basis`, `k` times.
/// Returns the eigenvalues in the order found.
fn largest_deflated(
    op: &dyn LinOp<f64>,
    basis: &mut Vec<Vec<f64>>,
    k: usize,
    seed: u64,
    tolerance: f64,
) -> Result<Vec<f64>> {
    let n = op.nrows();
    let mut rng = SplitMix64::new(seed);
    let jitter: Vec<f64> = (0..n).map(|_| JITTER * rng.next_f64()).collect();
    let mut values = Vec::with_capacity(k);
    for _ in 0..k {
        let v0 = Col::<f64>::from_fn(n, |_| rng.next_f64() - 0.5);
        let deflated = Deflated {
            inner: op,
            basis,
            jitter: &jitter,
        };
        let (mu, v) = largest_one(&deflated, &v0, tolerance)?;
        // Re-orthogonalise against the basis and renormalise, so rounding
        // in the solver does not accumulate across deflation steps.
        let mut m = Mat::from_fn(n, 1, |i, _| v[i]);
        project_out(basis, m.as_mut());
        let norm = m.norm_l2();
        if norm.is_nan() || norm <= 0.5 {
            return Err(SpectralError::PartialNotConverged {
                requested: k,
                converged: values.len(),
            });
        }
        basis.push((0..n).map(|i| m[(i, 0)] / norm).collect());
        values.push(mu);
    }
    Ok(values)
}

/// The `k` eigenpairs of largest magnitude of the self-adjoint operator
/// `op`, eigenvalues in **descending** magnitude, by faer's Krylov–Schur
/// solver (`faer::matrix_free::eigen::partial_self_adjoint_eigen`).
///
/// faer is asked for one eigenpair at a time and the ones found are deflated
/// (projected out) before the next run. Asking faer for several at once can
/// hang: in faer 0.24.4 the restart step overwrites a retained Ritz vector
/// when a later one converges before an earlier one (common with clustered
/// eigenvalues, i.e. well-separated clusters), and the duplicated basis
/// vector then makes its reorthogonalisation loop spin forever. With one
/// eigenpair requested, no converged pair can follow an unconverged one.
///
/// Start vectors come from SplitMix64 seeded with `seed`; `tolerance` bounds
/// the residual norm of each pair.
///
/// # Errors
/// [`SpectralError::NotSquare`]; [`SpectralError::TooSmallForPartial`] when
/// `n` does not exceed the solver's 64-dimensional subspace;
/// [`SpectralError::Allocation`]; [`SpectralError::PartialNotConverged`].
pub fn partial_largest(
    op: &dyn LinOp<f64>,
    k: usize,
    seed: u64,
    tolerance: f64,
) -> Result<(Vec<f64>, Mat<f64>)> {
    let n = op.nrows();
    if op.ncols() != n {
        return Err(SpectralError::NotSquare {
            nrows: n,
            ncols: op.ncols(),
        });
    }
    let k = k.min(n);
    if k == 0 {
        return Ok((Vec::new(), Mat::zeros(n, 0)));
    }
    if n <= PARTIAL_MIN_SUBSPACE {
        // faer panics unless its subspace is strictly smaller than n.
        return Err(SpectralError::TooSmallForPartial {
            n,
            min_n: PARTIAL_MIN_SUBSPACE,
        });
    }
    let tolerance = if tolerance.is_finite() && tolerance > 0.0 {
        tolerance
    } else {
        PARTIAL_TOLERANCE
    };
    let mut basis = Vec::with_capacity(k);
    let values = largest_deflated(op, &mut basis, k, seed, tolerance)?;
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| values[b].abs().total_cmp(&values[a].abs()).then(a.cmp(&b)));
    let vectors = Mat::from_fn(n, k, |i, j| basis[order[j]][i]);
    Ok((order.iter().map(|&j| values[j]).collect(), vectors))
}

/// Partial solver path of [`smallest_eigenpairs`], `1 ≤ k`, `n` large.
///
/// `D^{1/2} 1` is always an exact eigenvector of `N` with eigenvalue 1
/// (isolated nodes included, where it is 0), so it starts the deflation
/// basis and only `k - 1` pairs are searched: otherwise the solver would
/// have to separate `μ₁ = 1` from `μ₂ ≈ 1 - λ₂/2`, which for well-separated
/// clusters differ by 1e-6 or less and take many restarts.
fn partial_smallest(
    aff: &Affinity,
    norm: &DegreeNormalization,
    k: usize,
    seed: u64,
) -> Result<EigenPairs> {
    let n = aff.n();
    let v1 = norm.trivial_eigenvector();
    if v1.iter().all(|&v| v == 0.0) {
        // Every node isolated: L_sym = 0, any basis will do.
        return Ok(EigenPairs {
            values: vec![0.0; k],
            vectors: Mat::from_fn(n, k, |i, j| if i == j { 1.0 } else { 0.0 }),
        });
    }
    let op = NormalizedOperator::new(aff, norm, 0.5, 0.5)?;
    let mut basis = vec![v1];
    let mu = largest_deflated(&op, &mut basis, k - 1, seed, PARTIAL_TOLERANCE)?;
    // spec(op) = (1 + spec N) / 2 and L_sym = I - N, so λ = 2 (1 - μ).
    let mut values = vec![0.0];
    values.extend(mu.iter().map(|&m| (2.0 * (1.0 - m)).clamp(0.0, 2.0)));
    // Deflation finds them in descending μ up to convergence slack; sort.
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]).then(a.cmp(&b)));
    let mut vectors = Mat::from_fn(n, k, |i, j| basis[order[j]][i]);
    normalize_signs(&mut vectors);
    Ok(EigenPairs {
        values: order.iter().map(|&j| values[j]).collect(),
        vectors,
    })
}

/// The `k` smallest eigenpairs of `L_sym` of `aff` (fewer if `n < k`),
/// eigenvalues ascending, sign-normalised.
///
/// # Errors
/// Those of [`symmetric_eigen`] and [`partial_largest`] (except
/// `TooSmallForPartial`, which falls back to the dense solver).
pub fn smallest_eigenpairs(
    aff: &Affinity,
    norm: &DegreeNormalization,
    k: usize,
    method: EigenMethod,
    seed: u64,
) -> Result<EigenPairs> {
    let n = aff.n();
    let k = k.min(n);
    if method == EigenMethod::Partial && k >= 1 && n > PARTIAL_MIN_SUBSPACE {
        if let (2, Affinity::Sparse(sparse)) = (k, aff) {
            // The Fiedler pair by shift-invert on a sparse factorisation is far
            // cheaper; Krylov–Schur remains the fallback.
            if let Ok(found) = super::lanczos::fiedler_pair_sparse(sparse, norm, seed) {
                return Ok(found);
            }
        }
        return partial_smallest(aff, norm, k, seed);
    }
    if method == EigenMethod::Lanczos && k == 2 && matches!(aff, Affinity::Dense(_)) {
        return super::lanczos::fiedler_pair(aff, norm, seed);
    }
    let l = normalized_laplacian(aff, norm);
    let all = symmetric_eigen(l.as_ref())?;
    Ok(EigenPairs {
        values: all.values[..k].to_vec(),
        vectors: all.vectors.subcols(0, k).to_owned(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::affinity::sparse_affinity;
    use crate::spectral::params::SpectralParams;

    fn random_symmetric(n: usize, rng: &mut SplitMix64) -> Mat<f64> {
        let mut a = Mat::zeros(n, n);
        for j in 0..n {
            for i in j..n {
                let v = rng.next_f64() * 2.0 - 1.0;
                a[(i, j)] = v;
                a[(j, i)] = v;
            }
        }
        a
    }

    /// Asserts `u` = ±`v` column by column.
    fn assert_same_up_to_sign(
        u: MatRef<'_, f64>,
        v: &nalgebra::DMatrix<f64>,
        cols: &[(usize, usize)],
        tol: f64,
    ) {
        for &(cu, cv) in cols {
            let dot: f64 = (0..u.nrows()).map(|i| u[(i, cu)] * v[(i, cv)]).sum();
            let s = dot.signum();
            let err = (0..u.nrows())
                .map(|i| (u[(i, cu)] - s * v[(i, cv)]).abs())
                .fold(0.0, f64::max);
            assert!(err < tol, "column {cu}: max err {err}");
        }
    }

    #[test]
    fn dense_matches_nalgebra_on_random_symmetric() {
        let mut rng = SplitMix64::new(42);
        for n in [1, 2, 3, 7, 20, 45] {
            let a = random_symmetric(n, &mut rng);
            let ours = symmetric_eigen(a.as_ref()).unwrap();
            let na = nalgebra::DMatrix::from_fn(n, n, |i, j| a[(i, j)]).symmetric_eigen();
            let mut order: Vec<usize> = (0..n).collect();
            order.sort_by(|&i, &j| na.eigenvalues[i].total_cmp(&na.eigenvalues[j]));
            for (k, &o) in order.iter().enumerate() {
                assert!((ours.values[k] - na.eigenvalues[o]).abs() < 1e-8);
            }
            // Random matrices have simple eigenvalues, so vectors are unique
            // up to sign.
            let pairs: Vec<(usize, usize)> = order.iter().copied().enumerate().collect();
            assert_same_up_to_sign(ours.vectors.as_ref(), &na.eigenvectors, &pairs, 1e-8);
            // Orthonormal, sign-normalised.
            let gram = ours.vectors.transpose() * &ours.vectors;
            assert!((&gram - Mat::<f64>::identity(n, n)).norm_max() < 1e-10);
        }
        assert!(symmetric_eigen(Mat::<f64>::zeros(0, 0).as_ref())
            .unwrap()
            .values
            .is_empty());
        assert!(symmetric_eigen(Mat::<f64>::zeros(2, 3).as_ref()).is_err());
        let mut nan = Mat::<f64>::zeros(2, 2);
        nan[(1, 0)] = f64::NAN;
        assert_eq!(
            symmetric_eigen(nan.as_ref()).unwrap_err(),
            SpectralError::NonFinite
        );
    }

    #[test]
    fn partial_sparse_matches_dense_on_300_nodes() {
        let samples = crate::spectral::affinity::wandering_samples(9, 300);
        let aff = Affinity::Sparse(sparse_affinity(&samples, &[], &SpectralParams::default()));
        let norm = DegreeNormalization::new(&aff);
        let k = 6;
        let full = smallest_eigenpairs(&aff, &norm, k, EigenMethod::Full, 1).unwrap();
        let part = smallest_eigenpairs(&aff, &norm, k, EigenMethod::Partial, 1).unwrap();
        assert_eq!(part.values.len(), k);
        for i in 0..k {
            assert!(
                (full.values[i] - part.values[i]).abs() < 1e-8,
                "λ_{i}: {} vs {}",
                full.values[i],
                part.values[i]
            );
        }
        assert!(full.values[0].abs() < 1e-10);
        let gaps_simple = full.values.windows(2).all(|w| w[1] - w[0] > 1e-6);
        assert!(gaps_simple);
        let na = nalgebra::DMatrix::from_fn(300, k, |i, j| full.vectors[(i, j)]);
        let pairs: Vec<(usize, usize)> = (0..k).map(|i| (i, i)).collect();
        assert_same_up_to_sign(part.vectors.as_ref(), &na, &pairs, 1e-6);
        // Deterministic: same seed, same bits.
        let again = smallest_eigenpairs(&aff, &norm, k, EigenMethod::Partial, 1).unwrap();
        assert_eq!(again.values, part.values);
        assert!(again.vectors == part.vectors);
    }

    #[test]
    fn small_partial_falls_back_to_full() {
        let mut w = Mat::<f64>::zeros(5, 5);
        for i in 0..4 {
            w[(i, i + 1)] = 1.0;
            w[(i + 1, i)] = 1.0;
        }
        let aff = Affinity::Dense(w);
        let norm = DegreeNormalization::new(&aff);
        let e = smallest_eigenpairs(&aff, &norm, 9, EigenMethod::Partial, 0).unwrap();
        assert_eq!(e.values.len(), 5);
        assert!(e.values[0].abs() < 1e-12);
        let op = NormalizedOperator::new(&aff, &norm, 0.5, 0.5).unwrap();
        assert!(matches!(
            partial_largest(&op, 2, 0, 1e-10),
            Err(SpectralError::TooSmallForPartial { .. })
        ));
    }
}
