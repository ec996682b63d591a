//! [`DeformSystems::SyncHandles`](crate::plugin::DeformSystems::SyncHandles): each handle's
//! transform relative to its rest placement, read into its deformable's targets.

use bevy::prelude::*;

use crate::components::{DeformHandle, Deformable};
use crate::plugin::DeformSettings;
use crate::plugin::engine::params_of;
use crate::plugin::state::{DeformerState, Phase};

/// Reads every handle's transform into its deformable's targets.
pub(crate) fn sync_handles(
    mut deformables: Query<(&GlobalTransform, &mut DeformerState, &Deformable)>,
    handles: Query<&GlobalTransform, With<DeformHandle>>,
    settings: Res<DeformSettings>,
) {
    for (global, mut state, deformable) in &mut deformables {
        let Phase::Ready(ready) = &mut state.phase else {
            continue;
        };
        let Some(active) = &mut ready.active else {
            continue;
        };
        // while a refactorization runs on the async pool, the local step stays on one thread so
        // that the two do not fight over the cores (measured: frames 2.2x the median otherwise)
        let parallel = settings.parallel_local_step && ready.pending.is_none();
        active.engine.set_params(params_of(deformable, parallel));
        let to_local = global.affine().inverse();
        for (h, (entity, rest)) in active.handles.iter().enumerate() {
            let Ok(g) = handles.get(*entity) else {
                continue;
            };
            active
                .engine
                .set_transform(h, &(to_local * g.affine() * rest.inverse()));
        }
    }
}
