//! Spatio-temporal affinity between trajectory samples.
//!
//! For samples `i`, `j` with positions `x` and normalised times `τ`:
//!
//! ```text
//! W_ij = exp(-|x_i - x_j|² / (σ_i σ_j)) · exp(-(τ_i - τ_j)² / (2 σ_T²)),   W_ii = 0
//! ```
//!
//! * `τ` is the sample time mapped linearly onto `[0, 1]` over the samples
//!   being clustered ([`normalized_times`]); all samples at one instant get
//!   `τ = 0`.
//! * `σ_i` is the distance from sample `i` to its `N_S`-th nearest neighbour
//!   in space (self-tuning scales, Zelnik-Manor & Perona), floored at
//!   `min_sigma_s` ([`local_scales`]); with a global `σ_S`, `σ_i σ_j = σ_S²`.
//! * An [`EventLink`] between entities `a` and `b` at time `t` adds its
//!   importance to `W` between *one* sample of `a` and *one* sample of `b`:
//!   for each entity, the sample whose time is nearest `t` (ties: the earlier
//!   sample). That sample's time bin is taken to be half the entity's mean
//!   sample spacing on either side, so an event farther than that from every
//!   sample of an entity (outside the samples being clustered, or in a gap) is
//!   ignored. Events with non-finite time, or importance that is not finite
//!   and positive, are ignored too.
//!
//! Up to `dense_limit` samples the affinity is a dense [`Mat`]. Above it,
//! [`sparse_affinity`] keeps, for every sample, its `knn` strongest
//! neighbours among those inside the temporal band `|τ_i - τ_j| < 3 σ_T`,
//! symmetrised by union, plus the event links.
//!
//! Non-finite coordinates are read as 0 and non-finite times as the earliest
//! finite time, so no NaN reaches the eigensolvers.

use faer::sparse::{SparseColMat, Triplet};
use faer::Mat;
use serde::{Deserialize, Serialize};

use super::error::{Result, SpectralError};
use super::params::SpectralParams;
use super::scales::{dist2, scales_of};

/// One resampled trajectory point of an entity (robot or tracked object).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Entity id (robot or object).
    pub entity: u32,
    /// World x, metres.
    pub x: f64,
    /// World y, metres.
    pub y: f64,
    /// Time in seconds, any origin (only differences matter).
    pub t: f64,
}

/// An event (e.g. `SEESROBOT`, `SEESBOX`) linking entity `a` to entity `b`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EventLink {
    /// First entity.
    pub a: u32,
    /// Second entity.
    pub b: u32,
    /// Time of the event in seconds, same origin as [`Sample::t`].
    pub t: f64,
    /// Affinity added between the two entities' samples at `t` (default 1).
    pub importance: f64,
}

/// A symmetric sparse affinity in compressed-row form (sorted column indices,
/// no diagonal). Being symmetric, it is its own compressed-column form.
#[derive(Debug, Clone, PartialEq)]
pub struct SparseAffinity {
    n: usize,
    row_ptr: Vec<usize>,
    col_idx: Vec<usize>,
    values: Vec<f64>,
}

impl SparseAffinity {
    /// Builds from triplets `(row, col, value)`; duplicates are summed,
    /// diagonal, out-of-range and non-finite or non-positive entries dropped.
    /// The caller is responsible for symmetry.
    #[must_use]
    pub fn from_triplets(n: usize, mut entries: Vec<(usize, usize, f64)>) -> Self {
        entries.retain(|&(i, j, w)| i < n && j < n && i != j && w.is_finite() && w > 0.0);
        entries.sort_unstable_by_key(|e| (e.0, e.1));
        let mut row_ptr = vec![0usize; n + 1];
        let mut col_idx = Vec::with_capacity(entries.len());
        let mut values: Vec<f64> = Vec::with_capacity(entries.len());
        let mut last: Option<(usize, usize)> = None;
        for (i, j, w) in entries {
            if last == Some((i, j)) {
                if let Some(v) = values.last_mut() {
                    *v += w;
                }
                continue;
            }
            last = Some((i, j));
            row_ptr[i + 1] += 1;
            col_idx.push(j);
            values.push(w);
        }
        for i in 0..n {
            row_ptr[i + 1] += row_ptr[i];
        }
        Self {
            n,
            row_ptr,
            col_idx,
            values,
        }
    }

