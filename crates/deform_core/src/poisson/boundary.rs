//! Boundary-based deformation (Yu et al. 2004, section 4): the transforms of a few vertex regions
//! (a handle that moves, a region held still) are propagated over the mesh with weights from the
//! geodesic distance to each region, applied to every triangle's gradients, and the coordinates
//! are reconstructed by one Poisson solve with the regions' vertices placed by their transforms.
//!
//! Each region `k` has a transform `p ↦ L_k p + t_k`, `L_k = R_k S_k` (polar decomposition:
//! rotation times symmetric stretch). A triangle `T` at distances `d_k` from the regions (at its
//! centroid, from the corners' edge-graph distances) gets the weights `w_k ∝ 1/d_k`, summing to 1
//! — for one handle and one fixed region this is Yu et al.'s `w = d_fixed / (d_fixed + d_handle)`
//! — and the linear map `M_T = exp(Σ w_k log R_k) · Σ w_k S_k`: rotations blended in the log
//! domain (a handle turned by `θ` turns the triangles between by `w θ`, never flipping), stretch
//! blended linearly. The target gradients are `M_T` applied to the rest gradients.
//!
//! Per topology and region set: distances, weights, one factorization. Per deformation: the
//! per-triangle blend (O(#F · regions)), the divergence and one back-substitution.

use std::sync::Arc;

use glam::{DMat3, DMat4, DQuat, DVec3, Vec3};

use super::{PoissonError, PoissonOperator, PoissonSystem};
use crate::geodesic::edge_distances;
use crate::gradient::check_length;
use crate::linalg::Parallelism;
use crate::mesh::TriMesh;
use crate::rotation::fit_rotation;

/// A vertex region of a [`BoundaryDeformer`]: its vertices, placed by the region's transform.
pub type Region = Vec<u32>;

/// An invertible, orientation-preserving affine transform of a region, with its polar
/// decomposition `linear = rotation · stretch`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandleTransform {
    linear: DMat3,
    translation: DVec3,
    /// `log R` as a rotation vector (axis × angle, angle in [0, π]).
    rotation_log: DVec3,
    stretch: DMat3,
}

impl Default for HandleTransform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl HandleTransform {
    /// The transform that leaves a region where it is.
    pub const IDENTITY: Self = Self {
        linear: DMat3::IDENTITY,
        translation: DVec3::ZERO,
        rotation_log: DVec3::ZERO,
        stretch: DMat3::IDENTITY,
    };

    /// `p ↦ linear · p + translation`. Errors (as the reason of
    /// [`PoissonError::InvalidTransform`]) when `linear` is not finite, not invertible, or
    /// mirrors (negative determinant).
    pub fn new(linear: DMat3, translation: DVec3) -> Result<Self, &'static str> {
        if !linear.is_finite() || !translation.is_finite() {
            return Err("it has a non-finite entry");
        }
        // |det| is at most the product of the columns' lengths (Hadamard), with equality for
        // orthogonal columns: their ratio measures how far from singular the map is, whatever
        // its scale or shear
        let columns = linear.x_axis.length() * linear.y_axis.length() * linear.z_axis.length();
        let det = linear.determinant();
        if det == 0.0 || columns == 0.0 {
            return Err("it is not invertible (its determinant is zero)");
        }
        if det.abs() <= 1e-9 * columns {
            return Err(
                "it is nearly singular (its columns are almost linearly dependent: the determinant is below 1e-9 of the product of their lengths)",
            );
        }
        if det < 0.0 {
            return Err("it mirrors the mesh (its determinant is negative)");
        }
        let (rotation, _) = fit_rotation(linear);
        let stretch = rotation.transpose() * linear;
        let stretch = (stretch + stretch.transpose()) * 0.5;
        let rotation_log = DQuat::from_mat3(&rotation).normalize().to_scaled_axis();
        Ok(Self {
            linear,
            translation,
            rotation_log,
            stretch,
        })
    }

    /// From a 4×4 matrix acting on column vectors `(x, y, z, 1)`; its last row must be
    /// `0 0 0 1`.
    pub fn from_matrix(m: DMat4) -> Result<Self, &'static str> {
        let row = m.row(3);
        if !row.is_finite() {
            return Err("it has a non-finite entry");
        }
        if (row - glam::DVec4::W).abs().max_element() > 1e-9 {
            return Err("it is projective (its last row is not 0 0 0 1)");
        }
        Self::new(DMat3::from_mat4(m), m.w_axis.truncate())
    }

    /// A rotation about `center` by `rotation`, a uniform `scale`, then a `translation`.
    pub fn rigid_about(
        center: DVec3,
        rotation: DQuat,
        scale: f64,
        translation: DVec3,
    ) -> Result<Self, &'static str> {
        let linear = DMat3::from_quat(rotation) * scale;
        Self::new(linear, center + translation - linear * center)
    }

    /// The linear part.
    pub fn linear(&self) -> DMat3 {
        self.linear
    }

    /// The translation part.
    pub fn translation(&self) -> DVec3 {
        self.translation
    }

    /// Applies the transform to a point.
    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.linear * p + self.translation
    }
}

