//! [`PoseBlendPlugin`]: a mesh blended between K poses with weights ([`PoseBlend`]), every frame
//! the weights change, by linear, Poisson or dihedral-angle shape interpolation
//! ([`deform_core::interpolation`]), or the dihedral method's reduced model.
//! The poses come from a [`PoseSet`] asset or from the mesh's own morph targets (glTF), and the
//! weights can follow the entity's `MorphWeights`, or joint rotations through a [`PoseDriver`],
//! so a glTF morph animation or a skeleton plays through the nonlinear blend.
//! [`PoseBlendState::bake`] samples blends back into morph targets, for playback at no CPU cost.
//!
//! One file per concept: the asset (`asset`), the component (`component`), its events and error
//! (`events`), the state the plugin keeps per blend (`state`), the systems (`systems`), baking
//! (`bake`) and the joint-driven weights (`driver`).

mod asset;
mod bake;
mod component;
mod driver;
mod events;
mod model;
mod state;
mod systems;

use bevy::asset::AssetEventSystems;
use bevy::ecs::schedule::ScheduleLabel;
use bevy::prelude::*;

pub use asset::{PoseSet, PoseSource};
pub use component::{BlendMethod, PoseBlend};
pub use driver::{PoseDriver, PoseTarget};
pub use events::{PoseBlendError, PoseBlendFailed, PoseBlendReady, PoseBlendStage};
pub use model::{ReducedModel, ReducedModelLoader};
pub use state::PoseBlendState;

use crate::deform::{DeformSystems, Deformable, deform_schedule};

/// [`PoseBlend`]s and [`PoseSet`] assets. Needs [`DeformPlugin`](crate::deform::DeformPlugin)
/// added before it (its schedule and system sets); [`DeformPlugins`](crate::DeformPlugins) adds
/// both.
#[derive(Debug, Clone, Copy, Default)]
pub struct PoseBlendPlugin;

/// The pose-blend systems, in the order they run, in the schedule of
/// [`DeformPlugin`](crate::deform::DeformPlugin). An app with no pose blend pays for none of
/// them.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PoseBlendSystems {
    /// After [`DeformSystems::Prepare`], before [`DeformSystems::SyncHandles`]: asks for the precomputation of new pose blends (and of
    /// the reduced model of [`BlendMethod::Reduced`]), collects finished ones, and asks again
    /// when the poses, the reference pose or the mesh change. Run systems that add pose blends
    /// before this.
    Prepare,
    /// After [`DeformSystems::Writeback`] (so after transform propagation): sets the weights
    /// from [`PoseDriver`]s and morph weights, then blends and writes every pose blend whose
    /// weights or method changed. Set weights before this.
    Blend,
    /// After `Blend`: starts, on the async compute pool, the precomputations `Prepare` asked for
    /// this frame, once the frame's blends are over.
    Start,
}

impl Plugin for PoseBlendPlugin {
    fn build(&self, app: &mut App) {
        let schedule = deform_schedule(app, "PoseBlendPlugin");
        init_pose_sets(app);
        app.init_asset::<ReducedModel>()
            .init_asset_loader::<ReducedModelLoader>();
        app.register_type::<PoseBlend>()
            .register_type::<PoseSource>()
            .register_type::<BlendMethod>()
            .register_type::<PoseDriver>()
            .add_observer(refuse_blend_beside_deformable)
            .add_observer(refuse_deformable_beside_blend);
        app.configure_sets(
            schedule,
            (
                PoseBlendSystems::Prepare
                    .after(DeformSystems::Prepare)
                    .before(DeformSystems::SyncHandles),
                (PoseBlendSystems::Blend, PoseBlendSystems::Start)
                    .chain()
                    .after(DeformSystems::Writeback),
            ),
        );
        if schedule == PostUpdate.intern() {
            // the bounds of the written meshes are recomputed in the same frame
            app.configure_sets(
                PostUpdate,
                (PoseBlendSystems::Blend, PoseBlendSystems::Start).before(AssetEventSystems),
            );
        }
        app.add_systems(
            schedule,
            (
                systems::prepare_blends.in_set(PoseBlendSystems::Prepare),
                (
                    driver::drive_poses.run_if(any_with_component::<PoseDriver>),
                    systems::follow_morph_weights,
                    systems::apply_blends,
                )
                    .chain()
                    .in_set(PoseBlendSystems::Blend),
                systems::start_blend_builds.in_set(PoseBlendSystems::Start),
            )
                .run_if(any_with_component::<PoseBlend>),
        );
    }
}

/// Registers the [`PoseSet`] asset once (the pose-blend and transfer-asset plugins both need it).
pub(crate) fn init_pose_sets(app: &mut App) {
    if !app.world().contains_resource::<Assets<PoseSet>>() {
        app.init_asset::<PoseSet>();
    }
}

/// A [`PoseBlend`] added to a [`Deformable`] is refused: an entity is deformed by handles or
/// blended between poses, not both.
fn refuse_blend_beside_deformable(
    add: On<Add, PoseBlend>,
    deformables: Query<(), With<Deformable>>,
    mut commands: Commands,
) {
    let entity = add.entity;
    if deformables.contains(entity) {
        let error = PoseBlendError::BesideDeformable;
        warn!("pose blend {entity} refused: {error}");
        commands
            .entity(entity)
            .try_remove::<(PoseBlend, PoseBlendState)>();
        commands.trigger(PoseBlendFailed {
            entity,
            stage: PoseBlendStage::Refused,
            error,
        });
    }
}

/// A [`Deformable`] added to a [`PoseBlend`] is refused, the same way.
fn refuse_deformable_beside_blend(
    add: On<Add, Deformable>,
    blends: Query<(), With<PoseBlend>>,
    mut commands: Commands,
) {
    let entity = add.entity;
    if blends.contains(entity) {
        let error = crate::deform::DeformableError::BesidePoseBlend;
        warn!("deformable {entity} refused: {error}");
        commands.entity(entity).try_remove::<(
            Deformable,
            crate::deform::DeformableState,
            crate::deform::DeformableStats,
        )>();
        commands.trigger(crate::deform::DeformableFailed {
            entity,
            stage: crate::deform::DeformableStage::Refused,
            error,
        });
    }
}
