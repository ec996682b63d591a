//! Shape interpolation in Bevy: one bar, three poses (rest, bent a quarter turn, twisted a full
//! turn), blended with a slider per pose (from −0.5 to 1.5, so past the poses: extrapolation).
//! Left to right: linear blending (what morph targets do), Poisson shape interpolation, the
//! dihedral-angle method within its per-frame iterations, and the dihedral method's reduced model
//! (built in the background once; the dihedral blend stands in until then); each bar's method can
//! be switched in the panel.
//!
//! `cargo run --release --features examples --example pose_blend`

mod common;

use bevy::mesh::VertexAttributeValues;
use bevy::prelude::*;
use bevy_deform::prelude::*;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};
use common::{DemoClock, ExampleHarness, spawn_camera_and_light};

#[derive(Resource)]
struct Weights {
    values: Vec<f32>,
    scripted: bool,
}

fn main() -> AppExit {
    App::new()
        .add_plugins((
            DefaultPlugins,
            EguiPlugin::default(),
            DeformPlugins,
            ExampleHarness::new("pose_blend"),
        ))
        .insert_resource(Weights {
            values: vec![0.0, 0.0],
            scripted: std::env::var_os("DEFORM_CAPTURE").is_some(),
        })
        .add_systems(Startup, setup)
        .add_systems(Update, (script, apply_weights))
        .add_systems(EguiPrimaryContextPass, panel)
        .run()
}

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut sets: ResMut<Assets<PoseSet>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    spawn_camera_and_light(&mut commands, Vec3::new(0.0, 0.6, 7.5));
    // a square-ish bar (8 sides) so that twisting shows
    let mesh = Cylinder::new(0.3, 2.4)
        .mesh()
        .resolution(8)
        .segments(24)
        .build();
    let Some(VertexAttributeValues::Float32x3(p)) = mesh.attribute(Mesh::ATTRIBUTE_POSITION) else {
        return;
    };
    let rest: Vec<Vec3> = p.iter().map(|v| Vec3::from_array(*v)).collect();
    // bent: a quarter circle in the x-y plane, the bottom fixed
    let bent: Vec<Vec3> = rest
        .iter()
        .map(|p| {
            let t = (p.y + 1.2) / 2.4; // 0 at the bottom, 1 at the top
            let angle = std::f32::consts::FRAC_PI_2 * t;
            let radius = 2.4 / std::f32::consts::FRAC_PI_2;
            let center = Vec3::new(radius, -1.2, 0.0);
            let r = radius - p.x;
            center + Vec3::new(-r * angle.cos(), r * angle.sin(), p.z)
        })
        .collect();
    // twisted: a full turn about the axis at the top
    let twisted: Vec<Vec3> = rest
        .iter()
        .map(|p| Quat::from_rotation_y(std::f32::consts::TAU * (p.y + 1.2) / 2.4) * *p)
        .collect();
    let set = sets.add(PoseSet {
        poses: vec![rest, bent, twisted],
    });
    let mesh = meshes.add(mesh);
    for (x, method, color) in [
        (-3.3, BlendMethod::Linear, Color::srgb(0.85, 0.45, 0.4)),
        (-1.1, BlendMethod::Poisson, Color::srgb(0.4, 0.7, 0.9)),
        (1.1, BlendMethod::Dihedral, Color::srgb(0.5, 0.8, 0.45)),
        (3.3, BlendMethod::Reduced, Color::srgb(0.85, 0.75, 0.4)),
    ] {
        commands.spawn((
            Mesh3d(mesh.clone()),
            MeshMaterial3d(materials.add(color)),
            Transform::from_xyz(x, 0.0, 0.0),
            PoseBlend::new(set.clone(), vec![0.0; 3]).with_method(method),
        ));
    }
}

/// Under the capture harness: the bend and the twist fade in together.
fn script(clock: Res<DemoClock>, mut weights: ResMut<Weights>) {
    if weights.scripted {
        let s = (0.5 * clock.seconds).min(1.0);
        weights.values = vec![0.5 * s, 0.5 * s];
    }
}

fn apply_weights(weights: Res<Weights>, mut blends: Query<&mut PoseBlend>) {
    if !weights.is_changed() {
        return;
    }
    for mut b in &mut blends {
        // pose 0 (rest) is the reference and takes what the others leave
        b.weights = std::iter::once(0.0)
            .chain(weights.values.iter().copied())
            .collect();
    }
}

fn panel(
    mut contexts: EguiContexts,
    mut weights: ResMut<Weights>,
    mut blends: Query<(&Transform, &mut PoseBlend, &PoseBlendState)>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    egui::Window::new("pose blend")
        .default_pos([8.0, 8.0])
        .show(ctx, |ui| {
            ui.label("bars left to right (linear is what morph targets do):");
            let w = weights.bypass_change_detection();
            let mut changed = false;
            for (name, value) in ["bend", "twist"].iter().zip(w.values.iter_mut()) {
                changed |= ui
                    .add(egui::Slider::new(value, -0.5..=1.5).text(*name))
                    .changed();
            }
            if changed {
                w.scripted = false;
                weights.set_changed();
            }
            let mut bars: Vec<(f32, Mut<PoseBlend>, &PoseBlendState)> = blends
                .iter_mut()
                .map(|(t, b, s)| (t.translation.x, b, s))
                .collect();
            bars.sort_by(|a, b| a.0.total_cmp(&b.0));
            for (k, (_, blend, state)) in bars.iter_mut().enumerate() {
                ui.horizontal(|ui| {
                    ui.label(
                        ["first", "second", "third", "fourth"]
                            .get(k)
                            .copied()
                            .unwrap_or("bar"),
                    );
                    for (label, method) in [
                        ("linear", BlendMethod::Linear),
                        ("Poisson", BlendMethod::Poisson),
                        ("dihedral", BlendMethod::Dihedral),
                        ("reduced", BlendMethod::Reduced),
                    ] {
                        if ui.radio(blend.method == method, label).clicked() {
                            blend.method = method;
                        }
                    }
                    if blend.method == BlendMethod::Reduced {
                        match state.reduced_report() {
                            Some(r) => ui.label(format!(
                                "{:.2} ms, reduced model",
                                r.time.as_secs_f64() * 1e3
                            )),
                            None => ui.label("building the reduced model"),
                        };
                    } else if let Some(r) = state
                        .dihedral_report()
                        .filter(|_| blend.method == BlendMethod::Dihedral)
                    {
                        let ms = (r.setup + r.frame_solve + r.positions + r.placement)
                            .as_secs_f64()
                            * 1e3;
                        ui.label(format!("{ms:.1} ms, {} CG iterations", r.iterations));
                    }
                });
            }
        });
    Ok(())
}