/// Boundary-based Poisson deformation of one mesh with one set of regions. Immutable; per-call
/// buffers live in a [`BoundaryWorkspace`].
#[derive(Debug)]
pub struct BoundaryDeformer {
    system: PoissonSystem,
    rest: Vec<DVec3>,
    region_count: usize,
    /// `#F × regions` blend weights, row-major.
    weights: Vec<f64>,
    /// `#V × regions` blend weights at the vertices (for rotating normals), row-major.
    vertex_weights: Vec<f64>,
    /// Where each region's vertices start in [`PoissonSystem::fixed`].
    offsets: Vec<usize>,
}

/// Buffers for [`BoundaryDeformer::deform`], reused from call to call.
#[derive(Debug, Clone, Default)]
pub struct BoundaryWorkspace {
    rhs: Vec<DVec3>,
    scratch: Vec<DVec3>,
    fixed: Vec<DVec3>,
}

impl BoundaryWorkspace {
    /// Heap bytes held.
    pub fn heap_bytes(&self) -> usize {
        (self.rhs.capacity() + self.scratch.capacity() + self.fixed.capacity())
            * std::mem::size_of::<DVec3>()
    }
}

impl BoundaryDeformer {
    /// Precomputes the deformation of `mesh` (its current positions are the rest pose) driven by
    /// `regions`. Every connected component needs a region vertex; regions may not overlap.
    pub fn new(mesh: &TriMesh, regions: &[Region], par: Parallelism) -> Result<Self, PoissonError> {
        let ops = Arc::new(PoissonOperator::new(mesh)?);
        Self::with_operator(ops, mesh, regions, par)
    }

    /// As [`new`](Self::new), reusing a [`PoissonOperator`] built on `mesh`.
    pub fn with_operator(
        ops: Arc<PoissonOperator>,
        mesh: &TriMesh,
        regions: &[Region],
        par: Parallelism,
    ) -> Result<Self, PoissonError> {
        if ops.vertex_count() != mesh.vertex_count() {
            return Err(PoissonError::UnsupportedMesh(format!(
                "the operator has {} vertices, the mesh {}",
                ops.vertex_count(),
                mesh.vertex_count()
            )));
        }
        let mut fixed = Vec::new();
        let mut offsets = vec![0];
        for (k, region) in regions.iter().enumerate() {
            if region.is_empty() {
                return Err(PoissonError::EmptyRegion { region: k });
            }
            fixed.extend_from_slice(region);
            offsets.push(fixed.len());
        }
        let system = PoissonSystem::new(ops, &fixed, par)?;
        let rings = mesh.one_rings();
        let p = mesh.positions();
        let distances: Vec<Vec<f64>> = regions
            .iter()
            .map(|r| edge_distances(p, &rings, r))
            .collect();
        let k = regions.len();
        let mut weights = vec![0.0; mesh.triangle_count() * k];
        let mut d = vec![0.0; k];
        for (f, t) in mesh.triangles().iter().enumerate() {
            for (d, dist) in d.iter_mut().zip(&distances) {
                *d = t.iter().map(|&v| dist[v as usize]).sum::<f64>() / 3.0;
            }
            inverse_distance_weights(&d, &mut weights[f * k..(f + 1) * k]);
        }
        let mut vertex_weights = vec![0.0; mesh.vertex_count() * k];
        for v in 0..mesh.vertex_count() {
            for (d, dist) in d.iter_mut().zip(&distances) {
                *d = dist[v];
            }
            inverse_distance_weights(&d, &mut vertex_weights[v * k..(v + 1) * k]);
        }
        Ok(Self {
            system,
            rest: mesh.positions_f64(),
            region_count: k,
            weights,
            vertex_weights,
            offsets,
        })
    }

    /// Number of regions.
    pub fn region_count(&self) -> usize {
        self.region_count
    }

    /// Number of vertices of the mesh.
    pub fn vertex_count(&self) -> usize {
        self.rest.len()
    }

