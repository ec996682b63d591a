//! Skinned meshes: deformation in bind space, handles that follow joints, pose drivers.

use bevy::ecs::system::SystemState;
use bevy::math::Affine3A;
use bevy::mesh::VertexAttributeValues;
use bevy::mesh::skinning::{SkinnedMesh, SkinnedMeshBounds, SkinnedMeshInverseBindposes};
use bevy::prelude::*;
use bevy_deform::prelude::*;
use bevy_deform::skinning::{
    SkinningError, find_joint, glue_to_joint, joint_matrices, pick_skinned, skin_positions,
};

use crate::common::*;

/// The bar with a two-joint skin: joint 0 at the bottom end, joint 1 (its child) at the top
/// end, weights blending with height.
pub(crate) fn skinned_bar_mesh() -> Mesh {
    let mut mesh = bar_mesh();
    let rest = mesh_positions(&mesh);
    let joints: Vec<[u16; 4]> = rest.iter().map(|_| [0, 1, 0, 0]).collect();
    let weights: Vec<[f32; 4]> = rest
        .iter()
        .map(|p| {
            let t = ((p.y + 1.0) / 2.0).clamp(0.0, 1.0);
            [1.0 - t, t, 0.0, 0.0]
        })
        .collect();
    mesh.insert_attribute(
        Mesh::ATTRIBUTE_JOINT_INDEX,
        VertexAttributeValues::Uint16x4(joints),
    );
    mesh.insert_attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT, weights);
    mesh.generate_skinned_mesh_bounds().unwrap();
    mesh
}

struct SkinnedBar {
    entity: Entity,
    /// The joints, bottom (the root) and top (its child).
    root: Entity,
    tip: Entity,
    /// The handles, children of the joints.
    bottom: Entity,
    top: Entity,
    source: Handle<Mesh>,
}

/// A skinned, deformable bar whose two handles are glued to its two joints.
fn spawn_skinned_bar(app: &mut App) -> SkinnedBar {
    let source = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(skinned_bar_mesh());
    // inverse bind poses: the joints' global transforms at bind time, inverted
    let bindposes = app
        .world_mut()
        .resource_mut::<Assets<SkinnedMeshInverseBindposes>>()
        .add(SkinnedMeshInverseBindposes::from(vec![
            Mat4::from_translation(Vec3::Y),
            Mat4::from_translation(-Vec3::Y),
        ]));
    let world = app.world_mut();
    let root = world.spawn(Transform::from_translation(-Vec3::Y)).id();
    let tip = world
        .spawn((Transform::from_xyz(0.0, 2.0, 0.0), ChildOf(root)))
        .id();
    let entity = world
        .spawn((
            Mesh3d(source.clone()),
            SkinnedMesh {
                inverse_bindposes: bindposes,
                joints: vec![root, tip],
            },
            Deformable::arap(ArapSettings {
                iterations_per_frame: 8,
                ..default()
            }),
        ))
        .id();
    let bottom = world
        .spawn((
            DeformHandle::sphere(-Vec3::Y, 0.35),
            Transform::default(),
            HandleOf(entity),
            ChildOf(root),
        ))
        .id();
    let top = world
        .spawn((
            DeformHandle::sphere(Vec3::Y, 0.35),
            Transform::default(),
            HandleOf(entity),
            ChildOf(tip),
        ))
        .id();
    SkinnedBar {
        entity,
        root,
        tip,
        bottom,
        top,
        source,
    }
}

/// Plays a frame of "animation": the whole skeleton moved and the tip joint bent.
fn animate(app: &mut App, bar: &SkinnedBar, t: f32) {
    let world = app.world_mut();
    let mut root = world.get_mut::<Transform>(bar.root).unwrap();
    root.translation = Vec3::new(2.0 * t, -1.0, 0.5 * t);
    root.rotation = Quat::from_rotation_z(0.7 * t) * Quat::from_rotation_y(1.3 * t);
    world.get_mut::<Transform>(bar.tip).unwrap().rotation = Quat::from_rotation_x(0.4 * t);
}

/// What [`skinned`] reads: the skins, their inverse bind poses and the joints' transforms.
type SkinParams = (
    Query<'static, 'static, &'static SkinnedMesh>,
    Res<'static, Assets<SkinnedMeshInverseBindposes>>,
    Query<'static, 'static, &'static GlobalTransform>,
);

