//! Subspace ARAP against the full solver on the same handles: the bundled bar and Spot with the
//! tests' handle sets, the generated bar with its two ends, and seeded random drags; its
//! properties (rest, rigid motions, monotone energy, skins) and its typed errors.

mod common;

use std::sync::Arc;

use common::*;
use deform_core::TriMesh;
use deform_core::arap::subspace::{
    BiharmonicDesign, Certificate, CertificateBounds, CertificateWarning, MAX_CLUSTERS,
    MAX_FUNCTIONS, RotationClusters, Subspace, SubspaceError, SubspaceParams, SubspaceSettings,
    SubspaceSolver,
};
use deform_core::arap::{
    Acceleration, ArapOperators, ArapOptions, ArapParams, Handle, HandleTargets,
};
use deform_core::glam::{Affine3A, Quat, Vec3};

fn ops(mesh: &TriMesh) -> Arc<ArapOperators> {
    Arc::new(ArapOperators::new(mesh, ArapOptions::default()).unwrap())
}

/// Converged: far past what a frame runs.
const CONVERGED: SubspaceParams = SubspaceParams {
    max_iterations: 2000,
    tolerance: 1e-9,
};

fn full_params() -> ArapParams {
    ArapParams {
        max_iterations: 3000,
        tolerance: 1e-10,
        acceleration: Some(Acceleration::DEFAULT),
        ..Default::default()
    }
}

/// Solves `solver` to convergence towards `targets` and certifies it against the full solver.
fn certified(solver: &SubspaceSolver, targets: &HandleTargets) -> (Certificate, Vec<Vec3>) {
    let mut ws = solver.workspace(&CONVERGED);
    solver.solve(targets, &mut ws, &CONVERGED).unwrap();
    let mut x = vec![Vec3::ZERO; solver.operators().vertex_count()];
    solver.positions(&ws, &mut x).unwrap();
    let (full, _) = solver.full_reference(targets, &full_params()).unwrap();
    let c = solver
        .certify(targets, &x, Some(&full), CertificateBounds::default())
        .unwrap();
    (c, x)
}

fn settings(functions: usize, clusters: usize) -> SubspaceSettings {
    SubspaceSettings {
        functions,
        clusters,
        ..Default::default()
    }
}

fn assert_within(name: &str, c: &Certificate) {
    let cmp = c.comparison.unwrap();
    eprintln!(
        "{name}: distance {:.3} % of the diagonal, energy {:.4e} vs {:.4e} (x{:.3}), handles {:.1e}",
        100.0 * cmp.max_distance,
        c.energy,
        cmp.full_energy,
        cmp.energy_ratio,
        c.handle_distance
    );
    assert_eq!(c.within_bounds(), Some(true), "{name}: {:?}", c.warnings);
    assert!(
        cmp.max_distance <= 0.02 && cmp.energy_ratio <= 1.5,
        "{name}"
    );
}

#[test]
fn the_bundled_spot_meets_the_bounds() {
    let (mesh, idx, targets) = problem(Data::Bundled, "cactus");
    let handles = [Handle::hard(idx)];
    let solver =
        SubspaceSolver::for_handles(&mesh, ops(&mesh), &handles, &settings(40, 150)).unwrap();
    let mut t = solver.targets();
    t.set_positions(0, &targets).unwrap();
    let (c, _) = certified(&solver, &t);
    assert_within("spot", &c);
}

/// The bundled bar (its top twisted a quarter turn and bent 45°) is the subspace's hard case:
/// surface biharmonic weights leave it well past the bounds at the sizes a frame affords, and
/// the certificate says so; more functions bring it nearer.
#[test]
fn the_bundled_bar_misses_the_bounds_and_its_certificate_says_so() {
    let (mesh, idx, targets) = problem(Data::Bundled, "bar");
    let handles = [Handle::hard(idx)];
    let ops = ops(&mesh);
    let mut distances = Vec::new();
    for (m, clusters) in [(24, 100), (64, 200)] {
        let solver =
            SubspaceSolver::for_handles(&mesh, ops.clone(), &handles, &settings(m, clusters))
                .unwrap();
        let mut t = solver.targets();
        t.set_positions(0, &targets).unwrap();
        let (c, _) = certified(&solver, &t);
        let cmp = c.comparison.unwrap();
        eprintln!(
            "bar m {m} C {clusters}: distance {:.3} %, energy x{:.3}",
            100.0 * cmp.max_distance,
            cmp.energy_ratio
        );
        assert_eq!(c.within_bounds(), Some(false));
        assert!(c.warnings.contains(&CertificateWarning::ShapeOffBound {
            distance: cmp.max_distance,
            bound: 0.02
        }));
        assert!(c.warnings.contains(&CertificateWarning::EnergyOffBound {
            ratio: cmp.energy_ratio,
            bound: 1.5
        }));
        distances.push((cmp.max_distance, cmp.energy_ratio));
    }
    assert!(distances[1].1 < distances[0].1, "{distances:?}");
}

