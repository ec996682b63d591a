//! Fitting the closest rotation to a 3×3 matrix (the orthogonal Procrustes problem).
//!
//! [`fit_rotation`] returns the proper rotation `R` (det = +1) that maximises `tr(Rᵀ C)`, that is
//! `U diag(1, 1, det(UVᵀ)) Vᵀ` for `C = U Σ Vᵀ`: reflections are never returned. It works in `f64`
//! through a cyclic Jacobi eigen-decomposition of `CᵀC` and builds `U` column by column with
//! Gram–Schmidt and a cross product, so rank-2 inputs (a planar one-ring, the common case on flat
//! regions) are as accurate as full-rank ones. Rank 1 gives the shortest-arc rotation taking the
//! right singular vector onto the left one, rank 0 the identity.

use glam::{DMat3, DQuat, DVec3};

/// The rotation closest to `c` and the value of `tr(Rᵀ c)` (the sum of signed singular values).
pub fn fit_rotation(c: DMat3) -> (DMat3, f64) {
    let scale = c
        .x_axis
        .abs()
        .max(c.y_axis.abs())
        .max(c.z_axis.abs())
        .max_element();
    if scale == 0.0 || !scale.is_finite() {
        return (DMat3::IDENTITY, 0.0);
    }
    // Normalise so that tolerances are relative.
    let cn = c * (1.0 / scale);
    let (mut v, _) = symmetric_eigen(cn.transpose() * cn);
    if v.determinant() < 0.0 {
        v.z_axis = -v.z_axis;
    }
    let cv1 = cn * v.x_axis;
    let n1 = cv1.length();
    if n1 < 1e-150 {
        return (DMat3::IDENTITY, 0.0);
    }
    let u1 = cv1 / n1;
    let cv2 = cn * v.y_axis;
    let u2 = cv2 - u1 * u1.dot(cv2);
    let n2 = u2.length();
    let r = if n2 <= 1e-12 * n1 {
        DMat3::from_quat(DQuat::from_rotation_arc(v.x_axis, u1))
    } else {
        let u2 = u2 / n2;
        let u = DMat3::from_cols(u1, u2, u1.cross(u2));
        u * v.transpose()
    };
    let trace = trace_at_b(r, c);
    (r, trace)
}

/// [`fit_rotation`] warm-started from `guess` (typically the previous iteration's rotation):
/// Müller et al.'s iteration (2016, "A Robust Method to Extract the Rotational Part of
/// Deformations") `R ← exp(ω) R`, `ω = Σ_k r_k × c_k / (|Σ_k r_k · c_k| + ε)` over the columns
/// of `R` and `c`, which climbs `tr(Rᵀ c)` without ever leaving the rotations. A handful of
/// steps reach round-off from a warm start; when 24 are not enough (a cold start far from the
/// answer, or a nearly degenerate `c`) the exact decomposition is used instead.
pub fn fit_rotation_from(c: DMat3, guess: DMat3) -> (DMat3, f64) {
    let scale = c
        .x_axis
        .abs()
        .max(c.y_axis.abs())
        .max(c.z_axis.abs())
        .max_element();
    if scale == 0.0 || !scale.is_finite() {
        return (DMat3::IDENTITY, 0.0);
    }
    let cn = c * (1.0 / scale);
    let mut q = DQuat::from_mat3(&guess);
    if !q.is_finite() || (q.length_squared() - 1.0).abs() > 1e-6 {
        return fit_rotation(c);
    }
    for _ in 0..24 {
        let r = DMat3::from_quat(q);
        let omega = (r.x_axis.cross(cn.x_axis)
            + r.y_axis.cross(cn.y_axis)
            + r.z_axis.cross(cn.z_axis))
            / ((r.x_axis.dot(cn.x_axis) + r.y_axis.dot(cn.y_axis) + r.z_axis.dot(cn.z_axis)).abs()
                + 1e-9);
        let angle = omega.length();
        if angle < 1e-11 {
            // a fixed point: S = Rᵀc is symmetric. It is the maximum only if no half-turn about
            // an eigenvector of S raises the trace, that is λ_i + λ_j ≥ 0 for every pair, that is
            // tr(S)·I − S is positive semi-definite; saddles are left to the exact method.
            if is_maximum(r.transpose() * cn) {
                return (r, trace_at_b(r, c));
            }
            break;
        }
        q = (DQuat::from_axis_angle(omega / angle, angle) * q).normalize();
    }
    fit_rotation(c)
}

