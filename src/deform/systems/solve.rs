//! [`DeformSystems::Solve`](crate::deform::DeformSystems::Solve): the frame's solve of every
//! ready deformable, in parallel across deformables, and the report of failed solves.

use std::time::Instant;

use bevy::ecs::batching::BatchingStrategy;
use bevy::prelude::*;
use bevy::tasks::ComputeTaskPool;

use crate::deform::state::{Phase, Ready};
use crate::deform::{
    DeformSettings, DeformableFailed, DeformableStage, DeformableState, DeformableStats,
};
use crate::runtime::budget::{Candidate, Dealer};

/// Runs the ARAP iterations (or the Poisson solve) of every ready deformable whose shape is not
/// final, within the frame budget when there is one, and triggers [`DeformableFailed`] once for
/// each whose solves started failing. A failed or non-finite solve leaves the mesh as it was and
/// starts the next frame from the rest shape.
pub(crate) fn solve_deformers(
    mut commands: Commands,
    mut deformables: Query<(Entity, &mut DeformableState, &mut DeformableStats)>,
    settings: Res<DeformSettings>,
    mut dealer: Local<Dealer>,
    mut due: Local<Vec<Entity>>,
) {
    if let Some(budget) = settings.frame_budget_ms {
        deal(&mut deformables, budget, &mut dealer, &mut due);
    }
    deformables
        .par_iter_mut()
        // one deformable per task: a solve is heavy, and the few a frame budget deals must not
        // land in one batch on one thread
        .batching_strategy(BatchingStrategy::fixed(1))
        .for_each(|(_, mut state, mut stats)| {
            if let Phase::Ready(ready) = &mut state.phase {
                solve_one(ready, &mut stats);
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
                stage: DeformableStage::Solve,
                error,
            });
        }
    }
}

/// One ready deformable's solve of the frame, within its allotment of the frame budget: its
/// stats and estimates recorded, or its failure kept to be reported (once) and the next frame
/// started from the rest shape.
fn solve_one(ready: &mut Ready, stats: &mut DeformableStats) {
    // a frame beside a build, or the first of a new solver, is not a steady one
    let unsteady = ready.is_building() || ready.solver.take_fresh();
    let Some(active) = ready.solver.active_mut() else {
        return;
    };
    match ready.allotment.take() {
        Some(0) => {
            ready.estimate.skipped();
            stats.waiting_frames = ready.estimate.waited;
            return;
        }
        Some(n) => active.engine.limit_iterations(n),
        None => {}
    }
    let clock = Instant::now();
    let report = match active.engine.solve(&mut ready.positions) {
        Ok(report) => report,
        Err(error) => {
            ready.reset_to_rest();
            if !std::mem::replace(&mut ready.failing, true) {
                ready.solve_failure = Some(error);
            }
            return;
        }
    };
    ready.failing = false;
    // a solve that found the shape at its minimum changed nothing: the mesh is not rewritten
    // (and not re-uploaded)
    ready.needs_write |= report.iterations > 0;
    let solve_ms = clock.elapsed().as_secs_f32() * 1e3;
    let (energies, seconds) = (active.engine.energies(), active.engine.iteration_seconds());
    ready
        .estimate
        .record(energies, seconds, solve_ms, report.iterations);
    // what a solve costs with the cores to itself, for the frames during a build
    if !unsteady {
        ready
            .steady
            .record(energies, seconds, solve_ms, report.iterations);
    }
    *stats = DeformableStats {
        energy: report.energy,
        iterations: report.iterations as u32,
        solve_ms,
        solver_vertices: ready.positions.len() as u32,
        waiting_frames: 0,
    };
}

/// Deals the frame budget among the deformables due (see [`crate::runtime::budget`]): each gets
/// its share in `allotment`.
fn deal(
    deformables: &mut Query<(Entity, &mut DeformableState, &mut DeformableStats)>,
    budget_ms: f32,
    dealer: &mut Dealer,
    due: &mut Vec<Entity>,
) {
    dealer.clear();
    due.clear();
    for (entity, state, _) in deformables.iter() {
        let Phase::Ready(ready) = &state.phase else {
            continue;
        };
        let Some(active) = ready.solver.active().filter(|a| !a.engine.is_idle()) else {
            continue;
        };
        dealer.learn(&ready.estimate, ready.positions.len());
        dealer.candidates.push(Candidate {
            estimate: ready.estimate,
            vertices: ready.positions.len(),
            most: active.engine.most_iterations(),
            iterative: active.engine.is_iterative(),
        });
        due.push(entity);
    }
    let threads = ComputeTaskPool::try_get().map_or(1, |pool| pool.thread_num());
    let allotted = dealer.deal(budget_ms, threads);
    for (&entity, &n) in due.iter().zip(allotted) {
        if let Ok((_, mut state, _)) = deformables.get_mut(entity)
            && let Phase::Ready(ready) = &mut state.bypass_change_detection().phase
        {
            ready.allotment = Some(n);
        }
    }
}

/// The run condition of [`solve_deformers`]: some deformable's shape is not final (a frame where
/// every shape is settled costs no system at all).
pub(crate) fn any_solve_due(deformables: Query<&DeformableState>) -> bool {
    deformables.iter().any(DeformableState::solve_due)
}
