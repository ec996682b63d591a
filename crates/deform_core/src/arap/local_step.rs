//! The local step: every vertex's rotation fitted to the current positions (a Procrustes fit per
//! vertex, warm-started from the previous rotation; for smooth rotations the neighbours'
//! previous rotations join the fit), and the energy of the positions with those rotations.
//! Vertices are fitted in chunks of [`LANES`], four fits side by side; a frame that starts from
//! the last one's result refits only the chunks its moved handles reach (`refit_chunks`, with
//! their energy before the move from `chunks_energy`).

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
    let fit = |first: usize, out: &mut [DMat3]| {
        fit_chunk(ops, x, prev, &prev[first..first + out.len()], first, out)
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

/// Vertex `i`'s covariance at `x` (`Σ w d eᵀ` over its terms: `d` deformed, `e` rest) and
/// `Σ w ‖d‖²`.
#[inline(always)]
fn covariance(ops: &ArapOperators, x: &[DVec3], i: usize) -> (DMat3, f64) {
    let mut cov = DMat3::ZERO;
    let mut deformed = 0.0;
    for term in ops.cov.of(i) {
        let d = x[term.a as usize] - x[term.b as usize];
        let wd = d * term.w;
        deformed += wd.dot(d);
        cov.x_axis += wd * term.e.x;
        cov.y_axis += wd * term.e.y;
        cov.z_axis += wd * term.e.z;
    }
    (cov, deformed)
}

/// The rotations of the vertices `first..first + out.len()` (at most [`LANES`]) fitted together
/// to `x`, each from its `guess`, into `out`; returns their energy. Smooth rotations' coupling
/// reads the neighbours' rotations in `prev`.
#[inline(always)]
fn fit_chunk(
    ops: &ArapOperators,
    x: &[DVec3],
    prev: &[DMat3],
    guess: &[DMat3],
    first: usize,
    out: &mut [DMat3],
) -> f64 {
    let sw = ops.smooth_weight;
    let mut c = [DMat3::ZERO; LANES];
    let mut data = [DMat3::ZERO; LANES];
    let mut deformed = [0.0; LANES];
    let mut guesses = [guess[0]; LANES];
    for l in 0..out.len() {
        let i = first + l;
        let (mut cov, d) = covariance(ops, x, i);
        data[l] = cov;
        deformed[l] = d;
        if sw > 0.0 {
            for &(j, w) in ops.smooth.of(i) {
                cov += prev[j as usize] * (2.0 * sw * w);
            }
        }
        c[l] = cov;
        guesses[l] = guess[l];
    }
    // lanes past the last vertex repeat the first one's fit
    for l in out.len()..LANES {
        c[l] = c[0];
    }
    let fitted = fit_rotations_warm(&c, &guesses);
    let mut energy = 0.0;
    for (l, r) in out.iter_mut().enumerate() {
        *r = fitted[l];
        energy += deformed[l] + ops.rest_energy[first + l] - 2.0 * trace_at_b(*r, data[l]);
    }
    energy
}

/// The energy of the chunks of [`LANES`] vertices listed in `chunks` (chunk `k`: the vertices
/// from `LANES k`) at `x`, with the rotations in `rot` as they are.
pub(crate) fn chunks_energy(
    ops: &ArapOperators,
    x: &[DVec3],
    rot: &[DMat3],
    chunks: &[u32],
) -> f64 {
    let mut energy = 0.0;
    for &k in chunks {
        let first = k as usize * LANES;
        for i in first..(first + LANES).min(x.len()) {
            let (data, deformed) = covariance(ops, x, i);
            energy += deformed + ops.rest_energy[i] - 2.0 * trace_at_b(rot[i], data);
        }
    }
    energy
}

/// The rotations of the chunks listed in `chunks` (as in [`chunks_energy`]) refitted in place to
/// `x`, each from its old one; returns their energy with the new ones. Spokes and
/// spokes-and-rims only: smooth rotations couple every fit to the neighbours' old rotations.
pub(crate) fn refit_chunks(
    ops: &ArapOperators,
    x: &[DVec3],
    rot: &mut [DMat3],
    chunks: &[u32],
) -> f64 {
    debug_assert_eq!(
        ops.smooth_weight, 0.0,
        "smooth rotations refit every vertex"
    );
    let mut energy = 0.0;
    for &k in chunks {
        let first = k as usize * LANES;
        let out = &mut rot[first..(first + LANES).min(x.len())];
        let guess: [DMat3; LANES] = std::array::from_fn(|l| out[l.min(out.len() - 1)]);
        energy += fit_chunk(ops, x, &[], &guess, first, out);
    }
    energy
}
