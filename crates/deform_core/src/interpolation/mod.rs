//! Shape interpolation between K poses of one mesh (same connectivity), with weights that may
//! leave [0, 1] (extrapolation).
//!
//! * [`InterpolationMethod::Linear`]: `x = Σ w_k x_k`, what game engines' morph targets do; it
//!   shrinks and collapses wherever the poses rotate.
//! * [`InterpolationMethod::Poisson`] (Xu et al. 2005): every triangle's deformation gradient from
//!   the reference pose to pose k (see [`crate::deformation_gradient`]) is split into rotation and
//!   stretch, `A_k = R_k S_k`; rotations are blended in the log domain, `R = exp(Σ w_k log R_k)`,
//!   stretches linearly, and the positions come from one prefactored Poisson solve with the
//!   blended gradients. Rotation angles are unwrapped over the mesh (each triangle's rotation
//!   vector is taken, among its `2π` equivalents, closest to its neighbour's, starting from the
//!   triangle that moves least), so a part turned by up to about 180° interpolates through the
//!   turn instead of flipping or collapsing. Known limits: the log blend does not commute with
//!   a triangle's shear, so the ends of a half-turn twist shrink by up to 9 %; and a full turn
//!   composed with a shear has no per-triangle log that carries the 2π. The result is placed
//!   with its centroid at the blend of the poses' centroids; its orientation comes from the
//!   blended rotations.
//! * [`InterpolationMethod::Dihedral`] (Winkler et al. 2010, reconstructed linearly as in Wang et
//!   al. 2012): edge lengths and hinge angles are blended, per-triangle frames solved from the
//!   hinges' transitions, positions from the frames; see [`dihedral`]. Nothing it blends depends
//!   on orientation, so full turns interpolate; each component is placed at the blend of the
//!   poses' centroids and mean rotations.
//!
//! Each nonlinear method is a file of its own: `poisson` and [`dihedral`]; the linear blend, the
//! checks and the rotation unwrapping both use are here.
//!
//! Per Poisson blend: `O(#F · K)` work for the gradients, the divergence and one
//! back-substitution. A dihedral blend adds a few preconditioned conjugate-gradient iterations on
//! a `3 #F` frame system (see [`DihedralReport`]).

use glam::{DVec3, Vec3};
use thiserror::Error;

use crate::deformation_gradient::first_degenerate_triangle;
use crate::linalg::LinalgError;
use crate::mesh::TriMesh;
use crate::poisson::PoissonError;

pub mod dihedral;
mod poisson;
pub mod reduced;

use dihedral::{DihedralModel, DihedralWorkspace};
pub use dihedral::{DihedralParams, DihedralReport};
use poisson::PoissonModel;
pub use reduced::{
    ReducedCertificate, ReducedFileError, ReducedInterpolator, ReducedOptions, ReducedParams,
    ReducedReport, ReducedWorkspace,
};

/// How poses are blended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InterpolationMethod {
    /// Per-vertex linear blend.
    Linear,
    /// Poisson shape interpolation (Xu et al. 2005).
    #[default]
    Poisson,
    /// Dihedral angles and edge lengths (Winkler et al. 2010) reconstructed linearly (Wang et
    /// al. 2012); see [`dihedral`]. `orthonormalize`: replace each solved frame by its closest
    /// rotation before the positions are solved (without it, frames shrink where the blended
    /// angles and lengths disagree).
    Dihedral {
        /// Whether frames are made rotations before the position solve.
        orthonormalize: bool,
    },
}

