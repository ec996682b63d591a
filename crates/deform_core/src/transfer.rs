//! Deformation transfer (Sumner & Popović 2004): between meshes with the same connectivity
//! (triangle `i` of the source corresponds to triangle `i` of the target, [`DeformationTransfer::new`])
//! or through a [`Correspondence`] of triangle pairs computed from markers
//! ([`DeformationTransfer::with_correspondence`]).
//!
//! Each source pose gives every triangle a deformation gradient `Q_t` from the source reference
//! (with the paper's fourth vertex, see [`crate::deformation_gradient`]). The target's vertices
//! — and one fourth vertex per triangle, also unknown as in the paper — are found by least squares,
//! `min Σ_(s,t) ‖T_t(x) − Q_s‖²_F` over the corresponding pairs, where `T_t(x) = [x₂−x₁, x₃−x₁, x₄−x₁] V_t⁻¹` is the target
//! triangle's own gradient. The normal equations `AᵀA x = Aᵀ q` share one matrix for x, y and z,
//! factorized once per target (one vertex per connected component is held to fix the
//! translation); each pose then costs `O(#F)` for the right-hand side and one back-substitution.
//! The result is placed so that its centroid moves as the source's does.

use glam::{DMat3, DVec3, Vec3};
use std::sync::Arc;
use thiserror::Error;

use crate::correspondence::{Correspondence, CorrespondenceError};
use crate::deformation_gradient::{
    deformation_gradients, first_degenerate_triangle, gradient_coefficients,
};
use crate::linalg::{HeldSystem, LinalgError, Parallelism, SymmetricPattern};
use crate::linalg::{flat3, flat3_mut};
use crate::mesh::{TriMesh, UnionFind};

