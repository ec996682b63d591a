//! The plugin's own cost, in a headless app (`cargo bench --bench plugin`):
//!
//! 1. a 20k-vertex mesh with two moving handles at 4 iterations per frame: frame time against
//!    the core solver's time for those iterations (`DeformStats::solve_ms`); the difference is
//!    the plugin's own cost (reading targets, writing positions and normals back);
//! 2. adding a handle to a 50k-vertex mesh: the longest frame after the addition against the
//!    median frame (the refactorization runs on the async compute pool).

use std::time::{Duration, Instant};

use bevy::mesh::MeshPlugin;
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use bevy_deform::prelude::*;

fn headless_app() -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin::default(),
        MeshPlugin,
        TransformPlugin,
        DeformPlugins,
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
    // wait for precomputation
    for _ in 0..2000 {
        app.update();
        if app
            .world()
            .get::<DeformStats>(e)
            .is_some_and(|s| s.solver_vertices > 0 && s.iterations > 0)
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
    (e, top)
}

fn main() {
    // 1. overhead at 20k vertices, 4 iterations a frame
    let mut app = headless_app();
    let (e, top) = spawn(&mut app, 20_000, 4);
    let vertices = app
        .world()
        .get::<DeformStats>(e)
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
        solve.push(app.world().get::<DeformStats>(e).unwrap().solve_ms as f64);
    }
    let (f, s) = (
        median(&mut frame[40..].to_vec()),
        median(&mut solve[40..].to_vec()),
    );
    println!(
        "20k mesh ({vertices} solver vertices), 4 iterations/frame: median frame {f:.2} ms, core solve {s:.2} ms, ratio {:.2}",
        f / s
    );

    // 2. adding a handle to a 50k-vertex mesh
    let mut app = headless_app();
    let (e, top) = spawn(&mut app, 50_000, 2);
    let mut frames = Vec::new();
    for k in 0..60 {
        app.world_mut()
            .get_mut::<Transform>(top)
            .unwrap()
            .translation
            .x = 0.3 * (k as f32 / 30.0).sin();
        let clock = Instant::now();
        app.update();
        frames.push(clock.elapsed().as_secs_f64() * 1e3);
    }
    let base = median(&mut frames.clone());
    app.world_mut().spawn((
        DeformHandle::sphere(Vec3::new(0.25, 0.0, 0.0), 0.15),
        Transform::from_xyz(0.25, 0.0, 0.0),
        HandleOf(e),
    ));
    let mut after = Vec::new();
    for k in 0..120 {
        app.world_mut()
            .get_mut::<Transform>(top)
            .unwrap()
            .translation
            .x = 0.3 * ((60 + k) as f32 / 30.0).sin();
        let clock = Instant::now();
        app.update();
        after.push(clock.elapsed().as_secs_f64() * 1e3);
    }
    let worst = after.iter().copied().fold(0.0, f64::max);
    let slow: Vec<String> = after
        .iter()
        .enumerate()
        .filter(|(_, t)| **t > 1.5 * base)
        .map(|(k, t)| format!("frame {k}: {t:.1} ms"))
        .collect();
    println!("frames over 1.5x the median after the addition: {slow:?}");
    println!(
        "50k mesh, adding a handle: median frame {base:.2} ms, longest frame after the addition {worst:.2} ms, ratio {:.2}",
        worst / base
    );
}
