//! Sparse symmetric matrices with a fixed pattern, and their Cholesky factorization on faer,
//! split by lifetime:
//!
//! * [`SymmetricPattern`]: the lower triangle's structure, built once per topology;
//! * [`SymbolicCholesky`]: the fill-reducing ordering and the factor's structure, once per pattern
//!   (shared through an `Arc`, so every numeric factor of the same pattern reuses it);
//! * [`CholeskyFactor`]: the numeric factor, once per set of matrix values (per handle set);
//! * [`CholeskyFactor::solve_in_place`]: back-substitution into the caller's right-hand sides with a
//!   caller-owned scratch buffer, allocating nothing.

use std::sync::Arc;

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::{LltError, LltRegularization};
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky as FaerSymbolic, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use thiserror::Error;

/// A failure of the sparse linear algebra.
#[derive(Debug, Clone, Error, PartialEq)]
pub enum LinalgError {
    /// The matrix is not positive definite: pivot `index` (in the original numbering) vanished or
    /// went negative. For a Laplacian this means a connected component has no constraint.
    #[error("the matrix is not positive definite (pivot at row {index} in elimination order)")]
    NotPositiveDefinite {
        /// Where elimination broke down.
        index: usize,
    },
    /// faer could not allocate or index the factorization.
    #[error("sparse factorization failed: {0}")]
    Factorization(String),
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

/// A numeric sparse Cholesky factor `A = L Lᵀ` of a symmetric positive definite matrix.
#[derive(Debug, Clone)]
pub struct CholeskyFactor {
    symbolic: SymbolicCholesky,
    l_values: Vec<f64>,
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
        if values.len() != pattern.nnz() {
            return Err(LinalgError::ValueCountMismatch {
                expected: pattern.nnz(),
                found: values.len(),
            });
        }
        let sym = &*symbolic.symbolic;
        let par = par.faer();
        let mut l_values = vec![0.0f64; sym.len_val()];
        let req = sym.factorize_numeric_llt_scratch::<f64>(par, Default::default());
        let mut buf = MemBuffer::try_new(req)
            .map_err(|_| LinalgError::Factorization("out of memory".into()))?;
        let a = SparseColMatRef::new(pattern.faer(), values);
        sym.factorize_numeric_llt(
            &mut l_values,
            a,
            Side::Lower,
            LltRegularization::default(),
            par,
            MemStack::new(&mut buf),
            Default::default(),
        )
        .map_err(|LltError::NonPositivePivot { index }| {
            LinalgError::NotPositiveDefinite { index }
        })?;
        Ok(Self {
            symbolic: symbolic.clone(),
            l_values,
        })
    }

    /// The symbolic factorization this factor was built on.
    pub fn symbolic(&self) -> &SymbolicCholesky {
        &self.symbolic
    }

    /// Matrix dimension.
    pub fn dim(&self) -> usize {
        self.symbolic.pattern.n
    }

    /// Bytes held by the numeric factor's values.
    pub fn value_bytes(&self) -> usize {
        self.l_values.len() * std::mem::size_of::<f64>()
    }

    /// Scratch needed by [`solve_in_place`](Self::solve_in_place) for `rhs_columns` right-hand sides.
    pub fn solve_scratch(&self, rhs_columns: usize, par: Parallelism) -> StackReq {
        self.symbolic
            .symbolic
            .solve_in_place_scratch::<f64>(rhs_columns, par.faer())
    }

    /// Solves `A X = B` in place: `rhs` is B on entry (n × k) and X on return. `stack` must hold
    /// at least [`solve_scratch`](Self::solve_scratch)`(k)`. Allocates nothing.
    pub fn solve_in_place(&self, rhs: MatMut<'_, f64>, par: Parallelism, stack: &mut MemStack) {
        LltRef::new(&self.symbolic.symbolic, &self.l_values).solve_in_place_with_conj(
            Conj::No,
            rhs,
            par.faer(),
            stack,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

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
        let mut rhs = Mat::<f64>::from_fn(n, 3, |i, k| b[i][k]);
        let mut buf = MemBuffer::new(f.solve_scratch(3, Parallelism::Sequential));
        f.solve_in_place(
            rhs.as_mut(),
            Parallelism::Sequential,
            MemStack::new(&mut buf),
        );
        for i in 0..n {
            for k in 0..3 {
                assert!((rhs[(i, k)] - x[i][k]).abs() < 1e-8);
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
}
