//! Degree normalisation: `N = D^{-1/2} W D^{-1/2}` and `L_sym = I - N`.
//!
//! A node of degree 0 (or of non-finite degree) is *isolated*: it gets
//! `D^{-1/2}_ii = 0` and `N_ii = 1`, i.e. a self-loop, so `L_sym` has a zero
//! row there and the node is its own connected component with eigenvalue 0
//! and eigenvector `e_i`, as for any other component. No NaN arises.
//! The eigenvalues of `N` lie in `[-1, 1]`, those of `L_sym` in `[0, 2]`.

use faer::dyn_stack::{MemStack, StackReq};
use faer::linalg::matmul::matmul;
use faer::matrix_free::LinOp;
use faer::reborrow::ReborrowMut;
use faer::{Accum, Mat, MatMut, MatRef, Par};

use super::affinity::Affinity;
use super::error::{Result, SpectralError};

/// Degrees `d_i = Σ_j W_ij` and the scaling `D^{-1/2}` (0 for isolated nodes).
#[derive(Debug, Clone, PartialEq)]
pub struct DegreeNormalization {
    /// Row sums of the affinity.
    pub degrees: Vec<f64>,
    /// `1 / sqrt(d_i)`, or 0 for an isolated node.
    pub inv_sqrt_degrees: Vec<f64>,
}

impl DegreeNormalization {
    /// Degrees of `aff`.
    #[must_use]
    pub fn new(aff: &Affinity) -> Self {
        Self::from_degrees(aff.degrees())
    }

    /// From precomputed row sums.
    #[must_use]
    pub fn from_degrees(degrees: Vec<f64>) -> Self {
        let inv_sqrt_degrees = degrees
            .iter()
            .map(|&d| {
                let s = 1.0 / d.sqrt();
                if d > 0.0 && s.is_finite() {
                    s
                } else {
                    0.0
                }
            })
            .collect();
        Self {
            degrees,
            inv_sqrt_degrees,
        }
    }

    /// Whether node `i` has no (finite, positive) degree; out of range counts
    /// as isolated.
    #[must_use]
    pub fn is_isolated(&self, i: usize) -> bool {
        self.inv_sqrt_degrees.get(i).is_none_or(|&s| s == 0.0)
    }

    /// `vol(V) = Σ_i d_i`.
    #[must_use]
    pub fn volume(&self) -> f64 {
        self.degrees.iter().sum()
    }

    /// `D^{1/2} 1`, normalised: the eigenvector of `L_sym` for eigenvalue 0
    /// of a connected graph.
    #[must_use]
    pub fn trivial_eigenvector(&self) -> Vec<f64> {
        let mut v: Vec<f64> = self.degrees.iter().map(|&d| d.max(0.0).sqrt()).collect();
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 0.0 {
            v.iter_mut().for_each(|x| *x /= norm);
        }
        v
    }
}

/// Dense `N = D^{-1/2} W D^{-1/2}` (with `N_ii = 1` for isolated nodes).
#[must_use]
pub fn normalized_affinity(aff: &Affinity, norm: &DegreeNormalization) -> Mat<f64> {
    let n = aff.n();
    let s = &norm.inv_sqrt_degrees;
    let mut m = Mat::zeros(n, n);
    if let Affinity::Dense(w) = aff {
        if s.len() == n {
            // Symmetric: fill column by column from W's contiguous columns.
            for j in 0..n {
                let col = m.col_as_slice_mut(j);
                if norm.is_isolated(j) {
                    col[j] = 1.0;
                    continue;
                }
                let sj = s[j];
                for ((out, &wij), &si) in col.iter_mut().zip(w.col_as_slice(j)).zip(s) {
                    *out = si * wij * sj;
                }
                col[j] = 0.0;
            }
            return m;
        }
    }
    for i in 0..n {
        if norm.is_isolated(i) {
            m[(i, i)] = 1.0;
            continue;
        }
        aff.for_each_in_row(i, |j, w| {
            if j != i && s[j] != 0.0 {
                m[(i, j)] = s[i] * w * s[j];
            }
        });
    }
    m
}

