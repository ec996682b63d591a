//! Step 1 of the reduced model: the snapshots, converged dihedral blends along each pose's
//! weight (as far as the dihedral blend stays sound) and, with three poses or more, at each
//! pair's grid.

use glam::Vec3;

use super::{Axis, PAIR_NODES, ReducedOptions};
use crate::interpolation::{InterpolationError, InterpolationMethod, PoseInterpolator};

/// The method the snapshots are blended with.
pub(super) const DIHEDRAL: InterpolationMethod = InterpolationMethod::Dihedral {
    orthonormalize: true,
};

/// A full dihedral blend whose mean edge-length error (see
/// [`PoseInterpolator::edge_length_error`]) is past this is unsound: the blended lengths have
/// been extrapolated to nothing, and the shape is no longer one the poses describe. The reduced
/// model's extrapolation box ends before the first such weight.
pub(super) const UNSOUND_EDGE_ERROR: f64 = 0.25;

/// Halvings of the step that finds where, between a sound and an unsound snapshot, the box ends.
const BOX_BISECTIONS: usize = 4;

/// The snapshots a model is built from, with their weights and where each sits.
#[derive(Debug, Default)]
pub(super) struct Snapshots {
    pub(super) weights: Vec<Vec<f64>>,
    pub(super) positions: Vec<Vec<Vec3>>,
    /// Per pose, its knots (empty for the reference).
    pub(super) axes: Vec<Axis>,
    /// Per pair of non-reference poses, the pair and its grid's snapshots (`[i * 4 + j]` at
    /// `(PAIR_NODES[i], PAIR_NODES[j])`).
    pub(super) pairs: Vec<([u32; 2], Vec<usize>)>,
}

impl Snapshots {
    /// Adds a snapshot and returns its index.
    pub(super) fn push(&mut self, weights: Vec<f64>, positions: Vec<Vec3>) -> usize {
        self.weights.push(weights);
        self.positions.push(positions);
        self.positions.len() - 1
    }

    /// The reference pose, then each other pose's axis, then each pair's grid.
    pub(super) fn new(
        interp: &PoseInterpolator,
        options: &ReducedOptions,
    ) -> Result<Self, InterpolationError> {
        let k = interp.pose_count();
        let reference = interp.reference();
        let mut snapshots = Self {
            axes: vec![Axis::default(); k],
            ..Self::default()
        };
        let reference_pose = interp.poses[reference]
            .iter()
            .map(|p| p.as_vec3())
            .collect();
        snapshots.push(vec![0.0; k], reference_pose);
        for a in 0..k {
            if a != reference {
                snapshots.walk_axis(interp, options, a)?;
            }
        }
        for a in 0..k {
            for b in a + 1..k {
                if a != reference && b != reference {
                    snapshots.pair_grid(interp, options, [a, b])?;
                }
            }
        }
        Ok(snapshots)
    }

    /// Pose `a`'s axis: outwards from the reference both ways in steps of
    /// `1 / samples_per_unit`, each blend warm-started from the last; inside `[0, 1]` every step,
    /// past it until the extrapolation ends or the blend turns unsound (the box then ends at the
    /// last sound weight, found to `1 / (16 samples_per_unit)`). The pose itself at weight 1.
    fn walk_axis(
        &mut self,
        interp: &PoseInterpolator,
        options: &ReducedOptions,
        a: usize,
    ) -> Result<(), InterpolationError> {
        let k = interp.pose_count();
        let step = 1.0 / options.samples_per_unit as f64;
        let beyond = (options.extrapolation * options.samples_per_unit as f64).ceil() as i64;
        let unit = options.samples_per_unit as i64;
        let mut knots = vec![(0.0, 0)];
        let mut ends = [0.0, 0.0];
        for (sign, last) in [(1.0, unit + beyond), (-1.0, beyond)] {
            let mut ws = interp.workspace();
            ws.set_dihedral_params(options.snapshot_params);
            let mut sound = 0.0;
            for i in 1..=last {
                let t = sign * i as f64 * step;
                let t = if sign > 0.0 {
                    t.min(1.0 + options.extrapolation)
                } else {
                    t.max(-options.extrapolation)
                };
                let positions = if i == unit && sign > 0.0 {
                    interp.poses[a].iter().map(|p| p.as_vec3()).collect()
                } else {
                    let blend = axis_blend(interp, &mut ws, a, t)?;
                    if !(0.0..=1.0).contains(&t) && !sound_blend(interp, a, t, &blend)? {
                        if let Some((t, p)) = self.box_end(interp, options, a, sound, t)? {
                            let w = axis_weights(k, a, t);
                            knots.push((t, self.push(w, p)));
                            sound = t;
                        }
                        break;
                    }
                    blend
                };
                knots.push((t, self.push(axis_weights(k, a, t), positions)));
                sound = t;
            }
            ends[usize::from(sign < 0.0)] = sound;
        }
        knots.sort_by(|x, y| x.0.total_cmp(&y.0));
        let segments = knots.len().saturating_sub(1);
        self.axes[a] = Axis {
            knots,
            breaks: vec![false; segments],
            lower: ends[1],
            upper: ends[0],
        };
        Ok(())
    }

