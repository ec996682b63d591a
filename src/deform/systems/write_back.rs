//! [`DeformSystems::Writeback`](crate::deform::DeformSystems::Writeback): positions, normals
//! and tangents written into each deformable's copy of its mesh, in place (only when the solve
//! changed them; the index buffer is never touched), and on to the GPU as `upload` describes.

use bevy::camera::primitives::Aabb;
use bevy::mesh::{Mesh, VertexAttributeValues};
use bevy::prelude::*;

use crate::deform::state::Phase;
use crate::deform::{DeformSettings, DeformableState};
use crate::runtime::upload::{KeptBounds, VertexUploads, refresh_bounds, write_positions};

/// Writes every changed deformable's shape into its mesh.
pub(crate) fn write_back(
    settings: Res<DeformSettings>,
    mut uploads: ResMut<VertexUploads>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut deformables: Query<(Entity, &mut DeformableState)>,
    mut bounds: Query<&mut Aabb, KeptBounds>,
) {
    for (entity, mut state) in &mut deformables {
        let Phase::Ready(ready) = &mut state.phase else {
            continue;
        };
        // a subspace's shape goes to its skin's joints, not to the vertices
        if ready
            .solver
            .active()
            .is_some_and(|a| a.engine.skin_transforms().is_some())
            || !std::mem::take(&mut ready.needs_write)
        {
            continue;
        }
        let ready = &**ready;
        let Some(active) = ready.solver.active() else {
            continue;
        };
        let Some((mesh, keep_bounds)) = uploads.mesh_mut(
            &mut meshes,
            ready.built.source.mesh.id(),
            settings.direct_upload,
        ) else {
            continue;
        };
        let welded = &ready.built.welded;
        let map = welded.to_welded();
        write_positions(mesh, map, &ready.positions);
        let rotations = active.engine.rotations();
        if let Some(rest) = &ready.built.source.normals
            && let Ok(VertexAttributeValues::Float32x3(n)) =
                mesh.try_attribute_mut(Mesh::ATTRIBUTE_NORMAL)
        {
            for ((dst, &w), r) in n.iter_mut().zip(map).zip(rest) {
                let rotated = (rotations[w as usize] * r.as_dvec3()).as_vec3();
                *dst = rotated.normalize_or(*r).to_array();
            }
        }
        if let Some(rest) = &ready.built.source.tangents
            && let Ok(VertexAttributeValues::Float32x4(tangents)) =
                mesh.try_attribute_mut(Mesh::ATTRIBUTE_TANGENT)
        {
            for ((dst, &w), t) in tangents.iter_mut().zip(map).zip(rest) {
                let xyz = (rotations[w as usize] * t.truncate().as_dvec3())
                    .as_vec3()
                    .normalize_or(t.truncate());
                *dst = xyz.extend(t.w).to_array();
            }
        }
        refresh_bounds(mesh, keep_bounds, bounds.get_mut(entity).ok());
    }
}

/// The run condition of [`write_back`]: some deformable has a new shape.
pub(crate) fn any_write_due(deformables: Query<&DeformableState>) -> bool {
    deformables.iter().any(DeformableState::write_due)
}
