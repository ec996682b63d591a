//! Headless integration tests of the plugin: an app with `MinimalPlugins`, assets, meshes and
//! transforms.

use std::time::Duration;

use bevy::asset::RenderAssetUsages;
use bevy::mesh::{MeshPlugin, VertexAttributeValues};
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use bevy_deform::plugin::DeformCache;
use bevy_deform::prelude::*;

fn app() -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin::default(),
        MeshPlugin,
        TransformPlugin,
        DeformPlugin::default(),
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f32(
        1.0 / 60.0,
    )));
    app.finish();
    app.cleanup();
    app
}

fn bar_mesh() -> Mesh {
    // a cylinder along y with rings, so that it can bend (its caps are seams: welded)
    Cylinder::new(0.2, 2.0)
        .mesh()
        .resolution(12)
        .segments(16)
        .build()
}

fn positions(app: &App, entity: Entity) -> Vec<Vec3> {
    let handle = &app.world().get::<Mesh3d>(entity).unwrap().0;
    let mesh = app.world().resource::<Assets<Mesh>>().get(handle).unwrap();
    match mesh.attribute(Mesh::ATTRIBUTE_POSITION).unwrap() {
        VertexAttributeValues::Float32x3(p) => p.iter().map(|v| Vec3::from_array(*v)).collect(),
        _ => unreachable!(),
    }
}