/// `positions` of `mesh` skinned with the bar's joints as they are now.
fn skinned(app: &mut App, bar: &SkinnedBar, mesh: &Mesh, positions: &[Vec3]) -> Vec<Vec3> {
    let mut state: SystemState<SkinParams> = SystemState::new(app.world_mut());
    let (skins, bindposes, globals) = state.get(app.world()).unwrap();
    let mut matrices: Vec<Affine3A> = Vec::new();
    assert!(joint_matrices(
        skins.get(bar.entity).unwrap(),
        &bindposes,
        &globals,
        &mut matrices
    ));
    let mut out = Vec::new();
    skin_positions(mesh, positions, &matrices, &mut out).unwrap();
    out
}

#[test]
fn a_skinned_deformable_keeps_its_skin_and_deforms_in_bind_space_under_the_animation() {
    let mut app = app();
    let bar = spawn_skinned_bar(&mut app);
    // without the skin's hold, which an unskinned mesh does not have
    if let DeformMethod::Arap(s) = &mut app
        .world_mut()
        .get_mut::<Deformable>(bar.entity)
        .unwrap()
        .method
    {
        s.skin_hold_reach = 0.0;
    }
    // the same bar without a skin, its handles where the skinned bar's are in bind space
    let (twin, _, twin_top, _) = spawn_bar(&mut app);
    settle(&mut app, 2);
    animate(&mut app, &bar, 0.8);
    // the top handle pulled 0.3 along its joint's x axis; the twin's along the mesh's x axis
    nudge(&mut app, bar.top, Vec3::X * 0.3);
    nudge(&mut app, twin_top, Vec3::X * 0.3);
    settle(&mut app, 40);
    let bind = positions(&app, bar.entity);
    let unskinned = positions(&app, twin);
    assert!(
        max_distance(&bind, &unskinned) < 1e-3,
        "the bind-space shape is the unskinned one"
    );
    let meshes = app.world().resource::<Assets<Mesh>>();
    let copy = meshes
        .get(&app.world().get::<Mesh3d>(bar.entity).unwrap().0)
        .unwrap()
        .clone();
    let source = meshes.get(&bar.source).unwrap().clone();
    for attribute in [Mesh::ATTRIBUTE_JOINT_INDEX, Mesh::ATTRIBUTE_JOINT_WEIGHT] {
        assert_eq!(
            copy.attribute(attribute).map(|a| a.get_bytes().to_vec()),
            source.attribute(attribute).map(|a| a.get_bytes().to_vec()),
            "{attribute:?} kept"
        );
    }
    // what the GPU shows: the deformed bind shape skinned; the top region is where the tip
    // joint takes its rest shape moved along the joint's x axis
    let rest = mesh_positions(&source);
    let shown = skinned(&mut app, &bar, &copy, &bind);
    let tip = app
        .world()
        .get::<GlobalTransform>(bar.tip)
        .unwrap()
        .affine()
        * Affine3A::from_translation(-Vec3::Y);
    for (i, r) in rest.iter().enumerate().filter(|(_, r)| r.y > 0.99) {
        let expected = tip.transform_point3(*r + Vec3::X * 0.3);
        assert!(shown[i].distance(expected) < 1e-3, "top vertex {i}");
    }
    // the skin's bounds follow the deformed positions
    assert_eq!(
        copy.skinned_mesh_bounds(),
        Some(&SkinnedMeshBounds::from_mesh(&copy).unwrap())
    );
    assert_ne!(copy.skinned_mesh_bounds(), source.skinned_mesh_bounds());
}

#[test]
fn a_rigid_motion_of_the_whole_skeleton_leaves_the_bind_shape_at_rest() {
    let mut app = app();
    let bar = spawn_skinned_bar(&mut app);
    settle(&mut app, 2);
    let rest = positions(&app, bar.entity);
    for frame in 0..30 {
        let t = frame as f32 / 10.0;
        let mut root = app.world_mut().get_mut::<Transform>(bar.root).unwrap();
        root.translation = Vec3::new(t, -1.0 + 0.5 * t, -t);
        root.rotation = Quat::from_rotation_y(t) * Quat::from_rotation_x(0.3 * t);
        app.update();
    }
    assert!(max_distance(&positions(&app, bar.entity), &rest) < 1e-5);
    assert_eq!(
        app.world()
            .get::<DeformableStats>(bar.entity)
            .unwrap()
            .iterations,
        0
    );
}

