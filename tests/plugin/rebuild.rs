//! Rebuilds: a mesh edited in place, another mesh in `Mesh3d`, failures tried again.

use bevy::mesh::VertexAttributeValues;
use bevy::mesh::morph::{MeshMorphWeights, MorphAttributes, MorphWeights};
use bevy::prelude::*;
use bevy_deform::prelude::*;

use crate::common::*;

/// Scales every position of mesh asset `mesh` by `factor`, in place.
fn scale_in_place(app: &mut App, mesh: &Handle<Mesh>, factor: f32) {
    let mut meshes = app.world_mut().resource_mut::<Assets<Mesh>>();
    let mut mesh = meshes.get_mut(mesh).unwrap();
    let Ok(VertexAttributeValues::Float32x3(p)) = mesh.try_attribute_mut(Mesh::ATTRIBUTE_POSITION)
    else {
        unreachable!()
    };
    for v in p.iter_mut() {
        *v = (Vec3::from_array(*v) * factor).to_array();
    }
}

/// A default deformable on a bar mesh asset of its own, and that asset.
fn deformable_bar_on_its_own_asset(app: &mut App) -> (Entity, Handle<Mesh>) {
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(bar_mesh());
    let e = app
        .world_mut()
        .spawn((Mesh3d(mesh.clone()), Deformable::default()))
        .id();
    (e, mesh)
}

#[test]
fn a_mesh_edited_in_place_is_deformed_from_its_new_geometry() {
    // operators were cached by asset id: the edit was ignored, by old and new instances alike
    let mut app = app();
    record::<DeformableReady>(&mut app);
    // handles that hold the ends where they are (mesh-local centres, placed at rest)
    let (e, mesh) = deformable_bar_on_its_own_asset(&mut app);
    spawn_handle(&mut app, e, Vec3::ZERO, Vec3::ZERO);
    settle(&mut app, 5);
    assert_eq!(seen::<DeformableReady>(&app), 1);
    scale_in_place(&mut app, &mesh, 1.5);
    let wider: Vec<Vec3> = mesh_positions(&bar_mesh())
        .iter()
        .map(|p| *p * 1.5)
        .collect();
    // the old solve goes on while the rebuild runs: never a frame without a shape
    until(&mut app, "the rebuild", |w| {
        w.resource::<Seen<DeformableReady>>().0.len() == 2
    });
    settle(&mut app, 40);
    assert!(max_distance(&positions(&app, e), &wider) < 1e-3);
    // a new instance of the same asset starts from the new geometry too
    let fresh = app
        .world_mut()
        .spawn((Mesh3d(mesh.clone()), Deformable::default()))
        .id();
    spawn_handle(&mut app, fresh, Vec3::ZERO, Vec3::ZERO);
    settle(&mut app, 40);
    assert!(max_distance(&positions(&app, fresh), &wider) < 1e-3);
}

#[test]
fn a_modified_event_that_leaves_the_mesh_as_it_was_rebuilds_nothing() {
    // a scene or an animation loading beside a glTF mesh makes Bevy send Modified for it: that
    // was taken for an edit, with a rebuild, a second copy and a second DeformableReady
    let mut app = app();
    record::<DeformableReady>(&mut app);
    let (e, mesh) = deformable_bar_on_its_own_asset(&mut app);
    let top = spawn_handle(&mut app, e, Vec3::Y, Vec3::Y);
    settle(&mut app, 5);
    let meshes = app.world().resource::<Assets<Mesh>>().len();
    let copy = app.world().get::<Mesh3d>(e).unwrap().0.id();
    for _ in 0..3 {
        // Modified, with the same data
        scale_in_place(&mut app, &mesh, 1.0);
        nudge(&mut app, top, Vec3::X * 0.05);
        app.update();
        assert!(
            !app.world()
                .get::<DeformableState>(e)
                .unwrap()
                .is_rebuilding()
        );
    }
    settle(&mut app, 5);
    assert_eq!(seen::<DeformableReady>(&app), 1);
    assert_eq!(app.world().resource::<Assets<Mesh>>().len(), meshes);
    assert_eq!(app.world().get::<Mesh3d>(e).unwrap().0.id(), copy);
    // and a real edit still rebuilds
    scale_in_place(&mut app, &mesh, 1.5);
    until(&mut app, "the rebuild", |w| {
        w.resource::<Seen<DeformableReady>>().0.len() == 2
    });
}

