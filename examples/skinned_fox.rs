//! Character customisation that survives animation: two Foxes run their glTF run cycle; the one
//! on the right has its ears pulled longer, its snout stretched and widened and its tail curled,
//! by handles glued to its head and tail joints. The deformation is solved in bind space, and
//! Bevy's GPU skinning plays the animation on top of it: while the handles hold still relative to
//! their joints nothing is solved and the mesh is not rewritten, however the Fox runs.
//!
//! Click the right Fox's visible (animated) surface and drag to pull that region; the panel turns
//! the customisation on and off and shows when the solver runs.
//!
//! `cargo run --release --features examples --example skinned_fox`

mod common;

use std::collections::VecDeque;

use bevy::asset::AssetPlugin;
use bevy::gltf::GltfAssetLabel;
use bevy::math::Affine3A;
use bevy::mesh::skinning::{SkinnedMesh, SkinnedMeshInverseBindposes};
use bevy::mesh::{Indices, VertexAttributeValues};
use bevy::prelude::*;
use bevy::world_serialization::{WorldAssetRoot, WorldInstanceReady};
use bevy_deform::prelude::*;
use bevy_deform::skinning::{joint_matrices, pick_skinned, skin_positions};
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};
use common::{ExampleHarness, asset_path, spawn_camera_and_light};

const FOX: &str = "models/Fox.glb";

fn main() -> AppExit {
    App::new()
        .add_plugins((
            DefaultPlugins.set(AssetPlugin {
                file_path: asset_path(""),
                ..default()
            }),
            EguiPlugin::default(),
            DeformPlugins,
            // both pictures once the customisation is in, 0.4 s of the run cycle apart
            ExampleHarness::new("skinned_fox").at_frames(120, 12),
        ))
        .init_resource::<Customisation>()
        .add_systems(Startup, setup)
        .add_systems(
            Update,
            (customise, reshape, (pick, drag).chain(), count_solves),
        )
        .add_systems(EguiPrimaryContextPass, panel)
        .run()
}

/// The customisation of the right Fox, and what the panel shows.
#[derive(Resource)]
struct Customisation {
    /// Whether the customisation is on (the handles ease towards it or back to rest).
    on: bool,
    /// How far it is applied, 0 to 1.
    amount: f32,
    /// The customised Fox's mesh entity, once its scene is spawned.
    mesh: Option<Entity>,
    /// The handles placed by the customisation: (handle, its joint-local transform at rest, at
    /// full amount).
    handles: Vec<(Entity, Transform, Transform)>,
    /// Frames with a solve among the last 120, with its iterations.
    recent: VecDeque<u32>,
    /// The handle being dragged, with the joint entity it is glued to.
    dragging: Option<(Entity, Entity)>,
}

impl Default for Customisation {
    fn default() -> Self {
        Self {
            on: true,
            amount: 0.0,
            mesh: None,
            handles: Vec::new(),
            recent: VecDeque::new(),
            dragging: None,
        }
    }
}

#[derive(Resource)]
struct Run {
    graph: Handle<AnimationGraph>,
    index: AnimationNodeIndex,
}

/// Marks the Fox that gets customised.
#[derive(Component)]
struct Customised;

fn setup(
    mut commands: Commands,
    assets: Res<AssetServer>,
    mut graphs: ResMut<Assets<AnimationGraph>>,
) {
    spawn_camera_and_light(&mut commands, Vec3::new(0.0, 1.6, 4.2));
    let (graph, index) =
        AnimationGraph::from_clip(assets.load(GltfAssetLabel::Animation(2).from_asset(FOX)));
    commands.insert_resource(Run {
        graph: graphs.add(graph),
        index,
    });
    let scene = assets.load(GltfAssetLabel::Scene(0).from_asset(FOX));
    for (x, customised) in [(-1.4, false), (1.4, true)] {
        let mut fox = commands.spawn((
            WorldAssetRoot(scene.clone()),
            // side on, facing right
            Transform::from_xyz(x, -0.6, 0.0)
                .with_scale(Vec3::splat(0.015))
                .with_rotation(Quat::from_rotation_y(std::f32::consts::FRAC_PI_2)),
        ));
        if customised {
            fox.insert(Customised);
        }
        fox.observe(start_running);
    }
}

