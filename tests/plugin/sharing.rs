use bevy::prelude::*;
use bevy_deform::prelude::*;

use crate::common::*;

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
    assert_eq!(
        diagnostic(app.world(), &DeformDiagnostics::SHARED_SOLVERS),
        1
    );
    let factor = app
        .world()
        .get::<DeformableState>(deformables[0])
        .unwrap()
        .solver()
        .shared_factor_bytes;
    assert!(factor > 0);
    for &e in &deformables {
        let state = app.world().get::<DeformableState>(e).unwrap();
        assert_eq!(state.solver().shared_factor_bytes, factor);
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

/// Instances sharing a solver with a correction move to the factor one of them computed for
/// that handle set once the correction was full (`refactorize_correction_at`), in the frame they
/// learn of it: one factor for all again, and the corrected one gone.
#[test]
fn instances_sharing_a_correction_follow_its_refactorization() {
    let mut app = app();
    app.world_mut()
        .resource_mut::<DeformSettings>()
        .refactorize_correction_at = Some(1e-6);
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(fine_bar());
    let deformables: Vec<Entity> = (0..3)
        .map(|_| {
            let e = app
                .world_mut()
                .spawn((Mesh3d(mesh.clone()), Deformable::default()))
                .id();
            for y in [-1.0, 1.0] {
                spawn_handle(&mut app, e, Vec3::new(0.0, y, 0.0), Vec3::new(0.0, y, 0.0));
            }
            e
        })
        .collect();
    settle(&mut app, 2);
    assert_eq!(
        diagnostic(app.world(), &DeformDiagnostics::SHARED_SOLVERS),
        1
    );
    // the same patch on each, in the same frame: one of them makes its solver, the others share
    // it; its refactorization is held back until they do (the async pool held from the frame it
    // is asked for)
    let pairs = deformables
        .iter()
        .map(|&e| (e, patch(&mut app, e, Vec3::new(0.2, 0.0, 0.0))))
        .collect();
    hold_pool_once_in_use(&mut app, pairs);
    let sharing = |app: &App| {
        deformables
            .iter()
            .map(|&e| {
                let state = app.world().get::<DeformableState>(e).unwrap();
                (
                    state.solver().held_after_factorization,
                    state.solver().correction_load,
                )
            })
            .collect::<Vec<_>>()
    };
    until(&mut app, "the patch in use on all three", |world| {
        deformables.iter().all(|&e| {
            let state = world.get::<DeformableState>(e).unwrap();
            state.solver().held_after_factorization > 0
        })
    });
    release_pool(&mut app);
    settle(&mut app, 2);
    assert_eq!(sharing(&app), vec![(0, 0.0); 3]);
    assert_eq!(
        diagnostic(app.world(), &DeformDiagnostics::SHARED_SOLVERS),
        1
    );
    let bytes: Vec<usize> = deformables
        .iter()
        .map(|&e| {
            let state = app.world().get::<DeformableState>(e).unwrap();
            state.solver().shared_factor_bytes
        })
        .collect();
    assert!(bytes.iter().all(|&b| b == bytes[0]), "{bytes:?}");
}