/// Runs frames until the deformable is ready and its solver active (bounded).
fn settle(app: &mut App, frames: usize) {
    for _ in 0..frames {
        app.update();
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// A hard sphere handle of radius 0.35 on `owner`'s vertices around `center` (mesh-local), placed
/// at `placement`.
fn spawn_handle(app: &mut App, owner: Entity, center: Vec3, placement: Vec3) -> Entity {
    app.world_mut()
        .spawn((
            DeformHandle::sphere(center, 0.35),
            Transform::from_translation(placement),
            HandleOf(owner),
        ))
        .id()
}

fn spawn_bar(app: &mut App) -> (Entity, Entity, Entity, Handle<Mesh>) {
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(bar_mesh());
    let e = app
        .world_mut()
        .spawn((
            Mesh3d(mesh.clone()),
            Deformable {
                iterations_per_frame: 8,
                ..default()
            },
        ))
        .id();
    let bottom = spawn_handle(app, e, Vec3::new(0.0, -1.0, 0.0), Vec3::new(0.0, -1.0, 0.0));
    let top = spawn_handle(app, e, Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 1.0, 0.0));
    (e, bottom, top, mesh)
}

#[test]
fn moving_a_handle_moves_its_vertices_and_leaves_the_shared_asset_alone() {
    let mut app = app();
    let (e, _bottom, top, original) = spawn_bar(&mut app);
    settle(&mut app, 10);
    assert!(app.world().get::<DeformerState>(e).unwrap().is_ready());
    let rest = positions(&app, e);
    app.world_mut()
        .get_mut::<Transform>(top)
        .unwrap()
        .translation += Vec3::new(0.3, 0.0, 0.0);
    settle(&mut app, 10);
    let moved = positions(&app, e);
    let top_vertices: Vec<usize> = (0..rest.len()).filter(|&i| rest[i].y > 0.9).collect();
    let bottom_vertices: Vec<usize> = (0..rest.len()).filter(|&i| rest[i].y < -0.9).collect();
    assert!(!top_vertices.is_empty());
    for &i in &top_vertices {
        assert!(
            (moved[i] - rest[i] - Vec3::new(0.3, 0.0, 0.0)).length() < 1e-4,
            "top vertex {i}"
        );
    }
    for &i in &bottom_vertices {
        assert!((moved[i] - rest[i]).length() < 1e-4, "bottom vertex {i}");
    }
    // the original asset is untouched
    let meshes = app.world().resource::<Assets<Mesh>>();
    let VertexAttributeValues::Float32x3(p) = meshes
        .get(&original)
        .unwrap()
        .attribute(Mesh::ATTRIBUTE_POSITION)
        .unwrap()
    else {
        unreachable!()
    };
    let VertexAttributeValues::Float32x3(built) = bar_mesh()
        .attribute(Mesh::ATTRIBUTE_POSITION)
        .unwrap()
        .clone()
    else {
        unreachable!()
    };
    assert_eq!(p, &built);
    let stats = app.world().get::<DeformStats>(e).unwrap();
    assert!(stats.iterations > 0 && stats.energy.is_finite());
}

#[test]
fn rotating_a_handle_rotates_its_region() {
    let mut app = app();
    let (e, _, top, _) = spawn_bar(&mut app);
    settle(&mut app, 10);
    let rest = positions(&app, e);
    let q = Quat::from_rotation_y(0.8);
    app.world_mut().get_mut::<Transform>(top).unwrap().rotation = q;
    settle(&mut app, 10);
    let moved = positions(&app, e);
    let pivot = Vec3::new(0.0, 1.0, 0.0);
    for i in (0..rest.len()).filter(|&i| rest[i].y > 0.9) {
        let expected = pivot + q * (rest[i] - pivot);
        assert!(
            (moved[i] - expected).length() < 1e-4,
            "vertex {i}: {} vs {}",
            moved[i],
            expected
        );
    }
}

#[test]
fn a_bad_mesh_fails_with_an_event_and_no_panic() {
    let mut app = app();
    #[derive(Resource, Default)]
    struct Failures(Vec<String>);
    app.init_resource::<Failures>();
    app.add_observer(
        |event: On<DeformerFailed>, mut failures: ResMut<Failures>| {
            failures.0.push(event.error.to_string());
        },
    );
    let lines = Mesh::new(
        bevy::mesh::PrimitiveTopology::LineList,
        RenderAssetUsages::default(),
    )
    .with_inserted_attribute(
        Mesh::ATTRIBUTE_POSITION,
        vec![[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0]],
    );
    let handle = app.world_mut().resource_mut::<Assets<Mesh>>().add(lines);
    let e = app
        .world_mut()
        .spawn((Mesh3d(handle), Deformable::default()))
        .id();
    settle(&mut app, 3);
    let failures = &app.world().resource::<Failures>().0;
    assert_eq!(failures.len(), 1);
    assert!(failures[0].contains("TriangleList"), "{failures:?}");
    assert!(
        app.world()
            .get::<DeformerState>(e)
            .unwrap()
            .error()
            .is_some()
    );
}

#[test]
fn a_mesh_that_is_not_loaded_yet_is_waited_for() {
    let mut app = app();
    let handle: Handle<Mesh> = Handle::default(); // never loaded
    let e = app
        .world_mut()
        .spawn((Mesh3d(handle), Deformable::default()))
        .id();
    settle(&mut app, 3);
    let state = app.world().get::<DeformerState>(e).unwrap();
    assert!(!state.is_ready() && state.error().is_none());
}

#[test]
fn two_entities_sharing_a_mesh_deform_independently() {
    let mut app = app();
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(bar_mesh());
    let a = app
        .world_mut()
        .spawn((Mesh3d(mesh.clone()), Deformable::default()))
        .id();
    let b = app
        .world_mut()
        .spawn((Mesh3d(mesh.clone()), Deformable::default()))
        .id();
    let top = spawn_handle(
        &mut app,
        a,
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
    );
    spawn_handle(
        &mut app,
        a,
        Vec3::new(0.0, -1.0, 0.0),
        Vec3::new(0.0, -1.0, 0.0),
    );
    settle(&mut app, 10);
    let rest = positions(&app, b);
    app.world_mut()
        .get_mut::<Transform>(top)
        .unwrap()
        .translation
        .x += 0.5;
    settle(&mut app, 10);
    assert_ne!(positions(&app, a), rest);
    assert_eq!(positions(&app, b), rest);
}

#[test]
fn removing_and_re_adding_handles() {
    let mut app = app();
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    settle(&mut app, 10);
    let rest = positions(&app, e);
    app.world_mut()
        .get_mut::<Transform>(top)
        .unwrap()
        .translation
        .x += 0.4;
    settle(&mut app, 10);
    let bent = positions(&app, e);
    assert_ne!(bent, rest);
    // without the top handle the bar relaxes: nothing pulls it any more, and it does not move
    app.world_mut().entity_mut(top).despawn();
    settle(&mut app, 10);
    let relaxed = positions(&app, e);
    let max_top_x = |p: &[Vec3]| {
        p.iter()
            .zip(&rest)
            .filter(|(_, r)| r.y > 0.9)
            .map(|(v, _)| v.x)
            .fold(f32::MIN, f32::max)
    };
    assert!(max_top_x(&relaxed) < max_top_x(&bent));
    // a new handle at the top, moved the other way
    let again = spawn_handle(
        &mut app,
        e,
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
    );
    settle(&mut app, 5);
    app.world_mut()
        .get_mut::<Transform>(again)
        .unwrap()
        .translation
        .x -= 0.3;
    settle(&mut app, 15);
    let other_way = positions(&app, e);
    assert!(
        other_way
            .iter()
            .zip(&rest)
            .filter(|(_, r)| r.y > 0.9)
            .all(|(v, r)| v.x < r.x - 0.1)
    );
}

#[test]
fn no_system_order_ambiguities_involve_the_plugin() {
    use bevy::ecs::schedule::{LogLevel, ScheduleBuildSettings};
    let mut app = app();
    app.edit_schedule(PostUpdate, |s| {
        s.set_build_settings(ScheduleBuildSettings {
            ambiguity_detection: LogLevel::Warn,
            ..default()
        });
    });
    spawn_bar(&mut app);
    app.update();
    let world = app.world();
    let schedule = world.resource::<Schedules>().get(PostUpdate).unwrap();
    let graph = schedule.graph();
    let ours: Vec<_> = graph
        .conflicting_systems()
        .to_string(graph, world.components())
        .filter(|(a, b, _)| a.contains("bevy_deform") || b.contains("bevy_deform"))
        .map(|(a, b, _)| format!("{a} <-> {b}"))
        .collect();
    assert!(ours.is_empty(), "ambiguities: {ours:?}");
}

#[test]
fn bounds_are_right_in_the_same_frame() {
    use bevy::camera::primitives::Aabb;
    use bevy::camera::visibility::VisibilityPlugin;
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin::default(),
        MeshPlugin,
        TransformPlugin,
        VisibilityPlugin,
        DeformPlugin::default(),
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f32(
        1.0 / 60.0,
    )));
    app.finish();
    app.cleanup();
    let (e, _, top, _) = spawn_bar(&mut app);
    settle(&mut app, 10);
    app.world_mut()
        .get_mut::<Transform>(top)
        .unwrap()
        .translation
        .x += 0.6;
    // a single frame: the handle moves, the mesh is written, the Aabb follows
    app.update();
    let p = positions(&app, e);
    let max_x = p.iter().map(|v| v.x).fold(f32::MIN, f32::max);
    let aabb = app.world().get::<Aabb>(e).expect("an Aabb");
    let aabb_max_x = aabb.center.x + aabb.half_extents.x;
    assert!(max_x > 0.5, "the top moved ({max_x})");
    assert!(
        (aabb_max_x - max_x).abs() < 1e-4,
        "aabb {aabb_max_x} vs mesh {max_x}"
    );
}

