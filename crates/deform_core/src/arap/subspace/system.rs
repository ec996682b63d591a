//! Per handle layout: the reduced system of a subspace, precomputed once: its matrix `A` and
//! dense Cholesky factor, the per-cluster covariance operators `K_c`, and `G = A⁻¹K`, so that
//! an iteration is two small dense products and `C` rotation fits.
//!
//! With `D` the `4m × 3` displacement of the transforms (in a frame centred on the mesh and
//! scaled to it, so that the system is well conditioned wherever the mesh sits), the shape is
//! `x = P + B D`, a cell's deformed edge is `d_t = e_t + (β_t D)ᵀ` with `β_t = B_a − B_b`, and
//!
//! ```text
//! E(D, R) = Σ_t w_t ‖d_t − R_c(t) e_t‖² + Σ_v λ_v ‖x_v − t_v‖²
//!         = tr(Dᵀ A D) − 2 tr(Dᵀ (K R̂ + q)) + const,
//! S_c     = Σ_{t ∈ c} w_t d_t e_tᵀ = S⁰_c + Dᵀ K_c          (the local step's covariance)
//! D*(R)   = A⁻¹ (K R̂ + q) = G R̂ + g                         (the global step)
//! ```
//!
//! with `R̂` the clusters' rotations stacked (`R_cᵀ`), `q = Σ_v λ_v B_vᵀ (t_v − p_v) − Σ_c K_c`
//! from the frame's targets and `g = A⁻¹ q` its one back-substitution.

use std::sync::Arc;
use std::sync::atomic::Ordering;

use glam::{DMat3, DVec3};

use super::clusters::RotationClusters;
use super::error::SubspaceError;
use super::weights::Subspace;
use crate::arap::layout::{Role, assign_roles};
use crate::arap::solver::NEXT_SOLVER_ID;
use crate::arap::{ArapOperators, Handle};
use crate::linalg::{LinalgError, cholesky_in_place, cholesky_solve_in_place};

/// A hard handle's penalty weight relative to its vertex's stiffness, unless set otherwise
/// ([`SubspaceSettings::hard_weight`](super::SubspaceSettings::hard_weight)).
pub const DEFAULT_HARD_WEIGHT: f64 = 1e4;

/// The pull of every transform towards the rest (`D = 0`): `RIDGE` times each of `A`'s diagonal
/// entries, plus `RIDGE²` times their mean. It decides the directions that move no vertex (the
/// linear part of a function whose weights lie on a plane, say), so that the factor is never
/// singular, and moves the others by about `RIDGE` of their own stiffness (a diagonal-relative
/// ridge: a smooth function's translation has a stiffness many orders below a held one's).
const RIDGE: f64 = 1e-11;

/// The per-handle-layout subspace ARAP solver: the reduced system of a [`Subspace`] with its
/// [`RotationClusters`] for one set of handles, factorized. Build it when the handle layout
/// changes; [`solve`](Self::solve) every frame, each instance with its own
/// [`SubspaceWorkspace`](super::SubspaceWorkspace). See the [module docs](super).
#[derive(Debug)]
pub struct SubspaceSolver {
    pub(super) id: u64,
    pub(super) ops: Arc<ArapOperators>,
    pub(super) subspace: Arc<Subspace>,
    pub(super) clusters: Arc<RotationClusters>,
    pub(super) handles: Vec<Handle>,
    pub(super) offsets: Vec<usize>,
    /// `(vertex, target slot, λ)`: held and soft vertices, and pinned ones (slot `u32::MAX`,
    /// held at rest).
    pub(super) constrained: Vec<(u32, u32, f64)>,
    pub(super) frame: Frame,
    /// `4m`.
    pub(super) dim: usize,
    /// `A`, `dim × dim` row-major (for the energy of a start that is not a global step's).
    pub(super) a: Vec<f64>,
    /// Its Cholesky factor (lower triangle, row-major).
    pub(super) factor: Vec<f64>,
    /// `G = A⁻¹ K`, `dim × 3C` row-major.
    pub(super) g: Vec<f64>,
    /// `Kᵀ`, `3C × dim` row-major.
    pub(super) kt: Vec<f64>,
    /// `Σ_c K_c`, by row.
    pub(super) k_sum: Vec<DVec3>,
    /// `S⁰_c`: each cluster's rest covariance.
    pub(super) rest_cov: Vec<DMat3>,
    /// `Σ_t w_t ‖e_t‖²`.
    pub(super) rest_energy: f64,
    /// Per handle, its vertices' contribution to the frame's right-hand side and handle energy
    /// as moments of their rest positions, for targets that are a transform of them.
    pub(super) moments: Vec<HandleMoments>,
    /// Per entry of `constrained`, its handle (`u32::MAX` for a pinned vertex).
    pub(super) entry_handle: Vec<u32>,
}