#[test]
fn an_animation_frame_with_no_handle_moved_relative_to_its_joint_runs_no_solve_and_writes_nothing()
{
    let mut app = app();
    record_modified(&mut app);
    let bar = spawn_skinned_bar(&mut app);
    settle(&mut app, 2);
    // a deformation, held by the handles, then converged
    nudge(&mut app, bar.top, Vec3::Z * 0.25);
    until(&mut app, "convergence", |w| {
        w.get::<DeformableStats>(bar.entity).unwrap().iterations == 0
    });
    let deformed = positions(&app, bar.entity);
    let copy = app.world().get::<Mesh3d>(bar.entity).unwrap().0.id();
    app.world_mut().resource_mut::<Modified>().0.clear();
    // the animation plays: every joint moves, no handle moves relative to its joint
    for frame in 0..60 {
        animate(&mut app, &bar, (frame as f32 * 0.1).sin());
        app.update();
        assert_eq!(
            app.world()
                .get::<DeformableStats>(bar.entity)
                .unwrap()
                .iterations,
            0,
            "frame {frame}: a solve"
        );
    }
    assert!(
        !app.world().resource::<Modified>().0.contains(&copy),
        "the mesh asset was touched"
    );
    assert_eq!(positions(&app, bar.entity), deformed);
    // the bottom handle is glued to its joint too
    assert!(app.world().get::<ChildOf>(bar.bottom).is_some());
}

#[test]
fn a_pose_driver_weight_is_one_at_its_pose_and_falls_off_smoothly() {
    let mut app = app();
    let mesh = bar_mesh();
    let (rest, twisted) = bar_poses(&mesh, 1.0);
    let set = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest, twisted.clone()],
        });
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let elbow = app.world_mut().spawn(Transform::default()).id();
    let bent = Quat::from_rotation_x(std::f32::consts::FRAC_PI_2);
    let e = app
        .world_mut()
        .spawn((
            Mesh3d(mesh),
            PoseBlend::new(set, vec![0.0, 0.0]),
            PoseDriver::new(0.5).with(1, elbow, bent),
        ))
        .id();
    settle(&mut app, 1);
    let weight_at = |app: &mut App, angle: f32| {
        app.world_mut()
            .get_mut::<Transform>(elbow)
            .unwrap()
            .rotation = Quat::from_rotation_x(angle);
        app.update();
        app.world().get::<PoseBlend>(e).unwrap().weights[1]
    };
    let at_pose = weight_at(&mut app, std::f32::consts::FRAC_PI_2);
    assert!((at_pose - 1.0).abs() < 1e-5, "{at_pose}");
    // the corrective plays fully at the pose
    settle(&mut app, 1);
    assert!(
        positions(&app, e)
            .iter()
            .zip(&twisted)
            .all(|(a, b)| a.distance(*b) < 1e-3)
    );
    // smooth, monotonic fall-off away from the pose, on both sides
    let mut previous = at_pose;
    for k in 1..=20 {
        let off = k as f32 * 0.05;
        let w = weight_at(&mut app, std::f32::consts::FRAC_PI_2 + off);
        let w_other_side = weight_at(&mut app, std::f32::consts::FRAC_PI_2 - off);
        assert!((w - w_other_side).abs() < 1e-4, "symmetric at {off}");
        assert!(w < previous, "decreasing at {off}: {w} after {previous}");
        assert!(previous - w < 0.1, "no jump at {off}: {previous} to {w}");
        let expected = (-(off / 0.5).powi(2)).exp();
        assert!((w - expected).abs() < 1e-3, "{w} against {expected}");
        previous = w;
    }
}

#[test]
fn a_handle_under_an_entity_that_is_not_a_joint_keeps_the_mesh_local_meaning() {
    let mut app = app();
    let bar = spawn_skinned_bar(&mut app);
    // a third handle, on the middle ring, under a plain pivot entity (not a joint)
    let pivot = app.world_mut().spawn(Transform::default()).id();
    let middle = app
        .world_mut()
        .spawn((
            DeformHandle::sphere(Vec3::ZERO, 0.25),
            Transform::default(),
            HandleOf(bar.entity),
            ChildOf(pivot),
        ))
        .id();
    settle(&mut app, 2);
    let rest = positions(&app, bar.entity);
    // the pivot moves: its handle's region moves by as much, in the mesh's own frame
    app.world_mut()
        .get_mut::<Transform>(pivot)
        .unwrap()
        .translation = Vec3::X * 0.2;
    settle(&mut app, 30);
    let moved = positions(&app, bar.entity);
    for (i, r) in rest.iter().enumerate().filter(|(_, r)| r.length() <= 0.25) {
        assert!(
            (moved[i] - *r - Vec3::X * 0.2).length() < 1e-3,
            "vertex {i}"
        );
    }
    assert!(app.world().get::<DeformHandle>(middle).is_some());
}

