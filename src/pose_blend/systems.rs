//! The pose-blend systems, in the order they run: [`PoseBlendSystems::Prepare`] starts and
//! collects precomputations; [`PoseBlendSystems::Blend`] drives the weights (from joints and
//! morph weights), blends and writes; [`PoseBlendSystems::Start`] starts the precomputations the
//! frame asked for on the async pool.
//!
//! [`PoseBlendSystems::Prepare`]: super::PoseBlendSystems::Prepare
//! [`PoseBlendSystems::Blend`]: super::PoseBlendSystems::Blend
//! [`PoseBlendSystems::Start`]: super::PoseBlendSystems::Start

use bevy::asset::LoadState;
use bevy::camera::primitives::Aabb;
use bevy::ecs::system::SystemParam;
use bevy::mesh::morph::{MeshMorphWeights, MorphWeights};
use bevy::mesh::{Mesh, Mesh3d, VertexAttributeValues};
use bevy::prelude::*;

use super::bake::copy_without_morph_targets;
use super::state::{BlendPhase, BlendReady, BuildJob, ReducedPhase, SavedModel, build};
use super::{
    BlendMethod, PoseBlend, PoseBlendError, PoseBlendFailed, PoseBlendReady, PoseBlendStage,
    PoseBlendState, PoseSet, PoseSource, ReducedModel,
};
use crate::convert::mesh_triangles;
use crate::deform::DeformSettings;
use crate::runtime::job::{Job, drop_off_frame};
use crate::runtime::upload::{KeptBounds, VertexUploads, refresh_bounds};

/// What [`prepare_blends`] reads and writes per entity.
type BlendEntity<'a> = (
    Entity,
    Ref<'a, PoseBlend>,
    &'a mut Mesh3d,
    &'a mut PoseBlendState,
    Option<&'a MeshMorphWeights>,
);

/// Starts and collects the precomputation of every [`PoseBlend`], and starts it again when its
/// poses, its reference or its mesh change (or, after a failure, when anything of it changes).
/// Nothing on the entity changes until a precomputation succeeds: then it shows its own copy of
/// the mesh, and a morph-target blend takes the morph weights off it (so the GPU does not morph
/// the blend again).
pub(super) fn prepare_blends(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    sets: Res<Assets<PoseSet>>,
    models: SavedModels,
    mut set_events: MessageReader<AssetEvent<PoseSet>>,
    mut blends: Query<BlendEntity>,
) {
    let edited_sets: Vec<_> = set_events.read().filter_map(modified).collect();
    for (entity, blend, mut mesh3d, mut state, morph_weights) in &mut blends {
        let set = match &blend.poses {
            PoseSource::Set(h) => Some(h.id()),
            PoseSource::MorphTargets => None,
        };
        let set_edited = set.is_some_and(|id| edited_sets.contains(&id));
        let state = &mut *state;
        forget_outdated(state, &blend, &mesh3d, set, set_edited);
        match &mut state.phase {
            BlendPhase::Waiting => {
                let handle = state.source.clone().unwrap_or_else(|| mesh3d.0.clone());
                let Some(source) = meshes.get(&handle) else {
                    continue;
                };
                match queue_build(source, &blend, &sets, set) {
                    Ok(Some(job)) => {
                        state.source = Some(handle);
                        state.phase = BlendPhase::Building(job);
                    }
                    // the pose set is not loaded yet
                    Ok(None) => {}
                    Err(e) => fail(&mut commands, entity, &mut state.phase, e),
                }
            }
            BlendPhase::Building(job) => match job.poll() {
                Some(Ok((ready, copy))) => {
                    let copy = meshes.add(copy);
                    take_up(
                        &mut commands,
                        entity,
                        state,
                        ready,
                        copy,
                        &mut mesh3d,
                        morph_weights,
                    );
                }
                Some(Err(e)) => fail(&mut commands, entity, &mut state.phase, e),
                None => {}
            },
            BlendPhase::Ready(ready) => {
                if blend.method == BlendMethod::Reduced {
                    ready.reduce(&mut commands, entity, models.saved(&blend));
                }
            }
            BlendPhase::Failed => {}
        }
    }
}

/// The saved reduced models and their loads.
#[derive(SystemParam)]
pub(super) struct SavedModels<'w> {
    models: Res<'w, Assets<ReducedModel>>,
    server: Res<'w, AssetServer>,
}

