//! Gradient-domain (Poisson) reconstruction on a mesh, and the editing tools built on it
//! (Yu et al. 2004, "Mesh Editing with Poisson-Based Gradient Field Manipulation").
//!
//! Given a target gradient per triangle — a vector `w_T` for a scalar function, or a 3×3 matrix
//! `W_T` for the coordinates — the Poisson solve finds the per-vertex function whose gradients
//! agree best in the area-weighted least-squares sense, with some vertices held at given values:
//!
//! ```text
//! min_f Σ_T A_T ‖∇f|_T − w_T‖²   subject to f_c = given, c ∈ fixed   ⇔   L f = div w on free rows
//! ```
//!
//! # Lifetimes of data
//!
//! ```text
//! PoissonOperator::new(mesh)             per topology    gradients, Laplacian and its pattern
//!   └ PoissonSystem::new(ops, fixed)     per fixed set   the free vertices' factor, fixed-column couplings
//!       └ system.solve(rhs, values, scratch)
//!                                        per solve       back-substitution in place, no allocation
//! ```
//!
//! Every connected component must hold at least one fixed vertex (the gradients fix a function
//! up to a constant per component); [`PoissonOperator::component_anchors`] gives one per
//! component for callers that only want to pin the translation.
//!
//! The tools: [`BoundaryDeformer`] (a handle's transform propagated over the mesh by geodesic
//! weights, applied to the gradients) and [`denoise()`] (bilateral filtering of the face normals,
//! gradients rotated onto them).

mod boundary;
mod denoise;

pub use boundary::{BoundaryDeformer, BoundaryWorkspace, HandleTransform, Region};
pub use denoise::{
    DenoiseParams, DenoiseReport, add_normal_noise, denoise, uniform_laplacian_smoothing,
};

use std::sync::Arc;

use glam::DVec3;
use thiserror::Error;

use crate::gradient::{GradientOperator, LengthMismatch, check_length};
use crate::linalg::{HeldSystem, LinalgError, Parallelism, SymmetricPattern, flat3, flat3_mut};
use crate::mesh::{TriMesh, UnionFind};

