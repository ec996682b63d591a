//! The render world's half of the direct upload (the `render` feature; see `upload`): during
//! extraction, each mesh written without a change event has its vertices packed straight into
//! the slab Bevy's mesh allocator gave it, through one staging write; a mesh without a slab of
//! its size is handed back to the main world.

use bevy::asset::{AssetId, Assets};
use bevy::mesh::Mesh;
use bevy::prelude::*;
use bevy::render::mesh::allocator::MeshAllocator;
use bevy::render::render_resource::{BufferSize, COPY_BUFFER_ALIGNMENT};
use bevy::render::renderer::RenderQueue;
use bevy::render::{ExtractSchedule, MainWorld, RenderApp};

use crate::runtime::upload::VertexUploads;

/// Lets the main world write deformed meshes untracked when the app renders.
pub(crate) fn add_direct_upload(app: &mut App) {
    let Some(render_app) = app.get_sub_app_mut(RenderApp) else {
        return;
    };
    render_app.add_systems(ExtractSchedule, write_vertex_slabs);
    app.world_mut().resource_mut::<VertexUploads>().render_world = true;
}

/// Copies every mesh the main world wrote untracked into its vertex slab.
fn write_vertex_slabs(
    mut main: ResMut<MainWorld>,
    allocator: Option<Res<MeshAllocator>>,
    queue: Res<RenderQueue>,
) {
    main.try_resource_scope(|world, mut uploads: Mut<VertexUploads>| {
        if uploads.written.is_empty() {
            return;
        }
        let meshes = world.get_resource::<Assets<Mesh>>();
        let VertexUploads {
            written, refused, ..
        } = &mut *uploads;
        for id in written.drain(..) {
            let done = meshes
                .and_then(|m| m.get(id))
                .zip(allocator.as_deref())
                .is_some_and(|(mesh, allocator)| write_vertices(mesh, id, allocator, &queue));
            if !done {
                refused.push(id);
            }
        }
    });
}

/// Packs `mesh`'s vertices into its slab; false when it has none of its size.
fn write_vertices(
    mesh: &Mesh,
    id: AssetId<Mesh>,
    allocator: &MeshAllocator,
    queue: &RenderQueue,
) -> bool {
    if mesh.try_attributes().is_err() {
        return false;
    }
    let Some(slice) = allocator.mesh_vertex_slice(&id) else {
        return false;
    };
    let stride = mesh.get_vertex_size();
    let count = mesh.count_vertices() as u64;
    let offset = u64::from(slice.range.start) * stride;
    let size = count * stride;
    if u64::from(slice.range.end - slice.range.start) != count
        || !offset.is_multiple_of(COPY_BUFFER_ALIGNMENT)
        || !size.is_multiple_of(COPY_BUFFER_ALIGNMENT)
    {
        return false;
    }
    let Some(size) = BufferSize::new(size) else {
        return false;
    };
    let Some(mut view) = queue.write_buffer_with(slice.buffer, offset, size) else {
        return false;
    };
    mesh.write_packed_vertex_buffer_data(view.slice(..));
    true
}
