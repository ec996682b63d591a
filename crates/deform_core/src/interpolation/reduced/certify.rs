//! The reduced model's certificate: the model checked against the full dihedral blend at
//! weights it was not built from, and refined (a knot added where it misses) until it holds or
//! is refused.

use std::time::Duration;

use glam::Vec3;

use super::snapshots::{DIHEDRAL, Snapshots, axis_weights};
use super::{Axis, ReducedInterpolator, ReducedOptions};
use crate::interpolation::{InterpolationError, InterpolationWorkspace, PoseInterpolator};

/// What a reduced model's certificate found when it was built: the largest errors against the
/// full (converged) dihedral blend over every weight it checked, and where the model holds.
///
/// The checked weights: along each pose's weight, the quarters of every segment between two
/// snapshots, and `0.01`, `0.02` and `0.04` on either side of 0 and 1 (within the box); with
/// three poses or more, each pair of non-reference poses at eight weights between its grid's (each weight an odd multiple of ⅛). Where a check
/// misses [`Self::EDGE_ERROR_RATIO`], [`Self::EDGE_ERROR_ALLOWANCE`] or
/// [`Self::DISTANCE_BOUND`], the full blend there becomes a snapshot and the two new segments'
/// middles are checked in turn; a segment narrower than `1 / (32 samples_per_unit)` that still
/// misses holds a jump of the dihedral blend itself (its placement turning over), and the model
/// steps there too (see [`Self::discontinuities`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReducedCertificate {
    /// Weights checked, each against a converged dihedral blend.
    pub checks: usize,
    /// The largest distance of a vertex from the full blend, as a fraction of the full blend's
    /// bounding-box diagonal.
    pub max_distance: f64,
    /// The weights of `max_distance`.
    pub max_distance_weights: Vec<f64>,
    /// The largest mean edge-length error (see
    /// [`PoseInterpolator::edge_length_error`]) of the model at a checked weight.
    pub max_edge_error: f64,
    /// The largest excess of the model's mean edge-length error over the full blend's,
    /// `e − EDGE_ERROR_RATIO · e_full`, at most [`Self::EDGE_ERROR_ALLOWANCE`].
    pub max_edge_excess: f64,
    /// The weights of `max_edge_excess`.
    pub max_edge_excess_weights: Vec<f64>,
    /// Per pose, the weights `[lower, upper]` the model was built and checked for (the
    /// reference's is `[0, 0]`): `[−extrapolation, 1 + extrapolation]` unless the dihedral blend
    /// turns unsound sooner (its lengths extrapolated to nothing).
    pub boxes: Vec<[f64; 2]>,
    /// Where the full dihedral blend itself jumps: `(pose, from, to)`, a segment narrower than
    /// the refinement goes inside which the model steps from one side to the other.
    pub discontinuities: Vec<(usize, f64, f64)>,
    /// Snapshots the refinement added.
    pub refinements: usize,
    /// The run-time guard's limit: a blend whose sampled mean edge-length error is past it is
    /// refused with [`InterpolationError::ReducedGuard`]. Twice the largest the checks and the
    /// snapshots showed, and at least 0.02.
    pub guard_limit: f64,
    /// How long building and certifying took.
    pub time: Duration,
}

impl ReducedCertificate {
    /// A model's mean edge-length error may be at most this many times the full blend's...
    pub const EDGE_ERROR_RATIO: f64 = 1.5;
    /// ...plus this (0.2 % of each edge's length, on average).
    pub const EDGE_ERROR_ALLOWANCE: f64 = 0.002;
    /// A vertex may be at most this fraction of the full blend's bounding-box diagonal from it.
    pub const DISTANCE_BOUND: f64 = 0.01;
    /// The share of [`Self::EDGE_ERROR_ALLOWANCE`] and of [`Self::DISTANCE_BOUND`] a checked
    /// weight must meet, so that the weights between the checks meet the whole of them.
    pub const CHECK_MARGIN: f64 = 0.7;
}

