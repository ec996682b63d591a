//! The events a [`PoseBlend`](super::PoseBlend)(super::PoseBlend) triggers, and its error type.

use bevy::mesh::morph::MAX_MORPH_WEIGHTS;
use bevy::prelude::*;
use deform_core::interpolation::{InterpolationError, ReducedFileError};
use thiserror::Error;

use crate::convert::MeshConversionError;

/// Why a [`PoseBlend`](super::PoseBlend) cannot blend.
#[derive(Debug, Clone, Error)]
pub enum PoseBlendError {
    /// The mesh cannot be read.
    #[error("mesh: {0}")]
    Mesh(#[from] MeshConversionError),
    /// A pose does not fit the mesh.
    #[error("pose {pose} has {found} positions, the mesh has {expected} vertices")]
    PoseLength {
        /// The pose.
        pose: usize,
        /// The mesh's vertex count.
        expected: usize,
        /// The pose's length.
        found: usize,
    },
    /// The poses or weights were refused.
    #[error(transparent)]
    Interpolation(#[from] InterpolationError),
    /// [`PoseSource::MorphTargets`](super::PoseSource::MorphTargets) on a mesh without morph targets.
    #[error("the mesh has no morph targets")]
    NoMorphTargets,
    /// The mesh's morph targets do not cover its vertices a whole number of times.
    #[error("the mesh has {found} morph-target entries, not a multiple of its {vertices} vertices")]
    MorphTargetLayout {
        /// Entries found.
        found: usize,
        /// Vertex count.
        vertices: usize,
    },
    /// The weight count does not match the poses (or morph targets).
    #[error("{found} weights for {expected} poses")]
    WeightCount {
        /// What the poses need.
        expected: usize,
        /// What was given.
        found: usize,
    },
    /// [`PoseBlendState::bake`](super::PoseBlendState::bake) before the precomputation finished.
    #[error("the blend is not ready yet")]
    NotReady,
    /// The entity also has a [`Deformable`](crate::deform::Deformable).
    #[error(
        "the entity also has a Deformable: an entity is deformed by handles or blended between poses, not both"
    )]
    BesideDeformable,
    /// More samples than Bevy's morph targets can hold.
    #[error("{count} samples: Bevy plays at most {MAX_MORPH_WEIGHTS} morph targets")]
    TooManySamples {
        /// Samples asked for.
        count: usize,
    },
    /// The blend of these weights is not finite (weights so far outside the poses that the
    /// shape overflows): the last blend stays shown.
    #[error(
        "the blend is not finite at vertex {vertex}: the weights lie too far outside the poses"
    )]
    NonFiniteBlend {
        /// The first vertex that is not finite.
        vertex: usize,
    },
    /// The saved reduced model ([`PoseBlend::reduced_model`](super::PoseBlend::reduced_model))
    /// cannot be used with these poses (made for others, truncated, not finite): the model is
    /// built instead.
    #[error("the saved reduced model is refused, and built instead: {0}")]
    SavedModel(#[from] ReducedFileError),
}

/// Triggered on a [`PoseBlend`](super::PoseBlend) entity when its precomputation finished and it blends (again
/// after new poses, a new reference or a new mesh).
#[derive(EntityEvent, Debug, Clone)]
pub struct PoseBlendReady {
    /// The entity.
    pub entity: Entity,
}

/// Triggered on a [`PoseBlend`](super::PoseBlend) entity when something failed, once per failure. What stays
/// depends on [`PoseBlendFailed::stage`].
#[derive(EntityEvent, Debug, Clone)]
pub struct PoseBlendFailed {
    /// The entity.
    pub entity: Entity,
    /// What failed.
    pub stage: PoseBlendStage,
    /// Why.
    pub error: PoseBlendError,
}

/// What failed, in [`PoseBlendFailed`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Reflect)]
pub enum PoseBlendStage {
    /// Reading the mesh or the poses, or precomputing the blend: the entity is left exactly as it
    /// was, its mesh and morph weights included, and is tried again when its `PoseBlend`, its
    /// mesh or its pose set change.
    Precompute,
    /// The reduced model of [`BlendMethod::Reduced`](super::BlendMethod::Reduced) was not built
    /// or was refused by its certificate: the full dihedral blend stays in its place. Or the
    /// saved model it was given was refused ([`PoseBlendError::SavedModel`]): the model is built
    /// instead.
    ReducedModel,
    /// The weights were refused (not finite, or a wrong count): the last blend stays shown, and
    /// the same weights are not tried again.
    Blend,
    /// The `PoseBlend` was refused on this entity and removed again.
    Refused,
}