    /// Number of samples (rows).
    #[must_use]
    pub fn n(&self) -> usize {
        self.n
    }

    /// Number of stored off-diagonal entries (both triangles).
    #[must_use]
    pub fn nnz(&self) -> usize {
        self.values.len()
    }

    /// Column indices and values of row `i` (empty if out of range).
    #[must_use]
    pub fn row(&self, i: usize) -> (&[usize], &[f64]) {
        match (self.row_ptr.get(i), self.row_ptr.get(i + 1)) {
            (Some(&a), Some(&b)) => (&self.col_idx[a..b], &self.values[a..b]),
            _ => (&[], &[]),
        }
    }

    /// `W_ij`, zero if not stored.
    #[must_use]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        let (cols, vals) = self.row(i);
        cols.binary_search(&j).map_or(0.0, |p| vals[p])
    }

    /// All stored entries as faer triplets.
    #[must_use]
    pub fn triplets(&self) -> Vec<Triplet<usize, usize, f64>> {
        let mut out = Vec::with_capacity(self.nnz());
        for i in 0..self.n {
            let (cols, vals) = self.row(i);
            out.extend(
                cols.iter()
                    .zip(vals)
                    .map(|(&col, &val)| Triplet { row: i, col, val }),
            );
        }
        out
    }

    /// The same matrix as a faer sparse matrix.
    ///
    /// # Errors
    /// [`SpectralError::SparseCreation`] if faer rejects the structure (it
    /// does not for matrices built here) or runs out of memory.
    pub fn to_faer(&self) -> Result<SparseColMat<usize, f64>> {
        SparseColMat::try_new_from_triplets(self.n, self.n, &self.triplets())
            .map_err(|_| SpectralError::SparseCreation)
    }
}

/// An affinity matrix, dense or sparse; always symmetric with zero diagonal.
#[derive(Debug, Clone)]
pub enum Affinity {
    /// Dense `n × n` matrix.
    Dense(Mat<f64>),
    /// Sparse matrix, for large `n`.
    Sparse(SparseAffinity),
}

impl Affinity {
    /// Number of samples.
    #[must_use]
    pub fn n(&self) -> usize {
        match self {
            Self::Dense(m) => m.nrows(),
            Self::Sparse(s) => s.n(),
        }
    }

    /// Calls `f(j, W_ij)` for every (possibly zero, for dense) entry of row
    /// `i`; nothing if `i` is out of range.
    pub fn for_each_in_row(&self, i: usize, mut f: impl FnMut(usize, f64)) {
        match self {
            Self::Dense(m) => {
                if i < m.ncols() {
                    // Symmetric, so column i (contiguous) is row i.
                    for (j, &w) in m.col_as_slice(i).iter().enumerate() {
                        f(j, w);
                    }
                }
            }
            Self::Sparse(s) => {
                let (cols, vals) = s.row(i);
                for (&j, &w) in cols.iter().zip(vals) {
                    f(j, w);
                }
            }
        }
    }

    /// `W_ij`, zero when out of range.
    #[must_use]
    pub fn get(&self, i: usize, j: usize) -> f64 {
        match self {
            Self::Dense(m) => {
                if i < m.nrows() && j < m.ncols() {
                    m[(i, j)]
                } else {
                    0.0
                }
            }
            Self::Sparse(s) => s.get(i, j),
        }
    }

    /// Row sums `d_i = Σ_j W_ij`.
    #[must_use]
    pub fn degrees(&self) -> Vec<f64> {
        if let Self::Dense(m) = self {
            // Symmetric: row sums are column sums, and columns are contiguous.
            return (0..m.ncols())
                .map(|j| m.col_as_slice(j).iter().sum())
                .collect();
        }
        (0..self.n())
            .map(|i| {
                let mut d = 0.0;
                self.for_each_in_row(i, |_, w| d += w);
                d
            })
            .collect()
    }

