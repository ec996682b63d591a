//! Per-topology ARAP data.

use std::sync::Arc;
use std::sync::atomic::AtomicU64;

use glam::DVec3;

use super::{ArapEnergy, ArapError, ArapOptions};
use crate::linalg::SymmetricPattern;
use crate::mesh::{TriMesh, UnionFind, has_repeated_index};
use crate::operators::cotangent_weights;

/// One term of a vertex's covariance `C_i = Σ w (x_a − x_b) eᵀ`, with `e = p_a − p_b` at rest.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CovTerm {
    pub a: u32,
    pub b: u32,
    pub w: f64,
    pub e: DVec3,
}

/// One term of a vertex's right-hand side: `(R_self + R_o1 [+ R_o2]) g`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RhsTerm {
    pub o1: u32,
    /// `u32::MAX` when the term has one other rotation (spokes).
    pub o2: u32,
    pub g: DVec3,
}

static NEXT_OPERATORS_ID: AtomicU64 = AtomicU64::new(1);

/// Compressed per-vertex lists.
#[derive(Debug, Clone)]
pub(crate) struct PerVertex<T> {
    pub offsets: Vec<u32>,
    pub items: Vec<T>,
}

impl<T> PerVertex<T> {
    /// Groups `(owner, item)` pairs by owner, keeping their order within an owner (a counting
    /// sort: linear, no comparison sort).
    fn build(n: usize, pairs: Vec<(u32, T)>) -> Self
    where
        T: Copy,
    {
        let mut offsets = vec![0u32; n + 1];
        for (v, _) in &pairs {
            offsets[*v as usize + 1] += 1;
        }
        for i in 0..n {
            offsets[i + 1] += offsets[i];
        }
        let mut next: Vec<u32> = offsets[..n].to_vec();
        let mut order = vec![0u32; pairs.len()];
        for (k, (v, _)) in pairs.iter().enumerate() {
            let slot = &mut next[*v as usize];
            order[*slot as usize] = k as u32;
            *slot += 1;
        }
        let items = order.iter().map(|&k| pairs[k as usize].1).collect();
        Self { offsets, items }
    }

    #[inline]
    pub fn of(&self, i: usize) -> &[T] {
        &self.items[self.offsets[i] as usize..self.offsets[i + 1] as usize]
    }
}

/// Everything ARAP needs that depends only on the rest mesh and the energy: rest positions,
/// covariance and right-hand-side stencils, the cotangent Laplacian's values and sparsity
/// pattern, and the weighted connected components.
///
/// Build once per mesh and share it (`Arc`) between solvers; see the [module docs](super).
#[derive(Debug)]
pub struct ArapOperators {
    /// Unique per instance: workspaces of solvers on the same operators can hand over their fit.
    pub(crate) id: u64,
    pub(crate) options: ArapOptions,
    pub(crate) rest: Vec<DVec3>,
    pub(crate) cov: PerVertex<CovTerm>,
    /// Per vertex, the vertices whose covariance reads its position (the inverse of `cov`), so
    /// that a frame refits only the rotations its moved vertices reach.
    pub(crate) readers: PerVertex<u32>,
    /// `Σ w ‖e‖²` over each vertex's covariance terms.
    pub(crate) rest_energy: Vec<f64>,
    pub(crate) rhs: PerVertex<RhsTerm>,
    /// `Σ g` over each vertex's rhs terms (multiplied by its own rotation).
    pub(crate) rhs_self: Vec<DVec3>,
    /// Smooth rotations: neighbours and clamped weights.
    pub(crate) smooth: PerVertex<(u32, f64)>,
    /// `α·A` for smooth rotations, else 0.
    pub(crate) smooth_weight: f64,
    pub(crate) laplacian: Vec<f64>,
    pub(crate) pattern: Arc<SymmetricPattern>,
    /// Off-diagonal slots touching each vertex (its row and column), with the other vertex.
    pub(crate) vertex_slots: PerVertex<(u32, u32)>,
    pub(crate) component: Vec<u32>,
    pub(crate) component_count: usize,
    /// Energy scale `κ` (gradient = 2κ(Lx − b)): 2 for spokes, 3 for spokes-and-rims.
    pub(crate) kappa: f64,
    pub(crate) mean_diagonal: f64,
}