#[test]
fn instances_with_the_same_mesh_and_layout_share_one_factorization() {
    let mut app = app();
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(bar_mesh());
    let mut tops = Vec::new();
    let mut deformables = Vec::new();
    for k in 0..4 {
        let e = app
            .world_mut()
            .spawn((
                Mesh3d(mesh.clone()),
                Deformable::default(),
                Transform::from_xyz(k as f32, 0.0, 0.0),
            ))
            .id();
        spawn_handle(
            &mut app,
            e,
            Vec3::new(0.0, -1.0, 0.0),
            Vec3::new(k as f32, -1.0, 0.0),
        );
        tops.push(spawn_handle(
            &mut app,
            e,
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(k as f32, 1.0, 0.0),
        ));
        deformables.push(e);
    }
    settle(&mut app, 20);
    assert_eq!(app.world().resource::<DeformCache>().solver_count(), 1);
    let factor = app
        .world()
        .get::<DeformerState>(deformables[0])
        .unwrap()
        .shared_factor_bytes();
    assert!(factor > 0);
    for &e in &deformables {
        let state = app.world().get::<DeformerState>(e).unwrap();
        assert_eq!(state.shared_factor_bytes(), factor);
        assert!(state.instance_bytes() > 0);
    }
    // each instance still deforms on its own
    let rest: Vec<Vec<Vec3>> = deformables.iter().map(|&e| positions(&app, e)).collect();
    app.world_mut()
        .get_mut::<Transform>(tops[2])
        .unwrap()
        .translation
        .x += 0.3;
    settle(&mut app, 5);
    for (k, &e) in deformables.iter().enumerate() {
        let moved = positions(&app, e) != rest[k];
        assert_eq!(moved, k == 2, "instance {k}");
    }
}

