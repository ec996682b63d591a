//! Rotation fits four at a time: [`fit_rotation_warm`]'s Newton iteration run on four
//! covariances side by side, in lanes the compiler turns into vector instructions (AVX2 where
//! the processor has it, chosen at run time; SSE2 or NEON otherwise).
//!
//! Each lane takes exactly the scalar fit's steps with the same operations in the same order (no
//! fused multiply-adds), so its rotation is bit for bit the one [`fit_rotation_warm`] returns. A
//! lane the Newton steps do not settle (a saddle, no convergence within [`NEWTON_STEPS`], a zero
//! or non-finite covariance) is handed to the scalar fit, which decides it as it always does.

use glam::{DMat3, DVec3};

use super::{ACCEPT_STEP, NEWTON_STEPS, RotationError, fit_rotation_warm};

/// How many rotations [`fit_rotations_warm`] fits at once.
pub(crate) const LANES: usize = 4;

/// One `f64` per lane, with lane-wise arithmetic.
#[derive(Clone, Copy)]
struct Lanes([f64; LANES]);

/// One flag per lane, all bits set or none (so that selecting by it is a vector blend).
#[derive(Clone, Copy)]
struct Mask([u64; LANES]);

impl Lanes {
    fn splat(x: f64) -> Self {
        Self([x; LANES])
    }

    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> Self {
        Self(self.0.map(f))
    }

    #[inline(always)]
    fn zip(self, o: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        Self(std::array::from_fn(|l| f(self.0[l], o.0[l])))
    }

    #[inline(always)]
    fn gt(self, o: Self) -> Mask {
        Mask(std::array::from_fn(|l| {
            if self.0[l] > o.0[l] { u64::MAX } else { 0 }
        }))
    }

    #[inline(always)]
    fn lt(self, o: Self) -> Mask {
        Mask(std::array::from_fn(|l| {
            if self.0[l] < o.0[l] { u64::MAX } else { 0 }
        }))
    }

    #[inline(always)]
    fn ge(self, o: Self) -> Mask {
        Mask(std::array::from_fn(|l| {
            if self.0[l] >= o.0[l] { u64::MAX } else { 0 }
        }))
    }
}

macro_rules! lane_op {
    ($trait:ident, $method:ident, $op:tt) => {
        impl std::ops::$trait for Lanes {
            type Output = Lanes;
            #[inline(always)]
            fn $method(self, o: Lanes) -> Lanes {
                self.zip(o, |a, b| a $op b)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Mask {
    const NONE: Self = Self([0; LANES]);

    #[inline(always)]
    fn and(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] & o.0[l]))
    }

    #[inline(always)]
    fn or(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] | o.0[l]))
    }

    #[inline(always)]
    fn and_not(self, o: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] & !o.0[l]))
    }

    #[inline(always)]
    fn any(self) -> bool {
        self.0.iter().fold(0, |a, &m| a | m) != 0
    }

    #[inline(always)]
    fn lane(self, l: usize) -> bool {
        self.0[l] != 0
    }

    /// `a` where the flag is set, `b` elsewhere.
    #[inline(always)]
    fn select(self, a: Lanes, b: Lanes) -> Lanes {
        Lanes(std::array::from_fn(|l| {
            f64::from_bits((a.0[l].to_bits() & self.0[l]) | (b.0[l].to_bits() & !self.0[l]))
        }))
    }
}

/// A 3×3 matrix per lane, by columns: `m[column][row]`.
type Mat3s = [[Lanes; 3]; 3];

const ZERO3: Mat3s = [[Lanes([0.0; LANES]); 3]; 3];

/// The rotations [`fit_rotation_warm`] returns for each of `c` from each of `guess` (each guess a
/// rotation), four at a time.
pub(crate) fn fit_rotations_warm(c: &[DMat3; LANES], guess: &[DMat3; LANES]) -> [DMat3; LANES] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the processor has AVX2.
        return unsafe { fit_avx2(c, guess) };
    }
    fit_lanes(c, guess)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fit_avx2(c: &[DMat3; LANES], guess: &[DMat3; LANES]) -> [DMat3; LANES] {
    fit_lanes(c, guess)
}

