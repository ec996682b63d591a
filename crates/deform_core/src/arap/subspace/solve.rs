//! Per frame: the handles' right-hand side and its one back-substitution, then local/global
//! iterations on the clusters' rotations alone (`D = G R̂ + g`, `S = S⁰ + Kᵀ D`, `C` fits), and
//! the results: `m` affine transforms, or the vertex positions they give. No allocation.

use std::time::Instant;

use glam::{Affine3A, DMat3, DVec3, Mat3A, Vec3, Vec3A};

use super::error::SubspaceError;
use super::system::SubspaceSolver;
use crate::arap::{ArapError, ArapParams, HandleTargets, StopReason};
use crate::linalg::cholesky_solve_in_place;
use crate::rotation::{fit_rotations_from, trace_at_b};

/// Per-solve parameters of [`SubspaceSolver::solve`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubspaceParams {
    /// Most local/global iterations, at most [`ArapParams::MAX_ITERATIONS`].
    pub max_iterations: usize,
    /// Stop when an iteration lowers the energy by less than this fraction of it (0: never).
    pub tolerance: f64,
}

impl Default for SubspaceParams {
    fn default() -> Self {
        Self {
            max_iterations: 10,
            tolerance: 1e-4,
        }
    }
}

/// What a subspace solve did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubspaceReport {
    /// Iterations taken.
    pub iterations: usize,
    /// The reduced energy (clustered rotations, handle penalties) of the start: the last
    /// solve's transforms and rotations with this frame's targets.
    pub initial_energy: f64,
    /// The reduced energy of the result.
    pub energy: f64,
    /// Why the iterations stopped.
    pub stop: StopReason,
}

/// Per-instance buffers of [`SubspaceSolver::solve`]: the transforms and rotations (the next
/// solve's warm start), the frame's right-hand side, and each iteration's energy and time.
#[derive(Debug, Clone)]
pub struct SubspaceWorkspace {
    solver_id: u64,
    /// `D`, by coordinate.
    d: [Vec<f64>; 3],
    q: [Vec<f64>; 3],
    gq: [Vec<f64>; 3],
    rhs: Vec<[f64; 3]>,
    rot: Vec<DMat3>,
    rot_prev: Vec<DMat3>,
    /// `R̂` by coordinate: entry `3c + r` is column `r` of cluster `c`'s rotation.
    rhat: [Vec<f64>; 3],
    y: [Vec<f64>; 3],
    cov: Vec<DMat3>,
    handle_energy: f64,
    energies: Vec<f64>,
    seconds: Vec<f64>,
}

impl SubspaceWorkspace {
    /// Energy of the start, then after each iteration, of the last solve.
    pub fn energies(&self) -> &[f64] {
        &self.energies
    }

    /// Seconds of each iteration of the last solve.
    pub fn iteration_seconds(&self) -> &[f64] {
        &self.seconds
    }

    /// The clusters' rotations, `C`.
    pub fn rotations(&self) -> &[DMat3] {
        &self.rot
    }

    /// Back to the rest shape (transforms at identity, rotations at identity).
    pub fn reset(&mut self) {
        self.d.iter_mut().for_each(|d| d.fill(0.0));
        self.rot.fill(DMat3::IDENTITY);
    }

    fn ensure(&mut self, params: &SubspaceParams) {
        let records = params.max_iterations + 1;
        if self.energies.capacity() < records {
            self.energies.reserve(records - self.energies.len());
        }
        if self.seconds.capacity() < params.max_iterations {
            self.seconds
                .reserve(params.max_iterations - self.seconds.len());
        }
    }
}

/// `Σ a_i b_i` in four lanes (which the compiler keeps in vector registers).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut s = [0.0; 4];
    let (ac, bc) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ac
        .remainder()
        .iter()
        .zip(bc.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ac.zip(bc) {
        for l in 0..4 {
            s[l] += x[l] * y[l];
        }
    }
    (s[0] + s[1]) + (s[2] + s[3]) + tail
}

