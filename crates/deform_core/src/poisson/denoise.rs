//! Denoising by normal filtering and Poisson reconstruction (Yu et al. 2004, section 5).
//!
//! Each outer iteration filters the face normals bilaterally (Zheng et al. 2011: a face's new
//! normal is the area-weighted average of the normals of the faces sharing a vertex with it,
//! weighted by a Gaussian of the centroid distance, `σ_s`, and of the normal difference, `σ_r`,
//! so that sharp features survive), rotates each triangle's gradients by the shortest rotation
//! taking its normal onto the filtered one, and reconstructs the positions with one Poisson
//! solve. The Laplacian is factorized once, on the input mesh; each component keeps its centroid.
//!
//! [`uniform_laplacian_smoothing`] is the baseline a denoiser must beat.

use std::sync::Arc;

use glam::{DMat3, DQuat, DVec3, Vec3};

use super::{PoissonError, PoissonOperator, PoissonSystem};
use crate::linalg::Parallelism;
use crate::mesh::TriMesh;

/// Parameters of [`denoise`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DenoiseParams {
    /// Outer iterations: normal filtering followed by a Poisson reconstruction (≥ 1).
    pub iterations: usize,
    /// Bilateral filtering passes over the normals per outer iteration (≥ 1).
    pub normal_iterations: usize,
    /// Range width `σ_r` on the normal difference `‖n_i − n_j‖` (> 0; in [0, 2]). Small values
    /// keep sharper features, large ones smooth more.
    pub normal_sigma: f64,
    /// Spatial width `σ_s` on centroid distances; `None` uses the mean distance between the
    /// centroids of adjacent triangles.
    pub spatial_sigma: Option<f64>,
    /// Weight of the screening term that keeps the reconstruction near the input at low
    /// frequencies (≥ 0; relative to the mesh's mean edge length, so scale-free). 0 pins one
    /// vertex per component instead, and lets the non-integrable field bend the mesh.
    pub screening: f64,
}

impl DenoiseParams {
    /// The most `iterations` and `normal_iterations` [`denoise`] accepts: far past the point
    /// where more filtering changes anything.
    pub const MAX_ITERATIONS: usize = 10_000;
    /// The most entries the normal filter's neighbourhoods may hold per triangle on average,
    /// counted as `Σ_v valence(v)²` over the vertices (about 18 per triangle on a regular mesh):
    /// a mesh whose fans would make them hold more (one vertex shared by tens of thousands of
    /// triangles) is refused rather than filtered in time and memory that grow with the square
    /// of the fan's size.
    pub const MAX_MEAN_NEIGHBOURHOOD: usize = 256;
    /// The neighbourhood entries allowed whatever the triangle count (2²⁰), so that small meshes
    /// with a wide fan still denoise.
    pub const MIN_NEIGHBOURHOOD_BUDGET: usize = 1 << 20;
}

impl Default for DenoiseParams {
    fn default() -> Self {
        Self {
            iterations: 3,
            normal_iterations: 1,
            normal_sigma: 1.0,
            spatial_sigma: None,
            screening: 0.3,
        }
    }
}

/// What [`denoise`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct DenoiseReport {
    /// The spatial width used.
    pub spatial_sigma: f64,
    /// Mean angle (radians) between the normals before and after filtering, per outer iteration.
    pub mean_normal_change: Vec<f64>,
}