/// A handle's vertices `v` (weights `λ_v`, lifted basis rows `b(v)`, rest positions `p̃_v =
/// (p_v, 1)`) summed once: `P = Σ λ_v b(v)ᵀ p̃_vᵀ` (`4m × 4`) and `Q = Σ λ_v p̃_v p̃_vᵀ`
/// (`4 × 4`). For targets `t_v = A p_v + c`, with `E = [A − I | c]`, the frame's right-hand side
/// gains `P Eᵀ` and the handle energy `tr(E Q Eᵀ)`: `O(m)` a handle instead of `O(m)` a vertex.
#[derive(Debug, Clone, Default)]
pub(super) struct HandleMoments {
    pub(super) p: Vec<[f64; 4]>,
    pub(super) q: [[f64; 4]; 4],
}

/// Where the transforms act: `q̃ = ((p − center) / scale, 1)`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Frame {
    pub center: DVec3,
    pub scale: f64,
}

impl Frame {
    fn of(points: &[DVec3]) -> Self {
        let lo = points.iter().fold(DVec3::INFINITY, |a, p| a.min(*p));
        let hi = points.iter().fold(DVec3::NEG_INFINITY, |a, p| a.max(*p));
        let scale = (0.5 * (hi - lo).length()).max(f64::MIN_POSITIVE);
        let center = if points.is_empty() {
            DVec3::ZERO
        } else {
            0.5 * (lo + hi)
        };
        Self { center, scale }
    }

    /// `q̃` of a rest position.
    pub fn lifted(&self, p: DVec3) -> [f64; 4] {
        let q = (p - self.center) / self.scale;
        [q.x, q.y, q.z, 1.0]
    }
}

impl SubspaceSolver {
    /// Precomputes the reduced system of `subspace` with `clusters` for `handles` on `ops`'s
    /// mesh. Hard handles are held by a stiff penalty (`hard_weight` times the vertex's
    /// stiffness, [`DEFAULT_HARD_WEIGHT`] a sensible value: a handle the subspace can follow,
    /// such as an anchor region moved rigidly, then sits within about 1e-4 of its size of its
    /// targets), soft ones by their weight as in the full solver; components without a handle
    /// are held at rest, as there.
    pub fn new(
        ops: Arc<ArapOperators>,
        subspace: Arc<Subspace>,
        clusters: Arc<RotationClusters>,
        handles: &[Handle],
        hard_weight: f64,
    ) -> Result<Self, SubspaceError> {
        let n = ops.vertex_count();
        if subspace.vertex_count() != n || clusters.labels().len() != n {
            return Err(SubspaceError::VertexCountMismatch {
                subspace: subspace.vertex_count().min(clusters.labels().len()),
                mesh: n,
            });
        }
        if !(hard_weight.is_finite() && hard_weight > 0.0) {
            return Err(SubspaceError::InvalidHardWeight(hard_weight));
        }
        let (roles, offsets) = assign_roles(&ops, handles)?;
        for (h, handle) in handles.iter().enumerate() {
            if let Some(&v) = handle
                .vertices
                .iter()
                .find(|&&v| subspace.weights(v as usize).is_empty())
            {
                return Err(SubspaceError::HandleOutsideSubspace {
                    handle: h,
                    vertex: v,
                });
            }
        }
        let constrained = penalties(&ops, &roles, hard_weight);
        let frame = Frame::of(ops.rest_positions());
        let mut solver = Self {
            id: NEXT_SOLVER_ID.fetch_add(1, Ordering::Relaxed),
            dim: 4 * subspace.function_count(),
            ops,
            subspace,
            clusters,
            handles: handles.to_vec(),
            offsets,
            constrained,
            frame,
            a: Vec::new(),
            factor: Vec::new(),
            g: Vec::new(),
            kt: Vec::new(),
            k_sum: Vec::new(),
            rest_cov: Vec::new(),
            rest_energy: 0.0,
            moments: Vec::new(),
            entry_handle: Vec::new(),
        };
        solver.assemble();
        solver.sum_moments();
        solver.factorize()?;
        Ok(solver)
    }

    /// Calls `f(column, value)` for the entries of row `v` of `B` (`column = 4j + k`).
    #[inline]
    pub(super) fn for_basis(&self, v: usize, mut f: impl FnMut(usize, f64)) {
        let q = self.frame.lifted(self.ops.rest[v]);
        for &(j, w) in self.subspace.weights(v) {
            for (k, qk) in q.iter().enumerate() {
                f(4 * j as usize + k, w * qk);
            }
        }
    }