#[test]
fn the_poisson_method_follows_the_same_handles_and_switches_at_run_time() {
    let mut app = app();
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    app.world_mut().get_mut::<Deformable>(e).unwrap().method = DeformMethod::Poisson;
    settle(&mut app, 10);
    assert!(app.world().get::<DeformerState>(e).unwrap().is_ready());
    let rest = positions(&app, e);
    // a quarter turn about y and a scale of 1.2 at the top handle (rotation about the handle)
    let turn = Quat::from_rotation_y(std::f32::consts::FRAC_PI_2);
    {
        let mut t = app.world_mut().get_mut::<Transform>(top).unwrap();
        t.rotation = turn;
        t.scale = Vec3::splat(1.2);
    }
    settle(&mut app, 5);
    let moved = positions(&app, e);
    let handle_at = Vec3::new(0.0, 1.0, 0.0);
    for i in (0..rest.len()).filter(|&i| rest[i].distance(handle_at) <= 0.35) {
        let expected = handle_at + turn * ((rest[i] - handle_at) * 1.2);
        assert!((moved[i] - expected).length() < 1e-4, "top vertex {i}");
    }
    for i in (0..rest.len()).filter(|&i| rest[i].distance(-handle_at) <= 0.35) {
        assert!((moved[i] - rest[i]).length() < 1e-4, "bottom vertex {i}");
    }
    // the middle ring turns part of the way (smooth propagation), not rigidly with the top
    let middle: Vec<usize> = (0..rest.len())
        .filter(|&i| rest[i].y.abs() < 0.07 && rest[i].xz().length() > 0.15)
        .collect();
    assert!(!middle.is_empty());
    for &i in &middle {
        let (a, b) = (rest[i].xz(), moved[i].xz());
        let angle = a.angle_to(b).abs();
        assert!(
            angle > 0.2 && angle < 1.3,
            "middle vertex {i} turned {angle}"
        );
    }
    let stats = *app.world().get::<DeformStats>(e).unwrap();
    assert_eq!(
        stats.iterations, 0,
        "nothing moved in the last frame: no solve"
    );

    // back to ARAP at run time: the operators are rebuilt, the handles keep their rest
    // placements, so the turned and scaled top stays where it is
    app.world_mut().get_mut::<Deformable>(e).unwrap().method = DeformMethod::Arap;
    settle(&mut app, 20);
    let arap = positions(&app, e);
    for i in (0..rest.len()).filter(|&i| rest[i].distance(-handle_at) <= 0.35) {
        assert!(
            (arap[i] - rest[i]).length() < 1e-4,
            "bottom vertex {i} under ARAP"
        );
    }
    for i in (0..rest.len()).filter(|&i| rest[i].distance(handle_at) <= 0.35) {
        let expected = handle_at + turn * ((rest[i] - handle_at) * 1.2);
        assert!(
            (arap[i] - expected).length() < 1e-4,
            "top vertex {i} under ARAP"
        );
    }
}

