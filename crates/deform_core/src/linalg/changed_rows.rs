//! Rows changed after factorization: a [`CholeskyFactor`] of `A` solves the system in which some
//! of its rows are held at given values as well, and some rows it does not have are freed into
//! it, without a new factorization.
//!
//! With `P` the rows newly held (positions in the factor), `R` the rows freed (their couplings
//! `C = A_FR` to the factor's rows and their own block `A_RR`), and `B = L⁻¹ [E_P C] = [G H]`
//! (column by column the forward substitution of a unit vector or of a coupling column, non-zero
//! only on the paths of its rows to the root of the elimination tree), the bordered system
//!
//! ```text
//! A x + C x_R − E_P λ = c,   Cᵀ x + A_RR x_R = b_R,   E_Pᵀ x = u
//! ```
//!
//! is solved by
//!
//! 1. `z = L⁻¹ c` (the factor's forward substitution);
//! 2. the small dense system on `(λ, x_R)`, by blocks: with `S_P = GᵀG = (A⁻¹)_PP`,
//!    `W = S_P⁻¹ GᵀH` and `T = A_RR − HᵀH + (GᵀH)ᵀ W` (the Schur complement of the bordered
//!    system on the freed rows, positive definite when that system is), both factorized here
//!    once:
//!    * `s = S_P⁻¹ (u − Gᵀz)`, `x_R = T⁻¹ (b_R − Hᵀz − Wᵀ (u − Gᵀz))`, `λ = s + W x_R`;
//! 3. `x = L⁻ᵀ (z + G λ − H x_R)` (the backward substitution).
//!
//! Rows outside `P` then satisfy the larger (or smaller) system exactly, the rows of `P` are at
//! `u`, and the freed rows come out in `x_R`: the principal block of the rows left free is solved
//! through the factor of another one. A solve costs one back-substitution plus two passes over
//! `B` and a few small triangular solves. `B` is kept on the union of its columns' paths, which
//! near the root they share, one value per column a row, and computed in one pass over the
//! factor's columns on it.

use super::{CholeskyFactor, LinalgError, cholesky_in_place, cholesky_solve_in_place};

/// Rows freed into a factor's system after factorization (see the [module docs](self)): how
/// they couple to the factor's rows and to each other.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct FreedRows<'a> {
    /// How many rows are freed.
    pub(crate) count: usize,
    /// `(freed row, position in the factor, value)`: the couplings `A_FR`, each once.
    pub(crate) couplings: &'a [(u32, u32, f64)],
    /// The freed rows' own block `A_RR`, `count × count` row-major (both triangles).
    pub(crate) block: &'a [f64],
}

/// Rows of a factor's system held at values given per solve, and rows freed into it (see the
/// [module docs](self)), for the factor they were built on.
#[derive(Debug, Clone, Default)]
pub(crate) struct ChangedRows {
    /// The held rows' positions in the factor.
    positions: Vec<u32>,
    /// Number of rows freed.
    freed: usize,
    /// The rows where `B` has values: the union of its columns' paths to the root, ascending.
    rows: Vec<u32>,
    /// `B = [G H]` on those rows, row by row, the held rows' columns first (`rows.len() × k`,
    /// `k` held and freed rows): every path is computed in one pass over the factor's columns on
    /// them, `k` columns side by side.
    b: Vec<f64>,
    /// The lower Cholesky factor of `S_P = Gᵀ G`, row-major ([`cholesky_in_place`]).
    held_schur: Vec<f64>,
    /// `W = S_P⁻¹ Gᵀ H`, held rows × freed rows, row-major.
    w: Vec<f64>,
    /// The lower Cholesky factor of `T = A_RR − HᵀH + (GᵀH)ᵀ W`, row-major.
    freed_schur: Vec<f64>,
}

