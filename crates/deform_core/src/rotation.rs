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
        if off <= (1e-17 * norm) * (1e-17 * norm) {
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
