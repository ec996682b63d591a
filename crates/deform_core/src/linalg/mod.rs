//! Sparse symmetric matrices with a fixed pattern, and their Cholesky factorization on faer,
//! split by lifetime:
//!
//! * [`SymmetricPattern`]: the lower triangle's structure, built once per topology;
//! * [`SymbolicCholesky`]: the fill-reducing ordering and the factor's structure, once per pattern
//!   (shared through an `Arc`, so every numeric factor of the same pattern reuses it);
//! * [`CholeskyFactor`]: the numeric factor, once per set of matrix values; for a system with
//!   held unknowns ([`HeldSystem`], ARAP's handles), of the free unknowns' block alone
//!   ([`CholeskyFactor::of_principal`], with an ordering of its own per held set);
//! * [`CholeskyFactor::solve_in_place`]: back-substitution into the caller's right-hand sides with a
//!   caller-owned scratch buffer, allocating nothing; on two threads by halves of the factor
//!   ([`CholeskyFactor::solve_permuted_parallel`]; how the factor is kept and split is in
//!   `layout.rs`);
//! * rows changed after factorization, once per held set that adds or frees a few
//!   (`changed_rows.rs`): a factor solves the system with more of its rows held, or with rows it
//!   does not have freed into it, through an exact correction between its forward and backward
//!   substitutions (the Schur complements of the bordered system on those rows), with no new
//!   factorization.

use std::sync::Arc;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{LltError, LltRegularization};
use faer::sparse::linalg::cholesky::supernodal::SupernodalLltRef;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholesky as FaerSymbolic, SymbolicCholeskyRaw,
    SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Par, Side};
use glam::DVec3;
use thiserror::Error;

mod changed_rows;
mod dense;
mod layout;

pub(crate) use changed_rows::{ChangedRows, FreedRows};
pub(crate) use dense::{cholesky_in_place, cholesky_solve_in_place};
use layout::FactorLayout;

/// A failure of the sparse linear algebra.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum LinalgError {
    /// The matrix is not positive definite: the pivot at position `index` of the elimination
    /// order vanished or went negative. For a Laplacian this means a connected component has no
    /// constraint.
    #[error("the matrix is not positive definite (pivot at row {index} in elimination order)")]
    NotPositiveDefinite {
        /// Where elimination broke down.
        index: usize,
    },
    /// faer could not allocate or index the factorization.
    #[error("sparse factorization failed: {0}")]
    Factorization(String),
    /// A row given (held, say) is not a row of the matrix.
    #[error("row {row} is out of range: the matrix has {dim} rows")]
    RowOutOfRange {
        /// The row given.
        row: usize,
        /// The matrix dimension.
        dim: usize,
    },
    /// A row is held twice.
    #[error("row {row} is held twice")]
    HeldTwice {
        /// The row given twice.
        row: usize,
    },
    /// A row selection does not match the pattern's dimension.
    #[error("expected a choice for each of the {expected} rows, got {found}")]
    RowCountMismatch {
        /// The pattern's dimension.
        expected: usize,
        /// Number given.
        found: usize,
    },
    /// A value buffer does not match the pattern.
    #[error("expected {expected} matrix values, got {found}")]
    ValueCountMismatch {
        /// Number of structural non-zeros in the pattern.
        expected: usize,
        /// Number given.
        found: usize,
    },
}

/// How many threads a factorization or solve may use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Parallelism {
    /// One thread.
    #[default]
    Sequential,
    /// The global rayon pool, with up to this many threads (0 means all of it).
    Rayon(usize),
}

impl Parallelism {
    pub(crate) fn faer(self) -> Par {
        match self {
            Parallelism::Sequential => Par::Seq,
            Parallelism::Rayon(0) => Par::rayon(0),
            Parallelism::Rayon(n) => Par::rayon(n),
        }
    }

    /// Every core this process may run on: the global rayon pool, or one thread when the
    /// process may use only one core (its CPU affinity, or its cgroup quota, as
    /// `std::thread::available_parallelism` reads them), so that a split solve does not
    /// oversubscribe a single core.
    pub fn available() -> Self {
        match std::thread::available_parallelism() {
            Ok(n) if n.get() > 1 => Parallelism::Rayon(0),
            _ => Parallelism::Sequential,
        }
    }

    /// Whether loops over vertices should use rayon.
    pub fn is_parallel(self) -> bool {
        !matches!(self, Parallelism::Sequential)
    }
}

/// The lower triangle (with the full diagonal) of a symmetric `n × n` sparse matrix, in
/// compressed columns with sorted rows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SymmetricPattern {
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
}

impl SymmetricPattern {
    /// The pattern with the diagonal and the given off-diagonal pairs (either order, duplicates
    /// allowed; `i == j` pairs are ignored).
    pub fn from_pairs(n: usize, pairs: impl IntoIterator<Item = (u32, u32)>) -> Self {
        let mut entries: Vec<(usize, usize)> = (0..n).map(|i| (i, i)).collect();
        for (a, b) in pairs {
            let (a, b) = (a as usize, b as usize);
            if a != b {
                // column = smaller index, row = larger: lower triangle
                entries.push((a.min(b), a.max(b)));
            }
        }
        entries.sort_unstable();
        entries.dedup();
        let mut col_ptr = vec![0usize; n + 1];
        for &(c, _) in &entries {
            col_ptr[c + 1] += 1;
        }
        for c in 0..n {
            col_ptr[c + 1] += col_ptr[c];
        }
        let row_idx = entries.into_iter().map(|(_, r)| r).collect();
        Self {
            n,
            col_ptr,
            row_idx,
        }
    }

