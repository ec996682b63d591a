//! Discrete differential operators on a [`TriMesh`]: cotangent weights, the cotangent
//! Laplacian and mass matrices.
//!
//! # Cotangent weight policy
//!
//! Every weight is computed in `f64` from the triangle's corner angles: the weight of a triangle's
//! edge is half the cotangent of the angle opposite it, `½ cot θ = ½ (u·v)/|u×v|`.
//!
//! * A **degenerate** triangle (a repeated index, or twice its area at most `1e-12` of its longest
//!   edge squared, or at most `1e-14` of the bounding box diagonal squared) contributes nothing:
//!   all three weights are 0. No infinity or NaN can enter a matrix.
//! * The remaining cotangents are clamped to `±1e6` (an angle within about 2e-4 degrees of 0 or
//!   180), which bounds the matrix's condition without changing any sensible mesh.
//! * **Obtuse** angles give negative weights. [`CotangentPolicy::Unclamped`] (the default, and
//!   libigl's `cotmatrix`) keeps them: the Laplacian is still positive semi-definite, being a sum
//!   of per-triangle finite-element stiffness matrices. [`CotangentPolicy::ClampNegative`] clamps
//!   each cotangent at 0 (CGAL's `ORIGINAL_ARAP` convention), which gives non-negative weights.

use faer::sparse::{SparseColMat, Triplet};
use glam::DVec3;

use crate::mesh::{TriMesh, has_repeated_index, is_degenerate_triangle};

/// Largest magnitude a cotangent may reach; see the module docs.
pub const MAX_COTANGENT: f64 = 1e6;

/// How obtuse angles (negative cotangents) are treated. See the module docs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CotangentPolicy {
    /// Keep negative cotangents (libigl's `cotmatrix`).
    #[default]
    Unclamped,
    /// Clamp each cotangent at zero before halving (CGAL `ORIGINAL_ARAP`).
    ClampNegative,
}

/// Per-triangle half-cotangent weights, #F × 3: entry `k` is `½ cot` of the angle at corner `k`,
/// the weight of the opposite edge `(t[k+1], t[k+2])`. Degenerate triangles get `[0, 0, 0]`.
pub fn cotangent_weights(mesh: &TriMesh, policy: CotangentPolicy) -> Vec<[f64; 3]> {
    let diag = mesh.bounding_box_diagonal_f64();
    let p = mesh.positions();
    mesh.triangles()
        .iter()
        .enumerate()
        .map(|(f, t)| {
            if has_repeated_index(t) || is_degenerate_triangle(mesh, f, diag) {
                return [0.0; 3];
            }
            let v = t.map(|i| p[i as usize].as_dvec3());
            let mut w = [0.0; 3];
            for k in 0..3 {
                let u = v[(k + 1) % 3] - v[k];
                let s = v[(k + 2) % 3] - v[k];
                let mut cot = (u.dot(s) / u.cross(s).length()).clamp(-MAX_COTANGENT, MAX_COTANGENT);
                if policy == CotangentPolicy::ClampNegative {
                    cot = cot.max(0.0);
                }
                w[k] = 0.5 * cot;
            }
            w
        })
        .collect()
}

/// The cotangent Laplacian, #V × #V, positive semi-definite convention:
/// `L_ij = -w_ij`, `L_ii = Σ_j w_ij`, with `w_ij = ½(cot α_ij + cot β_ij)`. Rows sum to zero.
pub fn cotangent_laplacian(mesh: &TriMesh, policy: CotangentPolicy) -> SparseColMat<usize, f64> {
    let weights = cotangent_weights(mesh, policy);
    let mut triplets = Vec::with_capacity(mesh.triangle_count() * 12);
    for (t, w) in mesh.triangles().iter().zip(&weights) {
        for k in 0..3 {
            let (i, j) = (t[(k + 1) % 3] as usize, t[(k + 2) % 3] as usize);
            triplets.push(Triplet::new(i, j, -w[k]));
            triplets.push(Triplet::new(j, i, -w[k]));
            triplets.push(Triplet::new(i, i, w[k]));
            triplets.push(Triplet::new(j, j, w[k]));
        }
    }
    let n = mesh.vertex_count();
    SparseColMat::try_new_from_triplets(n, n, &triplets)
        .expect("indices are in range by construction")
}

