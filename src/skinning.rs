//! Skinned meshes: deformation in bind space under Bevy's GPU skinning.
//!
//! A [`Deformable`](crate::deform::Deformable) or a [`PoseBlend`](crate::pose_blend::PoseBlend)
//! on an entity with a [`SkinnedMesh`] works in the mesh's bind space: its copy of the mesh keeps
//! `ATTRIBUTE_JOINT_INDEX` and `ATTRIBUTE_JOINT_WEIGHT`, so Bevy's skinning and the animation play
//! on top of the deformed shape, and its `SkinnedMeshBounds` are recomputed from the deformed
//! positions whenever they are written, so culling stays right.
//!
//! A [`DeformHandle`](crate::deform::DeformHandle) whose parent (`ChildOf`) is one of the
//! skin's joints follows that joint: its placement in bind space is
//!
//! ```text
//! placement = (G_j · B_j⁻¹)⁻¹ · H
//! ```
//!
//! where `G_j` is the joint's global transform, `B_j⁻¹` its inverse bind pose (so `G_j · B_j⁻¹`
//! is the joint's skinning matrix) and `H` the handle's global transform. A handle glued to the
//! head in the animated pose therefore moves the head region in bind space, and while the
//! animation plays with no handle moving relative to its joint the bind-space targets do not
//! change: once converged there is no solve and no write-back, and the GPU does all the work.
//! Handles not under a joint keep their meaning: mesh-local, relative to the entity's transform.

use bevy::math::{Affine3A, Mat4};
use bevy::mesh::skinning::{SkinnedMesh, SkinnedMeshInverseBindposes};
use bevy::mesh::{Mesh, VertexAttributeValues};
use bevy::prelude::*;
use thiserror::Error;

/// Why a mesh cannot be skinned on the CPU.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum SkinningError {
    /// The mesh lacks positions, joint indices or joint weights in Bevy's formats.
    #[error("the mesh has no {0} attribute in Bevy's format")]
    MissingAttribute(&'static str),
    /// A vertex names a joint the skin does not have.
    #[error("vertex {vertex} names joint {joint}, but the skin has {joints} joints")]
    JointOutOfRange {
        /// The vertex.
        vertex: usize,
        /// Its joint index.
        joint: u16,
        /// How many joint matrices were given.
        joints: usize,
    },
    /// A joint of the skin is not an entity with a transform (despawned, or never spawned).
    #[error("joint {joint} of the skin ({entity}) is not an entity with a transform")]
    JointMissing {
        /// The joint's index in the skin.
        joint: usize,
        /// The entity the skin names for it.
        entity: Entity,
    },
    /// The skin has fewer inverse bind poses than joints.
    #[error("the skin has {joints} joints but {bindposes} inverse bind poses")]
    BindposeCount {
        /// How many joints the skin names.
        joints: usize,
        /// How many inverse bind poses its asset holds.
        bindposes: usize,
    },
    /// An inverse bind pose is not finite or not invertible, so a handle under its joint has no
    /// place in bind space.
    #[error("the inverse bind pose of joint {joint} is singular or not finite")]
    SingularBindpose {
        /// The joint's index in the skin.
        joint: usize,
    },
    /// No joint of the skin has this [`Name`].
    #[error("the skin has no joint named `{name}`")]
    NoJointNamed {
        /// The name asked for.
        name: String,
    },
    /// The entity is not a joint of the skin.
    #[error("{entity} is not a joint of the skin")]
    NotAJoint {
        /// The entity given.
        entity: Entity,
    },
    /// The skin's inverse bind poses are not loaded yet.
    #[error("the skin's inverse bind poses are not loaded")]
    BindposesNotLoaded,
}

/// The joint of `skin` whose [`Name`] is `name` (`names` the query of joint names, such as
/// `Query<&Name>`): its entity, for [`HandleRegion::Joint`](crate::deform::HandleRegion::Joint)
/// and for a handle's `ChildOf`.
pub fn find_joint(
    skin: &SkinnedMesh,
    names: &Query<&Name>,
    name: &str,
) -> Result<Entity, SkinningError> {
    skin.joints
        .iter()
        .copied()
        .find(|&joint| names.get(joint).is_ok_and(|n| n.as_str() == name))
        .ok_or_else(|| SkinningError::NoJointNamed {
            name: name.to_owned(),
        })
}