#[test]
fn picking_finds_the_animated_surface_not_the_bind_pose() {
    let mut app = app();
    let bar = spawn_skinned_bar(&mut app);
    settle(&mut app, 2);
    // the whole skeleton carried 3 units along x: the bind pose is no longer where the bar is
    app.world_mut()
        .get_mut::<Transform>(bar.root)
        .unwrap()
        .translation
        .x += 3.0;
    settle(&mut app, 1);
    let meshes = app.world().resource::<Assets<Mesh>>();
    let mesh = meshes
        .get(&app.world().get::<Mesh3d>(bar.entity).unwrap().0)
        .unwrap()
        .clone();
    let bind = mesh_positions(&mesh);
    let triangles: Vec<[u32; 3]> = match mesh.indices().unwrap() {
        bevy::mesh::Indices::U16(i) => i
            .chunks(3)
            .map(|t| [t[0] as u32, t[1] as u32, t[2] as u32])
            .collect(),
        bevy::mesh::Indices::U32(i) => i.chunks(3).map(|t| [t[0], t[1], t[2]]).collect(),
    };
    let shown = skinned(&mut app, &bar, &mesh, &bind);
    // a ray from the front at height 0.5, through where the bar is drawn
    let origin = Vec3::new(3.0, 0.5, 5.0);
    let hit = pick_skinned(origin, -Vec3::Z, &triangles, &shown, &bind).expect("a hit");
    assert!(
        (hit.world - Vec3::new(3.0, 0.5, 0.2)).length() < 0.02,
        "{hit:?}"
    );
    assert!(
        (hit.bind - Vec3::new(0.0, 0.5, 0.2)).length() < 0.02,
        "{hit:?}"
    );
    // the same ray misses the bind pose
    let bind_hit = pick_skinned(origin - Vec3::X * 3.0, -Vec3::Z, &triangles, &shown, &bind);
    assert!(bind_hit.is_none(), "{bind_hit:?}");
}

/// A skinned bar deformable with `joints` and inverse bind poses `bindposes` (no handles).
fn spawn_with_skin(app: &mut App, joints: Vec<Entity>, bindposes: Vec<Mat4>) -> Entity {
    let world = app.world_mut();
    let source = world.resource_mut::<Assets<Mesh>>().add(skinned_bar_mesh());
    let inverse_bindposes = world
        .resource_mut::<Assets<SkinnedMeshInverseBindposes>>()
        .add(SkinnedMeshInverseBindposes::from(bindposes));
    world
        .spawn((
            Mesh3d(source),
            SkinnedMesh {
                inverse_bindposes,
                joints,
            },
            Deformable::arap(default()),
        ))
        .id()
}