    /// Between `sound` and `unsound`, the furthest sound weight bisection finds, and its blend
    /// (`None` when it finds none past `sound`).
    #[allow(clippy::type_complexity)]
    fn box_end(
        &self,
        interp: &PoseInterpolator,
        options: &ReducedOptions,
        a: usize,
        mut sound: f64,
        mut unsound: f64,
    ) -> Result<Option<(f64, Vec<Vec3>)>, InterpolationError> {
        let mut ws = interp.workspace();
        ws.set_dihedral_params(options.snapshot_params);
        let mut found = None;
        for _ in 0..BOX_BISECTIONS {
            let t = 0.5 * (sound + unsound);
            let blend = axis_blend(interp, &mut ws, a, t)?;
            if sound_blend(interp, a, t, &blend)? {
                sound = t;
                found = Some((t, blend));
            } else {
                unsound = t;
            }
        }
        Ok(found)
    }

    /// The pair `[a, b]`'s grid of snapshots.
    fn pair_grid(
        &mut self,
        interp: &PoseInterpolator,
        options: &ReducedOptions,
        [a, b]: [usize; 2],
    ) -> Result<(), InterpolationError> {
        let k = interp.pose_count();
        let mut ws = interp.workspace();
        ws.set_dihedral_params(options.snapshot_params);
        let mut out = vec![Vec3::ZERO; interp.vertex_count()];
        let mut grid = Vec::with_capacity(PAIR_NODES.len() * PAIR_NODES.len());
        for u in PAIR_NODES {
            for v in PAIR_NODES {
                let mut w = vec![0.0; k];
                (w[a], w[b]) = (u, v);
                interp.blend(DIHEDRAL, &w, &mut out, &mut ws)?;
                grid.push(self.push(w, out.clone()));
            }
        }
        self.pairs.push(([a as u32, b as u32], grid));
        Ok(())
    }
}

/// The weights that give pose `a` the weight `t` and the others none.
pub(super) fn axis_weights(k: usize, a: usize, t: f64) -> Vec<f64> {
    let mut w = vec![0.0; k];
    w[a] = t;
    w
}

/// The dihedral blend at pose `a`'s weight `t`.
fn axis_blend(
    interp: &PoseInterpolator,
    ws: &mut crate::interpolation::InterpolationWorkspace,
    a: usize,
    t: f64,
) -> Result<Vec<Vec3>, InterpolationError> {
    let mut out = vec![Vec3::ZERO; interp.vertex_count()];
    interp.blend(
        DIHEDRAL,
        &axis_weights(interp.pose_count(), a, t),
        &mut out,
        ws,
    )?;
    Ok(out)
}

/// Whether a blend at pose `a`'s weight `t` is sound (finite, its edge lengths within
/// [`UNSOUND_EDGE_ERROR`] of the blended ones).
fn sound_blend(
    interp: &PoseInterpolator,
    a: usize,
    t: f64,
    blend: &[Vec3],
) -> Result<bool, InterpolationError> {
    if blend.iter().any(|p| !p.is_finite()) {
        return Ok(false);
    }
    let error = interp.edge_length_error(&axis_weights(interp.pose_count(), a, t), blend)?;
    Ok(error <= UNSOUND_EDGE_ERROR)
}