impl SavedModels<'_> {
    /// What `blend` gives of a saved reduced model: none (or one whose load failed, with a
    /// warning), one still loading, or its bytes.
    fn saved(&self, blend: &PoseBlend) -> SavedModel {
        let Some(handle) = &blend.reduced_model else {
            return SavedModel::None;
        };
        if let Some(model) = self.models.get(handle) {
            return SavedModel::Loaded(handle.id(), model.shared_bytes());
        }
        match self.server.get_load_state(handle.id()) {
            Some(LoadState::Failed(error)) => {
                warn_once!("a saved reduced model did not load ({error}): it is built instead");
                SavedModel::None
            }
            _ => SavedModel::Loading,
        }
    }
}

/// The asset an event says was modified.
fn modified(event: &AssetEvent<PoseSet>) -> Option<AssetId<PoseSet>> {
    match event {
        AssetEvent::Modified { id } => Some(*id),
        _ => None,
    }
}

/// A finished precomputation in use: the entity shows its own copy of the mesh from now on, and
/// a morph-target blend takes the morph weights off it (so the GPU does not morph the blend
/// again).
fn take_up(
    commands: &mut Commands,
    entity: Entity,
    state: &mut PoseBlendState,
    mut ready: Box<BlendReady>,
    copy: Handle<Mesh>,
    mesh3d: &mut Mesh3d,
    morph_weights: Option<&MeshMorphWeights>,
) {
    mesh3d.0 = copy.clone();
    ready.mesh = copy;
    if ready.morph_targets
        && let Some(weights) = morph_weights
    {
        state.morph_weights = Some(weights.clone());
        commands.entity(entity).try_remove::<MeshMorphWeights>();
    }
    state.phase = BlendPhase::Ready(ready);
    commands.trigger(PoseBlendReady { entity });
}

/// Lets go of a ready blend whose mesh, poses or reference changed (its precomputation is made
/// again), and makes a failed one wait to be tried again when anything of it changed.
fn forget_outdated(
    state: &mut PoseBlendState,
    blend: &Ref<PoseBlend>,
    mesh3d: &Mut<Mesh3d>,
    set: Option<AssetId<PoseSet>>,
    set_edited: bool,
) {
    match &state.phase {
        BlendPhase::Ready(ready) if mesh3d.0 != ready.mesh => {
            // another mesh: blend it from now on
            state.source = None;
            drop_off_frame(std::mem::take(&mut state.phase));
        }
        BlendPhase::Ready(ready)
            if ready.poses != set
                || (set.is_some() && ready.reference != blend.reference)
                || set_edited =>
        {
            drop_off_frame(std::mem::take(&mut state.phase));
        }
        BlendPhase::Failed if blend.is_changed() || mesh3d.is_changed() || set_edited => {
            if mesh3d.is_changed() {
                state.source = None;
            }
            state.phase = BlendPhase::Waiting;
        }
        _ => {}
    }
}

/// The precomputation of `blend` on `source` (the user's mesh), to start at the end of the
/// frame; `None` while its pose set is not loaded.
fn queue_build(
    source: &Mesh,
    blend: &PoseBlend,
    sets: &Assets<PoseSet>,
    set: Option<AssetId<PoseSet>>,
) -> Result<Option<BuildJob>, PoseBlendError> {
    let (positions, triangles) = mesh_triangles(source)?;
    let normals = match source.attribute(Mesh::ATTRIBUTE_NORMAL) {
        Some(VertexAttributeValues::Float32x3(n)) => {
            Some(n.iter().map(|v| Vec3::from_array(*v)).collect())
        }
        _ => None,
    };
    let (poses, reference, copy) = match &blend.poses {
        PoseSource::Set(handle) => {
            let Some(poses) = sets.get(handle) else {
                return Ok(None);
            };
            (poses.poses.clone(), blend.reference, source.clone())
        }
        PoseSource::MorphTargets => {
            let poses = morph_target_poses(source, &positions)?;
            let copy =
                copy_without_morph_targets(source).map_err(|e| PoseBlendError::Mesh(e.into()))?;
            (poses, 0, copy)
        }
    };
    Ok(Some(Job::queue(move || {
        build(positions, triangles, normals, poses, reference).map(|mut ready| {
            ready.poses = set;
            ready.morph_targets = set.is_none();
            (ready, copy)
        })
    })))
}

