//! Fitting the closest rotation to a 3×3 matrix (the orthogonal Procrustes problem).
//!
//! [`fit_rotation`] returns the proper rotation `R` (det = +1) that maximises `tr(Rᵀ C)`, that is
//! `U diag(1, 1, det(UVᵀ)) Vᵀ` for `C = U Σ Vᵀ`: reflections are never returned. It works in `f64`
//! through a cyclic Jacobi eigen-decomposition of `CᵀC` and builds `U` column by column with
//! Gram–Schmidt and a cross product, so rank-2 inputs (a planar one-ring, the common case on flat
//! regions) are as accurate as full-rank ones. Rank 1 gives the shortest-arc rotation taking the
//! right singular vector onto the left one, rank 0 the identity.

use glam::{DMat3, DQuat, DVec3};

mod batch;

/// What can go wrong in fitting rotations.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RotationError {
    /// The slices given to [`fit_rotations_from`] differ in length.
    #[error(
        "{covariances} covariances, {guesses} guesses and {outputs} outputs: the lengths must match"
    )]
    LengthMismatch {
        /// Covariances given.
        covariances: usize,
        /// Guesses given.
        guesses: usize,
        /// Room for rotations given.
        outputs: usize,
    },
}

pub use batch::fit_rotations_from;
pub(crate) use batch::{LANES, fit_rotations_warm};

