use bevy::ecs::system::SystemState;
use bevy::mesh::VertexAttributeValues;
use bevy::mesh::skinning::{SkinnedMesh, SkinnedMeshInverseBindposes};
use bevy::prelude::*;
use bevy_deform::deform_core::arap::subspace::SubspaceError;
use bevy_deform::prelude::*;
use bevy_deform::skinning::{joint_matrices, skin_positions};

use crate::common::*;

fn subspace(functions: u32, clusters: u32) -> Deformable {
    Deformable::subspace(SubspaceSettings {
        functions,
        clusters,
        iterations_per_frame: 30,
        ..default()
    })
}

/// A bar deformed by `deformable`, a handle at each end: (bar, top handle).
fn spawn_bar_with(app: &mut App, deformable: Deformable, at: Vec3) -> (Entity, Entity) {
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(bar_mesh());
    let e = app
        .world_mut()
        .spawn((Mesh3d(mesh), deformable, Transform::from_translation(at)))
        .id();
    spawn_handle(app, e, Vec3::new(0.0, -1.0, 0.0), Vec3::new(0.0, -1.0, 0.0));
    let top = spawn_handle(app, e, Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 1.0, 0.0));
    (e, top)
}

/// What [`skinned`] reads.
type SkinReader = (
    Query<'static, 'static, (&'static SkinnedMesh, &'static Mesh3d)>,
    Res<'static, Assets<SkinnedMeshInverseBindposes>>,
    Res<'static, Assets<Mesh>>,
    Query<'static, 'static, &'static GlobalTransform>,
);

/// The world positions a GPU skin gives `entity`'s mesh (Bevy's linear blend skinning, on the
/// CPU).
fn skinned(app: &mut App, entity: Entity) -> Vec<Vec3> {
    let mut state: SystemState<SkinReader> = SystemState::new(app.world_mut());
    let (skins, bindposes, meshes, globals) = state.get(app.world()).unwrap();
    let (skin, mesh) = skins.get(entity).expect("a skin of its own");
    let mesh = meshes.get(&mesh.0).unwrap();
    let mut matrices = Vec::new();
    assert!(joint_matrices(skin, &bindposes, &globals, &mut matrices));
    let mut out = Vec::new();
    skin_positions(mesh, &mesh_positions(mesh), &matrices, &mut out).unwrap();
    out
}

fn diagonal(p: &[Vec3]) -> f32 {
    let (lo, hi) = p
        .iter()
        .fold((Vec3::MAX, Vec3::MIN), |(l, h), p| (l.min(*p), h.max(*p)));
    lo.distance(hi)
}

