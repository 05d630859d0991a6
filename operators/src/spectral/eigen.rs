//! Smallest eigenpairs of `L_sym` (equivalently, largest of
//! `N = D^{-1/2} W D^{-1/2}`).
//!
//! Two solvers, both deterministic:
//! * [`EigenMethod::Full`]: faer's dense self-adjoint eigendecomposition of
//!   `L_sym`, `O(n³)`, for small `n`.
//! * [`EigenMethod::Partial`]: faer's matrix-free Krylov–Schur (thick-restart
//!   Lanczos) solver on `(I + N) / 2`, `O(nnz)` per iteration, for large `n`.
//!   The start vector comes from a seeded [`SplitMix64`](super::rng) stream,
//!   never from a global RNG. Falls back to `Full` when `n` is too small for
//!   the solver's Krylov subspace.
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
use super::rng::SplitMix64;

/// Residual tolerance of the partial solver, on an operator of norm ≤ 1.
pub const PARTIAL_TOLERANCE: f64 = 1e-10;

/// Size of the diagonal jitter of the partial solver's operator (see
/// `Deflated`); eigenvalues of `L_sym` move by less than `2 × JITTER`.
pub const JITTER: f64 = 1e-10;

/// faer's partial solver keeps a Krylov subspace of at least this dimension
/// (`2 × MIN_DIM` in `faer::matrix_free::eigen`) and needs `n` above it.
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
    let evd = SelfAdjointEigen::new(a, Side::Lower)
        .map_err(|_| SpectralError::EigenNoConvergence { n })?;
    let values: Vec<f64> = evd.S().column_vector().iter().copied().collect();
    let mut vectors = evd.U().to_owned();
    normalize_signs(&mut vectors);
    Ok(EigenPairs { values, vectors })
}

/// The `k` eigenpairs of largest magnitude of the self-adjoint operator `op`
/// (faer's Krylov–Schur solver), eigenvalues in **descending** magnitude.
/// The start vector is drawn from SplitMix64 seeded with `seed`.
///
/// # Errors
/// [`SpectralError::NotSquare`]; [`SpectralError::TooSmallForPartial`] when
/// `n` does not exceed the solver's subspace (`max(64, 2k)`);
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
    let min_n = PARTIAL_MIN_SUBSPACE.max(2 * k);
    if n <= min_n {
        // faer panics unless its subspace is strictly smaller than n.
        return Err(SpectralError::TooSmallForPartial { n, min_n });
    }
    let params = PartialEigenParams::default();
    let par = Par::Seq;
    let mut mem = MemBuffer::try_new(partial_self_adjoint_eigen_scratch(op, k, par, params))
        .map_err(|_| SpectralError::Allocation)?;
    let mut rng = SplitMix64::new(seed);
    let v0 = Col::<f64>::from_fn(n, |_| rng.next_f64() - 0.5);
    let mut vectors = Mat::<f64>::zeros(n, k);
    let mut values = vec![0.0; k];
    let tolerance = if tolerance.is_finite() && tolerance > 0.0 {
        tolerance
    } else {
        PARTIAL_TOLERANCE
    };
    let info = partial_self_adjoint_eigen(
        vectors.as_mut(),
        &mut values,
        op,
        v0.as_ref(),
        tolerance,
        par,
        MemStack::new(&mut mem),
        params,
    );
    if info.n_converged_eigen < k {
        return Err(SpectralError::PartialNotConverged {
            requested: k,
            converged: info.n_converged_eigen,
        });
    }
    Ok((values, vectors))
}

/// `x ↦ P (A + Ξ) P x` with `P = I - v vᵀ` (`‖v‖ = 1`) and `Ξ` a tiny
/// diagonal: `A` with the known eigenvector `v` moved to eigenvalue 0.
///
/// `Ξ` (entries in `[0, JITTER)`, from the seeded PRNG) keeps the Krylov
/// subspace from becoming numerically invariant. Affinity operators are
/// close to low rank (a smooth kernel has few large eigenvalues and a huge
/// cluster of near-equal ones), and faer's Lanczos reorthogonalisation loop
/// does not terminate when the next Krylov vector is pure rounding noise.
/// With `Ξ` the next vector is at least ~`JITTER` in size. Eigenvalues move by
/// less than `JITTER`.
#[derive(Debug)]
struct Deflated<'a> {
    inner: &'a dyn LinOp<f64>,
    v: &'a [f64],
    jitter: Vec<f64>,
}

