//! Step 3 of a blend: the frames, from the connection Laplacian of the blended transitions,
//! solved by conjugate gradients in the gauge of the previous frames, preconditioned by the
//! scalar hinge-graph Laplacian factorized once, and restarted in a fresh gauge when far from the
//! answer (step 4, the closest rotations, is part of the same pass).

use std::time::{Duration, Instant};

use glam::DMat3;

use super::{DihedralModel, DihedralParams, DihedralReport, DihedralWorkspace, frame_matrix};
use crate::linalg::{LinalgError, Parallelism};
use crate::rotation::fit_rotation_from;

/// Conjugate-gradient iterations after which the frame solve, not converged, restarts with its
/// preconditioner in the gauge of its current frames (then after twice as many, and so on).
pub(super) const REGAUGE_AFTER: usize = 20;

pub(super) fn dot(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| x[0] * y[0] + x[1] * y[1] + x[2] * y[2])
        .sum()
}

pub(super) fn axpy(alpha: f64, x: &[[f64; 3]], y: &mut [[f64; 3]]) {
    for (y, x) in y.iter_mut().zip(x) {
        for c in 0..3 {
            y[c] += alpha * x[c];
        }
    }
}

/// Where a frame solve that stopped short stands, besides the workspace's frames, residual,
/// direction and gauge: enough to go on as if it had not stopped.
#[derive(Debug, Clone, Copy)]
pub(super) struct Unfinished {
    /// The residual's squared norm and its product with the preconditioned residual.
    rr: f64,
    rz: f64,
    /// Iterations since the solve started, where the current cycle ends and the next one's
    /// length.
    total: usize,
    cycle_end: usize,
    cycle: usize,
}

impl DihedralModel {
    /// Conjugate gradients on the frame system from `ws.frames`, preconditioned in the gauge
    /// `ws.gauge`, or going on from `resume`. A solve that stops short of the tolerance (out of
    /// time or of iterations, not broken down) leaves its state in `ws.unfinished`.
    pub(super) fn solve_frames(
        &self,
        params: &DihedralParams,
        ws: &mut DihedralWorkspace,
        resume: Option<Unfinished>,
    ) -> Result<DihedralReport, LinalgError> {
        let f_count = self.triangles.len();
        let threshold = params.tolerance * params.tolerance * f_count as f64;
        for (&r, v) in self.frame_held.iter().zip(&self.frame_held_values) {
            ws.frames[r as usize] = *v;
        }
        // iterations of this blend, and of the whole solve (for its restarts)
        let mut iterations = 0;
        let mut state = resume.unwrap_or(Unfinished {
            rr: f64::INFINITY,
            rz: 0.0,
            total: 0,
            cycle_end: 0,
            cycle: REGAUGE_AFTER,
        });
        let start = Instant::now();
        let mut last = Duration::ZERO;
        let mut stopped_short = false;
        let mut restart = resume.is_none();
        loop {
            if restart {
                // r = −M x on the free rows
                self.frame_product(&ws.frames, &ws.transitions, &mut ws.residual);
                for r in ws.residual.iter_mut() {
                    *r = r.map(|v| -v);
                }
                self.clear_held(&mut ws.residual);
                state.rr = dot(&ws.residual, &ws.residual);
                if state.rr <= threshold {
                    break;
                }
                if iterations >= params.max_iterations {
                    stopped_short = true;
                    break;
                }
                if state.total > 0 {
                    // the frames have moved away from the gauge: restart in theirs
                    for (t, g) in ws.gauge.iter_mut().enumerate() {
                        *g = fit_rotation_from(frame_matrix(&ws.frames, t), *g).0;
                    }
                }
                self.precondition(ws, params.parallelism);
                ws.direction.copy_from_slice(&ws.preconditioned);
                state.rz = dot(&ws.residual, &ws.preconditioned);
                // cycles double, so that a long solve ends as plain conjugate gradients
                state.cycle_end = state.total + state.cycle;
                state.cycle *= 2;
            }
            restart = true;
            while state.total < state.cycle_end && state.rr > threshold {
                let out_of_time = iterations > 0
                    && params
                        .time_budget
                        .is_some_and(|budget| start.elapsed() + last > budget);
                if out_of_time || iterations >= params.max_iterations {
                    stopped_short = true;
                    break;
                }
                let clock = Instant::now();
                iterations += 1;
                state.total += 1;
                self.frame_product(&ws.direction, &ws.transitions, &mut ws.product);
                self.clear_held(&mut ws.product);
                let pq = dot(&ws.direction, &ws.product);
                if pq <= 0.0 || !pq.is_finite() {
                    break;
                }
                let alpha = state.rz / pq;
                axpy(alpha, &ws.direction, &mut ws.frames);
                axpy(-alpha, &ws.product, &mut ws.residual);
                state.rr = dot(&ws.residual, &ws.residual);
                self.precondition(ws, params.parallelism);
                let rz_next = dot(&ws.residual, &ws.preconditioned);
                let beta = rz_next / state.rz;
                state.rz = rz_next;
                for (d, z) in ws.direction.iter_mut().zip(&ws.preconditioned) {
                    for c in 0..3 {
                        d[c] = z[c] + beta * d[c];
                    }
                }
                last = clock.elapsed();
            }
            if state.rr <= threshold || stopped_short {
                break;
            }
        }
        let converged = state.rr <= threshold;
        ws.unfinished = (stopped_short && !converged).then_some(state);
        Ok(DihedralReport {
            iterations,
            converged,
            residual: (state.rr / f_count.max(1) as f64).sqrt(),
            setup: Duration::ZERO,
            frame_solve: Duration::ZERO,
            positions: Duration::ZERO,
            placement: Duration::ZERO,
            refined: None,
        })
    }