/// Bad poses or weights.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum InterpolationError {
    /// No pose was given.
    #[error("no poses")]
    NoPoses,
    /// A pose has a different vertex count from the first.
    #[error("pose {pose} has {found} vertices, pose 0 has {expected}")]
    VertexCount {
        /// The pose.
        pose: usize,
        /// Pose 0's count.
        expected: usize,
        /// This pose's count.
        found: usize,
    },
    /// A pose has a non-finite coordinate.
    #[error("pose {pose}: vertex {vertex} has a non-finite coordinate")]
    NonFinitePosition {
        /// The pose.
        pose: usize,
        /// The vertex.
        vertex: usize,
    },
    /// A triangle is degenerate in a pose, so its deformation gradient is undefined.
    #[error("pose {pose}: triangle {triangle} is degenerate")]
    DegenerateTriangle {
        /// The pose.
        pose: usize,
        /// The triangle.
        triangle: usize,
    },
    /// The reference index is not a pose.
    #[error("reference pose {reference} does not exist ({count} poses)")]
    Reference {
        /// The index given.
        reference: usize,
        /// The number of poses.
        count: usize,
    },
    /// The weight count differs from the pose count.
    #[error("{found} weights for {expected} poses")]
    WeightCount {
        /// Number of poses.
        expected: usize,
        /// Number of weights.
        found: usize,
    },
    /// A weight is NaN or infinite.
    #[error("weight {index} is not finite ({value})")]
    NonFiniteWeight {
        /// Which weight.
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The output buffer has the wrong length.
    #[error("output has {found} positions, the poses have {expected}")]
    OutputLength {
        /// Vertex count.
        expected: usize,
        /// Buffer length.
        found: usize,
    },
    /// The Poisson system failed.
    #[error(transparent)]
    Poisson(#[from] PoissonError),
    /// An option of a reduced model is out of its range.
    #[error("reduced model: {option} is {value}, expected {expected}")]
    ReducedOption {
        /// The option's name.
        option: &'static str,
        /// Its value.
        value: f64,
        /// The values it may take.
        expected: &'static str,
    },
    /// A reduced model's certificate found a weight where the model misses its bound against
    /// the full dihedral blend, and refining did not mend it: the model is refused.
    #[error(
        "the reduced model misses its bound at weights {weights:?}: {distance:.4} of the diagonal from the dihedral blend (at most 0.01), mean edge-length error {edge_error:.4} against the dihedral blend's {full_edge_error:.4}"
    )]
    ReducedUncertified {
        /// The weights where it misses.
        weights: Vec<f64>,
        /// Its largest distance from the full blend there, as a fraction of the full blend's
        /// bounding-box diagonal.
        distance: f64,
        /// Its mean edge-length error there.
        edge_error: f64,
        /// The full blend's.
        full_edge_error: f64,
    },
    /// A reduced blend's sampled edge lengths are too far from the blended ones (weights far
    /// outside the box the model was built for): nothing was written; blend with the full
    /// dihedral method instead.
    #[error(
        "reduced blend refused: its edge lengths are {error:.4} from the blended ones on average, past its guard's {limit:.4}; use the dihedral blend"
    )]
    ReducedGuard {
        /// The sampled mean edge-length error.
        error: f64,
        /// The model's limit ([`ReducedCertificate::guard_limit`]).
        limit: f64,
    },
    /// A dihedral blend's frame solve stopped short (out of [`DihedralParams::time_budget`] or
    /// of iterations) with its residual past [`DihedralParams::shown_residual`]: nothing was
    /// written; the next blend with the same weights goes on with the solve.
    #[error(
        "dihedral blend held: its frame solve stopped at residual {residual:.2e} after {iterations} iterations, past the {bound:.0e} a shown frame may have; nothing written (the next blend with the same weights goes on with the solve)"
    )]
    FrameSolveShort {
        /// Iterations the solve ran (this blend and the ones it went on from).
        iterations: usize,
        /// Its residual ([`DihedralReport::residual`]).
        residual: f64,
        /// [`DihedralParams::shown_residual`].
        bound: f64,
    },
    /// A Poisson blend's edges are too far from the lengths the weights blend to (the poses
    /// turn a part by a full turn, or the weights extrapolate far): nothing was written; blend
    /// with the dihedral method instead.
    #[error(
        "Poisson blend refused: its edge lengths are {error:.4} from the blended ones on average, past {limit}; use the dihedral blend"
    )]
    PoissonGuard {
        /// The mean edge-length error ([`PoseInterpolator::edge_length_error`]).
        error: f64,
        /// [`PoseInterpolator::POISSON_GUARD`].
        limit: f64,
    },
    /// A sparse factorization of the dihedral method failed.
    #[error("dihedral method: {0}")]
    Linalg(LinalgError),
}