/// For each row `r` of `matrix` (row-major, `cols` wide, a dense operator), `f(r, [row · b0,
/// row · b1, row · b2])`: each row read once for the three coordinates and each product summed
/// in four lanes as [`dot`] sums it, so the values are three calls of [`dot`]'s (in AVX2
/// registers where the processor has them: the same operations in the same order).
fn products3(matrix: &[f64], cols: usize, b: &[Vec<f64>; 3], mut f: impl FnMut(usize, [f64; 3])) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        for (r, row) in matrix.chunks_exact(cols).enumerate() {
            // SAFETY: the processor has AVX2.
            f(r, unsafe { dot3_avx2(row, b) });
        }
        return;
    }
    for (r, row) in matrix.chunks_exact(cols).enumerate() {
        f(r, dot3_lanes(row, b));
    }
}

/// [`dot3_lanes`] in AVX2 registers.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn dot3_avx2(a: &[f64], b: &[Vec<f64>; 3]) -> [f64; 3] {
    use std::arch::x86_64::{__m256d, _mm256_add_pd, _mm256_loadu_pd, _mm256_mul_pd};
    use std::arch::x86_64::{_mm256_setzero_pd, _mm256_storeu_pd};
    let n = a.len();
    let (b0, b1, b2) = (&b[0][..n], &b[1][..n], &b[2][..n]);
    let mut s: [__m256d; 3] = [_mm256_setzero_pd(); 3];
    let chunks = a
        .chunks_exact(4)
        .zip(b0.chunks_exact(4))
        .zip(b1.chunks_exact(4).zip(b2.chunks_exact(4)));
    for ((x, y0), (y1, y2)) in chunks {
        // SAFETY: each chunk holds four f64.
        unsafe {
            let x = _mm256_loadu_pd(x.as_ptr());
            s[0] = _mm256_add_pd(s[0], _mm256_mul_pd(x, _mm256_loadu_pd(y0.as_ptr())));
            s[1] = _mm256_add_pd(s[1], _mm256_mul_pd(x, _mm256_loadu_pd(y1.as_ptr())));
            s[2] = _mm256_add_pd(s[2], _mm256_mul_pd(x, _mm256_loadu_pd(y2.as_ptr())));
        }
    }
    let start = n - n % 4;
    std::array::from_fn(|k| {
        let mut lanes = [0.0; 4];
        // SAFETY: `lanes` holds four f64.
        unsafe { _mm256_storeu_pd(lanes.as_mut_ptr(), s[k]) };
        let tail: f64 = a[start..]
            .iter()
            .zip(&b[k][start..n])
            .map(|(x, y)| x * y)
            .sum();
        (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]) + tail
    })
}

/// `[a · b0, a · b1, a · b2]`, each summed in four lanes as [`dot`] sums it.
#[inline(always)]
fn dot3_lanes(a: &[f64], b: &[Vec<f64>; 3]) -> [f64; 3] {
    let n = a.len();
    let (b0, b1, b2) = (&b[0][..n], &b[1][..n], &b[2][..n]);
    let mut s = [[0.0; 4]; 3];
    let chunks = a
        .chunks_exact(4)
        .zip(b0.chunks_exact(4))
        .zip(b1.chunks_exact(4).zip(b2.chunks_exact(4)));
    for ((x, y0), (y1, y2)) in chunks {
        for l in 0..4 {
            s[0][l] += x[l] * y0[l];
            s[1][l] += x[l] * y1[l];
            s[2][l] += x[l] * y2[l];
        }
    }
    let start = n - n % 4;
    std::array::from_fn(|k| {
        let tail: f64 = a[start..]
            .iter()
            .zip(&b[k][start..n])
            .map(|(x, y)| x * y)
            .sum();
        (s[k][0] + s[k][1]) + (s[k][2] + s[k][3]) + tail
    })
}

impl SubspaceSolver {
    /// Targets at the handles' rest positions, to be moved each frame (the same type as the
    /// full solver's; these belong to this solver).
    pub fn targets(&self) -> HandleTargets {
        HandleTargets::at_rest(self.id, &self.handles, self.offsets.clone(), &self.ops.rest)
    }

