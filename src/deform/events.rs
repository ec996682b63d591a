//! The events a [`Deformable`](crate::deform::Deformable) triggers, and its error type.

use bevy::prelude::*;
use deform_core::arap::ArapError;
use deform_core::arap::subspace::SubspaceError;
use deform_core::poisson::PoissonError;
use thiserror::Error;

use crate::convert::MeshConversionError;
use crate::skinning::SkinningError;

/// Triggered on a deformable when its precomputation finished and it can be deformed (again
/// after a rebuild: new settings, an edited or swapped mesh).
#[derive(EntityEvent, Debug, Clone)]
pub struct DeformableReady {
    /// The deformable.
    pub entity: Entity,
}

/// Triggered on a deformable when something failed, once per failure (not every frame it goes
/// on failing). What stays depends on [`DeformableFailed::stage`].
#[derive(EntityEvent, Debug, Clone)]
pub struct DeformableFailed {
    /// The deformable.
    pub entity: Entity,
    /// What failed.
    pub stage: DeformableStage,
    /// Why.
    pub error: DeformableError,
}

/// What failed, in [`DeformableFailed`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Reflect)]
pub enum DeformableStage {
    /// Reading the mesh or precomputing its operators: the entity is left as it was
    /// ([`DeformableState::error`](super::DeformableState::error) says why) and is tried again when
    /// its `Deformable`, its mesh or its handles change. After a rebuild, the previous mesh goes on
    /// being deformed.
    Precompute,
    /// The handle set was rejected by the solver: the previous handle set stays in force. Or a
    /// handle's region selects no vertex ([`DeformableError::Region`]): that handle holds
    /// nothing and the others are solved for.
    Handles,
    /// A frame's solve failed or gave a non-finite shape: the last good shape stays in the mesh
    /// and the next frame starts again from the rest shape.
    Solve,
    /// The `Deformable` was refused on this entity and removed again.
    Refused,
}

/// Everything that can go wrong for one deformable.
#[derive(Debug, Clone, Error)]
pub enum DeformableError {
    /// The mesh cannot be read.
    #[error("mesh: {0}")]
    Mesh(#[from] MeshConversionError),
    /// The ARAP solver rejected the mesh or the handles.
    #[error("ARAP: {0}")]
    Arap(#[from] ArapError),
    /// The Poisson method rejected the mesh or the handles.
    #[error("Poisson: {0}")]
    Poisson(#[from] PoissonError),
    /// The subspace could not be built for the mesh and its handles (too few functions for the
    /// handles, more clusters than vertices, ...).
    #[error("subspace: {0}")]
    Subspace(#[from] SubspaceError),
    /// [`DeformMethod::Subspace`](super::DeformMethod::Subspace) on a mesh that has a skin of
    /// its own: not supported; use [`DeformMethod::Arap`](super::DeformMethod::Arap).
    #[error(
        "the subspace method plays its result as a skin of its own, and this entity has a SkinnedMesh already; use the ARAP method"
    )]
    SubspaceSkinned,
    /// A subspace whose weights at a vertex do not sum to 1 (to 1e-3), which linear blend
    /// skinning on the GPU cannot play as the solver computed it.
    #[error(
        "the subspace's weights at vertex {vertex} sum to {sum}, not 1: a GPU skin cannot play it"
    )]
    SubspaceWeights {
        /// The vertex (welded).
        vertex: usize,
        /// Its weights' sum.
        sum: f64,
    },
    /// The entity's `SkinnedMesh` cannot drive its mesh (a joint missing, an inverse bind pose
    /// singular, a vertex naming a joint the skin lacks).
    #[error("skin: {0}")]
    Skin(#[from] SkinningError),
    /// A solve gave a position that is not finite (handles moved absurdly far, or scaled to
    /// nearly nothing).
    #[error("the solve gave a non-finite position at solver vertex {vertex}")]
    NonFiniteShape {
        /// The first non-finite vertex.
        vertex: usize,
    },
    /// A subspace solve gave a transform that is not finite.
    #[error("the subspace solve gave a non-finite transform {transform}")]
    NonFiniteTransform {
        /// The first non-finite transform (the skin's joint).
        transform: usize,
    },
    /// The entity also has a [`PoseBlend`](crate::pose_blend::PoseBlend): an entity is deformed
    /// by handles or blended between poses, not both.
    #[error(
        "the entity also has a PoseBlend: an entity is deformed by handles or blended between poses, not both"
    )]
    BesidePoseBlend,
    /// A handle's region selects no vertex, for the reason given: the handle holds nothing and
    /// the others go on.
    #[error("handle {handle}: {error}")]
    Region {
        /// The handle.
        handle: Entity,
        /// Why its region is empty.
        error: RegionError,
    },
}

/// Why a [`DeformHandle`](super::DeformHandle)'s region selects no vertex.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RegionError {
    /// No vertex of the mesh lies in it (a sphere away from the mesh, or vertex indices past
    /// the mesh's).
    #[error("its region holds no vertex of the mesh")]
    Empty,
    /// Every vertex of its region is held by newer handles (of two handles claiming a vertex,
    /// the one first seen later holds it).
    #[error("every vertex of its region is held by newer handles")]
    Claimed,
    /// The mesh has no scalar vertex attribute of this name.
    #[error("the mesh has no scalar vertex attribute named `{name}`")]
    NoAttribute {
        /// The name asked for.
        name: String,
    },
    /// The entity is not a joint of the deformable's `SkinnedMesh` (or it has none).
    #[error("{joint} is not a joint of the deformable's skin")]
    NotAJoint {
        /// The entity asked for.
        joint: Entity,
    },
    /// The mesh has no `Uint16x4` joint indices with `Float32x4` joint weights.
    #[error("the mesh has no skin weights")]
    NoSkinWeights,
    /// `min_weight` is not in (0, 1].
    #[error("min_weight {min_weight} is not in (0, 1]")]
    MinWeight {
        /// The value given.
        min_weight: f32,
    },
}