/// Plays the run cycle once a Fox's scene is spawned; on the customised one, makes its mesh
/// deformable and glues the customisation's handles to its joints.
#[allow(clippy::too_many_arguments)]
fn start_running(
    ready: On<WorldInstanceReady>,
    mut commands: Commands,
    run: Res<Run>,
    children: Query<&Children>,
    mut players: Query<&mut AnimationPlayer>,
    customised: Query<(), With<Customised>>,
    skins: Query<(&SkinnedMesh, &Mesh3d)>,
    names: Query<&Name>,
    meshes: Res<Assets<Mesh>>,
    bindposes: Res<Assets<SkinnedMeshInverseBindposes>>,
    mut customisation: ResMut<Customisation>,
) {
    for entity in children.iter_descendants(ready.entity) {
        if let Ok(mut player) = players.get_mut(entity) {
            player.play(run.index).repeat();
            commands
                .entity(entity)
                .insert(AnimationGraphHandle(run.graph.clone()));
        }
    }
    if !customised.contains(ready.entity) {
        return;
    }
    let Some((mesh_entity, skin, mesh)) = children.iter_descendants(ready.entity).find_map(|e| {
        let (skin, mesh) = skins.get(e).ok()?;
        Some((e, skin, meshes.get(&mesh.0)?))
    }) else {
        return;
    };
    let Some(inverse) = bindposes.get(&skin.inverse_bindposes) else {
        return;
    };
    let joint = |name: &str| {
        skin.joints
            .iter()
            .position(|&j| names.get(j).is_ok_and(|n| n.as_str() == name))
    };
    let (Some(head), Some(tail), Some(root)) = (
        joint("b_Head_05"),
        joint("b_Tail03_014"),
        joint("b_Root_00"),
    ) else {
        return;
    };
    let (Some(VertexAttributeValues::Float32x3(p)), Some(dominant)) = (
        mesh.attribute(Mesh::ATTRIBUTE_POSITION),
        dominant_joints(mesh),
    ) else {
        return;
    };
    let p: Vec<Vec3> = p.iter().map(|v| Vec3::from_array(*v)).collect();
    // regions of the bind pose (y up, the Fox facing +z), by the joint that moves them most
    let select = |keep: &dyn Fn(usize, Vec3) -> bool| -> Vec<u32> {
        (0..p.len())
            .filter(|&i| keep(dominant[i], p[i]))
            .map(|i| i as u32)
            .collect()
    };
    let ears = select(&|j, v| j == head && v.y > 70.0);
    let snout = select(&|j, v| j == head && v.z > 58.0 && v.y < 66.0);
    let tail_tip = select(&|j, v| j == tail && v.z < -72.0);
    let body = select(&|j, _| j != head && j != tail && j != tail - 1);
    commands
        .entity(mesh_entity)
        .insert(Deformable::arap(ArapSettings {
            iterations_per_frame: 6,
            accelerate: true,
            ..default()
        }));
    // a handle glued to joint `j` at bind-space point `at`: its joint-local transform is the
    // joint's inverse bind pose times the placement, so that its bind-space placement is `at`
    let local = |j: usize, bind: Transform| Transform::from_matrix(inverse[j] * bind.to_matrix());
    let centroid = |v: &[u32]| v.iter().map(|&i| p[i as usize]).sum::<Vec3>() / v.len() as f32;
    let (ear_c, snout_c, tail_c) = (centroid(&ears), centroid(&snout), centroid(&tail_tip));
    let regions = [
        // the ears 8 units (of the Fox's 80) taller
        (
            ears,
            head,
            Transform::from_translation(ear_c),
            Transform::from_translation(ear_c + Vec3::Y * 8.0),
        ),
        // the snout a long muzzle: 12 units longer, half again as wide and a third taller
        (
            snout,
            head,
            Transform::from_translation(snout_c),
            Transform::from_translation(snout_c + Vec3::new(0.0, -2.0, 12.0))
                .with_scale(Vec3::new(1.5, 1.3, 1.0)),
        ),
        // the tail tip swung up and forward over the back
        (
            tail_tip,
            tail,
            Transform::from_translation(tail_c),
            Transform::from_translation(tail_c + Vec3::new(0.0, 20.0, 8.0))
                .with_rotation(Quat::from_rotation_x(-0.9)),
        ),
        // the body held where the skeleton takes it
        (body, root, Transform::IDENTITY, Transform::IDENTITY),
    ];
    for (vertices, j, rest, full) in regions {
        let (rest, full) = (local(j, rest), local(j, full));
        let handle = commands
            .spawn((
                DeformHandle::vertices(vertices),
                rest,
                HandleOf(mesh_entity),
                ChildOf(skin.joints[j]),
            ))
            .id();
        customisation.handles.push((handle, rest, full));
    }
    customisation.mesh = Some(mesh_entity);
}

