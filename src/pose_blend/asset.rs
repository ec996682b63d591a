//! [`PoseSet`]: the poses of one mesh, as an asset, and [`PoseSource`]: where a
//! [`PoseBlend`](super::PoseBlend) takes its poses from.

use bevy::prelude::*;

/// K poses of one mesh: absolute positions in the vertex order of the mesh they blend.
#[derive(Asset, TypePath, Debug, Clone, Default)]
pub struct PoseSet {
    /// One position list per pose.
    pub poses: Vec<Vec<Vec3>>,
}

/// Where a [`PoseBlend`](super::PoseBlend)'s poses come from.
#[derive(Debug, Clone, PartialEq, Reflect)]
pub enum PoseSource {
    /// A [`PoseSet`] asset: one weight per pose; [`PoseBlend::reference`](super::PoseBlend::reference) names the pose that
    /// takes what the weights leave.
    Set(Handle<PoseSet>),
    /// The mesh's own morph targets (as a glTF file brings them): pose k is the mesh moved by
    /// target k's position deltas, one weight per target, and the mesh itself is the reference,
    /// exactly as Bevy's `MorphWeights` read. The entity's copy of the mesh has no morph targets,
    /// so the GPU does not add them again.
    MorphTargets,
}

impl From<Handle<PoseSet>> for PoseSource {
    fn from(set: Handle<PoseSet>) -> Self {
        PoseSource::Set(set)
    }
}
