//! Properties of the ARAP solver that users rely on, each on the bundled meshes and, behind
//! `DEFORM_RESEARCH_DATA` (see `common`), on the deformation-survey meshes.

mod common;

use std::sync::Arc;

use common::*;
use deform_core::TriMesh;
use deform_core::arap::{
    Acceleration, ArapEnergy, ArapError, ArapOperators, ArapOptions, ArapParams, ArapSolver,
    Constraint, Handle, InitialGuess, StopReason,
};
use deform_core::glam::{Affine3A, Quat, Vec3};
use deform_core::io;
use deform_core::linalg::Parallelism;
use deform_core::weld::WeldedMesh;

const ENERGIES: [ArapEnergy; 3] = [
    ArapEnergy::Spokes,
    ArapEnergy::SpokesAndRims,
    ArapEnergy::SmoothRotations { alpha: 0.01 },
];

fn ops(mesh: &TriMesh, energy: ArapEnergy) -> Arc<ArapOperators> {
    Arc::new(
        ArapOperators::new(
            mesh,
            ArapOptions {
                energy,
                ..Default::default()
            },
        )
        .unwrap(),
    )
}

/// Vertices in the lowest and highest `fraction` along the longest bounding-box axis.
fn ends(mesh: &TriMesh, fraction: f32) -> (Vec<u32>, Vec<u32>) {
    let (lo, hi) = mesh.bounding_box();
    let ext = hi - lo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let (mut low, mut high) = (Vec::new(), Vec::new());
    for (i, p) in mesh.positions().iter().enumerate() {
        let s = (p[axis] - lo[axis]) / ext[axis];
        if s <= fraction {
            low.push(i as u32);
        } else if s >= 1.0 - fraction {
            high.push(i as u32);
        }
    }
    (low, high)
}

/// The problem `name` as a spokes solver with one hard handle at its targets.
fn problem_solver(
    data: Data,
    name: &str,
) -> (TriMesh, ArapSolver, deform_core::arap::HandleTargets) {
    let (mesh, idx, targets) = problem(data, name);
    let solver = ArapSolver::new(
        ops(&mesh, ArapEnergy::Spokes),
        &[Handle::hard(idx)],
        Parallelism::Sequential,
    )
    .unwrap();
    let mut t = solver.targets();
    t.set_positions(0, &targets).unwrap();
    (mesh, solver, t)
}

fn handles_at_rest_give_the_rest_mesh(data: Data) {
    let meshes = match data {
        Data::Bundled => vec![
            io::read_mesh(fixtures().join("bar5000_jit.obj")).unwrap(),
            io::read_mesh(assets().join("meshes/spot.obj")).unwrap(),
        ],
        Data::Research => [
            "meshes/armadillo_remeshed.obj",
            "meshes/bunny.off",
            "meshes/bob_small.ply",
        ]
        .map(research_mesh)
        .into(),
    };
    for (path, mesh) in meshes.into_iter().enumerate() {
        let (low, high) = ends(&mesh, 0.1);
        for energy in ENERGIES {
            let solver = ArapSolver::new(
                ops(&mesh, energy),
                &[Handle::hard(low.clone()), Handle::soft(high.clone(), 10.0)],
                Parallelism::Sequential,
            )
            .unwrap();
            let params = ArapParams {
                max_iterations: 5,
                tolerance: 0.0,
                ..Default::default()
            };
            let mut ws = solver.workspace(&params);
            let mut x = mesh.positions().to_vec();
            let report = solver
                .solve(&solver.targets(), &mut x, &mut ws, &params)
                .unwrap();
            assert!(
                report.energy.abs() < 1e-9,
                "{path} {energy:?}: energy {}",
                report.energy
            );
            let d = max_relative_distance(&x, mesh.positions(), mesh.positions());
            assert!(d < 1e-6, "{path} {energy:?}: moved by {d}");
        }
    }
}

fn a_rigid_motion_of_all_handles_moves_the_mesh_rigidly(data: Data) {
    let motion = Affine3A::from_rotation_translation(
        Quat::from_euler(deform_core::glam::EulerRot::XYZ, 0.4, -0.7, 1.1),
        Vec3::new(0.3, -2.0, 1.0),
    );
    for name in ["cactus", "bar"] {
        let (mesh, idx, _) = problem(data, name);
        for energy in [ArapEnergy::Spokes, ArapEnergy::SpokesAndRims] {
            let solver = ArapSolver::new(
                ops(&mesh, energy),
                &[Handle::hard(idx.clone())],
                Parallelism::Sequential,
            )
            .unwrap();
            let mut t = solver.targets();
            t.set_all_transforms(&motion);
            let params = ArapParams {
                max_iterations: 300,
                tolerance: 0.0,
                acceleration: Some(Acceleration::DEFAULT),
                ..Default::default()
            };
            let (x, _, ws) = solve_from(&solver, &t, &params, mesh.positions());
            let expected: Vec<Vec3> = mesh
                .positions()
                .iter()
                .map(|p| motion.transform_point3(*p))
                .collect();
            let d = max_relative_distance(&x, &expected, mesh.positions());
            assert!(d < 1e-4, "{name} {energy:?}: {d}");
            // and the fitted rotations are the motion's rotation
            let r = ws.rotation(0);
            assert!(
                r.angle_between(Quat::from_mat3a(&motion.matrix3)) < 1e-3,
                "{name}: rotation {r:?}"
            );
        }
    }
}

