//! The plugin's own cost, in a headless app (`cargo bench --bench plugin`):
//!
//! 1. a 20k-vertex mesh with two moving handles at 4 iterations per frame: frame time against
//!    the core solver's time for those iterations (`DeformableStats::solve_ms`); the difference is
//!    the plugin's own cost (reading targets, writing positions and normals back);
//! 2. a handle added to a 50k-vertex mesh and taken away again, eight times (one of about 1100
//!    vertices, refactorized; one of 16, held through the factor in use; and that one in the
//!    set from the start, taken away and put back, freed through the factor in use): each time
//!    the longest frame while the new solver is built on the async compute pool (and the one
//!    that takes it up) against the median frame without one; and, as the machine's own
//!    spread, how many frames over 1.25x the median there are with and without a refactorization,
//!    with how many of them had the process's threads waiting for a core (Linux's scheduler
//!    statistics) at least as long as the frame ran over the median;
//!    and twelve small handles added one after another, with and without their corrections
//!    refactorized (`DeformSettings::refactorize_correction_at`): the frames until each is in
//!    use, and through what; and, as the machine's own spread, the core's solve of a 50k-vertex
//!    bar alone, with no Bevy and no change (how many of its frames take over 1.25x the median);
//!    `DEFORM_BENCH_FRAMES=1` prints each frame;
//! 3. a skinned 20k-vertex mesh (two joints, handles glued to them): the plugin's per-frame time
//!    (its system sets, timed from inside the schedule) with moving handles against the same
//!    mesh without a skin, and with the skeleton animated but no handle moving relative to its
//!    joint;
//! 4. 100 deformables of 5k vertices swaying under a shared frame budget of 8 ms, against each
//!    running its own 4 iterations; and the same crowd in a subspace (`DeformMethod::Subspace`,
//!    played by a skin of its own), every deformable solved every frame, with what a frame
//!    writes counted.
//!
//! 5. (with `--features examples`) the whole frame with Bevy's render world (headless, on any
//!    adapter wgpu finds, a software Vulkan one included): 1 mesh of 80k vertices and 100 of 5k,
//!    swaying at 4 iterations a frame, uploaded directly (`DeformSettings::direct_upload`, with
//!    the `render` feature) and through the asset, against the same scene held still. The render world's extra time while the
//!    meshes change is what their extraction and upload cost; the plugin's share (its sets plus
//!    that extra) is compared with the core solve's time (`DeformableStats::solve_ms`).
//!
//! `cargo bench --bench plugin -- 2 3` runs only the cases named;
//! `DEFORM_BENCH_COMPUTE_THREADS=N` gives Bevy's compute pool at least N threads.

use std::time::{Duration, Instant};

use bevy::ecs::schedule::SingleThreadedExecutor;
use bevy::mesh::skinning::{SkinnedMesh, SkinnedMeshInverseBindposes};
use bevy::mesh::{MeshPlugin, VertexAttributeValues};
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use bevy_deform::prelude::*;

fn headless_app() -> App {
    headless_app_with(DeformPlugin::default())
}

fn headless_app_with(deform: DeformPlugin) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin::default(),
        MeshPlugin,
        TransformPlugin,
        DeformPlugins.set(deform),
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f32(
        1.0 / 60.0,
    )));
    app.finish();
    app.cleanup();
    app
}