/// Refinement rounds before a model that still misses is refused.
const MAX_ROUNDS: usize = 40;

/// One checked weight and the full blend there.
struct Check {
    weights: Vec<f64>,
    /// The pose whose axis holds it (`None` for a pair's check).
    axis: Option<usize>,
    full: Vec<Vec3>,
    full_error: f64,
    diagonal: f64,
}

/// What a check found.
#[derive(Clone, Copy)]
struct Found {
    distance: f64,
    edge_error: f64,
    guard_error: f64,
}

impl Found {
    fn holds(&self, check: &Check) -> bool {
        self.distance <= ReducedCertificate::CHECK_MARGIN * ReducedCertificate::DISTANCE_BOUND
            && self.excess(check)
                <= ReducedCertificate::CHECK_MARGIN * ReducedCertificate::EDGE_ERROR_ALLOWANCE
    }

    fn excess(&self, check: &Check) -> f64 {
        self.edge_error - ReducedCertificate::EDGE_ERROR_RATIO * check.full_error
    }
}

impl ReducedInterpolator {
    /// Steps 2–3 from `snapshots`, checked, refined where a check misses, until every check
    /// holds; refused with [`InterpolationError::ReducedUncertified`] otherwise.
    pub(super) fn certified(
        interp: &PoseInterpolator,
        options: &ReducedOptions,
        snapshots: &mut Snapshots,
    ) -> Result<(Self, ReducedCertificate), InterpolationError> {
        let mut checks = Vec::new();
        // one workspace for every check, each blend warm-started from the last
        let mut ws = interp.workspace();
        ws.set_dihedral_params(options.snapshot_params);
        for a in 0..snapshots.axes.len() {
            let axis = &snapshots.axes[a];
            let mut at: Vec<f64> = axis
                .knots
                .windows(2)
                .flat_map(|s| [0.25, 0.5, 0.75].map(|f| s[0].0 + f * (s[1].0 - s[0].0)))
                .collect();
            for pose in [0.0, 1.0] {
                for d in [0.01, 0.02, 0.04] {
                    at.extend([pose - d, pose + d]);
                }
            }
            at.retain(|&t| t > axis.lower && t < axis.upper && !is_knot(axis, t));
            at.sort_by(f64::total_cmp);
            for t in at {
                let w = axis_weights(interp.pose_count(), a, t);
                checks.push(Check::new(interp, &mut ws, w, Some(a))?);
            }
        }
        for &([a, b], _) in &snapshots.pairs {
            for (u, v) in [
                (0.125, 0.125),
                (0.375, 0.375),
                (0.625, 0.625),
                (0.875, 0.875),
                (0.125, 0.875),
                (0.875, 0.125),
                (0.375, 0.625),
                (0.625, 0.375),
            ] {
                let mut w = vec![0.0; interp.pose_count()];
                (w[a as usize], w[b as usize]) = (u, v);
                checks.push(Check::new(interp, &mut ws, w, None)?);
            }
        }
        let mut refinements = 0;
        let mut checked = checks.len();
        for _ in 0..MAX_ROUNDS {
            let model = Self::assemble(interp, options, snapshots);
            let found: Vec<Found> = checks.iter().map(|c| model.check(interp, c)).collect();
            let failing: Vec<usize> = (0..checks.len())
                .filter(|&c| !found[c].holds(&checks[c]) && !in_break(snapshots, &checks[c]))
                .collect();
            if failing.is_empty() {
                let mut certificate = certificate(snapshots, &checks, &found, refinements, checked);
                // the knots' own errors too (the box's ends among them): the full blend's there
                let mut ws = model.workspace();
                let mut q = vec![0.0; model.modes];
                for w in &snapshots.weights {
                    model.interpolated(w, &mut q);
                    let e = model.guard_error(w, &q, &mut ws);
                    certificate.guard_limit = certificate.guard_limit.max(2.0 * e);
                }
                let mut model = model;
                model.guard_limit = certificate.guard_limit;
                return Ok((model, certificate));
            }
            if let Some(&c) = failing.iter().find(|&&c| checks[c].axis.is_none()) {
                return Err(uncertified(&checks[c], &found[c]));
            }
            let worst = uncertified(&checks[failing[0]], &found[failing[0]]);
            let added = refine(interp, options, &mut ws, snapshots, &mut checks, &failing)?;
            refinements += added.0;
            checked += added.1;
            if snapshots.positions.len() > Self::MAX_SNAPSHOTS {
                return Err(worst);
            }
        }
        let model = Self::assemble(interp, options, snapshots);
        let worst = checks
            .iter()
            .map(|c| (c, model.check(interp, c)))
            .find(|(c, f)| !f.holds(c) && !in_break(snapshots, c))
            .map(|(c, f)| uncertified(c, &f));
        Err(worst.unwrap_or(InterpolationError::ReducedOption {
            option: "samples_per_unit",
            value: options.samples_per_unit as f64,
            expected: "more: the certificate's refinement did not settle",
        }))
    }