/// The transform, relative to `joint`, of a handle glued to it whose placement in bind space is
/// `bind` (a point or a frame of the mesh as it is authored): spawn the handle with it and
/// `ChildOf(joint)`, and it follows the joint through the animation while the region it holds
/// stays where `bind` puts it in bind space. Its rest placement is where it is when the
/// deformable first sees it; to change the region's shape later (scaled about the handle, say),
/// set its transform to `glue_to_joint(.., bind * change)`.
pub fn glue_to_joint(
    skin: &SkinnedMesh,
    bindposes: &Assets<SkinnedMeshInverseBindposes>,
    joint: Entity,
    bind: Transform,
) -> Result<Transform, SkinningError> {
    let index = skin
        .joints
        .iter()
        .position(|&j| j == joint)
        .ok_or(SkinningError::NotAJoint { entity: joint })?;
    let inverse = bindposes
        .get(&skin.inverse_bindposes)
        .ok_or(SkinningError::BindposesNotLoaded)?;
    let inverse = inverse.get(index).ok_or(SkinningError::BindposeCount {
        joints: skin.joints.len(),
        bindposes: inverse.len(),
    })?;
    if !inverse.is_finite() || inverse.determinant().abs() <= f32::EPSILON {
        return Err(SkinningError::SingularBindpose { joint: index });
    }
    Ok(Transform::from_matrix(*inverse * bind.to_matrix()))
}

/// The skinning matrix of each joint of `skin` (its global transform times its inverse bind
/// pose, as Bevy's GPU skinning uses), into `out`; `false` when the inverse bind poses are not
/// loaded or a joint has no global transform.
pub fn joint_matrices(
    skin: &SkinnedMesh,
    bindposes: &Assets<SkinnedMeshInverseBindposes>,
    globals: &Query<&GlobalTransform>,
    out: &mut Vec<Affine3A>,
) -> bool {
    out.clear();
    let Some(inverse) = bindposes.get(&skin.inverse_bindposes) else {
        return false;
    };
    for (&joint, ib) in skin.joints.iter().zip(inverse.iter()) {
        let Ok(global) = globals.get(joint) else {
            return false;
        };
        out.push(global.affine() * Affine3A::from_mat4(*ib));
    }
    out.len() == skin.joints.len()
}

/// Whether `skin` can drive `mesh`: every joint is an entity with a transform, the inverse bind
/// poses are loaded (`Ok(false)` until they are), one per joint, finite and invertible, and every
/// weighted vertex of `mesh` names a joint of the skin.
pub fn check_skin(
    skin: &SkinnedMesh,
    mesh: &Mesh,
    bindposes: &Assets<SkinnedMeshInverseBindposes>,
    globals: &Query<&GlobalTransform>,
) -> Result<bool, SkinningError> {
    if let Some((joint, &entity)) = skin
        .joints
        .iter()
        .enumerate()
        .find(|(_, e)| globals.get(**e).is_err())
    {
        return Err(SkinningError::JointMissing { joint, entity });
    }
    let Some(inverse) = bindposes.get(&skin.inverse_bindposes) else {
        return Ok(false);
    };
    if inverse.len() < skin.joints.len() {
        return Err(SkinningError::BindposeCount {
            joints: skin.joints.len(),
            bindposes: inverse.len(),
        });
    }
    if let Some(joint) = inverse
        .iter()
        .take(skin.joints.len())
        .position(|m| !invertible(m))
    {
        return Err(SkinningError::SingularBindpose { joint });
    }
    let (joints, weights) = skin_attributes(mesh)?;
    for (vertex, (j, w)) in joints.iter().zip(weights).enumerate() {
        if let Some(k) = (0..4).find(|&k| w[k] != 0.0 && j[k] as usize >= skin.joints.len()) {
            return Err(SkinningError::JointOutOfRange {
                vertex,
                joint: j[k],
                joints: skin.joints.len(),
            });
        }
    }
    Ok(true)
}

/// A mesh's joint indices and weights, per vertex.
type SkinAttributes<'a> = (&'a [[u16; 4]], &'a [[f32; 4]]);

/// The mesh's joint indices and weights, in Bevy's formats.
fn skin_attributes(mesh: &Mesh) -> Result<SkinAttributes<'_>, SkinningError> {
    let Some(VertexAttributeValues::Uint16x4(joints)) = mesh.attribute(Mesh::ATTRIBUTE_JOINT_INDEX)
    else {
        return Err(SkinningError::MissingAttribute("joint index"));
    };
    let Some(VertexAttributeValues::Float32x4(weights)) =
        mesh.attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT)
    else {
        return Err(SkinningError::MissingAttribute("joint weight"));
    };
    Ok((joints, weights))
}

/// Whether an affine matrix is finite and its linear part invertible (its determinant not
/// negligible against the lengths of its columns).
fn invertible(m: &Mat4) -> bool {
    let columns = [
        m.x_axis.truncate(),
        m.y_axis.truncate(),
        m.z_axis.truncate(),
    ];
    let scale: f32 = columns.iter().map(|c| c.length()).product();
    m.is_finite() && m.determinant().abs() > 1e-6 * scale
}