/// A cylinder of about `n` vertices along y, height 2.
fn cylinder(n: u32) -> Mesh {
    let resolution = 64;
    let segments = (n / (resolution + 1)).max(2);
    Cylinder::new(0.25, 2.0)
        .mesh()
        .resolution(resolution)
        .segments(segments)
        .build()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn spawn(app: &mut App, vertices: u32, iterations: u32) -> (Entity, Entity) {
    let (e, top) = spawn_unready(app, vertices, iterations);
    wait_solving(app, e, top);
    (e, top)
}

/// [`spawn`] without waiting for it to be ready.
fn spawn_unready(app: &mut App, vertices: u32, iterations: u32) -> (Entity, Entity) {
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(cylinder(vertices));
    let e = app
        .world_mut()
        .spawn((
            Mesh3d(mesh),
            Deformable::arap(ArapSettings {
                iterations_per_frame: iterations,
                tolerance: 0.0,
                ..default()
            }),
        ))
        .id();
    app.world_mut().spawn((
        DeformHandle::sphere(Vec3::new(0.0, -1.0, 0.0), 0.3),
        Transform::from_xyz(0.0, -1.0, 0.0),
        HandleOf(e),
    ));
    let top = app
        .world_mut()
        .spawn((
            DeformHandle::sphere(Vec3::new(0.0, 1.0, 0.0), 0.3),
            Transform::from_xyz(0.0, 1.0, 0.0),
            HandleOf(e),
        ))
        .id();
    (e, top)
}

/// Runs frames, nudging `top`, until deformable `e` is ready, not rebuilding and solving.
fn wait_solving(app: &mut App, e: Entity, top: Entity) {
    for _ in 0..5000 {
        app.update();
        let ready = app
            .world()
            .get::<DeformableState>(e)
            .is_some_and(|s| s.is_ready() && !s.is_rebuilding());
        if ready
            && app
                .world()
                .get::<DeformableStats>(e)
                .is_some_and(|s| s.iterations > 0)
        {
            break;
        }
        app.world_mut()
            .get_mut::<Transform>(top)
            .unwrap()
            .translation
            .x = 0.01;
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The time the plugin's system sets take in a frame, timed from inside the schedule; `solve_ms`
/// the `Solve` set's alone.
#[derive(Resource, Default)]
struct PluginClock {
    start: Option<Instant>,
    ms: f64,
    solve_start: Option<Instant>,
    solve_ms: f64,
}

fn timed_app() -> App {
    timed_app_with(DeformPlugin::default())
}

fn timed_app_with(deform: DeformPlugin) -> App {
    let mut app = headless_app_with(deform);
    app.init_resource::<PluginClock>();
    add_plugin_clock(&mut app);
    app
}

/// The systems that fill `PluginClock`.
fn add_plugin_clock(app: &mut App) {
    app.add_systems(
        PostUpdate,
        (
            (|mut c: ResMut<PluginClock>| c.start = Some(Instant::now()))
                .after(TransformSystems::Propagate)
                .before(DeformSystems::Prepare),
            (|mut c: ResMut<PluginClock>| {
                c.ms = c.start.map_or(0.0, |s| s.elapsed().as_secs_f64() * 1e3);
            })
            .after(DeformSystems::Writeback),
            (|mut c: ResMut<PluginClock>| c.solve_start = Some(Instant::now()))
                .after(DeformSystems::SyncHandles)
                .before(DeformSystems::Solve),
            (|mut c: ResMut<PluginClock>| {
                c.solve_ms = c
                    .solve_start
                    .map_or(0.0, |s| s.elapsed().as_secs_f64() * 1e3);
            })
            .after(DeformSystems::Solve)
            .before(DeformSystems::Writeback),
        ),
    );
}

/// A 20k-vertex cylinder, skinned to two joints (bottom end and top end, weights blending with
/// height) or not, with a hard handle at each end (glued to the joints when skinned); returns
/// (deformable, top handle, root joint).
fn spawn_skinned(app: &mut App, skinned: bool) -> (Entity, Entity, Entity) {
    let mut mesh = cylinder(20_000);
    let Some(VertexAttributeValues::Float32x3(p)) = mesh.attribute(Mesh::ATTRIBUTE_POSITION) else {
        unreachable!()
    };
    let weights: Vec<[f32; 4]> = p
        .iter()
        .map(|v| {
            let t = ((v[1] + 1.0) / 2.0).clamp(0.0, 1.0);
            [1.0 - t, t, 0.0, 0.0]
        })
        .collect();
    let joints = vec![[0u16, 1, 0, 0]; weights.len()];
    let world = app.world_mut();
    let root = world.spawn(Transform::from_translation(-Vec3::Y)).id();
    let tip = world
        .spawn((Transform::from_xyz(0.0, 2.0, 0.0), ChildOf(root)))
        .id();
    let deformable = world.spawn((
        Deformable::arap(ArapSettings {
            iterations_per_frame: 4,
            tolerance: 0.0,
            ..default()
        }),
        Transform::default(),
    ));
    if skinned {
        mesh.insert_attribute(
            Mesh::ATTRIBUTE_JOINT_INDEX,
            VertexAttributeValues::Uint16x4(joints),
        );
        mesh.insert_attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT, weights);
        let _ = mesh.generate_skinned_mesh_bounds();
    }
    let e = deformable.id();
    let mesh = world.resource_mut::<Assets<Mesh>>().add(mesh);
    world.entity_mut(e).insert(Mesh3d(mesh));
    if skinned {
        let bindposes = world
            .resource_mut::<Assets<SkinnedMeshInverseBindposes>>()
            .add(SkinnedMeshInverseBindposes::from(vec![
                Mat4::from_translation(Vec3::Y),
                Mat4::from_translation(-Vec3::Y),
            ]));
        world.entity_mut(e).insert(SkinnedMesh {
            inverse_bindposes: bindposes,
            joints: vec![root, tip],
        });
    }
    let (bottom_at, top_at) = if skinned {
        (Transform::default(), Transform::default())
    } else {
        (
            Transform::from_translation(-Vec3::Y),
            Transform::from_translation(Vec3::Y),
        )
    };
    let bottom = world
        .spawn((DeformHandle::sphere(-Vec3::Y, 0.3), bottom_at, HandleOf(e)))
        .id();
    let top = world
        .spawn((DeformHandle::sphere(Vec3::Y, 0.3), top_at, HandleOf(e)))
        .id();
    if skinned {
        world.entity_mut(bottom).insert(ChildOf(root));
        world.entity_mut(top).insert(ChildOf(tip));
    }
    wait_solving(app, e, top);
    (e, top, root)
}

/// `n` deformables of `vertices` vertices on one mesh asset (so that they share operators and
/// factorization), 4 iterations a frame each, a handle at each end; returns (deformables, top
/// handles) once all are ready.
fn spawn_crowd(app: &mut App, n: usize, vertices: u32) -> (Vec<Entity>, Vec<Entity>) {
    let arap = Deformable::arap(ArapSettings {
        iterations_per_frame: 4,
        ..default()
    });
    spawn_crowd_of(app, n, vertices, arap)
}

/// [`spawn_crowd`] with `deformable` on each.
fn spawn_crowd_of(
    app: &mut App,
    n: usize,
    vertices: u32,
    deformable: Deformable,
) -> (Vec<Entity>, Vec<Entity>) {
    let mesh = app
        .world_mut()
        .resource_mut::<Assets<Mesh>>()
        .add(cylinder(vertices));
    let (mut bodies, mut tops) = (Vec::new(), Vec::new());
    for i in 0..n {
        let world = app.world_mut();
        let e = world
            .spawn((
                Mesh3d(mesh.clone()),
                deformable.clone(),
                Transform::from_xyz((i % 10) as f32, 0.0, (i / 10) as f32),
            ))
            .id();
        world.spawn((
            DeformHandle::sphere(-Vec3::Y, 0.3),
            Transform::from_translation(-Vec3::Y),
            HandleOf(e),
            ChildOf(e),
        ));
        let top = world
            .spawn((
                DeformHandle::sphere(Vec3::Y, 0.3),
                Transform::from_translation(Vec3::Y),
                HandleOf(e),
                ChildOf(e),
            ))
            .id();
        bodies.push(e);
        tops.push(top);
    }
    for _ in 0..20_000 {
        app.update();
        let world = app.world();
        if bodies.iter().all(|&e| {
            world
                .get::<DeformableState>(e)
                .is_some_and(|s| s.is_ready() && !s.is_rebuilding())
        }) {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    (bodies, tops)
}

/// Median plugin time over `frames` frames, after `step(app, frame)` each.
fn plugin_ms(app: &mut App, frames: usize, mut step: impl FnMut(&mut App, usize)) -> f64 {
    let mut times = Vec::new();
    for k in 0..frames {
        step(app, k);
        app.update();
        times.push(app.world().resource::<PluginClock>().ms);
    }
    median(&mut times[frames / 4..].to_vec())
}

/// `cargo bench --bench plugin [-- CASE ...]`: every case, or the numbered ones.
fn main() {
    let chosen: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    // DEFORM_BENCH_COMPUTE_THREADS=N: Bevy's compute pool with at least N threads for every app
    // of the run (Bevy's default leaves it one on a 2-core machine, the other two pools taking
    // a thread each); the pools are the process's, made once
    if let Some(n) = std::env::var("DEFORM_BENCH_COMPUTE_THREADS")
        .ok()
        .and_then(|s| s.parse::<usize>().ok())
    {
        let mut options = bevy::app::TaskPoolOptions::default();
        options.compute.min_threads = n;
        options.create_default_pools();
        println!("Bevy's compute pool: at least {n} threads");
    }
    let cases: [fn(); 5] = [overhead, handle_set_changed, skinned, crowd, render];
    #[cfg(not(feature = "examples"))]
    fn render() {
        println!("case 5 renders: run it with `--features examples`");
    }
    for (k, case) in cases.iter().enumerate() {
        if chosen.is_empty() || chosen.iter().any(|c| *c == (k + 1).to_string()) {
            case();
        }
    }
}

/// 1. A 20k-vertex mesh, two moving handles, 4 iterations a frame.
fn overhead() {
    // 1. overhead at 20k vertices, 4 iterations a frame
    let mut app = headless_app();
    let (e, top) = spawn(&mut app, 20_000, 4);
    let vertices = app
        .world()
        .get::<DeformableStats>(e)
        .map_or(0, |s| s.solver_vertices);
    let (mut frame, mut solve) = (Vec::new(), Vec::new());
    for k in 0..240 {
        let t = k as f32 / 60.0;
        {
            let mut tr = app.world_mut().get_mut::<Transform>(top).unwrap();
            tr.translation.x = 0.4 * t.sin();
            tr.rotation = Quat::from_rotation_z(0.5 * t.sin());
        }
        let clock = Instant::now();
        app.update();
        frame.push(clock.elapsed().as_secs_f64() * 1e3);
        solve.push(app.world().get::<DeformableStats>(e).unwrap().solve_ms as f64);
    }
    let (f, s) = (
        median(&mut frame[40..].to_vec()),
        median(&mut solve[40..].to_vec()),
    );
    println!(
        "20k mesh ({vertices} solver vertices), 4 iterations/frame: median frame {f:.2} ms, core solve {s:.2} ms, ratio {:.2}",
        f / s
    );
}

/// Case 2's top handle, swaying across in frame `frame`.
fn sway_top(app: &mut App, top: Entity, frame: usize) {
    let mut transform = app.world_mut().get_mut::<Transform>(top).unwrap();
    transform.translation.x = 0.3 * (frame as f32 / 30.0).sin();
}

/// Case 2, a handle added to a 50k-vertex mesh while it deforms and taken away again: one of
/// about 1100 vertices, which is refactorized, then one of 16, which is held through the factor
/// in use (`ArapSolver::with_handles`); and that small one in the set from the start, taken away
/// (freed through the factor in use) and put back. Then small handles added in turn, and the
/// core's solve alone as the machine's own spread.
fn handle_set_changed() {
    for (radius, what, from_start) in [
        (0.15, "a handle of", false),
        (0.02, "a small handle of", false),
        (0.02, "a small handle of the starting set,", true),
    ] {
        handle_set_changed_with(radius, what, from_start);
    }
    for at in [None, Some(0.5)] {
        patches_added_in_turn(at);
    }
    core_solve_spread();
}

/// 2, last: the machine's own spread, with no Bevy, no handle change and nothing beside it:
/// `deform_core`'s solve of a 50k-vertex bar, 2 iterations a frame on every core as the case's
/// frames run them, 600 frames after 60 to warm up; how many take over 1.25x their median.
fn core_solve_spread() {
    use bevy_deform::deform_core::arap::{
        ArapOperators, ArapOptions, ArapParams, ArapSolver, Handle as CoreHandle,
    };
    use bevy_deform::deform_core::glam::{Affine3A as CoreAffine, Vec3 as CoreVec3};
    use bevy_deform::deform_core::linalg::Parallelism;
    use std::sync::Arc;
    let mesh = bevy_deform::deform_core::shapes::box_bar_with_vertices(50_000);
    let (lo, hi) = mesh.bounding_box();
    let p = mesh.positions();
    let end = |near: f32| -> Vec<u32> {
        (0..p.len() as u32)
            .filter(|&v| (p[v as usize].z - near).abs() < 0.1)
            .collect()
    };
    let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default()).unwrap());
    let handles = [CoreHandle::hard(end(lo.z)), CoreHandle::hard(end(hi.z))];
    let solver = ArapSolver::new(ops, &handles, Parallelism::Sequential).unwrap();
    let params = ArapParams {
        max_iterations: 2,
        tolerance: 0.0,
        parallelism: Parallelism::available(),
        ..Default::default()
    };
    let (mut workspace, mut targets) = (solver.workspace(&params), solver.targets());
    let mut x = mesh.positions().to_vec();
    let mut ms = Vec::new();
    for frame in 0..660 {
        let shift = CoreVec3::new(0.3 * (frame as f32 / 30.0).sin(), 0.0, 0.0);
        targets
            .set_transform(1, &CoreAffine::from_translation(shift))
            .unwrap();
        let clock = Instant::now();
        solver
            .solve(&targets, &mut x, &mut workspace, &params)
            .unwrap();
        if frame >= 60 {
            ms.push(clock.elapsed().as_secs_f64() * 1e3);
        }
    }
    let base = median(&mut ms.clone());
    let over = ms.iter().filter(|&&m| m > 1.25 * base).count();
    let longest = ms.iter().copied().fold(0.0, f64::max) / base;
    println!(
        "the core's solve alone (50k-vertex bar, 2 iterations a frame, no Bevy, no change): \
         median {base:.2} ms; {over} of {} over 1.25x ({:.1} %), the longest {longest:.2}x",
        ms.len(),
        100.0 * over as f64 / ms.len() as f64
    );
}

/// 2, fourth run: twelve small handles added to a 50k-vertex mesh one after another, 40 frames
/// apart, none taken away, with the corrections refactorized at `at`
/// ([`DeformSettings::refactorize_correction_at`]): how many frames each takes to be in use, and
/// through what.
fn patches_added_in_turn(at: Option<f32>) {
    let mut app = headless_app();
    let (e, top) = spawn_unready(&mut app, 50_000, 2);
    wait_solving(&mut app, e, top);
    app.world_mut()
        .resource_mut::<DeformSettings>()
        .refactorize_correction_at = at;
    let mut frame = 0usize;
    let mut run_frame = |app: &mut App| {
        sway_top(app, top, frame);
        frame += 1;
        let clock = Instant::now();
        app.update();
        clock.elapsed().as_secs_f64() * 1e3
    };
    for _ in 0..60 {
        run_frame(&mut app);
    }
    let trace = std::env::var_os("DEFORM_BENCH_FRAMES").is_some();
    let (mut in_use, mut how) = (Vec::new(), Vec::new());
    let (mut steady, mut building) = (Vec::new(), Vec::new());
    for n in 0..12 {
        // around the side and up the bar
        let angle = n as f32 * 2.4;
        let at = Vec3::new(
            0.25 * angle.cos(),
            -0.6 + 0.1 * n as f32,
            0.25 * angle.sin(),
        );
        let patch = app
            .world_mut()
            .spawn((
                DeformHandle::sphere(at, 0.02),
                Transform::from_translation(at),
                HandleOf(e),
            ))
            .id();
        let mut frames = None;
        for k in 1..=40 {
            let ms = run_frame(&mut app);
            let state = app.world().get::<DeformableState>(e).unwrap();
            if state.is_rebuilding() {
                building.push(ms);
            } else {
                steady.push(ms);
            }
            if trace {
                let stats = app.world().get::<DeformableStats>(e).unwrap();
                eprintln!(
                    "patch {n}, frame {k}: {ms:.1} ms, {} iterations, solve {:.1} ms{}",
                    stats.iterations,
                    stats.solve_ms,
                    if state.is_rebuilding() {
                        " (building)"
                    } else {
                        ""
                    }
                );
            }
            if frames.is_none() && state.is_handle_in_use(patch) {
                frames = Some(k);
                let through = state.solver().held_after_factorization > 0;
                how.push(if through {
                    format!("held, load {:.2}", state.solver().correction_load)
                } else {
                    "factorized".to_string()
                });
            }
        }
        in_use.push(frames);
    }
    let base = median(&mut steady.clone());
    let over = |v: &[f64]| v.iter().filter(|&&ms| ms > 1.25 * base).count();
    let longest = building.iter().copied().fold(0.0, f64::max) / base;
    println!(
        "50k mesh, twelve small handles (radius 0.02) added one after another, 40 frames apart, \
         corrections refactorized at {at:?}: median frame without a build {base:.2} ms; frames \
         until each is in use {in_use:?}; through {how:?}; frames over 1.25x: {} of {} while a \
         solver is built (the longest {longest:.2}x), {} of {} without one",
        over(&building),
        building.len(),
        over(&steady),
        steady.len()
    );
}

fn handle_set_changed_with(radius: f32, what: &str, from_start: bool) {
    // 2. a handle added to a 50k-vertex mesh and taken away again, eight times
    let mut app = headless_app();
    let (e, top) = spawn_unready(&mut app, 50_000, 2);
    let small = |app: &mut App, y: f32| {
        app.world_mut()
            .spawn((
                DeformHandle::sphere(Vec3::new(0.25, y, 0.0), radius),
                Transform::from_xyz(0.25, y, 0.0),
                HandleOf(e),
            ))
            .id()
    };
    // (in the set the first factorization is computed for)
    let mut added = from_start.then(|| small(&mut app, 0.0));
    wait_solving(&mut app, e, top);
    let trace = std::env::var_os("DEFORM_BENCH_FRAMES").is_some();
    let mut frame = 0usize;
    let mut run_frame = |app: &mut App| {
        sway_top(app, top, frame);
        frame += 1;
        let waited = cpu_wait_ms();
        let clock = Instant::now();
        app.update();
        let ms = clock.elapsed().as_secs_f64() * 1e3;
        // a thread that ended during the frame takes its wait with it
        let waited = waited.zip(cpu_wait_ms()).map(|(a, b)| (b - a).max(0.0));
        (ms, waited)
    };
    // the frames without a build (the machine's own spread), and per change of the handle set
    // the frames while its refactorization ran and the one that took the new factor up
    let mut steady: Vec<(f64, Option<f64>)> = (0..60).map(|_| run_frame(&mut app)).collect();
    let mut changes: Vec<Vec<(f64, Option<f64>)>> = Vec::new();
    // changes taken up through the factor in use with a correction, and the most vertices so
    let mut corrected = (0, 0);
    for n in 0..8 {
        match added.take() {
            None => {
                // (put back where it was when it was in the set from the start)
                let y = if from_start {
                    0.0
                } else {
                    [0.0f32, 0.5, -0.5, 0.25][n / 2 % 4]
                };
                added = Some(small(&mut app, y));
            }
            Some(handle) => {
                app.world_mut().despawn(handle);
            }
        }
        let (mut during, mut rebuilding) = (Vec::new(), true);
        for k in 0..40 {
            let kind = if rebuilding {
                // this frame runs beside the factorization, or takes the new factor up
                "change"
            } else if k >= during.len() + 2 {
                "steady"
            } else {
                // the first two frames after it still catch the shape up
                "catching-up"
            };
            let (ms, waited) = run_frame(&mut app);
            match kind {
                "change" => during.push((ms, waited)),
                "steady" => steady.push((ms, waited)),
                _ => {}
            }
            if trace {
                let stats = app.world().get::<DeformableStats>(e).unwrap();
                eprintln!(
                    "change {n}, frame {k}: {ms:.1} ms, {} iterations, solve {:.1} ms, waited for a core {:.1} ms{}",
                    stats.iterations,
                    stats.solve_ms,
                    waited.unwrap_or(f64::NAN),
                    if rebuilding { " (during)" } else { "" }
                );
            }
            rebuilding &= app
                .world()
                .get::<DeformableState>(e)
                .unwrap()
                .is_rebuilding();
        }
        let state = app.world().get::<DeformableState>(e).unwrap();
        let through =
            state.solver().held_after_factorization + state.solver().freed_after_factorization;
        corrected.0 += usize::from(through > 0);
        corrected.1 = corrected.1.max(through);
        changes.push(during);
    }
    let mut all: Vec<f64> = steady.iter().map(|f| f.0).collect();
    let base = median(&mut all);
    let during: Vec<(f64, Option<f64>)> = changes.iter().flatten().copied().collect();
    // frames over 1.25x, and of them those whose threads waited for a core at least as long as
    // the frame ran over the median: slowed by the cores being taken, not by the work
    let over = |v: &[(f64, Option<f64>)]| {
        let over: Vec<_> = v.iter().filter(|f| f.0 > 1.25 * base).collect();
        let waited = over
            .iter()
            .filter(|f| f.1.is_some_and(|w| w >= f.0 - base))
            .count();
        if v.iter().any(|f| f.1.is_none()) {
            // no scheduler statistics on this system
            return format!("{} of {}", over.len(), v.len());
        }
        format!(
            "{} of {} ({waited} of them waited for a core that long)",
            over.len(),
            v.len()
        )
    };
    let worst: Vec<f64> = changes
        .iter()
        .map(|d| d.iter().map(|f| f.0).fold(0.0, f64::max) / base)
        .collect();
    let p95 = |v: &[(f64, Option<f64>)]| {
        let mut v: Vec<f64> = v.iter().map(|f| f.0).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() * 95 / 100] / base
    };
    println!(
        "50k mesh, {what} radius {radius} {}, 8 times ({} of 8 changes taken up through the factor in use with a correction, up to {} vertices so): median frame without a build {base:.2} ms; frames until each new solver was taken up {:?}; the longest frame of each build {worst:.2?}x; frames over 1.25x: {} during a build, {} without one; 95th percentile {:.2}x during, {:.2}x without",
        if from_start {
            "taken away and put back"
        } else {
            "added and taken away"
        },
        corrected.0,
        corrected.1,
        changes.iter().map(Vec::len).collect::<Vec<_>>(),
        over(&during),
        over(&steady),
        p95(&during),
        p95(&steady)
    );
}

/// The time this process's threads have spent ready to run but waiting for a core (Linux's
/// per-thread scheduler statistics), in ms: while they wait, the cores are taken, by other
/// processes or by more of its own threads than there are cores. `None` where the statistics
/// cannot be read.
fn cpu_wait_ms() -> Option<f64> {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let Ok(stat) = std::fs::read_to_string(task.path().join("schedstat")) else {
            // a thread that ended since the folder was listed
            continue;
        };
        ns += stat.split_whitespace().nth(1)?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-6)
}