#[test]
fn another_mesh_in_mesh3d_is_deformed_from_then_on() {
    // a swapped Mesh3d was ignored: the entity showed the new mesh, undeformed for good
    let mut app = app();
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    settle(&mut app, 5);
    let thick = Cylinder::new(0.3, 2.0)
        .mesh()
        .resolution(10)
        .segments(12)
        .build();
    let thick_rest = mesh_positions(&thick);
    let thick = app.world_mut().resource_mut::<Assets<Mesh>>().add(thick);
    app.world_mut().get_mut::<Mesh3d>(e).unwrap().0 = thick.clone();
    until_idle(&mut app);
    settle(&mut app, 5);
    let shown = positions(&app, e);
    assert_eq!(
        shown.len(),
        thick_rest.len(),
        "the entity shows the new mesh"
    );
    assert!(max_distance(&shown, &thick_rest) < 1e-3);
    // and its handles drag it
    nudge(&mut app, top, Vec3::X * 0.3);
    settle(&mut app, 20);
    let moved = positions(&app, e);
    for (i, r) in thick_rest.iter().enumerate().filter(|(_, r)| r.y > 0.99) {
        assert!(
            (moved[i] - *r - Vec3::X * 0.3).length() < 1e-3,
            "top vertex {i}"
        );
    }
    // the user's mesh itself is not written to
    let meshes = app.world().resource::<Assets<Mesh>>();
    assert_eq!(mesh_positions(meshes.get(&thick).unwrap()), thick_rest);
}

#[test]
fn a_failed_rebuild_keeps_the_deformation_going_and_a_good_setting_rebuilds() {
    let mut app = app();
    record::<DeformableFailed>(&mut app);
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    settle(&mut app, 5);
    set_energy(&mut app, e, DeformEnergy::SmoothRotations { alpha: -1.0 });
    until(&mut app, "the failure", |w| {
        w.resource::<Seen<DeformableFailed>>().0.len() == 1
    });
    frames(&mut app, 10);
    assert_eq!(seen::<DeformableFailed>(&app), 1, "reported once");
    assert_eq!(
        app.world().resource::<Seen<DeformableFailed>>().0[0].stage,
        DeformableStage::Precompute
    );
    // the handles still drag the bar with the operators it had
    let before = positions(&app, e);
    nudge(&mut app, top, Vec3::X * 0.3);
    settle(&mut app, 10);
    assert_ne!(positions(&app, e), before);
    set_energy(&mut app, e, DeformEnergy::SpokesAndRims);
    settle(&mut app, 10);
    assert!(
        !app.world()
            .get::<DeformableState>(e)
            .unwrap()
            .is_rebuilding()
    );
    assert_eq!(seen::<DeformableFailed>(&app), 1);
}

#[test]
fn a_failed_pose_blend_tries_again_when_its_poses_change() {
    let mut app = app();
    record::<PoseBlendFailed>(&mut app);
    let mesh = bar_mesh();
    let (rest, twisted) = bar_poses(&mesh, 1.0);
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let bad = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest.clone(), rest[..5].to_vec()],
        });
    let e = app
        .world_mut()
        .spawn((Mesh3d(mesh), PoseBlend::new(bad, vec![0.0, 1.0])))
        .id();
    settle(&mut app, 5);
    assert_eq!(seen::<PoseBlendFailed>(&app), 1);
    let good = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest, twisted.clone()],
        });
    app.world_mut().get_mut::<PoseBlend>(e).unwrap().poses = PoseSource::Set(good);
    settle(&mut app, 2);
    assert!(app.world().get::<PoseBlendState>(e).unwrap().is_ready());
    assert!(max_distance(&positions(&app, e), &twisted) < 1e-3);
    assert_eq!(seen::<PoseBlendFailed>(&app), 1);
}

#[test]
fn a_morph_target_blend_that_fails_leaves_the_entity_exactly_as_it_was() {
    // the mesh was swapped and MeshMorphWeights removed before the precomputation could fail
    let mut app = app();
    record::<PoseBlendFailed>(&mut app);
    let mesh = bar_mesh();
    let n = mesh.count_vertices();
    let mut targets = vec![MorphAttributes::default(); n];
    targets[3].position = Vec3::NAN;
    let handle = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(mesh.with_morph_targets(targets));
    let weights = app
        .world_mut()
        .spawn(MorphWeights::new(vec![0.5], None).unwrap())
        .id();
    let e = app
        .world_mut()
        .spawn((
            Mesh3d(handle.clone()),
            MeshMorphWeights::Reference(weights),
            PoseBlend::from_morph_targets(),
        ))
        .id();
    settle(&mut app, 3);
    assert_eq!(seen::<PoseBlendFailed>(&app), 1);
    assert_eq!(app.world().get::<Mesh3d>(e).unwrap().0, handle);
    assert!(matches!(
        app.world().get::<MeshMorphWeights>(e),
        Some(MeshMorphWeights::Reference(w)) if *w == weights
    ));
}
