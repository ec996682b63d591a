//! # bevy_deform
//!
//! As-Rigid-As-Possible deformation for Bevy: put [`Deformable`](components::Deformable) on a
//! mesh entity and [`DeformHandle`](components::DeformHandle)s on entities related to it with
//! [`HandleOf`](components::HandleOf); move or rotate the handles and the surface follows as
//! rigidly as possible, solved every frame by [`deform_core`], the Bevy-free geometry core.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_deform::prelude::*;
//!
//! fn setup(mut commands: Commands, mut meshes: ResMut<Assets<Mesh>>) {
//!     let bar = meshes.add(Cuboid::new(0.5, 2.0, 0.5).mesh().build());
//!     let mesh = commands.spawn((Mesh3d(bar), Deformable::default())).id();
//!     // pin the bottom, drag the top
//!     commands.spawn((DeformHandle::sphere(Vec3::new(0.0, -1.0, 0.0), 0.4), Transform::from_xyz(0.0, -1.0, 0.0), HandleOf(mesh)));
//!     commands.spawn((DeformHandle::sphere(Vec3::new(0.0, 1.0, 0.0), 0.4), Transform::from_xyz(0.3, 1.0, 0.0), HandleOf(mesh)));
//! }
//! ```
#![warn(missing_docs)]

pub mod components;
pub mod convert;
pub mod plugin;

pub use deform_core as core;

/// Everything a user needs.
pub mod prelude {
    pub use crate::components::{
        DeformEnergy, DeformHandle, DeformHandles, DeformStats, Deformable, HandleOf, HandleRegion,
        HandleStiffness,
    };
    pub use crate::plugin::{
        DeformError, DeformPlugin, DeformSettings, DeformSystems, DeformerFailed, DeformerReady,
        DeformerState,
    };
}