#[inline(always)]
fn fit_lanes(c: &[DMat3; LANES], guess: &[DMat3; LANES]) -> [DMat3; LANES] {
    // the covariances by lanes, normalised by their largest entry (as `normalising_scale`); a
    // lane that is zero or not finite goes to the scalar fit
    let mut cn = ZERO3;
    let mut r = ZERO3;
    for l in 0..LANES {
        let (cl, gl) = (c[l].to_cols_array_2d(), guess[l].to_cols_array_2d());
        for col in 0..3 {
            for row in 0..3 {
                cn[col][row].0[l] = cl[col][row];
                r[col][row].0[l] = gl[col][row];
            }
        }
    }
    let mut scale = Lanes::splat(0.0);
    let mut sum = Lanes::splat(0.0);
    for v in cn.as_flattened() {
        scale = scale.zip(*v, |s, x| s.max(x.abs()));
        // not finite if any entry is not
        sum = sum + *v * Lanes::splat(0.0);
    }
    let usable = scale
        .gt(Lanes::splat(0.0))
        .and(scale.lt(Lanes::splat(f64::INFINITY)))
        .and(
            sum.ge(Lanes::splat(0.0))
                .and(sum.lt(Lanes::splat(f64::MIN_POSITIVE))),
        );
    let inv = Lanes::splat(1.0) / scale;
    for v in cn.as_flattened_mut() {
        *v = *v * inv;
    }
    // lanes still iterating, and lanes handed to the scalar fit
    let mut active = usable;
    let mut scalar = Mask([u64::MAX; LANES]).and_not(usable);
    for _ in 0..NEWTON_STEPS {
        if !active.any() {
            break;
        }
        let step = newton_step(&cn, &r);
        // a fixed point that is not definite is checked by the scalar fit
        let fixed = active.and(step.fixed_point);
        scalar = scalar.or(fixed.and_not(step.definite));
        let moved = active.and_not(step.fixed_point);
        for (col, new) in r.iter_mut().zip(&step.rotated) {
            for (v, nv) in col.iter_mut().zip(new) {
                *v = moved.select(*nv, *v);
            }
        }
        active = moved.and_not(step.accepted);
    }
    let scalar = scalar.or(active);
    std::array::from_fn(|l| {
        if scalar.lane(l) {
            fit_rotation_warm(c[l], guess[l]).0
        } else {
            let col = |k: usize| DVec3::new(r[k][0].0[l], r[k][1].0[l], r[k][2].0[l]);
            DMat3::from_cols(col(0), col(1), col(2))
        }
    })
}

/// One Newton step of [`fit_rotation_warm`] in every lane.
struct Step {
    /// The step is (numerically) zero: `r` is a fixed point.
    fixed_point: Mask,
    /// The Hessian was positive definite.
    definite: Mask,
    /// `r` after the step.
    rotated: Mat3s,
    /// The step was short and did not lower the trace: `rotated` is the answer.
    accepted: Mask,
}