impl ChangedRows {
    /// Holds the factor's rows at `positions` (each a position in the factor, each once) and
    /// frees `freed` into its system, unless `B` would have more than `max_values` values (rows
    /// on the paths times rows changed): `Ok(None)` then, as a correction that large would cost
    /// more per solve than it saves.
    pub(crate) fn new(
        factor: &CholeskyFactor,
        positions: &[u32],
        freed: FreedRows<'_>,
        max_values: usize,
    ) -> Result<Option<Self>, LinalgError> {
        let layout = &factor.layout;
        let v = &factor.values;
        let n = factor.perm.len();
        let (kp, kr) = (positions.len(), freed.count);
        let k = kp + kr;
        if freed.block.len() != kr * kr {
            return Err(LinalgError::ValueCountMismatch {
                expected: kr * kr,
                found: freed.block.len(),
            });
        }
        if let Some(&(r, _, _)) = freed.couplings.iter().find(|c| c.0 as usize >= kr) {
            return Err(LinalgError::RowOutOfRange {
                row: r as usize,
                dim: kr,
            });
        }
        // the rows on the columns' paths to the root (each path ends where it meets one seen)
        let mut local = vec![u32::MAX; n];
        let mut rows = Vec::new();
        let seeds = positions
            .iter()
            .map(|&p| (true, p))
            .chain(freed.couplings.iter().map(|c| (false, c.1)));
        for (held, p) in seeds {
            let Some(&start) = local.get(p as usize) else {
                return Err(LinalgError::RowOutOfRange {
                    row: p as usize,
                    dim: n,
                });
            };
            if held && start == 0 {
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
            if held {
                // a held row's own mark, to find one held twice
                local[p as usize] = 0;
            }
        }
        rows.sort_unstable();
        for (i, &r) in rows.iter().enumerate() {
            local[r as usize] = i as u32;
        }
        // step 1's columns, side by side: the held rows' unit vectors and the freed rows'
        // couplings, substituted
        let mut b = vec![0.0f64; rows.len() * k];
        for (a, &p) in positions.iter().enumerate() {
            b[local[p as usize] as usize * k + a] = 1.0;
        }
        for &(r, p, value) in freed.couplings {
            b[local[p as usize] as usize * k + kp + r as usize] += value;
        }
        for (i, &j) in rows.iter().enumerate() {
            let j = j as usize;
            let (s, d, _, _) = layout.column(j);
            let (done, later) = b.split_at_mut((i + 1) * k);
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
        // Bᵀ B, lower triangle
        let mut gram = vec![0.0f64; k * k];
        for row in b.chunks_exact(k.max(1)) {
            for a in 0..k {
                let ba = row[a];
                if ba != 0.0 {
                    for (s, &bb) in gram[a * k..a * k + a + 1].iter_mut().zip(row) {
                        *s += ba * bb;
                    }
                }
            }
        }
        let not_definite = |index| LinalgError::NotPositiveDefinite { index };
        // S_P = GᵀG, factorized
        let mut held_schur = vec![0.0f64; kp * kp];
        for a in 0..kp {
            held_schur[a * kp..a * kp + a + 1].copy_from_slice(&gram[a * k..a * k + a + 1]);
        }
        cholesky_in_place(&mut held_schur, kp).map_err(not_definite)?;
        // W = S_P⁻¹ GᵀH, one freed row's column at a time
        let mut w = vec![0.0f64; kp * kr];
        let mut column = vec![[0.0f64; 1]; kp];
        for c in 0..kr {
            for (a, m) in column.iter_mut().enumerate() {
                m[0] = gram[(kp + c) * k + a];
            }
            cholesky_solve_in_place(&held_schur, kp, &mut column);
            for (a, m) in column.iter().enumerate() {
                w[a * kr + c] = m[0];
            }
        }
        // T = A_RR − HᵀH + (GᵀH)ᵀ W, factorized
        let mut freed_schur = vec![0.0f64; kr * kr];
        for c in 0..kr {
            for e in 0..=c {
                let mut t = freed.block[c * kr + e] - gram[(kp + c) * k + kp + e];
                for a in 0..kp {
                    t += gram[(kp + c) * k + a] * w[a * kr + e];
                }
                freed_schur[c * kr + e] = t;
            }
        }
        cholesky_in_place(&mut freed_schur, kr).map_err(|index| not_definite(n + index))?;
        Ok(Some(Self {
            positions: positions.to_vec(),
            freed: kr,
            rows,
            b,
            held_schur,
            w,
            freed_schur,
        }))
    }

    /// Number of rows held.
    pub(crate) fn held(&self) -> usize {
        self.positions.len()
    }

    /// Number of rows freed.
    pub(crate) fn freed(&self) -> usize {
        self.freed
    }

    /// Values of `B` (rows on the paths times rows changed), each read twice per solve: what
    /// [`new`](Self::new)'s `max_values` bounds.
    pub(crate) fn values(&self) -> usize {
        self.b.len()
    }

    /// Rows of scratch a solve takes: two per row held, one per row freed.
    pub(crate) fn scratch_rows(&self) -> usize {
        2 * self.held() + self.freed
    }

    /// Bytes held (`B` on its rows, `W` and the two small factors).
    pub(crate) fn bytes(&self) -> usize {
        (self.b.len() + self.held_schur.len() + self.w.len() + self.freed_schur.len()) * 8
            + (self.rows.len() + self.positions.len()) * 4
    }

    /// Solves the changed system with the held rows at the values `y` has in them on entry (`y`:
    /// the factor's rows of the right-hand side, permuted, on entry; their solution on return;
    /// `freed`: the freed rows' right-hand side on entry, their solution on return), on two
    /// threads when `parallel` (see [`CholeskyFactor::solve_permuted_parallel`], whose `top` this
    /// takes), with `scratch` (at least [`scratch_rows`](Self::scratch_rows) rows). Allocates
    /// nothing.
    pub(crate) fn solve_permuted<const N: usize>(
        &self,
        factor: &CholeskyFactor,
        y: &mut [[f64; N]],
        freed: &mut [[f64; N]],
        top: &mut [[f64; N]],
        scratch: &mut [[f64; N]],
        parallel: bool,
    ) {
        let (kp, kr) = (self.held(), self.freed);
        let k = kp + kr;
        if k == 0 {
            return if parallel {
                factor.solve_permuted_parallel(y, top)
            } else {
                factor.solve_permuted(y)
            };
        }
        let (held, r) = scratch[..kp + k].split_at_mut(kp);
        for (u, &p) in held.iter_mut().zip(&self.positions) {
            *u = y[p as usize];
        }
        let freed = &mut freed[..kr];
        let between = |z: &mut [[f64; N]]| {
            // r = Bᵀ z
            r.fill([0.0; N]);
            for (&row, b) in self.rows.iter().zip(self.b.chunks_exact(k)) {
                let zr = z[row as usize];
                for (s, &b) in r.iter_mut().zip(b) {
                    for c in 0..N {
                        s[c] += b * zr[c];
                    }
                }
            }
            let (rp, rr) = r.split_at_mut(kp);
            // rp = u − Gᵀz; rr = b_R − Hᵀz − Wᵀ rp
            for (s, u) in rp.iter_mut().zip(held.iter()) {
                for c in 0..N {
                    s[c] = u[c] - s[c];
                }
            }
            for (e, (s, f)) in rr.iter_mut().zip(freed.iter()).enumerate() {
                for c in 0..N {
                    s[c] = f[c] - s[c];
                }
                for (a, p) in rp.iter().enumerate() {
                    let w = self.w[a * kr + e];
                    for c in 0..N {
                        s[c] -= w * p[c];
                    }
                }
            }
            // s = S_P⁻¹ rp, x_R = T⁻¹ rr, λ = s + W x_R
            cholesky_solve_in_place(&self.held_schur, kp, rp);
            cholesky_solve_in_place(&self.freed_schur, kr, rr);
            for (a, p) in rp.iter_mut().enumerate() {
                for (x, &w) in rr.iter().zip(&self.w[a * kr..(a + 1) * kr]) {
                    for c in 0..N {
                        p[c] += w * x[c];
                    }
                }
            }
            freed.copy_from_slice(rr);
            // z += G λ − H x_R
            for s in rr.iter_mut() {
                for c in 0..N {
                    s[c] = -s[c];
                }
            }
            for (&row, b) in self.rows.iter().zip(self.b.chunks_exact(k)) {
                let zr = &mut z[row as usize];
                for (s, &b) in r.iter().zip(b) {
                    for c in 0..N {
                        zr[c] += b * s[c];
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

    /// The solution of `A x = b` on the rows `keep` leaves free, with the others at `x`'s own
    /// values, through the factor of the rows `base` leaves free, with the rows `keep` holds
    /// that `base` does not held and those it frees that `base` holds freed by [`ChangedRows`]:
    /// it is `x` itself, on one thread and on two.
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
        // the right-hand side with the rows both hold moved over (the correction takes up the
        // couplings of the others)
        let mut b = vec![[0.0; 3]; n];
        pattern.symmetric_mul_add(values, &x, &mut b);
        let outside: Vec<[f64; 3]> = (0..n)
            .map(|i| if keep[i] || base[i] { [0.0; 3] } else { x[i] })
            .collect();
        let mut coupled = vec![[0.0; 3]; n];
        pattern.symmetric_mul_add(values, &outside, &mut coupled);
        let rhs = |p: usize| -> [f64; 3] { std::array::from_fn(|c| b[p][c] - coupled[p][c]) };
        let positions: Vec<u32> = (0..factor.dim() as u32)
            .filter(|&k| !keep[factor.permutation()[k as usize] as usize])
            .collect();
        // the freed rows, their couplings to the factor's rows and their own block
        let freed: Vec<usize> = (0..n).filter(|&i| keep[i] && !base[i]).collect();
        let mut index = vec![u32::MAX; n];
        for (r, &i) in freed.iter().enumerate() {
            index[i] = r as u32;
        }
        let mut position = vec![u32::MAX; n];
        for (k, &p) in factor.permutation().iter().enumerate() {
            position[p as usize] = k as u32;
        }
        let kr = freed.len();
        let (mut couplings, mut block) = (Vec::new(), vec![0.0; kr * kr]);
        for c in 0..n {
            for (row, s) in pattern.column(c) {
                let pairs = [(row, c), (c, row)];
                for &(i, j) in &pairs[..if row == c { 1 } else { 2 }] {
                    if index[i] == u32::MAX {
                        continue;
                    }
                    if index[j] != u32::MAX {
                        block[index[i] as usize * kr + index[j] as usize] = values[s];
                    } else if position[j] != u32::MAX {
                        couplings.push((index[i], position[j], values[s]));
                    }
                }
            }
        }
        let changed = ChangedRows::new(
            &factor,
            &positions,
            FreedRows {
                count: kr,
                couplings: &couplings,
                block: &block,
            },
            usize::MAX,
        )
        .unwrap()
        .unwrap();
        assert_eq!((changed.held(), changed.freed()), (positions.len(), kr));
        let start: Vec<[f64; 3]> = factor
            .permutation()
            .iter()
            .map(|&p| {
                if keep[p as usize] {
                    rhs(p as usize)
                } else {
                    x[p as usize]
                }
            })
            .collect();
        let freed_rhs: Vec<[f64; 3]> = freed.iter().map(|&i| rhs(i)).collect();
        let mut top = vec![[f64::NAN; 3]; factor.top_rows()];
        let mut scratch = vec![[f64::NAN; 3]; changed.scratch_rows()];
        for parallel in [false, true] {
            let (mut y, mut out) = (start.clone(), freed_rhs.clone());
            changed.solve_permuted(&factor, &mut y, &mut out, &mut top, &mut scratch, parallel);
            let mut solution = x.clone();
            for (&p, y) in factor.permutation().iter().zip(&y) {
                solution[p as usize] = *y;
            }
            for (&i, y) in freed.iter().zip(&out) {
                solution[i] = *y;
            }
            for (p, (y, x)) in solution.iter().zip(&x).enumerate() {
                for c in 0..3 {
                    let error = (y[c] - x[c]).abs();
                    assert!(error < 1e-8, "row {p}: {error} (parallel: {parallel})");
                }
                if !keep[p] && base[p] {
                    assert_eq!(y, x, "a held row is not exactly at its value");
                }
            }
        }
    }

    /// A slab of a grid held in the factor, and a few more rows (one alone, and a patch) held
    /// after it; part of the slab freed after it; both at once.
    #[test]
    fn rows_changed_after_factorization_solve_the_changed_block() {
        let (pattern, values) = super::super::tests::grid_laplacian(12, 0.0);
        let n = pattern.dim();
        let base: Vec<bool> = (0..n).map(|i| i % 144 >= 24).collect();
        let more_held = |i: usize| i == 1000 || (700..720).contains(&i);
        let freed = |i: usize| i % 144 < 24 && (5..9).contains(&(i % 12)) && i / 144 == 3;
        let held: Vec<bool> = (0..n).map(|i| base[i] && !more_held(i)).collect();
        check(&pattern, &values, &base, &held);
        let freed_only: Vec<bool> = (0..n).map(|i| base[i] || freed(i)).collect();
        check(&pattern, &values, &base, &freed_only);
        let both: Vec<bool> = (0..n).map(|i| held[i] || freed(i)).collect();
        check(&pattern, &values, &base, &both);
        // no change: the factor's own solve
        check(&pattern, &values, &base, &base);
    }

    /// A factor large enough to be split in two: the correction runs between the two threads'
    /// forward and backward substitutions.
    #[test]
    fn rows_changed_after_a_split_factor_solve_on_two_threads() {
        let mesh = crate::shapes::box_bar_with_vertices(20_000);
        let (pattern, values) = super::super::tests::mesh_laplacian(&mesh, 0.0);
        let z: Vec<f32> = mesh.positions().iter().map(|p| p.z).collect();
        let (lo, hi) = (
            z.iter().cloned().fold(f32::MAX, f32::min),
            z.iter().cloned().fold(f32::MIN, f32::max),
        );
        let t = |z: f32| (z - lo) / (hi - lo);
        // both ends held in the factor; a band around the middle and the far end held after
        // it, and part of the near end freed
        let base: Vec<bool> = z.iter().map(|&z| (0.02..0.98).contains(&t(z))).collect();
        let keep: Vec<bool> = z
            .iter()
            .zip(&base)
            .map(|(&z, &b)| {
                let t = t(z);
                (b && !(0.495..0.505).contains(&t) && t < 0.97) || (0.01..0.02).contains(&t)
            })
            .collect();
        let factor =
            CholeskyFactor::of_principal(&pattern, &values, &base, Parallelism::Sequential)
                .unwrap();
        assert!(factor.is_split());
        assert!(keep.iter().zip(&base).any(|(k, b)| *k && !*b));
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
        let none = FreedRows::default();
        assert_eq!(
            ChangedRows::new(&factor, &[3, n as u32], none, usize::MAX).unwrap_err(),
            LinalgError::RowOutOfRange { row: n, dim: n }
        );
        assert_eq!(
            ChangedRows::new(&factor, &[3, 5, 3], none, usize::MAX).unwrap_err(),
            LinalgError::HeldTwice { row: 3 }
        );
        let coupled_outside = FreedRows {
            count: 1,
            couplings: &[(0, n as u32, -1.0)],
            block: &[4.0],
        };
        assert_eq!(
            ChangedRows::new(&factor, &[], coupled_outside, usize::MAX).unwrap_err(),
            LinalgError::RowOutOfRange { row: n, dim: n }
        );
        let no_block = FreedRows {
            count: 1,
            couplings: &[(0, 2, -1.0)],
            block: &[],
        };
        assert_eq!(
            ChangedRows::new(&factor, &[], no_block, usize::MAX).unwrap_err(),
            LinalgError::ValueCountMismatch {
                expected: 1,
                found: 0
            }
        );
        assert!(
            ChangedRows::new(&factor, &[0, 1, 2], none, 3)
                .unwrap()
                .is_none()
        );
    }
}
