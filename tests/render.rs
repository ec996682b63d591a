//! With the `render` feature, in an app that renders (headless, on whatever GPU adapter the
//! machine has): a deformed mesh reaches the vertex buffer the renderer holds for it, read back
//! from the GPU, by a direct write (`DeformSettings::direct_upload`, no `AssetEvent::Modified`,
//! its slabs kept, its bounds kept by the plugin) or through the asset. When Bevy's renderer
//! finds no GPU adapter the tests say so and pass; any other failure to start fails them.

#[path = "plugin/common.rs"]
#[allow(dead_code)]
mod common;

use std::time::Duration;

use bevy::camera::primitives::{Aabb, MeshAabb};
use bevy::prelude::*;
use bevy::render::RenderApp;
use bevy::render::mesh::allocator::{MeshAllocator, MeshAllocatorSettings};
use bevy::render::render_resource::{
    BufferDescriptor, BufferUsages, CommandEncoderDescriptor, MapMode, PollType,
};
use bevy::render::renderer::{RenderDevice, RenderQueue};
use bevy::time::TimeUpdateStrategy;
use bevy_deform::prelude::*;
use common::*;

/// A headless app with Bevy's renderer and the crate's plugins, its mesh buffers readable (for
/// the test's read-back); `None` when the machine has no GPU adapter.
fn render_app(direct_upload: bool) -> Option<App> {
    let app = std::panic::catch_unwind(|| {
        let mut app = App::new();
        app.add_plugins((
            DefaultPlugins
                .set(WindowPlugin {
                    primary_window: None,
                    exit_condition: bevy::window::ExitCondition::DontExit,
                    close_when_requested: false,
                    ..default()
                })
                .disable::<bevy::winit::WinitPlugin>()
                .disable::<bevy::log::LogPlugin>()
                .disable::<bevy::render::pipelined_rendering::PipelinedRenderingPlugin>(),
            DeformPlugins,
        ));
        app
    });
    let mut app = match app {
        Ok(app) => app,
        // only the renderer's "no adapter" is a skip; any other panic fails the test
        Err(panic) => {
            let message = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or_default();
            if message.contains("Unable to find a GPU") {
                eprintln!("skipped: no GPU adapter on this machine");
                return None;
            }
            std::panic::resume_unwind(panic);
        }
    };
    app.sub_app_mut(RenderApp)
        .insert_resource(MeshAllocatorSettings {
            extra_buffer_usages: BufferUsages::COPY_SRC,
            ..default()
        });
    while app.plugins_state() == bevy::app::PluginsState::Adding {
        bevy::tasks::tick_global_task_pools_on_main_thread();
    }
    app.finish();
    app.cleanup();
    app.insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f32(
        1.0 / 60.0,
    )));
    app.world_mut()
        .resource_mut::<DeformSettings>()
        .direct_upload = direct_upload;
    record_modified(&mut app);
    Some(app)
}