impl ArapOperators {
    /// Precomputes the per-topology data for `mesh` (its positions are the rest shape).
    pub fn new(mesh: &TriMesh, options: ArapOptions) -> Result<Self, ArapError> {
        if let ArapEnergy::SmoothRotations { alpha } = options.energy
            && (!alpha.is_finite() || alpha < 0.0)
        {
            return Err(ArapError::InvalidAlpha(alpha));
        }
        let n = mesh.vertex_count();
        let rest = mesh.positions_f64();
        let weights = cotangent_weights(mesh, options.cotangent_policy);
        let tris = mesh.triangles();

        // Laplacian pattern over edges of all triangles with distinct indices, so the pattern
        // does not depend on values.
        let pattern = Arc::new(SymmetricPattern::from_pairs(
            n,
            tris.iter()
                .filter(|t| !has_repeated_index(t))
                .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]),
        ));
        let mut laplacian = vec![0.0; pattern.nnz()];
        let mut edge_weight: Vec<((u32, u32), f64)> = Vec::with_capacity(tris.len() * 3);
        let mut uf = UnionFind::new(n);
        for (t, w) in tris.iter().zip(&weights) {
            // degenerate triangles have all-zero weights (the three cotangents of a real
            // triangle cannot all vanish) and contribute nothing
            if w.iter().all(|&x| x == 0.0) {
                continue;
            }
            for k in 0..3 {
                let (i, j) = (t[(k + 1) % 3], t[(k + 2) % 3]);
                let s = pattern
                    .slot(i as usize, j as usize)
                    .expect("edge in pattern");
                laplacian[s] -= w[k];
                laplacian[pattern.diagonal_slot(i as usize)] += w[k];
                laplacian[pattern.diagonal_slot(j as usize)] += w[k];
                edge_weight.push(((i.min(j), i.max(j)), w[k]));
            }
            uf.union(t[0] as usize, t[1] as usize);
            uf.union(t[0] as usize, t[2] as usize);
        }
        let (component, component_count) = uf.labels();

        // Summed edge weights w_ij.
        edge_weight.sort_by_key(|e| e.0);
        let mut edges: Vec<(u32, u32, f64)> = Vec::new();
        for ((i, j), w) in edge_weight {
            match edges.last_mut() {
                Some(last) if (last.0, last.1) == (i, j) => last.2 += w,
                _ => edges.push((i, j, w)),
            }
        }

        let (cov, rhs, kappa) = match options.energy {
            ArapEnergy::Spokes | ArapEnergy::SmoothRotations { .. } => {
                spokes_stencils(n, &rest, &edges)
            }
            ArapEnergy::SpokesAndRims => rims_stencils(n, &rest, tris, &weights),
        };
        let rest_energy = (0..n)
            .map(|i| cov.of(i).iter().map(|t| t.w * t.e.length_squared()).sum())
            .collect();
        let mut read: Vec<(u32, u32)> = (0..n)
            .flat_map(|i| {
                cov.of(i)
                    .iter()
                    .flat_map(move |t| [(t.a, i as u32), (t.b, i as u32)])
            })
            .collect();
        read.sort_unstable();
        read.dedup();
        let readers = PerVertex::build(n, read);
        let rhs_self = (0..n)
            .map(|i| rhs.of(i).iter().map(|t| t.g).sum())
            .collect();

        let (smooth, smooth_weight) = match options.energy {
            ArapEnergy::SmoothRotations { alpha } => {
                let area: f64 = (0..mesh.triangle_count())
                    .filter(|&f| weights[f].iter().any(|&x| x != 0.0))
                    .map(|f| mesh.triangle_area(f))
                    .sum();
                let pairs = edges
                    .iter()
                    .filter(|e| e.2 > 0.0)
                    .flat_map(|&(i, j, w)| [(i, (j, w)), (j, (i, w))])
                    .collect();
                (PerVertex::build(n, pairs), alpha * area)
            }
            _ => (PerVertex::build(n, Vec::new()), 0.0),
        };

        let mut slots = Vec::with_capacity(edges.len() * 2);
        for c in 0..n {
            for (r, s) in pattern.column(c) {
                if r != c {
                    slots.push((c as u32, (s as u32, r as u32)));
                    slots.push((r as u32, (s as u32, c as u32)));
                }
            }
        }
        let vertex_slots = PerVertex::build(n, slots);
        let mean_diagonal = (0..n)
            .map(|i| laplacian[pattern.diagonal_slot(i)].abs())
            .sum::<f64>()
            / n as f64;
        Ok(Self {
            id: NEXT_OPERATORS_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed),
            options,
            rest,
            cov,
            readers,
            rest_energy,
            rhs,
            rhs_self,
            smooth,
            smooth_weight,
            laplacian,
            pattern,
            vertex_slots,
            component,
            component_count,
            kappa,
            mean_diagonal,
        })
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.rest.len()
    }

    /// The options these operators were built with.
    pub fn options(&self) -> ArapOptions {
        self.options
    }

    /// Rest positions, #V.
    pub fn rest_positions(&self) -> &[DVec3] {
        &self.rest
    }

    /// Number of connected components through non-degenerate triangles (isolated vertices count).
    pub fn component_count(&self) -> usize {
        self.component_count
    }

    /// Component label of each vertex, #V.
    pub fn components(&self) -> &[u32] {
        &self.component
    }

    /// Approximate heap bytes held by these operators (excluding the pattern's indices).
    pub fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        self.rest.len() * size_of::<DVec3>()
            + self.cov.items.len() * size_of::<CovTerm>()
            + self.readers.items.len() * 4
            + self.readers.offsets.len() * 4
            + self.rhs.items.len() * size_of::<RhsTerm>()
            + self.laplacian.len() * 8 * 2
            + self.vertex_slots.items.len() * 8
            + self.rest.len() * (8 + 24 + 8 + 4 + 1)
    }

    /// The ARAP energy of `positions` (#V) with the optimal rotations (no handle terms).
    pub fn energy(&self, positions: &[glam::Vec3]) -> Result<f64, ArapError> {
        if positions.len() != self.vertex_count() {
            return Err(ArapError::LengthMismatch {
                what: "positions",
                expected: self.vertex_count(),
                found: positions.len(),
            });
        }
        let x: Vec<DVec3> = positions.iter().map(|p| p.as_dvec3()).collect();
        let mut rot = vec![glam::DMat3::IDENTITY; x.len()];
        let prev = rot.clone();
        Ok(super::local_step::local_step(
            self,
            &x,
            &prev,
            &mut rot,
            crate::linalg::Parallelism::Sequential,
        ))
    }
}