fn energy_never_increases(data: Data) {
    let cases = [problem(data, "bar"), problem(data, "cactus")];
    for (mesh, idx, targets) in &cases {
        for energy in [ArapEnergy::Spokes, ArapEnergy::SpokesAndRims] {
            for acceleration in [
                None,
                Some(Acceleration::Anderson { history: 5 }),
                Some(Acceleration::Lbfgs { history: 8 }),
            ] {
                let solver = ArapSolver::new(
                    ops(mesh, energy),
                    &[Handle::hard(idx.clone())],
                    Parallelism::Rayon(0),
                )
                .unwrap();
                let mut t = solver.targets();
                t.set_positions(0, targets).unwrap();
                let params = ArapParams {
                    max_iterations: 40,
                    tolerance: 0.0,
                    acceleration,
                    parallelism: Parallelism::Rayon(0),
                    ..Default::default()
                };
                let (_, report, ws) = solve_from(&solver, &t, &params, mesh.positions());
                let e = ws.energies();
                assert_eq!(e.len(), report.iterations + 1);
                for w in e.windows(2) {
                    assert!(
                        w[1] <= w[0] * (1.0 + 1e-12) + 1e-12,
                        "{energy:?} {acceleration:?}: {} -> {}",
                        w[0],
                        w[1]
                    );
                }
                assert!(e[e.len() - 1] < 0.5 * e[0]);
            }
        }
    }
}

fn acceleration_reaches_ten_plain_iterations_in_at_most_five(data: Data) {
    // (on Spot the plain iterations converge so fast that acceleration has little to gain)
    let names: &[&str] = match data {
        Data::Bundled => &["bar"],
        Data::Research => &["bar", "cactus"],
    };
    for (name, (mesh, idx, targets)) in names.iter().map(|&n| (n, problem(data, n))) {
        let solver = ArapSolver::new(
            ops(&mesh, ArapEnergy::Spokes),
            &[Handle::hard(idx)],
            Parallelism::Sequential,
        )
        .unwrap();
        let mut t = solver.targets();
        t.set_positions(0, &targets).unwrap();
        let run = |acceleration, initial_guess| {
            let params = ArapParams {
                max_iterations: 10,
                tolerance: 0.0,
                acceleration,
                initial_guess,
                ..Default::default()
            };
            let (_, _, ws) = solve_from(&solver, &t, &params, mesh.positions());
            ws.energies().to_vec()
        };
        let plain = run(None, InitialGuess::Positions);
        let goal = plain[10];
        for (acceleration, init, most) in [
            (
                Some(Acceleration::DEFAULT),
                InitialGuess::PropagatedRotations,
                5,
            ),
            (Some(Acceleration::DEFAULT), InitialGuess::Positions, 7),
            (
                Some(Acceleration::Anderson { history: 5 }),
                InitialGuess::Positions,
                8,
            ),
        ] {
            let fast = run(acceleration, init);
            let reached = fast.iter().position(|&e| e <= goal).unwrap_or(usize::MAX);
            eprintln!(
                "{name} {acceleration:?} {init:?}: reached plain@10 = {goal:.4} at iteration {reached}"
            );
            assert!(
                reached <= most,
                "{name} {acceleration:?} {init:?}: energies {fast:?}, goal {goal}"
            );
        }
    }
}