    /// The model at a check's weights against the full blend there.
    fn check(&self, interp: &PoseInterpolator, check: &Check) -> Found {
        let r = self.modes;
        let mut q = vec![0.0; r];
        let mut q32 = vec![0.0; r];
        let mut out = vec![Vec3::ZERO; check.full.len()];
        self.interpolated(&check.weights, &mut q);
        self.positions(&q, &mut q32, &mut out);
        let distance = out
            .iter()
            .zip(&check.full)
            .map(|(a, b)| a.as_dvec3().distance(b.as_dvec3()))
            .fold(0.0, f64::max)
            / check.diagonal;
        let mut ws = self.workspace();
        Found {
            distance: if distance.is_finite() {
                distance
            } else {
                f64::INFINITY
            },
            edge_error: interp
                .edge_length_error(&check.weights, &out)
                .ok()
                .filter(|e| e.is_finite())
                .unwrap_or(f64::INFINITY),
            guard_error: self.guard_error(&check.weights, &q, &mut ws),
        }
    }
}

impl Check {
    /// The full blend at `weights` (with `ws`, warm-started from its last blend).
    fn new(
        interp: &PoseInterpolator,
        ws: &mut InterpolationWorkspace,
        weights: Vec<f64>,
        axis: Option<usize>,
    ) -> Result<Self, InterpolationError> {
        let mut full = vec![Vec3::ZERO; interp.vertex_count()];
        interp.blend(DIHEDRAL, &weights, &mut full, ws)?;
        let full_error = interp.edge_length_error(&weights, &full)?;
        let (lo, hi) = full.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), p| (lo.min(*p), hi.max(*p)),
        );
        Ok(Self {
            weights,
            axis,
            full,
            full_error,
            diagonal: lo.as_dvec3().distance(hi.as_dvec3()).max(f64::MIN_POSITIVE),
        })
    }
}