/// Each vertex's joint with the largest weight.
fn dominant_joints(mesh: &Mesh) -> Option<Vec<usize>> {
    let (
        Some(VertexAttributeValues::Uint16x4(joints)),
        Some(VertexAttributeValues::Float32x4(weights)),
    ) = (
        mesh.attribute(Mesh::ATTRIBUTE_JOINT_INDEX),
        mesh.attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT),
    )
    else {
        return None;
    };
    Some(
        joints
            .iter()
            .zip(weights)
            .map(|(j, w)| {
                let k = (0..4).max_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap_or(0);
                j[k] as usize
            })
            .collect(),
    )
}

/// Eases the customisation in or out (about a second either way), once the deformable has
/// seen its handles at rest (their rest placements are where they are when first seen).
fn customise(
    time: Res<Time>,
    states: Query<&DeformableState>,
    mut customisation: ResMut<Customisation>,
) {
    let seen = customisation
        .mesh
        .and_then(|e| states.get(e).ok())
        .is_some_and(|s| s.is_ready() && !s.is_rebuilding());
    if !seen {
        return;
    }
    let target = if customisation.on { 1.0 } else { 0.0 };
    let step = time.delta_secs();
    let amount = customisation.amount;
    customisation.amount = if amount < target {
        (amount + step).min(target)
    } else {
        (amount - step).max(target)
    };
}

/// Places the customisation's handles: between rest and full, relative to their joints (so the
/// animation carries them without moving them).
fn reshape(customisation: Res<Customisation>, mut transforms: Query<&mut Transform>) {
    if !customisation.is_changed() {
        return;
    }
    let s = customisation.amount;
    let s = s * s * (3.0 - 2.0 * s);
    for (handle, rest, full) in &customisation.handles {
        if customisation.dragging.is_some_and(|(h, _)| h == *handle) {
            continue;
        }
        if let Ok(mut t) = transforms.get_mut(*handle) {
            let target = Transform {
                translation: rest.translation.lerp(full.translation, s),
                rotation: rest.rotation.slerp(full.rotation, s),
                scale: rest.scale.lerp(full.scale, s),
            };
            if *t != target {
                *t = target;
            }
        }
    }
}

