//! The subspace itself: per-vertex weights of `m` weight functions, stored sparse (a vertex
//! lists the functions that reach it), from a skin, a dense matrix or the biharmonic design.

use super::error::SubspaceError;
use super::{MAX_FUNCTIONS, check_function_count};

/// Per-vertex weights of `m` weight functions: the shape of the subspace is
///
/// ```text
/// x_v = p_v + Σ_j w_j(v) (T_j − I) [p_v; 1]
/// ```
///
/// for `m` affine transforms `T_j` (3×4). Where the weights of a vertex sum to 1 (a skin, the
/// biharmonic design) this is linear blend skinning, `x_v = Σ_j w_j(v) T_j [p_v; 1]`, which a
/// GPU skin plays as it is; a vertex whose weights are all zero keeps its rest position, and
/// extra functions added to a skin ([`extended`](Self::extended)) add their transforms'
/// displacements on top of it.
///
/// Build it once per mesh (from the skin's joint weights, [`from_joint_weights`](Self::from_joint_weights);
/// from any dense matrix, [`from_dense`](Self::from_dense); or computed,
/// [`biharmonic`](Self::biharmonic)) and share it between solvers.
#[derive(Debug, Clone, PartialEq)]
pub struct Subspace {
    function_count: usize,
    /// Per vertex, its entries at `offsets[v]..offsets[v + 1]`.
    offsets: Vec<u32>,
    /// `(function, weight)`, by vertex, in increasing function order.
    entries: Vec<(u32, f64)>,
}

impl Subspace {
    /// The subspace of `rows`: per vertex, `(function, weight)` pairs (any order; repeated
    /// functions are summed; zero weights dropped).
    pub(super) fn from_rows(
        function_count: usize,
        rows: impl ExactSizeIterator<Item = Vec<(u32, f64)>>,
    ) -> Self {
        let mut offsets = Vec::with_capacity(rows.len() + 1);
        offsets.push(0u32);
        let mut entries: Vec<(u32, f64)> = Vec::new();
        for mut row in rows {
            row.sort_unstable_by_key(|e| e.0);
            let start = entries.len();
            for (f, w) in row {
                if entries.len() > start && entries[entries.len() - 1].0 == f {
                    let last = entries.len() - 1;
                    entries[last].1 += w;
                } else {
                    entries.push((f, w));
                }
            }
            let mut keep = start;
            for k in start..entries.len() {
                if entries[k].1 != 0.0 {
                    entries[keep] = entries[k];
                    keep += 1;
                }
            }
            entries.truncate(keep);
            offsets.push(entries.len() as u32);
        }
        Self {
            function_count,
            offsets,
            entries,
        }
    }

    /// The subspace of a dense `vertex_count × function_count` weight matrix, row-major (one
    /// row per vertex). Weights may be negative; they must be finite.
    pub fn from_dense(
        vertex_count: usize,
        function_count: usize,
        weights: &[f32],
    ) -> Result<Self, SubspaceError> {
        check_function_count(function_count)?;
        let expected = vertex_count.saturating_mul(function_count);
        if weights.len() != expected {
            return Err(SubspaceError::WeightLength {
                what: "dense weights",
                expected,
                found: weights.len(),
            });
        }
        check_finite(weights.chunks(function_count.max(1)))?;
        let rows = weights.chunks(function_count).map(|row| {
            row.iter()
                .enumerate()
                .filter(|e| *e.1 != 0.0)
                .map(|(f, &w)| (f as u32, w as f64))
                .collect()
        });
        Ok(Self::from_rows(function_count, rows))
    }

