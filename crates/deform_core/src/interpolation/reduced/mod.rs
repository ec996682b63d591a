//! A reduced model of the dihedral blend, built from the poses once, that blends in about a
//! millisecond per frame whatever the weights do (after von Tycowicz et al. 2015, "Real-time
//! nonlinear shape interpolation": a subspace built from the poses and the blends between them,
//! and the nonlinear energy evaluated on a sample of the mesh's elements).
//!
//! Built from a [`PoseInterpolator`]:
//!
//! 1. **snapshots**: dihedral blends (frames orthonormalized, solved to
//!    [`ReducedOptions::snapshot_params`]) at weights sampled along each pose's weight, from
//!    `−extrapolation` to `1 + extrapolation` in steps of `1 / samples_per_unit`, warm-started
//!    from one another; the poses themselves where the weights select them; with three poses or
//!    more also each pair of non-reference poses at weights ½, ½ and 1, 1;
//! 2. **basis**: the snapshots' mean and an orthonormal basis of their differences from it
//!    (Gram–Schmidt, twice), so that every snapshot is exactly `mean + B q` for its
//!    coefficients `q`;
//! 3. **cubature**: at most [`ReducedOptions::cubature`] edges and as many hinges, taken at an
//!    even stride through the mesh's order, each standing for the ones between (for step 5);
//!
//! and per blend:
//!
//! 4. **coefficients**: along each pose's weight, a Catmull–Rom spline through its snapshots'
//!    coefficients (so that a part turning between two snapshots does not shrink as a straight
//!    blend of them would), the poses' contributions added as morph targets add theirs;
//! 5. optionally ([`ReducedParams::refinement_iterations`]) **refinement**: the energy of the
//!    dihedral method's targets (each edge's length and each hinge's angle, blended as it blends
//!    them), `mean((l − l̄)² / l_ref²) + bending · mean(w_h (θ − θ̄)²)` over the sampled elements,
//!    plus a pull towards step 4's coefficients, lowered by Levenberg–Marquardt on the
//!    coefficients (an `r × r` system an iteration), started from the better of step 4 and the
//!    last blend;
//! 6. **positions**: `mean + B q` for every vertex.
//!
//! Along one pose's weight, step 4 is the converged dihedral blend to within the spline's error,
//! which is why refinement is off by default: on the midpoint table's pairs it raises the mean
//! edge-length error (the least-squares energy trades the mean for the worst edges). It is for
//! weights that mix several poses, where the poses' contributions do not simply add. Nothing
//! ripples: every shape is a smooth combination of converged blends, and a jump in the weights
//! costs what any other blend costs. Weights far outside the sampled range leave the subspace
//! behind. Per blend: `O(S · r)` for the coefficients, `O(#V · r)` for the positions and, when
//! refining, `O(cubature · r²)` an iteration.

use std::time::{Duration, Instant};

use glam::{DVec3, Vec3};

use super::{DihedralParams, InterpolationError, InterpolationMethod, PoseInterpolator};

mod elements;

use elements::{edge_length, hinge_angle};

/// The reference pose's snapshot: the first.
const REFERENCE_SNAPSHOT: usize = 0;

/// How a [`ReducedInterpolator`] is built (once, from the poses).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReducedOptions {
    /// Snapshots per unit of a pose's weight (between weights 0 and 1 there are this many
    /// steps). From 1 to 64.
    pub samples_per_unit: usize,
    /// How far past 0 and 1 each pose's weight is sampled. From 0 to 4.
    pub extrapolation: f64,
    /// Edges, and as many hinges, the energy is evaluated on (all of them on smaller meshes). At
    /// least 1.
    pub cubature: usize,
    /// The weight of the hinge angles' term against the edge lengths'. Finite, at least 0.
    pub bending: f64,
    /// How the snapshots' dihedral blends are solved.
    pub snapshot_params: DihedralParams,
}

impl Default for ReducedOptions {
    fn default() -> Self {
        Self {
            samples_per_unit: 9,
            extrapolation: 0.5,
            cubature: 2000,
            bending: 1.0,
            snapshot_params: DihedralParams {
                tolerance: 1e-7,
                max_iterations: 5000,
                ..DihedralParams::default()
            },
        }
    }
}