#[test]
fn a_subspace_deformable_plays_its_shape_through_a_skin_and_writes_no_vertex() {
    let mut app = app();
    let offset = Vec3::new(3.0, 0.0, 0.0);
    let (e, top) = spawn_bar_with(&mut app, subspace(8, 24), Vec3::ZERO);
    // the full solver on the same bar and handles, beside it
    let (full, full_top) = spawn_bar_with(
        &mut app,
        Deformable::arap(ArapSettings {
            iterations_per_frame: 30,
            ..default()
        }),
        offset,
    );
    until_idle(&mut app);
    settle(&mut app, 3);
    let rest = positions(&app, e);
    // a skin of its own: one joint per weight function, four weights a vertex summing to 1
    let skin = app.world().get::<SkinnedMesh>(e).expect("a skin").clone();
    assert_eq!(skin.joints.len(), 8);
    {
        let meshes = app.world().resource::<Assets<Mesh>>();
        let mesh = meshes
            .get(&app.world().get::<Mesh3d>(e).unwrap().0)
            .unwrap();
        let Some(VertexAttributeValues::Float32x4(w)) =
            mesh.attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT)
        else {
            panic!("no joint weights");
        };
        assert_eq!(w.len(), rest.len());
        for (v, w) in w.iter().enumerate() {
            let sum: f32 = w.iter().sum();
            assert!((sum - 1.0).abs() < 1e-3, "vertex {v}: {w:?}");
        }
    }
    // at rest the skin gives the rest shape
    let at_rest = skinned(&mut app, e);
    assert!(max_distance(&at_rest, &rest) < 1e-4);

    // a pull at the top: the skin follows, the mesh's vertices are never written
    let pull = Vec3::new(0.6, -0.2, 0.0);
    nudge(&mut app, top, pull);
    nudge(&mut app, full_top, pull);
    settle(&mut app, 40);
    assert_eq!(positions(&app, e), rest, "no vertex written");
    let shape = skinned(&mut app, e);
    // (the subspace bar stands at the origin: its world positions are the full bar's local ones)
    let full_shape = positions(&app, full);
    let d = diagonal(&full_shape);
    let top_vertices: Vec<usize> = (0..rest.len()).filter(|&v| rest[v].y > 0.99).collect();
    let bottom_vertices: Vec<usize> = (0..rest.len()).filter(|&v| rest[v].y < -0.99).collect();
    for &v in &top_vertices {
        let off = shape[v].distance(rest[v] + pull);
        assert!(off < 0.01 * d, "top vertex {v}: {off} from its target");
    }
    for &v in &bottom_vertices {
        let off = shape[v].distance(rest[v]);
        assert!(off < 0.01 * d, "bottom vertex {v}: {off} from its target");
    }
    let apart = max_distance(&shape, &full_shape);
    assert!(
        apart < 0.05 * d,
        "{apart} from the full solver's shape ({} of the diagonal)",
        apart / d
    );

    // the deformable moved, its handles did not: in the deformable's frame they moved the
    // other way, and the shape stays where they hold it, still with no vertex written
    nudge(&mut app, e, Vec3::new(0.0, 0.0, 2.0));
    settle(&mut app, 40);
    let moved = skinned(&mut app, e);
    for &v in &bottom_vertices {
        let off = moved[v].distance(rest[v]);
        assert!(off < 0.01 * d, "bottom vertex {v} after the move: {off}");
    }
    for &v in &top_vertices {
        let off = moved[v].distance(rest[v] + pull);
        assert!(off < 0.01 * d, "top vertex {v} after the move: {off}");
    }
    assert_eq!(positions(&app, e), rest);

    // another method: the skin goes, its joints with it
    app.world_mut().get_mut::<Deformable>(e).unwrap().method = DeformMethod::default();
    until_idle(&mut app);
    settle(&mut app, 3);
    assert!(app.world().get::<SkinnedMesh>(e).is_none());
    for joint in skin.joints {
        assert!(app.world().get_entity(joint).is_err(), "joint {joint} left");
    }
}

#[test]
fn bad_subspace_settings_are_a_typed_error_and_the_mesh_is_untouched() {
    for (functions, clusters, expected) in [
        (0, 24, "functions"),
        (8, 0, "clusters"),
        (1, 24, "too few"),
        (300, 24, "functions"),
    ] {
        let mut app = app();
        record::<DeformableFailed>(&mut app);
        let (e, _) = spawn_bar_with(&mut app, subspace(functions, clusters), Vec3::ZERO);
        until_idle(&mut app);
        settle(&mut app, 3);
        let failures = take_seen::<DeformableFailed>(&mut app);
        assert_eq!(failures.len(), 1, "{functions}, {clusters}: {failures:?}");
        let error = &failures[0].error;
        let matches = match (expected, error) {
            ("functions", DeformableError::Subspace(SubspaceError::FunctionCount(n))) => {
                *n == functions as usize
            }
            ("clusters", DeformableError::Subspace(SubspaceError::ClusterCount(0))) => true,
            ("too few", DeformableError::Subspace(SubspaceError::TooFewFunctions { .. })) => true,
            _ => false,
        };
        assert!(matches, "{functions}, {clusters}: {error}");
        assert!(app.world().get::<SkinnedMesh>(e).is_none());
        let rest = mesh_positions(&bar_mesh());
        assert_eq!(positions(&app, e), rest, "the mesh is untouched");
    }
}