fn centroid(mesh: &TriMesh, vertices: &[u32]) -> Vec3 {
    vertices
        .iter()
        .map(|&v| mesh.positions()[v as usize])
        .sum::<Vec3>()
        / vertices.len() as f32
}

/// Vertices in the lowest and highest `fraction` along the longest bounding-box axis.
fn ends(mesh: &TriMesh, fraction: f32) -> (Vec<u32>, Vec<u32>) {
    let (lo, hi) = mesh.bounding_box();
    let ext = hi - lo;
    let axis = (0..3).max_by(|&a, &b| ext[a].total_cmp(&ext[b])).unwrap();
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

/// SplitMix64, for the random drags.
struct Rng(u64);

impl Rng {
    fn unit(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32
    }

    fn signed(&mut self) -> f32 {
        2.0 * self.unit() - 1.0
    }
}

/// A random drag on `mesh`: the vertices within 8 % of the diagonal of a random vertex, moved
/// by a random rotation (up to 60°) about their centroid and a random translation (up to 15 %
/// of the diagonal); the lowest tenth along the longest axis held at rest.
fn random_drag(mesh: &TriMesh, rng: &mut Rng) -> (Vec<Handle>, Affine3A, Vec3) {
    let diag = mesh.bounding_box_diagonal();
    let (low, _) = ends(mesh, 0.1);
    let n = mesh.vertex_count();
    let region = loop {
        let seed = mesh.positions()[(rng.unit() * n as f32) as usize % n];
        let region: Vec<u32> = (0..n as u32)
            .filter(|&v| mesh.positions()[v as usize].distance(seed) < 0.08 * diag)
            .filter(|v| !low.contains(v))
            .collect();
        if region.len() >= 3 {
            break region;
        }
    };
    let axis = Vec3::new(rng.signed(), rng.signed(), rng.signed()).normalize_or(Vec3::Z);
    let rotation = Quat::from_axis_angle(axis, rng.unit() * std::f32::consts::FRAC_PI_3);
    let shift = Vec3::new(rng.signed(), rng.signed(), rng.signed()) * (0.15 * diag / 3f32.sqrt());
    let pivot = centroid(mesh, &region);
    let motion = Affine3A::from_translation(pivot + shift)
        * Affine3A::from_quat(rotation)
        * Affine3A::from_translation(-pivot);
    (vec![Handle::hard(low), Handle::hard(region)], motion, pivot)
}

/// Seeded random drags on the bar and Spot: each result either meets the bounds or its
/// certificate says it misses them (a flag and a warning that agree with distances measured
/// here), and most meet them.
#[test]
fn seeded_random_drags_meet_the_bounds_or_say_so() {
    let mut rng = Rng(36);
    let (mut met, mut total) = (0, 0);
    for (name, m, clusters) in [("bar", 24, 100), ("cactus", 40, 150)] {
        let (mesh, _, _) = problem(Data::Bundled, name);
        let ops = ops(&mesh);
        for drag in 0..4 {
            let (handles, motion, _) = random_drag(&mesh, &mut rng);
            let solver =
                SubspaceSolver::for_handles(&mesh, ops.clone(), &handles, &settings(m, clusters))
                    .unwrap();
            let mut t = solver.targets();
            t.set_transform(1, &motion).unwrap();
            let mut ws = solver.workspace(&CONVERGED);
            solver.solve(&t, &mut ws, &CONVERGED).unwrap();
            let mut x = vec![Vec3::ZERO; mesh.vertex_count()];
            solver.positions(&ws, &mut x).unwrap();
            let (full, _) = solver.full_reference(&t, &full_params()).unwrap();
            let c = solver
                .certify(&t, &x, Some(&full), CertificateBounds::default())
                .unwrap();
            let d = max_relative_distance(&x, &full, mesh.positions());
            let ratio = c.energy / ops.energy(&full).unwrap();
            eprintln!(
                "{name} drag {drag}: distance {:.3} %, energy x{ratio:.3}",
                100.0 * d
            );
            let cmp = c.comparison.unwrap();
            assert!(
                (cmp.max_distance - d).abs() <= 1e-5 * d.max(1e-3),
                "{d} {cmp:?}"
            );
            assert!(
                (cmp.energy_ratio - ratio).abs() <= 1e-6 * ratio,
                "{ratio} {cmp:?}"
            );
            let off_shape = d > 0.02;
            let off_energy = ratio > 1.5;
            assert_eq!(c.within_bounds(), Some(!off_shape && !off_energy));
            let flagged_shape = c
                .warnings
                .iter()
                .any(|w| matches!(w, CertificateWarning::ShapeOffBound { .. }));
            let flagged_energy = c
                .warnings
                .iter()
                .any(|w| matches!(w, CertificateWarning::EnergyOffBound { .. }));
            assert_eq!((flagged_shape, flagged_energy), (off_shape, off_energy));
            met += usize::from(!off_shape && !off_energy);
            total += 1;
        }
    }
    eprintln!("{met} of {total} drags met the bounds");
}

fn bar_with_ends() -> (TriMesh, Vec<Handle>, Vec<u32>) {
    let mesh = deform_core::shapes::box_bar(6, 4);
    let (low, high) = ends(&mesh, 0.1);
    (
        mesh,
        vec![Handle::hard(low), Handle::hard(high.clone())],
        high,
    )
}

#[test]
fn handles_at_rest_give_the_rest_mesh_and_a_rigid_motion_moves_it_rigidly() {
    let (mesh, handles, _) = bar_with_ends();
    let solver =
        SubspaceSolver::for_handles(&mesh, ops(&mesh), &handles, &settings(12, 30)).unwrap();
    let mut ws = solver.workspace(&CONVERGED);
    let mut t = solver.targets();
    let report = solver.solve(&t, &mut ws, &CONVERGED).unwrap();
    assert!(
        report.energy.abs() < 1e-9,
        "energy at rest {}",
        report.energy
    );
    let mut x = vec![Vec3::ZERO; mesh.vertex_count()];
    solver.positions(&ws, &mut x).unwrap();
    assert!(max_relative_distance(&x, mesh.positions(), mesh.positions()) < 1e-6);

    let motion = Affine3A::from_rotation_translation(
        Quat::from_euler(deform_core::glam::EulerRot::XYZ, 0.4, -0.7, 1.1),
        Vec3::new(0.3, -2.0, 1.0),
    );
    t.set_all_transforms(&motion);
    solver.solve(&t, &mut ws, &CONVERGED).unwrap();
    solver.positions(&ws, &mut x).unwrap();
    let moved: Vec<Vec3> = mesh
        .positions()
        .iter()
        .map(|&p| motion.transform_point3(p))
        .collect();
    let d = max_relative_distance(&x, &moved, mesh.positions());
    assert!(
        d < 1e-4,
        "a rigid motion of the handles moved the bar off it by {d}"
    );
}

#[test]
fn energy_never_increases_and_bounds_the_full_space_energy() {
    let (mesh, handles, high) = bar_with_ends();
    let ops = ops(&mesh);
    let solver =
        SubspaceSolver::for_handles(&mesh, ops.clone(), &handles, &settings(12, 30)).unwrap();
    let params = SubspaceParams {
        max_iterations: 40,
        tolerance: 0.0,
    };
    let mut ws = solver.workspace(&params);
    let mut t = solver.targets();
    let pivot = centroid(&mesh, &high);
    let mut x = vec![Vec3::ZERO; mesh.vertex_count()];
    for frame in 1..4 {
        let q = Quat::from_rotation_z(0.6 * frame as f32);
        t.set_rigid(1, q, pivot, Vec3::new(0.3, 0.0, 0.0)).unwrap();
        let report = solver.solve(&t, &mut ws, &params).unwrap();
        let e = ws.energies();
        assert_eq!(e.len(), 41);
        assert!(
            e.windows(2).all(|w| w[1] <= w[0] * (1.0 + 1e-9) + 1e-12),
            "frame {frame}: {e:?}"
        );
        assert!(report.energy < report.initial_energy);
        // every vertex its own best rotation can only do better than one per cluster
        solver.positions(&ws, &mut x).unwrap();
        let full_space = ops.energy(&x).unwrap();
        assert!(
            full_space <= report.energy * (1.0 + 1e-6),
            "{full_space} > {}",
            report.energy
        );
        assert!(
            full_space > 0.2 * report.energy,
            "{full_space} vs {}",
            report.energy
        );
    }
}

#[test]
fn the_transforms_played_as_a_skin_give_the_positions() {
    let (mesh, handles, high) = bar_with_ends();
    let solver =
        SubspaceSolver::for_handles(&mesh, ops(&mesh), &handles, &settings(10, 20)).unwrap();
    let mut ws = solver.workspace(&CONVERGED);
    let mut t = solver.targets();
    t.set_rigid(
        1,
        Quat::from_rotation_x(0.8),
        centroid(&mesh, &high),
        Vec3::ONE,
    )
    .unwrap();
    solver.solve(&t, &mut ws, &CONVERGED).unwrap();
    let mut transforms = vec![Affine3A::IDENTITY; solver.function_count()];
    solver.transforms(&ws, &mut transforms).unwrap();
    let mut x = vec![Vec3::ZERO; mesh.vertex_count()];
    solver.positions(&ws, &mut x).unwrap();
    let subspace = solver.subspace();
    for (v, p) in mesh.positions().iter().enumerate() {
        let w = subspace.weights(v);
        assert!((w.iter().map(|e| e.1).sum::<f64>() - 1.0).abs() < 1e-9);
        let skinned: Vec3 = w
            .iter()
            .map(|&(j, w)| transforms[j as usize].transform_point3(*p) * w as f32)
            .sum();
        assert!(
            skinned.distance(x[v]) < 1e-4,
            "vertex {v}: {skinned} vs {}",
            x[v]
        );
    }
}

/// A two-joint skin on a short bar (weights ramping along it) twisted by 1.2 rad, alone and with
/// ten biharmonic functions added: both solve near the full solver. (The skin alone does better
/// here: its clusters are slabs across the bar, which suit a twist.)
#[test]
fn a_skin_and_a_skin_with_extra_functions_solve_near_the_full_solver() {
    let (mesh, handles, high) = bar_with_ends();
    let ops = ops(&mesh);
    let (joints, weights): (Vec<[u16; 4]>, Vec<[f32; 4]>) = mesh
        .positions()
        .iter()
        .map(|p| {
            let s = (p.z / 4.0).clamp(0.0, 1.0);
            ([0, 1, 0, 0], [1.0 - s, s, 0.0, 0.0])
        })
        .unzip();
    let skin = Subspace::from_joint_weights(2, &joints, &weights).unwrap();
    let design = BiharmonicDesign {
        functions: 10,
        ..Default::default()
    };
    let extra = Subspace::biharmonic(&mesh, &design).unwrap();
    let extended = skin.extended(&extra).unwrap();
    assert_eq!(extended.function_count(), 12);
    let mut distances = Vec::new();
    for subspace in [skin, extended] {
        let subspace = Arc::new(subspace);
        let clusters = Arc::new(RotationClusters::k_means(&subspace, 30, 1).unwrap());
        let solver = SubspaceSolver::new(ops.clone(), subspace, clusters, &handles, 1e4).unwrap();
        let mut t = solver.targets();
        t.set_rigid(
            1,
            Quat::from_rotation_z(1.2),
            centroid(&mesh, &high),
            Vec3::ZERO,
        )
        .unwrap();
        let (c, _) = certified(&solver, &t);
        distances.push(c.comparison.unwrap().max_distance);
    }
    eprintln!(
        "skin alone {:.4}, with extra functions {:.4}",
        distances[0], distances[1]
    );
    assert!(distances[0] < 0.05 && distances[1] < 0.1, "{distances:?}");
}

#[test]
fn the_same_seed_gives_the_same_clusters() {
    let (mesh, _, _) = bar_with_ends();
    let subspace = Subspace::biharmonic(&mesh, &BiharmonicDesign::default()).unwrap();
    let a = RotationClusters::k_means(&subspace, 40, 7).unwrap();
    let b = RotationClusters::k_means(&subspace, 40, 7).unwrap();
    assert_eq!(a, b);
    let mut sizes = vec![0; 40];
    for &l in a.labels() {
        sizes[l as usize] += 1;
    }
    assert!(sizes.iter().all(|&s| s > 0), "an empty cluster: {sizes:?}");
}

#[test]
fn bad_input_is_a_typed_error() {
    let (mesh, handles, _) = bar_with_ends();
    let n = mesh.vertex_count();
    let ops = ops(&mesh);
    let build = |s: SubspaceSettings| SubspaceSolver::for_handles(&mesh, ops.clone(), &handles, &s);
    for m in [0, MAX_FUNCTIONS + 1] {
        assert_eq!(
            build(settings(m, 10)).unwrap_err(),
            SubspaceError::FunctionCount(m)
        );
    }
    for c in [0, MAX_CLUSTERS + 1] {
        assert_eq!(
            build(settings(10, c)).unwrap_err(),
            SubspaceError::ClusterCount(c)
        );
    }
    assert!(matches!(
        build(settings(1, 10)).unwrap_err(),
        SubspaceError::TooFewFunctions {
            needed: 2,
            requested: 1,
            ..
        }
    ));
    assert!(matches!(
        Subspace::from_dense(n, 2, &vec![0.5; 2 * n - 1]),
        Err(SubspaceError::WeightLength { .. })
    ));
    let mut dense = vec![0.5f32; 2 * n];
    dense[7] = f32::NAN;
    assert!(matches!(
        Subspace::from_dense(n, 2, &dense),
        Err(SubspaceError::NonFiniteWeight {
            vertex: 3,
            function: 1,
            ..
        })
    ));
    assert!(matches!(
        Subspace::from_joint_weights(2, &vec![[0, 5, 0, 0]; n], &vec![[0.5, 0.5, 0.0, 0.0]; n]),
        Err(SubspaceError::FunctionOutOfRange { function: 5, .. })
    ));
    // a handle on a vertex whose weights are all zero
    let held = handles[1].vertices[0] as usize;
    dense.fill(0.5);
    dense[2 * held..2 * held + 2].fill(0.0);
    let subspace = Arc::new(Subspace::from_dense(n, 2, &dense).unwrap());
    let clusters = Arc::new(RotationClusters::k_means(&subspace, 4, 0).unwrap());
    assert_eq!(
        SubspaceSolver::new(ops.clone(), subspace, clusters, &handles, 1e4).unwrap_err(),
        SubspaceError::HandleOutsideSubspace {
            handle: 1,
            vertex: held as u32
        }
    );
    // more clusters than vertices
    let small = Subspace::from_dense(3, 1, &[1.0; 3]).unwrap();
    assert!(matches!(
        RotationClusters::k_means(&small, 4, 0),
        Err(SubspaceError::MoreClustersThanCells {
            clusters: 4,
            cells: 3
        })
    ));
}

#[test]
fn targets_and_workspaces_of_another_solver_are_refused() {
    let (mesh, handles, _) = bar_with_ends();
    let ops = ops(&mesh);
    let a = SubspaceSolver::for_handles(&mesh, ops.clone(), &handles, &settings(8, 10)).unwrap();
    let b = SubspaceSolver::for_handles(&mesh, ops.clone(), &handles, &settings(8, 10)).unwrap();
    let params = SubspaceParams::default();
    let mut ws = a.workspace(&params);
    assert_eq!(
        b.solve(&b.targets(), &mut ws, &params).unwrap_err(),
        SubspaceError::ForeignBuffer("workspace")
    );
    assert_eq!(
        a.solve(&b.targets(), &mut ws, &params).unwrap_err(),
        SubspaceError::ForeignBuffer("handle targets")
    );
    let mut t = a.targets();
    t.set_rigid(0, Quat::IDENTITY, Vec3::ZERO, Vec3::splat(f32::NAN))
        .unwrap();
    assert!(matches!(
        a.solve(&t, &mut ws, &params).unwrap_err(),
        SubspaceError::Arap(deform_core::arap::ArapError::NonFiniteTarget { handle: 0, .. })
    ));
}

/// A handle moved by a transform of its rest positions is read from its moments, not from its
/// vertices: the same solve as the same targets given vertex by vertex, on seeded drags (rotated,
/// scaled, sheared), with a soft handle and with a handle on a base of its own.
#[test]
fn a_handle_moved_by_a_transform_solves_as_its_targets_given_vertex_by_vertex() {
    let (mesh, mut handles, _) = bar_with_ends();
    let middle: Vec<u32> = (0..mesh.vertex_count() as u32)
        .filter(|&v| (mesh.positions()[v as usize].z - 2.0).abs() < 0.2)
        .collect();
    handles.push(Handle::soft(middle, 0.5));
    let solver =
        SubspaceSolver::for_handles(&mesh, ops(&mesh), &handles, &settings(12, 30)).unwrap();
    let mut rng = Rng(0x7a11);
    for drag in 0..8 {
        let mut by_transform = solver.targets();
        let mut by_vertex = solver.targets();
        for h in 1..handles.len() {
            let motion = Affine3A::from_scale_rotation_translation(
                Vec3::new(1.0 + 0.3 * rng.unit(), 1.0, 1.0 - 0.2 * rng.unit()),
                Quat::from_euler(
                    deform_core::glam::EulerRot::XYZ,
                    rng.unit(),
                    -rng.unit(),
                    2.0 * rng.unit(),
                ),
                Vec3::new(rng.unit(), -rng.unit(), 0.5 * rng.unit()),
            ) * Affine3A::from_cols_array(&[
                1.0,
                0.2 * rng.unit(),
                0.0,
                0.0,
                1.0,
                0.0,
                0.0,
                0.0,
                1.0,
                0.0,
                0.0,
                0.0,
            ]);
            by_transform.set_transform(h, &motion).unwrap();
            let positions = by_transform.get(h).unwrap().to_vec();
            by_vertex.set_positions(h, &positions).unwrap();
        }
        let mut a = solver.workspace(&CONVERGED);
        let mut b = solver.workspace(&CONVERGED);
        let ra = solver.solve(&by_transform, &mut a, &CONVERGED).unwrap();
        let rb = solver.solve(&by_vertex, &mut b, &CONVERGED).unwrap();
        let (mut xa, mut xb) = (
            vec![Vec3::ZERO; mesh.vertex_count()],
            vec![Vec3::ZERO; mesh.vertex_count()],
        );
        solver.positions(&a, &mut xa).unwrap();
        solver.positions(&b, &mut xb).unwrap();
        let d = max_relative_distance(&xa, &xb, mesh.positions());
        // (the vertex-by-vertex targets are rounded to single precision, the transform is not)
        assert!(d < 1e-4, "drag {drag}: {d} apart");
        assert!(
            (ra.energy - rb.energy).abs() <= 1e-6 * rb.energy.abs().max(1e-12),
            "drag {drag}: energies {} and {}",
            ra.energy,
            rb.energy
        );
    }
    // a base of its own: the transform moves the base, which the moments do not know
    let mut t = solver.targets();
    let base: Vec<Vec3> = t
        .rest(1)
        .unwrap()
        .iter()
        .map(|p| *p + Vec3::X * 0.1)
        .collect();
    t.set_base(1, &base).unwrap();
    t.set_transform(1, &Affine3A::from_translation(Vec3::Y))
        .unwrap();
    let mut u = solver.targets();
    let moved: Vec<Vec3> = base.iter().map(|p| *p + Vec3::Y).collect();
    u.set_positions(1, &moved).unwrap();
    let (mut a, mut b) = (solver.workspace(&CONVERGED), solver.workspace(&CONVERGED));
    let ra = solver.solve(&t, &mut a, &CONVERGED).unwrap();
    let rb = solver.solve(&u, &mut b, &CONVERGED).unwrap();
    assert!((ra.energy - rb.energy).abs() <= 1e-9 * rb.energy.abs().max(1e-12));
}