    /// The subspace of a skin: per vertex four joint indices and their weights (glTF's
    /// `JOINTS_0` and `WEIGHTS_0`), with `joint_count` joints, each joint a weight function.
    /// A joint named twice in a vertex has the sum of its weights.
    pub fn from_joint_weights(
        joint_count: usize,
        joints: &[[u16; 4]],
        weights: &[[f32; 4]],
    ) -> Result<Self, SubspaceError> {
        check_function_count(joint_count)?;
        if joints.len() != weights.len() {
            return Err(SubspaceError::WeightLength {
                what: "joint weights (one per joint index)",
                expected: joints.len(),
                found: weights.len(),
            });
        }
        check_finite(weights.iter().map(|w| w.as_slice()))?;
        for (vertex, (j, w)) in joints.iter().zip(weights).enumerate() {
            if let Some(k) = (0..4).find(|&k| w[k] != 0.0 && j[k] as usize >= joint_count) {
                return Err(SubspaceError::FunctionOutOfRange {
                    vertex,
                    function: j[k] as usize,
                    count: joint_count,
                });
            }
        }
        let rows = joints
            .iter()
            .zip(weights)
            .map(|(j, w)| (0..4).map(|k| (j[k] as u32, w[k] as f64)).collect());
        Ok(Self::from_rows(joint_count, rows))
    }

    /// This subspace with the functions of `extra` after its own (function `j` of `extra`
    /// becomes `function_count() + j`): more freedom for a skin, say, from a
    /// [`biharmonic`](Self::biharmonic) design on the same mesh.
    pub fn extended(&self, extra: &Subspace) -> Result<Self, SubspaceError> {
        if extra.vertex_count() != self.vertex_count() {
            return Err(SubspaceError::VertexCountMismatch {
                subspace: extra.vertex_count(),
                mesh: self.vertex_count(),
            });
        }
        let total = self.function_count + extra.function_count;
        check_function_count(total)?;
        let shift = self.function_count as u32;
        let rows = (0..self.vertex_count()).map(|v| {
            let own = self.weights(v).iter().copied();
            own.chain(extra.weights(v).iter().map(|&(f, w)| (f + shift, w)))
                .collect()
        });
        Ok(Self::from_rows(total, rows))
    }

    /// This subspace with at most `most` weights per vertex (the largest in magnitude), each
    /// vertex's kept weights scaled so that their sum is that of all its weights (when that sum
    /// is not about zero). A GPU skin plays four influences per vertex; fewer also make the
    /// precomputation and the clustering cheaper, at the price of a subspace a little less smooth.
    pub fn truncated(&self, most: usize) -> Self {
        let rows = (0..self.vertex_count()).map(|v| keep_largest(self.weights(v).to_vec(), most));
        Self::from_rows(self.function_count, rows)
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.offsets.len() - 1
    }

    /// Number of weight functions (`m`), at most [`MAX_FUNCTIONS`].
    pub fn function_count(&self) -> usize {
        self.function_count
    }

    /// The non-zero weights of vertex `v`, `(function, weight)` in increasing function order.
    pub fn weights(&self, v: usize) -> &[(u32, f64)] {
        &self.entries[self.offsets[v] as usize..self.offsets[v + 1] as usize]
    }

    /// The most non-zero weights any vertex has.
    pub fn max_influences(&self) -> usize {
        self.offsets
            .windows(2)
            .map(|w| (w[1] - w[0]) as usize)
            .max()
            .unwrap_or(0)
    }

    /// Number of stored (non-zero) weights.
    pub fn nnz(&self) -> usize {
        self.entries.len()
    }
}

/// `row` with at most `most` entries, the largest in magnitude, scaled so that their sum is
/// that of all of them (unless either sum is about zero).
pub(super) fn keep_largest(mut row: Vec<(u32, f64)>, most: usize) -> Vec<(u32, f64)> {
    row.retain(|e| e.1 != 0.0);
    if row.len() > most {
        let sum: f64 = row.iter().map(|e| e.1).sum();
        row.sort_unstable_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
        row.truncate(most);
        let kept: f64 = row.iter().map(|e| e.1).sum();
        if kept.abs() > 1e-6 && sum.abs() > 1e-6 {
            row.iter_mut().for_each(|e| e.1 *= sum / kept);
        }
    }
    row
}

/// A typed error for the first non-finite weight of `rows` (one slice per vertex).
fn check_finite<'a>(rows: impl Iterator<Item = &'a [f32]>) -> Result<(), SubspaceError> {
    for (vertex, row) in rows.enumerate() {
        if let Some(function) = row.iter().position(|w| !w.is_finite()) {
            return Err(SubspaceError::NonFiniteWeight {
                vertex,
                function,
                value: row[function],
            });
        }
    }
    Ok(())
}

const _: () = assert!(MAX_FUNCTIONS <= u16::MAX as usize);