type Stencils = (PerVertex<CovTerm>, PerVertex<RhsTerm>, f64);

fn spokes_stencils(n: usize, rest: &[DVec3], edges: &[(u32, u32, f64)]) -> Stencils {
    let mut cov = Vec::with_capacity(edges.len() * 2);
    let mut rhs = Vec::with_capacity(edges.len() * 2);
    // edges of weight zero (a right angle opposite on both sides, or clamped) contribute nothing
    for &(i, j, w) in edges.iter().filter(|e| e.2 != 0.0) {
        let e = rest[i as usize] - rest[j as usize];
        cov.push((i, CovTerm { a: i, b: j, w, e }));
        cov.push((
            j,
            CovTerm {
                a: j,
                b: i,
                w,
                e: -e,
            },
        ));
        // b_i = Σ_j (w/2)(R_i + R_j) e_ij
        rhs.push((
            i,
            RhsTerm {
                o1: j,
                o2: u32::MAX,
                g: 0.5 * w * e,
            },
        ));
        rhs.push((
            j,
            RhsTerm {
                o1: i,
                o2: u32::MAX,
                g: -0.5 * w * e,
            },
        ));
    }
    (PerVertex::build(n, cov), PerVertex::build(n, rhs), 2.0)
}

fn rims_stencils(n: usize, rest: &[DVec3], tris: &[[u32; 3]], weights: &[[f64; 3]]) -> Stencils {
    let mut cov = Vec::with_capacity(tris.len() * 9);
    let mut rhs = Vec::with_capacity(tris.len() * 3);
    for (t, w) in tris.iter().zip(weights) {
        if w.iter().all(|&x| x == 0.0) {
            continue;
        }
        for corner in 0..3 {
            let i = t[corner];
            // all three edges of the triangle belong to the cell of each of its corners
            for k in (0..3).filter(|&k| w[k] != 0.0) {
                let (a, b) = (t[(k + 1) % 3], t[(k + 2) % 3]);
                cov.push((
                    i,
                    CovTerm {
                        a,
                        b,
                        w: w[k],
                        e: rest[a as usize] - rest[b as usize],
                    },
                ));
            }
            // b_i = Σ_{t∋i} (R_a + R_b + R_c)/3 Σ_{edges (i,k) of t} c (p_i − p_k)
            let (j, k) = (t[(corner + 1) % 3], t[(corner + 2) % 3]);
            let pi = rest[i as usize];
            // edge (i, j) is opposite corner k: weight w[(corner + 2) % 3]; (i, k) opposite j
            let g = w[(corner + 2) % 3] * (pi - rest[j as usize])
                + w[(corner + 1) % 3] * (pi - rest[k as usize]);
            rhs.push((
                i,
                RhsTerm {
                    o1: j,
                    o2: k,
                    g: g / 3.0,
                },
            ));
        }
    }
    (PerVertex::build(n, cov), PerVertex::build(n, rhs), 3.0)
}