/// The rotation closest to `c` and the value of `tr(Rᵀ c)` (the sum of signed singular values).
pub fn fit_rotation(c: DMat3) -> (DMat3, f64) {
    let Some(scale) = normalising_scale(c) else {
        return (DMat3::IDENTITY, 0.0);
    };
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

/// Most warm-started steps before [`fit_rotation_from`] falls back to the exact fit.
pub const NEWTON_STEPS: usize = 6;

/// A Newton step shorter than this (radians) is taken as the answer; see [`fit_rotation_from`].
const ACCEPT_STEP: f64 = 1.5e-3;

/// [`fit_rotation`] warm-started from `guess` (typically the previous iteration's rotation).
///
/// Newton's method on `f(ω) = tr((exp([ω]×) R)ᵀ c)` over rotation vectors: with `M = c Rᵀ`, the
/// gradient is `g = Σ_k r_k × c_k` (columns of `R` and `c`) and the Hessian is
/// `−(tr(M)·I − sym(M))`, so each step solves a 3×3 system and `R ← exp([ω]×) R`. This is Müller
/// et al.'s rotation extraction (2016) with the full Hessian instead of its scalar `tr(M)`, which
/// makes convergence quadratic (their step contracts only by about ½ on flat one-rings). Steps
/// are limited to one radian; when the Hessian is not positive definite, Müller's step is taken.
/// A step shorter than 1.5e-3 rad inside the basin of the maximum is accepted (its error is of
/// the order of its square, a few 1e-6 rad) as long as it does not lower the trace; a solve's
/// rotations become exact as its iterations converge.
/// A fixed point is checked to be the maximum (not a saddle); without convergence within
/// [`NEWTON_STEPS`] steps, the exact decomposition is used.
pub fn fit_rotation_from(c: DMat3, guess: DMat3) -> (DMat3, f64) {
    if !is_rotation_guess(guess) {
        return fit_rotation(c);
    }
    fit_rotation_warm(c, guess)
}

/// Whether `guess` is a rotation to 1e-6, so that [`fit_rotation_from`] may start from it.
fn is_rotation_guess(guess: DMat3) -> bool {
    let ortho = guess.transpose() * guess - DMat3::IDENTITY;
    ortho.is_finite()
        && ortho.abs().to_cols_array().iter().all(|&e| e <= 1e-6)
        && guess.determinant() >= 0.0
}

/// [`fit_rotation_from`] without checking that `guess` is a rotation (the local step's own
/// previous rotations always are).
pub(crate) fn fit_rotation_warm(c: DMat3, guess: DMat3) -> (DMat3, f64) {
    let Some(scale) = normalising_scale(c) else {
        return (DMat3::IDENTITY, 0.0);
    };
    let cn = c * (1.0 / scale);
    let mut r = guess;
    for _ in 0..NEWTON_STEPS {
        let m = cn * r.transpose();
        // g = Σ_k r_k × c_k, the axial vector of M − Mᵀ
        let g = DVec3::new(
            m.y_axis.z - m.z_axis.y,
            m.z_axis.x - m.x_axis.z,
            m.x_axis.y - m.y_axis.x,
        );
        let tr = m.x_axis.x + m.y_axis.y + m.z_axis.z;
        // H = tr(M)·I − sym(M); positive leading minors mean R is in the basin of the maximum
        // (Sylvester), and H ω = g is solved by its adjugate (one division)
        let h00 = tr - m.x_axis.x;
        let h11 = tr - m.y_axis.y;
        let h22 = tr - m.z_axis.z;
        let h01 = -0.5 * (m.y_axis.x + m.x_axis.y);
        let h02 = -0.5 * (m.z_axis.x + m.x_axis.z);
        let h12 = -0.5 * (m.z_axis.y + m.y_axis.z);
        let a00 = h11 * h22 - h12 * h12;
        let a01 = h02 * h12 - h01 * h22;
        let a02 = h01 * h12 - h02 * h11;
        let a11 = h00 * h22 - h02 * h02;
        let a12 = h01 * h02 - h00 * h12;
        let a22 = h00 * h11 - h01 * h01;
        let det = h00 * a00 + h01 * a01 + h02 * a02;
        // the pivots h00, a22 / h00 and det / a22 all above `tiny`
        let tiny = 1e-9 * tr.abs().max(1e-300);
        let definite = h00 > tiny && a22 > tiny * h00 && det > tiny * a22;
        let mut omega = if definite {
            DVec3::new(
                a00 * g.x + a01 * g.y + a02 * g.z,
                a01 * g.x + a11 * g.y + a12 * g.z,
                a02 * g.x + a12 * g.y + a22 * g.z,
            ) * (1.0 / det)
        } else {
            g / (tr.abs() + 1e-9)
        };
        let angle2 = omega.length_squared();
        if angle2 < 1e-20 {
            // a fixed point: it is the maximum only if tr(S)·I − S is positive semi-definite
            if definite || is_maximum(r.transpose() * cn) {
                return (r, trace_at_b(r, c));
            }
            break;
        }
        if angle2 > 1.0 {
            omega = unit_step(omega, angle2);
        }
        // exp(ω) by the Cayley transform of ω/2: an exact rotation about ω by 2·atan(|ω|/2)
        // (equal to |ω| to third order), with no trigonometry
        // I + k([a]× + [a]×²) with [a]×² = a aᵀ − |a|² I
        let a = omega * 0.5;
        let s = a.length_squared();
        let k = 2.0 / (1.0 + s);
        let (ka, diag) = (a * k, 1.0 - k * s);
        let q = DMat3::from_cols(
            DVec3::new(diag + ka.x * a.x, ka.y * a.x + ka.z, ka.z * a.x - ka.y),
            DVec3::new(ka.x * a.y - ka.z, diag + ka.y * a.y, ka.z * a.y + ka.x),
            DVec3::new(ka.x * a.z + ka.y, ka.y * a.z - ka.x, diag + ka.z * a.z),
        );
        r = q * r;
        if definite && angle2 < ACCEPT_STEP * ACCEPT_STEP {
            // quadratic convergence: the error after this step is about angle²,
            // and the step must not lower the trace (so the local step never raises the energy)
            let trace = trace_at_b(r, cn);
            if trace >= tr {
                return (r, trace * scale);
            }
        }
    }
    fit_rotation(c)
}

/// A Newton step longer than a radian cut to one; out of line, so that the common short step
/// pays no square root.
#[cold]
#[inline(never)]
fn unit_step(omega: DVec3, angle2: f64) -> DVec3 {
    omega / angle2.sqrt()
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

/// The largest absolute entry of `c`, by which the fits normalise it so that their tolerances
/// are relative; `None` when `c` is zero or not finite (the fit is then the identity).
fn normalising_scale(c: DMat3) -> Option<f64> {
    let scale = c
        .x_axis
        .abs()
        .max(c.y_axis.abs())
        .max(c.z_axis.abs())
        .max_element();
    (scale > 0.0 && scale.is_finite()).then_some(scale)
}

/// `tr(Aᵀ B)`, the Frobenius inner product.
#[inline]
pub fn trace_at_b(a: DMat3, b: DMat3) -> f64 {
    a.x_axis.dot(b.x_axis) + a.y_axis.dot(b.y_axis) + a.z_axis.dot(b.z_axis)
}

/// Eigen-decomposition of a symmetric 3×3 matrix by cyclic Jacobi rotations: eigenvectors as the
/// columns of the returned matrix, eigenvalues in decreasing order. Only the six distinct
/// entries are updated; about four sweeps reach round-off.
pub fn symmetric_eigen(a: DMat3) -> (DMat3, DVec3) {
    // d: diagonal, o = (a01, a02, a12)
    let mut d = [a.x_axis.x, a.y_axis.y, a.z_axis.z];
    let mut o = [
        0.5 * (a.y_axis.x + a.x_axis.y),
        0.5 * (a.z_axis.x + a.x_axis.z),
        0.5 * (a.z_axis.y + a.y_axis.z),
    ];
    let mut v = [DVec3::X, DVec3::Y, DVec3::Z]; // columns
    let norm2 =
        d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + 2.0 * (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]);
    if norm2 == 0.0 || !norm2.is_finite() {
        return (DMat3::IDENTITY, DVec3::ZERO);
    }
    // (p, q, r, index of a_pq in o, of a_pr, of a_qr)
    const PAIRS: [(usize, usize, usize, usize, usize, usize); 3] =
        [(0, 1, 2, 0, 1, 2), (0, 2, 1, 1, 0, 2), (1, 2, 0, 2, 0, 1)];
    for _sweep in 0..16 {
        let off = o[0] * o[0] + o[1] * o[1] + o[2] * o[2];
        if off <= 1e-30 * norm2 {
            break;
        }
        for &(p, q, _r, ipq, ipr, iqr) in &PAIRS {
            let apq = o[ipq];
            if apq.abs() <= 1e-300 {
                continue;
            }
            let theta = (d[q] - d[p]) / (2.0 * apq);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            d[p] -= t * apq;
            d[q] += t * apq;
            o[ipq] = 0.0;
            let (apr, aqr) = (o[ipr], o[iqr]);
            o[ipr] = c * apr - s * aqr;
            o[iqr] = s * apr + c * aqr;
            let (vp, vq) = (v[p], v[q]);
            v[p] = vp * c - vq * s;
            v[q] = vp * s + vq * c;
        }
    }
    let mut pairs = [(d[0], v[0]), (d[1], v[1]), (d[2], v[2])];
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    (
        DMat3::from_cols(pairs[0].1, pairs[1].1, pairs[2].1),
        DVec3::new(pairs[0].0, pairs[1].0, pairs[2].0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A seeded uniform generator on [-1, 1) (an LCG: enough for test inputs).
    fn uniform(mut seed: u64) -> impl FnMut() -> f64 {
        move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        }
    }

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
            assert!(r.abs_diff_eq(r0, 1e-10), "{s:?}");
            assert!((tr - s.element_sum()).abs() < 1e-10);
        }
    }

    #[test]
    fn warm_start_agrees_with_the_exact_fit() {
        let seed = 99u64;
        let mut rnd = uniform(seed);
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
            assert!(warm.abs_diff_eq(exact, 1e-6), "{k}");
        }
        // planar (rank-2) covariance, as on a flat one-ring
        let r0 = DMat3::from_rotation_z(0.7);
        let c = r0 * DMat3::from_diagonal(DVec3::new(2.0, 1.0, 0.0));
        let (w, _) = fit_rotation_from(c, DMat3::IDENTITY);
        assert!(w.abs_diff_eq(r0, 1e-9));
    }

    #[test]
    fn saddle_guess_is_not_taken_for_the_maximum() {
        // c = diag(3, 2, 1): R = diag(1, -1, -1) is a fixed point (a saddle) of the iteration
        let c = DMat3::from_diagonal(DVec3::new(3.0, 2.0, 1.0));
        let saddle = DMat3::from_diagonal(DVec3::new(1.0, -1.0, -1.0));
        let (r, tr) = fit_rotation_from(c, saddle);
        assert!(r.abs_diff_eq(DMat3::IDENTITY, 1e-9));
        assert!((tr - 6.0).abs() < 1e-9);
    }

    #[test]
    fn reflection_gives_a_proper_rotation() {
        let c = DMat3::from_diagonal(DVec3::new(3.0, 2.0, -1.0));
        let (r, tr) = fit_rotation(c);
        assert!(is_rotation(r));
        assert!(r.abs_diff_eq(DMat3::IDENTITY, 1e-12));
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
        let seed = 12345u64;
        let mut rnd = uniform(seed);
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