fn skinned() {
    // 3. skinned against unskinned, moving handles; then the skeleton animated, handles at rest
    let moving = |top: Entity| {
        move |app: &mut App, k: usize| {
            let t = k as f32 / 60.0;
            let mut tr = app.world_mut().get_mut::<Transform>(top).unwrap();
            tr.translation.x = 0.01 + 0.3 * t.sin();
        }
    };
    let mut plain = timed_app();
    let (_, top, _) = spawn_skinned(&mut plain, false);
    let mut skinned = timed_app();
    let (e, skinned_top, root) = spawn_skinned(&mut skinned, true);
    let (mut ratios, mut plain_ms, mut skinned_ms) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..3 {
        // frame by frame in turn, so that the machine's load falls on both alike
        let (mut p, mut s) = (Vec::new(), Vec::new());
        let (move_plain, move_skinned) = (moving(top), moving(skinned_top));
        for k in 0..160 {
            p.push(plugin_ms(&mut plain, 1, |app, _| move_plain(app, k)));
            s.push(plugin_ms(&mut skinned, 1, |app, _| move_skinned(app, k)));
        }
        let (p, s) = (median(&mut p[40..]), median(&mut s[40..]));
        plain_ms.push(p);
        skinned_ms.push(s);
        ratios.push(s / p);
    }
    println!(
        "skinned 20k mesh, moving handles: plugin {skinned_ms:.2?} ms against {plain_ms:.2?} ms without a skin, ratios {ratios:.3?}"
    );
    // hold the handles still relative to their joints, let the solve converge (with the default
    // tolerance: at 0 it never stops), then animate
    skinned.world_mut().get_mut::<Deformable>(e).unwrap().method =
        DeformMethod::Arap(ArapSettings {
            iterations_per_frame: 4,
            ..default()
        });
    let at = skinned
        .world()
        .get::<Transform>(skinned_top)
        .unwrap()
        .translation;
    for _ in 0..600 {
        skinned.update();
        if skinned
            .world()
            .get::<DeformableStats>(e)
            .unwrap()
            .iterations
            == 0
        {
            break;
        }
    }
    let animate = |app: &mut App, k: usize| {
        let t = k as f32 / 60.0;
        let mut r = app.world_mut().get_mut::<Transform>(root).unwrap();
        r.rotation = Quat::from_rotation_y(t) * Quat::from_rotation_z(0.3 * t.sin());
        r.translation = Vec3::new(t.sin(), -1.0, 0.0);
    };
    let still = plugin_ms(&mut skinned, 240, animate);
    let iterations = skinned
        .world()
        .get::<DeformableStats>(e)
        .unwrap()
        .iterations;
    // the same frames with the systems run one after another on this thread: the plugin's own
    // CPU time, without the multi-threaded executor's cost of handing each system to a thread
    skinned.edit_schedule(PostUpdate, |s| {
        s.set_executor(SingleThreadedExecutor::new());
    });
    let own = plugin_ms(&mut skinned, 240, |app, k| animate(app, 240 + k));
    // an app with the plugins and no deformable: what dispatching their systems costs alone
    let mut empty = timed_app();
    let dispatch = plugin_ms(&mut empty, 240, |_, _| {});
    println!(
        "skinned 20k mesh, skeleton animated, handles still relative to their joints (top at {at:?}), {iterations} iterations in the last frame: plugin {own:.4} ms a frame of its systems' own time (single-threaded executor); {still:.4} ms between the schedule points under the multi-threaded executor, against {dispatch:.4} ms with no deformable"
    );
}

