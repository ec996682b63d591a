//! Shared pieces of the `bevy_deform` examples (each example includes this module with
//! `mod common;`): loading the bundled OBJ meshes into Bevy, a
//! clock for scripted motion, and the capture harness that CI uses to run every example under
//! Xvfb, save screenshots and check them.
//!
//! The harness does nothing unless `DEFORM_CAPTURE` names a folder. Then the example runs with a
//! fixed time step (1/30 s a frame), saves `NAME_rest.png` after `DEFORM_CAPTURE_REST` frames
//! (default 30: assets loaded, handles placed, nothing moved yet) and `NAME.png`
//! `DEFORM_CAPTURE_FRAMES` frames later (default 60), checks that the second picture is not blank
//! and differs from the first (the deformation is visible), and exits with success, or with an
//! error naming the failed check.

#![allow(dead_code)] // each example uses only some of these

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use bevy::asset::RenderAssetUsages;
use bevy::image::Image;
use bevy::mesh::{Indices, PrimitiveTopology};
use bevy::prelude::*;
use bevy::render::view::screenshot::{Screenshot, ScreenshotCaptured, save_to_disk};
use bevy::time::TimeUpdateStrategy;

/// Reads a mesh file with `deform_core` (OBJ, OFF, PLY, glTF) into a Bevy mesh with smooth
/// normals, centred on the origin and scaled to a height of `height`.
pub fn load_mesh_file(path: &str, height: f32) -> Result<Mesh, String> {
    let mesh = deform_core::io::read_mesh(path).map_err(|e| format!("{path}: {e}"))?;
    let (lo, hi) = mesh.bounding_box();
    let center = (lo + hi) * 0.5;
    let scale = height / (hi - lo).y.max(f32::MIN_POSITIVE);
    let positions: Vec<[f32; 3]> = mesh
        .positions()
        .iter()
        .map(|p| ((*p - center) * scale).to_array())
        .collect();
    let normals: Vec<[f32; 3]> = mesh.vertex_normals().iter().map(|n| n.to_array()).collect();
    let indices: Vec<u32> = mesh.triangles().iter().flatten().copied().collect();
    Ok(Mesh::new(
        PrimitiveTopology::TriangleList,
        RenderAssetUsages::default(),
    )
    .with_inserted_attribute(Mesh::ATTRIBUTE_POSITION, positions)
    .with_inserted_attribute(Mesh::ATTRIBUTE_NORMAL, normals)
    .with_inserted_indices(Indices::U32(indices)))
}

/// The path of a bundled asset (`assets/` at the repository root), wherever the example is run
/// from inside the repository.
pub fn asset_path(relative: &str) -> String {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("assets");
    root.join(relative).to_string_lossy().into_owned()
}

/// Seconds of scripted motion: real time normally; under the capture harness, 0 until the rest
/// screenshot is taken and then 1/30 s a frame, so every run deforms the same way.
#[derive(Resource, Debug, Default, Clone, Copy)]
pub struct DemoClock {
    /// Seconds since the motion started.
    pub seconds: f32,
}

/// Adds [`DemoClock`] and, when `DEFORM_CAPTURE` is set, the capture harness.
pub struct ExampleHarness {
    name: &'static str,
    /// The frame of the first picture and the frames from it to the second.
    frames: (u32, u32),
}

impl ExampleHarness {
    /// The harness for the example `name` (the screenshots' file names): the rest picture at
    /// frame 30, the deformed one 60 frames later.
    pub fn new(name: &'static str) -> Self {
        Self {
            name,
            frames: (30, 60),
        }
    }

    /// Pictures at frame `first` and `after` frames later instead (`DEFORM_CAPTURE_REST` and
    /// `DEFORM_CAPTURE_FRAMES` still override them).
    #[allow(dead_code)]
    pub fn at_frames(mut self, first: u32, after: u32) -> Self {
        self.frames = (first, after);
        self
    }
}

#[derive(Resource)]
struct Capture {
    dir: PathBuf,
    name: &'static str,
    rest_frame: u32,
    final_frame: u32,
    frame: u32,
    /// The two captured pictures, rest first.
    shots: Arc<Mutex<[Option<Image>; 2]>>,
}