#[test]
fn welded_seams_stay_closed() {
    // the Fox is split along its UV seams: 1728 glTF vertices, fewer distinct positions
    let data = io::read_mesh_data(assets().join("models/Fox.glb")).unwrap();
    let welded = WeldedMesh::with_default_tolerance(&data.positions, &data.triangles).unwrap();
    assert!(
        welded.mesh().vertex_count() < data.positions.len(),
        "the Fox should have seams"
    );
    let (low, high) = ends(welded.mesh(), 0.15);
    let solver = ArapSolver::new(
        ops(welded.mesh(), ArapEnergy::Spokes),
        &[Handle::hard(low), Handle::hard(high)],
        Parallelism::Sequential,
    )
    .unwrap();
    let mut t = solver.targets();
    let lift = welded.mesh().bounding_box_diagonal() * 0.2;
    t.set_transform(1, &Affine3A::from_translation(Vec3::new(0.0, lift, 0.0)))
        .unwrap();
    let params = ArapParams::default();
    let (x, _, _) = solve_from(&solver, &t, &params, welded.mesh().positions());
    let mut out = data.positions.clone();
    welded.scatter(&x, &mut out);
    let mut moved = 0;
    for (i, j) in
        (0..data.positions.len()).flat_map(|i| (i + 1..data.positions.len()).map(move |j| (i, j)))
    {
        if data.positions[i] == data.positions[j] {
            assert_eq!(out[i], out[j], "seam copies {i} and {j} tore apart");
        }
    }
    for (a, b) in out.iter().zip(&data.positions) {
        if a.distance(*b) > 1e-3 * lift {
            moved += 1;
        }
    }
    assert!(moved > data.positions.len() / 4);
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn every_awkward_mesh_is_solved_or_rejected_with_a_typed_error() {
    let dir = research_data().join("meshes/awkward");
    let mut entries: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    assert!(entries.len() >= 10);
    for path in entries {
        let data = match io::read_mesh_data(&path) {
            Ok(d) => d,
            Err(e) => {
                eprintln!("{}: rejected: {e}", path.display());
                continue;
            }
        };
        let welded = match WeldedMesh::with_default_tolerance(&data.positions, &data.triangles) {
            Ok(w) => w,
            Err(e) => {
                eprintln!("{}: rejected: {e}", path.display());
                continue;
            }
        };
        let mesh = welded.mesh();
        let (low, high) = ends(mesh, 0.2);
        for energy in ENERGIES {
            let ops = ops(mesh, energy);
            let solver = ArapSolver::new(
                ops,
                &[Handle::hard(low.clone()), Handle::hard(high.clone())],
                Parallelism::Sequential,
            )
            .unwrap();
            let mut t = solver.targets();
            t.set_rigid(
                1,
                Quat::from_rotation_z(0.5),
                mesh.positions()[high[0] as usize],
                Vec3::splat(0.1 * mesh.bounding_box_diagonal()),
            )
            .unwrap();
            let params = ArapParams {
                max_iterations: 8,
                tolerance: 0.0,
                acceleration: Some(Acceleration::DEFAULT),
                ..Default::default()
            };
            let (x, report, _) = solve_from(&solver, &t, &params, mesh.positions());
            assert!(report.energy.is_finite(), "{}", path.display());
            assert!(
                x.iter().all(|p| p.is_finite()),
                "{} {energy:?}: non-finite output",
                path.display()
            );
        }
        eprintln!(
            "{}: solved ({} vertices, {} components)",
            path.display(),
            mesh.vertex_count(),
            mesh.diagnose().component_count
        );
    }
}

/// A handle set that holds every vertex leaves nothing to solve: the mesh goes exactly where the
/// handles put it, with every acceleration.
#[test]
fn a_handle_holding_every_vertex_places_the_mesh_exactly() {
    let mesh = deform_core::shapes::box_bar(3, 3);
    let all: Vec<u32> = (0..mesh.vertex_count() as u32).collect();
    let solver = ArapSolver::new(
        ops(&mesh, ArapEnergy::SpokesAndRims),
        &[Handle::hard(all)],
        Parallelism::Sequential,
    )
    .unwrap();
    assert_eq!(solver.factor_nnz(), 0);
    let motion = Affine3A::from_rotation_translation(Quat::from_rotation_z(0.7), Vec3::X);
    for acceleration in [None, Some(Acceleration::DEFAULT)] {
        let params = ArapParams {
            acceleration,
            ..Default::default()
        };
        let mut t = solver.targets();
        t.set_transform(0, &motion).unwrap();
        let mut ws = solver.workspace(&params);
        let mut x = mesh.positions().to_vec();
        solver.solve(&t, &mut x, &mut ws, &params).unwrap();
        for (p, q) in x.iter().zip(mesh.positions()) {
            assert!((*p - motion.transform_point3(*q)).length() < 1e-5);
        }
    }
}

#[test]
fn components_without_handles_keep_their_rest_shape() {
    let mesh = io::read_mesh(assets().join("meshes/platonic_shelf.obj")).unwrap();
    let (labels, count) = mesh.connected_components();
    assert_eq!(count, 5);
    let first: Vec<u32> = (0..mesh.vertex_count() as u32)
        .filter(|&v| labels[v as usize] == 0)
        .collect();
    let solver = ArapSolver::new(
        ops(&mesh, ArapEnergy::Spokes),
        &[Handle::hard(first[..2].to_vec())],
        Parallelism::Sequential,
    )
    .unwrap();
    assert_eq!(
        solver.pinned_vertex_count(),
        mesh.vertex_count() - first.len()
    );
    let mut t = solver.targets();
    t.set_transform(0, &Affine3A::from_translation(Vec3::X))
        .unwrap();
    let params = ArapParams::default();
    let mut ws = solver.workspace(&params);
    let mut x: Vec<Vec3> = mesh.positions().iter().map(|p| *p + Vec3::Y).collect(); // a bad warm start
    solver.solve(&t, &mut x, &mut ws, &params).unwrap();
    for v in 0..mesh.vertex_count() {
        if labels[v] != 0 {
            assert_eq!(
                x[v],
                mesh.positions()[v],
                "vertex {v} of a free component moved"
            );
        }
    }
}

fn a_rotated_handle_rotates_its_region(data: Data) {
    let (mesh, _, _) = problem(data, "bar");
    let (low, high) = ends(&mesh, 0.1);
    let solver = ArapSolver::new(
        ops(&mesh, ArapEnergy::Spokes),
        &[Handle::hard(low), Handle::hard(high.clone())],
        Parallelism::Sequential,
    )
    .unwrap();
    let mut t = solver.targets();
    let pivot = high
        .iter()
        .map(|&v| mesh.positions()[v as usize])
        .sum::<Vec3>()
        / high.len() as f32;
    let q = Quat::from_rotation_z(1.0);
    t.set_rigid(1, q, pivot, Vec3::ZERO).unwrap();
    let params = ArapParams {
        max_iterations: 30,
        ..Default::default()
    };
    let (x, _, ws) = solve_from(&solver, &t, &params, mesh.positions());
    let mut angles = Vec::new();
    for &v in &high {
        let expected = pivot + q * (mesh.positions()[v as usize] - pivot);
        assert!(x[v as usize].distance(expected) < 1e-5);
        angles.push(ws.rotation(v as usize).angle_between(q));
    }
    angles.sort_by(f32::total_cmp);
    // the handle's own cells are rotated with it (its border cells also see the free region)
    assert!(
        angles[angles.len() / 2] < 0.02,
        "median angle {}",
        angles[angles.len() / 2]
    );
}

fn stiff_soft_handles_approach_hard_ones(data: Data) {
    let (mesh, idx, targets) = problem(data, "cactus");
    let solve = |handle: Handle| {
        let solver = ArapSolver::new(
            ops(&mesh, ArapEnergy::Spokes),
            &[handle],
            Parallelism::Sequential,
        )
        .unwrap();
        let mut t = solver.targets();
        t.set_positions(0, &targets).unwrap();
        let params = ArapParams {
            max_iterations: 10,
            tolerance: 0.0,
            ..Default::default()
        };
        let (x, _, _) = solve_from(&solver, &t, &params, mesh.positions());
        x
    };
    let hard = solve(Handle::hard(idx.clone()));
    let weak = solve(Handle::soft(idx.clone(), 1.0));
    let stiff = solve(Handle::soft(idx.clone(), 1e5));
    let d_stiff = max_relative_distance(&stiff, &hard, mesh.positions());
    let d_weak = max_relative_distance(&weak, &hard, mesh.positions());
    assert!(d_stiff < 1e-3, "{d_stiff}");
    assert!(d_weak > 10.0 * d_stiff, "{d_weak} vs {d_stiff}");
}

fn tolerance_stops_early_and_warm_start_converges_faster(data: Data) {
    let (mesh, solver, t) = problem_solver(data, "cactus");
    let params = ArapParams {
        max_iterations: 200,
        tolerance: 1e-2,
        ..Default::default()
    };
    let (mut x, first, mut ws) = solve_from(&solver, &t, &params, mesh.positions());
    assert_eq!(first.stop, StopReason::Converged);
    assert!(first.iterations < 200);
    // next frame, same targets: warm-started from the previous result
    let second = solver.solve(&t, &mut x, &mut ws, &params).unwrap();
    assert!(second.iterations < first.iterations);
    // (positions round-trip through f32 between frames)
    assert!(second.initial_energy <= first.energy * (1.0 + 1e-5));
}

fn a_time_budget_stops_after_at_least_one_iteration(data: Data) {
    let (mesh, solver, t) = problem_solver(data, "cactus");
    let params = ArapParams {
        max_iterations: 1000,
        tolerance: 0.0,
        time_budget: Some(std::time::Duration::ZERO),
        ..Default::default()
    };
    let (_, report, ws) = solve_from(&solver, &t, &params, mesh.positions());
    assert_eq!(report.stop, StopReason::TimeBudget);
    assert_eq!(report.iterations, 1);
    assert!(ws.energies()[1] < ws.energies()[0]);
}

fn bad_input_is_a_typed_error_and_changes_nothing(data: Data) {
    let (mesh, idx, _) = problem(data, "cactus");
    let n = mesh.vertex_count();
    let o = ops(&mesh, ArapEnergy::Spokes);
    let err = |h: &[Handle]| ArapSolver::new(o.clone(), h, Parallelism::Sequential).unwrap_err();
    assert!(matches!(
        err(&[Handle::hard(vec![n as u32])]),
        ArapError::HandleVertexOutOfRange { handle: 0, .. }
    ));
    assert!(matches!(
        err(&[Handle::hard(vec![1, 2]), Handle::hard(vec![2])]),
        ArapError::OverlappingHandles {
            vertex: 2,
            first: 0,
            second: 1
        }
    ));
    assert!(matches!(
        err(&[Handle::soft(vec![1], f64::NAN)]),
        ArapError::InvalidSoftWeight { .. }
    ));
    assert!(matches!(
        err(&[Handle::soft(vec![1], 0.0)]),
        ArapError::InvalidSoftWeight { .. }
    ));
    assert!(matches!(
        err(&[Handle::hard(Vec::new())]),
        ArapError::EmptyHandle { handle: 0 }
    ));
    assert!(matches!(
        ArapOperators::new(
            &mesh,
            ArapOptions {
                energy: ArapEnergy::SmoothRotations { alpha: -1.0 },
                ..Default::default()
            }
        ),
        Err(ArapError::InvalidAlpha(_))
    ));

    let solver = ArapSolver::new(
        o.clone(),
        &[Handle::hard(idx.clone())],
        Parallelism::Sequential,
    )
    .unwrap();
    let params = ArapParams::default();
    let mut ws = solver.workspace(&params);
    let mut t = solver.targets();
    let mut bad = t.get(0).unwrap().to_vec();
    bad[3].y = f32::NAN;
    t.set_positions(0, &bad).unwrap();
    let mut x = mesh.positions().to_vec();
    let before = x.clone();
    let e = solver.solve(&t, &mut x, &mut ws, &params).unwrap_err();
    assert!(
        matches!(e, ArapError::NonFiniteTarget { handle: 0, vertex, .. } if vertex == idx[3]),
        "{e}"
    );
    assert_eq!(x, before);
    let e = solver
        .solve(&solver.targets(), &mut x[..10].to_vec(), &mut ws, &params)
        .unwrap_err();
    assert!(matches!(e, ArapError::LengthMismatch { .. }));
    let other = ArapSolver::new(o, &[Handle::hard(idx)], Parallelism::Sequential).unwrap();
    let e = other
        .solve(&solver.targets(), &mut x, &mut ws, &params)
        .unwrap_err();
    assert!(matches!(e, ArapError::ForeignBuffer(_)));
    assert!(t.set_positions(0, &bad[..2]).is_err());
    assert!(t.set_positions(5, &bad).is_err());
}

/// Frame after frame, with the last result passed back and a handle turning, a solve refits only
/// the rotations the moved handle reaches: its start energy is still the energy of its start with
/// the best rotations, and its frames stay with those of solves that refit every rotation.
#[test]
fn frame_after_frame_solves_refit_only_what_moved_and_agree_with_full_refits() {
    let mesh = deform_core::shapes::box_bar_with_vertices(3000);
    let (low, high) = ends(&mesh, 0.05);
    let pivot = high
        .iter()
        .map(|&v| mesh.positions()[v as usize])
        .sum::<Vec3>()
        / high.len() as f32;
    for energy in ENERGIES {
        let ops = ops(&mesh, energy);
        let solver = ArapSolver::new(
            ops.clone(),
            &[Handle::hard(low.clone()), Handle::hard(high.clone())],
            Parallelism::Sequential,
        )
        .unwrap();
        for acceleration in [None, Some(Acceleration::Anderson { history: 4 })] {
            let params = ArapParams {
                max_iterations: 4,
                tolerance: 0.0,
                acceleration,
                ..Default::default()
            };
            let mut t = solver.targets();
            let (mut ws, mut full) = (solver.workspace(&params), solver.workspace(&params));
            let (mut x, mut y) = (mesh.positions().to_vec(), mesh.positions().to_vec());
            for frame in 1..=12 {
                let turn = Quat::from_rotation_z(0.08 * frame as f32);
                t.set_transform(
                    1,
                    &(Affine3A::from_translation(pivot)
                        * Affine3A::from_quat(turn)
                        * Affine3A::from_translation(-pivot)),
                )
                .unwrap();
                // the start: the last result with the turned handle at its targets
                let mut start = x.clone();
                for (&v, p) in solver.handles()[1].vertices.iter().zip(t.get(1).unwrap()) {
                    start[v as usize] = *p;
                }
                let report = solver.solve(&t, &mut x, &mut ws, &params).unwrap();
                full.forget_fit();
                let reference = solver.solve(&t, &mut y, &mut full, &params).unwrap();
                // (smooth rotations' energy has a term of its own, and refits every rotation)
                let best = ops.energy(&start).unwrap();
                let smooth = matches!(energy, ArapEnergy::SmoothRotations { .. });
                assert!(
                    smooth || (report.initial_energy - best).abs() <= 1e-6 * best,
                    "{energy:?} {acceleration:?} frame {frame}: start energy {} against {best}",
                    report.initial_energy
                );
                assert!(
                    (report.energy - reference.energy).abs() <= 1e-5 * reference.energy,
                    "{energy:?} {acceleration:?} frame {frame}: {} against {}",
                    report.energy,
                    reference.energy
                );
                let apart = max_distance(&x, &y);
                assert!(
                    apart < 1e-4,
                    "{energy:?} {acceleration:?} frame {frame}: {apart}"
                );
            }
        }
    }
}

/// When the handle set changes, the new solver's workspace takes the last result over
/// (`take_warm_start`): its first solve starts from it with the best rotations' energy, as one
/// from a copied warm start does, and a fit is carried over only between solvers on the same
/// operators.
#[test]
fn a_new_handle_sets_workspace_takes_the_last_result_over() {
    let mesh = deform_core::shapes::box_bar_with_vertices(3000);
    let (low, high) = ends(&mesh, 0.05);
    let (middle, _) = ends(&mesh, 0.5);
    let middle: Vec<u32> = middle
        .into_iter()
        .filter(|v| !low.contains(v))
        .take(40)
        .collect();
    let spokes = ops(&mesh, ArapEnergy::Spokes);
    let rims = ops(&mesh, ArapEnergy::SpokesAndRims);
    let params = ArapParams {
        max_iterations: 4,
        tolerance: 0.0,
        ..Default::default()
    };
    let two = [Handle::hard(low.clone()), Handle::hard(high.clone())];
    let three = [two[0].clone(), two[1].clone(), Handle::hard(middle)];
    let old = ArapSolver::new(spokes.clone(), &two, Parallelism::Sequential).unwrap();
    let mut t = old.targets();
    t.set_transform(1, &Affine3A::from_translation(Vec3::new(0.3, 0.0, 0.0)))
        .unwrap();
    for new_ops in [spokes, rims] {
        // two old workspaces in step: one handed over, one copied
        let (mut taken, mut copied) = (old.workspace(&params), old.workspace(&params));
        let mut x = mesh.positions().to_vec();
        for _ in 0..3 {
            let mut y = x.clone();
            old.solve(&t, &mut x, &mut taken, &params).unwrap();
            old.solve(&t, &mut y, &mut copied, &params).unwrap();
            assert_eq!(x, y);
        }
        let new = ArapSolver::new(new_ops.clone(), &three, Parallelism::Sequential).unwrap();
        let mut nt = new.targets();
        nt.set_positions(1, t.get(1).unwrap()).unwrap();
        let mut start = x.clone();
        for h in 0..3 {
            for (&v, p) in new.handles()[h].vertices.iter().zip(nt.get(h).unwrap()) {
                start[v as usize] = *p;
            }
        }
        let (mut a, mut b) = (new.workspace(&params), new.workspace(&params));
        assert!(a.take_warm_start(&mut taken));
        assert!(b.warm_start_from(&copied));
        let mut y = x.clone();
        let ra = new.solve(&nt, &mut x, &mut a, &params).unwrap();
        let rb = new.solve(&nt, &mut y, &mut b, &params).unwrap();
        let best = new_ops.energy(&start).unwrap();
        assert!(
            (ra.initial_energy - best).abs() <= 1e-6 * best,
            "{:?}: start energy {} against {best}",
            new_ops.options().energy,
            ra.initial_energy
        );
        assert!((ra.energy - rb.energy).abs() <= 1e-5 * rb.energy);
        let apart = max_distance(&x, &y);
        assert!(apart < 1e-4, "{apart}");
    }
}

on_bundled_and_research_data! {
    fn handles_at_rest_give_the_rest_mesh_bundled / handles_at_rest_give_the_rest_mesh_research
        = handles_at_rest_give_the_rest_mesh;
    fn a_rigid_motion_moves_the_mesh_rigidly_bundled / a_rigid_motion_moves_the_mesh_rigidly_research
        = a_rigid_motion_of_all_handles_moves_the_mesh_rigidly;
    fn energy_never_increases_bundled / energy_never_increases_research = energy_never_increases;
    fn acceleration_beats_plain_iterations_bundled / acceleration_beats_plain_iterations_research
        = acceleration_reaches_ten_plain_iterations_in_at_most_five;
    fn a_rotated_handle_rotates_its_region_bundled / a_rotated_handle_rotates_its_region_research
        = a_rotated_handle_rotates_its_region;
    fn stiff_soft_handles_approach_hard_ones_bundled / stiff_soft_handles_approach_hard_ones_research
        = stiff_soft_handles_approach_hard_ones;
    fn tolerance_and_warm_start_bundled / tolerance_and_warm_start_research
        = tolerance_stops_early_and_warm_start_converges_faster;
    fn a_time_budget_stops_after_one_iteration_bundled / a_time_budget_stops_after_one_iteration_research
        = a_time_budget_stops_after_at_least_one_iteration;
    fn bad_input_changes_nothing_bundled / bad_input_changes_nothing_research
        = bad_input_is_a_typed_error_and_changes_nothing;
}

/// A handle set that differs from a solver's by a few vertices held or freed (`with_handles`: a
/// handle added, one taken away, both, or a hard one made soft) is solved through the factor the
/// solver already has, and the solve is the one a fresh factorization gives, with every
/// accelerator and start; going back to the factor's own set shares the factor with no
/// correction, and a set that changes a soft handle the factor has, or frees more vertices than
/// a correction takes, is factorized afresh.
#[test]
fn a_handle_added_or_taken_away_solves_as_a_fresh_factorization_without_one() {
    let mesh = deform_core::shapes::box_bar_with_vertices(3000);
    let (low, high) = ends(&mesh, 0.05);
    let band = |at: f32, taken: &[&[u32]], count: usize| -> Vec<u32> {
        let (near, _) = ends(&mesh, at);
        near.into_iter()
            .rev()
            .filter(|v| taken.iter().all(|t| !t.contains(v)))
            .take(count)
            .collect()
    };
    let middle = band(0.5, &[&low], 8);
    let side = band(0.3, &[&low, &middle], 10);
    let other = band(0.7, &[&low, &middle, &side], 6);
    assert!(!middle.is_empty() && !side.is_empty() && !other.is_empty());
    let params = [
        ArapParams {
            max_iterations: 12,
            tolerance: 0.0,
            ..Default::default()
        },
        ArapParams {
            max_iterations: 12,
            tolerance: 0.0,
            acceleration: Some(Acceleration::Anderson { history: 5 }),
            initial_guess: InitialGuess::PropagatedRotations,
            ..Default::default()
        },
        ArapParams {
            max_iterations: 12,
            tolerance: 0.0,
            acceleration: Some(Acceleration::DEFAULT),
            ..Default::default()
        },
    ];
    // every handle but the first moved (a turn and a shift of its own), the hard ones exactly
    // at their targets
    let solve = |solver: &ArapSolver, params: &ArapParams| {
        let mut t = solver.targets();
        for h in 1..solver.handles().len() {
            let turn = Quat::from_rotation_z(0.2 * h as f32);
            let shift = Vec3::new(0.4, 0.1 * h as f32, 0.0);
            t.set_transform(h, &Affine3A::from_rotation_translation(turn, shift))
                .unwrap();
        }
        let mut x = mesh.positions().to_vec();
        let mut ws = solver.workspace(params);
        let report = solver.solve(&t, &mut x, &mut ws, params).unwrap();
        for (h, handle) in solver.handles().iter().enumerate() {
            if handle.constraint == Constraint::Hard {
                for (&v, &target) in handle.vertices.iter().zip(t.get(h).unwrap()) {
                    assert_eq!(x[v as usize], target, "a hard handle off its target");
                }
            }
        }
        (x, report.energy)
    };
    for energy in ENERGIES {
        let ops = ops(&mesh, energy);
        let two = [
            Handle::hard(low.clone()),
            Handle::hard(high.clone()),
            Handle::soft(side.clone(), 2.0),
        ];
        let three = [
            two[0].clone(),
            Handle::hard(middle.clone()),
            two[1].clone(),
            two[2].clone(),
        ];
        let base = ArapSolver::new(ops.clone(), &two, Parallelism::Sequential).unwrap();
        let own = ArapSolver::new(ops.clone(), &three, Parallelism::Sequential).unwrap();
        let mut swapped = two.clone();
        swapped[1] = Handle::hard(other.clone());
        swapped[2] = Handle::hard(high.clone());
        let mut softened = three.clone();
        softened[1] = Handle::soft(middle.clone(), 4.0);
        // (from, to, vertices held after factorization, vertices freed after it)
        let cases: [(&ArapSolver, &[Handle], usize, usize); 4] = [
            (&base, &three, middle.len(), 0),
            (&own, &two, 0, middle.len()),
            (
                &own,
                &[
                    three[0].clone(),
                    swapped[1].clone(),
                    swapped[2].clone(),
                    two[2].clone(),
                ],
                other.len(),
                middle.len(),
            ),
            (&own, &softened, 0, middle.len()),
        ];
        for (from, to, held, freed) in cases {
            let changed = from.with_handles(to, Parallelism::Sequential).unwrap();
            let fresh = ArapSolver::new(ops.clone(), to, Parallelism::Sequential).unwrap();
            assert!(
                changed.shares_factor_with(from),
                "{held} held, {freed} freed"
            );
            assert_eq!(
                (
                    changed.held_after_factorization(),
                    changed.freed_after_factorization()
                ),
                (held, freed)
            );
            assert!(!fresh.shares_factor_with(from));
            assert_eq!(fresh.held_after_factorization(), 0);
            assert_eq!(fresh.freed_after_factorization(), 0);
            assert!(changed.factor_bytes() > from.factor_bytes());
            for params in &params {
                let (a, ea) = solve(&changed, params);
                let (b, eb) = solve(&fresh, params);
                assert!(
                    (ea - eb).abs() <= 1e-6 * eb,
                    "{energy:?}, {params:?}, {held} held, {freed} freed: energy {ea} against {eb}"
                );
                let apart = max_distance(&a, &b);
                assert!(
                    apart < 1e-4,
                    "{energy:?}, {params:?}, {held} held, {freed} freed: {apart} apart"
                );
            }
        }
        let added = base.with_handles(&three, Parallelism::Sequential).unwrap();
        // a workspace of the solver it was made from, adopted, goes on from that solver's last
        // result as a new workspace handed it over does
        let params = ArapParams {
            max_iterations: 3,
            tolerance: 0.0,
            ..Default::default()
        };
        let (mut adopted, mut handed) = (base.workspace(&params), base.workspace(&params));
        let mut t = base.targets();
        t.set_transform(1, &Affine3A::from_translation(Vec3::new(0.2, 0.0, 0.0)))
            .unwrap();
        let mut x = mesh.positions().to_vec();
        let mut y = x.clone();
        base.solve(&t, &mut x, &mut adopted, &params).unwrap();
        base.solve(&t, &mut y, &mut handed, &params).unwrap();
        assert!(added.adopt_workspace(&mut adopted));
        let mut fresh_ws = added.workspace(&params);
        assert!(fresh_ws.take_warm_start(&mut handed));
        let mut nt = added.targets();
        nt.set_positions(2, t.get(1).unwrap()).unwrap();
        let ra = added.solve(&nt, &mut x, &mut adopted, &params).unwrap();
        let rb = added.solve(&nt, &mut y, &mut fresh_ws, &params).unwrap();
        assert_eq!(x, y);
        assert_eq!(ra.initial_energy, rb.initial_energy);
        let other = self::ops(&mesh, ArapEnergy::SpokesAndRims);
        let elsewhere = ArapSolver::new(other, &two, Parallelism::Sequential).unwrap();
        assert!(!elsewhere.adopt_workspace(&mut adopted));
        // taken away again: the factor's own set, with no correction, which the handles alone
        // tell in any order
        assert!(added.is_factored_for(&two) && !added.is_factored_for(&three));
        let reordered = [two[2].clone(), two[0].clone(), two[1].clone()];
        assert!(added.is_factored_for(&reordered));
        let back = added
            .with_handles(&reordered, Parallelism::Sequential)
            .unwrap();
        assert!(back.shares_factor_with(&base));
        assert_eq!(back.held_after_factorization(), 0);
        assert!(back.is_factored_for(&two));
        // in the factor's own order, its own layout: the same solver again
        let own_order = added.held_through(&two, 0).unwrap().unwrap();
        assert!(own_order.shares_factor_with(&base));
        assert_eq!(own_order.handles(), base.handles());
        assert_eq!(own_order.held_after_factorization(), 0);
        // more vertices freed than a correction takes (the low end), or a soft handle the
        // factor has changed: a factorization
        assert!(low.len() > 256);
        let freed = added
            .with_handles(&three[1..], Parallelism::Sequential)
            .unwrap();
        assert!(!freed.shares_factor_with(&base));
        let mut softer = three.clone();
        softer[3] = Handle::soft(side.clone(), 3.0);
        let softer = added
            .with_handles(&softer, Parallelism::Sequential)
            .unwrap();
        assert!(!softer.shares_factor_with(&base));
        // bad handles are the typed errors `new` gives
        let n = mesh.vertex_count() as u32;
        assert_eq!(
            base.with_handles(&[Handle::hard(vec![0, n])], Parallelism::Sequential)
                .unwrap_err(),
            ArapSolver::new(
                ops.clone(),
                &[Handle::hard(vec![0, n])],
                Parallelism::Sequential
            )
            .unwrap_err()
        );
    }
}

/// Handle sets changed at random against a factor's own (patches held, freed, made soft, on a
/// second component that the factor pins at rest, next to each other): every solver
/// `with_handles` makes, through the factor or not, solves as a fresh factorization does.
#[test]
fn random_handle_set_changes_solve_as_fresh_factorizations() {
    let bar = deform_core::shapes::box_bar_with_vertices(1500);
    let knob = deform_core::shapes::box_bar(2, 2);
    let offset = bar.vertex_count() as u32;
    let mut positions = bar.positions().to_vec();
    positions.extend(
        knob.positions()
            .iter()
            .map(|p| *p + Vec3::new(3.0, 0.0, 0.0)),
    );
    let mut triangles = bar.triangles().to_vec();
    triangles.extend(knob.triangles().iter().map(|t| t.map(|v| v + offset)));
    let mesh = TriMesh::new(positions, triangles).unwrap();
    let p = mesh.positions();
    let n = mesh.vertex_count() as u32;
    let (low, _) = ends(&bar, 0.05);
    let ops = ops(&mesh, ArapEnergy::Spokes);
    let seed = std::cell::Cell::new(0x2545_f491_4f6c_dd1d_u64);
    let next = |m: u32| {
        let mut s = seed.get();
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        seed.set(s);
        (s % m as u64) as u32
    };
    // a patch around a random vertex, of the vertices no other handle holds
    let patch = |taken: &[Handle]| -> Vec<u32> {
        let centre = p[next(n) as usize];
        let radius = 0.07 + 0.03 * next(3) as f32;
        (0..n)
            .filter(|&v| p[v as usize].distance(centre) <= radius)
            .filter(|v| taken.iter().all(|h| !h.vertices.contains(v)))
            .collect()
    };
    let params = ArapParams {
        max_iterations: 8,
        tolerance: 0.0,
        ..Default::default()
    };
    let solve = |solver: &ArapSolver| {
        let mut t = solver.targets();
        for h in 1..solver.handles().len() {
            let shift = Vec3::new(0.1 * h as f32, 0.05, -0.05 * h as f32);
            t.set_transform(h, &Affine3A::from_translation(shift))
                .unwrap();
        }
        let mut x = mesh.positions().to_vec();
        let mut ws = solver.workspace(&params);
        let e = solver.solve(&t, &mut x, &mut ws, &params).unwrap().energy;
        (x, e)
    };
    let mut through = 0;
    for trial in 0..16 {
        let mut start = vec![Handle::hard(low.clone())];
        for _ in 0..3 {
            let v = patch(&start);
            if !v.is_empty() {
                start.push(Handle::hard(v));
            }
        }
        let base = ArapSolver::new(ops.clone(), &start, Parallelism::Sequential).unwrap();
        // drop some of the patches, make one soft, add new ones
        let mut changed: Vec<Handle> = start
            .iter()
            .enumerate()
            .filter(|&(h, _)| h == 0 || next(3) > 0)
            .map(|(_, handle)| handle.clone())
            .collect();
        if changed.len() > 1 && next(2) == 0 {
            let last = changed.len() - 1;
            changed[last] = Handle::soft(changed[last].vertices.clone(), 3.0);
        }
        for _ in 0..next(3) {
            let v = patch(&changed);
            if !v.is_empty() {
                changed.push(Handle::hard(v));
            }
        }
        let made = base
            .with_handles(&changed, Parallelism::Sequential)
            .unwrap();
        let fresh = ArapSolver::new(ops.clone(), &changed, Parallelism::Sequential).unwrap();
        through += usize::from(made.shares_factor_with(&base));
        // the room its correction takes: none on a factor of its own, at most all of it
        let changed = made.held_after_factorization() + made.freed_after_factorization();
        let load = made.correction_load();
        assert_eq!(load > 0.0, changed > 0, "trial {trial}: load {load}");
        assert!(load <= 1.0, "trial {trial}: load {load}");
        assert!(load >= changed as f64 / 256.0, "trial {trial}: load {load}");
        assert_eq!(
            (base.correction_load(), fresh.correction_load()),
            (0.0, 0.0)
        );
        let ((a, ea), (b, eb)) = (solve(&made), solve(&fresh));
        assert!(
            (ea - eb).abs() <= 1e-6 * eb.max(1e-12),
            "trial {trial}: energy {ea} against {eb}"
        );
        let apart = max_distance(&a, &b);
        assert!(apart < 1e-4, "trial {trial}: {apart} apart");
    }
    // most changes go through the factor (the rest are over its limits)
    assert!(through >= 8, "{through} of 16 through the factor");
}

/// A soft handle's vertices start each solve where the last one left them, not at their
/// targets: the frames after a converged solve start at its energy and settle, as hard handles
/// do (a hold on every free vertex, as a skinned character's plugin puts there, would otherwise
/// start the shape over every frame and never settle).
#[test]
fn a_solve_with_soft_handles_starts_where_the_last_one_left_off() {
    let mesh = deform_core::shapes::box_bar(3, 8);
    let (bottom, top) = ends(&mesh, 0.08);
    let free: Vec<u32> = (0..mesh.vertex_count() as u32)
        .filter(|v| !bottom.contains(v) && !top.contains(v))
        .collect();
    let solver = ArapSolver::new(
        ops(&mesh, ArapEnergy::Spokes),
        &[
            Handle::hard(bottom),
            Handle::hard(top),
            Handle::soft(free, 0.01),
        ],
        Parallelism::Sequential,
    )
    .unwrap();
    let params = ArapParams {
        max_iterations: 8,
        ..Default::default()
    };
    let mut ws = solver.workspace(&params);
    let mut targets = solver.targets();
    targets
        .set_rigid(1, Quat::IDENTITY, Vec3::ZERO, Vec3::new(0.0, 0.25, 0.0))
        .unwrap();
    let mut x = mesh.positions().to_vec();
    let mut last = f64::INFINITY;
    for frame in 0..40 {
        let report = solver.solve(&targets, &mut x, &mut ws, &params).unwrap();
        if frame > 0 {
            assert!(
                report.initial_energy <= last * (1.0 + 1e-9),
                "frame {frame}: started at {} after ending at {last}",
                report.initial_energy
            );
        }
        last = report.energy;
        if report.stop == StopReason::Converged {
            return;
        }
    }
    panic!("never converged: {last}");
}