    /// A dense copy.
    #[must_use]
    pub fn to_dense(&self) -> Mat<f64> {
        match self {
            Self::Dense(m) => m.clone(),
            Self::Sparse(s) => {
                let mut m = Mat::zeros(s.n(), s.n());
                for i in 0..s.n() {
                    let (cols, vals) = s.row(i);
                    for (&j, &w) in cols.iter().zip(vals) {
                        m[(i, j)] = w;
                    }
                }
                m
            }
        }
    }

    /// The principal submatrix on `nodes` (ascending, in range), in the same
    /// representation.
    pub(crate) fn restrict(&self, nodes: &[usize]) -> Self {
        match self {
            Self::Dense(m) => {
                let mut out = Mat::zeros(nodes.len(), nodes.len());
                for (b, &j) in nodes.iter().enumerate() {
                    let src = m.col_as_slice(j);
                    for (dst, &i) in out.col_as_slice_mut(b).iter_mut().zip(nodes) {
                        *dst = src[i];
                    }
                }
                Self::Dense(out)
            }
            Self::Sparse(s) => {
                let mut new_index = vec![usize::MAX; s.n()];
                for (k, &i) in nodes.iter().enumerate() {
                    if let Some(slot) = new_index.get_mut(i) {
                        *slot = k;
                    }
                }
                let mut entries = Vec::new();
                for (a, &i) in nodes.iter().enumerate() {
                    let (cols, vals) = s.row(i);
                    for (&j, &w) in cols.iter().zip(vals) {
                        let b = new_index[j];
                        if b != usize::MAX {
                            entries.push((a, b, w));
                        }
                    }
                }
                Self::Sparse(SparseAffinity::from_triplets(nodes.len(), entries))
            }
        }
    }
}

/// Sample times with non-finite values replaced by the earliest finite time
/// (0 if none is finite).
fn sanitized_times(samples: &[Sample]) -> Vec<f64> {
    let t_min = samples
        .iter()
        .map(|s| s.t)
        .filter(|t| t.is_finite())
        .fold(f64::INFINITY, f64::min);
    let t_min = if t_min.is_finite() { t_min } else { 0.0 };
    samples
        .iter()
        .map(|s| if s.t.is_finite() { s.t } else { t_min })
        .collect()
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

/// Times mapped linearly onto `[0, 1]` over `samples` (τ of the module doc);
/// all zeros when the samples span no time.
#[must_use]
pub fn normalized_times(samples: &[Sample]) -> Vec<f64> {
    let mut tau = sanitized_times(samples);
    let (lo, hi) = tau
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &t| {
            (lo.min(t), hi.max(t))
        });
    let span = hi - lo;
    for t in &mut tau {
        *t = if span.is_finite() && span > 0.0 {
            ((*t - lo) / span).clamp(0.0, 1.0)
        } else {
            0.0
        };
    }
    tau
}

/// Self-tuning local scales: `σ_i` = distance from sample `i` to its
/// `n_s`-th nearest neighbour in space (coinciding samples count, at
/// distance 0), or to its farthest one when there are fewer than `n_s`
/// others, floored at `min_sigma_s`.
#[must_use]
pub fn local_scales(samples: &[Sample], n_s: usize, min_sigma_s: f64) -> Vec<f64> {
    let xy: Vec<[f64; 2]> = samples
        .iter()
        .map(|s| [finite_or_zero(s.x), finite_or_zero(s.y)])
        .collect();
    scales_of(&xy, n_s.max(1), min_sigma_s)
}

/// Samples prepared for the kernel: sanitised positions, normalised times and
/// spatial scales.
struct Prepared {
    xy: Vec<[f64; 2]>,
    tau: Vec<f64>,
    sigma: Vec<f64>,
    inv_two_sigma_t2: f64,
}

