//! Rows held after factorization: a [`CholeskyFactor`] of `A` solves the system in which some of
//! its rows are held at given values as well, without a new factorization.
//!
//! With `P` the rows newly held (positions in the factor) and `G = L⁻¹ E_P` (column `k`: the
//! forward substitution of the unit vector of row `P_k`, non-zero only on that row's path to the
//! root of the elimination tree), the system `A x = c + E_P λ`, `x_P = u` is solved by
//!
//! 1. `z = L⁻¹ c` (the factor's forward substitution);
//! 2. `λ = S⁻¹ (u − Gᵀ z)`, with `S = Gᵀ G = (A⁻¹)_PP`, a small dense positive definite matrix
//!    factorized here once;
//! 3. `x = L⁻ᵀ (z + G λ)` (the backward substitution).
//!
//! Rows outside `P` then satisfy `A x = c` exactly as before, and the rows of `P` are at `u`: the
//! principal block of the rows left free is solved through the factor of the larger one. A solve
//! costs one back-substitution plus two passes over `G` and two triangular solves with `S`. `G`
//! is kept on the union of the held rows' paths, which near the root they share, `k` values a
//! row, and computed in one pass over the factor's columns on it.

use super::{CholeskyFactor, LinalgError, cholesky_in_place, cholesky_solve_in_place};

/// Rows of a factor's system held at values given per solve (see the [module docs](self)), for the
/// factor they were built on.
#[derive(Debug, Clone, Default)]
pub(crate) struct HeldRows {
    /// The held rows' positions in the factor.
    positions: Vec<u32>,
    /// The rows where `G` has values: the union of the held rows' paths to the root, ascending.
    rows: Vec<u32>,
    /// `G` on those rows, row by row, one value per held row (`rows.len() × k`): every path is
    /// computed in one pass over the factor's columns on them, `k` columns side by side.
    g: Vec<f64>,
    /// The lower Cholesky factor of `S = Gᵀ G`, `k × k` row-major ([`cholesky_in_place`]).
    schur: Vec<f64>,
}

impl HeldRows {
    /// Holds the factor's rows at `positions` (each a position in the factor, each once), unless
    /// `G` would have more than `max_values` values (rows on the paths times held rows):
    /// `Ok(None)` then, as a correction that large would cost more per solve than it saves.
    pub(crate) fn new(
        factor: &CholeskyFactor,
        positions: &[u32],
        max_values: usize,
    ) -> Result<Option<Self>, LinalgError> {
        let layout = &factor.layout;
        let v = &factor.values;
        let n = factor.perm.len();
        let k = positions.len();
        // the rows on the held rows' paths to the root (each path ends where it meets one seen)
        let mut local = vec![u32::MAX; n];
        let mut rows = Vec::new();
        for &p in positions {
            let Some(start) = local.get(p as usize) else {
                return Err(LinalgError::RowOutOfRange {
                    row: p as usize,
                    dim: n,
                });
            };
            if *start == 0 {
                return Err(LinalgError::HeldTwice { row: p as usize });
            }
            let mut j = p as usize;
            while local[j] == u32::MAX {
                local[j] = 1;
                rows.push(j as u32);
                if rows.len().saturating_mul(k) > max_values {
                    return Ok(None);
                }
                match layout.parent(j) {
                    Some(next) => j = next,
                    None => break,
                }
            }
            // a held row's own mark, to find one held twice
            local[p as usize] = 0;
        }
        rows.sort_unstable();
        for (i, &r) in rows.iter().enumerate() {
            local[r as usize] = i as u32;
        }
        // step 1's columns, side by side: the unit vectors of the held rows, substituted
        let mut g = vec![0.0f64; rows.len() * k];
        for (a, &p) in positions.iter().enumerate() {
            g[local[p as usize] as usize * k + a] = 1.0;
        }
        for (i, &j) in rows.iter().enumerate() {
            let j = j as usize;
            let (s, d, _, _) = layout.column(j);
            let (done, later) = g.split_at_mut((i + 1) * k);
            let zj = &mut done[i * k..];
            for z in zj.iter_mut() {
                *z *= v[s];
            }
            let below = &v[s + 1..layout.col_ptr[j + 1] as usize];
            let run = (j + 1..j + 1 + d).zip(&below[..d]);
            let listed = layout
                .listed(j)
                .iter()
                .map(|&r| r as usize)
                .zip(&below[d..]);
            for (r, &l) in run.chain(listed) {
                // every row below a column on a path is on that path
                let at = (local[r] as usize - i - 1) * k;
                for (w, z) in later[at..at + k].iter_mut().zip(zj.iter()) {
                    *w -= l * z;
                }
            }
        }
        // step 2's matrix S = Gᵀ G, lower triangle, then its Cholesky factor in place
        let mut schur = vec![0.0f64; k * k];
        for row in g.chunks_exact(k.max(1)) {
            for a in 0..k {
                let ga = row[a];
                if ga != 0.0 {
                    for (s, &gb) in schur[a * k..a * k + a + 1].iter_mut().zip(row) {
                        *s += ga * gb;
                    }
                }
            }
        }
        cholesky_in_place(&mut schur, k)
            .map_err(|index| LinalgError::NotPositiveDefinite { index })?;
        Ok(Some(Self {
            positions: positions.to_vec(),
            rows,
            g,
            schur,
        }))
    }

