//! The factorized constrained system ([`FactoredSystem`]), one per factorization, and the
//! [`Changes`] with which a solver of another handle set solves through it.

use std::sync::Arc;

use super::ArapError;
use super::layout::{HandleLayout, Role};
use super::operators::ArapOperators;
use crate::linalg::{ChangedRows, CholeskyFactor, FreedRows, Parallelism};

/// The vertices a handle set holds that its factor has free, and those it frees that its
/// factor holds, taken up by a correction of each solve ([`ChangedRows`]); and what the
/// right-hand side and the gradient need for the freed ones.
#[derive(Debug)]
pub(super) struct Changes {
    pub(super) rows: ChangedRows,
    /// The freed vertices, in `rows`' order of freed rows.
    pub(super) freed: Vec<u32>,
    /// `(free row i, held vertex c, L_ic)`: the couplings moved to the right-hand side under
    /// this handle set (the factor's own, less those of the freed vertices, plus those of the
    /// freed vertices to the vertices still held).
    pub(super) couplings: Arc<[(u32, u32, f64)]>,
    /// `(row, column, value)`: the matrix's entries in the freed vertices' rows and columns that
    /// the factor's matrix has as identity rows (for the L-BFGS gradient).
    pub(super) freed_entries: Vec<(u32, u32, f64)>,
}

/// The constrained system a factor was computed for: one per factorization, shared by the
/// solvers that hold or free a few more vertices through it ([`ChangedRows`]).
#[derive(Debug)]
pub(super) struct FactoredSystem {
    /// Per vertex, how the factor's matrix treats it (the slots are those of the handle set it
    /// was factorized for).
    pub(super) roles: Vec<Role>,
    /// `(free row i, held vertex c, L_ic)`: the coupling moved to the right-hand side.
    pub(super) couplings: Arc<[(u32, u32, f64)]>,
    pub(super) factor: CholeskyFactor,
    /// The constrained matrix's values (lower triangle), for the L-BFGS gradient.
    pub(super) values: Vec<f64>,
    /// Per vertex, its position in the factor (`u32::MAX` when it is not a row of it).
    pub(super) position: Vec<u32>,
    /// The layout of the handle set the factor was computed for, in the order it was given.
    pub(super) layout: Arc<HandleLayout>,
}

/// At most this many vertices are held or freed after factorization
/// ([`ArapSolver::with_handles`](super::ArapSolver::with_handles)): the correction's setup grows with their square.
pub(super) const MOST_CHANGED: usize = 256;

/// The correction for vertices held or freed after factorization may read at most this share
/// of the factor's values per solve (its values, read twice, against the factor's, read twice).
const CHANGED_SHARE: usize = 8;

impl FactoredSystem {
    /// The matrix for `roles` (the Laplacian, the soft handles' diagonal terms, identity rows for
    /// held vertices, whose couplings move to the right-hand side) and the factor of its free
    /// vertices' block.
    pub(super) fn new(
        ops: &ArapOperators,
        roles: Vec<Role>,
        layout: Arc<HandleLayout>,
        par: Parallelism,
    ) -> Result<Self, ArapError> {
        let pattern = &ops.pattern;
        let mut values = ops.laplacian.clone();
        let mut couplings = Vec::new();
        for (v, role) in roles.iter().enumerate() {
            match *role {
                Role::Free => {}
                Role::Soft { d, .. } => values[pattern.diagonal_slot(v)] += d,
                Role::Hard { .. } | Role::Pinned => {
                    for &(s, other) in ops.vertex_slots.of(v) {
                        let lic = ops.laplacian[s as usize];
                        if lic != 0.0 && !roles[other as usize].is_held() {
                            couplings.push((other, v as u32, lic));
                        }
                        values[s as usize] = 0.0;
                    }
                    values[pattern.diagonal_slot(v)] = 1.0;
                }
            }
        }
        couplings.sort_unstable_by_key(|c| c.0);
        let couplings = couplings.into();
        // the held rows are identity rows: the factor is the free vertices' block alone
        let free: Vec<bool> = roles.iter().map(|r| !r.is_held()).collect();
        let factor = CholeskyFactor::of_principal(pattern, &values, &free, par)?;
        let mut position = vec![u32::MAX; roles.len()];
        for (k, &p) in factor.permutation().iter().enumerate() {
            position[p as usize] = k as u32;
        }
        Ok(Self {
            roles,
            couplings,
            factor,
            values,
            position,
            layout,
        })
    }

