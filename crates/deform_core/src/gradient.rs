//! The per-triangle gradient of piecewise-linear functions, and its adjoint, the divergence.
//!
//! A function `f` given at the vertices is interpolated linearly on each triangle,
//! `f(q) = Σ_k φ_k(q) f_k` with barycentric hat functions `φ_k`, so its gradient is constant on a
//! triangle: `∇f = Σ_k ∇φ_k f_k`, a vector in the triangle's plane. With `e_k` the edge opposite
//! corner `k` (counter-clockwise) and `n` the unit normal, `∇φ_k = n × e_k / (2A)`.
//!
//! The divergence of a per-triangle vector field `w` is the adjoint of the gradient under the
//! area inner product: `(div w)_i = Σ_{T∋i} A_T ∇φ_i · w_T` (Yu et al. 2004). With this sign,
//! `div ∇ = L`, the positive semi-definite cotangent Laplacian, and the Poisson problem
//! `min_f Σ_T A_T ‖∇f − w_T‖²` has the normal equations `L f = div w`.
//!
//! Coordinates are three functions at once: their per-triangle gradient is the 3×3 Jacobian
//! `J_T = Σ_k x_k ∇φ_kᵀ` (row `r` is the gradient of coordinate `r`), and the divergence of a
//! per-triangle matrix field `W` is `b_i = Σ_{T∋i} A_T W_T ∇φ_i`.
//!
//! Degenerate triangles (see [`crate::operators`]'s policy) have no gradient: they contribute
//! nothing to the gradient, the divergence or the Laplacian, exactly as they contribute nothing to
//! [`crate::operators::cotangent_laplacian`].

use faer::sparse::{SparseColMat, Triplet};
use glam::{DMat3, DVec3};
use thiserror::Error;

use crate::mesh::{TriMesh, has_repeated_index, is_degenerate_triangle};

/// A buffer handed to a [`GradientOperator`] does not match its mesh.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
#[error("`{argument}` has {found} entries, expected {expected} (one per {per})")]
pub struct LengthMismatch {
    /// Which argument.
    pub argument: &'static str,
    /// The length needed.
    pub expected: usize,
    /// The length given.
    pub found: usize,
    /// `"vertex"` or `"triangle"`.
    pub per: &'static str,
}

/// The gradient operator of one mesh: per triangle, the gradients of its three hat functions and
/// its area. Built once per mesh (rest pose); applying it allocates nothing.
#[derive(Debug, Clone)]
pub struct GradientOperator {
    vertex_count: usize,
    triangles: Vec<[u32; 3]>,
    /// `∇φ_k` per triangle and corner; zero for degenerate triangles.
    hat: Vec<[DVec3; 3]>,
    /// Area per triangle; zero for degenerate triangles.
    area: Vec<f64>,
    degenerate: usize,
}

impl GradientOperator {
    /// The gradient operator of `mesh` at its current positions.
    pub fn new(mesh: &TriMesh) -> Self {
        let diag = mesh.bounding_box_diagonal_f64();
        let p = mesh.positions();
        let mut degenerate = 0;
        let (hat, area) = mesh
            .triangles()
            .iter()
            .enumerate()
            .map(|(f, t)| {
                if has_repeated_index(t) || is_degenerate_triangle(mesh, f, diag) {
                    degenerate += 1;
                    return ([DVec3::ZERO; 3], 0.0);
                }
                let v = t.map(|i| p[i as usize].as_dvec3());
                hat_gradients(v)
            })
            .unzip();
        Self {
            vertex_count: mesh.vertex_count(),
            triangles: mesh.triangles().to_vec(),
            hat,
            area,
            degenerate,
        }
    }

    /// Number of vertices of the mesh.
    pub fn vertex_count(&self) -> usize {
        self.vertex_count
    }

    /// Number of triangles of the mesh.
    pub fn triangle_count(&self) -> usize {
        self.triangles.len()
    }

    /// The mesh's triangles, #F.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// Triangle areas, #F (zero for degenerate triangles).
    pub fn areas(&self) -> &[f64] {
        &self.area
    }

    /// The hat-function gradients `∇φ_k` of triangle `t`, one per corner.
    pub fn hat_gradients(&self, t: usize) -> &[DVec3; 3] {
        &self.hat[t]
    }

    /// How many triangles are degenerate (and so have no gradient).
    pub fn degenerate_count(&self) -> usize {
        self.degenerate
    }