#[test]
fn a_handle_on_a_named_vertex_group_holds_those_vertices() {
    use bevy::mesh::{MeshVertexAttribute, VertexFormat};
    const TOP: MeshVertexAttribute =
        MeshVertexAttribute::new("handle_top", 0x5eed_0001, VertexFormat::Float32);
    let mut app = app();
    let mut mesh = bar_mesh();
    let VertexAttributeValues::Float32x3(p) = mesh.attribute(Mesh::ATTRIBUTE_POSITION).unwrap()
    else {
        unreachable!()
    };
    let group: Vec<f32> = p
        .iter()
        .map(|v| if v[1] > 0.9 { 1.0 } else { 0.0 })
        .collect();
    mesh.insert_attribute(TOP, group);
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let e = app
        .world_mut()
        .spawn((Mesh3d(mesh), Deformable::default()))
        .id();
    spawn_handle(
        &mut app,
        e,
        Vec3::new(0.0, -1.0, 0.0),
        Vec3::new(0.0, -1.0, 0.0),
    );
    let top = app
        .world_mut()
        .spawn((
            DeformHandle::attribute("handle_top"),
            Transform::default(),
            HandleOf(e),
        ))
        .id();
    settle(&mut app, 10);
    let rest = positions(&app, e);
    app.world_mut()
        .get_mut::<Transform>(top)
        .unwrap()
        .translation = Vec3::new(0.0, 0.0, 0.4);
    settle(&mut app, 10);
    let moved = positions(&app, e);
    for i in 0..rest.len() {
        if rest[i].y > 0.9 {
            assert!(
                (moved[i] - rest[i] - Vec3::new(0.0, 0.0, 0.4)).length() < 1e-4,
                "{i}"
            );
        }
    }
}

#[test]
fn the_plugins_default_settings_reach_entities_that_ask_for_them() {
    let mut app = App::new();
    let defaults = Deformable {
        method: DeformMethod::Poisson,
        iterations_per_frame: 2,
        ..default()
    };
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin::default(),
        MeshPlugin,
        TransformPlugin,
        DeformPlugin::default().with_defaults(defaults.clone()),
    ));
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(bar_mesh());
    let asked = app
        .world_mut()
        .spawn((Mesh3d(mesh.clone()), DeformableDefaults))
        .id();
    let explicit = app
        .world_mut()
        .spawn((Mesh3d(mesh), Deformable::default(), DeformableDefaults))
        .id();
    app.update();
    assert_eq!(app.world().get::<Deformable>(asked), Some(&defaults));
    assert_eq!(
        app.world().get::<Deformable>(explicit),
        Some(&Deformable::default())
    );
}

#[test]
fn a_pose_blend_selecting_a_pose_shows_it_and_bad_poses_fail() {
    let mut app = app();
    let mesh = bar_mesh();
    let VertexAttributeValues::Float32x3(p) = mesh.attribute(Mesh::ATTRIBUTE_POSITION).unwrap()
    else {
        unreachable!()
    };
    let rest: Vec<Vec3> = p.iter().map(|v| Vec3::from_array(*v)).collect();
    // a quarter-turn twist about the bar's axis, growing with height
    let twisted: Vec<Vec3> = rest
        .iter()
        .map(|p| Quat::from_rotation_y(0.8 * (p.y + 1.0)) * *p)
        .collect();
    let set = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest.clone(), twisted.clone()],
        });
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let e = app
        .world_mut()
        .spawn((
            Mesh3d(mesh.clone()),
            PoseBlend::new(set.clone(), vec![0.0, 1.0]),
        ))
        .id();
    settle(&mut app, 10);
    assert!(app.world().get::<PoseBlendState>(e).unwrap().is_ready());
    let shown = positions(&app, e);
    for (i, (a, b)) in shown.iter().zip(&twisted).enumerate() {
        assert!(a.distance(*b) < 1e-3, "vertex {i}: {a} vs {b}");
    }
    // a wrong weight count keeps the previous blend
    app.world_mut().get_mut::<PoseBlend>(e).unwrap().weights = vec![0.5];
    settle(&mut app, 2);
    assert_eq!(positions(&app, e), shown);

    // a pose that does not fit the mesh: PoseBlendFailed, the mesh left alone
    #[derive(Resource, Default)]
    struct Failed(usize);
    app.init_resource::<Failed>();
    app.add_observer(|_: On<PoseBlendFailed>, mut f: ResMut<Failed>| f.0 += 1);
    let bad = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest.clone(), rest[..10].to_vec()],
        });
    let other = app
        .world_mut()
        .spawn((
            Mesh3d(mesh),
            PoseBlend::new(bad, vec![0.0, 1.0]).with_method(BlendMethod::Linear),
        ))
        .id();
    settle(&mut app, 10);
    assert_eq!(app.world().resource::<Failed>().0, 1);
    assert_eq!(positions(&app, other), rest);
}

