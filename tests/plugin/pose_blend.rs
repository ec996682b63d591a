use bevy::mesh::VertexAttributeValues;
use bevy::prelude::*;
use bevy_deform::deform_core::interpolation::{DihedralParams, ReducedFileError};
use bevy_deform::prelude::*;

use crate::common::*;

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
    // Poisson collapses a full turn too: its guard refuses it, and the dihedral blend stands in
    app.world_mut().get_mut::<PoseBlend>(e).unwrap().method = BlendMethod::Poisson;
    settle(&mut app, 30);
    let poisson_width = width(&positions(&app, e));
    assert!(
        (poisson_width / rest_width - 1.0).abs() < 0.05,
        "Poisson: {poisson_width} against {rest_width} at rest"
    );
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
fn refused_pose_weights_fail_once_and_the_last_blend_stays() {
    // NaN weights re-blended and warned every frame, with no event
    let mut app = app();
    #[derive(Resource, Default)]
    struct Failed(usize);
    app.init_resource::<Failed>();
    app.add_observer(|_: On<PoseBlendFailed>, mut f: ResMut<Failed>| f.0 += 1);
    let e = spawn_twist_blend(&mut app, 1.0, |set| PoseBlend::new(set, vec![0.0, 0.5]));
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

#[test]
fn overlapping_twist_correctives_combine_without_collapse() {
    // two correctives on the same region, a quarter turn each way (say pronation and
    // supination), both half on: the linear blend (what morph targets do) collapses the top of
    // the bar onto its axis; the nonlinear blends keep it its size
    let mut app = app();
    let mesh = bar_mesh();
    let (rest, plus) = bar_poses(&mesh, std::f32::consts::FRAC_PI_2);
    let (_, minus) = bar_poses(&mesh, -std::f32::consts::FRAC_PI_2);
    let set = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest.clone(), plus, minus],
        });
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let e = app
        .world_mut()
        .spawn((Mesh3d(mesh), PoseBlend::new(set, vec![0.0, 0.5, 0.5])))
        .id();
    let ring: Vec<usize> = (0..rest.len())
        .filter(|&i| (rest[i].y - 1.0).abs() < 1e-3 && rest[i].xz().length() > 0.15)
        .collect();
    assert!(!ring.is_empty());
    let width = |p: &[Vec3]| {
        let c = ring.iter().map(|&i| p[i]).sum::<Vec3>() / ring.len() as f32;
        ring.iter().map(|&i| p[i].distance(c)).sum::<f32>() / ring.len() as f32
    };
    let at_rest = width(&rest);
    for method in [
        BlendMethod::Poisson,
        BlendMethod::Dihedral,
        BlendMethod::Linear,
    ] {
        app.world_mut().get_mut::<PoseBlend>(e).unwrap().method = method;
        settle(&mut app, 30);
        let w = width(&positions(&app, e)) / at_rest;
        if method == BlendMethod::Linear {
            assert!(w < 0.05, "linear: the top keeps {w} of its width");
        } else {
            assert!(w > 0.95, "{method:?}: the top keeps {w} of its width");
        }
    }
}

#[test]
fn a_dihedral_blend_out_of_time_goes_on_in_the_next_frames() {
    // a full-turn twist, jumped to from rest: far more than one iteration's work
    let spawn = |app: &mut App, budget: Option<f32>| {
        spawn_twist_blend(app, std::f32::consts::TAU, |set| PoseBlend {
            time_budget_ms: budget,
            ..PoseBlend::new(set, vec![1.0, 0.0]).with_method(BlendMethod::Dihedral)
        })
    };
    let mut app = app();
    let (budgeted, free) = (spawn(&mut app, Some(0.0)), spawn(&mut app, None));
    settle(&mut app, 5);
    for e in [budgeted, free] {
        app.world_mut().get_mut::<PoseBlend>(e).unwrap().weights = vec![0.0, 1.0];
    }
    let mut frames = 0;
    let mut shown = positions(&app, budgeted);
    let mut held = 0;
    loop {
        app.update();
        frames += 1;
        let report = |e| {
            app.world()
                .get::<PoseBlendState>(e)
                .unwrap()
                .dihedral_report()
                .unwrap()
        };
        let (b, f) = (report(budgeted), report(free));
        if b.converged && f.converged {
            break;
        }
        if !b.converged {
            assert_eq!(b.iterations, 1, "one iteration a frame with no time");
        }
        // a frame stopped short past its bound is held: the mesh keeps what it showed
        let now = positions(&app, budgeted);
        if !b.converged && b.residual > DihedralParams::default().shown_residual {
            assert_eq!(now, shown, "frame {frames}: held, not shown");
            held += 1;
        }
        shown = now;
        assert!(frames < 2000, "the budgeted blend never converged");
    }
    assert!(frames > 3, "the jump took {frames} frames");
    assert!(held > 0, "no frame was held");
    let d = max_distance(&positions(&app, budgeted), &positions(&app, free));
    assert!(
        d < 1e-4,
        "the budgeted blend ends where the free one does: {d}"
    );
}