/// 4. Many characters under a shared frame budget.
fn crowd() {
    // 4. many characters: 100 deformables of 5k vertices swaying, with a shared frame budget and
    // without one (each its own 4 iterations), frame by frame in turn
    let budget = 8.0;
    let crowd = DeformPlugin::default().with_parallel_local_step(false);
    let mut budgeted = timed_app_with(crowd.clone().with_frame_budget_ms(budget));
    let (bodies, tops) = spawn_crowd(&mut budgeted, 100, 5_000);
    let mut free = timed_app_with(crowd);
    let (free_bodies, free_tops) = spawn_crowd(&mut free, 100, 5_000);
    let totals = |app: &App, bodies: &[Entity]| {
        bodies
            .iter()
            .fold((0u32, 0u32, 0.0f64), |(it, wait, energy), &e| {
                let s = app.world().get::<DeformableStats>(e).unwrap();
                (
                    it + s.iterations,
                    wait.max(s.waiting_frames),
                    energy + s.energy,
                )
            })
    };
    let (mut spans, mut free_spans, mut dealt, mut ratios, mut solves) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut longest_wait = 0;
    for k in 0..200 {
        spans.push(plugin_ms(&mut budgeted, 1, |app, _| sway(app, &tops, k)));
        free_spans.push(plugin_ms(&mut free, 1, |app, _| sway(app, &free_tops, k)));
        let (iterations, wait, energy) = totals(&budgeted, &bodies);
        let (_, _, free_energy) = totals(&free, &free_bodies);
        if k >= 50 {
            solves.push(budgeted.world().resource::<PluginClock>().solve_ms);
            dealt.push(iterations as f64);
            ratios.push(energy / free_energy);
            longest_wait = longest_wait.max(wait);
        }
    }
    let spans = &mut spans[50..];
    spans.sort_by(f64::total_cmp);
    let (median_span, p95, worst) = (
        spans[spans.len() / 2],
        spans[spans.len() * 95 / 100],
        spans[spans.len() - 1],
    );
    println!(
        "100 deformables of 5k vertices, swaying: frame_budget_ms {budget}: the Solve set median {:.2} ms; the plugin median {median_span:.2} ms, 95th percentile {p95:.2} ms, longest {worst:.2} ms; {:.0} iterations a frame (median), longest wait {longest_wait} frames, energy {:.2}x that of 4 iterations each; without a budget (4 iterations each) {:.2} ms",
        median(&mut solves),
        median(&mut dealt),
        median(&mut ratios),
        median(&mut free_spans[50..])
    );
    crowd_in_a_subspace();
}