#[test]
fn a_skin_that_cannot_drive_its_mesh_fails_with_the_reason_and_leaves_the_mesh_as_it_was() {
    let good = [
        Mat4::from_translation(Vec3::Y),
        Mat4::from_translation(-Vec3::Y),
    ];
    let singular = [good[0], Mat4::ZERO];
    let not_finite = [good[0], Mat4::from_translation(Vec3::NAN)];
    // (what, the skin's joints out of [root, tip, a despawned entity], its inverse bind poses,
    // the error expected)
    type Case<'a> = (
        &'static str,
        fn([Entity; 3]) -> Vec<Entity>,
        &'a [Mat4],
        fn(&SkinningError) -> bool,
    );
    let cases: [Case; 5] = [
        (
            "a despawned joint",
            |[r, _, g]| vec![r, g],
            &good,
            |e| matches!(e, SkinningError::JointMissing { joint: 1, .. }),
        ),
        (
            "a singular inverse bind pose",
            |[r, t, _]| vec![r, t],
            &singular,
            |e| matches!(e, SkinningError::SingularBindpose { joint: 1 }),
        ),
        (
            "a non-finite inverse bind pose",
            |[r, t, _]| vec![r, t],
            &not_finite,
            |e| matches!(e, SkinningError::SingularBindpose { joint: 1 }),
        ),
        (
            "too few inverse bind poses",
            |[r, t, _]| vec![r, t],
            &good[..1],
            |e| {
                *e == SkinningError::BindposeCount {
                    joints: 2,
                    bindposes: 1,
                }
            },
        ),
        (
            "vertices naming a joint the skin lacks",
            |[r, _, _]| vec![r],
            &good,
            |e| {
                matches!(
                    e,
                    SkinningError::JointOutOfRange {
                        joint: 1,
                        joints: 1,
                        ..
                    }
                )
            },
        ),
    ];
    for (what, joints, bindposes, expected) in cases {
        let mut app = app();
        record::<DeformableFailed>(&mut app);
        let root = app.world_mut().spawn(Transform::default()).id();
        let tip = app.world_mut().spawn(Transform::default()).id();
        let gone = app.world_mut().spawn(Transform::default()).id();
        app.world_mut().despawn(gone);
        let entity = spawn_with_skin(&mut app, joints([root, tip, gone]), bindposes.to_vec());
        let source = app.world().get::<Mesh3d>(entity).unwrap().0.clone();
        let rest = mesh_positions(app.world().resource::<Assets<Mesh>>().get(&source).unwrap());
        until(&mut app, what, |w| {
            w.get::<DeformableState>(entity).unwrap().error().is_some()
        });
        frames(&mut app, 5);
        let state = app.world().get::<DeformableState>(entity).unwrap();
        match state.error() {
            Some(DeformableError::Skin(e)) if expected(e) => {}
            other => panic!("{what}: {other:?}"),
        }
        assert_eq!(seen::<DeformableFailed>(&app), 1, "{what}: reported once");
        // the entity shows the user's mesh, untouched
        assert_eq!(
            app.world().get::<Mesh3d>(entity).unwrap().0,
            source,
            "{what}"
        );
        assert_eq!(positions(&app, entity), rest, "{what}");
        // a mended skin is taken up
        app.world_mut()
            .get_mut::<SkinnedMesh>(entity)
            .unwrap()
            .joints = vec![root, tip];
        let mended = app
            .world_mut()
            .resource_mut::<Assets<SkinnedMeshInverseBindposes>>()
            .add(SkinnedMeshInverseBindposes::from(good.to_vec()));
        app.world_mut()
            .get_mut::<SkinnedMesh>(entity)
            .unwrap()
            .inverse_bindposes = mended;
        until(&mut app, "the mended skin", |w| {
            w.get::<DeformableState>(entity).unwrap().is_ready()
        });
    }
}

#[test]
fn a_joint_despawned_at_run_time_leaves_the_deformable_running() {
    let mut app = app();
    record::<DeformableFailed>(&mut app);
    let bar = spawn_skinned_bar(&mut app);
    settle(&mut app, 2);
    nudge(&mut app, bar.top, Vec3::Z * 0.25);
    settle(&mut app, 10);
    // the tip joint goes, and the handle under it with it
    app.world_mut().despawn(bar.tip);
    until_idle(&mut app);
    frames(&mut app, 30);
    assert!(app.world().get_entity(bar.top).is_err());
    let state = app.world().get::<DeformableState>(bar.entity).unwrap();
    assert!(state.is_ready() && state.error().is_none());
    assert_eq!(seen::<DeformableFailed>(&app), 0);
    // the handle left still drives the bar
    let before = positions(&app, bar.entity);
    assert!(before.iter().all(|p| p.is_finite()));
    nudge(&mut app, bar.bottom, Vec3::X * 0.1);
    settle(&mut app, 30);
    let after = positions(&app, bar.entity);
    let bottom = (0..before.len())
        .min_by(|&a, &b| before[a].y.total_cmp(&before[b].y))
        .unwrap();
    assert!((after[bottom] - before[bottom] - Vec3::X * 0.1).length() < 1e-2);
}

/// What finding and gluing to a joint reads.
type SkinLookup = (
    Query<'static, 'static, &'static SkinnedMesh>,
    Query<'static, 'static, &'static Name>,
    Res<'static, Assets<SkinnedMeshInverseBindposes>>,
);