/// One round of refinement: per axis segment holding a failing check, the check's full blend
/// made a knot and the two new segments' middles checked; a segment too narrow to split marked
/// as a jump. Returns the snapshots and the checks added.
fn refine(
    interp: &PoseInterpolator,
    options: &ReducedOptions,
    ws: &mut InterpolationWorkspace,
    snapshots: &mut Snapshots,
    checks: &mut Vec<Check>,
    failing: &[usize],
) -> Result<(usize, usize), InterpolationError> {
    let narrowest = 1.0 / (32.0 * options.samples_per_unit as f64);
    let mut split = Vec::new();
    for &c in failing {
        let (Some(a), t) = (
            checks[c].axis,
            checks[c].weights[checks[c].axis.unwrap_or(0)],
        ) else {
            continue;
        };
        let axis = &mut snapshots.axes[a];
        let i = segment(axis, t);
        if is_knot(axis, t) {
            continue;
        }
        if axis.knots[i + 1].0 - axis.knots[i].0 <= narrowest {
            axis.breaks[i] = true;
        } else if !split.iter().any(|&(b, j, _)| b == a && j == i) {
            split.push((a, i, c));
        }
    }
    let mut added = (0, 0);
    // the checks taken out, later ones first so that the indices still to take stay as they
    // were; then the knots put in, later segments first for the same reason
    split.sort_by_key(|x| std::cmp::Reverse(x.2));
    let mut taken: Vec<(usize, usize, Check)> = split
        .into_iter()
        .map(|(a, i, c)| (a, i, checks.swap_remove(c)))
        .collect();
    taken.sort_by_key(|x| std::cmp::Reverse((x.0, x.1)));
    for (a, i, check) in taken {
        let t = check.weights[a];
        let s = snapshots.push(check.weights, check.full);
        let axis = &mut snapshots.axes[a];
        axis.knots.insert(i + 1, (t, s));
        axis.breaks.insert(i + 1, false);
        added.0 += 1;
        for middle in [0.5 * (axis.knots[i].0 + t), 0.5 * (t + axis.knots[i + 2].0)] {
            let w = axis_weights(interp.pose_count(), a, middle);
            if checks.iter().any(|c| c.weights == w) {
                continue;
            }
            checks.push(Check::new(interp, ws, w, Some(a))?);
            added.1 += 1;
        }
    }
    Ok(added)
}

/// The segment of `axis` that holds `t` (inside its knots).
fn segment(axis: &Axis, t: f64) -> usize {
    let last = axis.knots.len() - 1;
    axis.knots.partition_point(|&(x, _)| x <= t).clamp(1, last) - 1
}

fn is_knot(axis: &Axis, t: f64) -> bool {
    axis.knots.iter().any(|&(x, _)| (x - t).abs() < 1e-12)
}

/// Whether a check lies in a segment where the dihedral blend jumps.
fn in_break(snapshots: &Snapshots, check: &Check) -> bool {
    check.axis.is_some_and(|a| {
        let axis = &snapshots.axes[a];
        axis.breaks[segment(axis, check.weights[a])]
    })
}

fn uncertified(check: &Check, found: &Found) -> InterpolationError {
    InterpolationError::ReducedUncertified {
        weights: check.weights.clone(),
        distance: found.distance,
        edge_error: found.edge_error,
        full_edge_error: check.full_error,
    }
}

/// The certificate of checks that all hold.
fn certificate(
    snapshots: &Snapshots,
    checks: &[Check],
    found: &[Found],
    refinements: usize,
    checked: usize,
) -> ReducedCertificate {
    let mut c = ReducedCertificate {
        checks: checked,
        max_edge_excess: f64::NEG_INFINITY,
        boxes: snapshots.axes.iter().map(|a| [a.lower, a.upper]).collect(),
        refinements,
        ..ReducedCertificate::default()
    };
    let mut guard: f64 = 0.0;
    for (check, f) in checks.iter().zip(found) {
        if in_break(snapshots, check) {
            continue;
        }
        if f.distance > c.max_distance {
            c.max_distance = f.distance;
            c.max_distance_weights.clone_from(&check.weights);
        }
        if f.excess(check) > c.max_edge_excess {
            c.max_edge_excess = f.excess(check);
            c.max_edge_excess_weights.clone_from(&check.weights);
        }
        c.max_edge_error = c.max_edge_error.max(f.edge_error);
        guard = guard.max(f.guard_error);
    }
    if checks.is_empty() {
        c.max_edge_excess = 0.0;
    }
    for (a, axis) in snapshots.axes.iter().enumerate() {
        for (i, _) in axis.breaks.iter().enumerate().filter(|(_, b)| **b) {
            c.discontinuities
                .push((a, axis.knots[i].0, axis.knots[i + 1].0));
        }
    }
    // twice the worst the checks saw, and never below a mean error of 2 %
    c.guard_limit = (2.0 * guard).max(0.02);
    c
}