/// The bar's rest positions and the bar twisted by `angle` about its axis (y), growing with
/// height.
fn bar_poses(mesh: &Mesh, angle: f32) -> (Vec<Vec3>, Vec<Vec3>) {
    let VertexAttributeValues::Float32x3(p) = mesh.attribute(Mesh::ATTRIBUTE_POSITION).unwrap()
    else {
        unreachable!()
    };
    let rest: Vec<Vec3> = p.iter().map(|v| Vec3::from_array(*v)).collect();
    let twisted = rest
        .iter()
        .map(|p| Quat::from_rotation_y(angle * (p.y + 1.0) / 2.0) * *p)
        .collect();
    (rest, twisted)
}

#[test]
fn a_dihedral_pose_blend_goes_through_a_full_turn() {
    let mut app = app();
    let mesh = bar_mesh();
    let (rest, full_turn) = bar_poses(&mesh, std::f32::consts::TAU);
    let set = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest.clone(), full_turn.clone()],
        });
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let e = app
        .world_mut()
        .spawn((
            Mesh3d(mesh),
            PoseBlend::new(set, vec![0.0, 1.0]).with_method(BlendMethod::Dihedral),
        ))
        .id();
    settle(&mut app, 10);
    let state = app.world().get::<PoseBlendState>(e).unwrap();
    assert!(state.is_ready());
    assert!(state.dihedral_report().is_some_and(|r| r.converged));
    for (i, (a, b)) in positions(&app, e).iter().zip(&full_turn).enumerate() {
        assert!(a.distance(*b) < 1e-3, "vertex {i}: {a} vs {b}");
    }
    // half-way, the middle ring (turned by half a turn in the pose) keeps its size; linear
    // blending collapses it onto the axis
    app.world_mut().get_mut::<PoseBlend>(e).unwrap().weights = vec![0.0, 0.5];
    settle(&mut app, 30);
    let shown = positions(&app, e);
    let top: Vec<usize> = (0..rest.len())
        .filter(|&i| rest[i].y.abs() < 1e-3)
        .collect();
    let width = |p: &[Vec3]| {
        let c = top.iter().map(|&i| p[i]).sum::<Vec3>() / top.len() as f32;
        top.iter().map(|&i| p[i].distance(c)).fold(0.0, f32::max)
    };
    let (rest_width, mid_width) = (width(&rest), width(&shown));

    assert!(
        (mid_width / rest_width - 1.0).abs() < 0.05,
        "middle ring {mid_width} against {rest_width} at rest"
    );
    app.world_mut().get_mut::<PoseBlend>(e).unwrap().method = BlendMethod::Linear;
    settle(&mut app, 2);
    let linear_width = width(&positions(&app, e));
    assert!(linear_width < 0.1 * rest_width, "linear: {linear_width}");
}