/// 4, beside: the same crowd in a subspace (`DeformMethod::Subspace`, 16 transforms, 64
/// clusters, 2 iterations a frame each, no budget), every deformable solved every frame; what a
/// frame writes (mesh assets changed, joint transforms written) counted.
fn crowd_in_a_subspace() {
    let subspace = Deformable::subspace(SubspaceSettings {
        functions: 16,
        clusters: 64,
        iterations_per_frame: 2,
        tolerance: 0.0,
        ..default()
    });
    let mut app = timed_app_with(DeformPlugin::default().with_parallel_local_step(false));
    app.init_resource::<MeshEdits>()
        .add_systems(Last, count_mesh_edits);
    let (bodies, tops) = spawn_crowd_of(&mut app, 100, 5_000, subspace);
    let (mut spans, mut solves, mut iterations, mut edits) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for k in 0..200 {
        let span = plugin_ms(&mut app, 1, |app, _| sway(app, &tops, k));
        if k >= 50 {
            spans.push(span);
            solves.push(app.world().resource::<PluginClock>().solve_ms);
            let least = bodies
                .iter()
                .map(|&e| app.world().get::<DeformableStats>(e).unwrap().iterations)
                .min()
                .unwrap_or(0);
            iterations.push(f64::from(least));
            edits.push(std::mem::take(&mut app.world_mut().resource_mut::<MeshEdits>().0) as f64);
        }
    }
    let joints: usize = bodies
        .iter()
        .filter_map(|&e| app.world().get::<SkinnedMesh>(e))
        .map(|s| s.joints.len())
        .sum();
    spans.sort_by(f64::total_cmp);
    println!(
        "100 deformables of 5k vertices, swaying, in a subspace (16 transforms, 64 clusters, 2 iterations each, no budget): the plugin median {:.2} ms, 95th percentile {:.2} ms, longest {:.2} ms; the Solve set median {:.2} ms; the fewest iterations any deformable ran {:.0} (median over frames); mesh assets changed a frame {:.0}; {joints} joint transforms a frame ({} bytes as 4x4 matrices)",
        spans[spans.len() / 2],
        spans[spans.len() * 95 / 100],
        spans[spans.len() - 1],
        median(&mut solves),
        median(&mut iterations),
        median(&mut edits),
        joints * 64
    );
}

