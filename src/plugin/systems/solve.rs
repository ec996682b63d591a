//! [`DeformSystems::Solve`](crate::plugin::DeformSystems::Solve): the frame's solve of every
//! ready deformable, in parallel across deformables, and the report of failed solves.

use std::time::Instant;

use bevy::prelude::*;

use crate::components::DeformStats;
use crate::plugin::events::{DeformStage, DeformableFailed};
use crate::plugin::state::{DeformerState, Phase};

/// Runs the ARAP iterations (or the Poisson solve) of every ready deformable, and triggers
/// [`DeformableFailed`] once for each whose solves started failing. A failed or non-finite solve
/// leaves the mesh as it was and starts the next frame from the rest shape.
pub(crate) fn solve_deformers(
    mut commands: Commands,
    mut deformables: Query<(Entity, &mut DeformerState, &mut DeformStats)>,
) {
    deformables
        .par_iter_mut()
        .for_each(|(_, mut state, mut stats)| {
            let Phase::Ready(ready) = &mut state.phase else {
                return;
            };
            let Some(active) = &mut ready.active else {
                return;
            };
            let clock = Instant::now();
            match active.engine.solve(&mut ready.positions) {
                Ok(report) => {
                    ready.failing = false;
                    // a solve that found the shape at its minimum changed nothing: the mesh is
                    // not rewritten (and not re-uploaded)
                    ready.needs_write |= report.iterations > 0;
                    *stats = DeformStats {
                        energy: report.energy,
                        iterations: report.iterations as u32,
                        solve_ms: clock.elapsed().as_secs_f32() * 1e3,
                        solver_vertices: ready.positions.len() as u32,
                    };
                }
                Err(error) => {
                    ready.reset_to_rest();
                    if !std::mem::replace(&mut ready.failing, true) {
                        ready.solve_failure = Some(error);
                    }
                }
            }
        });
    for (entity, mut state, _) in &mut deformables {
        let Phase::Ready(ready) = &mut state.bypass_change_detection().phase else {
            continue;
        };
        if let Some(error) = ready.solve_failure.take() {
            warn!("deformable {entity}: solve failed, the last good shape stays: {error}");
            commands.trigger(DeformableFailed {
                entity,
                stage: DeformStage::Solve,
                error,
            });
        }
    }
}

/// The run condition of [`solve_deformers`]: some deformable's shape is not final (a frame where
/// every shape is settled costs no system at all).
pub(crate) fn any_solve_due(deformables: Query<&DeformerState>) -> bool {
    deformables.iter().any(DeformerState::solve_due)
}