/// The reduced model: the dihedral blend stands in while it builds, then every change of weights
/// is one blend with nothing left for later frames, within a small distance of the converged
/// dihedral blend.
#[test]
fn a_reduced_blend_follows_the_converged_dihedral_blend_from_its_first_frame() {
    let mut app = app();
    let spawn = |app: &mut App, method| {
        spawn_twist_blend(app, std::f32::consts::TAU, |set| {
            PoseBlend::new(set, vec![0.5, 0.5]).with_method(method)
        })
    };
    let (reduced, dihedral) = (
        spawn(&mut app, BlendMethod::Reduced),
        spawn(&mut app, BlendMethod::Dihedral),
    );
    fn state(app: &App, e: Entity) -> &PoseBlendState {
        app.world().get::<PoseBlendState>(e).unwrap()
    }
    until(&mut app, "the reduced model", |w| {
        w.get::<PoseBlendState>(reduced)
            .unwrap()
            .reduced_report()
            .is_some()
    });
    // a full turn's weights animated as a game does, and a jump: each one blend
    for w in [0.3, 0.33, 0.36, 0.9, 0.1] {
        for e in [reduced, dihedral] {
            app.world_mut().get_mut::<PoseBlend>(e).unwrap().weights = vec![1.0 - w, w];
        }
        // the dihedral blend may need more than one frame (its 40 iterations a frame)
        for _ in 0..20 {
            app.update();
        }
        let report = state(&app, reduced).reduced_report().unwrap();
        assert_eq!(report.iterations, 0);
        let d = max_distance(&positions(&app, reduced), &positions(&app, dihedral));
        // measured in the core at most 1.3e-3 of the diagonal; this bar's diagonal is about 2.1
        assert!(d < 1e-2, "at {w}: {d} from the dihedral blend");
    }
}

/// A saved reduced model: the one a blend built, saved and given to a new blend of the same
/// poses, is taken up without a build and blends the same; one of other poses, or truncated, is
/// refused once with its reason and the model is built instead.
#[test]
fn a_saved_reduced_model_is_taken_up_and_one_that_does_not_fit_is_refused_and_built() {
    let mut app = app();
    record::<PoseBlendFailed>(&mut app);
    let half_turn = std::f32::consts::PI;
    let built = spawn_twist_blend(&mut app, half_turn, |set| {
        PoseBlend::new(set, vec![0.4, 0.6]).with_method(BlendMethod::Reduced)
    });
    fn model_of(app: &mut App, e: Entity) -> &PoseBlendState {
        until(app, "the reduced model", |w| {
            w.get::<PoseBlendState>(e)
                .unwrap()
                .reduced_report()
                .is_some()
        });
        app.world().get::<PoseBlendState>(e).unwrap()
    }
    let state = model_of(&mut app, built);
    assert!(!state.is_reduced_model_loaded());
    let bytes = state.reduced_model_bytes().expect("a model");
    let add = |app: &mut App, bytes: &[u8]| {
        app.world_mut()
            .resource_mut::<Assets<ReducedModel>>()
            .add(ReducedModel::new(bytes.to_vec()))
    };
    let saved = add(&mut app, &bytes);
    let truncated = add(&mut app, &bytes[..bytes.len() / 2]);
    let other_poses = add(&mut app, &bytes);
    let loaded = spawn_twist_blend(&mut app, half_turn, |set| {
        PoseBlend::new(set, vec![0.4, 0.6]).with_reduced_model(saved)
    });
    let cut = spawn_twist_blend(&mut app, half_turn, |set| {
        PoseBlend::new(set, vec![0.4, 0.6]).with_reduced_model(truncated)
    });
    // a quarter turn's poses are not the ones the model was made of
    let other = spawn_twist_blend(&mut app, half_turn / 2.0, |set| {
        PoseBlend::new(set, vec![0.4, 0.6]).with_reduced_model(other_poses)
    });
    assert!(model_of(&mut app, loaded).is_reduced_model_loaded());
    for e in [cut, other] {
        assert!(!model_of(&mut app, e).is_reduced_model_loaded());
    }
    frames(&mut app, 5);
    assert!(max_distance(&positions(&app, loaded), &positions(&app, built)) < 1e-5);
    let failures = &app.world().resource::<Seen<PoseBlendFailed>>().0;
    assert_eq!(failures.len(), 2, "{failures:?}");
    let refused = |e: Entity, expected: fn(&ReducedFileError) -> bool| {
        failures.iter().any(|f| {
            f.entity == e
                && f.stage == PoseBlendStage::ReducedModel
                && matches!(&f.error, PoseBlendError::SavedModel(reason) if expected(reason))
        })
    };
    assert!(refused(cut, |r| matches!(
        r,
        ReducedFileError::Truncated(_)
    )));
    assert!(refused(other, |r| matches!(
        r,
        ReducedFileError::OtherPoses { .. }
    )));
}