/// Mesh assets changed since it was last read (`AssetEvent::Modified`).
#[derive(Resource, Default)]
struct MeshEdits(usize);

fn count_mesh_edits(mut events: MessageReader<AssetEvent<Mesh>>, mut edits: ResMut<MeshEdits>) {
    edits.0 += events
        .read()
        .filter(|e| matches!(e, AssetEvent::Modified { .. }))
        .count();
}

#[cfg(feature = "examples")]
/// An app with Bevy's renderer and no window, rendering synchronously inside `update` (so that a
/// frame's render-world time can be read), with `DeformClock` around the plugin's sets and the
/// end of the main world's frame.
fn render_app() -> App {
    let mut app = App::new();
    app.add_plugins((
        DefaultPlugins
            .set(WindowPlugin {
                primary_window: None,
                exit_condition: bevy::window::ExitCondition::DontExit,
                close_when_requested: false,
                ..default()
            })
            .disable::<bevy::winit::WinitPlugin>()
            .disable::<bevy::log::LogPlugin>()
            .disable::<bevy::render::pipelined_rendering::PipelinedRenderingPlugin>(),
        DeformPlugins,
    ))
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f32(
        1.0 / 60.0,
    )));
    while app.plugins_state() == bevy::app::PluginsState::Adding {
        bevy::tasks::tick_global_task_pools_on_main_thread();
    }
    app.finish();
    app.cleanup();
    app.init_resource::<PluginClock>()
        .init_resource::<MainDone>()
        .add_systems(Last, |mut done: ResMut<MainDone>| {
            done.0 = Some(Instant::now())
        });
    add_plugin_clock(&mut app);
    app
}