    /// Number of rows held.
    pub(crate) fn len(&self) -> usize {
        self.positions.len()
    }

    /// Bytes held (`G` on its rows, and the factor of `S`).
    pub(crate) fn bytes(&self) -> usize {
        (self.g.len() + self.schur.len()) * 8 + (self.rows.len() + self.positions.len()) * 4
    }

    /// Solves `A x = c` with the held rows at the values `y` has in them on entry (`y`: `c`,
    /// permuted, on entry; `x` on return), on two threads when `parallel` (see
    /// [`CholeskyFactor::solve_permuted_parallel`], whose `top` this takes), with `scratch` (at
    /// least twice [`len`](Self::len) rows). Allocates nothing.
    pub(crate) fn solve_permuted<const N: usize>(
        &self,
        factor: &CholeskyFactor,
        y: &mut [[f64; N]],
        top: &mut [[f64; N]],
        scratch: &mut [[f64; N]],
        parallel: bool,
    ) {
        let k = self.len();
        if k == 0 {
            return if parallel {
                factor.solve_permuted_parallel(y, top)
            } else {
                factor.solve_permuted(y)
            };
        }
        let (held, lambda) = scratch[..2 * k].split_at_mut(k);
        for (u, &p) in held.iter_mut().zip(&self.positions) {
            *u = y[p as usize];
        }
        let between = |z: &mut [[f64; N]]| {
            // λ = u − Gᵀ z, then S⁻¹ λ through its factor, then z += G λ
            lambda.copy_from_slice(held);
            for (&r, row) in self.rows.iter().zip(self.g.chunks_exact(k)) {
                let zr = z[r as usize];
                for (l, &g) in lambda.iter_mut().zip(row) {
                    for c in 0..N {
                        l[c] -= g * zr[c];
                    }
                }
            }
            cholesky_solve_in_place(&self.schur, k, lambda);
            for (&r, row) in self.rows.iter().zip(self.g.chunks_exact(k)) {
                let zr = &mut z[r as usize];
                for (l, &g) in lambda.iter().zip(row) {
                    for c in 0..N {
                        zr[c] += g * l[c];
                    }
                }
            }
        };
        if parallel {
            super::substitute_parallel(&factor.layout, &factor.values, y, top, between);
        } else {
            super::substitute(&factor.layout, &factor.values, y, between);
        }
        // exactly at their values, not up to round-off
        for (u, &p) in held.iter().zip(&self.positions) {
            y[p as usize] = *u;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::{Parallelism, SymmetricPattern};

    /// The solution of `A x = b` on the rows not held (`keep`), with the others at `x`'s own
    /// values, through the factor of the rows `base` keeps (a superset) with the rest held by
    /// [`HeldRows`]: it is `x` itself, on one thread and on two.
    fn check(pattern: &SymmetricPattern, values: &[f64], base: &[bool], keep: &[bool]) {
        let n = pattern.dim();
        let factor =
            CholeskyFactor::of_principal(pattern, values, base, Parallelism::Sequential).unwrap();
        let x: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                [
                    (i % 11) as f64,
                    (i as f64 * 0.07).sin(),
                    1.0 + (i % 3) as f64,
                ]
            })
            .collect();
        // the right-hand side with the base's held rows moved over, as the factor sees it
        let mut b = vec![[0.0; 3]; n];
        pattern.symmetric_mul_add(values, &x, &mut b);
        let outside: Vec<[f64; 3]> = (0..n)
            .map(|i| if base[i] { [0.0; 3] } else { x[i] })
            .collect();
        let mut coupled = vec![[0.0; 3]; n];
        pattern.symmetric_mul_add(values, &outside, &mut coupled);
        let positions: Vec<u32> = (0..factor.dim() as u32)
            .filter(|&k| !keep[factor.permutation()[k as usize] as usize])
            .collect();
        let held = HeldRows::new(&factor, &positions, usize::MAX)
            .unwrap()
            .unwrap();
        assert_eq!(held.len(), positions.len());
        let rhs: Vec<[f64; 3]> = factor
            .permutation()
            .iter()
            .map(|&p| {
                let p = p as usize;
                if keep[p] {
                    std::array::from_fn(|c| b[p][c] - coupled[p][c])
                } else {
                    x[p] // a held row's value
                }
            })
            .collect();
        let mut top = vec![[f64::NAN; 3]; factor.top_rows()];
        let mut scratch = vec![[f64::NAN; 3]; 2 * held.len()];
        for parallel in [false, true] {
            let mut y = rhs.clone();
            held.solve_permuted(&factor, &mut y, &mut top, &mut scratch, parallel);
            for (k, &p) in factor.permutation().iter().enumerate() {
                for c in 0..3 {
                    let error = (y[k][c] - x[p as usize][c]).abs();
                    assert!(error < 1e-8, "row {p}: {error} (parallel: {parallel})");
                }
                if !keep[p as usize] {
                    assert_eq!(
                        y[k], x[p as usize],
                        "a held row is not exactly at its value"
                    );
                }
            }
        }
    }