#[test]
fn a_pose_blend_of_the_meshs_own_morph_targets_follows_its_morph_weights_and_bakes() {
    use bevy::mesh::morph::{MorphAttributes, MorphWeights};
    let mut app = app();
    let mesh = bar_mesh();
    let (rest, twisted) = bar_poses(&mesh, 1.6);
    let targets: Vec<MorphAttributes> = rest
        .iter()
        .zip(&twisted)
        .map(|(r, t)| MorphAttributes {
            position: *t - *r,
            ..Default::default()
        })
        .collect();
    let handle = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(mesh.clone().with_morph_targets(targets));
    let e = app
        .world_mut()
        .spawn((
            Mesh3d(handle.clone()),
            MorphWeights::new(vec![1.0], None).unwrap(),
            PoseBlend::from_morph_targets(),
        ))
        .id();
    settle(&mut app, 10);
    assert_eq!(app.world().get::<PoseBlend>(e).unwrap().weights, vec![1.0]);
    for (i, (a, b)) in positions(&app, e).iter().zip(&twisted).enumerate() {
        assert!(a.distance(*b) < 1e-3, "vertex {i}: {a} vs {b}");
    }
    // the entity's copy has no morph targets (the GPU must not add them again); the asset
    // keeps its own
    let meshes = app.world().resource::<Assets<Mesh>>();
    let copy = app.world().get::<Mesh3d>(e).unwrap().0.clone();
    assert_ne!(copy, handle);
    assert!(!meshes.get(&copy).unwrap().has_morph_targets());
    assert!(meshes.get(&handle).unwrap().has_morph_targets());
    // the weights follow MorphWeights
    app.world_mut()
        .get_mut::<MorphWeights>(e)
        .unwrap()
        .weights_mut()[0] = 0.0;
    settle(&mut app, 2);
    for (i, (a, b)) in positions(&app, e).iter().zip(&rest).enumerate() {
        assert!(a.distance(*b) < 1e-3, "vertex {i}: {a} vs {b}");
    }

    // baking: one morph target per sample, played back as position deltas from the rest
    let world = app.world();
    let state = world.get::<PoseBlendState>(e).unwrap();
    let copy = world.resource::<Assets<Mesh>>().get(&copy).unwrap();
    let baked = state
        .bake(copy, BlendMethod::Poisson, &[vec![1.0], vec![0.5]])
        .unwrap();
    let deltas = baked.morph_targets().unwrap();
    assert_eq!(deltas.len(), 2 * rest.len());
    assert_eq!(baked.morph_target_names().unwrap().len(), 2);
    let VertexAttributeValues::Float32x3(base) = baked.attribute(Mesh::ATTRIBUTE_POSITION).unwrap()
    else {
        unreachable!()
    };
    for (v, (b, t)) in base.iter().zip(&twisted).enumerate() {
        let shown = Vec3::from_array(*b) + deltas[v].position;
        assert!(shown.distance(*t) < 1e-3, "vertex {v}: {shown} vs {t}");
    }
    assert!(matches!(
        state.bake(copy, BlendMethod::Poisson, &[vec![0.5, 0.5]]),
        Err(bevy_deform::pose_blend::PoseBlendError::WeightCount {
            expected: 1,
            found: 2
        })
    ));

    // a mesh without morph targets fails with an event and is left alone
    #[derive(Resource, Default)]
    struct Failed(Vec<String>);
    app.init_resource::<Failed>();
    app.add_observer(|f: On<PoseBlendFailed>, mut r: ResMut<Failed>| r.0.push(f.error.to_string()));
    let plain = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let other = app
        .world_mut()
        .spawn((Mesh3d(plain.clone()), PoseBlend::from_morph_targets()))
        .id();
    settle(&mut app, 5);
    assert_eq!(
        app.world().resource::<Failed>().0,
        vec!["the mesh has no morph targets".to_string()]
    );
    assert_eq!(app.world().get::<Mesh3d>(other).unwrap().0, plain);
}

