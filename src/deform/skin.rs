//! The skin a [`DeformMethod::Subspace`] deformable plays its
//! transforms through: per handle layout, the subspace's weights written once into the mesh
//! copy as joint indices and weights, one joint entity per transform and a `SkinnedMesh`; per
//! frame, each joint's `GlobalTransform` (the deformable's times its transform), and nothing
//! else. Bevy's GPU skinning then moves the vertices, and its `DynamicSkinnedMeshBounds` the
//! bounds.

use std::sync::{Arc, Weak};

use bevy::camera::visibility::DynamicSkinnedMeshBounds;
use bevy::ecs::world::DeferredWorld;
use bevy::math::Affine3A;
use bevy::mesh::skinning::{SkinnedMesh, SkinnedMeshInverseBindposes};
use bevy::mesh::{Mesh, VertexAttributeValues};
use bevy::prelude::*;
use deform_core::arap::subspace::SubspaceSolver;
use deform_core::weld::WeldedMesh;

use super::engine::SKIN_INFLUENCES;
use super::state::{Phase, Ready};
use super::{DeformMethod, Deformable, DeformableState};

/// On a deformable whose `SkinnedMesh` is the plugin's own (the subspace's skin): the plugin
/// reads no bind space from it.
#[derive(Component, Debug, Clone, Copy, Default)]
pub(crate) struct OwnSkin;

/// One of the joints of an [`OwnSkin`]: its `GlobalTransform` is written by the plugin, and it
/// has no `Transform` for propagation to overwrite it.
#[derive(Component, Debug, Clone, Copy, Default)]
pub(crate) struct SkinJoint;

/// A deformable's own skin, as the plugin set it up.
pub(super) struct SubspaceSkin {
    /// The subspace solver whose weights the mesh copy holds (weak: a solver's identity, which
    /// no other solver can take while this is held).
    solver: Weak<SubspaceSolver>,
    joints: Vec<Entity>,
    bindposes: Handle<SkinnedMeshInverseBindposes>,
}

/// Sets up, plays and takes down the skins of subspace deformables: a new layout's weights
/// into the mesh copy, the frame's transforms into the joints (when they changed, or the
/// deformable moved), and the skin removed once the deformable uses another method.
pub(crate) fn play_skins(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut bindposes: ResMut<Assets<SkinnedMeshInverseBindposes>>,
    mut deformables: Query<(
        Entity,
        Ref<GlobalTransform>,
        &mut DeformableState,
        &Deformable,
    )>,
    mut joints: Query<&mut GlobalTransform, (With<SkinJoint>, Without<DeformableState>)>,
) {
    for (entity, global, mut state, deformable) in &mut deformables {
        let Phase::Ready(ready) = &mut state.bypass_change_detection().phase else {
            continue;
        };
        let solver = ready
            .solver
            .active()
            .and_then(|a| a.engine.subspace_solver())
            .map(Arc::as_ptr);
        let Some(solver) = solver else {
            // another method: the skin goes; no solver (the last handle went): the skin keeps the
            // shape it shows, as the other methods keep theirs
            if !matches!(deformable.method, DeformMethod::Subspace(_))
                && let Some(skin) = ready.skin.take()
            {
                if let Some(mut mesh) = meshes.get_mut(&ready.built.source.mesh) {
                    remove_weights(&mut mesh);
                }
                take_down(&mut commands, entity, skin);
            }
            continue;
        };
        if ready
            .skin
            .as_ref()
            .is_none_or(|s| s.solver.as_ptr() != solver)
        {
            set_up(
                &mut commands,
                entity,
                ready,
                &mut meshes,
                &mut bindposes,
                &global,
            );
            ready.needs_write = false;
            continue;
        }
        if !std::mem::take(&mut ready.needs_write) && !global.is_changed() {
            continue;
        }
        let (Some(skin), Some(transforms)) = (
            &ready.skin,
            ready
                .solver
                .active()
                .and_then(|a| a.engine.skin_transforms()),
        ) else {
            continue;
        };
        for (&joint, t) in skin.joints.iter().zip(transforms) {
            if let Ok(mut g) = joints.get_mut(joint) {
                *g = GlobalTransform::from(global.affine() * *t);
            }
        }
    }
}

