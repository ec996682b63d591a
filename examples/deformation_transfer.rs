//! Deformation transfer (Sumner & Popović 2004) in Bevy: Spot (left) steps through three poses
//! made for it (a nod, a twist along the body, a sag of the back); a different character with the
//! same connectivity, a humped, broader Spot (right), plays the same poses carried over by their
//! per-triangle deformation gradients (`deform_core::transfer`), computed once at start-up and
//! played back with `PoseBlend`. For characters with other connectivity, the poses are carried
//! through a marker-driven correspondence, at build time: `deform transfer --markers` or a
//! `.transfer` recipe (see the README).
//!
//! `cargo run --release --features examples --example deformation_transfer`

mod common;

use bevy::mesh::VertexAttributeValues;
use bevy::prelude::*;
use bevy_deform::prelude::*;
use common::{DemoClock, ExampleHarness, asset_path, load_mesh_file, spawn_camera_and_light};
use deform_core::transfer::DeformationTransfer;

/// Seconds per pose.
const STEP: f32 = 1.5;

fn main() -> AppExit {
    App::new()
        .add_plugins((
            DefaultPlugins,
            DeformPlugins,
            ExampleHarness::new("deformation_transfer"),
        ))
        .add_systems(Startup, setup)
        .add_systems(Update, step_through_poses)
        .run()
}

fn positions(mesh: &Mesh) -> Vec<Vec3> {
    match mesh.attribute(Mesh::ATTRIBUTE_POSITION) {
        Some(VertexAttributeValues::Float32x3(p)) => {
            p.iter().map(|v| Vec3::from_array(*v)).collect()
        }
        _ => Vec::new(),
    }
}

fn triangles(mesh: &Mesh) -> Vec<[u32; 3]> {
    let Some(indices) = mesh.indices() else {
        return Vec::new();
    };
    let flat: Vec<u32> = indices.iter().map(|i| i as u32).collect();
    flat.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect()
}

/// Three poses of the character at `rest` (centred, its long axis `x`): the front end nods, the
/// body twists along its length, the back sags.
fn poses_of(rest: &[Vec3]) -> Vec<Vec<Vec3>> {
    let (lo, hi) = rest
        .iter()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), p| {
            (a.min(*p), b.max(*p))
        });
    let length = hi.x - lo.x;
    let along = |p: &Vec3| (p.x - lo.x) / length; // 0 at the back, 1 at the front
    let smooth = |t: f32| t * t * (3.0 - 2.0 * t);
    let neck = Vec3::new(lo.x + 0.7 * length, hi.y - 0.3 * (hi.y - lo.y), 0.0);
    let nod = rest
        .iter()
        .map(|p| {
            let w = smooth(((along(p) - 0.6) / 0.25).clamp(0.0, 1.0));
            neck + Quat::from_rotation_z(-0.7 * w) * (*p - neck)
        })
        .collect();
    let twist = rest
        .iter()
        .map(|p| Quat::from_rotation_x(1.2 * (along(p) - 0.5)) * *p)
        .collect();
    let sag = rest
        .iter()
        .map(|p| {
            let t = 2.0 * along(p) - 1.0;
            *p + Vec3::new(0.0, -0.25 * length * (1.0 - t * t), 0.0)
        })
        .collect();
    vec![nod, twist, sag]
}

/// The other character: broader, with a hump on its back.
fn humped(rest: &[Vec3]) -> Vec<Vec3> {
    let (lo, hi) = rest
        .iter()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(a, b), p| {
            (a.min(*p), b.max(*p))
        });
    rest.iter()
        .map(|p| {
            let t = (p.x - lo.x) / (hi.x - lo.x);
            let up = ((p.y - lo.y) / (hi.y - lo.y)).clamp(0.0, 1.0);
            let hump = 0.35 * (hi.y - lo.y) * (-((t - 0.4) / 0.18).powi(2)).exp() * up * up;
            Vec3::new(p.x, p.y + hump, p.z * 1.35)
        })
        .collect()
}

fn setup(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut sets: ResMut<Assets<PoseSet>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    spawn_camera_and_light(&mut commands, Vec3::new(0.0, 0.8, 3.4));
    let spot = match load_mesh_file(&asset_path("meshes/spot.obj"), 1.0) {
        Ok(m) => m,
        Err(e) => {
            error!("{e}");
            return;
        }
    };
    let tris = triangles(&spot);
    // Spot looks along −z: turn it to look along +x, so that the two stand side by side
    let turn = Quat::from_rotation_y(-std::f32::consts::FRAC_PI_2);
    let rest: Vec<Vec3> = positions(&spot).iter().map(|p| turn * *p).collect();
    let source_poses = poses_of(&rest);
    let target_rest = humped(&rest);
    let (Ok(source), Ok(target)) = (
        deform_core::TriMesh::new(rest.clone(), tris.clone()),
        deform_core::TriMesh::new(target_rest.clone(), tris.clone()),
    ) else {
        error!("spot.obj is not a valid triangle mesh");
        return;
    };
    let transfer = match DeformationTransfer::new(&source, &target) {
        Ok(t) => t,
        Err(e) => {
            error!("transfer: {e}");
            return;
        }
    };
    let mut ws = transfer.workspace();
    let mut target_poses = Vec::new();
    for (k, pose) in source_poses.iter().enumerate() {
        let mut out = vec![Vec3::ZERO; target_rest.len()];
        if let Err(e) = transfer.transfer(k, pose, &mut out, &mut ws) {
            error!("pose {k}: {e}");
            return;
        }
        target_poses.push(out);
    }
    for (x, rest, poses, color) in [
        (-0.7, rest, source_poses, Color::srgb(0.9, 0.9, 0.92)),
        (0.7, target_rest, target_poses, Color::srgb(0.85, 0.65, 0.4)),
    ] {
        let mut mesh = spot.clone();
        mesh.insert_attribute(
            Mesh::ATTRIBUTE_POSITION,
            rest.iter().map(|p| p.to_array()).collect::<Vec<_>>(),
        );
        mesh.compute_normals();
        let set = sets.add(PoseSet {
            poses: std::iter::once(rest).chain(poses).collect(),
        });
        commands.spawn((
            Mesh3d(meshes.add(mesh)),
            MeshMaterial3d(materials.add(color)),
            Transform::from_xyz(x, 0.0, 0.0),
            PoseBlend::new(set, vec![0.0; 4]).with_method(BlendMethod::Linear),
        ));
    }
}

/// Both characters cross-fade from pose to pose (rest, nod, twist, sag, ...).
fn step_through_poses(clock: Res<DemoClock>, mut blends: Query<&mut PoseBlend>) {
    let phase = clock.seconds / STEP;
    let (from, t) = (phase.floor() as usize % 4, phase.fract());
    let to = (from + 1) % 4;
    let ease = t * t * (3.0 - 2.0 * t);
    for mut blend in &mut blends {
        let mut w = vec![0.0; 4];
        w[from] += 1.0 - ease;
        w[to] += ease;
        if blend.weights != w {
            blend.weights = w;
        }
    }
}