impl Deflated<'_> {
    /// Removes the `v` component from every column of `m`.
    fn project(&self, mut m: faer::MatMut<'_, f64>) {
        for j in 0..m.ncols() {
            let dot: f64 = self
                .v
                .iter()
                .enumerate()
                .map(|(i, &vi)| vi * m[(i, j)])
                .sum();
            for (i, &vi) in self.v.iter().enumerate() {
                m[(i, j)] -= dot * vi;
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
        self.project(x.as_mut());
        self.inner.apply(out.rb_mut(), x.as_ref(), par, stack);
        for j in 0..x.ncols().min(out.ncols()) {
            for (i, &xi) in self.jitter.iter().enumerate() {
                out[(i, j)] += xi * x[(i, j)];
            }
        }
        self.project(out);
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

/// Partial solver path of [`smallest_eigenpairs`], `1 ≤ k`, `n` large.
///
/// `D^{1/2} 1` is always an exact eigenvector of `N` with eigenvalue 1
/// (isolated nodes included, where it is 0), so it is deflated and only
/// `k - 1` pairs are searched: otherwise the solver would have to separate
/// `μ₁ = 1` from `μ₂ ≈ 1 - λ₂/2`, which for well-separated clusters differ
/// by 1e-6 or less and take many restarts.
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
    let mut vectors = Mat::<f64>::zeros(n, k);
    vectors.col_as_slice_mut(0).copy_from_slice(&v1);
    let mut values = vec![0.0; k];
    if k > 1 {
        let op = NormalizedOperator::new(aff, norm, 0.5, 0.5)?;
        let mut rng = SplitMix64::new(seed ^ 0x9E37_79B9_7F4A_7C15);
        let jitter = (0..n).map(|_| JITTER * rng.next_f64()).collect();
        let deflated = Deflated {
            inner: &op,
            v: &v1,
            jitter,
        };
        let (mu, rest) = partial_largest(&deflated, k - 1, seed, PARTIAL_TOLERANCE)?;
        // spec(op) = (1 + spec N) / 2 and L_sym = I - N, so λ = 2 (1 - μ);
        // faer returns μ in descending order, i.e. λ ascending.
        for (j, &m) in mu.iter().enumerate() {
            values[j + 1] = (2.0 * (1.0 - m)).clamp(0.0, 2.0);
            vectors
                .col_as_slice_mut(j + 1)
                .copy_from_slice(rest.col_as_slice(j));
        }
    }
    normalize_signs(&mut vectors);
    Ok(EigenPairs { values, vectors })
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
    if method == EigenMethod::Partial && k >= 1 && n > PARTIAL_MIN_SUBSPACE.max(2 * k) {
        return partial_smallest(aff, norm, k, seed);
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
    use crate::spectral::affinity::{sparse_affinity, Sample};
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
        // Three entities wandering in overlapping areas: a connected graph
        // with a non-trivial spectrum.
        let mut rng = SplitMix64::new(9);
        let samples: Vec<Sample> = (0..300)
            .map(|i| {
                let e = (i % 3) as u32;
                Sample {
                    entity: e,
                    x: f64::from(e) * 2.0 + rng.next_f64() * 3.0,
                    y: rng.next_f64() * 3.0,
                    t: (i / 3) as f64,
                }
            })
            .collect();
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

#[cfg(test)]
mod explore {
    use super::*;
    use crate::spectral::affinity::{build_affinity, Sample};
    use crate::spectral::params::SpectralParams;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[derive(Debug)]
    struct Counting<'a> {
        inner: &'a dyn LinOp<f64>,
        count: AtomicUsize,
        nanos: AtomicUsize,
    }
    impl LinOp<f64> for Counting<'_> {
        fn apply_scratch(&self, c: usize, par: Par) -> faer::dyn_stack::StackReq {
            self.inner.apply_scratch(c, par)
        }
        fn nrows(&self) -> usize {
            self.inner.nrows()
        }
        fn ncols(&self) -> usize {
            self.inner.ncols()
        }
        fn apply(
            &self,
            out: faer::MatMut<'_, f64>,
            rhs: MatRef<'_, f64>,
            par: Par,
            stack: &mut MemStack,
        ) {
            let c = self.count.fetch_add(rhs.ncols(), Ordering::Relaxed);
            let nrm = rhs.norm_l2();
            if nrm.is_nan() || nrm <= 1e-3 || !nrm.is_finite() {
                eprintln!("apply #{c}: input norm {nrm:e}");
            }
            let t0 = std::time::Instant::now();
            self.inner.apply(out, rhs, par, stack);
            self.nanos
                .fetch_add(t0.elapsed().as_nanos() as usize, Ordering::Relaxed);
        }
        fn conj_apply(
            &self,
            out: faer::MatMut<'_, f64>,
            rhs: MatRef<'_, f64>,
            par: Par,
            stack: &mut MemStack,
        ) {
            self.apply(out, rhs, par, stack)
        }
    }

    fn run(
        op: &dyn LinOp<f64>,
        k: usize,
        tol: f64,
        min_dim: usize,
        max_dim: usize,
        restarts: usize,
    ) -> (usize, usize, std::time::Duration, Vec<f64>) {
        let c = Counting {
            inner: op,
            count: AtomicUsize::new(0),
            nanos: AtomicUsize::new(0),
        };
        let n = op.nrows();
        let params = PartialEigenParams {
            min_dim,
            max_dim,
            max_restarts: restarts,
            ..PartialEigenParams::default()
        };
        let mut mem = MemBuffer::new(partial_self_adjoint_eigen_scratch(&c, k, Par::Seq, params));
        let mut rng = SplitMix64::new(0);
        let v0 = Col::<f64>::from_fn(n, |_| rng.next_f64() - 0.5);
        let mut vectors = Mat::<f64>::zeros(n, k);
        let mut values = vec![0.0; k];
        let t0 = std::time::Instant::now();
        let info = partial_self_adjoint_eigen(
            vectors.as_mut(),
            &mut values,
            &c,
            v0.as_ref(),
            tol,
            Par::Seq,
            MemStack::new(&mut mem),
            params,
        );
        eprintln!(
            "    in apply: {} ms",
            c.nanos.load(Ordering::Relaxed) / 1_000_000
        );
        (
            info.n_converged_eigen,
            c.count.load(Ordering::Relaxed),
            t0.elapsed(),
            values.iter().map(|&m| 2.0 * (1.0 - m)).collect(),
        )
    }

    #[test]
    #[ignore]
    fn matvec_speed() {
        let p = SpectralParams::default();
        let n = 1000;
        let mut rng = SplitMix64::new(1);
        let s: Vec<Sample> = (0..n)
            .map(|i| Sample {
                entity: (i % 10) as u32,
                x: rng.next_f64(),
                y: rng.next_f64(),
                t: i as f64,
            })
            .collect();
        let aff = build_affinity(&s, &[], &p);
        let norm = DegreeNormalization::new(&aff);
        let op = NormalizedOperator::new(&aff, &norm, 0.5, 0.5).unwrap();
        let mut x = Mat::<f64>::zeros(n, 1);
        let rhs = Mat::<f64>::from_fn(n, 1, |i, _| i as f64);
        let mut mem = MemBuffer::new(faer::dyn_stack::StackReq::EMPTY);
        let t0 = std::time::Instant::now();
        for _ in 0..100 {
            op.apply(x.as_mut(), rhs.as_ref(), Par::Seq, MemStack::new(&mut mem));
        }
        eprintln!("100 op matvecs {:?}", t0.elapsed());
        let Affinity::Dense(w) = &aff else { return };
        let t0 = std::time::Instant::now();
        for _ in 0..100 {
            faer::linalg::matmul::matmul(
                x.as_mut(),
                faer::Accum::Replace,
                w.as_ref(),
                rhs.as_ref(),
                1.0,
                Par::Seq,
            );
        }
        eprintln!("100 faer matmul {:?}", t0.elapsed());
        let t0 = std::time::Instant::now();
        let mut acc = 0.0;
        for _ in 0..100 {
            for i in 0..n {
                acc += w
                    .col_as_slice(i)
                    .iter()
                    .zip(rhs.col_as_slice(0))
                    .map(|(a, b)| a * b)
                    .sum::<f64>();
            }
        }
        eprintln!("100 manual dots {:?} {acc}", t0.elapsed());
    }

    #[test]
    #[ignore]
    fn count_matvecs() {
        let p = SpectralParams::default();
        for (name, n, spread) in [
            ("walking", 1000usize, 3.0),
            ("one blob", 1000, 0.0),
            ("walking", 300, 3.0),
            ("one blob", 300, 0.0),
        ] {
            let mut rng = SplitMix64::new(1);
            let e = 10;
            let s: Vec<Sample> = (0..n)
                .map(|i| Sample {
                    entity: (i % e) as u32,
                    x: (i % e) as f64 * spread + rng.next_f64() + (i / e) as f64 * 0.05,
                    y: rng.next_f64(),
                    t: (i / e) as f64,
                })
                .collect();
            let aff = build_affinity(&s, &[], &p);
            let norm = DegreeNormalization::new(&aff);
            let t0 = std::time::Instant::now();
            let full = smallest_eigenpairs(&aff, &norm, 12, EigenMethod::Full, 0).unwrap();
            eprintln!(
                "{name} n={n}: full {:?} λ = {:?}",
                t0.elapsed(),
                &full.values[..12]
            );
            let v1 = norm.trivial_eigenvector();
            let op = NormalizedOperator::new(&aff, &norm, 0.5, 0.5).unwrap();
            let mut r2 = SplitMix64::new(5);
            let defl = Deflated {
                inner: &op,
                v: &v1,
                jitter: (0..n).map(|_| JITTER * r2.next_f64()).collect(),
            };
            for tol in [1e-5, 1e-9] {
                for k in [1usize, 8] {
                    for (mi, ma) in [(0, 0), (32, 128)] {
                        let (conv, mv, el, vals) = run(&defl, k, tol, mi, ma, 30);
                        eprintln!("  tol {tol:e} k {k} dims {mi}/{ma}: conv {conv} {mv} matvecs {el:?} {:?}", &vals[..conv.min(3)]);
                    }
                }
            }
        }
    }
}