    /// Matrix dimension.
    pub fn dim(&self) -> usize {
        self.n
    }

    /// Number of stored entries (lower triangle including the diagonal).
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// A typed error unless `values` has one value per stored entry.
    fn check_values(&self, values: &[f64]) -> Result<(), LinalgError> {
        if values.len() == self.nnz() {
            Ok(())
        } else {
            Err(LinalgError::ValueCountMismatch {
                expected: self.nnz(),
                found: values.len(),
            })
        }
    }

    /// Storage slot of entry `(i, j)` (either order), if it is in the pattern.
    pub fn slot(&self, i: usize, j: usize) -> Option<usize> {
        let (c, r) = (i.min(j), i.max(j));
        let range = self.col_ptr[c]..self.col_ptr[c + 1];
        self.row_idx[range.clone()]
            .binary_search(&r)
            .ok()
            .map(|k| range.start + k)
    }

    /// Slot of the diagonal entry `(i, i)` (the first of its column).
    pub fn diagonal_slot(&self, i: usize) -> usize {
        self.col_ptr[i]
    }

    /// The entries of column `c` as `(row, slot)`: the diagonal first, then rows below it.
    pub fn column(&self, c: usize) -> impl Iterator<Item = (usize, usize)> + '_ {
        (self.col_ptr[c]..self.col_ptr[c + 1]).map(move |s| (self.row_idx[s], s))
    }

    fn faer(&self) -> SymbolicSparseColMatRef<'_, usize> {
        SymbolicSparseColMatRef::new_checked(self.n, self.n, &self.col_ptr, None, &self.row_idx)
    }

    /// `y += A x` for the symmetric matrix with lower-triangle `values`, on 3 columns at once.
    /// `x`, `y`: n × 3 row-major.
    pub fn symmetric_mul_add(&self, values: &[f64], x: &[[f64; 3]], y: &mut [[f64; 3]]) {
        for c in 0..self.n {
            for (r, s) in self.column(c) {
                let v = values[s];
                for k in 0..3 {
                    y[r][k] += v * x[c][k];
                }
                if r != c {
                    for k in 0..3 {
                        y[c][k] += v * x[r][k];
                    }
                }
            }
        }
    }
}

/// The symbolic Cholesky factorization of a [`SymmetricPattern`]: fill-reducing ordering and the
/// factor's structure. Cheap to clone (shared through `Arc`).
#[derive(Debug, Clone)]
pub struct SymbolicCholesky {
    pattern: Arc<SymmetricPattern>,
    symbolic: Arc<FaerSymbolic<usize>>,
}

impl SymbolicCholesky {
    /// Orders (AMD) and analyses `pattern`.
    pub fn new(pattern: Arc<SymmetricPattern>) -> Result<Self, LinalgError> {
        let symbolic = factorize_symbolic_cholesky(
            pattern.faer(),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| LinalgError::Factorization(format!("{e:?}")))?;
        Ok(Self {
            pattern,
            symbolic: Arc::new(symbolic),
        })
    }

    /// The analysed pattern.
    pub fn pattern(&self) -> &Arc<SymmetricPattern> {
        &self.pattern
    }

    /// Number of stored values in the Cholesky factor (a measure of fill and memory).
    pub fn factor_nnz(&self) -> usize {
        self.symbolic.len_val()
    }
}

/// A numeric sparse Cholesky factor `P A Pᵀ = L Lᵀ` of a symmetric positive definite matrix.
///
/// faer computes it (supernodal or simplicial, as faer chooses); the factor is then kept as
/// compressed columns (the diagonal's reciprocal first in each column, then the run of rows right
/// below it, which within a supernode needs no row index, then `u32` row indices shared by the
/// supernode's columns) and solved by our own kernels, which run the forward and backward
/// substitutions on several interleaved right-hand sides in one pass over the factor, faster
/// than faer's supernodal solve for ARAP's three columns (docs/benchmarks.md), without changing
/// faer's factorization.
#[derive(Debug, Clone)]
pub struct CholeskyFactor {
    symbolic: SymbolicCholesky,
    /// `perm[k]`: the original row at position `k` of the factor.
    perm: Vec<u32>,
    layout: FactorLayout,
    /// Per column, the reciprocal of the diagonal first (the solve multiplies by it), then the
    /// entries below the diagonal, in the order of [`FactorLayout`].
    values: Vec<f64>,
}

