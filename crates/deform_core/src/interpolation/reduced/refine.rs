//! Step 5 of a reduced blend: the refinement, Levenberg–Marquardt on the coefficients against
//! the blended lengths and angles of the sampled elements (their terms in `elements`), pulled
//! towards the interpolated coefficients.

use glam::DVec3;

use super::elements::{edge_length, hinge_angle};
use super::{ReducedInterpolator, ReducedParams, ReducedWorkspace};
use crate::interpolation::dihedral::hinges::wrap_pi;
use crate::linalg::{cholesky_in_place, cholesky_solve_in_place};

/// `values[item · K ..]` blended with `weights`, the remainder going to the reference.
pub(super) fn blended(
    values: &[f64],
    item: usize,
    k: usize,
    reference: usize,
    weights: &[f64],
) -> f64 {
    let v = &values[item * k..(item + 1) * k];
    let r = v[reference];
    r + weights.iter().zip(v).map(|(w, x)| w * (x - r)).sum::<f64>()
}

impl ReducedInterpolator {
    /// Step 5: the targets at `weights`, the start, and Levenberg–Marquardt on the coefficients
    /// in `ws.q` (`prior`: the pull towards the interpolated coefficients). Returns the
    /// iterations, whether they converged, and the energy at the start and at the end.
    pub(super) fn refine(
        &self,
        weights: &[f64],
        params: &ReducedParams,
        prior: f64,
        ws: &mut ReducedWorkspace,
    ) -> (usize, bool, f64, f64) {
        let r = self.modes;
        let (k, reference) = (self.pose_count, self.reference);
        for (e, l) in ws.lengths.iter_mut().enumerate() {
            let rest = self.edge_values[e * k + reference];
            *l = blended(&self.edge_values, e, k, reference, weights).max(1e-6 * rest);
        }
        for (h, a) in ws.angles.iter_mut().enumerate() {
            *a = blended(&self.hinge_values, h, k, reference, weights);
        }

        // the start: the snapshots' coefficients at these weights, or the last blend's
        let mut guess = std::mem::take(&mut ws.guess);
        self.interpolated(weights, &mut guess);
        let from_guess = self.energy(&guess, ws);
        let mut energy = if ws.started {
            let q = std::mem::take(&mut ws.q);
            let from_last = self.energy(&q, ws) + pull(prior, &q, &guess);
            ws.q = q;
            from_last
        } else {
            f64::INFINITY
        };
        if from_guess <= energy {
            ws.q.copy_from_slice(&guess);
            energy = from_guess;
        }
        ws.guess = guess;
        ws.started = true;
        let initial_energy = energy;

        // Levenberg–Marquardt on the coefficients
        let mut damping = 1e-4;
        let mut iterations = 0;
        // an energy this small is a selected pose, to round-off
        let mut converged = energy <= 1e-24;
        while !converged && iterations < params.refinement_iterations {
            iterations += 1;
            self.linearize(prior, ws);
            let mut improved = None;
            for _ in 0..12 {
                let trace: f64 = (0..r).map(|i| ws.normal[i * r + i]).sum();
                for i in 0..r {
                    for j in 0..r {
                        ws.factor[i * r + j] = ws.normal[i * r + j];
                    }
                    ws.factor[i * r + i] += damping * ws.normal[i * r + i] + 1e-12 * trace;
                    ws.step[i] = -ws.gradient[i];
                }
                if cholesky_in_place(&mut ws.factor, r).is_err() {
                    damping *= 10.0;
                    continue;
                }
                cholesky_solve_in_place(&ws.factor, r, ws.step.as_chunks_mut::<1>().0);
                for ((t, q), d) in ws.trial.iter_mut().zip(&ws.q).zip(&ws.step) {
                    *t = q + d;
                }
                let trial = std::mem::take(&mut ws.trial);
                let e = self.energy(&trial, ws) + pull(prior, &trial, &ws.guess);
                ws.trial = trial;
                if e < energy {
                    improved = Some(e);
                    damping = (damping / 3.0).max(1e-9);
                    break;
                }
                damping *= 8.0;
            }
            let Some(e) = improved else {
                // no step lowers the energy: a minimum, to round-off
                converged = true;
                break;
            };
            std::mem::swap(&mut ws.q, &mut ws.trial);
            converged = energy - e <= params.tolerance * e || e <= 1e-24;
            energy = e;
        }

        (iterations, converged, initial_energy, energy)
    }