    /// The most values a correction of this system's factor may have (`CHANGED_SHARE`).
    pub(super) fn most_correction_values(&self) -> usize {
        self.factor.nnz() / CHANGED_SHARE
    }

    /// The correction with which this system's factor solves for `roles`, when it can: `roles`
    /// keep its matrix on the vertices both leave free (the same soft handles there), and hold
    /// or free at most `most` (and at most `MOST_CHANGED`) vertices against its own, whose
    /// correction reads at most a `CHANGED_SHARE`th of the factor's values. A correction that
    /// round-off makes fail is `None` too: a factorization.
    pub(super) fn changes(
        &self,
        ops: &ArapOperators,
        roles: &[Role],
        most: usize,
    ) -> Option<Changes> {
        let mut positions = Vec::new();
        // the freed vertices, with the soft diagonal term they take
        let mut freed: Vec<(u32, f64)> = Vec::new();
        for (v, (&factored, &wanted)) in self.roles.iter().zip(roles).enumerate() {
            match (factored, wanted) {
                (f, w) if f.is_held() && w.is_held() => {}
                (f, w) if !f.is_held() && w.is_held() => positions.push(self.position[v]),
                (f, Role::Free) if f.is_held() => freed.push((v as u32, 0.0)),
                (f, Role::Soft { d, .. }) if f.is_held() => freed.push((v as u32, d)),
                (Role::Free, Role::Free) => {}
                (Role::Soft { d: a, .. }, Role::Soft { d: b, .. }) if a == b => {}
                _ => return None,
            }
        }
        if positions.len() + freed.len() > most.min(MOST_CHANGED) {
            return None;
        }
        let kr = freed.len();
        let (mut block, mut linked) = (vec![0.0; kr * kr], Vec::new());
        let mut changes = Changes {
            rows: ChangedRows::default(),
            freed: freed.iter().map(|f| f.0).collect(),
            couplings: self.couplings.clone(),
            freed_entries: Vec::new(),
        };
        if kr > 0 {
            let mut index = vec![u32::MAX; roles.len()];
            for (b, &(v, _)) in freed.iter().enumerate() {
                index[v as usize] = b as u32;
            }
            // the couplings of the vertices still held to those freed no longer move over
            let mut couplings: Vec<_> = self
                .couplings
                .iter()
                .filter(|c| index[c.1 as usize] == u32::MAX)
                .copied()
                .collect();
            let entries = &mut changes.freed_entries;
            for (b, &(r, d)) in freed.iter().enumerate() {
                let diagonal = ops.laplacian[ops.pattern.diagonal_slot(r as usize)] + d;
                block[b * kr + b] = diagonal;
                entries.push((r, r, diagonal));
                for &(s, j) in ops.vertex_slots.of(r as usize) {
                    let l = ops.laplacian[s as usize];
                    if l == 0.0 {
                        continue;
                    }
                    if roles[j as usize].is_held() && self.roles[j as usize].is_held() {
                        // still held: its coupling to the freed vertex moves over
                        couplings.push((r, j, l));
                        continue;
                    }
                    entries.push((r, j, l));
                    match index[j as usize] {
                        u32::MAX => {
                            // a row of the factor
                            linked.push((b as u32, self.position[j as usize], l));
                            entries.push((j, r, l));
                        }
                        other => block[b * kr + other as usize] = l,
                    }
                }
            }
            couplings.sort_unstable_by_key(|c| c.0);
            changes.couplings = couplings.into();
        }
        let freed = FreedRows {
            count: kr,
            couplings: &linked,
            block: &block,
        };
        changes.rows = ChangedRows::new(
            &self.factor,
            &positions,
            freed,
            self.most_correction_values(),
        )
        .ok()
        .flatten()?;
        Some(changes)
    }
}