/// The positions in the GPU's vertex buffer of mesh `id` (which has `count` vertices of
/// `stride` bytes, positions first).
fn gpu_positions(app: &App, id: AssetId<Mesh>, stride: u64, count: usize) -> Vec<Vec3> {
    let world = app.sub_app(RenderApp).world();
    let device = world.resource::<RenderDevice>();
    let queue = world.resource::<RenderQueue>();
    let slice = world
        .resource::<MeshAllocator>()
        .mesh_vertex_slice(&id)
        .expect("the mesh has a vertex slab");
    assert_eq!((slice.range.end - slice.range.start) as usize, count);
    let size = count as u64 * stride;
    let staging = device.create_buffer(&BufferDescriptor {
        label: Some("read-back"),
        size,
        usage: BufferUsages::MAP_READ | BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    let mut encoder = device.create_command_encoder(&CommandEncoderDescriptor::default());
    encoder.copy_buffer_to_buffer(
        slice.buffer,
        u64::from(slice.range.start) * stride,
        &staging,
        0,
        size,
    );
    queue.submit([encoder.finish()]);
    staging
        .slice(..)
        .map_async(MapMode::Read, |r| r.expect("the read-back maps"));
    device
        .poll(PollType::wait_indefinitely())
        .expect("the GPU finishes");
    let bytes = staging.slice(..).get_mapped_range();
    bytes
        .chunks_exact(stride as usize)
        .map(|v| {
            let f = |k: usize| f32::from_le_bytes(v[4 * k..4 * k + 4].try_into().unwrap());
            Vec3::new(f(0), f(1), f(2))
        })
        .collect()
}

/// The bar, bent by its top handle for a few frames; then `check` after each of 10 more
/// frames of bending (the frames a user sees while the handle moves); then settled. Returns the
/// bar and its copy's id.
fn bend(
    app: &mut App,
    mut check: impl FnMut(&App, Entity, AssetId<Mesh>),
) -> (Entity, AssetId<Mesh>) {
    let (bar, _, top, _) = spawn_bar(app);
    until_idle(app);
    for _ in 0..20 {
        nudge(app, top, Vec3::new(0.02, 0.0, 0.0));
        app.update();
    }
    let id = app.world().get::<Mesh3d>(bar).unwrap().id();
    app.world_mut().resource_mut::<Modified>().0.clear();
    for _ in 0..10 {
        nudge(app, top, Vec3::new(0.02, 0.0, 0.0));
        app.update();
        check(app, bar, id);
    }
    settle(app, 60);
    let rest = mesh_positions(&bar_mesh());
    assert!(
        max_distance(&positions(app, bar), &rest) > 0.1,
        "the bar bent"
    );
    (bar, id)
}

/// The GPU holds what the main world's mesh holds.
fn assert_uploaded(app: &App, id: AssetId<Mesh>) {
    let mesh = app.world().resource::<Assets<Mesh>>().get(id).unwrap();
    let main = mesh_positions(mesh);
    let gpu = gpu_positions(app, id, mesh.get_vertex_size(), main.len());
    assert_eq!(gpu, main, "the GPU's vertices are the mesh's");
}

/// The bar's bounds are its mesh's.
fn assert_bounds(app: &App, bar: Entity, id: AssetId<Mesh>) {
    let mesh = app.world().resource::<Assets<Mesh>>().get(id).unwrap();
    let aabb = app.world().get::<Aabb>(bar).expect("the bar has bounds");
    assert_eq!(*aabb, mesh.compute_aabb().unwrap(), "its bounds follow");
}

/// The vertex and index ranges the renderer holds for mesh `id`.
fn slabs(
    app: &App,
    id: AssetId<Mesh>,
) -> (Option<std::ops::Range<u32>>, Option<std::ops::Range<u32>>) {
    let allocator = app.sub_app(RenderApp).world().resource::<MeshAllocator>();
    (
        allocator.mesh_vertex_slice(&id).map(|s| s.range),
        allocator.mesh_index_slice(&id).map(|s| s.range),
    )
}

#[test]
fn a_direct_upload_writes_the_vertex_slab_without_a_change_event() {
    let Some(mut app) = render_app(true) else {
        return;
    };
    let mut first = None;
    let (bar, id) = bend(&mut app, |app, bar, id| {
        // the frame's own shape, its bounds, and the same slabs as before
        assert_uploaded(app, id);
        assert_bounds(app, bar, id);
        assert_eq!(*first.get_or_insert_with(|| slabs(app, id)), slabs(app, id));
    });
    let modified = &app.world().resource::<Modified>().0;
    assert!(
        !modified.contains(&id),
        "a direct upload does not modify the asset: {} events",
        modified.len()
    );
    assert_uploaded(&app, id);
    assert_bounds(&app, bar, id);
}

#[test]
fn without_direct_upload_the_asset_carries_the_shape() {
    let Some(mut app) = render_app(false) else {
        return;
    };
    let (bar, id) = bend(&mut app, |app, _, id| assert_uploaded(app, id));
    let modified = app.world().resource::<Modified>().0.len();
    assert!(modified >= 10, "each frame modifies the asset: {modified}");
    assert_uploaded(&app, id);
    assert_bounds(&app, bar, id);
}

#[test]
fn a_pose_blend_uploads_directly_too() {
    let Some(mut app) = render_app(true) else {
        return;
    };
    let e = spawn_twist_blend(&mut app, 1.6, |set| PoseBlend::new(set, vec![1.0, 0.0]));
    settle(&mut app, 5);
    let id = app.world().get::<Mesh3d>(e).unwrap().id();
    app.world_mut().resource_mut::<Modified>().0.clear();
    for k in 1..=10 {
        let w = k as f32 / 10.0;
        app.world_mut().get_mut::<PoseBlend>(e).unwrap().weights = vec![1.0 - w, w];
        app.update();
        assert_uploaded(&app, id);
        assert_bounds(&app, e, id);
    }
    assert!(!app.world().resource::<Modified>().0.contains(&id));
    assert!(max_distance(&positions(&app, e), &bar_poses(&bar_mesh(), 1.6).1) < 1e-3);
}
