//! The run-time guard of a reduced blend: the sampled edges' lengths against the blended ones,
//! before any position is written.

use super::refine::blended;
use super::{ReducedInterpolator, ReducedWorkspace};

impl ReducedInterpolator {
    /// The mean over the sampled edges of `|l − l*| / l*` for coefficients `q` at `weights`
    /// (`l*` the blended length, as [`PoseInterpolator::edge_length_error`] measures it over
    /// every edge): `O(cubature · r)`. Infinite when not finite.
    ///
    /// [`PoseInterpolator::edge_length_error`]: crate::interpolation::PoseInterpolator::edge_length_error
    pub(super) fn guard_error(&self, weights: &[f64], q: &[f64], ws: &mut ReducedWorkspace) -> f64 {
        // the sampled edges' ends come first among the sampled vertices
        let ends = self
            .edges
            .iter()
            .map(|e| e.ends[0].max(e.ends[1]) as usize + 1)
            .max()
            .unwrap_or(0);
        self.place_first(ends, q, ws);
        let (k, reference) = (self.pose_count, self.reference);
        let mut sum = 0.0;
        for (e, term) in self.edges.iter().enumerate() {
            let rest = self.edge_values[e * k + reference];
            let target = blended(&self.edge_values, e, k, reference, weights).max(1e-6 * rest);
            let [a, b] = term.ends.map(|v| ws.x[v as usize]);
            sum += (a.distance(b) - target).abs() / target;
        }
        let error = sum / self.edges.len().max(1) as f64;
        if error.is_finite() {
            error
        } else {
            f64::INFINITY
        }
    }
}
