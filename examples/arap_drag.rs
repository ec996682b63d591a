//! Direct manipulation: click the mesh to pin a region, drag to move it in the view plane, hold
//! Shift while dragging to rotate it, right-click a handle to remove it. The panel sets the
//! method, energy, iterations, tolerance, acceleration and handle radius, and shows live
//! statistics. Arrow keys orbit the camera.
//!
//! `cargo run --release --features examples --example arap_drag` (Spot and a bar from `assets/`; `--demo` plays a
//! scripted drag, as CI does).

mod common;

use std::collections::VecDeque;

use bevy::picking::mesh_picking::MeshPickingPlugin;
use bevy::prelude::*;
use bevy_deform::deform_core::glam::DMat3;
use bevy_deform::deform_core::rotation::fit_rotation;
use bevy_deform::prelude::*;
use bevy_egui::{EguiContexts, EguiPlugin, EguiPrimaryContextPass, egui};
use common::{DemoClock, ExampleHarness, asset_path, load_mesh_file};

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Model {
    Spot,
    Bar,
}

impl Model {
    fn files(self) -> (&'static str, &'static str) {
        match self {
            Model::Spot => ("meshes/spot.obj", "constraints/spot.txt"),
            Model::Bar => ("meshes/bar.obj", "constraints/bar.txt"),
        }
    }
}

#[derive(Resource)]
struct Editor {
    model: Model,
    deformable: Deformable,
    /// The ARAP settings, kept while the Poisson method is chosen.
    arap: ArapSettings,
    radius: f32,
    mesh: Option<Entity>,
    /// Rest positions of the shown mesh (mesh-local).
    rest: Vec<Vec3>,
    dragging: Option<Entity>,
    selected: Option<Entity>,
    energies: VecDeque<f64>,
    frame_ms: VecDeque<f32>,
    respawn: bool,
    demo: bool,
}

/// A handle created this frame, moved onto the deformed surface once the plugin has recorded
/// its rest placement.
#[derive(Component)]
struct PlaceNextFrame(Transform);

/// The scripted handle of the demo, and its rest placement.
#[derive(Component)]
struct DemoHandle(Vec3);

#[derive(Component)]
struct Orbit {
    yaw: f32,
    pitch: f32,
    distance: f32,
}

fn main() -> AppExit {
    // the scripted drag: with --demo, and under the capture harness unless DEFORM_INTERACTIVE is set
    let demo = std::env::args().any(|a| a == "--demo")
        || (std::env::var_os("DEFORM_CAPTURE").is_some()
            && std::env::var_os("DEFORM_INTERACTIVE").is_none());
    App::new()
        .add_plugins((
            DefaultPlugins.set(WindowPlugin {
                primary_window: Some(Window {
                    title: "bevy_deform: ARAP drag".into(),
                    resolution: (1280, 720).into(),
                    ..default()
                }),
                ..default()
            }),
            MeshPickingPlugin,
            EguiPlugin::default(),
            DeformPlugins,
            ExampleHarness::new("arap_drag"),
        ))
        .insert_resource(Editor {
            model: Model::Spot,
            deformable: Deformable::arap(ArapSettings {
                accelerate: true,
                ..default()
            }),
            arap: ArapSettings::default(),
            radius: 0.12,
            mesh: None,
            rest: Vec::new(),
            dragging: None,
            selected: None,
            energies: VecDeque::new(),
            frame_ms: VecDeque::new(),
            respawn: true,
            demo,
        })
        .add_systems(Startup, setup)
        .add_systems(EguiPrimaryContextPass, panel)
        .add_systems(
            Update,
            (
                respawn,
                place_new_handles,
                demo_motion,
                orbit_camera,
                draw_handles,
                record_stats,
            ),
        )
        .run()
}