#[test]
fn a_time_budget_too_long_for_a_duration_is_no_budget() {
    // `Duration::from_secs_f32(f32::MAX / 1e3)` panicked inside the solve system
    let mut app = app();
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    app.world_mut()
        .get_mut::<Deformable>(e)
        .unwrap()
        .time_budget_ms = Some(f32::MAX);
    settle(&mut app, 10);
    app.world_mut()
        .get_mut::<Transform>(top)
        .unwrap()
        .translation += Vec3::new(0.3, 0.0, 0.0);
    let rest = positions(&app, e);
    settle(&mut app, 1);
    let stats = app.world().get::<DeformStats>(e).unwrap();
    assert!(
        stats.iterations > 0 && stats.energy.is_finite(),
        "{stats:?}"
    );
    let moved = positions(&app, e);
    let top_vertex = (0..rest.len()).find(|&i| rest[i].y > 0.99).unwrap();
    assert!(
        moved[top_vertex].x - rest[top_vertex].x > 0.29,
        "the top followed its handle"
    );
}

#[test]
fn a_nan_weld_tolerance_builds_once_instead_of_every_frame() {
    let mut app = app();
    #[derive(Resource, Default)]
    struct Readies(usize);
    app.init_resource::<Readies>();
    app.add_observer(|_: On<DeformerReady>, mut n: ResMut<Readies>| n.0 += 1);
    let (e, _, _, _) = spawn_bar(&mut app);
    app.world_mut()
        .get_mut::<Deformable>(e)
        .unwrap()
        .weld_tolerance = f32::NAN;
    settle(&mut app, 40);
    assert!(app.world().get::<DeformerState>(e).unwrap().is_ready());
    assert_eq!(
        app.world().resource::<Readies>().0,
        1,
        "rebuilt after it was ready"
    );
}

#[test]
fn a_failed_deformable_tries_again_when_its_settings_change() {
    let mut app = app();
    #[derive(Resource, Default)]
    struct Failures(usize);
    app.init_resource::<Failures>();
    app.add_observer(|_: On<DeformerFailed>, mut n: ResMut<Failures>| n.0 += 1);
    let (e, _, _, _) = spawn_bar(&mut app);
    app.world_mut().get_mut::<Deformable>(e).unwrap().energy =
        DeformEnergy::SmoothRotations { alpha: -1.0 };
    settle(&mut app, 20);
    let state = app.world().get::<DeformerState>(e).unwrap();
    assert!(state.error().is_some(), "a negative alpha must fail");
    // left alone, a failure is not retried every frame
    assert_eq!(app.world().resource::<Failures>().0, 1);
    app.world_mut().get_mut::<Deformable>(e).unwrap().energy =
        DeformEnergy::SmoothRotations { alpha: 0.01 };
    settle(&mut app, 20);
    assert!(app.world().get::<DeformerState>(e).unwrap().is_ready());
    assert_eq!(app.world().resource::<Failures>().0, 1);
}

#[test]
fn refused_pose_weights_fail_once_and_the_last_blend_stays() {
    // NaN weights re-blended and warned every frame, with no event
    let mut app = app();
    #[derive(Resource, Default)]
    struct Failed(usize);
    app.init_resource::<Failed>();
    app.add_observer(|_: On<PoseBlendFailed>, mut f: ResMut<Failed>| f.0 += 1);
    let mesh = bar_mesh();
    let (rest, twisted) = bar_poses(&mesh, 1.0);
    let set = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest, twisted],
        });
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let e = app
        .world_mut()
        .spawn((Mesh3d(mesh), PoseBlend::new(set, vec![0.0, 0.5])))
        .id();
    settle(&mut app, 10);
    assert!(app.world().get::<PoseBlendState>(e).unwrap().is_ready());
    let shown = positions(&app, e);
    app.world_mut().get_mut::<PoseBlend>(e).unwrap().weights = vec![0.0, f32::NAN];
    settle(&mut app, 20);
    assert_eq!(app.world().resource::<Failed>().0, 1, "refused once");
    assert_eq!(positions(&app, e), shown, "the last good blend stays");
    app.world_mut().get_mut::<PoseBlend>(e).unwrap().weights = vec![0.0, 1.0];
    settle(&mut app, 2);
    assert_ne!(positions(&app, e), shown, "good weights blend again");
}
