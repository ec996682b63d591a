//! The README's quick start: a bar with two handles, the top one swaying and turning.
//!
//! `cargo run --example minimal`

use bevy::prelude::*;
use bevy_deform::prelude::*;
use bevy_deform_examples::{DemoClock, ExampleHarness, spawn_camera_and_light};

#[derive(Component)]
struct Top;

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    spawn_camera_and_light(&mut commands, Vec3::new(0.0, 0.5, 5.0));
    let bar = meshes.add(
        Cylinder::new(0.2, 2.0)
            .mesh()
            .resolution(16)
            .segments(20)
            .build(),
    );
    let mesh = commands
        .spawn((
            Mesh3d(bar),
            MeshMaterial3d(materials.add(Color::srgb(0.8, 0.55, 0.3))),
            Deformable::default(),
        ))
        .id();
    // a handle's placement when first seen is its rest placement; moving or rotating it
    // afterwards moves or rotates its region
    let bottom = Vec3::new(0.0, -1.0, 0.0);
    let top = Vec3::new(0.0, 1.0, 0.0);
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

fn sway(clock: Res<DemoClock>, mut top: Single<&mut Transform, With<Top>>) {
    let s = (0.8 * clock.seconds).sin();
    top.translation.x = 0.6 * s;
    top.rotation = Quat::from_rotation_z(-0.6 * s);
}

fn main() -> AppExit {
    App::new()
        .add_plugins((DefaultPlugins, DeformPlugin::default()))
        // screenshots for CI when DEFORM_CAPTURE is set; otherwise only the clock `sway` reads
        .add_plugins(ExampleHarness::new("minimal"))
        .add_systems(Startup, setup)
        .add_systems(Update, sway)
        .run()
}