impl CholeskyFactor {
    /// Factorizes the matrix whose lower triangle has `values` (one per slot of the symbolic
    /// factor's pattern).
    pub fn new(
        symbolic: &SymbolicCholesky,
        values: &[f64],
        par: Parallelism,
    ) -> Result<Self, LinalgError> {
        let pattern = &symbolic.pattern;
        pattern.check_values(values)?;
        let n = pattern.n;
        let sym = &*symbolic.symbolic;
        let fpar = par.faer();
        let mut l_values = vec![0.0f64; sym.len_val()];
        let req = sym.factorize_numeric_llt_scratch::<f64>(fpar, Default::default());
        let mut buf = MemBuffer::try_new(req)
            .map_err(|_| LinalgError::Factorization("out of memory".into()))?;
        let a = SparseColMatRef::new(pattern.faer(), values);
        sym.factorize_numeric_llt(
            &mut l_values,
            a,
            Side::Lower,
            LltRegularization::default(),
            fpar,
            MemStack::new(&mut buf),
            Default::default(),
        )
        .map_err(|LltError::NonPositivePivot { index }| {
            LinalgError::NotPositiveDefinite { index }
        })?;
        drop(buf);
        let perm: Vec<u32> = match sym.perm() {
            Some(p) => p.arrays().0.iter().map(|&i| i as u32).collect(),
            None => (0..n as u32).collect(),
        };
        if l_values.len() > u32::MAX as usize {
            return Err(LinalgError::Factorization(
                "factor too large for 32-bit indices".into(),
            ));
        }
        let mut layout = FactorLayout::with_capacity(n);
        let mut vals = Vec::with_capacity(l_values.len());
        match sym.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => {
                let (cp, ri) = (s.col_ptr(), s.row_idx());
                let mut below: Vec<(usize, f64)> = Vec::new();
                for j in 0..n {
                    let range = cp[j]..cp[j + 1];
                    // diagonal first, then the rows below it, in order
                    let diag = range.clone().find(|&k| ri[k] == j);
                    let Some(d) = diag else {
                        return Err(LinalgError::Factorization(format!(
                            "column {j} has no diagonal"
                        )));
                    };
                    vals.push(1.0 / l_values[d]);
                    below.clear();
                    below.extend(range.filter(|&k| ri[k] > j).map(|k| (ri[k], l_values[k])));
                    below.sort_unstable_by_key(|e| e.0);
                    let run = below
                        .iter()
                        .enumerate()
                        .take_while(|(k, (r, _))| *r == j + 1 + k)
                        .count();
                    layout.run.push(run as u32);
                    layout.rows_start.push(layout.rows.len() as u32);
                    layout.inner.push((below.len() - run) as u32);
                    layout.rows.extend(below[run..].iter().map(|e| e.0 as u32));
                    vals.extend(below.iter().map(|e| e.1));
                    layout.col_ptr.push(vals.len() as u32);
                }
            }
            SymbolicCholeskyRaw::Supernodal(sn) => {
                let l = SupernodalLltRef::new(sn, &l_values);
                for s in 0..sn.n_supernodes() {
                    let node = l.supernode(s);
                    let val = node.val();
                    let width = val.ncols();
                    if node.start() != layout.run.len() {
                        return Err(LinalgError::Factorization(format!(
                            "supernode {s} does not start at column {}",
                            layout.run.len()
                        )));
                    }
                    // the supernode's rows below its block, once for all its columns
                    let shared = layout.rows.len() as u32;
                    layout.rows.extend(node.pattern().iter().map(|&r| r as u32));
                    for jj in 0..width {
                        vals.push(1.0 / val[(jj, jj)]);
                        vals.extend((jj + 1..val.nrows()).map(|ii| val[(ii, jj)]));
                        layout.run.push((width - jj - 1) as u32);
                        layout.rows_start.push(shared);
                        layout.inner.push(node.pattern().len() as u32);
                        layout.col_ptr.push(vals.len() as u32);
                    }
                }
            }
        }
        if layout.col_ptr.len() != n + 1 {
            return Err(LinalgError::Factorization(
                "factor does not cover every column".into(),
            ));
        }
        // two parts that two threads can substitute side by side, where the tree has them
        let (layout, vals, perm) = match layout::split(&layout) {
            Some(part) => layout::relabel(&layout, &vals, &perm, &part),
            None => (layout, vals, perm),
        };
        Ok(Self {
            symbolic: symbolic.clone(),
            perm,
            layout,
            values: vals,
        })
    }

    /// Factorizes the principal submatrix of the rows (and columns) `keep` marks, of the matrix
    /// whose lower triangle has `values` on `pattern`, with an ordering of its own: the rows left
    /// out (unknowns held at given values, say) take no part in the factor, its fill or its
    /// solves. The factor's [`permutation`](Self::permutation) names rows in `pattern`'s
    /// numbering, so a solve through it reads and writes the kept rows only.
    pub fn of_principal(
        pattern: &SymmetricPattern,
        values: &[f64],
        keep: &[bool],
        par: Parallelism,
    ) -> Result<Self, LinalgError> {
        pattern.check_values(values)?;
        if keep.len() != pattern.n {
            return Err(LinalgError::RowCountMismatch {
                expected: pattern.n,
                found: keep.len(),
            });
        }
        // the kept rows, renumbered in their order (so each column's rows stay sorted)
        let kept: Vec<u32> = (0..pattern.n as u32)
            .filter(|&i| keep[i as usize])
            .collect();
        let mut renumbered = vec![u32::MAX; pattern.n];
        for (k, &i) in kept.iter().enumerate() {
            renumbered[i as usize] = k as u32;
        }
        let mut col_ptr = Vec::with_capacity(kept.len() + 1);
        col_ptr.push(0);
        let (mut row_idx, mut sub_values) = (Vec::new(), Vec::new());
        for &c in &kept {
            for (r, s) in pattern.column(c as usize) {
                if keep[r] {
                    row_idx.push(renumbered[r] as usize);
                    sub_values.push(values[s]);
                }
            }
            col_ptr.push(row_idx.len());
        }
        let sub = SymmetricPattern {
            n: kept.len(),
            col_ptr,
            row_idx,
        };
        let symbolic = SymbolicCholesky::new(Arc::new(sub))?;
        let mut factor = Self::new(&symbolic, &sub_values, par)?;
        for p in &mut factor.perm {
            *p = kept[*p as usize];
        }
        Ok(factor)
    }

    /// The symbolic factorization this factor was built on.
    pub fn symbolic(&self) -> &SymbolicCholesky {
        &self.symbolic
    }

    /// Rows of the factor (the matrix dimension, or for [`of_principal`](Self::of_principal) the
    /// rows kept).
    pub fn dim(&self) -> usize {
        self.symbolic.pattern.n
    }

    /// Number of stored values of `L`.
    pub fn nnz(&self) -> usize {
        self.values.len()
    }

    /// Bytes held by the numeric factor (values, row indices, column pointers, permutation).
    pub fn value_bytes(&self) -> usize {
        self.values.len() * 8 + self.layout.bytes() + self.perm.len() * 4
    }

    /// `perm[k]`: the original row placed at position `k` of the factor.
    pub fn permutation(&self) -> &[u32] {
        &self.perm
    }

    /// Solves `A X = B` for `N` interleaved right-hand sides (`rhs`: a row of N per original row,
    /// B on entry and X on return; for [`of_principal`](Self::of_principal), the rows not kept are
    /// left as they are), with `scratch` ([`dim`](Self::dim) rows) for the permuted system.
    /// Allocates nothing.
    pub fn solve_in_place<const N: usize>(&self, rhs: &mut [[f64; N]], scratch: &mut [[f64; N]]) {
        let scratch = &mut scratch[..self.perm.len()];
        for (y, &p) in scratch.iter_mut().zip(&self.perm) {
            *y = rhs[p as usize];
        }
        self.solve_permuted(scratch);
        for (y, &p) in scratch.iter().zip(&self.perm) {
            rhs[p as usize] = *y;
        }
    }

    /// Solves `L Lᵀ z = y` in place, `y` already permuted (`y[k]` is row `perm[k]`).
    pub fn solve_permuted<const N: usize>(&self, y: &mut [[f64; N]]) {
        substitute(&self.layout, &self.values, y, |_| {});
    }

    /// [`solve_permuted`](Self::solve_permuted) on two threads of the rayon pool, each
    /// substituting about half of the factor (the same answer, up to round-off), with
    /// `top` (at least [`top_rows`](Self::top_rows) rows) for the second thread's updates of the
    /// rows both share. On one thread when the factor has no two such halves.
    ///
    /// # Panics
    /// If `y` does not have [`dim`](Self::dim) rows or `top` has fewer than
    /// [`top_rows`](Self::top_rows), as [`solve_permuted`](Self::solve_permuted) panics on a
    /// wrong length.
    pub fn solve_permuted_parallel<const N: usize>(
        &self,
        y: &mut [[f64; N]],
        top: &mut [[f64; N]],
    ) {
        substitute_parallel(&self.layout, &self.values, y, top, |_| {});
    }

    /// Rows that both halves of a [`solve_permuted_parallel`](Self::solve_permuted_parallel)
    /// update (0 when the factor is not split).
    pub fn top_rows(&self) -> usize {
        self.layout.top_rows()
    }

    /// Whether [`solve_permuted_parallel`](Self::solve_permuted_parallel) runs on two threads.
    pub fn is_split(&self) -> bool {
        self.layout.parts[1] > 0
    }

    /// The same factor with its values in `f32`: half the bytes to read per solve, for solves
    /// that need only single precision (a preconditioner).
    pub fn to_single(&self) -> SingleFactor {
        SingleFactor {
            perm: self.perm.clone(),
            layout: self.layout.clone(),
            values: self.values.iter().map(|&v| v as f32).collect(),
        }
    }
}