impl Plugin for ExampleHarness {
    fn build(&self, app: &mut App) {
        app.init_resource::<DemoClock>();
        let Some(dir) = std::env::var_os("DEFORM_CAPTURE").map(PathBuf::from) else {
            app.add_systems(First, |time: Res<Time>, mut clock: ResMut<DemoClock>| {
                clock.seconds = time.elapsed_secs();
            });
            return;
        };
        let number = |var: &str, default: u32| {
            std::env::var(var)
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(default)
        };
        let rest_frame = number("DEFORM_CAPTURE_REST", self.frames.0);
        let final_frame = rest_frame + number("DEFORM_CAPTURE_FRAMES", self.frames.1);
        if let Err(e) = std::fs::create_dir_all(&dir) {
            panic!("DEFORM_CAPTURE: cannot create {}: {e}", dir.display());
        }
        app.insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f32(
            1.0 / 30.0,
        )))
        .insert_resource(Capture {
            dir,
            name: self.name,
            rest_frame,
            final_frame,
            frame: 0,
            shots: Default::default(),
        })
        .add_systems(Last, capture);
    }
}

fn capture(
    mut commands: Commands,
    mut cap: ResMut<Capture>,
    mut clock: ResMut<DemoClock>,
    mut exit: MessageWriter<AppExit>,
) {
    cap.frame += 1;
    if cap.frame > cap.rest_frame {
        clock.seconds += 1.0 / 30.0;
    }
    for (k, (frame, suffix)) in [(cap.rest_frame, "_rest"), (cap.final_frame, "")]
        .into_iter()
        .enumerate()
    {
        if cap.frame == frame {
            let path = cap.dir.join(format!("{}{suffix}.png", cap.name));
            let shots = cap.shots.clone();
            commands
                .spawn(Screenshot::primary_window())
                .observe(save_to_disk(path))
                .observe(move |shot: On<ScreenshotCaptured>| {
                    shots.lock().expect("not poisoned")[k] = Some(shot.image.clone());
                });
        }
    }
    let shots = cap.shots.lock().expect("not poisoned");
    if let [Some(rest), Some(last)] = &*shots {
        match check(rest, last) {
            Ok(summary) => {
                info!("{}: {summary}", cap.name);
                exit.write(AppExit::Success);
            }
            Err(e) => {
                error!("{}: {e}", cap.name);
                exit.write(AppExit::error());
            }
        }
    } else if cap.frame > cap.final_frame + 600 {
        error!("{}: the screenshots never arrived", cap.name);
        exit.write(AppExit::error());
    }
}

/// The final picture must not be blank (at least 2 % of its pixels differ from its first pixel)
/// and must differ from the rest picture (at least 0.2 % of the pixels).
fn check(rest: &Image, last: &Image) -> Result<String, String> {
    let (Some(a), Some(b)) = (&rest.data, &last.data) else {
        return Err("a screenshot has no pixel data".into());
    };
    if a.len() != b.len() || b.len() < 4 {
        return Err("the screenshots differ in size".into());
    }
    let pixels = b.len() / 4;
    let first = &b[..4];
    let not_background = b.chunks_exact(4).filter(|p| p[..3] != first[..3]).count();
    let changed = a
        .chunks_exact(4)
        .zip(b.chunks_exact(4))
        .filter(|(p, q)| p[..3].iter().zip(&q[..3]).any(|(x, y)| x.abs_diff(*y) > 8))
        .count();
    let (filled, moved) = (
        not_background as f64 / pixels as f64,
        changed as f64 / pixels as f64,
    );
    if filled < 0.02 {
        return Err(format!(
            "the picture is blank ({:.2} % of pixels differ from the background)",
            filled * 100.0
        ));
    }
    if moved < 0.002 {
        return Err(format!(
            "the deformed picture is the rest picture ({:.3} % of pixels changed)",
            moved * 100.0
        ));
    }
    Ok(format!(
        "{:.1} % of the picture drawn, {:.1} % changed by the deformation",
        filled * 100.0,
        moved * 100.0
    ))
}

/// A camera looking at the origin from `eye`, a sun, and soft ambient light.
pub fn spawn_camera_and_light(commands: &mut Commands, eye: Vec3) {
    commands.spawn((
        Camera3d::default(),
        Transform::from_translation(eye).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.spawn((
        DirectionalLight {
            illuminance: 8000.0,
            shadow_maps_enabled: false,
            ..default()
        },
        Transform::from_xyz(3.0, 6.0, 4.0).looking_at(Vec3::ZERO, Vec3::Y),
    ));
    commands.insert_resource(GlobalAmbientLight {
        brightness: 400.0,
        ..default()
    });
}