/// Dense `L_sym = I - D^{-1/2} W D^{-1/2}` (zero row for isolated nodes).
#[must_use]
pub fn normalized_laplacian(aff: &Affinity, norm: &DegreeNormalization) -> Mat<f64> {
    let mut l = normalized_affinity(aff, norm);
    let n = l.nrows();
    for j in 0..n {
        for v in l.col_as_slice_mut(j) {
            *v = -*v;
        }
        l[(j, j)] += 1.0;
    }
    l
}

/// [`normalized_laplacian`] of a dense affinity given as a matrix view.
///
/// # Errors
/// [`SpectralError::NotSquare`] unless `w` is square.
pub fn normalized_laplacian_of(w: MatRef<'_, f64>) -> Result<Mat<f64>> {
    if w.nrows() != w.ncols() {
        return Err(SpectralError::NotSquare {
            nrows: w.nrows(),
            ncols: w.ncols(),
        });
    }
    let aff = Affinity::Dense(w.to_owned());
    Ok(normalized_laplacian(&aff, &DegreeNormalization::new(&aff)))
}

/// The matrix-free operator `x ↦ α x + β N x`, for faer's partial
/// eigensolver. With `α = β = 1/2` its spectrum is `(1 + spec N) / 2 ⊂
/// [0, 1]`, so "largest magnitude" (what Krylov–Schur finds) means "largest",
/// i.e. the smallest eigenvalues of `L_sym`.
#[derive(Debug, Clone, Copy)]
pub struct NormalizedOperator<'a> {
    aff: &'a Affinity,
    norm: &'a DegreeNormalization,
    alpha: f64,
    beta: f64,
}

impl<'a> NormalizedOperator<'a> {
    /// `x ↦ alpha x + beta N x` over `aff`, whose degrees are in `norm`.
    ///
    /// # Errors
    /// [`SpectralError::NotSquare`] if `norm` was computed for another size.
    pub fn new(
        aff: &'a Affinity,
        norm: &'a DegreeNormalization,
        alpha: f64,
        beta: f64,
    ) -> Result<Self> {
        if norm.inv_sqrt_degrees.len() != aff.n() {
            return Err(SpectralError::NotSquare {
                nrows: aff.n(),
                ncols: norm.inv_sqrt_degrees.len(),
            });
        }
        Ok(Self {
            aff,
            norm,
            alpha,
            beta,
        })
    }
}