/// Denoises `mesh`, returning the new positions (#V). The mesh may be open; non-manifold edges
/// (shared by more than two triangles) are refused, because a normal filter across them mixes
/// unrelated sheets.
pub fn denoise(
    mesh: &TriMesh,
    params: &DenoiseParams,
    par: Parallelism,
) -> Result<(Vec<Vec3>, DenoiseReport), PoissonError> {
    for (name, value) in [
        ("iterations", params.iterations),
        ("normal_iterations", params.normal_iterations),
    ] {
        if value == 0 {
            return Err(PoissonError::InvalidParameter {
                name,
                reason: "must be at least 1",
            });
        }
        if value > DenoiseParams::MAX_ITERATIONS {
            return Err(PoissonError::InvalidParameter {
                name,
                reason: "must be at most 10,000 (DenoiseParams::MAX_ITERATIONS)",
            });
        }
    }
    if !(params.normal_sigma.is_finite() && params.normal_sigma > 0.0) {
        return Err(PoissonError::InvalidParameter {
            name: "normal_sigma",
            reason: "must be a positive number",
        });
    }
    if let Some(s) = params.spatial_sigma
        && !(s.is_finite() && s > 0.0)
    {
        return Err(PoissonError::InvalidParameter {
            name: "spatial_sigma",
            reason: "must be a positive number",
        });
    }
    let diagnostics = mesh.diagnose();
    if let Some(e) = diagnostics.non_manifold_edges.first() {
        return Err(PoissonError::UnsupportedMesh(format!(
            "edge ({}, {}) is shared by more than two triangles ({} such edges)",
            e[0],
            e[1],
            diagnostics.non_manifold_edges.len()
        )));
    }
    if !(params.screening.is_finite() && params.screening >= 0.0) {
        return Err(PoissonError::InvalidParameter {
            name: "screening",
            reason: "must be a non-negative number",
        });
    }
    // the filter's neighbourhoods (every face's neighbours through its three vertices) hold at
    // most Σ_v valence(v)² entries: bounded before they are built, since a vertex that many
    // triangles share (a fan) makes them grow with the square of its valence
    let vt = mesh.vertex_triangles();
    let (mut bound, mut widest) = (0usize, (0usize, 0usize));
    for v in 0..mesh.vertex_count() {
        let valence = vt.neighbours(v).len();
        bound = bound.saturating_add(valence.saturating_mul(valence));
        widest = widest.max((valence, v));
    }
    let limit = DenoiseParams::MAX_MEAN_NEIGHBOURHOOD
        .saturating_mul(mesh.triangle_count())
        .max(DenoiseParams::MIN_NEIGHBOURHOOD_BUDGET);
    if bound > limit {
        return Err(PoissonError::UnsupportedMesh(format!(
            "vertex {} is shared by {} triangles: the normal filter's neighbourhoods would hold up to {bound} entries, over the {limit} allowed ({} per triangle); split the fan or remesh",
            widest.1,
            widest.0,
            DenoiseParams::MAX_MEAN_NEIGHBOURHOOD
        )));
    }
    let ops = Arc::new(PoissonOperator::new(mesh)?);
    // screened: every vertex pulled towards its input position with weight μ m_i / ℓ², and a
    // vertex no triangle uses (no mass to screen it) held where it is;
    // unscreened: one vertex per component pinned, centroids restored after each solve
    let screened = params.screening > 0.0;
    let (anchors, screen) = if screened {
        let mean_edge = mesh.mean_edge_length();
        let scale = params.screening / (mean_edge * mean_edge).max(f64::MIN_POSITIVE);
        let mass = crate::operators::mass_matrix(mesh, crate::operators::MassKind::Barycentric);
        (
            diagnostics.unreferenced_vertices.clone(),
            mass.iter().map(|m| m * scale).collect(),
        )
    } else {
        (ops.component_anchors(), Vec::new())
    };
    let system = PoissonSystem::screened(ops.clone(), &anchors, &screen, par)?;
    let input = mesh.positions_f64();
    let grad = ops.gradient();
    let (component, component_count) = ops.components();
    let triangles = mesh.triangles();
    let f_count = triangles.len();

    // faces sharing a vertex with each face
    let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); f_count];
    for (f, t) in triangles.iter().enumerate() {
        let list = &mut neighbours[f];
        for &v in t {
            list.extend_from_slice(vt.neighbours(v as usize));
        }
        list.sort_unstable();
        list.dedup();
    }

    let mut x = mesh.positions_f64();
    let centroids_of = |x: &[DVec3]| -> Vec<DVec3> {
        triangles
            .iter()
            .map(|t| (x[t[0] as usize] + x[t[1] as usize] + x[t[2] as usize]) / 3.0)
            .collect()
    };
    let spatial_sigma = params.spatial_sigma.unwrap_or_else(|| {
        let c = centroids_of(&x);
        let (mut sum, mut count) = (0.0, 0usize);
        for (f, list) in neighbours.iter().enumerate() {
            for &g in list {
                if g as usize != f {
                    sum += c[f].distance(c[g as usize]);
                    count += 1;
                }
            }
        }
        if count == 0 { 1.0 } else { sum / count as f64 }
    });
    let mut report = DenoiseReport {
        spatial_sigma,
        mean_normal_change: Vec::with_capacity(params.iterations),
    };
    let (inv_s, inv_r) = (
        0.5 / (spatial_sigma * spatial_sigma),
        0.5 / (params.normal_sigma * params.normal_sigma),
    );
    let mut rhs = vec![DVec3::ZERO; x.len()];
    let mut scratch = vec![DVec3::ZERO; x.len()];
    let mut normals = vec![DVec3::ZERO; f_count];
    let mut filtered = vec![DVec3::ZERO; f_count];
    let mut area = vec![0.0; f_count];
    for _ in 0..params.iterations {
        let c = centroids_of(&x);
        for (f, t) in triangles.iter().enumerate() {
            let n =
                (x[t[1] as usize] - x[t[0] as usize]).cross(x[t[2] as usize] - x[t[0] as usize]);
            area[f] = 0.5 * n.length();
            normals[f] = n.normalize_or_zero();
        }
        let original = normals.clone();
        for _ in 0..params.normal_iterations {
            for (f, list) in neighbours.iter().enumerate() {
                let mut sum = DVec3::ZERO;
                for &g in list {
                    let g = g as usize;
                    let ds = c[f].distance_squared(c[g]);
                    let dr = normals[f].distance_squared(normals[g]);
                    sum += normals[g] * (area[g] * (-ds * inv_s - dr * inv_r).exp());
                }
                filtered[f] = sum.try_normalize().unwrap_or(normals[f]);
            }
            std::mem::swap(&mut normals, &mut filtered);
        }
        let change: f64 = original
            .iter()
            .zip(&normals)
            .map(|(a, b)| a.dot(*b).clamp(-1.0, 1.0).acos())
            .sum::<f64>()
            / f_count as f64;
        report.mean_normal_change.push(change);

        // rotated gradients → divergence
        rhs.fill(DVec3::ZERO);
        for f in 0..f_count {
            let rot = if original[f] == DVec3::ZERO || normals[f] == DVec3::ZERO {
                DMat3::IDENTITY
            } else {
                DMat3::from_quat(DQuat::from_rotation_arc(original[f], normals[f]))
            };
            let j = rot * grad.jacobian(f, &x);
            grad.add_divergence(f, &j, &mut rhs);
        }
        for ((b, &w), x0) in rhs.iter_mut().zip(&screen).zip(&input) {
            *b += *x0 * w;
        }
        let fixed: Vec<DVec3> = anchors.iter().map(|&a| x[a as usize]).collect();
        system.solve_positions(&mut rhs, &fixed, &mut scratch)?;
        if !screened {
            // keep each component's centroid
            let mut shift = vec![(DVec3::ZERO, 0usize); component_count];
            for (v, (new, old)) in rhs.iter().zip(&x).enumerate() {
                let s = &mut shift[component[v] as usize];
                s.0 += *old - *new;
                s.1 += 1;
            }
            for (v, (new, old)) in rhs.iter().zip(x.iter_mut()).enumerate() {
                let (d, count) = shift[component[v] as usize];
                *old = *new + d / count as f64;
            }
        } else {
            x.copy_from_slice(&rhs);
        }
    }
    Ok((x.iter().map(|p| p.as_vec3()).collect(), report))
}