/// What can go wrong in a transfer.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TransferError {
    /// Source and target do not have the same triangles.
    #[error(
        "the target's connectivity differs from the source's (triangle {triangle}); meshes with different connectivity need a correspondence"
    )]
    ConnectivityMismatch {
        /// The first differing triangle (or the shorter list's length).
        triangle: usize,
    },
    /// A source pose has a different vertex count from the source reference.
    #[error("source pose {pose} has {found} vertices, the source reference has {expected}")]
    PoseVertexCount {
        /// The pose.
        pose: usize,
        /// The reference's count.
        expected: usize,
        /// The pose's count.
        found: usize,
    },
    /// A pose has a NaN or infinite coordinate.
    #[error("source pose {pose}: vertex {vertex} is not finite")]
    NonFinite {
        /// The pose.
        pose: usize,
        /// The vertex.
        vertex: usize,
    },
    /// A reference triangle is degenerate, so its gradient is undefined.
    #[error("the {mesh} reference's triangle {triangle} is degenerate")]
    DegenerateTriangle {
        /// `"source"` or `"target"`.
        mesh: &'static str,
        /// The triangle.
        triangle: usize,
    },
    /// The output buffer has the wrong length.
    #[error("output has {found} positions, the target has {expected}")]
    OutputLength {
        /// The target's vertex count.
        expected: usize,
        /// The buffer's length.
        found: usize,
    },
    /// The correspondence does not fit the meshes.
    #[error(transparent)]
    Correspondence(#[from] CorrespondenceError),
    /// The factorization failed.
    #[error(transparent)]
    Linalg(#[from] LinalgError),
}

/// A source reference and a target reference with the same triangles, factorized: transfers any
/// pose of the source onto the target. Immutable; per-pose buffers live in a
/// [`TransferWorkspace`].
#[derive(Debug)]
pub struct DeformationTransfer {
    source_ref: Vec<DVec3>,
    target_ref: Vec<DVec3>,
    source_triangles: Vec<[u32; 3]>,
    triangles: Vec<[u32; 3]>,
    /// `[source triangle, target triangle]` pairs.
    pairs: Vec<[u32; 2]>,
    /// Per target triangle, `G_t = D V_t⁻¹` (4 × 3, as 4 rows): `T_t(x) = X_t G_t`.
    g: Vec<[DVec3; 4]>,
    system: HeldSystem,
    anchors: Vec<DVec3>,
}

/// Buffers for [`DeformationTransfer::transfer`].
#[derive(Debug, Clone, Default)]
pub struct TransferWorkspace {
    pose: Vec<DVec3>,
    gradients: Vec<DMat3>,
    rhs: Vec<DVec3>,
    scratch: Vec<DVec3>,
}

impl DeformationTransfer {
    /// Checks the pair and factorizes the target's system.
    pub fn new(source_ref: &TriMesh, target_ref: &TriMesh) -> Result<Self, TransferError> {
        let (st, tt) = (source_ref.triangles(), target_ref.triangles());
        if let Some(t) = (0..st.len().max(tt.len())).find(|&t| st.get(t) != tt.get(t)) {
            return Err(TransferError::ConnectivityMismatch { triangle: t });
        }
        Self::with_correspondence(source_ref, target_ref, &Correspondence::identity(tt.len()))
    }

    /// Checks the meshes against `correspondence` (which must cover every target triangle) and
    /// factorizes the target's system.
    pub fn with_correspondence(
        source_ref: &TriMesh,
        target_ref: &TriMesh,
        correspondence: &Correspondence,
    ) -> Result<Self, TransferError> {
        let (st, tt) = (source_ref.triangles(), target_ref.triangles());
        correspondence.check(st.len(), tt.len())?;
        let source = source_ref.positions_f64();
        let target = target_ref.positions_f64();
        if let Some(t) = first_degenerate_triangle(&source, st) {
            return Err(TransferError::DegenerateTriangle {
                mesh: "source",
                triangle: t,
            });
        }
        let n = target.len();
        let f = tt.len();
        // unknowns: the n vertices, then one fourth vertex per triangle
        let unknowns = |t: usize| -> [u32; 4] {
            let tri = tt[t];
            [tri[0], tri[1], tri[2], (n + t) as u32]
        };
        let g =
            gradient_coefficients(&target, tt).map_err(|t| TransferError::DegenerateTriangle {
                mesh: "target",
                triangle: t,
            })?;
        let pattern = Arc::new(SymmetricPattern::from_pairs(
            n + f,
            (0..f).flat_map(|t| {
                let u = unknowns(t);
                (0..4).flat_map(move |a| (a + 1..4).map(move |b| (u[a], u[b])))
            }),
        ));
        let mut values = vec![0.0; pattern.nnz()];
        for &[_, t] in &correspondence.pairs {
            let (t, gt) = (t as usize, &g[t as usize]);
            let u = unknowns(t);
            for a in 0..4 {
                for b in 0..=a {
                    let (i, j) = (u[a] as usize, u[b] as usize);
                    let slot = pattern.slot(i, j).expect("in the pattern by construction");
                    let v = gt[a].dot(gt[b]);
                    // the lower triangle holds (i, j) once; a diagonal pair is met once per a
                    values[slot] += v;
                }
            }
        }
        // one held vertex per connected component fixes the translation
        let mut uf = UnionFind::new(n);
        for tri in tt {
            uf.union(tri[0] as usize, tri[1] as usize);
            uf.union(tri[0] as usize, tri[2] as usize);
        }
        let (labels, count) = uf.labels();
        let mut anchor_of = vec![u32::MAX; count];
        for (v, &c) in labels.iter().enumerate() {
            if anchor_of[c as usize] == u32::MAX {
                anchor_of[c as usize] = v as u32;
            }
        }
        let system = HeldSystem::new(&pattern, &values, &anchor_of, Parallelism::Sequential)?;
        let anchors = anchor_of.iter().map(|&a| target[a as usize]).collect();
        Ok(Self {
            source_ref: source,
            target_ref: target,
            source_triangles: st.to_vec(),
            triangles: tt.to_vec(),
            pairs: correspondence.pairs.clone(),
            g,
            system,
            anchors,
        })
    }

    /// Number of target vertices.
    pub fn vertex_count(&self) -> usize {
        self.target_ref.len()
    }

    /// The target's triangles.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Bytes held by the factor.
    pub fn factor_bytes(&self) -> usize {
        self.system.factor().value_bytes()
    }

    /// Buffers for [`transfer`](Self::transfer).
    pub fn workspace(&self) -> TransferWorkspace {
        TransferWorkspace::default()
    }

    /// Transfers the source pose `pose` (#V of the source) onto the target, into `out` (#V of
    /// the target). `pose_index` only names the pose in errors. On error `out` is untouched.
    pub fn transfer(
        &self,
        pose_index: usize,
        pose: &[Vec3],
        out: &mut [Vec3],
        ws: &mut TransferWorkspace,
    ) -> Result<(), TransferError> {
        if pose.len() != self.source_ref.len() {
            return Err(TransferError::PoseVertexCount {
                pose: pose_index,
                expected: self.source_ref.len(),
                found: pose.len(),
            });
        }
        if let Some(v) = pose.iter().position(|p| !p.is_finite()) {
            return Err(TransferError::NonFinite {
                pose: pose_index,
                vertex: v,
            });
        }
        if out.len() != self.target_ref.len() {
            return Err(TransferError::OutputLength {
                expected: self.target_ref.len(),
                found: out.len(),
            });
        }
        let (n, f) = (self.target_ref.len(), self.triangles.len());
        ws.pose.clear();
        ws.pose.extend(pose.iter().map(|p| p.as_dvec3()));
        let deformed = &ws.pose;
        deformation_gradients(
            &self.source_ref,
            deformed,
            &self.source_triangles,
            &mut ws.gradients,
        )
        .map_err(|t| TransferError::DegenerateTriangle {
            mesh: "source",
            triangle: t,
        })?;
        ws.rhs.clear();
        ws.rhs.resize(n + f, DVec3::ZERO);
        ws.scratch.resize(n + f, DVec3::ZERO);
        // Aᵀq: for unknown a of triangle t, Σ_rows G_t[a] · Q_t[r, :] per coordinate r
        for &[s, t] in &self.pairs {
            let (t, gt, q) = (t as usize, &self.g[t as usize], &ws.gradients[s as usize]);
            let tri = self.triangles[t];
            let u = [tri[0] as usize, tri[1] as usize, tri[2] as usize, n + t];
            let qt = q.transpose(); // columns of qt are the rows of Q
            for a in 0..4 {
                ws.rhs[u[a]] += DVec3::new(
                    gt[a].dot(qt.x_axis),
                    gt[a].dot(qt.y_axis),
                    gt[a].dot(qt.z_axis),
                );
            }
        }
        self.system.solve(
            flat3_mut(&mut ws.rhs),
            flat3(&self.anchors),
            flat3_mut(&mut ws.scratch),
        );
        // place: the centroid moves as the source's does
        let source_shift = deformed.iter().sum::<DVec3>() / deformed.len() as f64
            - self.source_ref.iter().sum::<DVec3>() / self.source_ref.len() as f64;
        let target_centroid = self.target_ref.iter().sum::<DVec3>() / n as f64;
        let centroid = ws.rhs[..n].iter().sum::<DVec3>() / n as f64;
        let shift = target_centroid + source_shift - centroid;
        for (o, x) in out.iter_mut().zip(&ws.rhs[..n]) {
            *o = (*x + shift).as_vec3();
        }
        Ok(())
    }
}

impl DeformationTransfer {
    /// After a [`transfer`](Self::transfer) with `ws` that wrote `out`: the target triangles
    /// turned inside out, whose normal in `out` points against the one the source's deformation
    /// gives them (their rest normal `n` mapped by the cofactor of their source triangles'
    /// gradients, `det(Q) Q⁻ᵀ n`, summed over their pairs). Unlike a comparison with the rest
    /// normal, a part that legitimately turns over (a leg swung back) does not count.
    pub fn inverted_triangles(&self, out: &[Vec3], ws: &TransferWorkspace) -> Vec<u32> {
        let mut predicted = vec![DVec3::ZERO; self.triangles.len()];
        for &[s, t] in &self.pairs {
            let Some(q) = ws.gradients.get(s as usize) else {
                return Vec::new();
            };
            let cof = DMat3::from_cols(
                q.y_axis.cross(q.z_axis),
                q.z_axis.cross(q.x_axis),
                q.x_axis.cross(q.y_axis),
            );
            let [a, b, c] = self.triangles[t as usize].map(|v| self.target_ref[v as usize]);
            predicted[t as usize] += cof * (b - a).cross(c - a).normalize_or_zero();
        }
        self.triangles
            .iter()
            .zip(&predicted)
            .enumerate()
            .filter(|(_, (tri, n))| {
                let [a, b, c] = tri.map(|v| out[v as usize].as_dvec3());
                (b - a).cross(c - a).dot(**n) < 0.0
            })
            .map(|(t, _)| t as u32)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transferring_onto_the_source_itself_reproduces_the_pose() {
        let mesh = crate::shapes::tests::jittered_bar();
        let pose: Vec<Vec3> = mesh
            .positions()
            .iter()
            .map(|p| {
                let q = glam::Quat::from_rotation_z(0.4 * p.z);
                q * *p + Vec3::new(0.0, 0.1 * p.z * p.z, 0.0)
            })
            .collect();
        let t = DeformationTransfer::new(&mesh, &mesh).unwrap();
        let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
        t.transfer(0, &pose, &mut out, &mut t.workspace()).unwrap();
        let diag = mesh.bounding_box_diagonal();
        let err = out
            .iter()
            .zip(&pose)
            .map(|(a, b)| a.distance(*b))
            .fold(0.0, f32::max);
        assert!(err < 1e-5 * diag, "{err}");
    }
}
