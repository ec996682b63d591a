use bevy::asset::RenderAssetUsages;
use bevy::prelude::*;
use bevy_deform::prelude::*;

use crate::common::*;

#[test]
fn a_bad_mesh_fails_with_an_event_and_no_panic() {
    let mut app = app();
    #[derive(Resource, Default)]
    struct Failures(Vec<String>);
    app.init_resource::<Failures>();
    app.add_observer(
        |event: On<DeformableFailed>, mut failures: ResMut<Failures>| {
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
    frames(&mut app, 3);
    let failures = &app.world().resource::<Failures>().0;
    assert_eq!(failures.len(), 1);
    assert!(failures[0].contains("TriangleList"), "{failures:?}");
    assert!(
        app.world()
            .get::<DeformableState>(e)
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
    frames(&mut app, 3);
    let state = app.world().get::<DeformableState>(e).unwrap();
    assert!(!state.is_ready() && state.error().is_none());
}

#[test]
fn a_failed_deformable_tries_again_when_its_settings_change() {
    let mut app = app();
    #[derive(Resource, Default)]
    struct Failures(usize);
    app.init_resource::<Failures>();
    app.add_observer(|_: On<DeformableFailed>, mut n: ResMut<Failures>| n.0 += 1);
    let (e, _, _, _) = spawn_bar(&mut app);
    set_energy(&mut app, e, DeformEnergy::SmoothRotations { alpha: -1.0 });
    settle(&mut app, 20);
    let state = app.world().get::<DeformableState>(e).unwrap();
    assert!(state.error().is_some(), "a negative alpha must fail");
    // left alone, a failure is not retried every frame
    assert_eq!(app.world().resource::<Failures>().0, 1);
    set_energy(&mut app, e, DeformEnergy::SmoothRotations { alpha: 0.01 });
    settle(&mut app, 20);
    assert!(app.world().get::<DeformableState>(e).unwrap().is_ready());
    assert_eq!(app.world().resource::<Failures>().0, 1);
}

#[test]
fn the_cache_keeps_only_the_layouts_in_use_while_handles_come_and_go() {
    // every distinct handle layout (with its vertex lists) used to stay in the cache forever
    let mut app = app();
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    settle(&mut app, 2);
    let mut handle = top;
    let mut most = 0;
    for frame in 0..1000 {
        // a new layout every frame: the top handle replaced by one of another radius
        app.world_mut().entity_mut(handle).despawn();
        let radius = 0.2 + 0.3 * ((frame * 37) % 100) as f32 / 100.0;
        handle = app
            .world_mut()
            .spawn((
                DeformHandle::sphere(Vec3::Y, radius),
                Transform::from_translation(Vec3::Y + Vec3::X * 0.01 * (frame % 7) as f32),
                HandleOf(e),
            ))
            .id();
        app.update();
        let size = diagnostic(app.world(), &DeformDiagnostics::CACHE_ENTRIES);
        if frame >= 10 {
            most = most.max(size);
        }
    }
    until_idle(&mut app);
    let entries = diagnostic(app.world(), &DeformDiagnostics::CACHE_ENTRIES);
    // one operator set and the solver in use, with at most one more computing
    assert!(most <= 4, "cache grew to {most} entries");
    assert!(entries <= 2, "{entries} entries once idle");
    assert_eq!(
        diagnostic(app.world(), &DeformDiagnostics::SHARED_SOLVERS),
        1
    );
}

#[test]
fn a_rejected_handle_set_is_an_event_and_the_previous_one_stays() {
    let mut app = app();
    record::<DeformableFailed>(&mut app);
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    settle(&mut app, 10);
    nudge(&mut app, top, Vec3::X * 0.3);
    settle(&mut app, 10);
    let bent = positions(&app, e);
    // a soft handle with a negative weight is refused by the solver
    app.world_mut().spawn((
        DeformHandle::sphere(Vec3::ZERO, 0.25).soft(-1.0),
        Transform::default(),
        HandleOf(e),
    ));
    settle(&mut app, 5);
    let failures = &app.world().resource::<Seen<DeformableFailed>>().0;
    assert_eq!(failures.len(), 1, "{failures:?}");
    assert_eq!(failures[0].stage, DeformableStage::Handles);
    assert!(matches!(failures[0].error, DeformableError::Arap(_)));
    // the two handles still hold the bent bar
    let now = positions(&app, e);
    let drift = now
        .iter()
        .zip(&bent)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f32::max);
    assert!(drift < 1e-3, "moved by {drift}");
    nudge(&mut app, top, -Vec3::X * 0.3);
    settle(&mut app, 10);
    assert_ne!(positions(&app, e), bent, "the old handle set still follows");
}

#[test]
fn a_failed_solve_is_an_event_once_the_last_good_shape_stays_and_later_frames_recover() {
    // a failed solve only logged, every frame
    let mut app = app();
    record::<DeformableFailed>(&mut app);
    let (e, bottom, top, _) = spawn_bar(&mut app);
    // one handle on every vertex, placed at the top
    app.world_mut().entity_mut(bottom).despawn();
    app.world_mut().entity_mut(top).despawn();
    let all = app
        .world_mut()
        .spawn((
            DeformHandle::sphere(Vec3::Y, 3.0),
            Transform::from_translation(Vec3::Y),
            HandleOf(e),
        ))
        .id();
    settle(&mut app, 5);
    app.world_mut()
        .get_mut::<Transform>(all)
        .unwrap()
        .translation
        .x += 0.5;
    settle(&mut app, 5);
    let good = positions(&app, e);
    // turned and scaled so far that the targets of the far end overflow to infinity (the
    // handle's own transform stays finite)
    {
        let mut t = app.world_mut().get_mut::<Transform>(all).unwrap();
        t.rotation = Quat::from_rotation_z(std::f32::consts::FRAC_PI_4);
        t.scale = Vec3::splat(f32::MAX);
    }
    frames(&mut app, 20);
    let failures = &app.world().resource::<Seen<DeformableFailed>>().0;
    assert_eq!(failures.len(), 1, "once, not every frame: {failures:?}");
    assert_eq!(failures[0].stage, DeformableStage::Solve);
    assert_eq!(positions(&app, e), good, "the last good shape stays");
    // back to a sane placement: the next frames solve again
    {
        let mut t = app.world_mut().get_mut::<Transform>(all).unwrap();
        t.rotation = Quat::IDENTITY;
        t.scale = Vec3::ONE;
        t.translation.x -= 0.5;
    }
    frames(&mut app, 5);
    let rest = mesh_positions(&bar_mesh());
    let after = positions(&app, e);
    let drift = after
        .iter()
        .zip(&rest)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f32::max);
    assert!(drift < 1e-4, "back at rest to within {drift}");
    assert_eq!(seen::<DeformableFailed>(&app), 1);
}

#[test]
fn a_deformable_and_a_pose_blend_on_one_entity_are_refused() {
    let mut app = app();
    record::<DeformableFailed>(&mut app);
    record::<PoseBlendFailed>(&mut app);
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(bar_mesh());
    let set = app.world_mut().resource_mut::<Assets<PoseSet>>().add({
        let (rest, twisted) = bar_poses(&bar_mesh(), 1.0);
        PoseSet {
            poses: vec![rest, twisted],
        }
    });
    // a pose blend added to a deformable: the pose blend is refused, the deformable goes on
    let e = app
        .world_mut()
        .spawn((Mesh3d(mesh.clone()), Deformable::default()))
        .id();
    settle(&mut app, 1);
    app.world_mut()
        .entity_mut(e)
        .insert(PoseBlend::new(set.clone(), vec![1.0, 0.0]));
    settle(&mut app, 1);
    assert!(app.world().get::<PoseBlend>(e).is_none());
    assert!(app.world().get::<PoseBlendState>(e).is_none());
    assert!(app.world().get::<DeformableState>(e).unwrap().is_ready());
    assert_eq!(seen::<PoseBlendFailed>(&app), 1);
    // a deformable added to a pose blend: the deformable is refused
    let b = app
        .world_mut()
        .spawn((Mesh3d(mesh), PoseBlend::new(set, vec![1.0, 0.0])))
        .id();
    settle(&mut app, 1);
    app.world_mut().entity_mut(b).insert(Deformable::default());
    settle(&mut app, 1);
    assert!(app.world().get::<Deformable>(b).is_none());
    assert!(app.world().get::<DeformableState>(b).is_none());
    assert!(app.world().get::<PoseBlendState>(b).unwrap().is_ready());
    let refused = &app.world().resource::<Seen<DeformableFailed>>().0;
    assert_eq!(refused.len(), 1);
    assert_eq!(refused[0].stage, DeformableStage::Refused);
}

#[test]
fn managed_state_comes_and_goes_with_its_component_and_handles_with_their_mesh() {
    let mut app = app();
    let (e, bottom, top, _) = spawn_bar(&mut app);
    // required components: there from the first frame, not a frame late
    assert!(app.world().get::<DeformableState>(e).is_some());
    assert!(app.world().get::<DeformableStats>(e).is_some());
    settle(&mut app, 2);
    app.world_mut().entity_mut(e).remove::<Deformable>();
    app.update();
    assert!(app.world().get::<DeformableState>(e).is_none());
    assert!(app.world().get::<DeformableStats>(e).is_none());
    // handles despawn with their deformable (linked_spawn)
    app.world_mut().entity_mut(e).despawn();
    app.update();
    assert!(app.world().get_entity(bottom).is_err());
    assert!(app.world().get_entity(top).is_err());
    // the cache forgets them once the last user is gone (a computation that was still running on
    // the async pool when its entity went lets go of them when it ends)
    until(&mut app, "an empty cache", |w| {
        diagnostic(w, &DeformDiagnostics::CACHE_ENTRIES) == 0
    });
}

#[test]
fn a_deformable_despawned_by_a_user_system_in_the_frame_it_appears_does_not_panic() {
    #[derive(Component)]
    struct Doomed;
    let mut app = app();
    app.add_systems(
        PostUpdate,
        (|mut commands: Commands, doomed: Query<Entity, With<Doomed>>| {
            for e in &doomed {
                commands.entity(e).despawn();
            }
        })
        .after(DeformSystems::Prepare)
        .before(DeformSystems::Solve),
    );
    let (e, _, _, _) = spawn_bar(&mut app);
    frames(&mut app, 3);
    app.world_mut().entity_mut(e).insert(Doomed);
    let (fresh, _, _, _) = spawn_bar(&mut app);
    app.world_mut().entity_mut(fresh).insert(Doomed);
    frames(&mut app, 5);
    assert!(app.world().get_entity(e).is_err());
    assert!(app.world().get_entity(fresh).is_err());
}