/// The skinned bar's joints named, and the bar with no handle yet.
fn spawn_named_skinned_bar(app: &mut App) -> SkinnedBar {
    let bar = spawn_skinned_bar(app);
    for handle in [bar.bottom, bar.top] {
        app.world_mut().despawn(handle);
    }
    app.world_mut()
        .entity_mut(bar.root)
        .insert(Name::new("root"));
    app.world_mut().entity_mut(bar.tip).insert(Name::new("tip"));
    bar
}

/// A handle on the vertices weighted mostly to the joint named `name`, glued to it at
/// bind-space placement `bind`.
fn spawn_joint_handle(app: &mut App, bar: &SkinnedBar, name: &str, bind: Transform) -> Entity {
    let mut state: SystemState<SkinLookup> = SystemState::new(app.world_mut());
    let (skins, names, bindposes) = state.get(app.world()).unwrap();
    let skin = skins.get(bar.entity).unwrap();
    let joint = find_joint(skin, &names, name).unwrap();
    let local = glue_to_joint(skin, &bindposes, joint, bind).unwrap();
    app.world_mut()
        .spawn((
            DeformHandle::joint(joint),
            local,
            HandleOf(bar.entity),
            ChildOf(joint),
        ))
        .id()
}

#[test]
fn a_joint_region_holds_the_vertices_weighted_mostly_to_its_joint() {
    let mut app = app();
    record::<DeformableFailed>(&mut app);
    let bar = spawn_named_skinned_bar(&mut app);
    let bottom = spawn_joint_handle(&mut app, &bar, "root", Transform::IDENTITY);
    let top = spawn_joint_handle(&mut app, &bar, "tip", Transform::from_translation(Vec3::Y));
    settle(&mut app, 2);
    let rest = positions(&app, bar.entity);
    // the top joint's region moved 0.2 along x in bind space, with the skeleton at rest
    let mut state: SystemState<(
        Query<&SkinnedMesh>,
        Res<Assets<SkinnedMeshInverseBindposes>>,
    )> = SystemState::new(app.world_mut());
    let (skins, bindposes) = state.get(app.world()).unwrap();
    let moved = glue_to_joint(
        skins.get(bar.entity).unwrap(),
        &bindposes,
        bar.tip,
        Transform::from_translation(Vec3::Y + Vec3::X * 0.2),
    )
    .unwrap();
    *app.world_mut().get_mut::<Transform>(top).unwrap() = moved;
    settle(&mut app, 60);
    let shown = positions(&app, bar.entity);
    // the weights blend with height: the top joint has at least half of every vertex above
    // the middle, the bottom one of every vertex below it
    for (i, (r, p)) in rest.iter().zip(&shown).enumerate() {
        if r.y > 0.01 {
            assert!((*p - *r - Vec3::X * 0.2).length() < 1e-4, "top vertex {i}");
        } else if r.y < -0.01 {
            assert!(p.distance(*r) < 1e-4, "bottom vertex {i}");
        }
    }
    assert_eq!(seen::<DeformableFailed>(&app), 0);
    let state = app.world().get::<DeformableState>(bar.entity).unwrap();
    assert!(state.is_handle_in_use(bottom) && state.is_handle_in_use(top));
}

