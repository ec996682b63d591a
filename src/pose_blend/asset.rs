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

impl PoseSet {
    /// Poses from relative shapes, as a sculptor's corrective deltas come: pose 0 is `base` (the
    /// mesh's own positions; [`PoseBlend::reference`](super::PoseBlend::reference) 0 makes it
    /// the reference) and pose `k + 1` is `base` moved by `deltas[k]`. A delta list of another
    /// length than `base`, or a position that is not finite, is an error naming it.
    pub fn from_deltas(base: &[Vec3], deltas: &[Vec<Vec3>]) -> Result<Self, super::PoseBlendError> {
        let mut poses = Vec::with_capacity(deltas.len() + 1);
        poses.push(base.to_vec());
        for (k, delta) in deltas.iter().enumerate() {
            if delta.len() != base.len() {
                return Err(super::PoseBlendError::PoseLength {
                    pose: k + 1,
                    expected: base.len(),
                    found: delta.len(),
                });
            }
            poses.push(base.iter().zip(delta).map(|(p, d)| *p + *d).collect());
        }
        for (pose, positions) in poses.iter().enumerate() {
            if let Some(vertex) = positions.iter().position(|p| !p.is_finite()) {
                return Err(super::PoseBlendError::Interpolation(
                    deform_core::interpolation::InterpolationError::NonFinitePosition {
                        pose,
                        vertex,
                    },
                ));
            }
        }
        Ok(Self { poses })
    }
}

impl From<Handle<PoseSet>> for PoseSource {
    fn from(set: Handle<PoseSet>) -> Self {
        PoseSource::Set(set)
    }
}