/// When the main world's frame ended (the render world's extraction and rendering follow).
#[cfg(feature = "examples")]
#[derive(Resource, Default)]
struct MainDone(Option<Instant>);

/// Frame `k` of the crowd's sway: each top handle along x, out of phase with the others.
fn sway(app: &mut App, tops: &[Entity], k: usize) {
    for (i, &top) in tops.iter().enumerate() {
        let t = k as f32 / 60.0 + i as f32 * 0.37;
        app.world_mut()
            .get_mut::<Transform>(top)
            .unwrap()
            .translation
            .x = 0.3 * t.sin();
    }
}

#[cfg(feature = "examples")]
/// [`spawn_crowd`] in a render app: `count` deformables of `vertices` vertices, their shapes
/// uploaded directly or through the asset (`DeformSettings::direct_upload`).
fn render_scene(
    count: usize,
    vertices: u32,
    direct_upload: bool,
) -> (App, Vec<Entity>, Vec<Entity>) {
    let mut app = render_app();
    app.world_mut()
        .resource_mut::<DeformSettings>()
        .direct_upload = direct_upload;
    let (bodies, tops) = spawn_crowd(&mut app, count, vertices);
    (app, bodies, tops)
}

#[cfg(feature = "examples")]
/// One frame of a render app: (render world ms, the plugin's sets ms, the Solve set ms, the core
/// solves' ms summed over the deformables).
fn render_frame(app: &mut App, bodies: &[Entity]) -> [f64; 4] {
    app.update();
    let end = Instant::now();
    let world = app.world();
    let render_ms = world
        .resource::<MainDone>()
        .0
        .map_or(0.0, |t| (end - t).as_secs_f64() * 1e3);
    let clock = world.resource::<PluginClock>();
    let core: f64 = bodies
        .iter()
        .map(|&e| world.get::<DeformableStats>(e).unwrap().solve_ms as f64)
        .sum();
    [render_ms, clock.ms, clock.solve_ms, core]
}