impl LinOp<f64> for NormalizedOperator<'_> {
    fn apply_scratch(&self, _rhs_ncols: usize, _par: Par) -> StackReq {
        StackReq::EMPTY
    }

    fn nrows(&self) -> usize {
        self.aff.n()
    }

    fn ncols(&self) -> usize {
        self.aff.n()
    }

    fn apply(&self, out: MatMut<'_, f64>, rhs: MatRef<'_, f64>, par: Par, _stack: &mut MemStack) {
        let n = self.aff.n();
        let cols = rhs.ncols().min(out.ncols());
        if rhs.nrows() != n || out.nrows() != n {
            return;
        }
        let s = &self.norm.inv_sqrt_degrees;
        let mut out = out;
        // scaled = D^{-1/2} x
        let scaled = Mat::<f64>::from_fn(n, cols, |i, j| s[i] * rhs[(i, j)]);
        match self.aff {
            Affinity::Dense(w) => matmul(
                out.rb_mut().subcols_mut(0, cols),
                Accum::Replace,
                w.as_ref(),
                scaled.as_ref(),
                1.0,
                par,
            ),
            Affinity::Sparse(sp) => {
                for j in 0..cols {
                    let x = scaled.col_as_slice(j);
                    for i in 0..n {
                        let (idx, vals) = sp.row(i);
                        out[(i, j)] = idx.iter().zip(vals).map(|(&c, &w)| w * x[c]).sum();
                    }
                }
            }
        }
        for j in 0..cols {
            for (i, &si) in s.iter().enumerate() {
                let x = rhs[(i, j)];
                // Isolated nodes (s_i = 0) carry the self-loop N_ii = 1.
                let nx = if si == 0.0 { x } else { si * out[(i, j)] };
                out[(i, j)] = self.alpha * x + self.beta * nx;
            }
        }
    }

    fn conj_apply(
        &self,
        out: MatMut<'_, f64>,
        rhs: MatRef<'_, f64>,
        par: Par,
        stack: &mut MemStack,
    ) {
        // Real and symmetric: the conjugate is the operator itself.
        self.apply(out, rhs, par, stack);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spectral::affinity::{dense_affinity, sparse_affinity, Sample};
    use crate::spectral::params::SpectralParams;

    fn blob_samples(n: usize, seed: u64) -> Vec<Sample> {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(seed);
        (0..n)
            .map(|i| Sample {
                entity: (i % 2) as u32,
                x: rng.next_f64(),
                y: rng.next_f64(),
                t: i as f64,
            })
            .collect()
    }

    #[test]
    fn laplacian_has_zero_eigenvalue_with_sqrt_degree_vector() {
        let aff = Affinity::Dense(dense_affinity(
            &blob_samples(40, 1),
            &[],
            &SpectralParams::default(),
        ));
        let norm = DegreeNormalization::new(&aff);
        let l = normalized_laplacian(&aff, &norm);
        let v = norm.trivial_eigenvector();
        for i in 0..40 {
            let lv: f64 = (0..40).map(|j| l[(i, j)] * v[j]).sum();
            assert!(lv.abs() < 1e-12, "(L v)_{i} = {lv}");
            // Symmetric, unit diagonal, non-positive off-diagonal.
            assert!((l[(i, i)] - 1.0).abs() < 1e-15);
            for j in 0..40 {
                assert!((l[(i, j)] - l[(j, i)]).abs() < 1e-15);
                assert!(i == j || l[(i, j)] <= 0.0);
            }
        }
        // All eigenvalues in [0, 2].
        let ev = nalgebra::DMatrix::from_fn(40, 40, |i, j| l[(i, j)]).symmetric_eigenvalues();
        assert!(ev.iter().all(|&e| (-1e-12..=2.0 + 1e-12).contains(&e)));
        assert!(ev.iter().any(|&e| e.abs() < 1e-12));
    }

    #[test]
    fn isolated_nodes_are_their_own_component() {
        let mut w = Mat::<f64>::zeros(3, 3);
        w[(0, 1)] = 2.0;
        w[(1, 0)] = 2.0;
        let l = normalized_laplacian_of(w.as_ref()).unwrap();
        assert!(l.col_iter().all(|c| c.iter().all(|v| v.is_finite())));
        assert_eq!(l[(2, 2)], 0.0);
        assert_eq!(l[(0, 2)], 0.0);
        assert!((l[(0, 1)] + 1.0).abs() < 1e-15);
        assert!(normalized_laplacian_of(Mat::<f64>::zeros(2, 3).as_ref()).is_err());
        let empty = normalized_laplacian_of(Mat::<f64>::zeros(0, 0).as_ref()).unwrap();
        assert_eq!(empty.nrows(), 0);
    }

    #[test]
    fn operator_matches_dense_product() {
        let samples = blob_samples(60, 5);
        let p = SpectralParams {
            knn: 6,
            ..SpectralParams::default()
        };
        for aff in [
            Affinity::Dense(dense_affinity(&samples, &[], &p)),
            Affinity::Sparse(sparse_affinity(&samples, &[], &p)),
        ] {
            let norm = DegreeNormalization::new(&aff);
            let n_dense = normalized_affinity(&aff, &norm);
            let op = NormalizedOperator::new(&aff, &norm, 0.5, 0.5).unwrap();
            let x = Mat::from_fn(60, 2, |i, j| (i as f64 * 0.37 + j as f64).sin());
            let mut y = Mat::zeros(60, 2);
            let mut mem = faer::dyn_stack::MemBuffer::new(StackReq::EMPTY);
            op.apply(y.as_mut(), x.as_ref(), Par::Seq, MemStack::new(&mut mem));
            let want = (&n_dense * &x) * faer::Scale(0.5) + &x * faer::Scale(0.5);
            assert!((&y - &want).norm_max() < 1e-13);
        }
    }
}
