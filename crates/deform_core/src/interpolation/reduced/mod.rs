//! A reduced model of the dihedral blend, built from the poses once, that blends in about a
//! millisecond per frame whatever the weights do (after von Tycowicz et al. 2015, "Real-time
//! nonlinear shape interpolation": a subspace built from the poses and the blends between them,
//! and the nonlinear energy evaluated on a sample of the mesh's elements).
//!
//! Built from a [`PoseInterpolator`](super::PoseInterpolator):
//!
//! 1. **snapshots**: dihedral blends (frames orthonormalized, solved to
//!    [`ReducedOptions::snapshot_params`]) at weights sampled along each pose's weight, from
//!    `−extrapolation` to `1 + extrapolation` in steps of `1 / samples_per_unit`, warm-started
//!    from one another; the poses themselves where the weights select them; with three poses or
//!    more also each pair of non-reference poses at each of its weights ½ or 1 (four);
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
//!    blend of them would), the poses' contributions added as morph targets add theirs, plus
//!    for each pair of non-reference poses a cross term, quadratic in each of their weights and
//!    zero where either is, through what the pair's four snapshots hold beyond the sum (so that
//!    poses moving the same part
//!    combine as the dihedral blend combines them, not as their displacements add);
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
//!
//! The steps live in this module's files: `build` (1–3), `refine` (5, with the terms' values and
//! gradients in `elements`); the model, the workspace and the blend that runs them (with 4 and
//! 6) here.

use std::time::{Duration, Instant};

use glam::{DVec3, Vec3};

use super::{DihedralParams, InterpolationError};

mod build;
mod certify;
mod elements;
mod file;
mod guard;
mod refine;
mod snapshots;

pub use certify::ReducedCertificate;
pub use file::{ReducedFileError, pose_fingerprint};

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
    /// With refinement: whether its coefficients were kept. They are only where they lower the
    /// guard's figure below the interpolated coefficients' and move no vertex further from
    /// those than the certificate leaves of its bound
    /// ([`ReducedCertificate::DISTANCE_BOUND`] less [`ReducedCertificate::max_distance`], of the
    /// reference's bounding-box diagonal), so that a refined blend is never further from the
    /// dihedral blend than the certificate allows; otherwise the interpolated ones are used.
    /// `None` without refinement.
    pub refined: Option<bool>,
    /// The run-time guard's figure: the mean edge-length error over the sampled edges (at most
    /// [`ReducedCertificate::guard_limit`], or the blend is refused).
    pub guard_error: f64,
    /// Whether every weight lies in the box the model was certified for
    /// ([`ReducedCertificate::boxes`]).
    pub inside_box: bool,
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

/// A pose's weight in a reduced model: its knots, where the spline through them steps, and the
/// box the model was certified for.
#[derive(Debug, Clone, Default, PartialEq)]
struct Axis {
    /// `(weight, snapshot)` in increasing weight.
    knots: Vec<(f64, usize)>,
    /// Per segment between knots, whether the dihedral blend jumps inside it (the model steps
    /// from one knot to the other at its middle).
    breaks: Vec<bool>,
    /// The weights the model was built for, from `lower` to `upper`.
    lower: f64,
    /// See `lower`.
    upper: f64,
}

/// Each weight of a pair's snapshots: the pair's grid is every `(w_a, w_b)` of these.
const PAIR_NODES: [f64; 4] = [0.25, 0.5, 0.75, 1.0];

/// A pair of non-reference poses' cross term in the coefficients: at each weight of the pair's
/// grid ([`PAIR_NODES`] squared), what the pair's snapshot there holds beyond the sum of the two
/// poses' contributions; between them, the tensor product of the axes' cubic Hermite spline
/// (through 0 where either weight is), extended linearly past 1 and below 0.
#[derive(Debug, Clone)]
struct PairTerm {
    poses: [u32; 2],
    /// `differences[i * 4 + j]` at `(PAIR_NODES[i], PAIR_NODES[j])`.
    differences: Vec<Vec<f64>>,
}

/// The slope at a knot between a segment of secant `s0` and width `h0` and one of secant `s1`
/// and width `h1`: the parabola's through the three knots, limited to three times the smaller
/// secant where they agree in sign and to the smaller one where they do not (after
/// Fritsch–Carlson), so that a narrow segment's steep secant cannot throw its neighbour far past
/// its knots' values.
fn slope(s0: f64, h0: f64, s1: f64, h1: f64) -> f64 {
    let parabola = (h1 * s0 + h0 * s1) / (h0 + h1);
    let smaller = s0.abs().min(s1.abs());
    let limit = if s0 * s1 > 0.0 {
        3.0 * smaller
    } else {
        smaller
    };
    parabola.clamp(-limit, limit)
}

