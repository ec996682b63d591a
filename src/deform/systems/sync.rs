//! [`DeformSystems::SyncHandles`](crate::deform::DeformSystems::SyncHandles): each handle's
//! transform relative to its rest placement, read into its deformable's targets.

use std::collections::HashSet;
use std::time::Duration;

use bevy::mesh::skinning::{SkinnedMesh, SkinnedMeshInverseBindposes};
use bevy::prelude::*;

use crate::deform::engine::{params_of, same_placement};
use crate::deform::skin::OwnSkin;
use crate::deform::state::{ActiveSolver, Phase};
use crate::deform::{DeformHandle, DeformSettings, Deformable, DeformableState, DeformableStats};
use crate::skinning::BindSpace;

/// What [`sync_handles`] reads and writes per deformable.
type DeformableItem<'a> = (
    Entity,
    &'a GlobalTransform,
    &'a mut DeformableState,
    &'a mut DeformableStats,
    &'a Deformable,
    (Option<&'a SkinnedMesh>, Has<OwnSkin>),
);

/// Reads every handle's transform into its deformable's targets, in bind space (see
/// [`crate::skinning`]).
pub(crate) fn sync_handles(
    mut deformables: Query<DeformableItem>,
    handles: Query<(&GlobalTransform, Option<&ChildOf>), With<DeformHandle>>,
    globals: Query<&GlobalTransform>,
    bindposes: Res<Assets<SkinnedMeshInverseBindposes>>,
    settings: Res<DeformSettings>,
    mut lost_joints: Local<HashSet<Entity>>,
) {
    for (entity, global, mut state, mut stats, deformable, (skin, own)) in &mut deformables {
        // the subspace's own skin is its output, not a bind space
        let skin = skin.filter(|_| !own);
        // the stats are this frame's: a frame with no solve (every shape settled) has none
        if stats.iterations != 0 {
            stats.iterations = 0;
            stats.solve_ms = 0.0;
        }
        let Phase::Ready(ready) = &mut state.phase else {
            continue;
        };
        let (building, fresh) = (ready.is_building(), ready.solver.is_fresh());
        let Some(active) = ready.solver.active_mut() else {
            continue;
        };
        // while a refactorization or rebuild runs on the async pool, the local step stays on one
        // thread so that the two do not fight over the cores (measured: frames 2.2x the median
        // otherwise), and the iterations stop where a frame's solve with both cores would have:
        // one thread takes longer per iteration, and the frame must not (the shape catches up
        // once the new solver is in). So does the frame that takes a new solver up, whose first
        // solve reads memory the caches have not seen (measured: up to 1.7x the median)
        let mut params = params_of(deformable, settings.parallel_local_step && !building);
        if (building || fresh)
            && let Some(ms) = ready.steady.solve_ms(params.max_iterations as u32)
            && let Ok(steady) = Duration::try_from_secs_f32(ms / 1e3)
        {
            params.time_budget = Some(params.time_budget.map_or(steady, |b| b.min(steady)));
        }
        active.engine.set_params(params);
        let space = BindSpace::new(global, skin, &bindposes);
        if let Some(joint) = space.missing_joint(&globals)
            && lost_joints.insert(joint)
        {
            warn!(
                "joint {joint} of deformable {entity}'s skin is gone: the handles under it hold \
                 their last targets"
            );
        }
        set_targets(active, &handles, &space, &globals);
    }
}

/// Sets the targets of the handles that moved (a despawned handle, or one under a joint that is
/// gone, holds its last target; one that holds still is not set again, so a converged shape
/// stays settled).
fn set_targets(
    active: &mut ActiveSolver,
    handles: &Query<(&GlobalTransform, Option<&ChildOf>), With<DeformHandle>>,
    space: &BindSpace,
    globals: &Query<&GlobalTransform>,
) {
    for (h, (handle, rest, last)) in active.handles.iter_mut().enumerate() {
        // a despawned handle, or one under a joint that is gone, holds its last target
        let Ok((g, parent)) = handles.get(*handle) else {
            continue;
        };
        let Some(placement) = space.placement(g, parent, globals) else {
            continue;
        };
        let delta = placement * rest.inverse();
        // a handle that holds still is not set again (so a converged shape stays settled)
        if !same_placement(last, &delta) {
            *last = delta;
            active.engine.set_transform(h, &delta);
        }
    }
}