/// Whether `tr(S)·I − S` (S symmetrised) is positive semi-definite, by its principal minors.
fn is_maximum(s: DMat3) -> bool {
    let s = (s + s.transpose()) * 0.5;
    let m = DMat3::from_diagonal(DVec3::splat(s.x_axis.x + s.y_axis.y + s.z_axis.z)) - s;
    let a = m.to_cols_array_2d();
    let eps = -1e-9;
    let minor = |i: usize, j: usize| a[i][i] * a[j][j] - a[i][j] * a[j][i];
    a[0][0] >= eps
        && a[1][1] >= eps
        && a[2][2] >= eps
        && minor(0, 1) >= eps
        && minor(0, 2) >= eps
        && minor(1, 2) >= eps
        && m.determinant() >= eps
}

/// `tr(Aᵀ B)`, the Frobenius inner product.
#[inline]
pub fn trace_at_b(a: DMat3, b: DMat3) -> f64 {
    a.x_axis.dot(b.x_axis) + a.y_axis.dot(b.y_axis) + a.z_axis.dot(b.z_axis)
}

/// Eigen-decomposition of a symmetric 3×3 matrix by cyclic Jacobi rotations: eigenvectors as the
/// columns of the returned matrix, eigenvalues in decreasing order.
pub fn symmetric_eigen(a: DMat3) -> (DMat3, DVec3) {
    let mut m = a.to_cols_array_2d(); // m[col][row]; symmetric, so m[i][j] = a_ij
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let norm: f64 = m.iter().flatten().map(|x| x * x).sum::<f64>().sqrt();
    if norm == 0.0 {
        return (DMat3::IDENTITY, DVec3::ZERO);
    }
    for _sweep in 0..32 {
        let off = m[0][1] * m[0][1] + m[0][2] * m[0][2] + m[1][2] * m[1][2];
        // quadratic convergence: about four sweeps reach round-off
        if off <= (1e-15 * norm) * (1e-15 * norm) {
            break;
        }
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            let apq = m[p][q];
            if apq == 0.0 {
                continue;
            }
            let theta = (m[q][q] - m[p][p]) / (2.0 * apq);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let cs = 1.0 / (t * t + 1.0).sqrt();
            let sn = t * cs;
            // A' = Jᵀ A J with J the rotation in the (p, q) plane
            for k in 0..3 {
                let akp = m[k][p];
                let akq = m[k][q];
                m[k][p] = cs * akp - sn * akq;
                m[k][q] = sn * akp + cs * akq;
            }
            for k in 0..3 {
                let apk = m[p][k];
                let aqk = m[q][k];
                m[p][k] = cs * apk - sn * aqk;
                m[q][k] = sn * apk + cs * aqk;
            }
            for row in &mut v {
                let vp = row[p];
                let vq = row[q];
                row[p] = cs * vp - sn * vq;
                row[q] = sn * vp + cs * vq;
            }
        }
    }
    // v[row][col]: eigenvector k is column k
    let mut pairs = [0usize, 1, 2].map(|k| (m[k][k], DVec3::new(v[0][k], v[1][k], v[2][k])));
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    (
        DMat3::from_cols(pairs[0].1, pairs[1].1, pairs[2].1),
        DVec3::new(pairs[0].0, pairs[1].0, pairs[2].0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn is_rotation(r: DMat3) -> bool {
        (r.transpose() * r - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .all(|x| x.abs() < 1e-12)
            && (r.determinant() - 1.0).abs() < 1e-12
    }

    #[test]
    fn recovers_a_rotation_from_rotated_stretch() {
        let q = DQuat::from_euler(glam::EulerRot::XYZ, 0.3, -1.2, 2.5);
        let r0 = DMat3::from_quat(q);
        for s in [
            DVec3::new(3.0, 2.0, 1.0),
            DVec3::new(1.0, 1.0, 1.0),
            DVec3::new(2.0, 1.0, 0.0),
        ] {
            let c = r0 * DMat3::from_diagonal(s);
            let (r, tr) = fit_rotation(c);
            assert!(is_rotation(r));
            assert!(
                (r - r0).to_cols_array().iter().all(|x| x.abs() < 1e-10),
                "{s:?}"
            );
            assert!((tr - s.element_sum()).abs() < 1e-10);
        }
    }

    #[test]
    fn warm_start_agrees_with_the_exact_fit() {
        let mut seed = 99u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for k in 0..500 {
            let c = DMat3::from_cols_array(&std::array::from_fn(|_| rnd()));
            let (exact, te) = fit_rotation(c);
            // a guess near the answer, and sometimes a poor one
            let guess = if k % 3 == 0 {
                DMat3::IDENTITY
            } else {
                exact * DMat3::from_rotation_x(0.2 * rnd())
            };
            let (warm, tw) = fit_rotation_from(c, guess);
            assert!(
                (tw - te).abs() < 1e-9 * te.abs().max(1.0),
                "{k}: {tw} vs {te}"
            );
            assert!(
                (warm - exact)
                    .to_cols_array()
                    .iter()
                    .all(|x| x.abs() < 1e-6),
                "{k}"
            );
        }
        // planar (rank-2) covariance, as on a flat one-ring
        let r0 = DMat3::from_rotation_z(0.7);
        let c = r0 * DMat3::from_diagonal(DVec3::new(2.0, 1.0, 0.0));
        let (w, _) = fit_rotation_from(c, DMat3::IDENTITY);
        assert!((w - r0).to_cols_array().iter().all(|x| x.abs() < 1e-9));
    }

    #[test]
    fn saddle_guess_is_not_taken_for_the_maximum() {
        // c = diag(3, 2, 1): R = diag(1, -1, -1) is a fixed point (a saddle) of the iteration
        let c = DMat3::from_diagonal(DVec3::new(3.0, 2.0, 1.0));
        let saddle = DMat3::from_diagonal(DVec3::new(1.0, -1.0, -1.0));
        let (r, tr) = fit_rotation_from(c, saddle);
        assert!(
            (r - DMat3::IDENTITY)
                .to_cols_array()
                .iter()
                .all(|x| x.abs() < 1e-9)
        );
        assert!((tr - 6.0).abs() < 1e-9);
    }

    #[test]
    fn reflection_gives_a_proper_rotation() {
        let c = DMat3::from_diagonal(DVec3::new(3.0, 2.0, -1.0));
        let (r, tr) = fit_rotation(c);
        assert!(is_rotation(r));
        assert!(
            (r - DMat3::IDENTITY)
                .to_cols_array()
                .iter()
                .all(|x| x.abs() < 1e-12)
        );
        assert!((tr - 4.0).abs() < 1e-12);
    }

    #[test]
    fn rank_one_and_zero() {
        let c = DMat3::from_cols(DVec3::new(0.0, 2.0, 0.0), DVec3::ZERO, DVec3::ZERO); // maps x to y
        let (r, _) = fit_rotation(c);
        assert!(is_rotation(r));
        assert!((r * DVec3::X - DVec3::Y).length() < 1e-12);
        assert_eq!(fit_rotation(DMat3::ZERO).0, DMat3::IDENTITY);
    }

    #[test]
    fn maximises_the_trace_against_random_rotations() {
        let mut seed = 12345u64;
        let mut rnd = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        for _ in 0..200 {
            let c = DMat3::from_cols_array(&std::array::from_fn(|_| rnd()));
            let (r, tr) = fit_rotation(c);
            assert!(is_rotation(r));
            for _ in 0..20 {
                let q = DQuat::from_xyzw(rnd(), rnd(), rnd(), rnd()).normalize();
                assert!(trace_at_b(DMat3::from_quat(q), c) <= tr + 1e-12);
            }
        }
    }
}