fn setup(mut commands: Commands, mut gizmos: ResMut<GizmoConfigStore>) {
    // handles are drawn over the surface that hides their centres
    gizmos.config_mut::<DefaultGizmoConfigGroup>().0.depth_bias = -1.0;
    commands.spawn((
        Camera3d::default(),
        Orbit {
            yaw: -2.4,
            pitch: 0.25,
            distance: 3.2,
        },
        Transform::default(),
    ));
    commands.spawn((
        DirectionalLight {
            illuminance: 9000.0,
            ..default()
        },
        // from behind the camera's start, above its left shoulder
        Transform::from_xyz(-5.0, 6.0, -2.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.insert_resource(GlobalAmbientLight {
        brightness: 500.0,
        ..default()
    });
}

fn respawn(
    mut commands: Commands,
    mut editor: ResMut<Editor>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
    handles: Query<Entity, With<DeformHandle>>,
) {
    if !std::mem::take(&mut editor.respawn) {
        return;
    }
    if let Some(old) = editor.mesh.take() {
        commands.entity(old).despawn();
    }
    for h in &handles {
        commands.entity(h).despawn();
    }
    editor.dragging = None;
    editor.selected = None;
    editor.energies.clear();
    let (mesh_file, constraints_file) = editor.model.files();
    let mesh = match load_mesh_file(&asset_path(mesh_file), 1.6) {
        Ok(m) => m,
        Err(e) => {
            error!("{e}");
            return;
        }
    };
    editor.rest = match mesh.attribute(Mesh::ATTRIBUTE_POSITION) {
        Some(bevy::mesh::VertexAttributeValues::Float32x3(p)) => {
            p.iter().map(|v| Vec3::from_array(*v)).collect()
        }
        _ => Vec::new(),
    };
    let entity = commands
        .spawn((
            Mesh3d(meshes.add(mesh)),
            MeshMaterial3d(materials.add(StandardMaterial {
                base_color: Color::srgb(0.85, 0.6, 0.4),
                perceptual_roughness: 0.6,
                ..default()
            })),
            editor.deformable.clone(),
        ))
        .observe(press)
        .observe(drag)
        .observe(release)
        .observe(right_click)
        .id();
    editor.mesh = Some(entity);
    if editor.demo {
        // the bundled constraints: vertices listed at their rest position are pinned, the others
        // dragged by the scripted handle
        let (Ok(text), Ok(file)) = (
            std::fs::read_to_string(asset_path(constraints_file)),
            bevy_deform::deform_core::io::read_mesh(asset_path(mesh_file)),
        ) else {
            return;
        };
        let (mut pinned, mut moved) = (Vec::new(), Vec::new());
        for line in text.lines() {
            let t: Vec<f32> = line
                .split('#')
                .next()
                .unwrap_or("")
                .split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect();
            if let [v, x, y, z] = t[..]
                && let Some(rest) = file.positions().get(v as usize)
            {
                if rest.distance(Vec3::new(x, y, z)) < 1e-5 {
                    pinned.push(v as u32);
                } else {
                    moved.push(v as u32);
                }
            }
        }
        let centroid = |vs: &[u32]| {
            vs.iter().map(|&v| editor.rest[v as usize]).sum::<Vec3>() / vs.len().max(1) as f32
        };
        let (pc, mc) = (centroid(&pinned), centroid(&moved));
        commands.spawn((
            DeformHandle::vertices(pinned),
            Transform::from_translation(pc),
            HandleOf(entity),
        ));
        commands.spawn((
            DeformHandle::vertices(moved),
            Transform::from_translation(mc),
            HandleOf(entity),
            DemoHandle(mc),
        ));
    }
}

fn demo_motion(clock: Res<DemoClock>, mut q: Query<(&mut Transform, &DemoHandle)>) {
    for (mut t, DemoHandle(rest)) in &mut q {
        let s = clock.seconds;
        let swing = (0.8 * s).sin().min(1.0) * (s * 0.5).min(1.0);
        t.translation = *rest + Vec3::new(0.25 * swing, 0.12 * swing.abs(), 0.1 * swing);
        t.rotation = Quat::from_rotation_y(0.6 * swing) * Quat::from_rotation_x(-0.3 * swing);
    }
}

/// Current (deformed) positions of the mesh, mesh-local.
fn current_positions(meshes: &Assets<Mesh>, mesh3d: &Mesh3d) -> Vec<Vec3> {
    match meshes
        .get(&mesh3d.0)
        .and_then(|m| m.attribute(Mesh::ATTRIBUTE_POSITION))
    {
        Some(bevy::mesh::VertexAttributeValues::Float32x3(p)) => {
            p.iter().map(|v| Vec3::from_array(*v)).collect()
        }
        _ => Vec::new(),
    }
}

/// The handle whose region is under `point`, if any.
fn handle_at(
    point: Vec3,
    handles: &Query<(Entity, &Transform, &DeformHandle)>,
    radius: f32,
) -> Option<Entity> {
    handles
        .iter()
        .map(|(e, t, _)| (e, t.translation.distance(point)))
        .filter(|(_, d)| *d <= radius * 1.5)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(e, _)| e)
}

fn press(
    event: On<Pointer<Press>>,
    mut commands: Commands,
    mut editor: ResMut<Editor>,
    meshes: Res<Assets<Mesh>>,
    targets: Query<(&Mesh3d, &GlobalTransform)>,
    handles: Query<(Entity, &Transform, &DeformHandle)>,
) {
    if event.button != PointerButton::Primary {
        return;
    }
    let (Some(hit), Ok((mesh3d, global))) = (event.hit.position, targets.get(event.entity)) else {
        return;
    };
    let local = global.affine().inverse().transform_point3(hit);
    if let Some(h) = handle_at(local, &handles, editor.radius) {
        editor.dragging = Some(h);
        editor.selected = Some(h);
        return;
    }
    // a new handle on the vertices within the radius of the hit, on the deformed surface
    let current = current_positions(&meshes, mesh3d);
    let region: Vec<u32> = (0..current.len() as u32)
        .filter(|&v| current[v as usize].distance(local) <= editor.radius)
        .collect();
    if region.is_empty() || editor.rest.len() != current.len() {
        return;
    }
    let rest_c = region
        .iter()
        .map(|&v| editor.rest[v as usize])
        .sum::<Vec3>()
        / region.len() as f32;
    let now_c = region.iter().map(|&v| current[v as usize]).sum::<Vec3>() / region.len() as f32;
    // the region's rigid motion from rest to now (Kabsch), so pinning it does not snap it back
    let mut cov = DMat3::ZERO;
    for &v in &region {
        let (a, b) = (
            (current[v as usize] - now_c).as_dvec3(),
            (editor.rest[v as usize] - rest_c).as_dvec3(),
        );
        cov += DMat3::from_cols(a * b.x, a * b.y, a * b.z);
    }
    let (r, _) = fit_rotation(cov);
    let rotation = Quat::from_mat3(&r.as_mat3());
    let handle = commands
        .spawn((
            DeformHandle::vertices(region),
            Transform::from_translation(rest_c),
            HandleOf(event.entity),
            PlaceNextFrame(Transform::from_translation(now_c).with_rotation(rotation)),
        ))
        .id();
    editor.dragging = Some(handle);
    editor.selected = Some(handle);
}

fn place_new_handles(
    mut commands: Commands,
    mut q: Query<(Entity, &mut Transform, &PlaceNextFrame), Without<Camera>>,
    fresh: Query<(), Added<PlaceNextFrame>>,
) {
    for (e, mut t, place) in &mut q {
        if fresh.contains(e) {
            continue; // the plugin records the rest placement at the end of this frame
        }
        *t = place.0;
        commands.entity(e).remove::<PlaceNextFrame>();
    }
}

fn drag(
    event: On<Pointer<Drag>>,
    editor: Res<Editor>,
    keys: Res<ButtonInput<KeyCode>>,
    cameras: Query<(&Camera, &GlobalTransform)>,
    mut handles: Query<&mut Transform, With<DeformHandle>>,
) {
    let (Some(h), Ok((camera, cam_t))) = (editor.dragging, cameras.single()) else {
        return;
    };
    let Ok(mut t) = handles.get_mut(h) else {
        return;
    };
    if keys.pressed(KeyCode::ShiftLeft) || keys.pressed(KeyCode::ShiftRight) {
        let axis_view = cam_t.forward().as_vec3();
        let axis_up = cam_t.right().as_vec3();
        t.rotation = Quat::from_axis_angle(axis_view, -event.delta.x * 0.01)
            * Quat::from_axis_angle(axis_up, event.delta.y * 0.01)
            * t.rotation;
        return;
    }
    // move in the plane through the handle facing the camera
    let now = event.pointer_location.position;
    let before = now - event.delta;
    let plane = InfinitePlane3d::new(cam_t.forward());
    let point = |p: Vec2| {
        let ray = camera.viewport_to_world(cam_t, p).ok()?;
        let d = ray.intersect_plane(t.translation, plane)?;
        Some(ray.get_point(d))
    };
    if let (Some(a), Some(b)) = (point(before), point(now)) {
        t.translation += b - a;
    }
}

fn release(event: On<Pointer<Release>>, mut editor: ResMut<Editor>) {
    if event.button == PointerButton::Primary {
        editor.dragging = None;
    }
}

fn right_click(
    event: On<Pointer<Click>>,
    mut commands: Commands,
    mut editor: ResMut<Editor>,
    targets: Query<&GlobalTransform>,
    handles: Query<(Entity, &Transform, &DeformHandle)>,
) {
    if event.button != PointerButton::Secondary {
        return;
    }
    let (Some(hit), Ok(global)) = (event.hit.position, targets.get(event.entity)) else {
        return;
    };
    let local = global.affine().inverse().transform_point3(hit);
    if let Some(h) = handle_at(local, &handles, editor.radius) {
        commands.entity(h).despawn();
        if editor.selected == Some(h) {
            editor.selected = None;
        }
    }
}

fn orbit_camera(
    keys: Res<ButtonInput<KeyCode>>,
    time: Res<Time>,
    mut q: Query<(&mut Transform, &mut Orbit)>,
) {
    for (mut t, mut o) in &mut q {
        let dt = time.delta_secs();
        if keys.pressed(KeyCode::ArrowLeft) {
            o.yaw -= dt;
        }
        if keys.pressed(KeyCode::ArrowRight) {
            o.yaw += dt;
        }
        if keys.pressed(KeyCode::ArrowUp) {
            o.pitch = (o.pitch + dt).min(1.4);
        }
        if keys.pressed(KeyCode::ArrowDown) {
            o.pitch = (o.pitch - dt).max(-1.4);
        }
        let eye = Vec3::new(
            o.distance * o.pitch.cos() * o.yaw.sin(),
            o.distance * o.pitch.sin(),
            o.distance * o.pitch.cos() * o.yaw.cos(),
        );
        *t = Transform::from_translation(eye).looking_at(Vec3::ZERO, Vec3::Y);
    }
}

fn draw_handles(
    mut gizmos: Gizmos,
    editor: Res<Editor>,
    handles: Query<(Entity, &GlobalTransform), With<DeformHandle>>,
    states: Query<&DeformableState>,
) {
    let state = editor.mesh.and_then(|m| states.get(m).ok());
    for (e, g) in &handles {
        // grey until the solver takes the pin up (a few frames after the click)
        let color = if !state.is_some_and(|s| s.is_handle_in_use(e)) {
            Color::srgb(0.55, 0.55, 0.55)
        } else if editor.selected == Some(e) {
            Color::srgb(1.0, 0.85, 0.1)
        } else {
            Color::srgb(0.2, 0.8, 1.0)
        };
        let (_, rotation, translation) = g.to_scale_rotation_translation();
        gizmos.sphere(Isometry3d::new(translation, rotation), editor.radius, color);
        gizmos.axes(*g, editor.radius * 1.2);
    }
}

fn record_stats(time: Res<Time>, mut editor: ResMut<Editor>, stats: Query<&DeformableStats>) {
    let Some(mesh) = editor.mesh else {
        return;
    };
    let energy = stats.get(mesh).map(|s| s.energy).unwrap_or(0.0);
    editor.energies.push_back(energy);
    editor.frame_ms.push_back(time.delta_secs() * 1e3);
    while editor.energies.len() > 240 {
        editor.energies.pop_front();
    }
    while editor.frame_ms.len() > 60 {
        editor.frame_ms.pop_front();
    }
}

fn panel(
    mut contexts: EguiContexts,
    mut editor: ResMut<Editor>,
    mut commands: Commands,
    stats: Query<&DeformableStats>,
    states: Query<&DeformableState>,
    handles: Query<Entity, With<DeformHandle>>,
    mut deformables: Query<&mut Deformable>,
) -> Result {
    let ctx = contexts.ctx_mut()?;
    let mut changed = false;
    egui::Window::new("bevy_deform")
        .default_width(270.0)
        .default_pos([8.0, 8.0])
        .show(ctx, |ui| {
        ui.heading("bevy_deform");
        ui.label("Click: pin a region · drag: move it · Shift-drag: rotate · right-click: remove · arrows: orbit");
        ui.separator();
        let mut model = editor.model;
        ui.horizontal(|ui| {
            ui.selectable_value(&mut model, Model::Spot, "Spot");
            ui.selectable_value(&mut model, Model::Bar, "Bar");
        });
        if model != editor.model {
            editor.model = model;
            editor.respawn = true;
        }
        let editor = &mut *editor;
        let method = &mut editor.deformable.method;
        // the ARAP settings are kept while Poisson is chosen, to come back to
        if let DeformMethod::Arap(settings) = method {
            editor.arap = *settings;
        }
        let mut arap = matches!(method, DeformMethod::Arap(_));
        ui.horizontal(|ui| {
            changed |= ui.selectable_value(&mut arap, true, "ARAP").changed();
            changed |= ui.selectable_value(&mut arap, false, "Poisson").changed();
        });
        *method = if arap { DeformMethod::Arap(editor.arap) } else { DeformMethod::Poisson };
        let mut off = ArapSettings::default();
        let d = match method {
            DeformMethod::Arap(settings) => settings,
            DeformMethod::Poisson | DeformMethod::Subspace(_) => &mut off,
        };
        ui.add_enabled_ui(arap, |ui| {
            egui::ComboBox::from_label("energy")
                .selected_text(match d.energy {
                    DeformEnergy::Spokes => "spokes",
                    DeformEnergy::SpokesAndRims => "spokes and rims",
                    DeformEnergy::SmoothRotations { .. } => "smooth rotations",
                })
                .show_ui(ui, |ui| {
                    changed |= ui.selectable_value(&mut d.energy, DeformEnergy::Spokes, "spokes").changed();
                    changed |= ui
                        .selectable_value(&mut d.energy, DeformEnergy::SpokesAndRims, "spokes and rims")
                        .changed();
                    changed |= ui
                        .selectable_value(&mut d.energy, DeformEnergy::SmoothRotations { alpha: 0.02 }, "smooth rotations")
                        .changed();
                });
            changed |= ui
                .add(egui::Slider::new(&mut d.iterations_per_frame, 1..=30).text("iterations / frame"))
                .changed();
            changed |= ui
                .add(egui::Slider::new(&mut d.tolerance, 1e-7..=1e-2).logarithmic(true).text("tolerance"))
                .changed();
            changed |= ui.checkbox(&mut d.accelerate, "accelerate (L-BFGS)").changed();
        });
        ui.add(egui::Slider::new(&mut editor.radius, 0.03..=0.4).text("handle radius"));
        ui.horizontal(|ui| {
            if ui.button("Reset").clicked() {
                editor.respawn = true;
            }
            if ui.button("Remove selected").clicked()
                && let Some(h) = editor.selected.take()
            {
                commands.entity(h).despawn();
            }
            if ui.button("Clear handles").clicked() {
                for h in &handles {
                    commands.entity(h).despawn();
                }
                editor.selected = None;
            }
        });
        ui.separator();
        let s = editor.mesh.and_then(|m| stats.get(m).ok()).copied().unwrap_or_default();
        let frame = editor.frame_ms.iter().sum::<f32>() / editor.frame_ms.len().max(1) as f32;
        ui.monospace(format!("frame      {frame:7.2} ms"));
        ui.monospace(format!("solve      {:7.2} ms", s.solve_ms));
        ui.monospace(format!("iterations {:7}", s.iterations));
        ui.monospace(format!("energy     {:10.4e}", s.energy));
        ui.monospace(format!("vertices   {:7}", s.solver_vertices));
        ui.monospace(format!("handles    {:7}", handles.iter().count()));
        // a handle pinned or removed is taken up through the factor in use, with no
        // refactorization, while it changes the factor's set by a few hundred vertices at most
        // (and its correction reads at most an eighth of the factor; on a small mesh a
        // refactorization is as quick); once the correction is half full, the set is factorized
        // for itself in the background
        if let Some(state) = editor.mesh.and_then(|m| states.get(m).ok()) {
            ui.monospace(format!(
                "after factor {:3} held, {:3} freed",
                state.solver().held_after_factorization,
                state.solver().freed_after_factorization
            ));
            ui.monospace(format!(
                "correction {:8.0} % full",
                100.0 * state.solver().correction_load
            ));
        }
        ui.label("energy, last 240 frames");
        let (response, painter) = ui.allocate_painter(egui::vec2(ui.available_width(), 80.0), egui::Sense::hover());
        let rect = response.rect;
        painter.rect_filled(rect, 2.0, egui::Color32::from_gray(30));
        let max = editor.energies.iter().copied().fold(0.0f64, f64::max).max(1e-12);
        let n = editor.energies.len().max(2);
        let points: Vec<egui::Pos2> = editor
            .energies
            .iter()
            .enumerate()
            .map(|(i, e)| {
                egui::pos2(
                    rect.left() + rect.width() * i as f32 / (n - 1) as f32,
                    rect.bottom() - rect.height() * (*e / max) as f32,
                )
            })
            .collect();
        painter.add(egui::Shape::line(points, egui::Stroke::new(1.5, egui::Color32::LIGHT_GREEN)));
    });
    if changed
        && let Some(mesh) = editor.mesh
        && let Ok(mut d) = deformables.get_mut(mesh)
    {
        *d = editor.deformable.clone();
    }
    Ok(())
}
