//! Dozens of deformables at once: 48 bars share one mesh asset and one handle layout, so they
//! share one set of operators and one factorization; each further instance costs memory in
//! proportion to its vertex count. The window shows frame statistics and bytes per instance.
//!
//! `cargo run --release --features examples --example many_instances`

mod common;

use bevy::diagnostic::DiagnosticsStore;
use bevy::prelude::*;
use bevy_deform::prelude::*;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};
use common::{DemoClock, ExampleHarness, spawn_camera_and_light};

const COLUMNS: usize = 8;
const ROWS: usize = 6;

#[derive(Component)]
struct Sway(f32);

fn main() -> AppExit {
    App::new()
        .add_plugins((
            DefaultPlugins,
            EguiPlugin::default(),
            DeformPlugins,
            ExampleHarness::new("many_instances"),
        ))
        .add_systems(Startup, setup)
        .add_systems(Update, sway)
        .add_systems(EguiPrimaryContextPass, stats)
        .run()
}

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    spawn_camera_and_light(&mut commands, Vec3::new(0.0, 4.0, 11.0));
    let bar = meshes.add(
        Cylinder::new(0.15, 1.6)
            .mesh()
            .resolution(16)
            .segments(24)
            .build(),
    );
    let material = materials.add(Color::srgb(0.5, 0.7, 0.9));
    for r in 0..ROWS {
        for c in 0..COLUMNS {
            let at = Vec3::new(
                c as f32 - (COLUMNS - 1) as f32 / 2.0,
                0.0,
                r as f32 - (ROWS - 1) as f32 / 2.0,
            ) * 1.1;
            let mesh = commands
                .spawn((
                    Mesh3d(bar.clone()),
                    MeshMaterial3d(material.clone()),
                    Transform::from_translation(at),
                    Deformable::arap(ArapSettings {
                        iterations_per_frame: 3,
                        ..default()
                    }),
                ))
                .id();
            let bottom = Vec3::new(0.0, -0.8, 0.0);
            let top = Vec3::new(0.0, 0.8, 0.0);
            commands.spawn((
                DeformHandle::sphere(bottom, 0.2),
                Transform::from_translation(at + bottom),
                HandleOf(mesh),
            ));
            commands.spawn((
                DeformHandle::sphere(top, 0.2),
                Transform::from_translation(at + top),
                HandleOf(mesh),
                Sway((r * COLUMNS + c) as f32 * 0.35),
            ));
        }
    }
}

fn sway(
    clock: Res<DemoClock>,
    mut q: Query<(&mut Transform, &Sway, &HandleOf)>,
    owners: Query<&Transform, Without<Sway>>,
) {
    for (mut t, Sway(phase), owner) in &mut q {
        let Ok(base) = owners.get(owner.0) else {
            continue;
        };
        let ramp = (0.5 * clock.seconds).min(1.0);
        let s = (1.3 * clock.seconds + phase).sin() * ramp;
        t.translation = base.translation + Vec3::new(0.35 * s, 0.8, 0.2 * s * phase.cos());
        t.rotation = Quat::from_rotation_z(-0.5 * s);
    }
}

fn stats(
    mut contexts: EguiContexts,
    time: Res<Time>,
    diagnostics: Res<DiagnosticsStore>,
    deformers: Query<(&DeformableState, Option<&DeformableStats>)>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    let (mut ready, mut solve_ms, mut own, mut factor) = (0, 0.0, 0, 0);
    for (state, stats) in &deformers {
        if state.is_ready() {
            ready += 1;
        }
        solve_ms += stats.map_or(0.0, |s| s.solve_ms);
        own += state.instance_bytes();
        factor = factor.max(state.solver().shared_factor_bytes);
    }
    let count = deformers.iter().count().max(1);
    egui::Window::new("many instances").show(ctx, |ui| {
        ui.monospace(format!("deformables      {ready} ready of {count}"));
        ui.monospace(format!(
            "frame            {:6.2} ms",
            time.delta_secs() * 1e3
        ));
        ui.monospace(format!(
            "solves, summed   {solve_ms:6.2} ms (run in parallel)"
        ));
        let solvers = diagnostics
            .get(&DeformDiagnostics::SHARED_SOLVERS)
            .and_then(|d| d.value())
            .unwrap_or(0.0);
        ui.monospace(format!("factorizations   {solvers}"));
        ui.monospace(format!(
            "shared factor    {:6.1} KiB",
            factor as f64 / 1024.0
        ));
        ui.monospace(format!(
            "per instance     {:6.1} KiB",
            own as f64 / count as f64 / 1024.0
        ));
    });
    Ok(())
}