impl Prepared {
    fn new(samples: &[Sample], p: &SpectralParams) -> Self {
        let xy: Vec<[f64; 2]> = samples
            .iter()
            .map(|s| [finite_or_zero(s.x), finite_or_zero(s.y)])
            .collect();
        let sigma = match p.sigma_s {
            Some(s) => vec![s.max(p.min_sigma_s); xy.len()],
            None => scales_of(&xy, p.n_s, p.min_sigma_s),
        };
        Self {
            xy,
            tau: normalized_times(samples),
            sigma,
            inv_two_sigma_t2: 1.0 / (2.0 * p.sigma_t * p.sigma_t),
        }
    }

    fn kernel(&self, i: usize, j: usize) -> f64 {
        weight(
            dist2(self.xy[i], self.xy[j]),
            self.sigma[i] * self.sigma[j],
            self.tau[i] - self.tau[j],
            self.inv_two_sigma_t2,
        )
    }

    /// `out[i - lo] = kernel(i, j)` for `i` in `lo..n`, in a loop the compiler
    /// vectorises.
    #[inline(always)]
    fn kernel_column(&self, j: usize, lo: usize, out: &mut Vec<f64>) {
        let [xj, yj] = self.xy[j];
        let (tj, sj) = (self.tau[j], self.sigma[j]);
        let c = self.inv_two_sigma_t2;
        out.clear();
        out.resize(self.xy.len().saturating_sub(lo), 0.0);
        // A plain loop over slices (no iterator adapters), so that it inlines into
        // a caller compiled for wider vectors and vectorises there.
        let (xy, tau, sigma) = (&self.xy[lo..], &self.tau[lo..], &self.sigma[lo..]);
        for k in 0..out.len() {
            let [x, y] = xy[k];
            let (dx, dy) = (x - xj, y - yj);
            out[k] = weight(dx * dx + dy * dy, sigma[k] * sj, tau[k] - tj, c);
        }
    }
}

/// Kernel values below this are 0. They are far below every edge the clustering
/// sees ([`EDGE_EPS`](super::ncut::EDGE_EPS)), and kept they would fill a Cholesky
/// factor with products of products of them: subnormal numbers, which x86 CPUs
/// compute some hundred times slower than normal ones.
pub const KERNEL_FLOOR: f64 = 1e-12;

/// The kernel `exp(-d² / (σ_i σ_j) - Δτ² / (2 σ_T²))` from its parts
/// (`c = 1 / (2 σ_T²)`), 0 where it is not finite or below [`KERNEL_FLOOR`].
#[inline(always)]
fn weight(d2: f64, sigma_ij: f64, dt: f64, c: f64) -> f64 {
    let w = exp_neg(d2 / sigma_ij + dt * dt * c);
    if w.is_finite() && w >= KERNEL_FLOOR {
        w
    } else {
        0.0
    }
}

/// `e^{-x}` for `x ≥ 0` (and NaN for NaN), to within 2 ulp of the correctly rounded
/// value, in straight-line code that vectorises: `x` is split as `k ln 2 + r` with
/// `|r| ≤ ln 2 / 2`, `e^{-r}` is a degree-13 Taylor polynomial (truncation below
/// 1e-17) and `2^{-k}` is built from its exponent bits. Results below `e^{-708}` (the
/// smallest normal number's order) flush to 0: affinities that small are far below
/// any edge the clustering can see.
#[inline(always)]
pub(crate) fn exp_neg(x: f64) -> f64 {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // ln 2 split so that k · LN2_HI is exact for |k| < 2^20.
    const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    // 1.5 × 2^52: adding it rounds to an integer, which then sits in the low
    // mantissa bits (no `floor` call, which baseline x86-64 does not vectorise).
    const ROUND: f64 = 6_755_399_441_055_744.0;
    let big = x.is_nan() || x > 708.0;
    let x = x.min(708.0);
    let t = x * LOG2E + ROUND;
    let k = t - ROUND;
    let ki = (t.to_bits() as i64).wrapping_sub(ROUND.to_bits() as i64);
    let r = (k * LN2_HI - x) + k * LN2_LO; // -x - (-k ln 2) = r, |r| ≤ ln2/2
                                           // Horner for Σ r^n / n!, n = 0..=13.
    let mut p = 1.0 / 6_227_020_800.0;
    p = p * r + 1.0 / 479_001_600.0;
    p = p * r + 1.0 / 39_916_800.0;
    p = p * r + 1.0 / 3_628_800.0;
    p = p * r + 1.0 / 362_880.0;
    p = p * r + 1.0 / 40_320.0;
    p = p * r + 1.0 / 5_040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    // 2^{-k}, k in [0, 1022] here.
    let scale = f64::from_bits((1023i64.wrapping_sub(ki) as u64) << 52);
    if big {
        0.0
    } else {
        p * scale
    }
}