/// The step of [`fit_rotation_warm`]'s loop, with its operations in the same order.
#[inline(always)]
fn newton_step(cn: &Mat3s, r: &Mat3s) -> Step {
    // m = cn rᵀ: column j of m is cn times row j of r
    let mut m = ZERO3;
    for (j, mj) in m.iter_mut().enumerate() {
        for (row, v) in mj.iter_mut().enumerate() {
            *v = cn[0][row] * r[0][j] + cn[1][row] * r[1][j] + cn[2][row] * r[2][j];
        }
    }
    let g = [m[1][2] - m[2][1], m[2][0] - m[0][2], m[0][1] - m[1][0]];
    let tr = m[0][0] + m[1][1] + m[2][2];
    let h00 = tr - m[0][0];
    let h11 = tr - m[1][1];
    let h22 = tr - m[2][2];
    let half = Lanes::splat(-0.5);
    let h01 = half * (m[1][0] + m[0][1]);
    let h02 = half * (m[2][0] + m[0][2]);
    let h12 = half * (m[2][1] + m[1][2]);
    let a00 = h11 * h22 - h12 * h12;
    let a01 = h02 * h12 - h01 * h22;
    let a02 = h01 * h12 - h02 * h11;
    let a11 = h00 * h22 - h02 * h02;
    let a12 = h01 * h02 - h00 * h12;
    let a22 = h00 * h11 - h01 * h01;
    let det = h00 * a00 + h01 * a01 + h02 * a02;
    let tiny = Lanes::splat(1e-9) * tr.map(|t| t.abs().max(1e-300));
    let definite = h00.gt(tiny).and(a22.gt(tiny * h00)).and(det.gt(tiny * a22));
    let inv_det = Lanes::splat(1.0) / det;
    let nd = tr.map(|t| t.abs() + 1e-9);
    let mut omega = [
        definite.select((a00 * g[0] + a01 * g[1] + a02 * g[2]) * inv_det, g[0] / nd),
        definite.select((a01 * g[0] + a11 * g[1] + a12 * g[2]) * inv_det, g[1] / nd),
        definite.select((a02 * g[0] + a12 * g[1] + a22 * g[2]) * inv_det, g[2] / nd),
    ];
    let angle2 = omega[0] * omega[0] + omega[1] * omega[1] + omega[2] * omega[2];
    let fixed_point = angle2.lt(Lanes::splat(1e-20));
    let long = angle2.gt(Lanes::splat(1.0));
    if long.any() {
        // cut to one radian, as `unit_step` does
        let len = angle2.map(f64::sqrt);
        for w in &mut omega {
            *w = long.select(*w / len, *w);
        }
    }
    let accepted = definite.and(angle2.lt(Lanes::splat(ACCEPT_STEP * ACCEPT_STEP)));
    // the Cayley transform of ω/2
    let a = omega.map(|w| w * Lanes::splat(0.5));
    let s = a[0] * a[0] + a[1] * a[1] + a[2] * a[2];
    let k = Lanes::splat(2.0) / (Lanes::splat(1.0) + s);
    let ka = a.map(|a| a * k);
    let diag = Lanes::splat(1.0) - k * s;
    let q = [
        [
            diag + ka[0] * a[0],
            ka[1] * a[0] + ka[2],
            ka[2] * a[0] - ka[1],
        ],
        [
            ka[0] * a[1] - ka[2],
            diag + ka[1] * a[1],
            ka[2] * a[1] + ka[0],
        ],
        [
            ka[0] * a[2] + ka[1],
            ka[1] * a[2] - ka[0],
            diag + ka[2] * a[2],
        ],
    ];
    // rotated = q r: column j is q times column j of r
    let mut rotated = ZERO3;
    for (j, rj) in rotated.iter_mut().enumerate() {
        for (row, v) in rj.iter_mut().enumerate() {
            *v = q[0][row] * r[j][0] + q[1][row] * r[j][1] + q[2][row] * r[j][2];
        }
    }
    let accepted = if accepted.any() {
        // tr(rotatedᵀ cn) must not be below tr(M)
        let dot = |j: usize| {
            rotated[j][0] * cn[j][0] + rotated[j][1] * cn[j][1] + rotated[j][2] * cn[j][2]
        };
        accepted.and((dot(0) + dot(1) + dot(2)).ge(tr))
    } else {
        Mask::NONE
    };
    Step {
        fixed_point,
        definite,
        rotated,
        accepted,
    }
}

