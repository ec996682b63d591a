//! # bevy_deform
//!
//! As-Rigid-As-Possible deformation for Bevy: put [`Deformable`](deform::Deformable) on a
//! mesh entity and [`DeformHandle`](deform::DeformHandle)s on entities related to it with
//! [`HandleOf`](deform::HandleOf); move or rotate the handles and the surface follows as
//! rigidly as possible, solved every frame by [`deform_core`], the Bevy-free geometry core.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_deform::prelude::*;
//!
//! #[derive(Component)]
//! struct Top;
//!
//! fn setup(mut commands: Commands, mut meshes: ResMut<Assets<Mesh>>) {
//!     let bar = meshes.add(Cylinder::new(0.2, 2.0).mesh().resolution(16).segments(20).build());
//!     let mesh = commands.spawn((Mesh3d(bar), Deformable::default())).id();
//!     // a handle's placement when first seen is its rest placement
//!     commands.spawn((DeformHandle::sphere(Vec3::new(0.0, -1.0, 0.0), 0.3), Transform::from_xyz(0.0, -1.0, 0.0), HandleOf(mesh)));
//!     commands.spawn((DeformHandle::sphere(Vec3::new(0.0, 1.0, 0.0), 0.3), Transform::from_xyz(0.0, 1.0, 0.0), HandleOf(mesh), Top));
//! }
//!
//! fn sway(time: Res<Time>, mut top: Single<&mut Transform, With<Top>>) {
//!     top.translation.x = 0.5 * time.elapsed_secs().sin();
//!     top.rotation = Quat::from_rotation_z(-0.5 * time.elapsed_secs().sin());
//! }
//!
//! App::new()
//!     .add_plugins((DefaultPlugins, DeformPlugin::default()))
//!     .add_systems(Startup, setup)
//!     .add_systems(Update, sway)
//!     .run();
//! ```
#![warn(missing_docs)]

pub mod convert;
pub mod deform;
pub mod pose_blend;
mod runtime;
pub mod skinning;
#[cfg(feature = "transfer_asset")]
pub mod transfer_asset;

use bevy::app::{PluginGroup, PluginGroupBuilder};

/// The Bevy-free geometry core, re-exported so that apps need no second dependency.
pub use deform_core;

/// Everything a user needs.
pub mod prelude {
    pub use crate::DeformPlugins;
    pub use crate::deform::{
        ArapSettings, DeformDiagnostics, DeformEnergy, DeformHandle, DeformHandles, DeformMethod,
        DeformPlugin, DeformSettings, DeformSystems, Deformable, DeformableDefaults,
        DeformableError, DeformableFailed, DeformableReady, DeformableStage, DeformableState,
        DeformableStats, HandleConstraint, HandleOf, HandleRegion, RegionError, SolverInfo,
        SubspaceSettings,
    };
    pub use crate::pose_blend::{
        BlendMethod, PoseBlend, PoseBlendError, PoseBlendFailed, PoseBlendPlugin, PoseBlendReady,
        PoseBlendStage, PoseBlendState, PoseBlendSystems, PoseDriver, PoseSet, PoseSource,
        PoseTarget, ReducedModel,
    };
    #[cfg(feature = "transfer_asset")]
    pub use crate::transfer_asset::TransferAssetPlugin;
}

/// Every plugin of the crate: [`DeformPlugin`](deform::DeformPlugin) (handles), the
/// [`PoseBlendPlugin`](crate::pose_blend::PoseBlendPlugin) and, with the `transfer_asset`
/// feature, the [`TransferAssetPlugin`](crate::transfer_asset::TransferAssetPlugin).
///
/// ```no_run
/// # use bevy::prelude::*;
/// # use bevy_deform::prelude::*;
/// App::new().add_plugins((
///     MinimalPlugins,
///     DeformPlugins.set(DeformPlugin::default().with_parallel_local_step(false)),
/// ));
/// ```
#[derive(Debug, Clone, Copy, Default)]
pub struct DeformPlugins;

impl PluginGroup for DeformPlugins {
    fn build(self) -> PluginGroupBuilder {
        let group = PluginGroupBuilder::start::<Self>()
            .add(deform::DeformPlugin::default())
            .add(crate::pose_blend::PoseBlendPlugin);
        #[cfg(feature = "transfer_asset")]
        let group = group.add(crate::transfer_asset::TransferAssetPlugin);
        group
    }
}