/// How a reduced blend is solved (per blend).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReducedParams {
    /// Most Levenberg–Marquardt iterations of the refinement (step 5 of the [module](self)); 0
    /// (the default) for none.
    pub refinement_iterations: usize,
    /// The solve stops when an iteration lowers the energy by less than this fraction of it.
    pub tolerance: f64,
    /// How strongly a blend is held to the snapshots' coefficients interpolated at its weights:
    /// the energy gains `snapshot_weight · ‖x − x̂‖² / (#V · d²)` (`x̂` that interpolation, `d`
    /// the reference's bounding-box diagonal), so a mean distance of 1 % of the diagonal costs
    /// as much as a mean edge-length error of 1 % times `snapshot_weight`. 0 leaves the subspace
    /// free.
    pub snapshot_weight: f64,
}

impl Default for ReducedParams {
    fn default() -> Self {
        Self {
            refinement_iterations: 0,
            tolerance: 1e-6,
            snapshot_weight: 1.0,
        }
    }
}

/// What the last reduced blend did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReducedReport {
    /// Refinement iterations (each one linearization and one `r × r` solve).
    pub iterations: usize,
    /// Whether the refinement stopped because the energy no longer fell by more than
    /// [`ReducedParams::tolerance`] (true without refinement).
    pub converged: bool,
    /// The sampled energy at the refinement's start and end (`None` without refinement).
    pub initial_energy: Option<f64>,
    /// See `initial_energy`.
    pub energy: Option<f64>,
    /// The whole blend's time, positions included.
    pub time: Duration,
}

/// A sampled edge: its ends (indices into the sampled vertices) and the scale of its residual.
#[derive(Debug, Clone, Copy)]
struct EdgeTerm {
    ends: [u32; 2],
    scale: f64,
}

/// A sampled hinge: `[p, q, a, b]` (indices into the sampled vertices), its windings and the
/// scale of its residual.
#[derive(Debug, Clone, Copy)]
struct HingeTerm {
    vertices: [u32; 4],
    signs: [f64; 2],
    scale: f64,
}

/// The reduced model of a [`PoseInterpolator`]'s dihedral blend (see the [module](self)).
/// Immutable; per-blend buffers live in a [`ReducedWorkspace`].
#[derive(Debug)]
pub struct ReducedInterpolator {
    pose_count: usize,
    reference: usize,
    modes: usize,
    /// The snapshots' mean (#V).
    mean: Vec<DVec3>,
    /// Vertex v's three rows of the basis, `[3 v + c][j]` at `(3 v + c) · r + j`.
    basis: Vec<f32>,
    /// Per snapshot, its weights and (`S × r`) its coefficients.
    snapshot_weights: Vec<Vec<f64>>,
    coefficients: Vec<f64>,
    /// Per pose, the snapshots along its weight, `(weight, snapshot)` in increasing weight
    /// (empty for the reference); the reference pose is snapshot [`REFERENCE_SNAPSHOT`].
    axes: Vec<Vec<(f64, usize)>>,
    /// The sampled elements' vertices: their means and basis rows (in double precision).
    sampled_mean: Vec<DVec3>,
    sampled_basis: Vec<f64>,
    edges: Vec<EdgeTerm>,
    /// `m_E × K` lengths and `m_H × K` angles, per pose.
    edge_values: Vec<f64>,
    hinges: Vec<HingeTerm>,
    hinge_values: Vec<f64>,
    /// `1 / (#V · d²)`: see [`ReducedParams::snapshot_weight`].
    coefficient_scale: f64,
    build_time: Duration,
}

/// Per-blend buffers of a [`ReducedInterpolator`].
#[derive(Debug, Clone, Default)]
pub struct ReducedWorkspace {
    /// The coefficients (kept: the next blend may start from them; in single precision for
    /// the positions), a trial and a guess.
    q: Vec<f64>,
    q32: Vec<f32>,
    trial: Vec<f64>,
    guess: Vec<f64>,
    started: bool,
    /// The sampled vertices' positions.
    x: Vec<DVec3>,
    /// The blend's targets on the sampled elements.
    lengths: Vec<f64>,
    angles: Vec<f64>,
    /// `JᵀJ` (`r × r`), `Jᵀ r`, a Jacobian row, the damped system's factor and its solution.
    normal: Vec<f64>,
    gradient: Vec<f64>,
    row: Vec<f64>,
    factor: Vec<f64>,
    step: Vec<f64>,
    report: Option<ReducedReport>,
}

