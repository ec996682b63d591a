//! How a written shape reaches the GPU.
//!
//! By default a write goes through the mesh asset ([`Assets::get_mut`]): Bevy sees the asset
//! modified, clones it into the render world, frees its vertex and index slabs, allocates and
//! uploads both again, and recomputes the entity's bounds. With the `render` feature, a render
//! app and [`DeformSettings::direct_upload`], a deformed mesh is written without a change event
//! instead, and the render world copies its vertices straight into the slab they already occupy
//! (the index buffer, the allocation and the asset's render-world copy stay as they are). The
//! plugin then keeps the entity's `Aabb` itself. A mesh the render world cannot write that way
//! (not uploaded yet, or its slab gone) is handed back and re-uploaded whole on the next frame.
//!
//! [`DeformSettings::direct_upload`]: crate::deform::DeformSettings::direct_upload

use bevy::asset::{AssetId, Assets};
use bevy::camera::primitives::{Aabb, MeshAabb};
use bevy::mesh::{Mesh, VertexAttributeValues};
use bevy::prelude::*;

/// The meshes written this frame for the render world to copy into their vertex slabs, and the
/// ones it handed back.
#[derive(Resource, Debug, Default)]
pub(crate) struct VertexUploads {
    /// Whether a render world takes direct writes (the `render` feature with a render app).
    pub(crate) render_world: bool,
    /// Written without a change event since the render world last extracted (each once).
    pub(crate) written: Vec<AssetId<Mesh>>,
    /// Handed back by the render world: to be re-uploaded whole.
    pub(crate) refused: Vec<AssetId<Mesh>>,
}

impl VertexUploads {
    /// The mesh `id` to write a new shape into: untracked and queued for a direct write when
    /// `direct` (the setting) and a render world takes it, else through the asset's change event.
    /// Returns whether the caller keeps the bounds.
    pub(crate) fn mesh_mut<'a>(
        &mut self,
        meshes: &'a mut Assets<Mesh>,
        id: AssetId<Mesh>,
        direct: bool,
    ) -> Option<(&'a mut Mesh, bool)> {
        let mesh = meshes.get_mut(id)?;
        if direct && self.render_world && vertex_size_fits(&mesh) {
            if !self.written.contains(&id) {
                self.written.push(id);
            }
            Some((mesh.into_inner_untracked(), true))
        } else {
            Some((mesh.into_inner(), false))
        }
    }
}

/// A vertex the GPU copies as a whole: its size a multiple of the copy alignment (4 bytes).
fn vertex_size_fits(mesh: &Mesh) -> bool {
    mesh.try_attributes().is_ok() && mesh.get_vertex_size().is_multiple_of(4)
}

/// The bounds of a mesh just written: its skinned bounds, and, when `keep_bounds` (written
/// without a change event, which Bevy's `calculate_bounds` never sees), the entity's `aabb`
/// (`None` when it opted out of automatic bounds).
pub(crate) fn refresh_bounds(mesh: &mut Mesh, keep_bounds: bool, aabb: Option<Mut<Aabb>>) {
    crate::skinning::refresh_skinned_bounds(mesh);
    if keep_bounds
        && let Some(mut aabb) = aabb
        && let Some(bounds) = mesh.compute_aabb()
    {
        *aabb = bounds;
    }
}

/// The entities whose bounds the plugin keeps (the ones Bevy's `calculate_bounds` would).
pub(crate) type KeptBounds = (
    Without<bevy::camera::visibility::NoFrustumCulling>,
    Without<bevy::camera::visibility::NoAutoAabb>,
    Without<bevy::camera::visibility::DynamicSkinnedMeshBounds>,
);

/// Marks every mesh the render world handed back as modified, so Bevy uploads it whole.
pub(crate) fn reupload_refused(
    mut uploads: ResMut<VertexUploads>,
    mut meshes: ResMut<Assets<Mesh>>,
) {
    for id in uploads.refused.drain(..) {
        if let Some(mesh) = meshes.get_mut(id) {
            mesh.into_inner();
        }
    }
}

/// The run condition of [`reupload_refused`].
pub(crate) fn any_refused(uploads: Res<VertexUploads>) -> bool {
    !uploads.refused.is_empty()
}

/// Writes a welded shape's positions into `mesh`: vertex `v` of the mesh takes
/// `positions[map[v]]` (seams welded in the solve stay closed). A mesh without `Float32x3`
/// positions is left alone.
pub(crate) fn write_positions(mesh: &mut Mesh, map: &[u32], positions: &[Vec3]) {
    if let Ok(VertexAttributeValues::Float32x3(p)) =
        mesh.try_attribute_mut(Mesh::ATTRIBUTE_POSITION)
    {
        for (dst, &w) in p.iter_mut().zip(map) {
            *dst = positions[w as usize].to_array();
        }
    }
}

/// Writes welded normals into `mesh`, as [`write_positions`] does positions.
pub(crate) fn write_normals(mesh: &mut Mesh, map: &[u32], normals: &[Vec3]) {
    if let Ok(VertexAttributeValues::Float32x3(n)) = mesh.try_attribute_mut(Mesh::ATTRIBUTE_NORMAL)
    {
        for (dst, &w) in n.iter_mut().zip(map) {
            *dst = normals[w as usize].to_array();
        }
    }
}