    /// Each handle's [`HandleMoments`] and each constrained entry's handle.
    fn sum_moments(&mut self) {
        let handle_of = |slot: u32| -> u32 {
            if slot == u32::MAX {
                return u32::MAX;
            }
            // the last handle whose range starts at or before the slot
            (self.offsets.partition_point(|&o| o <= slot as usize) - 1) as u32
        };
        let entry_handle: Vec<u32> = self.constrained.iter().map(|c| handle_of(c.1)).collect();
        let mut moments = vec![
            HandleMoments {
                p: vec![[0.0; 4]; self.dim],
                q: [[0.0; 4]; 4],
            };
            self.handles.len()
        ];
        for (&(v, _, lambda), &h) in self.constrained.iter().zip(&entry_handle) {
            let Some(m) = moments.get_mut(h as usize) else {
                continue;
            };
            let p = self.ops.rest[v as usize];
            let lifted = [p.x, p.y, p.z, 1.0];
            for i in 0..4 {
                for j in 0..4 {
                    m.q[i][j] += lambda * lifted[i] * lifted[j];
                }
            }
            self.for_basis(v as usize, |col, b| {
                for j in 0..4 {
                    m.p[col][j] += lambda * b * lifted[j];
                }
            });
        }
        self.moments = moments;
        self.entry_handle = entry_handle;
    }

    /// Row `v` of `B` (`(column, value)`, `column = 4j + k`) into `out`.
    pub(super) fn basis_row(&self, v: usize, out: &mut Vec<(u32, f64)>) {
        out.clear();
        let q = self.frame.lifted(self.ops.rest[v]);
        for &(j, w) in self.subspace.weights(v) {
            for (k, qk) in q.iter().enumerate() {
                out.push((4 * j + k as u32, w * qk));
            }
        }
    }

    /// `A` (without the ridge), `K`, `Σ K_c`, `S⁰_c` and the rest energy.
    fn assemble(&mut self) {
        let dim = self.dim;
        let mut a = vec![0.0; dim * dim];
        self.add_laplacian_block(&mut a);
        let mut row = Vec::new();
        for &(v, _, lambda) in &self.constrained {
            self.basis_row(v as usize, &mut row);
            add_outer(&mut a, dim, &row, &row, lambda);
        }
        self.a = a;
        self.assemble_covariance_operators();
    }

    /// `A += Σ_t w_t β_tᵀ β_t = κ Bᵀ L B`, a vertex's row of `L B` at a time.
    fn add_laplacian_block(&self, a: &mut [f64]) {
        let ops = &self.ops;
        let dim = self.dim;
        let mut lb = vec![0.0; dim];
        let mut touched: Vec<u32> = Vec::new();
        let mut mark = vec![false; dim];
        let (mut own, mut other) = (Vec::new(), Vec::new());
        for u in 0..ops.vertex_count() {
            let diagonal = ops.laplacian[ops.pattern.diagonal_slot(u)];
            let neighbours = ops
                .vertex_slots
                .of(u)
                .iter()
                .map(|&(s, o)| (o, ops.laplacian[s as usize]));
            for (v, l) in std::iter::once((u as u32, diagonal)).chain(neighbours) {
                self.basis_row(v as usize, &mut other);
                for &(c, b) in &other {
                    if !mark[c as usize] {
                        mark[c as usize] = true;
                        touched.push(c);
                    }
                    lb[c as usize] += ops.kappa * l * b;
                }
            }
            self.basis_row(u, &mut own);
            for &(r, b) in &own {
                let out = &mut a[r as usize * dim..(r as usize + 1) * dim];
                for &c in &touched {
                    out[c as usize] += b * lb[c as usize];
                }
            }
            for &c in &touched {
                lb[c as usize] = 0.0;
                mark[c as usize] = false;
            }
            touched.clear();
        }
    }

    /// `K` (stored as `Kᵀ`), `Σ_c K_c`, `S⁰_c` and `Σ_t w_t ‖e_t‖²` from every cell's terms.
    fn assemble_covariance_operators(&mut self) {
        let c_count = self.clusters.count();
        let dim = self.dim;
        let mut kt = vec![0.0; 3 * c_count * dim];
        let mut rest_cov = vec![DMat3::ZERO; c_count];
        let mut rest_energy = 0.0;
        let (mut ra, mut rb) = (Vec::new(), Vec::new());
        for i in 0..self.ops.vertex_count() {
            let c = self.clusters.labels()[i] as usize;
            for t in self.ops.cov.of(i) {
                let we = t.e * t.w;
                rest_cov[c] += DMat3::from_cols(we * t.e.x, we * t.e.y, we * t.e.z);
                rest_energy += we.dot(t.e);
                self.basis_row(t.a as usize, &mut ra);
                self.basis_row(t.b as usize, &mut rb);
                for (rows, sign) in [(&ra, 1.0), (&rb, -1.0)] {
                    for &(col, beta) in rows.iter() {
                        for r in 0..3 {
                            kt[(3 * c + r) * dim + col as usize] += sign * beta * we[r];
                        }
                    }
                }
            }
        }
        let mut k_sum = vec![DVec3::ZERO; dim];
        for k in 0..3 * c_count {
            for (col, s) in k_sum.iter_mut().enumerate() {
                s[k % 3] += kt[k * dim + col];
            }
        }
        self.kt = kt;
        self.k_sum = k_sum;
        self.rest_cov = rest_cov;
        self.rest_energy = rest_energy;
    }

