//! The smallest app: a bar with a handle at each end; the top one sways and turns, and the bar
//! bends as rigidly as possible to follow it. `cargo run --features examples --example minimal`
use bevy::prelude::*;
use bevy_deform::prelude::*;

fn main() {
    App::new()
        .add_plugins((DefaultPlugins, DeformPlugin::default()))
        .add_systems(Startup, setup)
        .add_systems(Update, sway)
        .run();
}

/// Marks the handle that [`sway`] moves.
#[derive(Component)]
struct Top;

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    commands.spawn((
        Camera3d::default(),
        Transform::from_xyz(0.0, 0.5, 5.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.spawn((
        DirectionalLight::default(),
        Transform::from_xyz(3.0, 6.0, 4.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    let bar = meshes.add(
        Cylinder::new(0.2, 2.0)
            .mesh()
            .resolution(16)
            .segments(20)
            .build(),
    );
    // the deformable mesh: the plugin gives the entity its own copy of the mesh and solves it
    let mesh = commands
        .spawn((
            Mesh3d(bar),
            MeshMaterial3d(materials.add(Color::srgb(0.8, 0.55, 0.3))),
            Deformable::default(),
        ))
        .id();
    // two handles: the vertices within 0.3 of each end follow its entity's transform, relative
    // to where the handle was when first seen
    let (bottom, top) = (Vec3::new(0.0, -1.0, 0.0), Vec3::new(0.0, 1.0, 0.0));
    commands.spawn((
        DeformHandle::sphere(bottom, 0.3),
        Transform::from_translation(bottom),
        HandleOf(mesh),
    ));
    commands.spawn((
        DeformHandle::sphere(top, 0.3),
        Transform::from_translation(top),
        HandleOf(mesh),
        Top,
    ));
}

fn sway(time: Res<Time>, mut top: Single<&mut Transform, With<Top>>) {
    let s = (0.8 * time.elapsed_secs()).sin();
    top.translation.x = 0.6 * s;
    top.rotation = Quat::from_rotation_z(-0.6 * s);
}