/// A new layout's skin: its weights into the mesh copy (with the skinned-mesh bounds Bevy's
/// `DynamicSkinnedMeshBounds` reads), its joints (the old ones kept where there are as many),
/// placed at the last solve's transforms.
fn set_up(
    commands: &mut Commands,
    entity: Entity,
    ready: &mut Ready,
    meshes: &mut Assets<Mesh>,
    bindposes: &mut Assets<SkinnedMeshInverseBindposes>,
    global: &GlobalTransform,
) {
    let Some(active) = ready.solver.active() else {
        return;
    };
    let (Some(solver), Some(transforms)) = (
        active.engine.subspace_solver(),
        active.engine.skin_transforms(),
    ) else {
        return;
    };
    let Some(mut mesh) = meshes.get_mut(&ready.built.source.mesh) else {
        return;
    };
    write_weights(&mut mesh, solver, &ready.built.welded);
    // a mesh whose weights hold no joint has no bounds to follow: it keeps the ones it has
    let _ = mesh.generate_skinned_mesh_bounds();
    let m = transforms.len();
    let place = |t: &Affine3A| GlobalTransform::from(global.affine() * *t);
    let (joints, handle) = match ready.skin.take() {
        Some(old) if old.joints.len() == m => {
            for (&joint, t) in old.joints.iter().zip(transforms) {
                commands.entity(joint).try_insert(place(t));
            }
            (old.joints, old.bindposes)
        }
        old => {
            if let Some(old) = old {
                for joint in old.joints {
                    commands.entity(joint).try_despawn();
                }
            }
            let joints = transforms
                .iter()
                .map(|t| {
                    commands
                        .spawn((
                            SkinJoint,
                            place(t),
                            ChildOf(entity),
                            Name::new("skin joint"),
                        ))
                        .id()
                })
                .collect();
            let handle = bindposes.add(SkinnedMeshInverseBindposes::from(vec![Mat4::IDENTITY; m]));
            (joints, handle)
        }
    };
    commands.entity(entity).try_insert((
        SkinnedMesh {
            inverse_bindposes: handle.clone(),
            joints: joints.clone(),
        },
        DynamicSkinnedMeshBounds,
        OwnSkin,
    ));
    ready.skin = Some(SubspaceSkin {
        solver: Arc::downgrade(solver),
        joints,
        bindposes: handle,
    });
}

/// The subspace's weights (at most four a vertex, each of the mesh's vertices taking its welded
/// vertex's) as the mesh's joint indices and weights.
fn write_weights(mesh: &mut Mesh, solver: &SubspaceSolver, welded: &WeldedMesh) {
    let subspace = solver.subspace();
    let (indices, weights): (Vec<[u16; 4]>, Vec<[f32; 4]>) = welded
        .to_welded()
        .iter()
        .map(|&w| {
            let (mut j, mut x) = ([0u16; 4], [0f32; 4]);
            for (k, &(f, weight)) in subspace
                .weights(w as usize)
                .iter()
                .take(SKIN_INFLUENCES)
                .enumerate()
            {
                j[k] = f as u16;
                x[k] = weight as f32;
            }
            (j, x)
        })
        .unzip();
    mesh.insert_attribute(
        Mesh::ATTRIBUTE_JOINT_INDEX,
        VertexAttributeValues::Uint16x4(indices),
    );
    mesh.insert_attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT, weights);
}

/// The own skin of a deformable whose `Deformable` goes (its hook): its joints despawned and its
/// `SkinnedMesh` removed, so that nothing plays a skin the plugin no longer drives (the mesh shows
/// its rest shape again, and a `Deformable` put back starts from it).
pub(crate) fn remove_own_skin(world: &mut DeferredWorld, entity: Entity) {
    if world.get::<OwnSkin>(entity).is_none() {
        return;
    }
    let joints = world
        .get::<SkinnedMesh>(entity)
        .map(|s| s.joints.clone())
        .unwrap_or_default();
    if let Some(mesh) = world.get::<Mesh3d>(entity).map(|m| m.0.clone())
        && let Some(mut meshes) = world.get_resource_mut::<Assets<Mesh>>()
        && let Some(mut mesh) = meshes.get_mut(&mesh)
    {
        remove_weights(&mut mesh);
    }
    let mut commands = world.commands();
    for joint in joints {
        commands.entity(joint).try_despawn();
    }
    commands
        .entity(entity)
        .try_remove::<(SkinnedMesh, DynamicSkinnedMeshBounds, OwnSkin)>();
}

/// The subspace's weights taken out of a mesh copy whose skin goes: a mesh with joint
/// attributes and no `SkinnedMesh` is one Bevy's renderer may not draw.
fn remove_weights(mesh: &mut Mesh) {
    mesh.remove_attribute(Mesh::ATTRIBUTE_JOINT_INDEX);
    mesh.remove_attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT);
    mesh.set_skinned_mesh_bounds(None);
}

/// The skin of a deformable that no longer uses the subspace method: its joints despawned and
/// its `SkinnedMesh` removed (the mesh copy is written by the new method).
fn take_down(commands: &mut Commands, entity: Entity, skin: SubspaceSkin) {
    for joint in skin.joints {
        commands.entity(joint).try_despawn();
    }
    commands
        .entity(entity)
        .try_remove::<(SkinnedMesh, DynamicSkinnedMeshBounds, OwnSkin)>();
}
