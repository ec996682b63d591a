//! The local step: every vertex's rotation fitted to the current positions (a Procrustes fit per
//! vertex, warm-started from the previous rotation; for smooth rotations the neighbours'
//! previous rotations join the fit), and the energy of the positions with those rotations.

use glam::{DMat3, DVec3};
use rayon::prelude::*;

use super::operators::ArapOperators;
use crate::linalg::Parallelism;
use crate::rotation::{LANES, fit_rotations_warm, trace_at_b};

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
    // the covariances of up to LANES vertices from `first`, fitted together; returns their energy
    let fit = |first: usize, out: &mut [DMat3]| -> f64 {
        let mut c = [DMat3::ZERO; LANES];
        let mut data = [DMat3::ZERO; LANES];
        let mut deformed = [0.0; LANES];
        let mut guess = [prev[first]; LANES];
        for l in 0..out.len() {
            let i = first + l;
            let mut cov = DMat3::ZERO;
            for term in ops.cov.of(i) {
                let d = x[term.a as usize] - x[term.b as usize];
                let wd = d * term.w;
                deformed[l] += wd.dot(d);
                cov.x_axis += wd * term.e.x;
                cov.y_axis += wd * term.e.y;
                cov.z_axis += wd * term.e.z;
            }
            data[l] = cov;
            if sw > 0.0 {
                for &(j, w) in ops.smooth.of(i) {
                    cov += prev[j as usize] * (2.0 * sw * w);
                }
            }
            c[l] = cov;
            guess[l] = prev[i];
        }
        // lanes past the last vertex repeat the first one's fit
        for l in out.len()..LANES {
            c[l] = c[0];
        }
        let fitted = fit_rotations_warm(&c, &guess);
        let mut energy = 0.0;
        for (l, r) in out.iter_mut().enumerate() {
            *r = fitted[l];
            energy += deformed[l] + ops.rest_energy[first + l] - 2.0 * trace_at_b(*r, data[l]);
        }
        energy
    };
    let data_energy: f64 = if par.is_parallel() {
        rot.par_chunks_mut(LANES)
            .enumerate()
            .map(|(k, out)| fit(k * LANES, out))
            .sum()
    } else {
        rot.chunks_mut(LANES)
            .enumerate()
            .map(|(k, out)| fit(k * LANES, out))
            .sum()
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