/// Uniform ("umbrella") Laplacian smoothing: `iterations` steps of
/// `x_i ← x_i + λ (mean of the neighbours − x_i)`. Returns the positions after every step
/// (`iterations` + 1 entries, the input first), so a caller can pick the best count.
pub fn uniform_laplacian_smoothing(
    mesh: &TriMesh,
    lambda: f32,
    iterations: usize,
) -> Vec<Vec<Vec3>> {
    let rings = mesh.one_rings();
    let mut out = vec![mesh.positions().to_vec()];
    for _ in 0..iterations {
        let x = out.last().expect("holds the input");
        let next = (0..x.len())
            .map(|i| {
                let n = rings.neighbours(i);
                if n.is_empty() {
                    return x[i];
                }
                let mean = n.iter().map(|&j| x[j as usize]).sum::<Vec3>() / n.len() as f32;
                x[i] + lambda * (mean - x[i])
            })
            .collect();
        out.push(next);
    }
    out
}

/// Adds seeded Gaussian noise of standard deviation `sigma` along the vertex normals: the usual
/// test input for denoisers. Deterministic for a seed.
pub fn add_normal_noise(mesh: &TriMesh, sigma: f32, seed: u64) -> Vec<Vec3> {
    let mut state = seed ^ 0x9E37_79B9_7F4A_7C15;
    let mut uniform = move || {
        // splitmix64
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        ((z >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    mesh.vertex_normals()
        .iter()
        .zip(mesh.positions())
        .map(|(n, p)| {
            // Box–Muller
            let (u, v) = (uniform(), uniform());
            let g = (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos();
            *p + *n * (sigma * g as f32)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_parameters_are_named() {
        let mesh = crate::shapes::box_bar(2, 2);
        let p = DenoiseParams {
            normal_sigma: -1.0,
            ..Default::default()
        };
        assert!(matches!(
            denoise(&mesh, &p, Parallelism::Sequential),
            Err(PoissonError::InvalidParameter {
                name: "normal_sigma",
                ..
            })
        ));
        let p = DenoiseParams {
            iterations: 0,
            ..Default::default()
        };
        assert!(denoise(&mesh, &p, Parallelism::Sequential).is_err());
    }

    #[test]
    fn non_manifold_edges_are_refused() {
        let p = vec![
            Vec3::ZERO,
            Vec3::X,
            Vec3::Y,
            Vec3::Z,
            Vec3::new(-1.0, 0.0, 0.0),
        ];
        let mesh = TriMesh::new(p, vec![[0, 1, 2], [0, 1, 3], [0, 1, 4]]).unwrap();
        assert!(matches!(
            denoise(&mesh, &DenoiseParams::default(), Parallelism::Sequential),
            Err(PoissonError::UnsupportedMesh(m)) if m.contains("edge (0, 1)")
        ));
    }
}
