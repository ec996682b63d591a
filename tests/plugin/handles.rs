use bevy::mesh::VertexAttributeValues;
use bevy::prelude::*;
use bevy_deform::prelude::*;

use crate::common::*;

#[test]
fn moving_a_handle_moves_its_vertices_and_leaves_the_shared_asset_alone() {
    let mut app = app();
    let (e, _bottom, top, original) = spawn_bar(&mut app);
    settle(&mut app, 10);
    assert!(app.world().get::<DeformableState>(e).unwrap().is_ready());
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
    // once converged, with no handle moving, the solve stops (and the mesh is not rewritten)
    let stats = app.world().get::<DeformableStats>(e).unwrap();
    assert!(
        stats.iterations == 0 && stats.energy.is_finite(),
        "{stats:?}"
    );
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
fn removing_every_handle_keeps_the_shape_and_lets_the_solver_go() {
    let mut app = app();
    let (e, bottom, top, _) = spawn_bar(&mut app);
    settle(&mut app, 10);
    nudge(&mut app, top, Vec3::new(0.4, 0.0, 0.0));
    settle(&mut app, 10);
    let bent = positions(&app, e);
    assert_eq!(
        diagnostic(app.world(), &DeformDiagnostics::SHARED_SOLVERS),
        1
    );
    app.world_mut().entity_mut(top).despawn();
    app.world_mut().entity_mut(bottom).despawn();
    settle(&mut app, 10);
    // nothing holds the mesh or pulls it: it stays as it was, and its factor is given up
    assert_eq!(positions(&app, e), bent);
    assert_eq!(
        diagnostic(app.world(), &DeformDiagnostics::SHARED_SOLVERS),
        0
    );
    assert_eq!(app.world().get::<DeformableStats>(e).unwrap().iterations, 0);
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
fn bounds_are_right_in_the_same_frame() {
    use bevy::camera::primitives::Aabb;
    use bevy::camera::visibility::VisibilityPlugin;
    let mut app = app_with((VisibilityPlugin, DeformPlugins));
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
fn a_converged_shape_with_no_handle_moving_is_neither_solved_nor_rewritten() {
    let mut app = app();
    record_modified(&mut app);
    let (e, _bottom, top, _) = spawn_bar(&mut app);
    settle(&mut app, 2);
    nudge(&mut app, top, Vec3::X * 0.3);
    until(&mut app, "convergence", |w| {
        w.get::<DeformableStats>(e).unwrap().iterations == 0
    });
    let copy = app.world().get::<Mesh3d>(e).unwrap().0.id();
    app.world_mut().resource_mut::<Modified>().0.clear();
    frames(&mut app, 20);
    assert!(
        !app.world().resource::<Modified>().0.contains(&copy),
        "the mesh was rewritten with nothing moving"
    );
    assert_eq!(app.world().get::<DeformableStats>(e).unwrap().iterations, 0);
    // a handle that moves again is followed at once
    nudge(&mut app, top, Vec3::X * 0.1);
    app.update();
    assert!(app.world().get::<DeformableStats>(e).unwrap().iterations > 0);
    frames(&mut app, 1);
    assert!(app.world().resource::<Modified>().0.contains(&copy));
}

/// A handle of a few vertices added on top of a deformable's set is solved through the factor it
/// already has (no new factorization), and the mesh settles where it does for a deformable given
/// the three handles from the start; taking it away again goes back to that factor in the frame
/// that does it, with no build on the async pool. Taken away from the deformable that had it
/// from the start, its vertices are freed through that one's factor, and the two settle alike;
/// put back, it is that factor's own set again at once.
#[test]
fn a_handle_added_or_taken_away_is_solved_through_the_factor_in_use() {
    let mut app = app();
    // an asset of its own for each, so that nothing is shared
    let spawn = |app: &mut App| -> (Entity, Entity) {
        let (e, _, top, _) = spawn_bar_of(app, fine_bar(), ArapSettings::default());
        (e, top)
    };
    // a few vertices on the side, half-way up
    let middle = |app: &mut App, owner: Entity| patch(app, owner, Vec3::new(0.2, 0.0, 0.0));
    let rest = mesh_positions(&fine_bar());
    let in_middle = |r: &Vec3| r.distance(Vec3::new(0.2, 0.0, 0.0)) <= 0.05;
    // the welded vertices of the middle handle (the mesh's seam runs through it: one for the
    // two copies of each vertex on it, a round-off apart)
    let held = rest
        .iter()
        .filter(|r| in_middle(r))
        .map(|r| (*r * 1e4).round().to_array().map(|c| c as i32))
        .collect::<std::collections::HashSet<_>>()
        .len();
    assert!(held > 0);
    let (added, added_top) = spawn(&mut app);
    let (fresh, fresh_top) = spawn(&mut app);
    let fresh_middle = middle(&mut app, fresh);
    settle(&mut app, 2);
    let added_middle = middle(&mut app, added);
    settle(&mut app, 2);
    let state = |app: &App, e: Entity| {
        let state = app.world().get::<DeformableState>(e).unwrap();
        (
            state.solver().held_after_factorization,
            state.solver().freed_after_factorization,
            state.is_rebuilding(),
        )
    };
    assert_eq!(state(&app, added), (held, 0, false));
    // the top moved over, the middle pushed in
    shift_x(
        &mut app,
        [
            (added_top, 0.3),
            (fresh_top, 0.3),
            (added_middle, -0.1),
            (fresh_middle, -0.1),
        ],
    );
    settle(&mut app, 60);
    assert_eq!(state(&app, added), (held, 0, false));
    assert_eq!(state(&app, fresh), (0, 0, false));
    let apart = |app: &App| max_distance(&positions(app, added), &positions(app, fresh));
    assert!(apart(&app) < 1e-3, "{} apart", apart(&app));
    let a = positions(&app, added);
    for (p, r) in a.iter().zip(&rest) {
        if in_middle(r) {
            assert!((p.x - (r.x - 0.1)).abs() < 1e-4, "{p} from {r}");
        }
    }
    // taken away: the factor's own set again, in use in the frame that takes it away
    app.world_mut().entity_mut(added_middle).despawn();
    app.update();
    assert_eq!(state(&app, added), (0, 0, false));
    let relaxed = positions(&app, added);
    assert!(
        relaxed
            .iter()
            .zip(&rest)
            .any(|(p, r)| in_middle(r) && p.x > r.x - 0.1 + 1e-3),
        "the middle still held"
    );
    // taken away from the one that had it from the start: freed through its factor
    app.world_mut().entity_mut(fresh_middle).despawn();
    settle(&mut app, 60);
    assert_eq!(state(&app, fresh), (0, held, false));
    assert!(apart(&app) < 1e-3, "{} apart", apart(&app));
    // put back: that factor's own set again, in use in the frame that does it
    middle(&mut app, fresh);
    app.update();
    assert_eq!(state(&app, fresh), (0, 0, false));
}

/// Moves each handle by its distance along x.
fn shift_x(app: &mut App, moves: impl IntoIterator<Item = (Entity, f32)>) {
    for (handle, by) in moves {
        let mut transform = app.world_mut().get_mut::<Transform>(handle).unwrap();
        transform.translation.x += by;
    }
}

/// A handle set whose correction is fuller than `refactorize_correction_at` is factorized for
/// itself in the background, and taken up with the same shape; the next change is then small
/// against the new factor. With the setting off, the correction stays.
#[test]
fn a_full_correction_is_factorized_for_its_handle_set() {
    let mut app = app();
    let set = |app: &mut App, at: Option<f32>| {
        app.world_mut()
            .resource_mut::<DeformSettings>()
            .refactorize_correction_at = at;
    };
    let state = |app: &App, e: Entity| {
        let state = app.world().get::<DeformableState>(e).unwrap();
        (
            state.solver().held_after_factorization,
            state.solver().freed_after_factorization,
            state.solver().correction_load,
        )
    };
    let (kept, _, kept_top, _) = spawn_bar_of(&mut app, fine_bar(), ArapSettings::default());
    let (refactorized, _, top, _) = spawn_bar_of(&mut app, fine_bar(), ArapSettings::default());
    settle(&mut app, 2);
    // off (a NaN setting is never reached, as `None`)
    set(&mut app, Some(f32::NAN));
    let side = Vec3::new(0.2, 0.0, 0.0);
    let kept_side = patch(&mut app, kept, side);
    settle(&mut app, 2);
    let (held, freed, load) = state(&app, kept);
    assert!(
        held > 0 && freed == 0 && load > 0.0,
        "{held} held, load {load}"
    );
    // fuller than the setting: held through the factor at first, then factorized for itself
    set(&mut app, Some(load as f32 / 2.0));
    let refactorized_side = patch(&mut app, refactorized, side);
    app.update();
    let in_use = |world: &World, handle: Entity| {
        let state = world.get::<DeformableState>(refactorized).unwrap();
        state.is_handle_in_use(handle)
    };
    assert!(
        !in_use(app.world(), refactorized_side),
        "in use before its solver is made"
    );
    until(&mut app, "the patch in use", |world| {
        in_use(world, refactorized_side)
    });
    assert_eq!(state(&app, refactorized), (held, 0, load));
    settle(&mut app, 2);
    assert_eq!(state(&app, refactorized), (0, 0, 0.0));
    assert_eq!(state(&app, kept), (held, 0, load));
    // a patch added, and taken away while its set is factorized for itself: back to the
    // factor's own set in the frame that takes it away, that factorization dropped (the async
    // pool is held from the frame the patch is taken up in, before that factorization starts,
    // so that it is still pending then)
    set(&mut app, Some(1e-6));
    let third = patch(&mut app, refactorized, Vec3::new(0.0, -0.5, 0.2));
    hold_pool_once_in_use(&mut app, vec![(refactorized, third)]);
    until(&mut app, "the third patch in use", |world| {
        in_use(world, third)
    });
    let rebuilding = |app: &App| {
        let state = app.world().get::<DeformableState>(refactorized).unwrap();
        state.is_rebuilding()
    };
    assert!(state(&app, refactorized).0 > 0 && rebuilding(&app));
    app.update();
    assert!(rebuilding(&app), "the pool held, the factorization pending");
    app.world_mut().entity_mut(third).despawn();
    app.update();
    assert_eq!(state(&app, refactorized), (0, 0, 0.0));
    assert!(!in_use(app.world(), third) && !rebuilding(&app));
    release_pool(&mut app);
    // the same handle set, the same shape
    shift_x(
        &mut app,
        [
            (kept_top, 0.3),
            (top, 0.3),
            (kept_side, -0.1),
            (refactorized_side, -0.1),
        ],
    );
    settle(&mut app, 60);
    let apart = max_distance(&positions(&app, kept), &positions(&app, refactorized));
    assert!(apart < 1e-3, "{apart} apart");
    // a second patch: against the new factor it is the patch alone, held through it; against
    // the old one the two patches are past the correction's limits, so the set is factorized
    // before it is in use
    set(&mut app, None);
    let other = Vec3::new(-0.2, 0.5, 0.0);
    patch(&mut app, kept, other);
    patch(&mut app, refactorized, other);
    settle(&mut app, 2);
    let (alone, freed, load) = state(&app, refactorized);
    assert!(
        alone > 0 && freed == 0 && load < 1.0,
        "{alone} held, load {load}"
    );
    assert_eq!(state(&app, kept), (0, 0, 0.0));
}

/// A grab takes what the player sees: a handle added on a bent bar holds its region where the
/// bar shows it (not at rest), so a grab that does not move changes nothing; of two handles on
/// one vertex the newer holds it, and an older handle whose whole region a newer one holds is
/// reported.
#[test]
fn a_grab_holds_the_shape_as_shown_and_the_newer_of_two_handles_holds_a_shared_vertex() {
    let mut app = app();
    record::<DeformableFailed>(&mut app);
    let (e, _, top, _) = spawn_bar(&mut app);
    settle(&mut app, 2);
    nudge(&mut app, top, Vec3::X * 0.6);
    settle(&mut app, 300);
    let bent = positions(&app, e);
    let rest = mesh_positions(&bar_mesh());
    let side = Vec3::new(0.2, 0.0, 0.0);
    let moved = bent
        .iter()
        .zip(&rest)
        .filter(|(_, r)| r.distance(side) <= 0.2)
        .map(|(p, r)| p.distance(*r))
        .fold(0.0, f32::max);
    assert!(
        moved > 0.05,
        "the side half-way up is far from rest: {moved}"
    );
    // the older handle's region lies inside the newer one's
    let inner = spawn_sphere_handle(&mut app, e, side, 0.1, side);
    let grab = spawn_sphere_handle(&mut app, e, side, 0.2, side);
    until(&mut app, "the grab in use", |w| {
        w.get::<DeformableState>(e).unwrap().is_handle_in_use(grab)
    });
    settle(&mut app, 100);
    // the bar is about 2.1 across its bounding box
    let d = max_distance(&positions(&app, e), &bent);
    assert!(d < 2e-4, "a grab with no move changed the shape by {d}");
    let failures = &app.world().resource::<Seen<DeformableFailed>>().0;
    assert!(
        failures.iter().any(|f| matches!(
            &f.error,
            DeformableError::Region { handle, error: RegionError::Claimed } if *handle == inner
        )),
        "{failures:?}"
    );
    // the newer handle drags every vertex of its region, the shared ones included
    nudge(&mut app, grab, Vec3::Z * 0.1);
    settle(&mut app, 100);
    let dragged = positions(&app, e);
    for (i, _) in rest
        .iter()
        .enumerate()
        .filter(|(_, r)| r.distance(side) <= 0.2)
    {
        let by = dragged[i] - bent[i];
        assert!(
            (by - Vec3::Z * 0.1).length() < 1e-4,
            "vertex {i} moved {by}"
        );
    }
}
