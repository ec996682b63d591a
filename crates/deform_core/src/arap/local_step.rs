//! The local step: every vertex's rotation fitted to the current positions (a Procrustes fit per
//! vertex, warm-started from the previous rotation; for smooth rotations the neighbours'
//! previous rotations join the fit), and the energy of the positions with those rotations.

use glam::{DMat3, DVec3};
use rayon::prelude::*;

use super::operators::ArapOperators;
use crate::linalg::Parallelism;
use crate::rotation::{fit_rotation_warm, trace_at_b};

/// The local step: fits every vertex's rotation to `x` into `rot` and returns the ARAP energy of
/// `x` with those rotations. `prev` holds the previous rotations (used by smooth rotations).
pub(crate) fn local_step(
    ops: &ArapOperators,
    x: &[DVec3],
    prev: &[DMat3],
    rot: &mut [DMat3],
    par: Parallelism,
) -> f64 {
    let sw = ops.smooth_weight;
    let fit = |i: usize, r: &mut DMat3| -> f64 {
        let mut c = DMat3::ZERO;
        let mut deformed = 0.0;
        for term in ops.cov.of(i) {
            let d = x[term.a as usize] - x[term.b as usize];
            let wd = d * term.w;
            deformed += wd.dot(d);
            c.x_axis += wd * term.e.x;
            c.y_axis += wd * term.e.y;
            c.z_axis += wd * term.e.z;
        }
        let data = c;
        if sw > 0.0 {
            for &(j, w) in ops.smooth.of(i) {
                c += prev[j as usize] * (2.0 * sw * w);
            }
        }
        let (fitted, _) = fit_rotation_warm(c, prev[i]);
        *r = fitted;
        deformed + ops.rest_energy[i] - 2.0 * trace_at_b(fitted, data)
    };
    let data_energy: f64 = if par.is_parallel() {
        rot.par_iter_mut().enumerate().map(|(i, r)| fit(i, r)).sum()
    } else {
        rot.iter_mut().enumerate().map(|(i, r)| fit(i, r)).sum()
    };
    if sw == 0.0 {
        return data_energy;
    }
    let rot: &[DMat3] = rot;
    let smooth = |i: usize| -> f64 {
        ops.smooth
            .of(i)
            .iter()
            .map(|&(j, w)| w * (6.0 - 2.0 * trace_at_b(rot[i], rot[j as usize])))
            .sum::<f64>()
    };
    let smooth_energy: f64 = if par.is_parallel() {
        (0..rot.len()).into_par_iter().map(smooth).sum()
    } else {
        (0..rot.len()).map(smooth).sum()
    };
    data_energy + sw * smooth_energy
}