/// The weights of the nodes `0, PAIR_NODES` in the cubic Hermite spline through them at `t`
/// (each knot's slope from the parabola through it and its neighbours, as along an axis); the
/// first, node 0's, is left out: the cross term is 0 there.
fn pair_spline(t: f64) -> [f64; 4] {
    let nodes = [
        0.0,
        PAIR_NODES[0],
        PAIR_NODES[1],
        PAIR_NODES[2],
        PAIR_NODES[3],
    ];
    let last = nodes.len() - 1;
    let i = nodes.partition_point(|&x| x <= t).clamp(1, last);
    let h = nodes[i] - nodes[i - 1];
    let f = (t - nodes[i - 1]) / h;
    let mut weights = [0.0; 5];
    if !(0.0..=1.0).contains(&f) {
        weights[i - 1] = 1.0 - f;
        weights[i] = f;
    } else {
        let (f2, f3) = (f * f, f * f * f);
        let (h00, h10, h01, h11) = (
            2.0 * f3 - 3.0 * f2 + 1.0,
            f3 - 2.0 * f2 + f,
            3.0 * f2 - 2.0 * f3,
            f3 - f2,
        );
        weights[i - 1] += h00;
        weights[i] += h01;
        // a knot's slope, as weights of its neighbours' values (even spacing: central
        // differences inside, the end segment's secant at the ends)
        let mut slope = |k: usize, scale: f64| {
            let (lo, hi) = (k.saturating_sub(1), (k + 1).min(last));
            let span = nodes[hi] - nodes[lo];
            weights[hi] += scale * h / span;
            weights[lo] -= scale * h / span;
        };
        slope(i - 1, h10);
        slope(i, h11);
    }
    [weights[1], weights[2], weights[3], weights[4]]
}

/// The reduced model of a [`PoseInterpolator`](super::PoseInterpolator)'s dihedral blend (see the [module](self)).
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
    /// Per pose, the snapshots along its weight (no knots for the reference); the reference
    /// pose is snapshot [`REFERENCE_SNAPSHOT`].
    axes: Vec<Axis>,
    /// Per pair of non-reference poses, its cross term.
    pairs: Vec<PairTerm>,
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
    /// What the model's certificate found when it was built.
    certificate: ReducedCertificate,
    /// See [`ReducedCertificate::guard_limit`].
    guard_limit: f64,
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
impl ReducedInterpolator {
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

    /// What the model's certificate found when it was built.
    pub fn certificate(&self) -> &ReducedCertificate {
        &self.certificate
    }

    /// Whether `weights` lie in the box the model was certified for.
    pub fn is_inside_box(&self, weights: &[f64]) -> bool {
        self.axes
            .iter()
            .zip(weights)
            .all(|(a, &w)| a.knots.is_empty() || (a.lower..=a.upper).contains(&w))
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
    /// [`PoseInterpolator::blend`](super::PoseInterpolator::blend)) into `out` (#V) (steps 4–6 of the [module](self); a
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
        let (iterations, converged, initial_energy, energy) =
            if params.refinement_iterations == 0 || r == 0 {
                self.interpolated(weights, &mut ws.q);
                ws.started = false;
                (0, true, None, None)
            } else {
                let (i, c, e0, e) = self.refine(weights, params, prior, ws);
                (i, c, Some(e0), Some(e))
            };
        let q = std::mem::take(&mut ws.q);
        let mut guard_error = self.guard_error(weights, &q, ws);
        ws.q = q;
        let refined = initial_energy.is_some().then(|| {
            let guess = std::mem::take(&mut ws.guess);
            let interpolated_error = self.guard_error(weights, &guess, ws);
            let kept = guard_error <= interpolated_error
                && self.shift(&ws.q, &guess) <= self.shift_allowance();
            if !kept {
                ws.q.copy_from_slice(&guess);
                guard_error = interpolated_error;
            }
            ws.guess = guess;
            kept
        });
        // coefficients this large would leave single precision's range in the positions
        let sound = ws.q.iter().all(|x| x.abs() <= 1e18);
        if !(guard_error <= self.guard_limit && sound) {
            ws.started = false;
            return Err(InterpolationError::ReducedGuard {
                error: guard_error,
                limit: self.guard_limit,
            });
        }
        self.positions(&ws.q, &mut ws.q32, out);
        let report = ReducedReport {
            iterations,
            converged,
            initial_energy,
            energy,
            refined,
            guard_error,
            inside_box: self.is_inside_box(weights),
            time: start.elapsed(),
        };
        ws.report = Some(report);
        Ok(report)
    }