/// [`fit_rotation_from`](super::fit_rotation_from) for every covariance of `c` from the guess
/// beside it, into `out`: the same rotations bit for bit, fitted four at a time (about twice as
/// fast as one at a time on a processor with AVX2). All three slices must have the same length;
/// otherwise nothing is written and the lengths are returned in the error.
pub fn fit_rotations_from(
    c: &[DMat3],
    guess: &[DMat3],
    out: &mut [DMat3],
) -> Result<(), RotationError> {
    if c.len() != guess.len() || c.len() != out.len() {
        return Err(RotationError::LengthMismatch {
            covariances: c.len(),
            guesses: guess.len(),
            outputs: out.len(),
        });
    }
    for ((c, guess), out) in c
        .chunks(LANES)
        .zip(guess.chunks(LANES))
        .zip(out.chunks_mut(LANES))
    {
        // a guess that is not a rotation starts from the exact fit, as in `fit_rotation_from`
        let mut lanes_c = [c[0]; LANES];
        let mut lanes_g = [DMat3::IDENTITY; LANES];
        let mut exact = [false; LANES];
        for l in 0..c.len() {
            lanes_c[l] = c[l];
            if super::is_rotation_guess(guess[l]) {
                lanes_g[l] = guess[l];
            } else {
                exact[l] = true;
            }
        }
        let fitted = fit_rotations_warm(&lanes_c, &lanes_g);
        for l in 0..c.len() {
            out[l] = if exact[l] {
                super::fit_rotation(c[l]).0
            } else {
                fitted[l]
            };
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::{fit_rotation, fit_rotation_from};
    use glam::DQuat;

    /// Covariances of every kind the local step meets, and guesses near and far from their fits.
    fn cases() -> (Vec<DMat3>, Vec<DMat3>) {
        let mut seed = 7u64;
        let mut rnd = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let (mut cs, mut guesses) = (Vec::new(), Vec::new());
        for k in 0..4001 {
            let m = DMat3::from_cols_array(&std::array::from_fn(|_| rnd()));
            let c = match k % 7 {
                // planar, rank one, zero, not finite, a reflection
                0 => DMat3::from_cols(m.x_axis, m.y_axis, DVec3::ZERO),
                1 => DMat3::from_cols(m.x_axis, m.x_axis * 0.5, m.x_axis * -2.0),
                2 if k % 5 == 0 => DMat3::ZERO,
                3 if k % 5 == 0 => DMat3::from_cols(m.x_axis, DVec3::NAN, m.z_axis),
                4 => DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0)) * m,
                _ => m * 1e3,
            };
            let exact = fit_rotation(c).0;
            let guess = match k % 3 {
                0 => exact * DMat3::from_rotation_y(1e-3 * rnd()),
                // far, and at a saddle (turned half a turn)
                1 => DMat3::from_quat(DQuat::from_euler(
                    glam::EulerRot::XYZ,
                    3.0 * rnd(),
                    3.0 * rnd(),
                    3.0 * rnd(),
                )),
                _ => exact * DMat3::from_rotation_x(std::f64::consts::PI),
            };
            cs.push(c);
            guesses.push(guess);
        }
        (cs, guesses)
    }

    #[test]
    fn four_at_a_time_is_the_scalar_fit_bit_for_bit() {
        let (cs, guesses) = cases();
        for (c, g) in cs.chunks_exact(LANES).zip(guesses.chunks_exact(LANES)) {
            let c: [DMat3; LANES] = c.try_into().unwrap();
            let g: [DMat3; LANES] = g.try_into().unwrap();
            let fitted = fit_rotations_warm(&c, &g);
            for l in 0..LANES {
                let scalar = fit_rotation_warm(c[l], g[l]).0;
                assert_eq!(
                    fitted[l].to_cols_array().map(f64::to_bits),
                    scalar.to_cols_array().map(f64::to_bits),
                    "covariance {:?} from {:?}",
                    c[l],
                    g[l]
                );
            }
        }
        // the portable lanes, where the run-time choice took AVX2
        for (c, g) in cs
            .chunks_exact(LANES)
            .zip(guesses.chunks_exact(LANES))
            .take(200)
        {
            let c: [DMat3; LANES] = c.try_into().unwrap();
            let g: [DMat3; LANES] = g.try_into().unwrap();
            assert_eq!(
                fit_lanes(&c, &g).map(|r| r.to_cols_array().map(f64::to_bits)),
                fit_rotations_warm(&c, &g).map(|r| r.to_cols_array().map(f64::to_bits))
            );
        }
    }

    #[test]
    fn slices_of_any_length_match_fit_rotation_from() {
        let (cs, mut guesses) = cases();
        // guesses that are not rotations start from the exact fit
        guesses[5] = DMat3::ZERO;
        guesses[6] = DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0));
        let mut out = vec![DMat3::ZERO; cs.len()];
        assert_eq!(
            fit_rotations_from(&cs, &guesses, &mut out[1..]),
            Err(RotationError::LengthMismatch {
                covariances: cs.len(),
                guesses: cs.len(),
                outputs: cs.len() - 1
            })
        );
        assert!(out.iter().all(|r| *r == DMat3::ZERO), "nothing written");
        fit_rotations_from(&cs, &guesses, &mut out).unwrap();
        for ((c, g), r) in cs.iter().zip(&guesses).zip(&out) {
            assert_eq!(
                r.to_cols_array().map(f64::to_bits),
                fit_rotation_from(*c, *g)
                    .0
                    .to_cols_array()
                    .map(f64::to_bits)
            );
        }
    }
}