/// A [`CholeskyFactor`] with its values in `f32` (from [`CholeskyFactor::to_single`]): for
/// approximate solves, such as a preconditioner's, where the factor's bytes are the cost.
#[derive(Debug, Clone)]
pub struct SingleFactor {
    perm: Vec<u32>,
    layout: FactorLayout,
    values: Vec<f32>,
}

impl SingleFactor {
    /// Matrix dimension.
    pub fn dim(&self) -> usize {
        self.perm.len()
    }

    /// Bytes held by the factor (values, row indices, column pointers, permutation).
    pub fn value_bytes(&self) -> usize {
        self.values.len() * 4 + self.layout.bytes() + self.perm.len() * 4
    }

    /// `perm[k]`: the original row placed at position `k` of the factor.
    pub fn permutation(&self) -> &[u32] {
        &self.perm
    }

    /// Solves `L Lᵀ z = y` in place, `y` already permuted (`y[k]` is row `perm[k]`).
    pub fn solve_permuted<const N: usize>(&self, y: &mut [[f32; N]]) {
        substitute(&self.layout, &self.values, y, |_| {});
    }
}

/// The values a factor's back-substitution runs in.
trait Scalar:
    Copy
    + Send
    + Sync
    + std::ops::Mul<Output = Self>
    + std::ops::SubAssign
    + std::ops::AddAssign
    + std::ops::MulAssign
{
    const ZERO: Self;
}
impl Scalar for f32 {
    const ZERO: Self = 0.0;
}
impl Scalar for f64 {
    const ZERO: Self = 0.0;
}