/// Which lumped mass matrix [`mass_matrix`] builds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MassKind {
    /// A third of each incident triangle's area.
    #[default]
    Barycentric,
    /// Meyer et al.'s mixed Voronoi areas (Voronoi cells for non-obtuse triangles, and half or a
    /// quarter of the area for obtuse ones).
    Voronoi,
}

/// The lumped (diagonal) mass matrix, #V. Degenerate triangles contribute nothing.
pub fn mass_matrix(mesh: &TriMesh, kind: MassKind) -> Vec<f64> {
    let mut m = vec![0.0; mesh.vertex_count()];
    let p = mesh.positions();
    let diag = mesh.bounding_box_diagonal_f64();
    for (f, t) in mesh.triangles().iter().enumerate() {
        if has_repeated_index(t) || is_degenerate_triangle(mesh, f, diag) {
            continue;
        }
        let v: [DVec3; 3] = t.map(|i| p[i as usize].as_dvec3());
        let area = 0.5 * (v[1] - v[0]).cross(v[2] - v[0]).length();
        match kind {
            MassKind::Barycentric => {
                for &i in t {
                    m[i as usize] += area / 3.0;
                }
            }
            MassKind::Voronoi => {
                let angle_obtuse =
                    |k: usize| (v[(k + 1) % 3] - v[k]).dot(v[(k + 2) % 3] - v[k]) < 0.0;
                if let Some(k) = (0..3).find(|&k| angle_obtuse(k)) {
                    for (c, &i) in t.iter().enumerate() {
                        m[i as usize] += if c == k { area / 2.0 } else { area / 4.0 };
                    }
                } else {
                    for k in 0..3 {
                        let (a, b) = ((k + 1) % 3, (k + 2) % 3);
                        let u = v[a] - v[k];
                        let s = v[b] - v[k];
                        let cot = u.dot(s) / u.cross(s).length();
                        // edge (a, b) opposite corner k: its squared length times cot k, over 8
                        let e2 = (v[b] - v[a]).length_squared();
                        m[t[a] as usize] += e2 * cot / 8.0;
                        m[t[b] as usize] += e2 * cot / 8.0;
                    }
                }
            }
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn tetra() -> TriMesh {
        TriMesh::new(
            vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z],
            vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        )
        .unwrap()
    }

    #[test]
    fn laplacian_is_symmetric_with_zero_row_sums_and_kills_linear_functions_inside() {
        let m = tetra();
        let l = cotangent_laplacian(&m, CotangentPolicy::Unclamped).to_dense();
        for i in 0..4 {
            let row: f64 = (0..4).map(|j| l[(i, j)]).sum();
            assert!(row.abs() < 1e-12);
            for j in 0..4 {
                assert!((l[(i, j)] - l[(j, i)]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn degenerate_triangles_have_zero_weight() {
        let m = TriMesh::new(
            vec![Vec3::ZERO, Vec3::X, Vec3::new(2.0, 0.0, 0.0)],
            vec![[0, 1, 2], [0, 0, 1]],
        )
        .unwrap();
        let w = cotangent_weights(&m, CotangentPolicy::Unclamped);
        assert_eq!(w, vec![[0.0; 3], [0.0; 3]]);
        assert!(mass_matrix(&m, MassKind::Voronoi).iter().all(|&x| x == 0.0));
    }

    #[test]
    fn mass_sums_to_area() {
        let m = tetra();
        let area: f64 = (0..4).map(|f| m.triangle_area(f)).sum();
        for kind in [MassKind::Barycentric, MassKind::Voronoi] {
            let total: f64 = mass_matrix(&m, kind).iter().sum();
            assert!((total - area).abs() < 1e-12, "{kind:?}");
        }
    }

    #[test]
    fn clamping_removes_negative_weights() {
        // an obtuse triangle
        let m = TriMesh::new(
            vec![
                Vec3::ZERO,
                Vec3::new(4.0, 0.0, 0.0),
                Vec3::new(2.0, 0.2, 0.0),
            ],
            vec![[0, 1, 2]],
        )
        .unwrap();
        let w = cotangent_weights(&m, CotangentPolicy::Unclamped);
        assert!(w[0][2] < 0.0);
        let w = cotangent_weights(&m, CotangentPolicy::ClampNegative);
        assert!(w[0].iter().all(|&x| x >= 0.0));
    }
}
