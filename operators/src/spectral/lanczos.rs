//! The Fiedler pair of a dense affinity by Lanczos iteration.
//!
//! A 2-way normalised cut needs only the second eigenvector of `L_sym`; its first,
//! for eigenvalue 0, is the known vector `D^{1/2} 1`, which is projected out. Lanczos
//! then runs on `(L_sym + εI)^{-1}` ([`SHIFT`]): one Cholesky factorisation
//! (`n³/3`, on faer's blocked kernels) and two triangular solves per step. The inverse
//! maps the small eigenvalues of `L_sym` to large, well separated ones, so a handful
//! of steps reach the relative residual [`FIEDLER_TOLERANCE`], where Lanczos on `N`
//! itself needs `n/4` or more (the smooth trajectories of a demonstration give `N`
//! many eigenvalues close to 1). If the factorisation fails, Lanczos on `N` is the
//! fallback, and the caller falls back to the full decomposition after that.
//!
//! Every Lanczos vector is re-orthogonalised against all earlier ones (twice), so the
//! basis stays orthonormal to rounding and no spurious copies of converged Ritz
//! values appear. The small tridiagonal eigenproblem is solved by bisection on its
//! Sturm sequence and inverse iteration, both `O(m)` per step.
//!
//! Deterministic: the start vector comes from a seeded `SplitMix64` stream, so the
//! same affinity always gives the same vector. When the two largest remaining
//! eigenvalues nearly coincide (well-separated clusters), the vector found lies in
//! their common eigenspace — as does any vector a dense solver would return for them,
//! and a cut swept over it separates the clusters just as well.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::linalg::matmul::matmul;
use faer::linalg::solvers::Solve;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, Conj, Mat, MatRef, Par, Side};

use faer::sparse::{SparseColMat, Triplet};

use super::affinity::{Affinity, SparseAffinity};
use super::eigen::EigenPairs;
use super::error::{Result, SpectralError};
use super::laplacian::{normalized_affinity, DegreeNormalization};
use jointplan_schemas::rng::SplitMix64;

/// Ritz residual, relative to the Ritz value, at which the pair is accepted.
pub const FIEDLER_TOLERANCE: f64 = 1e-6;

/// Lanczos steps at most (fewer when `n` is smaller).
pub const MAX_STEPS: usize = 160;

/// `ε` of the shift-invert operator `(L_sym + εI)^{-1}`: keeps the factorisation
/// positive definite although `L_sym` is singular, far below any `λ₂` that matters.
pub const SHIFT: f64 = 1e-9;

/// Convergence is checked every this many steps.
const CHECK_EVERY: usize = 4;

fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Four accumulators: vectorises, and the order is fixed, so results are repeatable.
    let mut acc = [0.0f64; 4];
    let chunks = a.len() / 4;
    for c in 0..chunks {
        for k in 0..4 {
            acc[k] += a[4 * c + k] * b[4 * c + k];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for i in 4 * chunks..a.len() {
        s += a[i] * b[i];
    }
    s
}

fn norm(a: &[f64]) -> f64 {
    dot(a, a).sqrt()
}

/// Removes from `w` its components along the orthonormal columns of `basis`
/// (block classical Gram–Schmidt on faer's matrix-vector kernels, a second pass
/// when the first removed most of `w`: "twice is enough").
fn orthogonalise(basis: MatRef<'_, f64>, w: &mut Mat<f64>, c: &mut Mat<f64>) {
    for pass in 0..2 {
        let before = w.norm_l2();
        let mut c = c.as_mut().subrows_mut(0, basis.ncols());
        matmul(
            c.rb_mut(),
            Accum::Replace,
            basis.transpose(),
            w.as_ref(),
            1.0,
            Par::Seq,
        );
        matmul(w.as_mut(), Accum::Add, basis, c.rb(), -1.0, Par::Seq);
        if pass == 0 && w.norm_l2() > 0.5 * before {
            break;
        }
    }
}

/// Number of eigenvalues of the symmetric tridiagonal `(alpha, beta)` below `x`.
fn sturm_count(alpha: &[f64], beta: &[f64], x: f64) -> usize {
    let tiny = f64::MIN_POSITIVE.sqrt();
    let mut count = 0;
    let mut d = 1.0;
    for i in 0..alpha.len() {
        let b2 = if i == 0 {
            0.0
        } else {
            beta[i - 1] * beta[i - 1]
        };
        d = alpha[i] - x - b2 / d;
        if d.abs() < tiny {
            d = -tiny;
        }
        if d < 0.0 {
            count += 1;
        }
    }
    count
}

/// The largest eigenvalue of the symmetric tridiagonal `(alpha, beta)` (diagonal
/// `alpha`, off-diagonal `beta`, `beta.len() + 1 == alpha.len()`), by bisection.
fn largest_eigenvalue(alpha: &[f64], beta: &[f64]) -> f64 {
    let m = alpha.len();
    let off = |i: usize| {
        let l = if i > 0 { beta[i - 1].abs() } else { 0.0 };
        let r = if i + 1 < m { beta[i].abs() } else { 0.0 };
        l + r
    };
    let mut lo = (0..m)
        .map(|i| alpha[i] - off(i))
        .fold(f64::INFINITY, f64::min);
    let mut hi = (0..m)
        .map(|i| alpha[i] + off(i))
        .fold(f64::NEG_INFINITY, f64::max);
    // Invariant: fewer than m eigenvalues below lo, all m below hi.
    lo -= f64::EPSILON * lo.abs().max(1.0);
    hi += f64::EPSILON * hi.abs().max(1.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        if sturm_count(alpha, beta, mid) >= m {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    0.5 * (lo + hi)
}

/// An eigenvector of the symmetric tridiagonal `(alpha, beta)` for the eigenvalue
/// `theta`, by inverse iteration with a tridiagonal LU factorisation with partial
/// pivoting (exactly singular pivots are replaced by a tiny multiple of the norm).
fn tridiagonal_eigenvector(alpha: &[f64], beta: &[f64], theta: f64) -> Vec<f64> {
    let m = alpha.len();
    if m == 1 {
        return vec![1.0];
    }
    let scale = alpha
        .iter()
        .chain(beta)
        .fold(0.0f64, |a, &b| a.max(b.abs()))
        .max(f64::MIN_POSITIVE);
    let eps = f64::EPSILON * scale;
    // Rows of T - θI as (sub, diag, super, super2) after elimination with pivoting.
    let mut d: Vec<f64> = alpha.iter().map(|&a| a - theta).collect();
    let mut du: Vec<f64> = beta.to_vec();
    du.push(0.0);
    let mut du2 = vec![0.0; m];
    let mut dl: Vec<f64> = beta.to_vec();
    let mut mult = vec![0.0; m];
    let mut swapped = vec![false; m];
    for i in 0..m - 1 {
        if d[i].abs() >= dl[i].abs() {
            if d[i].abs() < eps {
                d[i] = eps;
            }
            let l = dl[i] / d[i];
            mult[i] = l;
            d[i + 1] -= l * du[i];
            du2[i] = 0.0;
        } else {
            // Swap rows i and i + 1.
            swapped[i] = true;
            let l = d[i] / dl[i];
            mult[i] = l;
            d[i] = dl[i];
            let tmp = du[i];
            du[i] = d[i + 1];
            d[i + 1] = tmp - l * d[i + 1];
            if i + 1 < m - 1 {
                du2[i] = du[i + 1];
                du[i + 1] *= -l;
            }
        }
        dl[i] = 0.0;
    }
    if d[m - 1].abs() < eps {
        d[m - 1] = eps;
    }
    let mut x = vec![1.0; m];
    for _ in 0..3 {
        // Forward: apply the row swaps and multipliers.
        for i in 0..m - 1 {
            if swapped[i] {
                x.swap(i, i + 1);
                x[i + 1] -= mult[i] * x[i];
            } else {
                x[i + 1] -= mult[i] * x[i];
            }
        }
        // Back substitution with the upper factor (diag d, super du, super2 du2).
        for i in (0..m).rev() {
            let mut v = x[i];
            if i + 1 < m {
                v -= du[i] * x[i + 1];
            }
            if i + 2 < m {
                v -= du2[i] * x[i + 2];
            }
            x[i] = v / d[i];
        }
        let n = norm(&x);
        if !(n.is_finite() && n > 0.0) {
            break;
        }
        x.iter_mut().for_each(|v| *v /= n);
    }
    x
}

/// Columns `from..from + k` of the column-major `n`-row matrix `basis`.
fn cols(basis: &[f64], n: usize, from: usize, k: usize) -> MatRef<'_, f64> {
    MatRef::from_column_major_slice(&basis[from * n..(from + k) * n], n, k)
}

/// The largest eigenpair of the symmetric operator `apply` restricted to the
/// complement of the unit vector `v1`, by Lanczos with full re-orthogonalisation.
/// Stops when the Ritz residual is below `tolerance × |θ|`, or after `max_steps`.
/// `None` if the start vector or the Ritz vector vanishes.
fn lanczos_top(
    v1: &[f64],
    mut apply: impl FnMut(MatRef<'_, f64>, &mut Mat<f64>),
    seed: u64,
    tolerance: f64,
    max_steps: usize,
) -> Option<(f64, Vec<f64>)> {
    let n = v1.len();
    let steps = max_steps.min(n.saturating_sub(1));
    if steps == 0 {
        return None;
    }
    // Column 0: v1; columns 1..: the Lanczos vectors, column-major, grown one
    // column per step (most runs stop after a few dozen of the `steps + 1`).
    let mut basis: Vec<f64> = Vec::with_capacity(n * 32.min(steps + 1));
    basis.extend_from_slice(v1);
    let mut coef = Mat::<f64>::zeros(steps + 1, 1);
    let mut rng = SplitMix64::new(seed);
    let mut w = Mat::<f64>::from_fn(n, 1, |_, _| rng.next_f64() - 0.5);
    orthogonalise(cols(&basis, n, 0, 1), &mut w, &mut coef);
    let qn = w.norm_l2();
    if !(qn.is_finite() && qn > 0.0) {
        return None;
    }
    let mut q = Mat::<f64>::from_fn(n, 1, |i, _| w[(i, 0)] / qn);
    let mut alpha: Vec<f64> = Vec::with_capacity(steps);
    let mut beta: Vec<f64> = Vec::with_capacity(steps);
    let mut ritz: Option<(f64, Vec<f64>)> = None;
    for step in 0..steps {
        basis.extend_from_slice(q.col_as_slice(0));
        apply(q.as_ref(), &mut w);
        let a = dot(q.col_as_slice(0), w.col_as_slice(0));
        if !a.is_finite() {
            return None;
        }
        alpha.push(a);
        // Full re-orthogonalisation removes the three-term recurrence's components too.
        orthogonalise(cols(&basis, n, 0, step + 2), &mut w, &mut coef);
        let b = w.norm_l2();
        let m = alpha.len();
        let scale = alpha
            .iter()
            .fold(0.0f64, |x, &y| x.max(y.abs()))
            .max(f64::MIN_POSITIVE);
        let last = step + 1 == steps || b.is_nan() || b <= 1e-12 * scale;
        if last || m.is_multiple_of(CHECK_EVERY) {
            let theta = largest_eigenvalue(&alpha, &beta);
            let s = tridiagonal_eigenvector(&alpha, &beta, theta);
            let residual = b * s[m - 1].abs();
            ritz = Some((theta, s));
            if last || residual < tolerance * theta.abs() {
                break;
            }
        }
        beta.push(b);
        for i in 0..n {
            q[(i, 0)] = w[(i, 0)] / b;
        }
    }
    let (theta, s) = ritz?;
    let m = s.len();
    let sm = Mat::<f64>::from_fn(m, 1, |i, _| s[i]);
    let mut y = Mat::<f64>::zeros(n, 1);
    matmul(
        y.as_mut(),
        Accum::Replace,
        cols(&basis, n, 1, m),
        sm.as_ref(),
        1.0,
        Par::Seq,
    );
    orthogonalise(cols(&basis, n, 0, 1), &mut y, &mut coef);
    let yn = y.norm_l2();
    if !(yn.is_finite() && yn > 0.0) {
        return None;
    }
    let mut y: Vec<f64> = y.col_as_slice(0).iter().map(|v| v / yn).collect();
    let (mut best, mut sign) = (0.0f64, 1.0);
    for &v in &y {
        if v.abs() > best {
            best = v.abs();
            sign = v.signum();
        }
    }
    y.iter_mut().for_each(|v| *v *= sign);
    Some((theta, y))
}

/// `D^{1/2} 1` normalised, the eigenvector that Lanczos deflates; an error for
/// fewer than 2 nodes or a graph without edges.
fn deflated_vector(n: usize, norm_: &DegreeNormalization) -> Result<Vec<f64>> {
    let v1 = norm_.trivial_eigenvector();
    if n < 2 || v1.iter().all(|&v| v == 0.0) {
        return Err(SpectralError::EigenNoConvergence { n });
    }
    Ok(v1)
}

/// The two smallest eigenpairs of `L_sym` of the dense affinity `aff`: eigenvalue 0
/// with `D^{1/2} 1`, and the Fiedler pair. Vectors are unit length; the Fiedler
/// vector is sign-normalised (its entry of largest magnitude is positive).
///
/// First by Lanczos on `(L_sym + εI)^{-1}` ([`SHIFT`]; one Cholesky factorisation,
/// then two triangular solves per step): the inverse spreads the small eigenvalues
/// of `L_sym` far apart, so a handful of steps converge. If the factorisation fails
/// (rounding made the shifted matrix indefinite), by Lanczos on `N` itself.
///
/// # Errors
/// [`SpectralError::NonFinite`] on non-finite input; [`SpectralError::EigenNoConvergence`]
/// if the graph has no edges or fewer than 2 nodes, or Lanczos breaks down.
pub fn fiedler_pair(aff: &Affinity, norm_: &DegreeNormalization, seed: u64) -> Result<EigenPairs> {
    let n = aff.n();
    let v1 = deflated_vector(n, norm_)?;
    // L + εI = (1 + ε) I - N.
    let mut shifted = normalized_affinity(aff, norm_);
    if !shifted.is_all_finite() {
        return Err(SpectralError::NonFinite);
    }
    for j in 0..n {
        for v in shifted.col_as_slice_mut(j) {
            *v = -*v;
        }
        shifted[(j, j)] += 1.0 + SHIFT;
    }
    // Factorised in place (only the lower triangle is read and overwritten): the
    // same kernel as `Mat::llt`, without its copy of the matrix.
    let mut scratch = MemBuffer::new(llt::factor::cholesky_in_place_scratch::<f64>(
        n,
        Par::Seq,
        Default::default(),
    ));
    let factored = llt::factor::cholesky_in_place(
        shifted.as_mut(),
        Default::default(),
        Par::Seq,
        MemStack::new(&mut scratch),
        Default::default(),
    );
    let lambda2 = match factored {
        Ok(_) => {
            let l = shifted.as_ref();
            shift_invert(
                &v1,
                |w| {
                    llt::solve::solve_in_place_with_conj(
                        l,
                        Conj::No,
                        w.as_mut(),
                        Par::Seq,
                        MemStack::new(&mut []),
                    );
                },
                seed,
            )
        }
        Err(_) => None,
    };
    let (lambda2, y) = match lambda2 {
        Some(found) => found,
        None => {
            let nm = normalized_affinity(aff, norm_);
            let found = lanczos_top(
                &v1,
                |q, w| matmul(w.as_mut(), Accum::Replace, nm.as_ref(), q, 1.0, Par::Seq),
                seed,
                FIEDLER_TOLERANCE,
                MAX_STEPS,
            )
            .ok_or(SpectralError::EigenNoConvergence { n })?;
            (1.0 - found.0, found.1)
        }
    };
    Ok(pairs(&v1, lambda2, &y))
}

/// `λ₂` of `L_sym` and its vector by Lanczos on `(L_sym + εI)^{-1}`, where `solve`
/// overwrites its argument `w` with `(L_sym + εI)^{-1} w` (a Cholesky solve).
fn shift_invert(v1: &[f64], solve: impl Fn(&mut Mat<f64>), seed: u64) -> Option<(f64, Vec<f64>)> {
    lanczos_top(
        v1,
        |q, w| {
            w.copy_from(q);
            solve(w);
        },
        seed,
        FIEDLER_TOLERANCE,
        MAX_STEPS,
    )
    .map(|(theta, y)| (1.0 / theta - SHIFT, y))
}

fn pairs(v1: &[f64], lambda2: f64, y: &[f64]) -> EigenPairs {
    EigenPairs {
        values: vec![0.0, lambda2.clamp(0.0, 2.0)],
        vectors: Mat::from_fn(v1.len(), 2, |i, j| if j == 0 { v1[i] } else { y[i] }),
    }
}

/// [`fiedler_pair`] of a sparse affinity: Lanczos on `(L_sym + εI)^{-1}` through a
/// sparse Cholesky factorisation (faer's, with its fill-reducing ordering), so each
/// step costs two sparse triangular solves. A kNN graph banded in time factorises
/// with little fill, and the shift-invert converges in a few dozen steps where
/// Krylov–Schur on `N` needs hundreds of products.
///
/// # Errors
/// As [`fiedler_pair`]; also [`SpectralError::SparseCreation`] if faer rejects the
/// matrix, and [`SpectralError::EigenNoConvergence`] if the factorisation fails (the
/// caller then uses another solver).
pub fn fiedler_pair_sparse(
    aff: &SparseAffinity,
    norm_: &DegreeNormalization,
    seed: u64,
) -> Result<EigenPairs> {
    let n = aff.n();
    let v1 = deflated_vector(n, norm_)?;
    let s = &norm_.inv_sqrt_degrees;
    // L + εI = (1 + ε) I - N, with N_ii = 1 for isolated nodes (as the dense path).
    let mut entries: Vec<Triplet<usize, usize, f64>> = Vec::with_capacity(aff.nnz() + n);
    for i in 0..n {
        if norm_.is_isolated(i) {
            entries.push(Triplet::new(i, i, SHIFT));
            continue;
        }
        entries.push(Triplet::new(i, i, 1.0 + SHIFT));
        let (cols, vals) = aff.row(i);
        for (&j, &w) in cols.iter().zip(vals) {
            if j != i && s[j] != 0.0 {
                let v = -(s[i] * w * s[j]);
                if !v.is_finite() {
                    return Err(SpectralError::NonFinite);
                }
                entries.push(Triplet::new(i, j, v));
            }
        }
    }
    let shifted = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &entries)
        .map_err(|_| SpectralError::SparseCreation)?;
    let llt = shifted
        .sp_cholesky(Side::Lower)
        .map_err(|_| SpectralError::EigenNoConvergence { n })?;
    let (lambda2, y) = shift_invert(&v1, |w| llt.solve_in_place(w.as_mut()), seed)
        .ok_or(SpectralError::EigenNoConvergence { n })?;
    Ok(pairs(&v1, lambda2, &y))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::eigen::{smallest_eigenpairs, EigenMethod};

    #[test]
    fn tridiagonal_kernels_match_a_dense_solver() {
        let mut rng = SplitMix64::new(5);
        for m in [1usize, 2, 3, 10, 40] {
            let alpha: Vec<f64> = (0..m).map(|_| rng.next_f64() * 2.0 - 1.0).collect();
            let beta: Vec<f64> = (0..m.saturating_sub(1))
                .map(|_| rng.next_f64() * 2.0 - 1.0)
                .collect();
            let t = Mat::from_fn(m, m, |i, j| {
                if i == j {
                    alpha[i]
                } else if i + 1 == j {
                    beta[i]
                } else if j + 1 == i {
                    beta[j]
                } else {
                    0.0
                }
            });
            let dense = crate::spectral::eigen::symmetric_eigen(t.as_ref()).unwrap();
            let top = *dense.values.last().unwrap();
            let theta = largest_eigenvalue(&alpha, &beta);
            assert!((theta - top).abs() < 1e-12, "m={m}: {theta} vs {top}");
            let s = tridiagonal_eigenvector(&alpha, &beta, theta);
            // Residual of T s = θ s.
            let r: f64 = (0..m)
                .map(|i| {
                    let ts: f64 = (0..m).map(|j| t[(i, j)] * s[j]).sum();
                    (ts - theta * s[i]).powi(2)
                })
                .sum::<f64>()
                .sqrt();
            assert!(r < 1e-10, "m={m}: residual {r}");
        }
    }

    /// Three noisy blobs: a clear gap after the second eigenvalue of L_sym.
    fn blobs(seed: u64, per: usize) -> Affinity {
        let mut rng = SplitMix64::new(seed);
        let centres = [(0.0, 0.0), (3.0, 0.0), (0.0, 7.0)];
        let pts: Vec<(f64, f64)> = centres
            .iter()
            .flat_map(|&(cx, cy)| {
                (0..per)
                    .map(|_| (cx + rng.next_f64() * 2.0, cy + rng.next_f64() * 2.0))
                    .collect::<Vec<_>>()
            })
            .collect();
        let n = pts.len();
        Affinity::Dense(Mat::from_fn(n, n, |i, j| {
            if i == j {
                0.0
            } else {
                let d = (pts[i].0 - pts[j].0).powi(2) + (pts[i].1 - pts[j].1).powi(2);
                (-d / 2.0).exp()
            }
        }))
    }

    #[test]
    fn fiedler_pair_matches_the_dense_decomposition() {
        for (seed, per) in [(1u64, 30usize), (2, 60), (3, 110)] {
            let aff = blobs(seed, per);
            let norm = DegreeNormalization::new(&aff);
            let dense = smallest_eigenpairs(&aff, &norm, 3, EigenMethod::Full, 0).unwrap();
            assert!(dense.values[2] - dense.values[1] > 1e-3, "test needs a gap");
            assert_same_fiedler_pair(&fiedler_pair(&aff, &norm, 9).unwrap(), &dense);
        }
    }

    /// `ours` has the dense decomposition's λ₂ (to 1e-9) and Fiedler vector, with
    /// the same sign convention (to 1e-4 per entry).
    fn assert_same_fiedler_pair(ours: &EigenPairs, dense: &EigenPairs) {
        assert!(
            (ours.values[1] - dense.values[1]).abs() < 1e-9,
            "λ2 {} vs {}",
            ours.values[1],
            dense.values[1]
        );
        let n = dense.vectors.nrows();
        let d: f64 = (0..n)
            .map(|i| ours.vectors[(i, 1)] * dense.vectors[(i, 1)])
            .sum();
        assert!(d.abs() > 1.0 - 1e-8, "vectors differ: |dot| = {}", d.abs());
        let err = (0..n)
            .map(|i| (ours.vectors[(i, 1)] - dense.vectors[(i, 1)]).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-4, "max entry error {err}");
    }

    #[test]
    fn sparse_fiedler_pair_matches_the_dense_decomposition() {
        use crate::spectral::affinity::sparse_affinity;
        use crate::spectral::params::SpectralParams;
        for (seed, n) in [(5u64, 240usize), (6, 420)] {
            let samples = crate::spectral::affinity::wandering_samples(seed, n);
            let sparse = sparse_affinity(&samples, &[], &SpectralParams::default());
            let aff = Affinity::Sparse(sparse.clone());
            let norm = DegreeNormalization::new(&aff);
            let dense = smallest_eigenpairs(&aff, &norm, 3, EigenMethod::Full, 0).unwrap();
            assert!(dense.values[2] - dense.values[1] > 1e-4, "test needs a gap");
            let ours = fiedler_pair_sparse(&sparse, &norm, 9).unwrap();
            assert_same_fiedler_pair(&ours, &dense);
            // Deterministic.
            let again = fiedler_pair_sparse(&sparse, &norm, 9).unwrap();
            assert!(again.vectors == ours.vectors);
        }
        let empty = SparseAffinity::from_triplets(4, Vec::new());
        let norm = DegreeNormalization::new(&Affinity::Sparse(empty.clone()));
        assert!(fiedler_pair_sparse(&empty, &norm, 1).is_err());
    }

    #[test]
    fn deterministic_and_unit_length() {
        let aff = blobs(4, 40);
        let norm = DegreeNormalization::new(&aff);
        let a = fiedler_pair(&aff, &norm, 3).unwrap();
        let b = fiedler_pair(&aff, &norm, 3).unwrap();
        assert_eq!(a.values, b.values);
        assert_eq!(a.vectors, b.vectors);
        let len: f64 = (0..aff.n()).map(|i| a.vectors[(i, 1)].powi(2)).sum();
        assert!((len - 1.0).abs() < 1e-12);
        let along: f64 = (0..aff.n())
            .map(|i| a.vectors[(i, 0)] * a.vectors[(i, 1)])
            .sum();
        assert!(along.abs() < 1e-12, "not orthogonal to D^1/2 1: {along}");
    }

    #[test]
    fn degenerate_graphs_are_errors_not_panics() {
        let empty = Affinity::Dense(Mat::zeros(5, 5));
        let norm = DegreeNormalization::new(&empty);
        assert!(fiedler_pair(&empty, &norm, 1).is_err());
        let one = Affinity::Dense(Mat::zeros(1, 1));
        assert!(fiedler_pair(&one, &DegreeNormalization::new(&one), 1).is_err());
        // Two nodes, one edge: λ2 = 2.
        let two = Affinity::Dense(Mat::from_fn(2, 2, |i, j| if i == j { 0.0 } else { 1.0 }));
        let p = fiedler_pair(&two, &DegreeNormalization::new(&two), 1).unwrap();
        assert!((p.values[1] - 2.0).abs() < 1e-12);
    }
}
