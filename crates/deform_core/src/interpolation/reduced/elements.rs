//! Step 4's terms: an edge's length and a hinge's angle at given positions, each with its
//! gradient with respect to its vertices (what a Gauss–Newton row needs).

use std::f64::consts::TAU;

use glam::DVec3;

/// An edge's length and its gradient with respect to its two ends.
#[inline]
pub(super) fn edge_length(a: DVec3, b: DVec3) -> (f64, [DVec3; 2]) {
    let d = a - b;
    let l = d.length();
    let u = if l > 0.0 { d / l } else { DVec3::ZERO };
    (l, [u, -u])
}

/// A hinge's angle as the dihedral method measures it (the rotation about the edge `p → q` from
/// the half-plane of the first triangle to that of the second, in `[0, 2π)`, π when flat) and its
/// gradient with respect to `[p, q, a, b]`: `a` the first triangle's third corner, `b` the
/// second's. `signs[s]` is +1 when `p → q` follows triangle `s`'s winding. A hinge whose
/// triangles have collapsed onto the edge has a zero gradient.
#[inline]
pub(super) fn hinge_angle(x: [DVec3; 4], signs: [f64; 2]) -> (f64, [DVec3; 4]) {
    let [p, q, a, b] = x;
    let e = q - p;
    let e2 = e.length_squared();
    if e2 == 0.0 {
        return (std::f64::consts::PI, [DVec3::ZERO; 4]);
    }
    let d = e / e2.sqrt();
    // each triangle's unit normal (by its winding) and its height over the edge
    let side = |c: DVec3, sign: f64| {
        // (q − p) × (c − p) points along the normal when p → q follows the winding
        let m = e.cross(c - p) * sign;
        let twice_area = m.length();
        (
            m / twice_area.max(f64::MIN_POSITIVE),
            twice_area / e2.sqrt(),
        )
    };
    let (ni, hi) = side(a, signs[0]);
    let (nj, hj) = side(b, signs[1]);
    // u_s = s_s n_s × d points from the edge into triangle s
    let ui = ni.cross(d) * signs[0];
    let uj = nj.cross(d) * signs[1];
    let angle = ui.cross(uj).dot(d).atan2(ui.dot(uj)).rem_euclid(TAU);
    if hi <= 0.0 || hj <= 0.0 || !hi.is_finite() || !hj.is_finite() {
        return (angle, [DVec3::ZERO; 4]);
    }
    // moving a along d × u_i = s_i n_i turns u_i forwards (the angle down) by 1/h_a per unit;
    // moving b along d × u_j turns u_j forwards (the angle up)
    let ga = -ni * (signs[0] / hi);
    let gb = nj * (signs[1] / hj);
    // the edge's ends share the rest by where a and b project onto the edge (so that a
    // translation, and a rotation, of the whole hinge leaves the angle unchanged)
    let fa = (a - p).dot(e) / e2;
    let fb = (b - p).dot(e) / e2;
    let gp = -ga * (1.0 - fa) - gb * (1.0 - fb);
    let gq = -ga * fa - gb * fb;
    (angle, [gp, gq, ga, gb])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::interpolation::dihedral::hinges::wrap_pi;

    /// The analytic gradients agree with central differences, for hinges folded either way and
    /// either winding.
    #[test]
    fn gradients_match_finite_differences() {
        let hinges = [
            (
                [
                    DVec3::new(0.0, 0.0, 0.0),
                    DVec3::new(1.0, 0.1, 0.0),
                    DVec3::new(0.3, 0.9, 0.2),
                    DVec3::new(0.6, -0.8, 0.5),
                ],
                [1.0, -1.0],
            ),
            (
                [
                    DVec3::new(0.2, 0.0, 0.1),
                    DVec3::new(0.1, 1.2, -0.3),
                    DVec3::new(-0.7, 0.4, 0.6),
                    DVec3::new(0.9, 0.5, 0.8),
                ],
                [-1.0, 1.0],
            ),
        ];
        let h = 1e-6;
        for (x, signs) in hinges {
            let (_, g) = hinge_angle(x, signs);
            for v in 0..4 {
                for c in 0..3 {
                    let mut plus = x;
                    let mut minus = x;
                    plus[v][c] += h;
                    minus[v][c] -= h;
                    let fd = wrap_pi(hinge_angle(plus, signs).0 - hinge_angle(minus, signs).0)
                        / (2.0 * h);
                    assert!(
                        (fd - g[v][c]).abs() < 1e-6,
                        "vertex {v}, axis {c}: {fd} vs {}",
                        g[v][c]
                    );
                }
            }
            let (l, gl) = edge_length(x[0], x[1]);
            let mut moved = x[0];
            moved.x += h;
            assert!(((edge_length(moved, x[1]).0 - l) / h - gl[0].x).abs() < 1e-5);
        }
    }

    /// A flat hinge measures π, folded up less than π and down more, whichever corner order.
    #[test]
    fn angle_convention() {
        let p = DVec3::ZERO;
        let q = DVec3::X;
        let a = DVec3::new(0.5, 1.0, 0.0);
        // triangle i = (p, q, a) follows p → q; triangle j = (q, p, b) runs against it
        let flat = hinge_angle([p, q, a, DVec3::new(0.5, -1.0, 0.0)], [1.0, -1.0]).0;
        assert!((flat - std::f64::consts::PI).abs() < 1e-12);
        let up = hinge_angle([p, q, a, DVec3::new(0.5, -1.0, 1.0)], [1.0, -1.0]).0;
        let down = hinge_angle([p, q, a, DVec3::new(0.5, -1.0, -1.0)], [1.0, -1.0]).0;
        assert!((up - down).abs() > 1.0, "{up} {down}");
        assert!((up + down - TAU).abs() < 1e-12, "{up} {down}");
    }
}