impl ReducedWorkspace {
    /// What the last blend did, if there was one.
    pub fn report(&self) -> Option<ReducedReport> {
        self.report
    }
}

/// `values[item · K ..]` blended with `weights`, the remainder going to the reference.
fn blended(values: &[f64], item: usize, k: usize, reference: usize, weights: &[f64]) -> f64 {
    let v = &values[item * k..(item + 1) * k];
    let r = v[reference];
    r + weights.iter().zip(v).map(|(w, x)| w * (x - r)).sum::<f64>()
}

/// `a` moved by a multiple of 2π into `(−π, π]`.
fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(std::f64::consts::TAU);
    if w > std::f64::consts::PI {
        w - std::f64::consts::TAU
    } else {
        w
    }
}

impl ReducedInterpolator {
    /// The most snapshots a model is built from: `1 + (K − 1) · (samples_per_unit · (1 + 2 ·
    /// extrapolation)) + (K − 1)(K − 2)` (rounded outwards), 20 a pose by default.
    pub const MAX_SNAPSHOTS: usize = 512;

    /// Builds the reduced model of `interp`'s dihedral blend (steps 1–3 of the
    /// [module](self)); this runs `(K − 1)` times about `(1 + 2 · extrapolation) ·
    /// samples_per_unit` dihedral blends to convergence, so it belongs in loading or asset
    /// processing, not in a frame. More than [`Self::MAX_SNAPSHOTS`] snapshots (16 poses at most
    /// with the default options) are refused.
    pub fn new(
        interp: &PoseInterpolator,
        options: &ReducedOptions,
    ) -> Result<Self, InterpolationError> {
        let invalid = |option, value: f64, expected| {
            Err(InterpolationError::ReducedOption {
                option,
                value,
                expected,
            })
        };
        if !(1..=64).contains(&options.samples_per_unit) {
            return invalid(
                "samples_per_unit",
                options.samples_per_unit as f64,
                "1 to 64",
            );
        }
        if !(0.0..=4.0).contains(&options.extrapolation) {
            return invalid("extrapolation", options.extrapolation, "0 to 4");
        }
        if options.cubature == 0 {
            return invalid("cubature", 0.0, "at least 1");
        }
        if !(options.bending >= 0.0 && options.bending.is_finite()) {
            return invalid("bending", options.bending, "a finite number, at least 0");
        }
        let start = Instant::now();
        let (k, n, reference) = (
            interp.pose_count(),
            interp.vertex_count(),
            interp.reference(),
        );
        let unit = options.samples_per_unit as i64;
        let beyond = (options.extrapolation * unit as f64).ceil() as i64;
        // each a converged dihedral blend to build, and a mode to every blend
        let others = k.saturating_sub(1);
        let snapshots =
            1 + others * (unit + 2 * beyond) as usize + others.saturating_sub(1) * others;
        if snapshots > Self::MAX_SNAPSHOTS {
            return invalid(
                "the snapshot count",
                snapshots as f64,
                "at most 512: fewer poses, samples_per_unit or extrapolation",
            );
        }
        let to_f64 = |p: &[Vec3]| p.iter().map(|x| x.as_dvec3()).collect::<Vec<DVec3>>();

        // 1. snapshots
        let mut weights: Vec<Vec<f64>> = vec![vec![0.0; k]];
        let mut positions: Vec<Vec<DVec3>> = vec![interp.poses[reference].clone()];
        let mut axes = vec![Vec::new(); k];
        let method = InterpolationMethod::Dihedral {
            orthonormalize: true,
        };
        let mut out = vec![Vec3::ZERO; n];
        for (a, axis) in axes.iter_mut().enumerate() {
            if a == reference {
                continue;
            }
            axis.push((0.0, 0));
            // outwards from the reference both ways, each blend warm-started from the last
            for steps in [
                (1..=unit + beyond).collect::<Vec<_>>(),
                (1..=beyond).map(|i| -i).collect(),
            ] {
                let mut ws = interp.workspace();
                ws.set_dihedral_params(options.snapshot_params);
                for i in steps {
                    let t = i as f64 / unit as f64;
                    let mut w = vec![0.0; k];
                    w[a] = t;
                    interp.blend(method, &w, &mut out, &mut ws)?;
                    axis.push((t, positions.len()));
                    // where the weights select the pose, the pose itself
                    positions.push(if i == unit {
                        interp.poses[a].clone()
                    } else {
                        to_f64(&out)
                    });
                    weights.push(w);
                }
            }
            axis.sort_by(|x, y| x.0.total_cmp(&y.0));
        }
        for a in 0..k {
            for b in a + 1..k {
                if a == reference || b == reference {
                    continue;
                }
                let mut ws = interp.workspace();
                ws.set_dihedral_params(options.snapshot_params);
                for s in [0.5, 1.0] {
                    let mut w = vec![0.0; k];
                    (w[a], w[b]) = (s, s);
                    interp.blend(method, &w, &mut out, &mut ws)?;
                    positions.push(to_f64(&out));
                    weights.push(w);
                }
            }
        }

        // 2. basis
        let s_count = positions.len();
        let mut mean = vec![DVec3::ZERO; n];
        for p in &positions {
            for (m, x) in mean.iter_mut().zip(p) {
                *m += *x;
            }
        }
        for m in &mut mean {
            *m /= s_count as f64;
        }
        let mut columns: Vec<Vec<f64>> = Vec::new();
        let mut largest: f64 = 0.0;
        for p in &positions {
            let mut c: Vec<f64> = p
                .iter()
                .zip(&mean)
                .flat_map(|(x, m)| (*x - *m).to_array())
                .collect();
            let norm = dot(&c, &c).sqrt();
            largest = largest.max(norm);
            for _ in 0..2 {
                for b in &columns {
                    let d = dot(&c, b);
                    for (x, y) in c.iter_mut().zip(b) {
                        *x -= d * y;
                    }
                }
            }
            let rest = dot(&c, &c).sqrt();
            // what is left of a snapshot the others already span is round-off
            if rest > 1e-7 * norm.max(largest) && rest > 0.0 {
                c.iter_mut().for_each(|x| *x /= rest);
                columns.push(c);
            }
        }
        let r = columns.len();
        let mut coefficients = vec![0.0; s_count * r];
        for (s, p) in positions.iter().enumerate() {
            let d: Vec<f64> = p
                .iter()
                .zip(&mean)
                .flat_map(|(x, m)| (*x - *m).to_array())
                .collect();
            for (j, b) in columns.iter().enumerate() {
                coefficients[s * r + j] = dot(&d, b);
            }
        }
        let mut basis = vec![0.0f32; 3 * n * r];
        for (j, b) in columns.iter().enumerate() {
            for (row, x) in b.iter().enumerate() {
                basis[row * r + j] = *x as f32;
            }
        }

        // 3. cubature: every stride-th element, each standing for the stride around it
        let stride_pick = |count: usize| -> Vec<usize> {
            let m = options.cubature.min(count);
            (0..m).map(|i| (2 * i + 1) * count / (2 * m)).collect()
        };
        let mut slot = vec![u32::MAX; n];
        let mut sampled: Vec<u32> = Vec::new();
        let mut local = |v: u32| -> u32 {
            if slot[v as usize] == u32::MAX {
                slot[v as usize] = sampled.len() as u32;
                sampled.push(v);
            }
            slot[v as usize]
        };
        let reference_pose = &interp.poses[reference];
        let all_edges = &interp.edges;
        let picked = stride_pick(all_edges.len());
        let edge_share = 1.0 / picked.len().max(1) as f64;
        let mut edges = Vec::with_capacity(picked.len());
        let mut edge_values = Vec::with_capacity(picked.len() * k);
        for &e in &picked {
            let [a, b] = all_edges[e];
            let rest = reference_pose[a as usize].distance(reference_pose[b as usize]);
            edges.push(EdgeTerm {
                ends: [local(a), local(b)],
                scale: edge_share.sqrt() / rest.max(f64::MIN_POSITIVE),
            });
            for p in &interp.poses {
                edge_values.push(p[a as usize].distance(p[b as usize]));
            }
        }
        let all_hinges: Vec<_> = interp.dihedral.hinge_terms().collect();
        let mean_weight =
            all_hinges.iter().map(|h| h.2).sum::<f64>() / all_hinges.len().max(1) as f64;
        let picked = stride_pick(all_hinges.len());
        let hinge_share = options.bending / picked.len().max(1) as f64;
        let mut hinges = Vec::with_capacity(picked.len());
        let mut hinge_values = Vec::with_capacity(picked.len() * k);
        for &h in &picked {
            let (vertices, signs, weight, angles) = all_hinges[h];
            hinges.push(HingeTerm {
                vertices: vertices.map(&mut local),
                signs,
                scale: (hinge_share * weight / mean_weight).sqrt(),
            });
            hinge_values.extend_from_slice(angles);
        }
        let sampled_mean = sampled.iter().map(|&v| mean[v as usize]).collect();
        let sampled_basis = sampled
            .iter()
            .flat_map(|&v| (0..3 * r).map(move |e| (3 * v as usize + e / r, e % r)))
            .map(|(row, j)| columns[j][row])
            .collect();

        Ok(Self {
            pose_count: k,
            reference,
            modes: r,
            mean,
            basis,
            snapshot_weights: weights,
            coefficients,
            axes,
            sampled_mean,
            sampled_basis,
            edges,
            edge_values,
            hinges,
            hinge_values,
            coefficient_scale: {
                let (lo, hi) = reference_pose.iter().fold(
                    (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
                    |(lo, hi), p| (lo.min(*p), hi.max(*p)),
                );
                1.0 / (n as f64 * lo.distance_squared(hi)).max(f64::MIN_POSITIVE)
            },
            build_time: start.elapsed(),
        })
    }

    /// The basis's size `r` (at most the snapshot count less one).
    pub fn mode_count(&self) -> usize {
        self.modes
    }

    /// The snapshots the basis was built from.
    pub fn snapshot_count(&self) -> usize {
        self.snapshot_weights.len()
    }

    /// The weights of snapshot `s`.
    pub fn snapshot_weights(&self, s: usize) -> Option<&[f64]> {
        self.snapshot_weights.get(s).map(Vec::as_slice)
    }

    /// The sampled edges and hinges the energy is evaluated on.
    pub fn cubature_size(&self) -> (usize, usize) {
        (self.edges.len(), self.hinges.len())
    }

    /// How long [`ReducedInterpolator::new`] took.
    pub fn build_time(&self) -> Duration {
        self.build_time
    }

    /// The number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.mean.len()
    }