/// A click on the customised Fox's visible surface: the triangle under the cursor, found on the
/// skinned positions, becomes a handle glued to the joint that moves it most.
#[allow(clippy::too_many_arguments)]
fn pick(
    mut commands: Commands,
    buttons: Res<ButtonInput<MouseButton>>,
    window: Single<&Window>,
    camera: Single<(&Camera, &GlobalTransform)>,
    mut contexts: EguiContexts,
    fox: Query<(&SkinnedMesh, &Mesh3d)>,
    meshes: Res<Assets<Mesh>>,
    bindposes: Res<Assets<SkinnedMeshInverseBindposes>>,
    globals: Query<&GlobalTransform>,
    mut customisation: ResMut<Customisation>,
) {
    if !buttons.just_pressed(MouseButton::Left)
        || contexts
            .ctx_mut()
            .is_ok_and(|c| c.egui_wants_pointer_input())
    {
        return;
    }
    let (Some(entity), Some(cursor)) = (customisation.mesh, window.cursor_position()) else {
        return;
    };
    let (camera, eye) = *camera;
    let (Ok((skin, mesh)), Ok(ray)) = (fox.get(entity), camera.viewport_to_world(eye, cursor))
    else {
        return;
    };
    let Some(mesh) = meshes.get(&mesh.0) else {
        return;
    };
    let mut matrices = Vec::new();
    let Some(VertexAttributeValues::Float32x3(p)) = mesh.attribute(Mesh::ATTRIBUTE_POSITION) else {
        return;
    };
    let bind: Vec<Vec3> = p.iter().map(|v| Vec3::from_array(*v)).collect();
    let mut skinned = Vec::new();
    if !joint_matrices(skin, &bindposes, &globals, &mut matrices)
        || skin_positions(mesh, &bind, &matrices, &mut skinned).is_err()
    {
        return;
    }
    let triangles: Vec<[u32; 3]> = match mesh.indices() {
        Some(Indices::U16(i)) => i
            .chunks_exact(3)
            .map(|t| [t[0] as u32, t[1] as u32, t[2] as u32])
            .collect(),
        Some(Indices::U32(i)) => i.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect(),
        None => (0..bind.len() as u32 / 3)
            .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
            .collect(),
    };
    let Some(hit) = pick_skinned(ray.origin, *ray.direction, &triangles, &skinned, &bind) else {
        return;
    };
    let Some(dominant) = dominant_joints(mesh) else {
        return;
    };
    let j = dominant[triangles[hit.triangle][0] as usize];
    let region: Vec<u32> = (0..bind.len() as u32)
        .filter(|&i| bind[i as usize].distance(hit.bind) < 6.0)
        .collect();
    let Some(inverse) = bindposes.get(&skin.inverse_bindposes) else {
        return;
    };
    let handle = commands
        .spawn((
            DeformHandle::vertices(region),
            Transform::from_matrix(inverse[j] * Mat4::from_translation(hit.bind)),
            HandleOf(entity),
            ChildOf(skin.joints[j]),
        ))
        .id();
    customisation.dragging = Some((handle, skin.joints[j]));
}

/// Dragging: the cursor's motion in the view plane, taken into the joint's frame, moves the
/// picked region in bind space.
fn drag(
    buttons: Res<ButtonInput<MouseButton>>,
    window: Single<&Window>,
    mut last: Local<Option<Vec2>>,
    camera: Single<&GlobalTransform, With<Camera3d>>,
    globals: Query<&GlobalTransform>,
    mut transforms: Query<&mut Transform>,
    mut customisation: ResMut<Customisation>,
) {
    let Some((handle, joint)) = customisation.dragging else {
        *last = None;
        return;
    };
    if !buttons.pressed(MouseButton::Left) {
        customisation.dragging = None;
        return;
    }
    let Some(cursor) = window.cursor_position() else {
        return;
    };
    let delta = cursor - last.replace(cursor).unwrap_or(cursor);
    let (Ok(joint), Ok(mut t)) = (globals.get(joint), transforms.get_mut(handle)) else {
        return;
    };
    // pixels to world units at about the Fox's distance, then into the joint's frame
    let world = (camera.right() * delta.x - camera.up() * delta.y) * 0.005;
    let to_joint: Affine3A = joint.affine().inverse();
    t.translation += to_joint.transform_vector3(world);
}

/// Keeps the last 120 frames' iteration counts for the panel.
fn count_solves(stats: Query<&DeformableStats>, mut customisation: ResMut<Customisation>) {
    let Some(entity) = customisation.mesh else {
        return;
    };
    let iterations = stats.get(entity).map_or(0, |s| s.iterations);
    customisation.recent.push_back(iterations);
    if customisation.recent.len() > 120 {
        customisation.recent.pop_front();
    }
}

fn panel(mut contexts: EguiContexts, mut customisation: ResMut<Customisation>) -> Result {
    let ctx = contexts.ctx_mut()?;
    egui::Window::new("skinned_fox")
        .default_pos([8.0, 8.0])
        .default_width(260.0)
        .show(ctx, |ui| {
            ui.checkbox(&mut customisation.on, "customisation (ears, snout, tail)");
            let solving = customisation.recent.iter().filter(|&&i| i > 0).count();
            ui.label(format!(
                "frames with a solve, last 2 s: {solving} of {}",
                customisation.recent.len()
            ));
            ui.label(format!(
                "iterations this frame: {}",
                customisation.recent.back().copied().unwrap_or(0)
            ));
            ui.label("The run cycle plays on the GPU; the solver runs only while a handle moves relative to its joint.");
            ui.label("Click and drag the right Fox to pull a region.");
        });
    Ok(())
}