/// K poses of one mesh, checked, with what each method needs precomputed. Immutable; per-blend
/// buffers live in an [`InterpolationWorkspace`].
#[derive(Debug)]
pub struct PoseInterpolator {
    triangles: Vec<[u32; 3]>,
    /// The mesh's edges, for [`PoseInterpolator::edge_length_error`].
    edges: Vec<[u32; 2]>,
    poses: Vec<Vec<DVec3>>,
    reference: usize,
    poisson: PoissonModel,
    dihedral: DihedralModel,
    dihedral_params: DihedralParams,
}

/// Buffers for [`PoseInterpolator::blend`].
#[derive(Debug, Clone, Default)]
pub struct InterpolationWorkspace {
    rhs: Vec<DVec3>,
    scratch: Vec<DVec3>,
    dihedral: DihedralWorkspace,
    /// Overrides the interpolator's [`DihedralParams`] for blends with this workspace.
    dihedral_params: Option<DihedralParams>,
}

impl InterpolationWorkspace {
    /// Blends with this workspace use `params` instead of the interpolator's (for example
    /// [`DihedralParams::converged`] when baking from an interpolator shared with per-frame use).
    pub fn set_dihedral_params(&mut self, params: DihedralParams) {
        self.dihedral_params = Some(params);
    }

    /// What the last dihedral blend's frame solve did (`None` before the first).
    pub fn dihedral_report(&self) -> Option<DihedralReport> {
        self.dihedral.report
    }
}

impl PoseInterpolator {
    /// The largest mean edge-length error ([`PoseInterpolator::edge_length_error`]) a Poisson
    /// blend may have: past it the blend is refused with [`InterpolationError::PoissonGuard`].
    /// On the tests' seeded folds, bends and squashes Poisson midpoints stay within 7 %; a part
    /// turned a full turn, or weights extrapolated far past a fold, tear or collapse well past
    /// 10 %.
    pub const POISSON_GUARD: f64 = 0.10;

    /// Checks `poses` (#V each, same `triangles`) and precomputes every method: the Poisson system
    /// on pose `reference` and every triangle's rotation and stretch towards each pose; for the
    /// dihedral method every edge's length and hinge's angle in each pose and two
    /// factorizations (the hinge-graph Laplacian and the position Laplacian). About twice the
    /// Poisson precomputation alone.
    pub fn new(
        poses: &[Vec<Vec3>],
        triangles: &[[u32; 3]],
        reference: usize,
    ) -> Result<Self, InterpolationError> {
        let first = poses.first().ok_or(InterpolationError::NoPoses)?;
        if reference >= poses.len() {
            return Err(InterpolationError::Reference {
                reference,
                count: poses.len(),
            });
        }
        let n = first.len();
        for (k, p) in poses.iter().enumerate() {
            if p.len() != n {
                return Err(InterpolationError::VertexCount {
                    pose: k,
                    expected: n,
                    found: p.len(),
                });
            }
            if let Some(v) = p.iter().position(|x| !x.is_finite()) {
                return Err(InterpolationError::NonFinitePosition { pose: k, vertex: v });
            }
        }
        let poses64: Vec<Vec<DVec3>> = poses
            .iter()
            .map(|p| p.iter().map(|x| x.as_dvec3()).collect())
            .collect();
        // validates the indices before anything reads positions through them
        let mesh = TriMesh::new(poses[reference].clone(), triangles.to_vec())
            .map_err(|e| PoissonError::UnsupportedMesh(format!("pose {reference}: {e}")))?;
        // every pose must be usable as a reference and as a target
        for (k, p) in poses64.iter().enumerate() {
            if let Some(t) = first_degenerate_triangle(p, triangles) {
                return Err(InterpolationError::DegenerateTriangle {
                    pose: k,
                    triangle: t,
                });
            }
        }
        let poisson = PoissonModel::new(&mesh, &poses64, reference)?;
        let dihedral =
            DihedralModel::new(&mesh, &poses64, reference).map_err(InterpolationError::Linalg)?;
        Ok(Self {
            edges: mesh.edges(),
            dihedral,
            dihedral_params: DihedralParams::default(),
            triangles: triangles.to_vec(),
            poses: poses64,
            reference,
            poisson,
        })
    }