    /// Buffers for [`ReducedInterpolator::blend`].
    pub fn workspace(&self) -> ReducedWorkspace {
        let r = self.modes;
        ReducedWorkspace {
            q: vec![0.0; r],
            q32: vec![0.0; r],
            trial: vec![0.0; r],
            guess: vec![0.0; r],
            started: false,
            x: vec![DVec3::ZERO; self.sampled_mean.len()],
            lengths: vec![0.0; self.edges.len()],
            angles: vec![0.0; self.hinges.len()],
            normal: vec![0.0; r * r],
            gradient: vec![0.0; r],
            row: vec![0.0; r],
            factor: vec![0.0; r * r],
            step: vec![0.0; r],
            report: None,
        }
    }

    /// Blends the poses with `weights` (one per pose, the remainder going to the reference, as
    /// [`PoseInterpolator::blend`]) into `out` (#V) (steps 4–6 of the [module](self); a
    /// refinement starts from the last blend of `ws` when that is closer). Allocates nothing
    /// once `ws` has been used with this model.
    pub fn blend(
        &self,
        weights: &[f64],
        params: &ReducedParams,
        out: &mut [Vec3],
        ws: &mut ReducedWorkspace,
    ) -> Result<ReducedReport, InterpolationError> {
        let start = Instant::now();
        let prior = params.snapshot_weight * self.coefficient_scale;
        if !(prior >= 0.0 && prior.is_finite()) {
            return Err(InterpolationError::ReducedOption {
                option: "snapshot_weight",
                value: params.snapshot_weight,
                expected: "a finite number, at least 0",
            });
        }
        if weights.len() != self.pose_count {
            return Err(InterpolationError::WeightCount {
                expected: self.pose_count,
                found: weights.len(),
            });
        }
        if let Some(i) = weights.iter().position(|w| !w.is_finite()) {
            return Err(InterpolationError::NonFiniteWeight {
                index: i,
                value: weights[i],
            });
        }
        if out.len() != self.mean.len() {
            return Err(InterpolationError::OutputLength {
                expected: self.mean.len(),
                found: out.len(),
            });
        }
        if ws.q.len() != self.modes || ws.x.len() != self.sampled_mean.len() {
            *ws = self.workspace();
        }
        let r = self.modes;
        if params.refinement_iterations == 0 || r == 0 {
            self.interpolated(weights, &mut ws.q);
            ws.started = false;
            self.positions(&ws.q, &mut ws.q32, out);
            let report = ReducedReport {
                iterations: 0,
                converged: true,
                initial_energy: None,
                energy: None,
                time: start.elapsed(),
            };
            ws.report = Some(report);
            return Ok(report);
        }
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
                if !cholesky_solve(&mut ws.factor, &mut ws.step, r) {
                    damping *= 10.0;
                    continue;
                }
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

        self.positions(&ws.q, &mut ws.q32, out);
        let report = ReducedReport {
            iterations,
            converged,
            initial_energy: Some(initial_energy),
            energy: Some(energy),
            time: start.elapsed(),
        };
        ws.report = Some(report);
        Ok(report)
    }