/// Skins `positions` (in the vertex order of `mesh`, bind space) with `mesh`'s joint indices and
/// weights and the joints' skinning matrices, into `out` (world space), as Bevy's GPU skinning
/// does (linear blend skinning).
pub fn skin_positions(
    mesh: &Mesh,
    positions: &[Vec3],
    matrices: &[Affine3A],
    out: &mut Vec<Vec3>,
) -> Result<(), SkinningError> {
    let (joints, weights) = skin_attributes(mesh)?;
    out.clear();
    for (vertex, ((p, j), w)) in positions.iter().zip(joints).zip(weights).enumerate() {
        let mut skinned = Vec3::ZERO;
        for k in 0..4 {
            if w[k] == 0.0 {
                continue;
            }
            let m = matrices
                .get(j[k] as usize)
                .ok_or(SkinningError::JointOutOfRange {
                    vertex,
                    joint: j[k],
                    joints: matrices.len(),
                })?;
            skinned += w[k] * m.transform_point3(*p);
        }
        out.push(skinned);
    }
    Ok(())
}

/// Where a ray meets a skinned surface, from [`pick_skinned`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SkinnedHit {
    /// The triangle hit (an index into the mesh's triangle list).
    pub triangle: usize,
    /// Distance along the ray, in units of its direction's length.
    pub distance: f32,
    /// The point hit, in world space.
    pub world: Vec3,
    /// The same point of the surface in bind space (the barycentric point on the bind-space
    /// triangle), where a handle on it belongs.
    pub bind: Vec3,
}

/// The first triangle of a skinned mesh that the ray from `origin` along `direction` (world
/// space) meets, tested on the skinned positions (`skinned`, as [`skin_positions`] gives them)
/// rather than the bind pose that Bevy's mesh picking tests; `bind` are the same vertices in
/// bind space and `triangles` the mesh's triangles. `None` when the ray misses. The core's
/// [`pick_posed`](deform_core::pick::pick_posed) on skinned positions.
pub fn pick_skinned(
    origin: Vec3,
    direction: Vec3,
    triangles: &[[u32; 3]],
    skinned: &[Vec3],
    bind: &[Vec3],
) -> Option<SkinnedHit> {
    let hit = deform_core::pick::pick_posed(origin, direction, triangles, skinned, bind)?;
    Some(SkinnedHit {
        triangle: hit.triangle,
        distance: hit.distance,
        world: hit.posed,
        bind: hit.rest,
    })
}

/// Recomputes the `SkinnedMeshBounds` of a skinned mesh from its positions (when it has them).
pub(crate) fn refresh_skinned_bounds(mesh: &mut Mesh) {
    if mesh.skinned_mesh_bounds().is_some() && mesh.generate_skinned_mesh_bounds().is_err() {
        mesh.set_skinned_mesh_bounds(None);
    }
}

/// The bind space of one deformable: where its handles are, as the solver sees them.
pub(crate) struct BindSpace<'a> {
    /// The inverse of the deformable's global transform (for handles not under a joint).
    to_local: Affine3A,
    /// The skin's joints and inverse bind poses.
    skin: Option<(&'a [Entity], &'a [Mat4])>,
}

impl<'a> BindSpace<'a> {
    pub(crate) fn new(
        deformable: &GlobalTransform,
        skin: Option<&'a SkinnedMesh>,
        bindposes: &'a Assets<SkinnedMeshInverseBindposes>,
    ) -> Self {
        Self {
            to_local: deformable.affine().inverse(),
            skin: skin.and_then(|s| {
                let inverse = bindposes.get(&s.inverse_bindposes)?;
                Some((s.joints.as_slice(), &**inverse))
            }),
        }
    }

    /// A handle's placement in bind space: through its parent joint's skinning matrix when its
    /// parent is a joint of the skin, else relative to the deformable. `None` when the parent is
    /// a joint that has lost its transform or inverse bind pose: the handle is inert.
    pub(crate) fn placement(
        &self,
        handle: &GlobalTransform,
        parent: Option<&ChildOf>,
        globals: &Query<&GlobalTransform>,
    ) -> Option<Affine3A> {
        if let (Some((joints, inverse)), Some(parent)) = (self.skin, parent)
            && let Some(j) = joints.iter().position(|&e| e == parent.parent())
        {
            let joint = globals.get(parent.parent()).ok()?;
            let skinning = joint.affine() * Affine3A::from_mat4(*inverse.get(j)?);
            return Some(skinning.inverse() * handle.affine());
        }
        Some(self.to_local * handle.affine())
    }

    /// `joint`'s index in the skin's joint list (`None` without a skin or when it is not one of
    /// its joints).
    pub(crate) fn joint_index(&self, joint: Entity) -> Option<u16> {
        let (joints, _) = self.skin?;
        let index = joints.iter().position(|&e| e == joint)?;
        u16::try_from(index).ok()
    }

    /// The first joint of the skin that is no longer an entity with a transform.
    pub(crate) fn missing_joint(&self, globals: &Query<&GlobalTransform>) -> Option<Entity> {
        let (joints, _) = self.skin?;
        joints.iter().copied().find(|&j| globals.get(j).is_err())
    }
}