    /// The gradient of the per-vertex function `f` (#V) on every triangle, into `out` (#F).
    pub fn gradient(&self, f: &[f64], out: &mut [DVec3]) -> Result<(), LengthMismatch> {
        self.check_vertices("f", f.len())?;
        self.check_triangles("out", out.len())?;
        for ((g, t), h) in out.iter_mut().zip(&self.triangles).zip(&self.hat) {
            *g = h[0] * f[t[0] as usize] + h[1] * f[t[1] as usize] + h[2] * f[t[2] as usize];
        }
        Ok(())
    }

    /// The Jacobian of the per-vertex map `x` (#V) on every triangle, into `out` (#F):
    /// `J_T = Σ_k x_k ∇φ_kᵀ`, whose row `r` is the gradient of coordinate `r`.
    pub fn jacobians(&self, x: &[DVec3], out: &mut [DMat3]) -> Result<(), LengthMismatch> {
        self.check_vertices("x", x.len())?;
        self.check_triangles("out", out.len())?;
        for (t, j) in out.iter_mut().enumerate() {
            *j = self.jacobian(t, x);
        }
        Ok(())
    }

    /// The Jacobian of `x` (#V) on triangle `t`. `x` must have one entry per vertex.
    #[inline]
    pub(crate) fn jacobian(&self, t: usize, x: &[DVec3]) -> DMat3 {
        let (tri, h) = (&self.triangles[t], &self.hat[t]);
        let mut j = DMat3::ZERO;
        for k in 0..3 {
            j += outer(x[tri[k] as usize], h[k]);
        }
        j
    }

    /// The divergence of the per-triangle vector field `w` (#F), into `out` (#V, overwritten).
    pub fn divergence(&self, w: &[DVec3], out: &mut [f64]) -> Result<(), LengthMismatch> {
        self.check_triangles("w", w.len())?;
        self.check_vertices("out", out.len())?;
        out.fill(0.0);
        for (f, t) in self.triangles.iter().enumerate() {
            let aw = w[f] * self.area[f];
            for k in 0..3 {
                out[t[k] as usize] += self.hat[f][k].dot(aw);
            }
        }
        Ok(())
    }

    /// The divergence of the per-triangle matrix field `w` (#F; row `r` is the target gradient
    /// of coordinate `r`), into `out` (#V, overwritten): `b_i = Σ_{T∋i} A_T w_T ∇φ_i`.
    pub fn divergence_of_jacobians(
        &self,
        w: &[DMat3],
        out: &mut [DVec3],
    ) -> Result<(), LengthMismatch> {
        self.check_triangles("w", w.len())?;
        self.check_vertices("out", out.len())?;
        out.fill(DVec3::ZERO);
        for f in 0..self.triangles.len() {
            self.add_divergence(f, &w[f], out);
        }
        Ok(())
    }

    /// Adds triangle `f`'s term `A_f w ∇φ_k` to its three corners of `out`.
    #[inline]
    pub(crate) fn add_divergence(&self, f: usize, w: &DMat3, out: &mut [DVec3]) {
        let t = &self.triangles[f];
        let aw = *w * self.area[f];
        for k in 0..3 {
            out[t[k] as usize] += aw * self.hat[f][k];
        }
    }

    /// The Laplacian `Gᵀ A G` (#V × #V, positive semi-definite, rows summing to zero), assembled
    /// from the gradients. It equals [`crate::operators::cotangent_laplacian`] with
    /// [`crate::operators::CotangentPolicy::Unclamped`].
    pub fn laplacian(&self) -> SparseColMat<usize, f64> {
        let mut triplets = Vec::with_capacity(self.triangles.len() * 9);
        self.for_each_stiffness(|i, j, v| triplets.push(Triplet::new(i, j, v)));
        SparseColMat::try_new_from_triplets(self.vertex_count, self.vertex_count, &triplets)
            .expect("indices are in range by construction")
    }

    /// Calls `add(i, j, A ∇φ_i·∇φ_j)` for every ordered corner pair of every triangle.
    pub(crate) fn for_each_stiffness(&self, mut add: impl FnMut(usize, usize, f64)) {
        for (f, t) in self.triangles.iter().enumerate() {
            let (h, a) = (&self.hat[f], self.area[f]);
            if a == 0.0 {
                continue;
            }
            for r in 0..3 {
                for c in 0..3 {
                    add(t[r] as usize, t[c] as usize, a * h[r].dot(h[c]));
                }
            }
        }
    }

    fn check_vertices(&self, argument: &'static str, found: usize) -> Result<(), LengthMismatch> {
        check_length(argument, self.vertex_count, found, "vertex")
    }