/// For each event, the pair of samples it links (see the module doc) and its
/// importance.
fn event_pairs(samples: &[Sample], events: &[EventLink]) -> Vec<(usize, usize, f64)> {
    let n = samples.len();
    if events.is_empty() || n < 2 {
        return Vec::new();
    }
    let times = sanitized_times(samples);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by(|&i, &j| {
        samples[i]
            .entity
            .cmp(&samples[j].entity)
            .then(times[i].total_cmp(&times[j]))
            .then(i.cmp(&j))
    });
    let half_spacing = |first: usize, last: usize, count: usize| {
        let span = times[last] - times[first];
        (count > 1 && span > 0.0).then(|| 0.5 * span / (count - 1) as f64)
    };
    // Fallback bin for an entity with a single sample (or a single
    // instant): half the mean spacing of all samples.
    let global_h = {
        let lo = times.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = times.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let span = hi - lo;
        (span > 0.0).then(|| 0.5 * span / (n - 1) as f64)
    };
    // (entity, start, end, tolerance) over `order`.
    let mut groups: Vec<(u32, usize, usize, f64)> = Vec::new();
    let mut start = 0;
    for end in 1..=n {
        if end == n || samples[order[end]].entity != samples[order[start]].entity {
            let h = half_spacing(order[start], order[end - 1], end - start)
                .or(global_h)
                .unwrap_or(f64::INFINITY);
            groups.push((samples[order[start]].entity, start, end, h));
            start = end;
        }
    }
    let nearest = |entity: u32, t: f64| -> Option<usize> {
        let g = groups.binary_search_by_key(&entity, |g| g.0).ok()?;
        let (_, s, e, h) = groups[g];
        let members = &order[s..e];
        let p = members.partition_point(|&i| times[i] < t);
        let before = p.checked_sub(1).map(|q| members[q]);
        let after = members.get(p).copied();
        let best = match (before, after) {
            (Some(b), Some(a)) => {
                if t - times[b] <= times[a] - t {
                    b
                } else {
                    a
                }
            }
            (Some(b), None) => b,
            (None, Some(a)) => a,
            (None, None) => return None,
        };
        ((times[best] - t).abs() <= h).then_some(best)
    };
    events
        .iter()
        .filter(|ev| ev.t.is_finite() && ev.importance.is_finite() && ev.importance > 0.0)
        .filter_map(|ev| {
            let ia = nearest(ev.a, ev.t)?;
            let ib = nearest(ev.b, ev.t)?;
            (ia != ib).then_some((ia, ib, ev.importance))
        })
        .collect()
}

/// Fills the kernel part of a dense affinity, compiled for the widest vector unit
/// the CPU has (pulp picks at run time). Every path does the same operations in the
/// same order, with no fused multiply-add, so the values do not depend on the machine.
struct KernelFill<'a> {
    prep: &'a Prepared,
    w: &'a mut Mat<f64>,
}

impl pulp::WithSimd for KernelFill<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _simd: S) {
        let n = self.w.nrows();
        let mut col = Vec::with_capacity(n);
        for j in 0..n {
            self.prep.kernel_column(j, j + 1, &mut col);
            for (k, &v) in col.iter().enumerate() {
                let i = j + 1 + k;
                self.w[(i, j)] = v;
                self.w[(j, i)] = v;
            }
        }
    }
}