/// Starts the precomputations and reduced models asked for this frame on the async pool, once
/// the frame's solves and blends are over (the last of
/// [`DeformSystems::Writeback`](crate::deform::DeformSystems::Writeback)'s pose-blend systems),
/// so that their first moments do not run beside them.
pub(super) fn start_blend_builds(mut blends: Query<&mut PoseBlendState>) {
    for mut state in &mut blends {
        match &mut state.bypass_change_detection().phase {
            BlendPhase::Building(job) => job.start(),
            BlendPhase::Ready(ready) => {
                if let ReducedPhase::Building(job) = &mut ready.reduced {
                    job.start();
                }
            }
            BlendPhase::Waiting | BlendPhase::Failed => {}
        }
    }
}

/// The mesh and, for each of its morph targets, the mesh moved by the target's position deltas.
fn morph_target_poses(mesh: &Mesh, positions: &[Vec3]) -> Result<Vec<Vec<Vec3>>, PoseBlendError> {
    let targets = match mesh.try_morph_targets() {
        Ok(t) if !t.is_empty() => t,
        _ => return Err(PoseBlendError::NoMorphTargets),
    };
    let n = positions.len();
    if n == 0 || targets.len() % n != 0 {
        return Err(PoseBlendError::MorphTargetLayout {
            found: targets.len(),
            vertices: n,
        });
    }
    // target-major, as bevy_gltf lays them out: entry k·V + v
    Ok(std::iter::once(positions.to_vec())
        .chain(targets.chunks(n).map(|target| {
            positions
                .iter()
                .zip(target)
                .map(|(p, t)| *p + t.position)
                .collect()
        }))
        .collect())
}

fn fail(commands: &mut Commands, entity: Entity, phase: &mut BlendPhase, error: PoseBlendError) {
    warn!("pose blend {entity} cannot blend: {error}");
    commands.trigger(PoseBlendFailed {
        entity,
        stage: PoseBlendStage::Precompute,
        error,
    });
    *phase = BlendPhase::Failed;
}

/// Whether two weight vectors are the same setting, bit for bit (so refused NaN weights are the
/// same weights next frame, not new ones to try again).
fn same_weights(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Copies morph weights into the [`PoseBlend`]s that follow them.
pub(super) fn follow_morph_weights(
    mut blends: Query<(&mut PoseBlend, &PoseBlendState, Option<&MorphWeights>)>,
    weights: Query<&MorphWeights>,
) {
    for (mut blend, state, own) in &mut blends {
        if !blend.follow_morph_weights {
            continue;
        }
        let from_mesh = match &state.morph_weights {
            Some(MeshMorphWeights::Reference(e)) => weights.get(*e).ok().map(|w| w.weights()),
            Some(MeshMorphWeights::Value { weights }) => Some(weights.as_slice()),
            None => None,
        };
        if let Some(w) = from_mesh.or(own.map(MorphWeights::weights))
            && blend.weights != w
        {
            let weights = &mut blend.weights;
            weights.clear();
            weights.extend_from_slice(w);
        }
    }
}

/// Blends and writes every [`PoseBlend`] whose weights or method changed.
pub(super) fn apply_blends(
    mut commands: Commands,
    settings: Res<DeformSettings>,
    mut uploads: ResMut<VertexUploads>,
    mut meshes: ResMut<Assets<Mesh>>,
    mut blends: Query<(Entity, &PoseBlend, &mut PoseBlendState)>,
    mut bounds: Query<&mut Aabb, KeptBounds>,
) {
    for (entity, blend, mut state) in &mut blends {
        let BlendPhase::Ready(ready) = &mut state.phase else {
            continue;
        };
        if ready.shown_method == Some(blend.method)
            && same_weights(&ready.shown_weights, &blend.weights)
        {
            continue;
        }
        match ready.blend(entity, blend) {
            Ok(true) => {}
            // a frame solve held short of its bound: the mesh keeps the last blend
            Ok(false) => continue,
            Err(error) => {
                // the previous blend stays in the mesh; the same weights are not retried
                warn!("pose blend {entity}: {error}");
                commands.trigger(PoseBlendFailed {
                    entity,
                    stage: PoseBlendStage::Blend,
                    error,
                });
                continue;
            }
        }
        let Some((mesh, keep_bounds)) =
            uploads.mesh_mut(&mut meshes, ready.mesh.id(), settings.direct_upload)
        else {
            continue;
        };
        ready.write(mesh);
        refresh_bounds(mesh, keep_bounds, bounds.get_mut(entity).ok());
    }
}