/// Forward and backward substitution with the factor `v` laid out by `layout` (per column the
/// diagonal's reciprocal first, then its run of consecutive rows, then its listed rows) on `N`
/// interleaved right-hand sides, with `between` run on the forward substitution's result before
/// the backward one starts (a correction of it, such as [`ChangedRows`]'; `|_| {}` for none).
fn substitute<T: Scalar, const N: usize>(
    layout: &FactorLayout,
    v: &[T],
    y: &mut [[T; N]],
    between: impl FnOnce(&mut [[T; N]]),
) {
    let n = layout.run.len();
    assert_eq!(y.len(), n, "right-hand side has the wrong length");
    let b = layout.parts[1];
    let (parts, top) = y.split_at_mut(b);
    forward(layout, v, 0..b, parts, 0, top);
    forward(layout, v, b..n, top, b, &mut []);
    between(y);
    let (parts, top) = y.split_at_mut(b);
    backward(layout, v, b..n, top, b, &[]);
    backward(layout, v, 0..b, parts, 0, top);
}

/// [`substitute`] with the layout's two parts on two threads: forward, both parts side by side
/// (the second one's updates of top rows into `private`, added afterwards), then the top; backward,
/// the top, then both parts side by side; `between` as in [`substitute`].
fn substitute_parallel<T: Scalar, const N: usize>(
    layout: &FactorLayout,
    v: &[T],
    y: &mut [[T; N]],
    private: &mut [[T; N]],
    between: impl FnOnce(&mut [[T; N]]),
) {
    let n = layout.run.len();
    let [a, b] = layout.parts;
    if b == 0 {
        return substitute(layout, v, y, between);
    }
    assert_eq!(y.len(), n, "right-hand side has the wrong length");
    assert!(
        private.len() >= n - b,
        "the shared rows' buffer is too short"
    );
    let private = &mut private[..n - b];
    private.fill([T::ZERO; N]);
    let (parts, top) = y.split_at_mut(b);
    let (first, second) = parts.split_at_mut(a);
    rayon::join(
        || forward(layout, v, 0..a, first, 0, top),
        || forward(layout, v, a..b, second, a, private),
    );
    for (t, p) in top.iter_mut().zip(private.iter()) {
        for c in 0..N {
            t[c] += p[c];
        }
    }
    forward(layout, v, b..n, top, b, &mut []);
    between(y);
    let (parts, top) = y.split_at_mut(b);
    let (first, second) = parts.split_at_mut(a);
    backward(layout, v, b..n, top, b, &[]);
    let top: &[[T; N]] = top;
    rayon::join(
        || backward(layout, v, 0..a, first, 0, top),
        || backward(layout, v, a..b, second, a, top),
    );
}

/// `y -= l x`, on `N` interleaved columns.
#[inline(always)]
fn sub_scaled<T: Scalar, const N: usize>(y: &mut [T; N], l: T, x: &[T; N]) {
    for c in 0..N {
        y[c] -= l * x[c];
    }
}

/// Forward substitution `L z = y` over the columns `cols` of one part: `own` holds the part's
/// rows (from row `base`), `top` the top's rows (from row `layout.parts[1]`), which the part's
/// columns update.
fn forward<T: Scalar, const N: usize>(
    layout: &FactorLayout,
    v: &[T],
    cols: std::ops::Range<usize>,
    own: &mut [[T; N]],
    base: usize,
    top: &mut [[T; N]],
) {
    let top_base = layout.parts[1];
    for j in cols {
        let (s, d, mine, theirs) = layout.column(j);
        let (inv, below) = (v[s], &v[s + 1..]);
        let jl = j - base;
        let mut zj = own[jl];
        for c in 0..N {
            zj[c] *= inv;
        }
        own[jl] = zj;
        for (yr, &l) in own[jl + 1..jl + 1 + d].iter_mut().zip(&below[..d]) {
            sub_scaled(yr, l, &zj);
        }
        let (lm, lt) = below[d..].split_at(mine.len());
        for (&r, &l) in mine.iter().zip(lm) {
            sub_scaled(&mut own[r as usize - base], l, &zj);
        }
        for (&r, &l) in theirs.iter().zip(lt) {
            sub_scaled(&mut top[r as usize - top_base], l, &zj);
        }
    }
}