#[cfg(feature = "examples")]
/// Case 5: the render world's time with the meshes changing every frame, uploaded directly and
/// through the asset, against the same scene held still (its shapes settled: nothing written,
/// nothing uploaded), frame by frame in turn.
fn render() {
    if !cfg!(feature = "render") {
        println!(
            "(without the `render` feature both moving scenes upload through the asset: \
             `cargo bench --bench plugin --features render -- 5`)"
        );
    }
    for (count, vertices) in [(1usize, 80_000u32), (100, 5_000)] {
        let (mut direct, bodies, tops) = render_scene(count, vertices, true);
        let (mut asset, asset_bodies, asset_tops) = render_scene(count, vertices, false);
        let (mut still, still_bodies, _) = render_scene(count, vertices, true);
        let adapter = direct
            .world()
            .get_resource::<bevy::render::renderer::RenderAdapterInfo>()
            .map_or_else(|| "no adapter".to_string(), |a| a.name.clone());
        let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..150 {
            sway(&mut direct, &tops, k);
            sway(&mut asset, &asset_tops, k);
            let (x, y, z) = (
                render_frame(&mut direct, &bodies),
                render_frame(&mut asset, &asset_bodies),
                render_frame(&mut still, &still_bodies),
            );
            if k >= 30 {
                a.push(x);
                b.push(y);
                c.push(z);
            }
        }
        let column =
            |v: &[[f64; 4]], k: usize| median(&mut v.iter().map(|s| s[k]).collect::<Vec<_>>());
        let render_still = column(&c, 0);
        println!(
            "{count} x {vertices} vertices ({adapter}): render world held still {render_still:.2} ms a frame (plugin {:.3} ms)",
            column(&c, 1)
        );
        for (name, v) in [("direct upload", &a), ("through the asset", &b)] {
            let render_moving = column(v, 0);
            let (plugin, solve_set, core) = (column(v, 1), column(v, 2), column(v, 3));
            let upload = render_moving - render_still;
            // with one deformable the core solve is its own time; with many, solved in
            // parallel, the Solve set's span is theirs
            let solve = if count == 1 { core } else { solve_set };
            println!(
                "  {name}: render world {render_moving:.2} ms while the meshes change: extraction and upload {upload:.2} ms; the plugin's sets {plugin:.2} ms (the Solve set {solve_set:.2} ms, core solves {core:.2} ms summed); plugin + upload {:.2} ms, {:.2}x the core solve",
                plugin + upload,
                (plugin + upload) / solve,
            );
        }
    }
}