    /// Sets how the dihedral method's frame system is solved.
    pub fn set_dihedral_params(&mut self, params: DihedralParams) {
        self.dihedral_params = params;
    }

    /// Bytes held by the precomputed factorizations (Poisson, dihedral frames and positions).
    pub fn factor_bytes(&self) -> usize {
        self.poisson.factor_bytes() + self.dihedral.factor_bytes()
    }

    /// Number of poses.
    pub fn pose_count(&self) -> usize {
        self.poses.len()
    }

    /// Number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.poses[0].len()
    }

    /// The mesh's triangles.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// The reference pose.
    pub fn reference(&self) -> usize {
        self.reference
    }

    /// Buffers sized for this interpolator.
    pub fn workspace(&self) -> InterpolationWorkspace {
        let n = self.vertex_count();
        InterpolationWorkspace {
            rhs: vec![DVec3::ZERO; n],
            scratch: vec![DVec3::ZERO; n],
            dihedral: DihedralWorkspace::default(),
            dihedral_params: None,
        }
    }

    /// Blends the poses with `weights` (one per pose, any finite values) into `out` (#V). The
    /// weights need not sum to 1: what they leave, `1 − Σ w`, goes to the reference pose, as
    /// morph-target weights leave the rest to the base mesh; weights outside [0, 1] extrapolate. On error `out` is untouched. Allocates nothing once the
    /// workspace has been used.
    pub fn blend(
        &self,
        method: InterpolationMethod,
        weights: &[f64],
        out: &mut [Vec3],
        ws: &mut InterpolationWorkspace,
    ) -> Result<(), InterpolationError> {
        let (n, k) = (self.vertex_count(), self.pose_count());
        if weights.len() != k {
            return Err(InterpolationError::WeightCount {
                expected: k,
                found: weights.len(),
            });
        }
        if let Some(i) = weights.iter().position(|w| !w.is_finite()) {
            return Err(InterpolationError::NonFiniteWeight {
                index: i,
                value: weights[i],
            });
        }
        if out.len() != n {
            return Err(InterpolationError::OutputLength {
                expected: n,
                found: out.len(),
            });
        }
        let remainder = 1.0 - weights.iter().sum::<f64>();
        match method {
            InterpolationMethod::Linear => {
                let reference = &self.poses[self.reference];
                for (v, o) in out.iter_mut().enumerate() {
                    let x: DVec3 = (0..k).map(|p| self.poses[p][v] * weights[p]).sum();
                    *o = (x + reference[v] * remainder).as_vec3();
                }
            }
            InterpolationMethod::Poisson => {
                self.poisson
                    .blend(weights, remainder, n, &mut ws.rhs, &mut ws.scratch)?;
                let error = self.mean_edge_error(weights, |v| ws.rhs[v]);
                if error > Self::POISSON_GUARD {
                    return Err(InterpolationError::PoissonGuard {
                        error,
                        limit: Self::POISSON_GUARD,
                    });
                }
                for (o, x) in out.iter_mut().zip(&ws.rhs) {
                    *o = x.as_vec3();
                }
            }
            InterpolationMethod::Dihedral { orthonormalize } => {
                ws.scratch.resize(n, DVec3::ZERO);
                let params = ws.dihedral_params.unwrap_or(self.dihedral_params);
                self.dihedral
                    .blend(
                        weights,
                        orthonormalize,
                        &params,
                        &mut ws.scratch,
                        &mut ws.dihedral,
                    )
                    .map_err(InterpolationError::Linalg)?;
                if let Some(r) = ws.dihedral.report.filter(|r| {
                    !r.converged && (r.residual.is_nan() || r.residual > params.shown_residual)
                }) {
                    return Err(InterpolationError::FrameSolveShort {
                        iterations: r.iterations,
                        residual: r.residual,
                        bound: params.shown_residual,
                    });
                }
                for (o, x) in out.iter_mut().zip(&ws.scratch) {
                    *o = x.as_vec3();
                }
            }
        }
        Ok(())
    }

    /// How far `positions` (#V, a blend with `weights`) are from the edge lengths the weights
    /// blend to: the mean over edges of `|l − l*| / l*`, with `l*` each edge's length in the
    /// reference pose plus the weighted differences to its length in the others (the lengths the
    /// dihedral method aims for). Allocates nothing; for reports, per frame if need be.
    pub fn edge_length_error(
        &self,
        weights: &[f64],
        positions: &[Vec3],
    ) -> Result<f64, InterpolationError> {
        let (n, k) = (self.vertex_count(), self.pose_count());
        if weights.len() != k {
            return Err(InterpolationError::WeightCount {
                expected: k,
                found: weights.len(),
            });
        }
        if positions.len() != n {
            return Err(InterpolationError::OutputLength {
                expected: n,
                found: positions.len(),
            });
        }
        Ok(self.mean_edge_error(weights, |v| positions[v].as_dvec3()))
    }

    /// [`PoseInterpolator::edge_length_error`] of the positions `at` gives (weights checked by
    /// the caller); infinite where it is not a number.
    fn mean_edge_error(&self, weights: &[f64], at: impl Fn(usize) -> DVec3) -> f64 {
        let reference = &self.poses[self.reference];
        let mut sum = 0.0;
        for &[a, b] in &self.edges {
            let (a, b) = (a as usize, b as usize);
            let r = reference[a].distance(reference[b]);
            let target = r + weights
                .iter()
                .zip(&self.poses)
                .map(|(w, pose)| w * (pose[a].distance(pose[b]) - r))
                .sum::<f64>();
            // as the dihedral method clamps a length extrapolated to nothing
            let target = target.max(1e-6 * r);
            sum += (at(a).distance(at(b)) - target).abs() / target;
        }
        let error = sum / self.edges.len().max(1) as f64;
        if error.is_nan() { f64::INFINITY } else { error }
    }
}