#[test]
fn a_region_that_selects_nothing_is_reported_once_with_its_reason_and_holds_nothing() {
    let mut app = app();
    record::<DeformableFailed>(&mut app);
    let bar = spawn_named_skinned_bar(&mut app);
    let held = spawn_joint_handle(&mut app, &bar, "root", Transform::IDENTITY);
    let stranger = app.world_mut().spawn(Transform::default()).id();
    let owner = HandleOf(bar.entity);
    let regions = [
        (
            HandleRegion::Joint {
                joint: stranger,
                min_weight: 0.5,
            },
            RegionError::NotAJoint { joint: stranger },
        ),
        (
            HandleRegion::Joint {
                joint: bar.tip,
                min_weight: 1.5,
            },
            RegionError::MinWeight { min_weight: 1.5 },
        ),
        (
            HandleRegion::Joint {
                joint: bar.tip,
                min_weight: f32::NAN,
            },
            RegionError::MinWeight {
                min_weight: f32::NAN,
            },
        ),
        (
            HandleRegion::Sphere {
                center: Vec3::X * 10.0,
                radius: 0.5,
            },
            RegionError::Empty,
        ),
        (
            HandleRegion::Attribute {
                name: "no such group".into(),
                threshold: 0.5,
            },
            RegionError::NoAttribute {
                name: "no such group".into(),
            },
        ),
    ];
    let mut expected = Vec::new();
    for (region, error) in regions {
        let handle = DeformHandle {
            region,
            constraint: HandleConstraint::Hard,
        };
        let e = app.world_mut().spawn((handle, owner)).id();
        expected.push((e, error));
    }
    settle(&mut app, 20);
    let failures = &app.world().resource::<Seen<DeformableFailed>>().0;
    assert_eq!(failures.len(), expected.len(), "{failures:?}");
    for (handle, error) in &expected {
        let reported = failures.iter().any(|f| {
            f.stage == DeformableStage::Handles
                && matches!(&f.error, DeformableError::Region { handle: h, error: e }
                    if h == handle && format!("{e:?}") == format!("{error:?}"))
        });
        assert!(reported, "{handle}: {error}");
    }
    // the handle that holds something is solved for; the mesh is at rest
    let state = app.world().get::<DeformableState>(bar.entity).unwrap();
    assert!(state.is_ready() && state.is_handle_in_use(held));
    let rest = mesh_positions(&skinned_bar_mesh());
    assert!(max_distance(&positions(&app, bar.entity), &rest) < 1e-5);
    // a joint asked for by a name the skin does not have, or glued to an entity that is no
    // joint, is an error naming it
    let mut state: SystemState<SkinLookup> = SystemState::new(app.world_mut());
    let (skins, names, bindposes) = state.get(app.world()).unwrap();
    let skin = skins.get(bar.entity).unwrap();
    assert_eq!(
        find_joint(skin, &names, "head"),
        Err(SkinningError::NoJointNamed {
            name: "head".into()
        })
    );
    assert_eq!(
        glue_to_joint(skin, &bindposes, stranger, Transform::IDENTITY),
        Err(SkinningError::NotAJoint { entity: stranger })
    );
}

/// The README's pitch on a skinned mesh, with no whole-body pin: the bottom held, a pull at the
/// middle. With the skin's hold (`ArapSettings::skin_hold_reach`, on by default) the far end stays
/// where its skin puts it; without it, ARAP swings the free end along with the pull.
#[test]
fn free_parts_stay_with_their_bones_under_a_pull() {
    let far_end_moves = |reach: f32| -> f32 {
        let mut app = app();
        let bar = spawn_skinned_bar(&mut app);
        app.world_mut().entity_mut(bar.top).despawn();
        if let DeformMethod::Arap(s) = &mut app
            .world_mut()
            .get_mut::<Deformable>(bar.entity)
            .unwrap()
            .method
        {
            s.skin_hold_reach = reach;
            s.iterations_per_frame = 30;
        }
        let pull = app
            .world_mut()
            .spawn((
                DeformHandle::sphere(Vec3::new(0.2, 0.0, 0.0), 0.15),
                Transform::from_xyz(0.2, 0.0, 0.0),
                HandleOf(bar.entity),
            ))
            .id();
        until_idle(&mut app);
        settle(&mut app, 3);
        let rest = positions(&app, bar.entity);
        nudge(&mut app, pull, Vec3::new(0.3, 0.0, 0.0));
        until_idle(&mut app);
        settle(&mut app, 60);
        let shape = positions(&app, bar.entity);
        // the pulled vertices follow the pull in either case
        for v in 0..rest.len() {
            if rest[v].distance(Vec3::new(0.2, 0.0, 0.0)) <= 0.15 {
                let off = shape[v].distance(rest[v] + Vec3::new(0.3, 0.0, 0.0));
                assert!(off < 1e-3, "reach {reach}: pulled vertex {v} {off} off");
            }
        }
        (0..rest.len())
            .filter(|&v| rest[v].y > 0.8)
            .map(|v| shape[v].distance(rest[v]))
            .fold(0.0, f32::max)
    };
    let height = 2.0;
    let held = far_end_moves(ArapSettings::default().skin_hold_reach);
    assert!(
        held < 0.01 * height,
        "with the skin's hold the far end moved {held}"
    );
    let free = far_end_moves(0.0);
    assert!(free > 0.1, "without it the far end moved only {free}");
    println!("the far end under a 0.3 pull: {held} with the skin's hold, {free} without");
}