    /// Bytes held by the numeric factor.
    pub fn factor_bytes(&self) -> usize {
        self.system.factor_bytes()
    }

    /// The blend weight of region `region` on triangle `triangle` (in [0, 1]; they sum to 1 over
    /// the regions wherever a region is reachable).
    pub fn weight(&self, triangle: usize, region: usize) -> f64 {
        self.weights[triangle * self.region_count + region]
    }

    /// Buffers sized for this deformer.
    pub fn workspace(&self) -> BoundaryWorkspace {
        let n = self.rest.len();
        BoundaryWorkspace {
            rhs: vec![DVec3::ZERO; n],
            scratch: vec![DVec3::ZERO; n],
            fixed: vec![DVec3::ZERO; self.system.fixed().len()],
        }
    }

    /// Deforms the rest mesh with one transform per region, into `positions` (#V, out).
    /// Allocates nothing once `workspace` has been used with this deformer.
    pub fn deform(
        &self,
        transforms: &[HandleTransform],
        positions: &mut [Vec3],
        workspace: &mut BoundaryWorkspace,
    ) -> Result<(), PoissonError> {
        let n = self.rest.len();
        check_length("transforms", self.region_count, transforms.len(), "region")?;
        check_length("positions", n, positions.len(), "vertex")?;
        let ws = workspace;
        ws.rhs.resize(n, DVec3::ZERO);
        ws.scratch.resize(n, DVec3::ZERO);
        ws.fixed.resize(self.system.fixed().len(), DVec3::ZERO);
        let grad = self.system.operator().gradient();
        ws.rhs.fill(DVec3::ZERO);
        let k = self.region_count;
        for f in 0..grad.triangle_count() {
            let (rotation, stretch) = blend(&self.weights[f * k..(f + 1) * k], transforms);
            let m = rotation * stretch;
            // M P_T ∇φ = M ∇φ: the rest Jacobian is the tangent projector
            grad.add_divergence(f, &m, &mut ws.rhs);
        }
        for (r, t) in transforms.iter().enumerate() {
            let vertices = &self.system.fixed()[self.offsets[r]..self.offsets[r + 1]];
            for (slot, &v) in ws.fixed[self.offsets[r]..].iter_mut().zip(vertices) {
                *slot = t.apply(self.rest[v as usize]);
            }
        }
        self.system
            .solve_positions(&mut ws.rhs, &ws.fixed, &mut ws.scratch)?;
        for (p, x) in positions.iter_mut().zip(&ws.rhs) {
            *p = x.as_vec3();
        }
        Ok(())
    }
}

impl BoundaryDeformer {
    /// The blended rotation at every vertex (#V, out), from the vertices' own distance weights:
    /// what rotates the rest normals and tangents of a deformed mesh.
    pub fn vertex_rotations(
        &self,
        transforms: &[HandleTransform],
        out: &mut [DMat3],
    ) -> Result<(), PoissonError> {
        let (k, n) = (self.region_count, self.rest.len());
        check_length("transforms", k, transforms.len(), "region")?;
        check_length("out", n, out.len(), "vertex")?;
        for (v, r) in out.iter_mut().enumerate() {
            *r = blend(&self.vertex_weights[v * k..(v + 1) * k], transforms).0;
        }
        Ok(())
    }
}

/// Weights `∝ 1/d_k` summing to 1; a zero distance takes all the weight; unreachable regions
/// (infinite distance) get none.
fn inverse_distance_weights(d: &[f64], w: &mut [f64]) {
    w.fill(0.0);
    if let Some(inside) = d.iter().position(|&d| d == 0.0) {
        w[inside] = 1.0;
        return;
    }
    let mut total = 0.0;
    for (w, d) in w.iter_mut().zip(d) {
        *w = if d.is_finite() { 1.0 / d } else { 0.0 };
        total += *w;
    }
    if total > 0.0 {
        w.iter_mut().for_each(|w| *w /= total);
    }
}