    fn check_triangles(&self, argument: &'static str, found: usize) -> Result<(), LengthMismatch> {
        check_length(argument, self.triangles.len(), found, "triangle")
    }
}

/// `Ok` when `found == expected`, else the [`LengthMismatch`] naming `argument`.
pub(crate) fn check_length(
    argument: &'static str,
    expected: usize,
    found: usize,
    per: &'static str,
) -> Result<(), LengthMismatch> {
    if expected == found {
        Ok(())
    } else {
        Err(LengthMismatch {
            argument,
            expected,
            found,
            per,
        })
    }
}

/// Hat-function gradients and area of the triangle `v` (assumed non-degenerate).
fn hat_gradients(v: [DVec3; 3]) -> ([DVec3; 3], f64) {
    let n = (v[1] - v[0]).cross(v[2] - v[0]);
    let double_area = n.length();
    let unit = n / double_area;
    let mut h = [DVec3::ZERO; 3];
    for k in 0..3 {
        let e = v[(k + 2) % 3] - v[(k + 1) % 3];
        h[k] = unit.cross(e) / double_area;
    }
    (h, 0.5 * double_area)
}

/// `a bᵀ`.
#[inline]
pub(crate) fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::operators::{CotangentPolicy, cotangent_laplacian};
    use crate::shapes::tests::jittered_bar;

    #[test]
    fn gradient_of_a_linear_function_is_its_tangential_part() {
        let mesh = jittered_bar();
        let g = GradientOperator::new(&mesh);
        let a = DVec3::new(0.3, -1.2, 2.0);
        let f: Vec<f64> = mesh
            .positions()
            .iter()
            .map(|p| a.dot(p.as_dvec3()) + 4.0)
            .collect();
        let mut grad = vec![DVec3::ZERO; mesh.triangle_count()];
        g.gradient(&f, &mut grad).unwrap();
        for (t, n) in mesh.triangle_normals().iter().enumerate() {
            let n = n.as_dvec3();
            let expected = a - n * a.dot(n);
            assert!((grad[t] - expected).length() < 1e-5, "triangle {t}");
        }
    }

    #[test]
    fn laplacian_from_gradients_is_the_cotangent_laplacian() {
        let mesh = jittered_bar();
        let ours = GradientOperator::new(&mesh).laplacian().to_dense();
        let cot = cotangent_laplacian(&mesh, CotangentPolicy::Unclamped).to_dense();
        let scale = cot.norm_max();
        assert!((ours - cot).norm_max() < 1e-12 * scale);
    }

    #[test]
    fn divergence_is_the_adjoint_of_the_gradient() {
        let mesh = jittered_bar();
        let g = GradientOperator::new(&mesh);
        let f: Vec<f64> = (0..mesh.vertex_count())
            .map(|i| (i as f64 * 0.37).sin())
            .collect();
        let w: Vec<DVec3> = (0..mesh.triangle_count())
            .map(|t| DVec3::new((t as f64).cos(), 0.5, (t as f64 * 0.1).sin()))
            .collect();
        let mut grad = vec![DVec3::ZERO; w.len()];
        g.gradient(&f, &mut grad).unwrap();
        let mut div = vec![0.0; f.len()];
        g.divergence(&w, &mut div).unwrap();
        let lhs: f64 = (0..w.len()).map(|t| g.areas()[t] * grad[t].dot(w[t])).sum();
        let rhs: f64 = f.iter().zip(&div).map(|(a, b)| a * b).sum();
        assert!((lhs - rhs).abs() < 1e-10 * lhs.abs().max(1.0));
    }

    #[test]
    fn jacobian_of_the_positions_is_the_tangent_projector() {
        let mesh = jittered_bar();
        let g = GradientOperator::new(&mesh);
        let mut j = vec![DMat3::ZERO; mesh.triangle_count()];
        g.jacobians(&mesh.positions_f64(), &mut j).unwrap();
        for (t, n) in mesh.triangle_normals().iter().enumerate() {
            let n = n.as_dvec3();
            let p = DMat3::IDENTITY - outer(n, n);
            assert!((j[t] - p).to_cols_array().iter().all(|d| d.abs() < 1e-5));
        }
    }

    #[test]
    fn wrong_lengths_are_typed_errors() {
        let mesh = crate::shapes::box_bar(2, 2);
        let g = GradientOperator::new(&mesh);
        let mut out = vec![DVec3::ZERO; 1];
        let e = g.gradient(&[0.0; 3], &mut out).unwrap_err();
        assert_eq!(e.argument, "f");
        assert_eq!(e.per, "vertex");
    }
}