#[test]
fn the_subspace_method_on_a_skinned_mesh_is_refused() {
    let mut app = app();
    record::<DeformableFailed>(&mut app);
    let joint = app.world_mut().spawn(Transform::default()).id();
    let bindposes = app
        .world_mut()
        .resource_mut::<Assets<SkinnedMeshInverseBindposes>>()
        .add(SkinnedMeshInverseBindposes::from(vec![Mat4::IDENTITY]));
    let mut mesh = bar_mesh();
    let n = mesh.count_vertices();
    mesh.insert_attribute(
        Mesh::ATTRIBUTE_JOINT_INDEX,
        VertexAttributeValues::Uint16x4(vec![[0; 4]; n]),
    );
    mesh.insert_attribute(
        Mesh::ATTRIBUTE_JOINT_WEIGHT,
        vec![[1.0f32, 0.0, 0.0, 0.0]; n],
    );
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let e = app
        .world_mut()
        .spawn((
            Mesh3d(mesh),
            subspace(8, 24),
            SkinnedMesh {
                inverse_bindposes: bindposes,
                joints: vec![joint],
            },
        ))
        .id();
    until_idle(&mut app);
    let failures = take_seen::<DeformableFailed>(&mut app);
    assert_eq!(failures.len(), 1);
    assert!(
        matches!(failures[0].error, DeformableError::SubspaceSkinned),
        "{}",
        failures[0].error
    );
    assert_eq!(positions(&app, e), mesh_positions(&bar_mesh()));
}

#[test]
fn a_subspace_deformable_taken_away_takes_its_skin_with_it() {
    let mut app = app();
    let (e, top) = spawn_bar_with(&mut app, subspace(8, 24), Vec3::ZERO);
    until_idle(&mut app);
    nudge(&mut app, top, Vec3::new(0.4, 0.0, 0.0));
    settle(&mut app, 10);
    let joints = app
        .world()
        .get::<SkinnedMesh>(e)
        .expect("a skin")
        .joints
        .clone();
    app.world_mut().entity_mut(e).remove::<Deformable>();
    settle(&mut app, 2);
    assert!(
        app.world().get::<SkinnedMesh>(e).is_none(),
        "the skin stayed"
    );
    for joint in joints {
        assert!(app.world().get_entity(joint).is_err(), "joint {joint} left");
    }
    // put back with the full solver (its handles' rest placements are where they are now): a
    // pull deforms the vertices, with no skin playing on top
    app.world_mut()
        .entity_mut(e)
        .insert(Deformable::arap(ArapSettings {
            iterations_per_frame: 30,
            ..default()
        }));
    until_idle(&mut app);
    settle(&mut app, 3);
    nudge(&mut app, top, Vec3::new(0.4, 0.0, 0.0));
    settle(&mut app, 30);
    assert!(app.world().get::<SkinnedMesh>(e).is_none());
    let shown = positions(&app, e);
    let rest = mesh_positions(&bar_mesh());
    let top_moved = (0..rest.len())
        .filter(|&v| rest[v].y > 0.99)
        .map(|v| shown[v].x - rest[v].x)
        .fold(f32::INFINITY, f32::min);
    assert!(
        top_moved > 0.35,
        "the top followed its handle by {top_moved}"
    );
}

/// The last handle taken away: the skin keeps the shape it shows, as the other methods keep
/// theirs; another method taking over removes the skin and its weights from the mesh copy (a
/// mesh with joint attributes and no skin is one Bevy's renderer may not draw).
#[test]
fn the_last_handle_gone_keeps_the_shape_and_another_method_takes_the_weights_away() {
    let mut app = app();
    let (e, top) = spawn_bar_with(&mut app, subspace(8, 24), Vec3::ZERO);
    until_idle(&mut app);
    nudge(&mut app, top, Vec3::new(0.5, 0.0, 0.0));
    settle(&mut app, 20);
    let pulled = skinned(&mut app, e);
    let handles: Vec<Entity> = app
        .world()
        .get::<DeformHandles>(e)
        .unwrap()
        .entities()
        .to_vec();
    for h in handles {
        app.world_mut().entity_mut(h).despawn();
    }
    settle(&mut app, 5);
    let kept = skinned(&mut app, e);
    assert!(max_distance(&kept, &pulled) < 1e-4, "the shape went back");
    app.world_mut().get_mut::<Deformable>(e).unwrap().method = DeformMethod::Poisson;
    until_idle(&mut app);
    settle(&mut app, 3);
    assert!(app.world().get::<SkinnedMesh>(e).is_none());
    let meshes = app.world().resource::<Assets<Mesh>>();
    let mesh = meshes
        .get(&app.world().get::<Mesh3d>(e).unwrap().0)
        .unwrap();
    assert!(mesh.attribute(Mesh::ATTRIBUTE_JOINT_INDEX).is_none());
    assert!(mesh.attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT).is_none());
}