/// The blended rotation `exp(Σ w log R)` and stretch `Σ w S`.
fn blend(w: &[f64], transforms: &[HandleTransform]) -> (DMat3, DMat3) {
    let mut log = DVec3::ZERO;
    let mut stretch = DMat3::ZERO;
    for (w, t) in w.iter().zip(transforms) {
        log += t.rotation_log * *w;
        stretch += t.stretch * *w;
    }
    (DMat3::from_quat(DQuat::from_scaled_axis(log)), stretch)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bar_regions(mesh: &TriMesh) -> (Vec<u32>, Vec<u32>) {
        let p = mesh.positions();
        let bottom = (0..p.len() as u32)
            .filter(|&v| p[v as usize].z < 0.2)
            .collect();
        let top = (0..p.len() as u32)
            .filter(|&v| p[v as usize].z > 3.8)
            .collect();
        (bottom, top)
    }

    #[test]
    fn identity_transforms_keep_the_rest_pose() {
        let mesh = crate::shapes::box_bar(4, 4);
        let (bottom, top) = bar_regions(&mesh);
        let d = BoundaryDeformer::new(&mesh, &[bottom, top], Parallelism::Sequential).unwrap();
        let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
        let mut ws = d.workspace();
        d.deform(&[HandleTransform::IDENTITY; 2], &mut out, &mut ws)
            .unwrap();
        for (a, b) in out.iter().zip(mesh.positions()) {
            assert!(a.distance(*b) < 1e-5);
        }
    }

    #[test]
    fn a_rigid_motion_of_every_region_moves_the_mesh_rigidly() {
        let mesh = crate::shapes::box_bar(4, 4);
        let (bottom, top) = bar_regions(&mesh);
        let d = BoundaryDeformer::new(&mesh, &[bottom, top], Parallelism::Sequential).unwrap();
        let q = DQuat::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 2.5);
        let t =
            HandleTransform::rigid_about(DVec3::ZERO, q, 1.0, DVec3::new(3.0, -1.0, 2.0)).unwrap();
        let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
        d.deform(&[t, t], &mut out, &mut d.workspace()).unwrap();
        for (a, b) in out.iter().zip(mesh.positions()) {
            let expected = t.apply(b.as_dvec3());
            assert!(a.as_dvec3().distance(expected) < 1e-4);
        }
    }

    #[test]
    fn a_twisted_handle_twists_the_bar_gradually() {
        let mesh = crate::shapes::box_bar(6, 4);
        let (bottom, top) = bar_regions(&mesh);
        let d = BoundaryDeformer::new(&mesh, &[bottom, top], Parallelism::Sequential).unwrap();
        let center = DVec3::new(0.5, 0.5, 4.0);
        let twist =
            HandleTransform::rigid_about(center, DQuat::from_rotation_z(1.5), 1.0, DVec3::ZERO)
                .unwrap();
        let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
        d.deform(
            &[HandleTransform::IDENTITY, twist],
            &mut out,
            &mut d.workspace(),
        )
        .unwrap();
        // the corner edge x = y = 0 turns progressively about the axis as z grows
        let p = mesh.positions();
        let mut angles: Vec<(f32, f64)> = (0..p.len())
            .filter(|&v| p[v].x == 0.0 && p[v].y == 0.0 && p[v].z > 0.2 && p[v].z < 3.8)
            .map(|v| {
                let r = out[v].as_dvec3() - DVec3::new(0.5, 0.5, out[v].z as f64);
                let r0 = DVec3::new(-0.5, -0.5, 0.0);
                let angle = r0.cross(r).z.atan2(r0.dot(r));
                (p[v].z, angle)
            })
            .collect();
        angles.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert!(
            angles.windows(2).all(|w| w[1].1 >= w[0].1 - 1e-3),
            "{angles:?}"
        );
        assert!(
            angles[0].1 < 0.3 && angles.last().unwrap().1 > 1.1,
            "{angles:?}"
        );
    }

    #[test]
    fn bad_transforms_and_regions_are_named() {
        let singular = DMat4::from_scale(glam::DVec3::new(1.0, 0.0, 1.0));
        assert!(
            HandleTransform::from_matrix(singular)
                .unwrap_err()
                .contains("not invertible")
        );
        let mirror = DMat4::from_scale(glam::DVec3::new(-1.0, 1.0, 1.0));
        assert!(
            HandleTransform::from_matrix(mirror)
                .unwrap_err()
                .contains("mirrors")
        );
        let mut projective = DMat4::IDENTITY;
        projective.x_axis.w = 0.5;
        assert!(
            HandleTransform::from_matrix(projective)
                .unwrap_err()
                .contains("projective")
        );
        let mesh = crate::shapes::box_bar(2, 2);
        assert_eq!(
            BoundaryDeformer::new(&mesh, &[vec![0], vec![]], Parallelism::Sequential).unwrap_err(),
            PoissonError::EmptyRegion { region: 1 }
        );
        assert_eq!(
            BoundaryDeformer::new(&mesh, &[vec![0, 1], vec![1]], Parallelism::Sequential)
                .unwrap_err(),
            PoissonError::DuplicateFixedVertex { vertex: 1 }
        );
    }
}