/// Makes per-triangle rotation vectors continuous over the mesh: breadth-first from the
/// triangle that rotates least (in each component), each triangle's vector is replaced by the
/// `2π` equivalent closest to the one it was reached from.
pub(super) fn unwrap_rotations(raw: &[DVec3], adjacency: &[Vec<u32>]) -> Vec<DVec3> {
    let mut out = raw.to_vec();
    let mut seen = vec![false; raw.len()];
    let mut order: Vec<usize> = (0..raw.len()).collect();
    order.sort_by(|&a, &b| raw[a].length().total_cmp(&raw[b].length()));
    let mut queue = std::collections::VecDeque::new();
    for root in order {
        if seen[root] {
            continue;
        }
        seen[root] = true;
        queue.push_back(root);
        while let Some(t) = queue.pop_front() {
            for &u in &adjacency[t] {
                let u = u as usize;
                if seen[u] {
                    continue;
                }
                seen[u] = true;
                out[u] = closest_equivalent(raw[u], out[t]);
                queue.push_back(u);
            }
        }
    }
    out
}

/// Among the rotation vectors equivalent to `w` (`w + 2πn ŵ`), the one closest to `near`.
pub(super) fn closest_equivalent(w: DVec3, near: DVec3) -> DVec3 {
    let angle = w.length();
    let axis = if angle > 1e-12 {
        w / angle
    } else if near.length() > 1e-12 {
        near.normalize()
    } else {
        return w;
    };
    let tau = std::f64::consts::TAU;
    // the projection of `near` on the axis says how many turns to add
    let n = ((near.dot(axis) - angle) / tau).round();
    let mut best = axis * (angle + n * tau);
    for dn in [-1.0, 1.0] {
        let c = axis * (angle + (n + dn) * tau);
        if c.distance_squared(near) < best.distance_squared(near) {
            best = c;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equivalents_continue_a_turn_past_half() {
        let z = DVec3::Z;
        // a triangle turned by 200 degrees reads as 160 degrees the other way; next to a neighbour
        // at 190 degrees it is 200 degrees
        let raw = -z * (160f64.to_radians());
        let w = closest_equivalent(raw, z * 190f64.to_radians());
        assert!((w.z - 200f64.to_radians()).abs() < 1e-12, "{w}");
        // a full turn reads as none; next to a neighbour near 2π it is 2π
        let full = closest_equivalent(DVec3::ZERO, z * 6.2);
        assert!((full.z - std::f64::consts::TAU).abs() < 1e-12, "{full}");
    }
}