    /// The ridge, the dense Cholesky factor of `A`, and `G = A⁻¹ K`, three columns (a
    /// cluster) at a time.
    fn factorize(&mut self) -> Result<(), SubspaceError> {
        let dim = self.dim;
        let mean_diagonal = (0..dim).map(|i| self.a[i * dim + i]).sum::<f64>() / dim as f64;
        let floor = RIDGE * RIDGE * mean_diagonal.max(f64::MIN_POSITIVE);
        for i in 0..dim {
            self.a[i * dim + i] += RIDGE * self.a[i * dim + i] + floor;
        }
        let mut factor = self.a.clone();
        cholesky_in_place(&mut factor, dim)
            .map_err(|index| SubspaceError::Linalg(LinalgError::NotPositiveDefinite { index }))?;
        let c_count = self.clusters.count();
        let mut g = vec![0.0; dim * 3 * c_count];
        let mut rhs = vec![[0.0; 3]; dim];
        for c in 0..c_count {
            for (row, b) in rhs.iter_mut().enumerate() {
                *b = std::array::from_fn(|r| self.kt[(3 * c + r) * dim + row]);
            }
            cholesky_solve_in_place::<3>(&factor, dim, &mut rhs);
            for (row, b) in rhs.iter().enumerate() {
                g[row * 3 * c_count + 3 * c..row * 3 * c_count + 3 * c + 3].copy_from_slice(b);
            }
        }
        self.factor = factor;
        self.g = g;
        Ok(())
    }

    /// The per-topology operators.
    pub fn operators(&self) -> &Arc<ArapOperators> {
        &self.ops
    }

    /// The weights.
    pub fn subspace(&self) -> &Arc<Subspace> {
        &self.subspace
    }

    /// The rotation clusters.
    pub fn clusters(&self) -> &Arc<RotationClusters> {
        &self.clusters
    }

    /// The handles this solver was built with.
    pub fn handles(&self) -> &[Handle] {
        &self.handles
    }

    /// Number of weight functions (transforms) `m`.
    pub fn function_count(&self) -> usize {
        self.subspace.function_count()
    }

    /// Number of rotation clusters `C`.
    pub fn cluster_count(&self) -> usize {
        self.clusters.count()
    }

    /// Bytes of the precomputed reduced system (`A`, its factor, `G`, `Kᵀ`), shared by every
    /// instance that uses this solver.
    pub fn system_bytes(&self) -> usize {
        8 * (self.a.len() + self.factor.len() + self.g.len() + self.kt.len())
    }
}

/// `a += λ xᵀ y` for sparse rows `x`, `y` (`(column, value)`).
fn add_outer(a: &mut [f64], dim: usize, x: &[(u32, f64)], y: &[(u32, f64)], lambda: f64) {
    for &(r, xv) in x {
        for &(c, yv) in y {
            a[r as usize * dim + c as usize] += lambda * xv * yv;
        }
    }
}

/// `(vertex, slot, λ)` of every constrained vertex: `κ d` for soft ones, `κ · hard_weight ·
/// stiffness` for hard and pinned ones (slot `u32::MAX` for pinned).
fn penalties(ops: &ArapOperators, roles: &[Role], hard_weight: f64) -> Vec<(u32, u32, f64)> {
    let stiffness = |v: usize| {
        ops.laplacian[ops.pattern.diagonal_slot(v)]
            .abs()
            .max(1e-3 * ops.mean_diagonal)
            .max(f64::MIN_POSITIVE)
    };
    roles
        .iter()
        .enumerate()
        .filter_map(|(v, role)| {
            let hard = ops.kappa * hard_weight * stiffness(v);
            match *role {
                Role::Free => None,
                Role::Hard { slot } => Some((v as u32, slot, hard)),
                Role::Soft { slot, d } => Some((v as u32, slot, ops.kappa * d)),
                Role::Pinned => Some((v as u32, u32::MAX, hard)),
            }
        })
        .collect()
}
