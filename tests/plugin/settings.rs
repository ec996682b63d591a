use bevy::prelude::*;
use bevy_deform::prelude::*;

use crate::common::*;

#[test]
fn the_poisson_method_follows_the_same_handles_and_switches_at_run_time() {
    let mut app = app();
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    app.world_mut().get_mut::<Deformable>(e).unwrap().method = DeformMethod::Poisson;
    settle(&mut app, 10);
    assert!(app.world().get::<DeformableState>(e).unwrap().is_ready());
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
    let stats = *app.world().get::<DeformableStats>(e).unwrap();
    assert_eq!(
        stats.iterations, 0,
        "nothing moved in the last frame: no solve"
    );

    // back to ARAP at run time: the operators are rebuilt, the handles keep their rest
    // placements, so the turned and scaled top stays where it is
    app.world_mut().get_mut::<Deformable>(e).unwrap().method = DeformMethod::default();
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
fn the_plugins_default_settings_reach_entities_that_ask_for_them() {
    let defaults = Deformable {
        weld_tolerance: 1e-4,
        ..Deformable::poisson()
    };
    let mut app =
        app_with(DeformPlugins.set(DeformPlugin::default().with_defaults(defaults.clone())));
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
fn a_time_budget_too_long_for_a_duration_is_no_budget() {
    // `Duration::from_secs_f32(f32::MAX / 1e3)` panicked inside the solve system
    let mut app = app();
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    arap_settings(&mut app, e).time_budget_ms = Some(f32::MAX);
    settle(&mut app, 10);
    app.world_mut()
        .get_mut::<Transform>(top)
        .unwrap()
        .translation += Vec3::new(0.3, 0.0, 0.0);
    let rest = positions(&app, e);
    settle(&mut app, 1);
    let stats = app.world().get::<DeformableStats>(e).unwrap();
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
    app.add_observer(|_: On<DeformableReady>, mut n: ResMut<Readies>| n.0 += 1);
    let (e, _, _, _) = spawn_bar(&mut app);
    app.world_mut()
        .get_mut::<Deformable>(e)
        .unwrap()
        .weld_tolerance = f32::NAN;
    settle(&mut app, 40);
    assert!(app.world().get::<DeformableState>(e).unwrap().is_ready());
    assert_eq!(
        app.world().resource::<Readies>().0,
        1,
        "rebuilt after it was ready"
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
