//! Step 3 of a blend: the frames, from the connection Laplacian of the blended transitions,
//! solved by conjugate gradients in the gauge of the previous frames, preconditioned by the
//! scalar hinge-graph Laplacian factorized once, and restarted in a fresh gauge when far from the
//! answer (step 4, the closest rotations, is part of the same pass).

use std::time::Duration;

use glam::DMat3;

use super::{DihedralModel, DihedralParams, DihedralReport, DihedralWorkspace, frame_matrix};
use crate::linalg::LinalgError;
use crate::rotation::fit_rotation_from;

/// Conjugate-gradient iterations after which the frame solve, not converged, restarts with its
/// preconditioner in the gauge of its current frames (then after twice as many, and so on).
pub(super) const REGAUGE_AFTER: usize = 10;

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

impl DihedralModel {
    /// Conjugate gradients on the frame system from `ws.frames`, preconditioned in the gauge
    /// `ws.gauge`.
    pub(super) fn solve_frames(
        &self,
        params: &DihedralParams,
        ws: &mut DihedralWorkspace,
    ) -> Result<DihedralReport, LinalgError> {
        let f_count = self.triangles.len();
        let threshold = params.tolerance * params.tolerance * f_count as f64;
        for (&r, v) in self.frame_held.iter().zip(&self.frame_held_values) {
            ws.frames[r as usize] = *v;
        }
        let mut iterations = 0;
        let mut cycle = REGAUGE_AFTER;
        let mut rr;
        loop {
            // r = −M x on the free rows
            self.frame_product(&ws.frames, &ws.transitions, &mut ws.residual);
            for r in ws.residual.iter_mut() {
                *r = r.map(|v| -v);
            }
            self.clear_held(&mut ws.residual);
            rr = dot(&ws.residual, &ws.residual);
            if rr <= threshold || iterations >= params.max_iterations {
                break;
            }
            if iterations > 0 {
                // the frames have moved away from the gauge: restart in theirs
                for (t, g) in ws.gauge.iter_mut().enumerate() {
                    *g = fit_rotation_from(frame_matrix(&ws.frames, t), *g).0;
                }
            }
            self.precondition(ws);
            ws.direction.copy_from_slice(&ws.preconditioned);
            let mut rz = dot(&ws.residual, &ws.preconditioned);
            // cycles double, so that a long solve ends as plain conjugate gradients
            let cycle_end = (iterations + cycle).min(params.max_iterations);
            cycle *= 2;
            while iterations < cycle_end && rr > threshold {
                iterations += 1;
                self.frame_product(&ws.direction, &ws.transitions, &mut ws.product);
                self.clear_held(&mut ws.product);
                let pq = dot(&ws.direction, &ws.product);
                if pq <= 0.0 || !pq.is_finite() {
                    break;
                }
                let alpha = rz / pq;
                axpy(alpha, &ws.direction, &mut ws.frames);
                axpy(-alpha, &ws.product, &mut ws.residual);
                rr = dot(&ws.residual, &ws.residual);
                self.precondition(ws);
                let rz_next = dot(&ws.residual, &ws.preconditioned);
                let beta = rz_next / rz;
                rz = rz_next;
                for (d, z) in ws.direction.iter_mut().zip(&ws.preconditioned) {
                    for c in 0..3 {
                        d[c] = z[c] + beta * d[c];
                    }
                }
            }
            if rr <= threshold {
                break;
            }
        }
        Ok(DihedralReport {
            iterations,
            converged: rr <= threshold,
            residual: (rr / f_count.max(1) as f64).sqrt(),
            setup: Duration::ZERO,
            frame_solve: Duration::ZERO,
            positions: Duration::ZERO,
            placement: Duration::ZERO,
        })
    }

    /// `ws.preconditioned = G L⁻¹ Gᵀ ws.residual`: each triangle's residual rotated into the
    /// gauge, nine scalar Laplacian solves, rotated back.
    pub(super) fn precondition(&self, ws: &mut DihedralWorkspace) {
        for (t, (y, g)) in ws.gauge_rhs.iter_mut().zip(&ws.gauge).enumerate() {
            // y = F r: y[i][c] = Σ_a F[i][a] r[a][c], F's column a the gauge image of axis a
            let cols = g.to_cols_array_2d();
            for i in 0..3 {
                for c in 0..3 {
                    y[3 * i + c] = (0..3).map(|a| cols[a][i] * ws.residual[3 * t + a][c]).sum();
                }
            }
        }
        self.hinge_laplacian
            .factor()
            .solve_in_place(&mut ws.gauge_rhs, &mut ws.gauge_scratch);
        for (t, (y, g)) in ws.gauge_rhs.iter().zip(&ws.gauge).enumerate() {
            // z = Fᵀ y
            let cols = g.to_cols_array_2d();
            for a in 0..3 {
                for c in 0..3 {
                    ws.preconditioned[3 * t + a][c] =
                        (0..3).map(|i| cols[a][i] * y[3 * i + c]).sum();
                }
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
        for (hinge, r) in self.hinges.iter().zip(transitions) {
            let [i, j] = hinge.triangles.map(|t| 3 * t as usize);
            let m = r.to_cols_array_2d(); // m[col][row]
            for a in 0..3 {
                for b in 0..3 {
                    let v = m[b][a] * hinge.weight; // R[a][b]
                    for c in 0..3 {
                        y[i + a][c] -= v * x[j + b][c];
                        y[j + b][c] -= v * x[i + a][c];
                    }
                }
            }
        }
    }

    pub(super) fn clear_held(&self, y: &mut [[f64; 3]]) {
        for &r in &self.frame_held {
            y[r as usize] = [0.0; 3];
        }
    }
}