    /// A slab of a grid held in the factor, and a few more rows (one alone, and a patch) held
    /// after it.
    #[test]
    fn rows_held_after_factorization_solve_the_smaller_block() {
        let (pattern, values) = super::super::tests::grid_laplacian(12, 0.0);
        let n = pattern.dim();
        let base: Vec<bool> = (0..n).map(|i| i % 144 >= 24).collect();
        let keep: Vec<bool> = (0..n)
            .map(|i| base[i] && i != 1000 && !(700..720).contains(&i))
            .collect();
        check(&pattern, &values, &base, &keep);
        // none held after: the factor's own solve
        check(&pattern, &values, &base, &base);
    }

    /// A factor large enough to be split in two: the correction runs between the two threads'
    /// forward and backward substitutions.
    #[test]
    fn rows_held_after_a_split_factor_solve_on_two_threads() {
        let mesh = crate::shapes::box_bar_with_vertices(20_000);
        let (pattern, values) = super::super::tests::mesh_laplacian(&mesh, 0.0);
        let z: Vec<f32> = mesh.positions().iter().map(|p| p.z).collect();
        let (lo, hi) = (
            z.iter().cloned().fold(f32::MAX, f32::min),
            z.iter().cloned().fold(f32::MIN, f32::max),
        );
        // one end held in the factor; a band around the middle and the other end after it
        let base: Vec<bool> = z.iter().map(|&z| z > lo + 0.02 * (hi - lo)).collect();
        let keep: Vec<bool> = z
            .iter()
            .zip(&base)
            .map(|(&z, &b)| {
                let t = (z - lo) / (hi - lo);
                b && !(0.495..0.505).contains(&t) && t < 0.99
            })
            .collect();
        let factor =
            CholeskyFactor::of_principal(&pattern, &values, &base, Parallelism::Sequential)
                .unwrap();
        assert!(factor.is_split());
        check(&pattern, &values, &base, &keep);
    }

    #[test]
    fn rows_out_of_range_or_twice_are_typed_errors_and_a_large_correction_is_declined() {
        let (pattern, values) = super::super::tests::grid_laplacian(6, 0.5);
        let n = pattern.dim();
        let factor = CholeskyFactor::of_principal(
            &pattern,
            &values,
            &vec![true; n],
            Parallelism::Sequential,
        )
        .unwrap();
        assert_eq!(
            HeldRows::new(&factor, &[3, n as u32], usize::MAX).unwrap_err(),
            LinalgError::RowOutOfRange { row: n, dim: n }
        );
        assert_eq!(
            HeldRows::new(&factor, &[3, 5, 3], usize::MAX).unwrap_err(),
            LinalgError::HeldTwice { row: 3 }
        );
        assert!(HeldRows::new(&factor, &[0, 1, 2], 3).unwrap().is_none());
    }
}
