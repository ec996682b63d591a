//! The per-frame solve, a subspace solve with its outputs, and a reduced pose blend allocate nothing once their workspace exists and
//! a first solve has run: single-threaded, and on two threads inside the rayon pool (from outside
//! it, handing work to the pool may allocate inside rayon's scheduler).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Arc;

use deform_core::arap::{
    Acceleration, ArapEnergy, ArapOperators, ArapOptions, ArapParams, ArapSolver, Handle,
    InitialGuess,
};
use deform_core::glam::{Quat, Vec3};
use deform_core::linalg::Parallelism;

/// The system allocator, counting the allocations of each thread that asks to be counted, per
/// thread (the tests run side by side, and the harness's threads allocate at times of their own).
struct Counting;

thread_local! {
    static COUNTED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    static ALLOCATIONS: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

fn count() {
    if COUNTED.with(|c| c.get()) {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
    }
}

/// This thread's allocations since it asked to be counted.
fn allocations() -> usize {
    ALLOCATIONS.with(|n| n.get())
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn solve_allocates_nothing() {
    COUNTED.with(|c| c.set(true));
    let mesh = deform_core::shapes::box_bar(6, 4);
    let n = mesh.vertex_count() as u32;
    let bottom: Vec<u32> = (0..n)
        .filter(|&v| mesh.positions()[v as usize].z < 0.01)
        .collect();
    let top: Vec<u32> = (0..n)
        .filter(|&v| mesh.positions()[v as usize].z > 3.99)
        .collect();
    for energy in [
        ArapEnergy::Spokes,
        ArapEnergy::SpokesAndRims,
        ArapEnergy::SmoothRotations { alpha: 0.02 },
    ] {
        let ops = Arc::new(
            ArapOperators::new(
                &mesh,
                ArapOptions {
                    energy,
                    ..Default::default()
                },
            )
            .unwrap(),
        );
        let solver = ArapSolver::new(
            ops,
            &[Handle::hard(bottom.clone()), Handle::soft(top.clone(), 5.0)],
            Parallelism::Sequential,
        )
        .unwrap();
        for (acceleration, initial_guess) in [
            (None, InitialGuess::Positions),
            (
                Some(Acceleration::Anderson { history: 4 }),
                InitialGuess::Positions,
            ),
            (
                Some(Acceleration::DEFAULT),
                InitialGuess::PropagatedRotations,
            ),
        ] {
            let params = ArapParams {
                max_iterations: 6,
                tolerance: 0.0,
                acceleration,
                initial_guess,
                ..Default::default()
            };
            let mut ws = solver.workspace(&params);
            let mut targets = solver.targets();
            let mut x = mesh.positions().to_vec();
            // one warm-up frame: libraries may initialise process-wide state on first use
            solver.solve(&targets, &mut x, &mut ws, &params).unwrap();
            let before = allocations();
            for frame in 0..5 {
                let angle = 0.3 * frame as f32;
                targets
                    .set_rigid(
                        1,
                        Quat::from_rotation_z(angle),
                        Vec3::new(0.5, 0.5, 4.0),
                        Vec3::ZERO,
                    )
                    .unwrap();
                solver.solve(&targets, &mut x, &mut ws, &params).unwrap();
            }
            let after = allocations();
            assert_eq!(
                after,
                before,
                "{energy:?} {acceleration:?}: {} allocations in 5 frames",
                after - before
            );
        }
    }
}

/// On two threads, with a factor large enough to be split into halves, a solve run inside the
/// rayon pool allocates nothing on the thread that runs it, and neither does one with a handle
/// added to the set after factorization, or one taken away.
#[test]
fn a_two_thread_solve_with_a_split_factor_allocates_nothing() {
    let mesh = deform_core::shapes::box_bar_with_vertices(20_000);
    let (lo, hi) = mesh.bounding_box();
    let ends = |f: fn(f32) -> bool| -> Vec<u32> {
        (0..mesh.vertex_count() as u32)
            .filter(|&v| f((mesh.positions()[v as usize].z - lo.z) / (hi.z - lo.z)))
            .collect()
    };
    let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default()).unwrap());
    let two = [
        Handle::hard(ends(|s| s < 0.05)),
        Handle::hard(ends(|s| s > 0.95)),
    ];
    let solver = ArapSolver::new(ops, &two, Parallelism::Sequential).unwrap();
    // and a handle added to it, held through its factor with the correction
    let mut middle: Vec<u32> = (0..mesh.vertex_count() as u32).collect();
    let off_middle =
        |v: &u32| ((mesh.positions()[*v as usize].z - lo.z) / (hi.z - lo.z) - 0.5).abs();
    middle.sort_by(|a, b| off_middle(a).total_cmp(&off_middle(b)));
    middle.truncate(16);
    let three = [two[0].clone(), two[1].clone(), Handle::hard(middle)];
    let added = solver
        .with_handles(&three, Parallelism::Sequential)
        .unwrap();
    assert!(added.shares_factor_with(&solver));
    // and the handle taken away from a factor that holds it, freed through the correction
    let own = ArapSolver::new(solver.operators().clone(), &three, Parallelism::Sequential).unwrap();
    let freed = own.with_handles(&two, Parallelism::Sequential).unwrap();
    assert!(freed.shares_factor_with(&own));
    assert_eq!(freed.freed_after_factorization(), 16);
    let params = ArapParams {
        max_iterations: 3,
        tolerance: 0.0,
        parallelism: Parallelism::Rayon(0),
        ..Default::default()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    for solver in [&solver, &added, &freed] {
        let (before, after) = pool.install(|| {
            let mut ws = solver.workspace(&params);
            let mut targets = solver.targets();
            let mut x = mesh.positions().to_vec();
            solver.solve(&targets, &mut x, &mut ws, &params).unwrap();
            COUNTED.with(|c| c.set(true));
            let before = allocations();
            for frame in 0..4 {
                targets
                    .set_rigid(
                        1,
                        Quat::from_rotation_z(0.2 * frame as f32),
                        Vec3::new(0.5, 0.5, hi.z),
                        Vec3::ZERO,
                    )
                    .unwrap();
                solver.solve(&targets, &mut x, &mut ws, &params).unwrap();
            }
            let after = allocations();
            COUNTED.with(|c| c.set(false));
            (before, after)
        });
        assert_eq!(after, before, "{} allocations in 4 frames", after - before);
    }
}

/// A reduced pose blend, with and without refinement, allocates nothing once its workspace has
/// blended once.
#[test]
fn a_reduced_blend_allocates_nothing() {
    use deform_core::interpolation::{
        PoseInterpolator, ReducedInterpolator, ReducedOptions, ReducedParams,
    };
    COUNTED.with(|c| c.set(true));
    let mesh = deform_core::shapes::box_bar(3, 4);
    let twisted: Vec<Vec3> = mesh
        .positions()
        .iter()
        .map(|p| Quat::from_rotation_z(p.z) * *p)
        .collect();
    let poses = vec![mesh.positions().to_vec(), twisted];
    let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
    let reduced = ReducedInterpolator::new(&interp, &ReducedOptions::default()).unwrap();
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    for refinement_iterations in [0, 5] {
        let params = ReducedParams {
            refinement_iterations,
            ..Default::default()
        };
        let mut ws = reduced.workspace();
        reduced
            .blend(&[0.0, 0.2], &params, &mut out, &mut ws)
            .unwrap();
        let before = allocations();
        for frame in 0..5 {
            let w = 0.3 + 0.15 * frame as f64;
            reduced
                .blend(&[0.0, w], &params, &mut out, &mut ws)
                .unwrap();
        }
        let after = allocations();
        assert_eq!(after, before, "{refinement_iterations} refinements");
    }
}

/// A subspace solve, frame after frame, and reading its transforms and positions into the
/// caller's buffers, allocate nothing once the workspace exists.
#[test]
fn a_subspace_solve_allocates_nothing() {
    use deform_core::arap::subspace::{SubspaceParams, SubspaceSettings, SubspaceSolver};
    COUNTED.with(|c| c.set(true));
    let mesh = deform_core::shapes::box_bar(6, 4);
    let n = mesh.vertex_count() as u32;
    let bottom: Vec<u32> = (0..n)
        .filter(|&v| mesh.positions()[v as usize].z < 0.01)
        .collect();
    let top: Vec<u32> = (0..n)
        .filter(|&v| mesh.positions()[v as usize].z > 3.99)
        .collect();
    let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default()).unwrap());
    let handles = [Handle::hard(bottom), Handle::soft(top, 5.0)];
    let settings = SubspaceSettings {
        functions: 12,
        clusters: 30,
        ..Default::default()
    };
    let solver = SubspaceSolver::for_handles(&mesh, ops, &handles, &settings).unwrap();
    let params = SubspaceParams {
        max_iterations: 6,
        tolerance: 0.0,
    };
    let mut ws = solver.workspace(&params);
    let mut targets = solver.targets();
    let mut transforms = vec![deform_core::glam::Affine3A::IDENTITY; solver.function_count()];
    let mut x = mesh.positions().to_vec();
    solver.solve(&targets, &mut ws, &params).unwrap();
    let before = allocations();
    for frame in 0..5 {
        let angle = 0.3 * frame as f32;
        targets
            .set_rigid(
                1,
                Quat::from_rotation_z(angle),
                Vec3::new(0.5, 0.5, 4.0),
                Vec3::ZERO,
            )
            .unwrap();
        solver.solve(&targets, &mut ws, &params).unwrap();
        solver.transforms(&ws, &mut transforms).unwrap();
        solver.positions(&ws, &mut x).unwrap();
    }
    let after = allocations();
    assert_eq!(after, before, "{} allocations in 5 frames", after - before);
    assert_eq!(ws.energies().len(), 7);
}