    /// A workspace at the rest shape: every buffer a solve needs, allocated once.
    pub fn workspace(&self, params: &SubspaceParams) -> SubspaceWorkspace {
        let (dim, c3) = (self.dim, 3 * self.cluster_count());
        let vecs = |n: usize| [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
        SubspaceWorkspace {
            solver_id: self.id,
            d: vecs(dim),
            q: vecs(dim),
            gq: vecs(dim),
            rhs: vec![[0.0; 3]; dim],
            rot: vec![DMat3::IDENTITY; c3 / 3],
            rot_prev: vec![DMat3::IDENTITY; c3 / 3],
            rhat: vecs(c3),
            y: vecs(c3),
            cov: vec![DMat3::ZERO; c3 / 3],
            handle_energy: 0.0,
            energies: Vec::with_capacity(params.max_iterations + 1),
            seconds: Vec::with_capacity(params.max_iterations),
        }
    }

    fn check(
        &self,
        targets: &HandleTargets,
        ws: &SubspaceWorkspace,
        params: &SubspaceParams,
    ) -> Result<(), SubspaceError> {
        if params.max_iterations > ArapParams::MAX_ITERATIONS {
            return Err(ArapError::TooManyIterations(params.max_iterations).into());
        }
        if targets.solver_id != self.id {
            return Err(SubspaceError::ForeignBuffer("handle targets"));
        }
        if ws.solver_id != self.id {
            return Err(SubspaceError::ForeignBuffer("workspace"));
        }
        for (h, handle) in self.handles.iter().enumerate() {
            let t = &targets.targets[self.offsets[h]..self.offsets[h + 1]];
            if let Some(k) = t.iter().position(|p| !p.is_finite()) {
                return Err(ArapError::NonFiniteTarget {
                    handle: h,
                    vertex: handle.vertices[k],
                    target: t[k].to_array(),
                }
                .into());
            }
        }
        Ok(())
    }

    /// Local/global iterations in the subspace towards `targets`, from the workspace's last
    /// result (the rest shape for a new workspace): the result stays in `ws`, read it with
    /// [`transforms`](Self::transforms) or [`positions`](Self::positions). The cost of an
    /// iteration depends on `m` and `C` only, not on the vertex count; the frame's set-up
    /// reads each held vertex once.
    ///
    /// Allocates nothing when `ws` was made for at least `params.max_iterations`. On error,
    /// `ws` is untouched.
    pub fn solve(
        &self,
        targets: &HandleTargets,
        ws: &mut SubspaceWorkspace,
        params: &SubspaceParams,
    ) -> Result<SubspaceReport, SubspaceError> {
        self.check(targets, ws, params)?;
        ws.ensure(params);
        ws.energies.clear();
        ws.seconds.clear();
        self.frame_rhs(targets, ws);
        let mut energy = self.start_energy(ws);
        ws.energies.push(energy);
        let mut report = SubspaceReport {
            iterations: 0,
            initial_energy: energy,
            energy,
            stop: StopReason::MaxIterations,
        };
        while report.iterations < params.max_iterations {
            let clock = Instant::now();
            let previous = energy;
            energy = self.iteration(ws);
            report.iterations += 1;
            ws.energies.push(energy);
            ws.seconds.push(clock.elapsed().as_secs_f64());
            if energy.abs() <= f64::MIN_POSITIVE {
                report.stop = StopReason::AtMinimum;
                break;
            }
            if params.tolerance > 0.0 && (previous - energy) <= params.tolerance * previous.abs() {
                report.stop = StopReason::Converged;
                break;
            }
        }
        report.energy = energy;
        Ok(report)
    }

    /// `q = Σ_v λ_v B_vᵀ (t_v − p_v) − Σ_c K_c`, `g = A⁻¹ q` and the handles' constant
    /// `Σ_v λ_v ‖t_v − p_v‖²`.
    fn frame_rhs(&self, targets: &HandleTargets, ws: &mut SubspaceWorkspace) {
        for k in 0..3 {
            for (q, s) in ws.q[k].iter_mut().zip(&self.k_sum) {
                *q = -s[k];
            }
        }
        ws.handle_energy = 0.0;
        // a handle moved by a transform of its rest: its moments, not its vertices
        for (h, m) in self.moments.iter().enumerate() {
            let Some(a) = targets.transform_of(h) else {
                continue;
            };
            let m3 = a.matrix3;
            let linear = DMat3::from_cols(
                m3.x_axis.as_dvec3(),
                m3.y_axis.as_dvec3(),
                m3.z_axis.as_dvec3(),
            ) - DMat3::IDENTITY;
            let e: [[f64; 4]; 3] = std::array::from_fn(|k| {
                let row = linear.row(k);
                [row.x, row.y, row.z, f64::from(a.translation[k])]
            });
            for (col, p) in m.p.iter().enumerate() {
                for k in 0..3 {
                    ws.q[k][col] += (0..4).map(|j| e[k][j] * p[j]).sum::<f64>();
                }
            }
            for row in &e {
                for i in 0..4 {
                    for j in 0..4 {
                        ws.handle_energy += row[i] * m.q[i][j] * row[j];
                    }
                }
            }
        }
        let t = &targets.targets;
        for (&(v, slot, lambda), &h) in self.constrained.iter().zip(&self.entry_handle) {
            if slot == u32::MAX || targets.transform_of(h as usize).is_some() {
                continue;
            }
            let delta = (t[slot as usize].as_dvec3() - self.ops.rest[v as usize]) * lambda;
            ws.handle_energy += delta.length_squared() / lambda;
            let q = &mut ws.q;
            self.for_basis(v as usize, |col, b| {
                for k in 0..3 {
                    q[k][col] += b * delta[k];
                }
            });
        }
        for (row, r) in ws.rhs.iter_mut().enumerate() {
            *r = [ws.q[0][row], ws.q[1][row], ws.q[2][row]];
        }
        cholesky_solve_in_place::<3>(&self.factor, self.dim, &mut ws.rhs);
        for (row, r) in ws.rhs.iter().enumerate() {
            for k in 0..3 {
                ws.gq[k][row] = r[k];
            }
        }
    }

    /// `Y = Kᵀ D` and the clusters' covariances `S_c = S⁰_c + Y_c` into `ws.cov`.
    fn covariances(&self, ws: &mut SubspaceWorkspace) {
        let dim = self.dim;
        let y = &mut ws.y;
        products3(&self.kt, dim, &ws.d, |k, yk| {
            for c in 0..3 {
                y[c][k] = yk[c];
            }
        });
        for (c, (s, s0)) in ws.cov.iter_mut().zip(&self.rest_cov).enumerate() {
            *s = DMat3::from_cols_array(&std::array::from_fn(|e| {
                let (r, x) = (e / 3, e % 3);
                s0.col(r)[x] + ws.y[x][3 * c + r]
            }));
        }
    }

    /// The reduced energy of the workspace's `D` and rotations with this frame's targets.
    fn start_energy(&self, ws: &mut SubspaceWorkspace) -> f64 {
        let dim = self.dim;
        self.covariances(ws);
        let mut quadratic = 0.0;
        products3(&self.a, dim, &ws.d, |r, ad| {
            for k in 0..3 {
                quadratic += ws.d[k][r] * ad[k];
            }
        });
        let linear: f64 = (0..3).map(|k| dot(&ws.d[k], &ws.q[k])).sum();
        let fit: f64 = ws
            .rot
            .iter()
            .zip(&ws.cov)
            .map(|(r, s)| trace_at_b(*r, *s))
            .sum();
        quadratic - 2.0 * linear - 2.0 * fit + 2.0 * self.rest_energy + ws.handle_energy
    }

    /// One global step (`D = G R̂ + g`) and local step (the clusters' rotations fitted to
    /// it); returns the energy of the new `D` with the new rotations.
    fn iteration(&self, ws: &mut SubspaceWorkspace) -> f64 {
        std::mem::swap(&mut ws.rot, &mut ws.rot_prev);
        for (c, r) in ws.rot_prev.iter().enumerate() {
            for col in 0..3 {
                for k in 0..3 {
                    ws.rhat[k][3 * c + col] = r.col(col)[k];
                }
            }
        }
        let c3 = 3 * self.cluster_count();
        let (d, gq) = (&mut ws.d, &ws.gq);
        products3(&self.g, c3, &ws.rhat, |row, gr| {
            for k in 0..3 {
                d[k][row] = gq[k][row] + gr[k];
            }
        });
        self.covariances(ws);
        fit_rotations_from(&ws.cov, &ws.rot_prev, &mut ws.rot)
            .expect("one covariance, guess and output per cluster");
        let linear: f64 = (0..3).map(|k| dot(&ws.d[k], &ws.q[k])).sum();
        let mut previous_fit = 0.0;
        let mut fit = 0.0;
        for ((s, s0), (r, rp)) in ws
            .cov
            .iter()
            .zip(&self.rest_cov)
            .zip(ws.rot.iter().zip(&ws.rot_prev))
        {
            previous_fit += trace_at_b(*rp, *s - *s0);
            fit += trace_at_b(*r, *s);
        }
        -linear + previous_fit - 2.0 * fit + 2.0 * self.rest_energy + ws.handle_energy
    }

    /// Displacement of rest point `p` by transform `j`'s rows of `D`.
    #[inline]
    fn displacement(&self, ws: &SubspaceWorkspace, j: usize, q: [f64; 4]) -> DVec3 {
        let mut out = DVec3::ZERO;
        for (k, qk) in q.iter().enumerate() {
            let row = 4 * j + k;
            out += DVec3::new(ws.d[0][row], ws.d[1][row], ws.d[2][row]) * *qk;
        }
        out
    }

    /// The `m` transforms of the last solve in `ws`, in the mesh's own coordinates, into `out`
    /// (`m` entries): `x_v = p_v + Σ_j w_j(v) (T_j(p_v) − p_v)`, which for weights that sum to
    /// 1 is linear blend skinning, `x_v = Σ_j w_j(v) T_j(p_v)`.
    pub fn transforms(
        &self,
        ws: &SubspaceWorkspace,
        out: &mut [Affine3A],
    ) -> Result<(), SubspaceError> {
        self.check_output(ws, "transforms", out.len(), self.function_count())?;
        let (c, s) = (self.frame.center, self.frame.scale);
        for (j, t) in out.iter_mut().enumerate() {
            let col = |k: usize| {
                let r = 4 * j + k;
                DVec3::new(ws.d[0][r], ws.d[1][r], ws.d[2][r])
            };
            let m = DMat3::from_cols(col(0) / s, col(1) / s, col(2) / s);
            let linear = DMat3::IDENTITY + m;
            let translation = col(3) - m * c;
            *t = Affine3A {
                matrix3: Mat3A::from(linear.as_mat3()),
                translation: Vec3A::from(translation.as_vec3()),
            };
        }
        Ok(())
    }

    /// The vertex positions of the last solve in `ws` (#V), evaluated from the transforms and
    /// weights (in `f64`) into `out`. Costs one pass over the weights.
    pub fn positions(&self, ws: &SubspaceWorkspace, out: &mut [Vec3]) -> Result<(), SubspaceError> {
        self.check_output(ws, "positions", out.len(), self.ops.vertex_count())?;
        for (v, x) in out.iter_mut().enumerate() {
            let p = self.ops.rest[v];
            let q = self.frame.lifted(p);
            let mut moved = p;
            for &(j, w) in self.subspace.weights(v) {
                moved += self.displacement(ws, j as usize, q) * w;
            }
            *x = moved.as_vec3();
        }
        Ok(())
    }

    fn check_output(
        &self,
        ws: &SubspaceWorkspace,
        what: &'static str,
        found: usize,
        expected: usize,
    ) -> Result<(), SubspaceError> {
        if ws.solver_id != self.id {
            return Err(SubspaceError::ForeignBuffer("workspace"));
        }
        if found != expected {
            return Err(ArapError::LengthMismatch {
                what,
                expected,
                found,
            }
            .into());
        }
        Ok(())
    }
}