/// Dense affinity of `samples` (see the module doc), whatever their number.
#[must_use]
pub fn dense_affinity(
    samples: &[Sample],
    events: &[EventLink],
    params: &SpectralParams,
) -> Mat<f64> {
    let p = params.sanitized();
    let n = samples.len();
    let prep = Prepared::new(samples, &p);
    let mut w = Mat::zeros(n, n);
    pulp::Arch::new().dispatch(KernelFill {
        prep: &prep,
        w: &mut w,
    });
    for (a, b, imp) in event_pairs(samples, events) {
        w[(a, b)] += imp;
        w[(b, a)] += imp;
    }
    w
}

/// Sparse affinity of `samples`: for every sample its `knn` strongest
/// neighbours inside the temporal band `|τ_i - τ_j| < 3 σ_T` (ties: lower
/// index), symmetrised by union, plus the event links. An event between a
/// pair that was not kept stores just its importance (the dropped kernel
/// value is below every kept neighbour's); events may fall outside the band.
#[must_use]
pub fn sparse_affinity(
    samples: &[Sample],
    events: &[EventLink],
    params: &SpectralParams,
) -> SparseAffinity {
    let p = params.sanitized();
    let n = samples.len();
    let prep = Prepared::new(samples, &p);
    let band = 3.0 * p.sigma_t;
    let mut by_tau: Vec<usize> = (0..n).collect();
    by_tau.sort_unstable_by(|&a, &b| prep.tau[a].total_cmp(&prep.tau[b]).then(a.cmp(&b)));
    let knn = p.knn;
    let mut knn_edges: Vec<(usize, usize, f64)> = Vec::with_capacity(2 * n * knn.min(n));
    let mut cand: Vec<(f64, usize)> = Vec::new();
    let (mut lo, mut hi) = (0usize, 0usize);
    for &i in &by_tau {
        let ti = prep.tau[i];
        while lo < n && prep.tau[by_tau[lo]] <= ti - band {
            lo += 1;
        }
        while hi < n && prep.tau[by_tau[hi]] < ti + band {
            hi += 1;
        }
        cand.clear();
        for &j in &by_tau[lo..hi] {
            if j != i {
                let w = prep.kernel(i, j);
                if w > 0.0 {
                    cand.push((w, j));
                }
            }
        }
        let strongest =
            |a: &(f64, usize), b: &(f64, usize)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
        if cand.len() > knn {
            cand.select_nth_unstable_by(knn - 1, strongest);
            cand.truncate(knn);
        }
        for &(w, j) in &cand {
            knn_edges.push((i.min(j), i.max(j), w));
        }
    }
    // The kernel is exactly symmetric, so an edge chosen from both ends has
    // the same value twice: keep it once (union), unlike events, which add.
    knn_edges.sort_unstable_by_key(|e| (e.0, e.1));
    knn_edges.dedup_by_key(|e| (e.0, e.1));
    let events = event_pairs(samples, events);
    let mut entries = Vec::with_capacity(2 * (knn_edges.len() + events.len()));
    for (a, b, w) in knn_edges.into_iter().chain(events) {
        entries.push((a, b, w));
        entries.push((b, a, w));
    }
    SparseAffinity::from_triplets(n, entries)
}

/// Test samples: three entities wandering in overlapping areas, one sample each per
/// unit of time — a connected graph with a non-trivial spectrum.
#[cfg(test)]
pub(crate) fn wandering_samples(seed: u64, n: usize) -> Vec<Sample> {
    let mut rng = jointplan_schemas::rng::SplitMix64::new(seed);
    (0..n)
        .map(|i| {
            let e = (i % 3) as u32;
            Sample {
                entity: e,
                x: f64::from(e) * 2.0 + rng.next_f64() * 3.0,
                y: rng.next_f64() * 3.0,
                t: (i / 3) as f64,
            }
        })
        .collect()
}