    /// The largest distance `mean + B a` and `mean + B b` can have at a vertex, as a fraction of
    /// the reference's bounding-box diagonal: `‖a − b‖` (the basis is orthonormal), scaled.
    fn shift(&self, a: &[f64], b: &[f64]) -> f64 {
        let squared: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
        // `coefficient_scale` is `1 / (#V · d²)`
        (squared * self.coefficient_scale * self.mean.len() as f64).sqrt()
    }

    /// How far a refinement may move a vertex from the interpolated coefficients' shape (a
    /// fraction of the diagonal): what the certificate's largest distance leaves of its bound.
    fn shift_allowance(&self) -> f64 {
        (ReducedCertificate::DISTANCE_BOUND - self.certificate.max_distance).max(0.0)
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

    /// The coefficients at `weights`: the poses' contributions ([`Self::additive`]) and each
    /// pair's cross term.
    fn interpolated(&self, weights: &[f64], q: &mut [f64]) {
        self.additive(weights, q);
        for pair in &self.pairs {
            let (u, v) = (
                pair_spline(weights[pair.poses[0] as usize]),
                pair_spline(weights[pair.poses[1] as usize]),
            );
            for (g, d) in pair.differences.iter().enumerate() {
                let f = u[g / 4] * v[g % 4];
                for (x, d) in q.iter_mut().zip(d) {
                    *x += f * d;
                }
            }
        }
    }

    /// The snapshots' coefficients at `weights`: the reference's, plus along each pose's weight
    /// the interpolation of its snapshots' less the reference's: a cubic Hermite spline through
    /// its knots (limited parabolic slopes, see [`slope`], so that parts turning between two
    /// knots do not shrink as a straight blend does, and no coefficient is thrown far past its
    /// knots' values however unevenly they are spaced), one knot or the other across a segment
    /// where the dihedral blend itself jumps, and extended linearly past the ends.
    fn additive(&self, weights: &[f64], q: &mut [f64]) {
        let r = self.modes;
        let coefficients = |s: usize| &self.coefficients[s * r..(s + 1) * r];
        let base = coefficients(REFERENCE_SNAPSHOT);
        q.copy_from_slice(base);
        for (axis, &w) in self.axes.iter().zip(weights) {
            let knots = &axis.knots;
            let last = knots.len().saturating_sub(1);
            if last == 0 {
                continue;
            }
            // the segment [i − 1, i] holding w, or the end segment w lies beyond
            let i = knots.partition_point(|&(t, _)| t <= w).clamp(1, last);
            let (t1, t2) = (knots[i - 1].0, knots[i].0);
            let h = t2 - t1;
            if h.is_nan() || h <= 0.0 {
                continue;
            }
            let f = (w - t1) / h;
            let (p1, p2) = (coefficients(knots[i - 1].1), coefficients(knots[i].1));
            // the neighbours that shape the slopes: not across a jump
            let left = (i >= 2 && !axis.breaks[i - 2])
                .then(|| (t1 - knots[i - 2].0, coefficients(knots[i - 2].1)));
            let right = (i < last && !axis.breaks[i])
                .then(|| (knots[i + 1].0 - t2, coefficients(knots[i + 1].1)));
            let (f2, f3) = (f * f, f * f * f);
            let hermite = [
                2.0 * f3 - 3.0 * f2 + 1.0,
                f3 - 2.0 * f2 + f,
                3.0 * f2 - 2.0 * f3,
                f3 - f2,
            ];
            for (j, x) in q.iter_mut().enumerate() {
                let (b, c) = (p1[j], p2[j]);
                let value = if axis.breaks[i - 1] {
                    if f < 0.5 { b } else { c }
                } else if !(0.0..=1.0).contains(&f) {
                    b + (c - b) * f
                } else {
                    let s = (c - b) / h;
                    let m1 = left.map_or(s, |(h0, p0)| slope((b - p0[j]) / h0, h0, s, h));
                    let m2 = right.map_or(s, |(h3, p3)| slope(s, h, (p3[j] - c) / h3, h3));
                    hermite[0] * b + hermite[1] * h * m1 + hermite[2] * c + hermite[3] * h * m2
                };
                *x += value - base[j];
            }
        }
    }
}
