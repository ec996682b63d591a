//! A glTF model with seams — the Fox, whose 576 triangles each have their own three vertices —
//! deformed by handles: the feet pinned, the front of the body nodding and turning. Seams are
//! welded for the solve, so nothing tears, and the normals are rotated, so shading stays right.
//!
//! `cargo run --release --features examples --example gltf_deform`

mod common;

use bevy::asset::AssetPlugin;
use bevy::gltf::GltfAssetLabel;
use bevy::mesh::VertexAttributeValues;
use bevy::prelude::*;
use bevy_deform::prelude::*;
use common::{DemoClock, ExampleHarness, asset_path, spawn_camera_and_light};

const FOX: &str = "models/Fox.glb";

#[derive(Resource)]
struct FoxAssets {
    mesh: Handle<Mesh>,
    texture: Handle<Image>,
    spawned: bool,
}

#[derive(Component)]
struct Nod(Vec3);

fn main() -> AppExit {
    App::new()
        .add_plugins((
            DefaultPlugins.set(AssetPlugin {
                file_path: asset_path(""),
                ..default()
            }),
            DeformPlugins,
            ExampleHarness::new("gltf_deform"),
        ))
        .add_systems(Startup, setup)
        .add_systems(Update, (spawn_fox, nod))
        .run()
}

fn setup(mut commands: Commands, assets: Res<AssetServer>) {
    spawn_camera_and_light(&mut commands, Vec3::new(1.3, 0.7, 1.5));
    commands.insert_resource(FoxAssets {
        mesh: assets.load(
            GltfAssetLabel::Primitive {
                mesh: 0,
                primitive: 0,
            }
            .from_asset(FOX),
        ),
        texture: assets.load(GltfAssetLabel::Texture(0).from_asset(FOX)),

        spawned: false,
    });
}

/// Once the mesh has loaded: drop the skin's joint attributes (the example deforms the bind pose
/// itself, without the skeleton), spawn the deformable and its handles.
fn spawn_fox(
    mut commands: Commands,
    mut fox: ResMut<FoxAssets>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    if fox.spawned {
        return;
    }
    // a new asset without the skin's joint attributes (changing the loaded one in place could
    // let the renderer draw a frame of the old, skinned layout)
    let Some(mut mesh) = meshes.get(&fox.mesh).cloned() else {
        return;
    };
    mesh.remove_attribute(Mesh::ATTRIBUTE_JOINT_INDEX);
    mesh.remove_attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT);
    let Some(VertexAttributeValues::Float32x3(p)) = mesh.attribute(Mesh::ATTRIBUTE_POSITION) else {
        return;
    };
    let p: Vec<Vec3> = p.iter().map(|v| Vec3::from_array(*v)).collect();
    fox.spawned = true;
    let (lo, hi) = bevy_deform::deform_core::mesh::bounding_box(&p);
    let size = hi - lo;
    // the fox stands on y = lo.y along z; pin the feet, drag the head (the top of the front third)
    let feet: Vec<u32> = (0..p.len() as u32)
        .filter(|&v| p[v as usize].y < lo.y + 0.12 * size.y)
        .collect();
    let front: Vec<u32> = (0..p.len() as u32)
        .filter(|&v| {
            let q = p[v as usize];
            q.z > hi.z - 0.3 * size.z && q.y > lo.y + 0.45 * size.y
        })
        .collect();
    let centroid =
        |vs: &[u32]| vs.iter().map(|&v| p[v as usize]).sum::<Vec3>() / vs.len().max(1) as f32;
    let scale = 1.6 / size.z.max(size.y);
    let center = (lo + hi) * 0.5;
    let fox_entity = commands
        .spawn((
            Mesh3d(meshes.add(mesh)),
            MeshMaterial3d(materials.add(StandardMaterial {
                base_color_texture: Some(fox.texture.clone()),
                perceptual_roughness: 0.8,
                ..default()
            })),
            Transform::from_scale(Vec3::splat(scale)).with_translation(-center * scale),
            Deformable::default(),
        ))
        .id();
    // handles are placed in the fox's space: as its children
    let (fc, hc) = (centroid(&feet), centroid(&front));
    commands.spawn((
        DeformHandle::vertices(feet),
        Transform::from_translation(fc),
        HandleOf(fox_entity),
        ChildOf(fox_entity),
    ));
    commands.spawn((
        DeformHandle::vertices(front),
        Transform::from_translation(hc),
        HandleOf(fox_entity),
        ChildOf(fox_entity),
        Nod(hc),
    ));
}

fn nod(clock: Res<DemoClock>, mut q: Query<(&mut Transform, &Nod)>) {
    for (mut t, Nod(rest)) in &mut q {
        let s = (1.2 * clock.seconds).sin() * (0.5 * clock.seconds).min(1.0);
        t.translation = *rest + Vec3::new(0.0, 8.0 * s, 0.0);
        t.rotation = Quat::from_rotation_x(-0.5 * s) * Quat::from_rotation_y(0.6 * s);
    }
}