/// Dense affinity up to `params.dense_limit` samples, sparse above.
#[must_use]
pub fn build_affinity(
    samples: &[Sample],
    events: &[EventLink],
    params: &SpectralParams,
) -> Affinity {
    if samples.len() <= params.dense_limit {
        Affinity::Dense(dense_affinity(samples, events, params))
    } else {
        Affinity::Sparse(sparse_affinity(samples, events, params))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_neg_matches_libm() {
        let mut worst: f64 = 0.0;
        for i in 0..2_000_000u32 {
            let x = f64::from(i) * 708.0 / 2_000_000.0;
            let want = (-x).exp();
            let got = exp_neg(x);
            worst = worst.max(((got - want) / want).abs());
        }
        assert!(worst < 4.5e-16, "worst relative error {worst:e}");
        assert_eq!(exp_neg(0.0), 1.0);
        assert_eq!(exp_neg(709.0), 0.0);
        assert_eq!(exp_neg(f64::INFINITY), 0.0);
        assert_eq!(exp_neg(f64::NAN), 0.0);
    }

    fn s(entity: u32, x: f64, y: f64, t: f64) -> Sample {
        Sample { entity, x, y, t }
    }

    #[test]
    fn kernel_values_below_the_floor_are_zero() {
        // Two entities drifting apart: their kernel values sweep from 1 down through
        // every order of magnitude, so both sides of the floor occur.
        let samples: Vec<Sample> = (0..120)
            .flat_map(|i| {
                let t = f64::from(i);
                [s(0, 0.0, 0.0, t), s(1, t * t * 0.01, 0.0, t)]
            })
            .collect();
        let w = dense_affinity(&samples, &[], &SpectralParams::default());
        let (mut zero, mut kept) = (0, 0);
        for j in 0..w.ncols() {
            for i in 0..w.nrows() {
                let v = w[(i, j)];
                if i == j || v == 0.0 {
                    zero += 1;
                } else {
                    assert!(v >= KERNEL_FLOOR, "w[{i},{j}] = {v:e} below the floor");
                    kept += 1;
                }
            }
        }
        assert!(
            zero > w.nrows() && kept > w.nrows(),
            "{zero} zeros, {kept} kept"
        );
    }

    #[test]
    fn normalized_times_span_unit_interval() {
        let v = normalized_times(&[
            s(0, 0.0, 0.0, 10.0),
            s(0, 0.0, 0.0, 30.0),
            s(1, 0.0, 0.0, 20.0),
        ]);
        assert_eq!(v, vec![0.0, 1.0, 0.5]);
        assert_eq!(normalized_times(&[s(0, 0.0, 0.0, 5.0); 3]), vec![0.0; 3]);
        assert!(normalized_times(&[]).is_empty());
    }

    #[test]
    fn local_scales_match_brute_force() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(3);
        let mut samples: Vec<Sample> = (0..200)
            .map(|i| s(0, rng.next_f64() * 10.0, rng.next_f64(), i as f64))
            .collect();
        // A vertical stretch, so both sweep axes are exercised.
        samples.extend((0..50).map(|i| s(1, 3.0, rng.next_f64() * 40.0, i as f64)));
        samples.push(samples[7]);
        for set in [&samples[..200], &samples[200..], &samples[..]] {
            for k in [1, 8, 60, 300] {
                let fast = local_scales(set, k, 1e-9);
                for (i, a) in set.iter().enumerate() {
                    let mut d: Vec<f64> = set
                        .iter()
                        .enumerate()
                        .filter(|&(j, _)| j != i)
                        .map(|(_, b)| ((a.x - b.x).powi(2) + (a.y - b.y).powi(2)).sqrt())
                        .collect();
                    d.sort_by(f64::total_cmp);
                    let want = d[(k - 1).min(d.len() - 1)].max(1e-9);
                    assert!((fast[i] - want).abs() < 1e-12, "k={k} i={i}");
                }
            }
        }
        assert_eq!(local_scales(&[s(0, 1.0, 1.0, 0.0)], 8, 0.5), vec![0.5]);
        assert_eq!(
            local_scales(&[s(0, 1.0, 1.0, 0.0); 4], 8, 0.25),
            vec![0.25; 4]
        );
    }

    #[test]
    fn dense_affinity_formula_symmetry_and_events() {
        let samples = [
            s(0, 0.0, 0.0, 0.0),
            s(0, 1.0, 0.0, 1.0),
            s(1, 0.0, 1.0, 0.0),
            s(1, 1.0, 1.0, 1.0),
        ];
        let p = SpectralParams {
            sigma_s: Some(2.0),
            ..SpectralParams::default()
        };
        let w = dense_affinity(&samples, &[], &p);
        for i in 0..4 {
            assert_eq!(w[(i, i)], 0.0);
            for j in 0..4 {
                assert_eq!(w[(i, j)], w[(j, i)]);
            }
        }
        // Samples 0 and 1: distance 1, Δτ = 1.
        let want = (-1.0f64 / 4.0).exp() * (-1.0f64 / (2.0 * 0.01)).exp();
        assert!((w[(0, 1)] - want).abs() < 1e-15);
        // An event at t = 0.9 links entity 0's sample at t = 1 with entity
        // 1's sample at t = 1; one at t = 7 is outside both bins.
        let ev = [
            EventLink {
                a: 0,
                b: 1,
                t: 0.9,
                importance: 1.0,
            },
            EventLink {
                a: 0,
                b: 1,
                t: 7.0,
                importance: 1.0,
            },
            EventLink {
                a: 0,
                b: 9,
                t: 0.0,
                importance: 1.0,
            },
        ];
        let we = dense_affinity(&samples, &ev, &p);
        assert!((we[(1, 3)] - w[(1, 3)] - 1.0).abs() < 1e-15);
        assert!((we[(3, 1)] - w[(3, 1)] - 1.0).abs() < 1e-15);
        let added: f64 = (0..4)
            .flat_map(|i| (0..4).map(move |j| (i, j)))
            .map(|(i, j)| we[(i, j)] - w[(i, j)])
            .sum();
        assert!((added - 2.0).abs() < 1e-12);
    }

    #[test]
    fn sparse_matches_dense_on_band_and_is_symmetric() {
        let mut rng = jointplan_schemas::rng::SplitMix64::new(11);
        let samples: Vec<Sample> = (0..120)
            .map(|i| {
                s(
                    (i % 3) as u32,
                    rng.next_f64() * 5.0,
                    rng.next_f64() * 5.0,
                    (i / 3) as f64,
                )
            })
            .collect();
        let events = [EventLink {
            a: 0,
            b: 2,
            t: 20.0,
            importance: 1.0,
        }];
        let p = SpectralParams {
            knn: 10,
            ..SpectralParams::default()
        };
        let dense = dense_affinity(&samples, &events, &p);
        let sparse = sparse_affinity(&samples, &events, &p);
        let tau = normalized_times(&samples);
        assert!(sparse.nnz() > 0);
        for i in 0..samples.len() {
            let (cols, vals) = sparse.row(i);
            assert!(cols.len() >= 10);
            for (&j, &v) in cols.iter().zip(vals) {
                assert_eq!(sparse.get(j, i), v);
                let is_event = dense[(i, j)] > 1.0;
                if is_event {
                    // The kernel part is there only if the pair was kept.
                    assert!((dense[(i, j)] - v).abs() < 1e-14 || (v - 1.0).abs() < 1e-15);
                } else {
                    assert!((dense[(i, j)] - v).abs() < 1e-14);
                    assert!((tau[i] - tau[j]).abs() < 0.3);
                }
            }
        }
        let f = sparse.to_faer().unwrap();
        assert_eq!(f.compute_nnz(), sparse.nnz());
    }

    #[test]
    fn degenerate_inputs_do_not_produce_nan() {
        let samples = [
            s(0, f64::NAN, 0.0, f64::INFINITY),
            s(0, 0.0, 0.0, 0.0),
            s(0, 0.0, 0.0, 0.0),
        ];
        let ev = [EventLink {
            a: 0,
            b: 0,
            t: f64::NAN,
            importance: f64::INFINITY,
        }];
        let w = dense_affinity(&samples, &ev, &SpectralParams::default());
        assert!(w.col_iter().all(|c| c.iter().all(|v| v.is_finite())));
        assert_eq!(
            dense_affinity(&[], &[], &SpectralParams::default()).nrows(),
            0
        );
        assert_eq!(sparse_affinity(&[], &[], &SpectralParams::default()).n(), 0);
    }
}