    /// Step 6: `mean + B q` for every vertex, into `out` (`q32`: `q` in single precision).
    fn positions(&self, q: &[f64], q32: &mut [f32], out: &mut [Vec3]) {
        let r = self.modes;
        for (a, b) in q32.iter_mut().zip(q) {
            *a = *b as f32;
        }
        if r == 0 {
            for (o, m) in out.iter_mut().zip(&self.mean) {
                *o = m.as_vec3();
            }
            return;
        }
        for ((o, m), rows) in out
            .iter_mut()
            .zip(&self.mean)
            .zip(self.basis.chunks_exact(3 * r))
        {
            let d = |c: usize| -> f32 {
                rows[c * r..(c + 1) * r]
                    .iter()
                    .zip(&*q32)
                    .map(|(b, q)| b * q)
                    .sum()
            };
            *o = m.as_vec3() + Vec3::new(d(0), d(1), d(2));
        }
    }

    /// The snapshots' coefficients at `weights`: the reference's, plus along each pose's weight
    /// the interpolation of its snapshots' (a Catmull–Rom spline through them, evenly spaced as
    /// they are, so that parts turning between two snapshots do not shrink as a straight blend
    /// does; extended linearly past the ends) less the reference's.
    fn interpolated(&self, weights: &[f64], q: &mut [f64]) {
        let r = self.modes;
        let coefficients = |s: usize| &self.coefficients[s * r..(s + 1) * r];
        let base = coefficients(REFERENCE_SNAPSHOT);
        q.copy_from_slice(base);
        for (axis, &w) in self.axes.iter().zip(weights) {
            let last = axis.len().saturating_sub(1);
            if last == 0 {
                continue;
            }
            // the segment [i − 1, i] holding w, or the end segment w lies beyond
            let i = axis.partition_point(|&(t, _)| t <= w).clamp(1, last);
            let (t1, t2) = (axis[i - 1].0, axis[i].0);
            let f = (w - t1) / (t2 - t1);
            let (p1, p2) = (coefficients(axis[i - 1].1), coefficients(axis[i].1));
            let inside = (0.0..=1.0).contains(&f);
            for (j, x) in q.iter_mut().enumerate() {
                let (b, c) = (p1[j], p2[j]);
                let value = if inside {
                    // the neighbours beyond the ends mirrored
                    let a = if i >= 2 {
                        coefficients(axis[i - 2].1)[j]
                    } else {
                        2.0 * b - c
                    };
                    let d = if i < last {
                        coefficients(axis[i + 1].1)[j]
                    } else {
                        2.0 * c - b
                    };
                    0.5 * (2.0 * b
                        + (c - a) * f
                        + (2.0 * a - 5.0 * b + 4.0 * c - d) * f * f
                        + (3.0 * (b - c) + d - a) * f * f * f)
                } else {
                    b + (c - b) * f
                };
                *x += value - base[j];
            }
        }
    }

    /// The sampled vertices' positions for coefficients `q`, into `ws.x`.
    fn place(&self, q: &[f64], ws: &mut ReducedWorkspace) {
        let r = self.modes;
        for (i, x) in ws.x.iter_mut().enumerate() {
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

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Solves `A x = b` in place (`a`: `n × n`, row-major, symmetric; overwritten by its Cholesky
/// factor; `b` by `x`). `false` when `A` is not numerically positive definite.
fn cholesky_solve(a: &mut [f64], b: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if d <= 0.0 || !d.is_finite() {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[i * n + k] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[k * n + i] * b[k];
        }
        b[i] = s / a[i * n + i];
    }
    true
}