fn mesh_normals(mesh: &Mesh) -> Vec<Vec3> {
    match mesh.attribute(Mesh::ATTRIBUTE_NORMAL).unwrap() {
        VertexAttributeValues::Float32x3(n) => n.iter().map(|v| Vec3::from_array(*v)).collect(),
        _ => unreachable!(),
    }
}

/// The normals a linear blend of `mesh` and `mesh` moved by `delta` (`PoseSet::from_deltas`),
/// at `weight`, writes into the entity's copy.
fn blended_normals(app: &mut App, mesh: Mesh, delta: Vec<Vec3>, weight: f32) -> Vec<Vec3> {
    let set = PoseSet::from_deltas(&mesh_positions(&mesh), &[delta]).unwrap();
    assert_eq!(set.poses.len(), 2);
    let set = app.world_mut().resource_mut::<Assets<PoseSet>>().add(set);
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let e = app
        .world_mut()
        .spawn((
            Mesh3d(mesh),
            PoseBlend::new(set, vec![0.0, weight]).with_method(BlendMethod::Linear),
        ))
        .id();
    until_idle(app);
    settle(app, 3);
    let meshes = app.world().resource::<Assets<Mesh>>();
    mesh_normals(
        meshes
            .get(&app.world().get::<Mesh3d>(e).unwrap().0)
            .unwrap(),
    )
}

/// A pose set from a sculpted delta (`PoseSet::from_deltas`) blended on a mesh with normals of
/// its own (the bar's flat caps and round side, a hard edge between them): where the blend
/// leaves the surface as it was the normals are the authored ones, and where it turns the
/// surface they turn with it, the caps' edges staying hard.
#[test]
fn a_blend_keeps_the_meshs_own_normals_and_turns_them_with_the_surface() {
    let mut app = app();
    let mesh = bar_mesh();
    let rest = mesh_positions(&mesh);
    let authored = mesh_normals(&mesh);
    // the upper part twisted about the bar's axis, more with height
    let delta: Vec<Vec3> = rest
        .iter()
        .map(|p| {
            let turn = (p.y - 0.2).max(0.0) * 0.8;
            Quat::from_rotation_y(turn) * *p - *p
        })
        .collect();
    let shown = blended_normals(&mut app, mesh, delta, 1.0);
    for (v, p) in rest.iter().enumerate() {
        if p.y < 0.1 {
            // untouched by the pose: as authored
            assert!(
                shown[v].distance(authored[v]) < 1e-5,
                "vertex {v}: {} against {}",
                shown[v],
                authored[v]
            );
        } else if authored[v].y.abs() > 0.99 {
            // the top cap turns about its own normal: it stays flat, its edge hard
            assert!(shown[v].y > 0.999, "cap vertex {v}: {}", shown[v]);
        } else {
            // the side turns about the axis: its normals stay square to it
            assert!(shown[v].y.abs() < 0.1, "side vertex {v}: {}", shown[v]);
        }
    }
    // deltas of another length, or not finite, are named
    assert!(matches!(
        PoseSet::from_deltas(&rest, &[vec![Vec3::ZERO; 3]]),
        Err(PoseBlendError::PoseLength { pose: 1, .. })
    ));
    let mut bad = vec![Vec3::ZERO; rest.len()];
    bad[5] = Vec3::NAN;
    assert!(PoseSet::from_deltas(&rest, &[bad]).is_err());
}

/// A mesh with one normal that is not one: the others stay as authored, and that vertex takes
/// the blend's normal.
#[test]
fn one_bad_authored_normal_leaves_the_others_as_authored() {
    let mut app = app();
    let mut mesh = bar_mesh();
    let rest = mesh_positions(&mesh);
    let mut authored = mesh_normals(&mesh);
    authored[5] = Vec3::NAN;
    mesh.insert_attribute(Mesh::ATTRIBUTE_NORMAL, authored.clone());
    let shown = blended_normals(&mut app, mesh, vec![Vec3::ZERO; rest.len()], 0.5);
    for (v, (s, a)) in shown.iter().zip(&authored).enumerate() {
        if v == 5 {
            assert!(s.is_finite() && (s.length() - 1.0).abs() < 1e-3, "{s}");
        } else {
            assert!(s.distance(*a) < 1e-5, "vertex {v}: {s} against {a}");
        }
    }
}