/// Backward substitution `Lᵀ w = z` over the columns `cols` of one part, last first: `own` and
/// `top` as in [`forward`], the top already solved.
fn backward<T: Scalar, const N: usize>(
    layout: &FactorLayout,
    v: &[T],
    cols: std::ops::Range<usize>,
    own: &mut [[T; N]],
    base: usize,
    top: &[[T; N]],
) {
    let top_base = layout.parts[1];
    for j in cols.rev() {
        let (s, d, mine, theirs) = layout.column(j);
        let (inv, below) = (v[s], &v[s + 1..]);
        let jl = j - base;
        let mut acc = own[jl];
        for (yr, &l) in own[jl + 1..jl + 1 + d].iter().zip(&below[..d]) {
            sub_scaled(&mut acc, l, yr);
        }
        let (lm, lt) = below[d..].split_at(mine.len());
        for (&r, &l) in mine.iter().zip(lm) {
            sub_scaled(&mut acc, l, &own[r as usize - base]);
        }
        for (&r, &l) in theirs.iter().zip(lt) {
            sub_scaled(&mut acc, l, &top[r as usize - top_base]);
        }
        for c in 0..N {
            acc[c] *= inv;
        }
        own[jl] = acc;
    }
}

/// A symmetric positive (semi-)definite system in which some unknowns are held at values given per
/// solve: the factor is the free unknowns' block alone ([`CholeskyFactor::of_principal`], with an
/// ordering of its own), and the held unknowns' couplings to the free ones move to the right-hand
/// side.
#[derive(Debug, Clone)]
pub struct HeldSystem {
    held: Vec<u32>,
    /// `(free row, index into held, matrix value)`.
    couplings: Vec<(u32, u32, f64)>,
    factor: CholeskyFactor,
}

impl HeldSystem {
    /// Factorizes the matrix with lower-triangle `values` (one per slot of `pattern`) with the
    /// unknowns `held` held (each once, each a row of the matrix: otherwise a typed error).
    pub fn new(
        pattern: &SymmetricPattern,
        values: &[f64],
        held: &[u32],
        par: Parallelism,
    ) -> Result<Self, LinalgError> {
        pattern.check_values(values)?;
        let n = pattern.dim();
        let mut index = vec![u32::MAX; n];
        for (k, &v) in held.iter().enumerate() {
            match index.get_mut(v as usize) {
                Some(slot) if *slot == u32::MAX => *slot = k as u32,
                Some(_) => return Err(LinalgError::HeldTwice { row: v as usize }),
                None => {
                    return Err(LinalgError::RowOutOfRange {
                        row: v as usize,
                        dim: n,
                    });
                }
            }
        }
        // the couplings of free rows to held ones move to the right-hand side
        let mut couplings = Vec::new();
        for c in 0..n {
            for (r, s) in pattern.column(c).skip(1) {
                let (hc, hr, value) = (index[c], index[r], values[s]);
                if value == 0.0 {
                    continue;
                }
                if hc != u32::MAX && hr == u32::MAX {
                    couplings.push((r as u32, hc, value));
                }
                if hr != u32::MAX && hc == u32::MAX {
                    couplings.push((c as u32, hr, value));
                }
            }
        }
        couplings.sort_unstable_by_key(|c| c.0);
        let free: Vec<bool> = index.iter().map(|&k| k == u32::MAX).collect();
        Ok(Self {
            held: held.to_vec(),
            couplings,
            factor: CholeskyFactor::of_principal(pattern, values, &free, par)?,
        })
    }

    /// The held unknowns, in the order their values are given.
    pub fn held(&self) -> &[u32] {
        &self.held
    }

    /// The numeric factor.
    pub fn factor(&self) -> &CholeskyFactor {
        &self.factor
    }

    /// Solves for `N` right-hand sides: `rhs` (n rows) on entry, the solution on return, with the
    /// held unknowns at `held_values` (one row each); `scratch`: n rows. Allocates nothing.
    ///
    /// # Panics
    /// When a buffer has the wrong length.
    pub fn solve<const N: usize>(
        &self,
        rhs: &mut [[f64; N]],
        held_values: &[[f64; N]],
        scratch: &mut [[f64; N]],
    ) {
        assert_eq!(
            held_values.len(),
            self.held.len(),
            "one value per held unknown"
        );
        for &(i, k, l) in &self.couplings {
            let (row, value) = (&mut rhs[i as usize], held_values[k as usize]);
            for c in 0..N {
                row[c] -= l * value[c];
            }
        }
        for (&v, value) in self.held.iter().zip(held_values) {
            rhs[v as usize] = *value;
        }
        self.factor.solve_in_place(rhs, scratch);
    }
}

/// The dot product of two vectors.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `DVec3`s as rows of three `f64`.
pub(crate) fn flat3(v: &[DVec3]) -> &[[f64; 3]] {
    // SAFETY: DVec3 is #[repr(C)] { x, y, z: f64 }, the layout of [f64; 3].
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<[f64; 3]>(), v.len()) }
}