    /// `ws.preconditioned = G L⁻¹ Gᵀ ws.residual`: each triangle's residual rotated into the
    /// gauge, nine scalar Laplacian solves in single precision (a preconditioner needs no more,
    /// and the factor's bytes are its cost), rotated back. With parallelism the nine columns are
    /// split five and four over two threads, each reading the factor.
    pub(super) fn precondition(&self, ws: &mut DihedralWorkspace, par: Parallelism) {
        let factor = &self.preconditioner;
        let perm = factor.permutation();
        let residual = &ws.residual;
        // Y = G R (R's rows: triangle t's residual rows, G its gauge rotation), y[3i + c] =
        // Y[i][c], into the factor's order
        let rotated = |k: usize| -> [f32; 9] {
            let t = perm[k] as usize;
            let r = &residual[3 * t..3 * t + 3];
            let rm =
                DMat3::from_cols_array_2d(&std::array::from_fn(|c| [r[0][c], r[1][c], r[2][c]]));
            (ws.gauge[t] * rm)
                .transpose()
                .to_cols_array()
                .map(|v| v as f32)
        };
        let preconditioned = &mut ws.preconditioned;
        let mut store = |k: usize, y: [f32; 9]| {
            // Z = Gᵀ Y, its rows triangle t's
            let t = perm[k] as usize;
            let ym = DMat3::from_cols_array(&y.map(f64::from)).transpose();
            let z = (ws.gauge[t].transpose() * ym).transpose();
            preconditioned[3 * t..3 * t + 3].copy_from_slice(&z.to_cols_array_2d());
        };
        if par.is_parallel() {
            let (left, right) = (&mut ws.gauge_left, &mut ws.gauge_right);
            for k in 0..perm.len() {
                let y = rotated(k);
                left[k] = std::array::from_fn(|c| y[c]);
                right[k] = std::array::from_fn(|c| y[5 + c]);
            }
            rayon::join(
                || factor.solve_permuted(left),
                || factor.solve_permuted(right),
            );
            for k in 0..perm.len() {
                store(
                    k,
                    std::array::from_fn(|e| if e < 5 { left[k][e] } else { right[k][e - 5] }),
                );
            }
        } else {
            let all = &mut ws.gauge_rhs;
            for (k, y) in all.iter_mut().enumerate() {
                *y = rotated(k);
            }
            factor.solve_permuted(all);
            for (k, y) in all.iter().enumerate() {
                store(k, *y);
            }
        }
        self.clear_held(&mut ws.preconditioned);
    }

    /// `y = M x` for the frame matrix with `transitions`.
    pub(super) fn frame_product(&self, x: &[[f64; 3]], transitions: &[DMat3], y: &mut [[f64; 3]]) {
        for (t, d) in self.degree.iter().enumerate() {
            for a in 0..3 {
                y[3 * t + a] = x[3 * t + a].map(|v| v * d);
            }
        }
        // with X_t's rows as a matrix's columns (Xᵀ): Y_iᵀ −= w X_jᵀ Rᵀ and Y_jᵀ −= w X_iᵀ R,
        // in registers, each block read and written once
        let block =
            |v: &[[f64; 3]], t: usize| DMat3::from_cols_array_2d(&[v[t], v[t + 1], v[t + 2]]);
        for (hinge, r) in self.hinges.iter().zip(transitions) {
            let [i, j] = hinge.triangles.map(|t| 3 * t as usize);
            let wr = *r * hinge.weight;
            let (xi, xj) = (block(x, i), block(x, j));
            let yi = block(y, i) - xj * wr.transpose();
            let yj = block(y, j) - xi * wr;
            y[i..i + 3].copy_from_slice(&yi.to_cols_array_2d());
            y[j..j + 3].copy_from_slice(&yj.to_cols_array_2d());
        }
    }

    pub(super) fn clear_held(&self, y: &mut [[f64; 3]]) {
        for &r in &self.frame_held {
            y[r as usize] = [0.0; 3];
        }
    }
}