    /// The sampled vertices' positions for coefficients `q`, into `ws.x`.
    pub(super) fn place(&self, q: &[f64], ws: &mut ReducedWorkspace) {
        self.place_first(ws.x.len(), q, ws);
    }

    /// The first `count` sampled vertices' positions for coefficients `q`, into `ws.x`.
    pub(super) fn place_first(&self, count: usize, q: &[f64], ws: &mut ReducedWorkspace) {
        let r = self.modes;
        for (i, x) in ws.x.iter_mut().enumerate().take(count) {
            let rows = &self.sampled_basis[3 * i * r..3 * (i + 1) * r];
            let d = |c: usize| -> f64 {
                rows[c * r..(c + 1) * r]
                    .iter()
                    .zip(q)
                    .map(|(b, q)| b * q)
                    .sum()
            };
            *x = self.sampled_mean[i] + DVec3::new(d(0), d(1), d(2));
        }
    }

    /// The sampled energy at coefficients `q` (the targets in `ws`).
    fn energy(&self, q: &[f64], ws: &mut ReducedWorkspace) -> f64 {
        self.place(q, ws);
        let x = &ws.x;
        let mut sum = 0.0;
        for (t, &target) in self.edges.iter().zip(&ws.lengths) {
            let [a, b] = t.ends.map(|v| x[v as usize]);
            let res = t.scale * (a.distance(b) - target);
            sum += res * res;
        }
        for (t, &target) in self.hinges.iter().zip(&ws.angles) {
            let (angle, _) = hinge_angle(t.vertices.map(|v| x[v as usize]), t.signs);
            let res = t.scale * wrap_pi(angle - target);
            sum += res * res;
        }
        sum
    }

    /// `JᵀJ` and `Jᵀ r` of the sampled residuals at `ws.q`, and of the pull `prior` towards the
    /// interpolated coefficients, into `ws.normal` and `ws.gradient`.
    fn linearize(&self, prior: f64, ws: &mut ReducedWorkspace) {
        let r = self.modes;
        let q = std::mem::take(&mut ws.q);
        self.place(&q, ws);
        ws.q = q;
        ws.normal.fill(0.0);
        ws.gradient.fill(0.0);
        let basis = &self.sampled_basis;
        // one residual with its gradient on some sampled vertices: its Jacobian row, then the
        // row's outer product (upper triangle) and its share of the gradient
        let add = |res: f64, scale: f64, grads: &[(u32, DVec3)], ws: &mut ReducedWorkspace| {
            ws.row.fill(0.0);
            for &(v, g) in grads {
                let rows = &basis[3 * v as usize * r..3 * (v as usize + 1) * r];
                for c in 0..3 {
                    let gc = g[c] * scale;
                    for (o, b) in ws.row.iter_mut().zip(&rows[c * r..(c + 1) * r]) {
                        *o += gc * b;
                    }
                }
            }
            for i in 0..r {
                let ri = ws.row[i];
                ws.gradient[i] += ri * res;
                let line = &mut ws.normal[i * r..(i + 1) * r];
                for (n, rj) in line[i..].iter_mut().zip(&ws.row[i..]) {
                    *n += ri * rj;
                }
            }
        };
        for (e, t) in self.edges.iter().enumerate() {
            let [a, b] = t.ends;
            let (l, [ga, gb]) = edge_length(ws.x[a as usize], ws.x[b as usize]);
            let res = t.scale * (l - ws.lengths[e]);
            add(res, t.scale, &[(a, ga), (b, gb)], ws);
        }
        for (h, t) in self.hinges.iter().enumerate() {
            let (angle, g) = hinge_angle(t.vertices.map(|v| ws.x[v as usize]), t.signs);
            let res = t.scale * wrap_pi(angle - ws.angles[h]);
            let [p, qv, a, b] = t.vertices;
            add(
                res,
                t.scale,
                &[(p, g[0]), (qv, g[1]), (a, g[2]), (b, g[3])],
                ws,
            );
        }
        for i in 0..r {
            ws.normal[i * r + i] += prior;
            ws.gradient[i] += prior * (ws.q[i] - ws.guess[i]);
        }
        // the lower triangle
        for i in 0..r {
            for j in 0..i {
                ws.normal[i * r + j] = ws.normal[j * r + i];
            }
        }
    }
}

/// The pull `prior · ‖q − guess‖²` towards the interpolated coefficients.
fn pull(prior: f64, q: &[f64], guess: &[f64]) -> f64 {
    prior
        * q.iter()
            .zip(guess)
            .map(|(a, b)| (a - b) * (a - b))
            .sum::<f64>()
}