/// A failure of a Poisson solve or of one of the tools built on it.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PoissonError {
    /// A connected component has no fixed vertex, so the solution is not unique there.
    #[error(
        "connected component {component} (vertex {vertex} and its neighbours) has no fixed vertex"
    )]
    UnconstrainedComponent {
        /// Index of the component (in order of its smallest vertex).
        component: usize,
        /// Its smallest vertex.
        vertex: u32,
    },
    /// A fixed vertex index is out of range.
    #[error("fixed vertex {vertex} is out of range: the mesh has {vertex_count} vertices")]
    VertexOutOfRange {
        /// The offending index.
        vertex: u32,
        /// The mesh's vertex count.
        vertex_count: usize,
    },
    /// A vertex is listed twice among the fixed vertices (or in two regions).
    #[error("vertex {vertex} is fixed twice")]
    DuplicateFixedVertex {
        /// The repeated vertex.
        vertex: u32,
    },
    /// A region holds no vertex.
    #[error("region {region} has no vertices")]
    EmptyRegion {
        /// Index of the region.
        region: usize,
    },
    /// A handle transform cannot be propagated: it is singular, mirrors, or is not finite.
    #[error("the transform of region {region} is unusable: {reason}")]
    InvalidTransform {
        /// Index of the region.
        region: usize,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The mesh has a feature the method cannot handle.
    #[error("the method cannot apply to this mesh: {0}")]
    UnsupportedMesh(String),
    /// A parameter is out of its range.
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// Which parameter.
        name: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A buffer does not match the mesh.
    #[error(transparent)]
    Length(#[from] LengthMismatch),
    /// The factorization failed.
    #[error(transparent)]
    Linalg(#[from] LinalgError),
}

/// Everything a Poisson solve needs that depends only on the mesh: the gradient operator, the
/// Laplacian `Gᵀ A G` on its sparsity pattern, and the connected components. Build once per mesh
/// and share it (`Arc`).
#[derive(Debug)]
pub struct PoissonOperator {
    gradient: GradientOperator,
    pattern: Arc<SymmetricPattern>,
    /// Lower-triangle values of the Laplacian, one per pattern slot.
    laplacian: Vec<f64>,
    component: Vec<u32>,
    component_count: usize,
}

impl PoissonOperator {
    /// Builds the operator of `mesh` at its current positions. Degenerate triangles take no part
    /// (see [`crate::gradient`]).
    pub fn new(mesh: &TriMesh) -> Result<Self, PoissonError> {
        let gradient = GradientOperator::new(mesh);
        let n = mesh.vertex_count();
        let mut uf = UnionFind::new(n);
        let mut pairs = Vec::with_capacity(mesh.triangle_count() * 3);
        for (f, t) in mesh.triangles().iter().enumerate() {
            if gradient.areas()[f] == 0.0 {
                continue;
            }
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                pairs.push((a, b));
                uf.union(a as usize, b as usize);
            }
        }
        let pattern = Arc::new(SymmetricPattern::from_pairs(n, pairs));
        let mut laplacian = vec![0.0; pattern.nnz()];
        gradient.for_each_stiffness(|i, j, v| {
            if i >= j {
                let slot = pattern.slot(i, j).expect("edge is in the pattern");
                laplacian[slot] += v;
            }
        });
        let (component, component_count) = uf.labels();
        Ok(Self {
            gradient,
            pattern,
            laplacian,
            component,
            component_count,
        })
    }

    /// The mesh's gradient operator.
    pub fn gradient(&self) -> &GradientOperator {
        &self.gradient
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.gradient.vertex_count()
    }

    /// Component label per vertex (#V), connected through non-degenerate triangles, and the
    /// number of components. A vertex in no proper triangle is a component of its own.
    pub fn components(&self) -> (&[u32], usize) {
        (&self.component, self.component_count)
    }

    /// The vertices of every component that holds none of `vertices`: a region to hold at rest
    /// so that a system fixing `vertices` has no unconstrained component (what ARAP does with
    /// components that have no handle).
    pub fn components_without(&self, vertices: impl IntoIterator<Item = u32>) -> Vec<u32> {
        let mut reached = vec![false; self.component_count];
        for v in vertices {
            if let Some(&c) = self.component.get(v as usize) {
                reached[c as usize] = true;
            }
        }
        (0..self.component.len() as u32)
            .filter(|&v| !reached[self.component[v as usize] as usize])
            .collect()
    }

    /// The smallest vertex of every component: fixing these pins each component's translation
    /// and nothing else.
    pub fn component_anchors(&self) -> Vec<u32> {
        let mut anchor = vec![u32::MAX; self.component_count];
        for (v, &c) in self.component.iter().enumerate() {
            if anchor[c as usize] == u32::MAX {
                anchor[c as usize] = v as u32;
            }
        }
        anchor
    }
}

/// The Poisson system of one mesh with one set of fixed vertices, factorized. Immutable: one
/// system serves any number of solves (and threads), each with its own right-hand sides.
#[derive(Debug)]
pub struct PoissonSystem {
    ops: Arc<PoissonOperator>,
    system: HeldSystem,
}

impl PoissonSystem {
    /// Factorizes the Laplacian with the vertices `fixed` held (their values are given per solve,
    /// in this order). Every component needs a fixed vertex.
    pub fn new(
        ops: Arc<PoissonOperator>,
        fixed: &[u32],
        par: Parallelism,
    ) -> Result<Self, PoissonError> {
        Self::screened(ops, fixed, &[], par)
    }

    /// The screened system `(L + diag(screen)) f = div w + screen ∘ f₀` with `fixed` held:
    /// `screen` (#V, each ≥ 0, or empty for none) pulls each vertex towards a value `f₀` of the
    /// caller's (who adds `screen_i f₀_i` to the right-hand side), which keeps the low
    /// frequencies of a non-integrable field in place. A component needs a fixed vertex or a
    /// positive screening weight.
    pub fn screened(
        ops: Arc<PoissonOperator>,
        fixed: &[u32],
        screen: &[f64],
        par: Parallelism,
    ) -> Result<Self, PoissonError> {
        let n = ops.vertex_count();
        if !screen.is_empty() {
            check_length("screen", n, screen.len(), "vertex")?;
            if screen.iter().any(|s| !(s.is_finite() && *s >= 0.0)) {
                return Err(PoissonError::InvalidParameter {
                    name: "screen",
                    reason: "weights must be finite and non-negative",
                });
            }
        }
        let mut index = vec![u32::MAX; n];
        let mut has_fixed = vec![false; ops.component_count];
        for (k, &v) in fixed.iter().enumerate() {
            if v as usize >= n {
                return Err(PoissonError::VertexOutOfRange {
                    vertex: v,
                    vertex_count: n,
                });
            }
            if index[v as usize] != u32::MAX {
                return Err(PoissonError::DuplicateFixedVertex { vertex: v });
            }
            index[v as usize] = k as u32;
            has_fixed[ops.component[v as usize] as usize] = true;
        }
        for (v, &w) in screen.iter().enumerate() {
            if w > 0.0 {
                has_fixed[ops.component[v] as usize] = true;
            }
        }
        if let Some(c) = has_fixed.iter().position(|h| !h) {
            let vertex = ops
                .component
                .iter()
                .position(|&l| l as usize == c)
                .unwrap_or(0) as u32;
            return Err(PoissonError::UnconstrainedComponent {
                component: c,
                vertex,
            });
        }
        let pattern = &ops.pattern;
        let mut values = ops.laplacian.clone();
        for (v, &w) in screen.iter().enumerate() {
            values[pattern.diagonal_slot(v)] += w;
        }
        let system = HeldSystem::new(pattern, &values, fixed, par)?;
        Ok(Self { ops, system })
    }

    /// The per-topology operator.
    pub fn operator(&self) -> &Arc<PoissonOperator> {
        &self.ops
    }

    /// The fixed vertices, in the order their values are given.
    pub fn fixed(&self) -> &[u32] {
        self.system.held()
    }

    /// Bytes held by the numeric factor.
    pub fn factor_bytes(&self) -> usize {
        self.system.factor().value_bytes()
    }

    /// Solves for `N` functions at once. `rhs`: #V rows, the divergence of the target gradients on
    /// entry (see [`GradientOperator::divergence`]) and the solution on return; `fixed_values`:
    /// one row per fixed vertex; `scratch`: #V rows. Allocates nothing.
    pub fn solve<const N: usize>(
        &self,
        rhs: &mut [[f64; N]],
        fixed_values: &[[f64; N]],
        scratch: &mut [[f64; N]],
    ) -> Result<(), PoissonError> {
        let n = self.ops.vertex_count();
        check_length("rhs", n, rhs.len(), "vertex")?;
        check_length("scratch", n, scratch.len(), "vertex")?;
        check_length(
            "fixed_values",
            self.fixed().len(),
            fixed_values.len(),
            "fixed vertex",
        )?;
        self.system.solve(rhs, fixed_values, scratch);
        Ok(())
    }

    /// [`solve`](Self::solve) for coordinates: `rhs` (#V) holds the divergence of the target
    /// Jacobians on entry (see [`GradientOperator::divergence_of_jacobians`]) and the positions
    /// on return.
    pub fn solve_positions(
        &self,
        rhs: &mut [DVec3],
        fixed_values: &[DVec3],
        scratch: &mut [DVec3],
    ) -> Result<(), PoissonError> {
        self.solve(flat3_mut(rhs), flat3(fixed_values), flat3_mut(scratch))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    #[test]
    fn integrating_a_meshs_own_gradients_gives_it_back() {
        let mesh = crate::shapes::tests::jittered_bar();
        let ops = Arc::new(PoissonOperator::new(&mesh).unwrap());
        let anchors = ops.component_anchors();
        let system = PoissonSystem::new(ops.clone(), &anchors, Parallelism::Sequential).unwrap();
        let x = mesh.positions_f64();
        let g = ops.gradient();
        let mut j = vec![DMat3::ZERO; mesh.triangle_count()];
        g.jacobians(&x, &mut j).unwrap();
        let mut rhs = vec![DVec3::ZERO; x.len()];
        g.divergence_of_jacobians(&j, &mut rhs).unwrap();
        let fixed: Vec<DVec3> = anchors.iter().map(|&a| x[a as usize]).collect();
        let mut scratch = vec![DVec3::ZERO; x.len()];
        system
            .solve_positions(&mut rhs, &fixed, &mut scratch)
            .unwrap();
        let diag = mesh.bounding_box_diagonal_f64();
        let err = rhs
            .iter()
            .zip(&x)
            .map(|(a, b)| (*a - *b).length())
            .fold(0.0, f64::max);
        assert!(err < 1e-9 * diag, "max error {err}");
    }

    #[test]
    fn a_component_without_a_fixed_vertex_is_named() {
        let a = crate::shapes::box_bar(2, 2);
        let n = a.vertex_count() as u32;
        let mut p = a.positions().to_vec();
        p.extend(a.positions().iter().map(|q| *q + glam::Vec3::X * 5.0));
        let mut t = a.triangles().to_vec();
        t.extend(a.triangles().iter().map(|f| f.map(|i| i + n)));
        let mesh = TriMesh::new(p, t).unwrap();
        let ops = Arc::new(PoissonOperator::new(&mesh).unwrap());
        let err = PoissonSystem::new(ops.clone(), &[0], Parallelism::Sequential).unwrap_err();
        assert_eq!(
            err,
            PoissonError::UnconstrainedComponent {
                component: 1,
                vertex: n
            }
        );
        assert!(matches!(
            PoissonSystem::new(ops.clone(), &[0, 0, n], Parallelism::Sequential),
            Err(PoissonError::DuplicateFixedVertex { vertex: 0 })
        ));
        assert!(matches!(
            PoissonSystem::new(ops, &[0, 9 * n], Parallelism::Sequential),
            Err(PoissonError::VertexOutOfRange { .. })
        ));
    }

    #[test]
    fn scalar_poisson_reproduces_a_harmonic_function_with_fixed_ends() {
        // z is discrete-harmonic on the bar's sides, so with a zero gradient field and z held on
        // both caps the solve (the harmonic interpolant) gives z back.
        let mesh = crate::shapes::box_bar(4, 4);
        let ops = Arc::new(PoissonOperator::new(&mesh).unwrap());
        let p = mesh.positions();
        let ends: Vec<u32> = (0..p.len() as u32)
            .filter(|&v| p[v as usize].z < 1e-4 || p[v as usize].z > 4.0 - 1e-4)
            .collect();
        let system = PoissonSystem::new(ops, &ends, Parallelism::Sequential).unwrap();
        let mut rhs = vec![[0.0f64; 1]; p.len()];
        let values: Vec<[f64; 1]> = ends.iter().map(|&v| [p[v as usize].z as f64]).collect();
        let mut scratch = vec![[0.0; 1]; p.len()];
        system.solve(&mut rhs, &values, &mut scratch).unwrap();
        for (v, f) in rhs.iter().enumerate() {
            // the side faces' interior vertices follow z; the flat caps are fixed
            assert!(
                (f[0] - p[v].z as f64).abs() < 1e-4,
                "vertex {v}: {} vs {}",
                f[0],
                p[v].z
            );
        }
    }
}