/// `DVec3`s as mutable rows of three `f64`.
pub(crate) fn flat3_mut(v: &mut [DVec3]) -> &mut [[f64; 3]] {
    // SAFETY: as in `flat3`.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<[f64; 3]>(), v.len()) }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    #[test]
    fn factor_and_solve_a_path_laplacian_plus_identity() {
        let n = 50;
        let pattern = Arc::new(SymmetricPattern::from_pairs(
            n,
            (0..n as u32 - 1).map(|i| (i + 1, i)),
        ));
        let mut values = vec![0.0; pattern.nnz()];
        for i in 0..n {
            values[pattern.diagonal_slot(i)] += 1.0;
        }
        for i in 0..n - 1 {
            let s = pattern.slot(i, i + 1).unwrap();
            values[s] -= 1.0;
            values[pattern.diagonal_slot(i)] += 1.0;
            values[pattern.diagonal_slot(i + 1)] += 1.0;
        }
        let sym = SymbolicCholesky::new(pattern.clone()).unwrap();
        let f = CholeskyFactor::new(&sym, &values, Parallelism::Sequential).unwrap();
        let x: Vec<[f64; 3]> = (0..n).map(|i| [i as f64, (i * i) as f64, 1.0]).collect();
        let mut b = vec![[0.0; 3]; n];
        pattern.symmetric_mul_add(&values, &x, &mut b);
        let mut rhs = b.clone();
        let mut scratch = vec![[0.0; 3]; n];
        f.solve_in_place(&mut rhs, &mut scratch);
        for i in 0..n {
            for k in 0..3 {
                assert!((rhs[i][k] - x[i][k]).abs() < 1e-8);
            }
        }
    }

    /// A 3D grid Laplacian: its pattern, and its lower triangle plus `shift` on the diagonal.
    pub(super) fn grid_laplacian(m: usize, shift: f64) -> (Arc<SymmetricPattern>, Vec<f64>) {
        let id = |i: usize, j: usize, k: usize| ((i * m + j) * m + k) as u32;
        let mut pairs = Vec::new();
        for i in 0..m {
            for j in 0..m {
                for k in 0..m {
                    if i + 1 < m {
                        pairs.push((id(i, j, k), id(i + 1, j, k)));
                    }
                    if j + 1 < m {
                        pairs.push((id(i, j, k), id(i, j + 1, k)));
                    }
                    if k + 1 < m {
                        pairs.push((id(i, j, k), id(i, j, k + 1)));
                    }
                }
            }
        }
        graph_laplacian(m * m * m, &pairs, shift)
    }

    /// A mesh's graph Laplacian (each edge weighted 1): its pattern, and its lower triangle plus
    /// `shift` on the diagonal.
    pub(super) fn mesh_laplacian(
        mesh: &crate::TriMesh,
        shift: f64,
    ) -> (Arc<SymmetricPattern>, Vec<f64>) {
        let pairs: Vec<(u32, u32)> = mesh
            .triangles()
            .iter()
            .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
            .collect();
        graph_laplacian(mesh.positions().len(), &pairs, shift)
    }

    /// The Laplacian of the graph with edges `pairs` (an edge listed twice counts once, weighted
    /// 1): its pattern, and its lower triangle plus `shift` on the diagonal.
    fn graph_laplacian(
        n: usize,
        pairs: &[(u32, u32)],
        shift: f64,
    ) -> (Arc<SymmetricPattern>, Vec<f64>) {
        let pattern = Arc::new(SymmetricPattern::from_pairs(n, pairs.iter().copied()));
        let mut values = vec![0.0; pattern.nnz()];
        for i in 0..n {
            values[pattern.diagonal_slot(i)] = shift;
        }
        for &(a, b) in pairs {
            let (a, b) = (a as usize, b as usize);
            let s = pattern.slot(a, b).unwrap();
            if values[s] == 0.0 {
                values[s] = -1.0;
                values[pattern.diagonal_slot(a)] += 1.0;
                values[pattern.diagonal_slot(b)] += 1.0;
            }
        }
        (pattern, values)
    }

    /// The factor of a principal block solves the full system in which the rows left out are
    /// identity rows (their couplings moved to the right-hand side), leaves those rows as they
    /// are, and is smaller than the full factor.
    #[test]
    fn a_principal_factor_solves_the_block_and_leaves_the_other_rows() {
        let (pattern, values) = grid_laplacian(12, 0.0);
        let n = pattern.dim();
        // a slab of the grid held, as a handle holds a region
        let keep: Vec<bool> = (0..n).map(|i| i % 144 >= 24).collect();
        let mut identity = values.clone();
        for c in 0..n {
            for (r, s) in pattern.column(c) {
                if !keep[r] || !keep[c] {
                    identity[s] = if r == c { 1.0 } else { 0.0 };
                }
            }
        }
        let full = CholeskyFactor::new(
            &SymbolicCholesky::new(pattern.clone()).unwrap(),
            &identity,
            Parallelism::Sequential,
        )
        .unwrap();
        let block = CholeskyFactor::of_principal(&pattern, &values, &keep, Parallelism::Sequential)
            .unwrap();
        let kept = keep.iter().filter(|&&k| k).count();
        assert_eq!(block.dim(), kept);
        assert!(block.permutation().iter().all(|&p| keep[p as usize]));
        assert!(block.nnz() < full.nnz());
        let rhs: Vec<[f64; 3]> = (0..n)
            .map(|i| [(i % 5) as f64, (i as f64 * 0.3).cos(), 1.0])
            .collect();
        let (mut a, mut b) = (rhs.clone(), rhs.clone());
        // a scratch longer than the factor's rows is fine
        let mut scratch = vec![[0.0; 3]; n];
        full.solve_in_place(&mut a, &mut scratch);
        block.solve_in_place(&mut b, &mut scratch);
        for i in 0..n {
            for k in 0..3 {
                assert!((a[i][k] - b[i][k]).abs() < 1e-9, "row {i}");
            }
            if !keep[i] {
                assert_eq!(b[i], rhs[i], "a row left out changed");
            }
        }
        // nothing kept: an empty factor, and a solve that changes nothing
        let none = CholeskyFactor::of_principal(
            &pattern,
            &values,
            &vec![false; n],
            Parallelism::Sequential,
        )
        .unwrap();
        assert_eq!(none.dim(), 0);
        let mut c = rhs.clone();
        none.solve_in_place(&mut c, &mut scratch);
        assert_eq!(c, rhs);
        assert_eq!(
            CholeskyFactor::of_principal(&pattern, &values, &keep[1..], Parallelism::Sequential)
                .unwrap_err(),
            LinalgError::RowCountMismatch {
                expected: n,
                found: n - 1
            }
        );
    }

    /// A 3D grid Laplacian (dense enough for faer's supernodal factorization) plus identity.
    #[test]
    fn supernodal_factor_solves_a_grid_laplacian() {
        let (pattern, values) = grid_laplacian(14, 0.5);
        let n = pattern.dim();
        let sym = SymbolicCholesky::new(pattern.clone()).unwrap();
        assert!(matches!(
            sym.symbolic.raw(),
            SymbolicCholeskyRaw::Supernodal(_)
        ));
        let f = CholeskyFactor::new(&sym, &values, Parallelism::Sequential).unwrap();
        let x: Vec<[f64; 2]> = (0..n).map(|i| [(i % 7) as f64, (i as f64).sin()]).collect();
        let mut b = vec![[0.0; 3]; n];
        let x3: Vec<[f64; 3]> = x.iter().map(|v| [v[0], v[1], 0.0]).collect();
        pattern.symmetric_mul_add(&values, &x3, &mut b);
        let mut rhs: Vec<[f64; 2]> = b.iter().map(|v| [v[0], v[1]]).collect();
        let mut scratch = vec![[0.0; 2]; n];
        f.solve_in_place(&mut rhs, &mut scratch);
        for i in 0..n {
            for k in 0..2 {
                assert!((rhs[i][k] - x[i][k]).abs() < 1e-8, "{i} {k}");
            }
        }
    }

    /// A bar's Laplacian (a mesh's, large enough to be split) plus identity: the two-thread
    /// solve, the one-thread solve of the same split factor and the exact answer agree.
    #[test]
    fn split_factor_solves_on_two_threads_as_on_one() {
        let mesh = crate::shapes::box_bar_with_vertices(20_000);
        let (pattern, values) = mesh_laplacian(&mesh, 0.25);
        let n = pattern.dim();
        let sym = SymbolicCholesky::new(pattern.clone()).unwrap();
        let f = CholeskyFactor::new(&sym, &values, Parallelism::Sequential).unwrap();
        assert!(f.is_split(), "a 20k-vertex bar's factor has two halves");
        assert!(f.top_rows() > 0 && f.top_rows() < n / 4, "{}", f.top_rows());
        let x: Vec<[f64; 3]> = (0..n)
            .map(|i| [(i % 13) as f64, (i as f64 * 0.01).sin(), 1.0])
            .collect();
        let mut b = vec![[0.0; 3]; n];
        pattern.symmetric_mul_add(&values, &x, &mut b);
        let permuted: Vec<[f64; 3]> = f.permutation().iter().map(|&p| b[p as usize]).collect();
        let mut one = permuted.clone();
        f.solve_permuted(&mut one);
        let mut two = permuted;
        let mut top = vec![[f64::NAN; 3]; f.top_rows()];
        f.solve_permuted_parallel(&mut two, &mut top);
        for (k, &p) in f.permutation().iter().enumerate() {
            for c in 0..3 {
                assert!((one[k][c] - x[p as usize][c]).abs() < 1e-8, "row {p}");
                assert!((two[k][c] - one[k][c]).abs() < 1e-12, "row {p}");
            }
        }
    }

    #[test]
    fn singular_matrix_is_a_typed_error() {
        let pattern = Arc::new(SymmetricPattern::from_pairs(2, [(0, 1)]));
        let values = [1.0, -1.0, 1.0]; // [[1,-1],[-1,1]]: singular
        let sym = SymbolicCholesky::new(pattern).unwrap();
        let e = CholeskyFactor::new(&sym, &values, Parallelism::Sequential).unwrap_err();
        assert!(matches!(e, LinalgError::NotPositiveDefinite { .. }));
    }

    #[test]
    fn held_rows_out_of_range_or_twice_are_typed_errors() {
        let (pattern, values) = grid_laplacian(3, 0.0);
        let n = pattern.dim();
        let held = |rows: &[u32]| HeldSystem::new(&pattern, &values, rows, Parallelism::Sequential);
        assert_eq!(
            held(&[0, n as u32]).unwrap_err(),
            LinalgError::RowOutOfRange { row: n, dim: n }
        );
        assert_eq!(
            held(&[4, 2, 4]).unwrap_err(),
            LinalgError::HeldTwice { row: 4 }
        );
        let system = held(&[0, 26]).unwrap();
        assert_eq!(system.factor().dim(), n - 2);
    }
}
