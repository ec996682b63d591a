//! Poisson shape interpolation (Xu et al. 2005): per pose, every triangle's deformation gradient
//! from the reference split into rotation and stretch (rotations unwrapped over the mesh); per
//! blend, rotations blended in the log domain and stretches linearly, and the positions from one
//! back-substitution of the prefactored Poisson system, re-centred at the blend of the poses'
//! centroids.

use std::sync::Arc;

use glam::{DMat3, DQuat, DVec3};

use super::{InterpolationError, unwrap_rotations};
use crate::deformation_gradient::deformation_gradients;
use crate::linalg::Parallelism;
use crate::mesh::TriMesh;
use crate::poisson::{PoissonOperator, PoissonSystem};
use crate::rotation::fit_rotation;

/// What Poisson blends precompute: the system on the reference pose and every triangle's rotation
/// and stretch towards each pose.
#[derive(Debug)]
pub(super) struct PoissonModel {
    system: PoissonSystem,
    /// The anchors' reference positions (the solve's fixed values; the result is re-centred).
    anchors: Vec<DVec3>,
    /// `#F × K` unwrapped rotation vectors (log R), row-major.
    logs: Vec<DVec3>,
    /// `#F × K` stretches.
    stretches: Vec<DMat3>,
    /// Each pose's centroid.
    centroids: Vec<DVec3>,
    reference: usize,
}

impl PoissonModel {
    /// Precomputes blends of `poses` (checked by the caller) measured from pose `reference`, whose
    /// positions and triangles `mesh` holds.
    pub(super) fn new(
        mesh: &TriMesh,
        poses: &[Vec<DVec3>],
        reference: usize,
    ) -> Result<Self, InterpolationError> {
        let triangles = mesh.triangles();
        let ops = Arc::new(PoissonOperator::new(mesh)?);
        let anchors = ops.component_anchors();
        let system = PoissonSystem::new(ops, &anchors, Parallelism::Sequential)?;
        let (f_count, k_count) = (triangles.len(), poses.len());
        let mut logs = vec![DVec3::ZERO; f_count * k_count];
        let mut stretches = vec![DMat3::IDENTITY; f_count * k_count];
        let adjacency = triangle_adjacency(mesh);
        let mut gradients = Vec::new();
        for (k, p) in poses.iter().enumerate() {
            deformation_gradients(&poses[reference], p, triangles, &mut gradients).map_err(
                |t| InterpolationError::DegenerateTriangle {
                    pose: reference,
                    triangle: t,
                },
            )?;
            let mut raw = vec![DVec3::ZERO; f_count];
            for (f, a) in gradients.iter().enumerate() {
                let (r, _) = fit_rotation(*a);
                let s = r.transpose() * *a;
                stretches[f * k_count + k] = (s + s.transpose()) * 0.5;
                raw[f] = DQuat::from_mat3(&r).normalize().to_scaled_axis();
            }
            for (f, w) in unwrap_rotations(&raw, &adjacency).into_iter().enumerate() {
                logs[f * k_count + k] = w;
            }
        }
        let centroids = poses
            .iter()
            .map(|p| p.iter().sum::<DVec3>() / p.len() as f64)
            .collect();
        let anchors = system
            .fixed()
            .iter()
            .map(|&a| poses[reference][a as usize])
            .collect();
        Ok(Self {
            system,
            anchors,
            logs,
            stretches,
            centroids,
            reference,
        })
    }

    /// Bytes of the factorization.
    pub(super) fn factor_bytes(&self) -> usize {
        self.system.factor_bytes()
    }

    /// Blends with `weights` (checked by the caller; `remainder` is what they leave to the
    /// reference) into `rhs` (#V positions, resized once), with `scratch` as a buffer.
    pub(super) fn blend(
        &self,
        weights: &[f64],
        remainder: f64,
        n: usize,
        rhs: &mut Vec<DVec3>,
        scratch: &mut Vec<DVec3>,
    ) -> Result<(), InterpolationError> {
        let k = weights.len();
        rhs.resize(n, DVec3::ZERO);
        scratch.resize(n, DVec3::ZERO);
        rhs.fill(DVec3::ZERO);
        let grad = self.system.operator().gradient();
        for f in 0..self.logs.len() / k {
            let mut log = DVec3::ZERO;
            let mut stretch = DMat3::ZERO;
            for (p, w) in weights.iter().enumerate() {
                log += self.logs[f * k + p] * *w;
                stretch += self.stretches[f * k + p] * *w;
            }
            // what the weights leave is the reference's (log R = 0, S = I)
            stretch += DMat3::IDENTITY * remainder;
            let m = DMat3::from_quat(DQuat::from_scaled_axis(log)) * stretch;
            grad.add_divergence(f, &m, rhs);
        }
        self.system.solve_positions(rhs, &self.anchors, scratch)?;
        let centroid: DVec3 = rhs.iter().sum::<DVec3>() / n as f64;
        let target: DVec3 = self
            .centroids
            .iter()
            .zip(weights)
            .map(|(c, w)| *c * *w)
            .sum::<DVec3>()
            + self.centroids[self.reference] * remainder;
        for x in rhs.iter_mut() {
            *x += target - centroid;
        }
        Ok(())
    }
}

/// Triangles sharing an edge, per triangle: the two of a manifold edge each other's; around an
/// edge that more triangles share, the first linked with each of the others (a star, as the
/// dihedral method's hinges are), which connects them all with as many links as triangles,
/// where linking every pair would take the square of their number.
fn triangle_adjacency(mesh: &TriMesh) -> Vec<Vec<u32>> {
    let et = mesh.edge_triangles();
    let mut adj = vec![Vec::new(); mesh.triangle_count()];
    for e in 0..mesh.edges().len() {
        let ts = et.triangles_of(e);
        if let Some((&first, rest)) = ts.split_first() {
            for &b in rest {
                if b != first {
                    adj[first as usize].push(b);
                    adj[b as usize].push(first);
                }
            }
        }
    }
    adj
}
