//! [`PoseBlend`]: a mesh blended between K poses with weights, every frame the weights change,
//! by linear or Poisson shape interpolation ([`deform_core::interpolation`]).

use bevy::mesh::{Mesh, Mesh3d, VertexAttributeValues};
use bevy::prelude::*;
use bevy::tasks::futures::check_ready;
use bevy::tasks::{AsyncComputeTaskPool, Task};
use deform_core::interpolation::{
    InterpolationError, InterpolationMethod, InterpolationWorkspace, PoseInterpolator,
};
use deform_core::weld::WeldedMesh;
use thiserror::Error;

use crate::convert::{MeshConversionError, mesh_triangles};

/// K poses of one mesh: absolute positions in the vertex order of the mesh they blend.
#[derive(Asset, TypePath, Debug, Clone, Default)]
pub struct PoseSet {
    /// One position list per pose.
    pub poses: Vec<Vec<Vec3>>,
}

/// How [`PoseBlend`] blends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Reflect)]
pub enum BlendMethod {
    /// Per-vertex linear blend (what morph targets do): shrinks where the poses rotate.
    Linear,
    /// Poisson shape interpolation (Xu et al. 2005): each triangle's rotation and stretch blended,
    /// positions from one prefactored solve. Handles turns up to about a half turn.
    #[default]
    Poisson,
}

/// Blends the entity's mesh between the poses of a [`PoseSet`] with `weights`, used as Bevy's
/// `MorphWeights` are: what they leave (`1 − Σ w`) goes to the reference pose, and values outside
/// [0, 1] extrapolate. The blend is recomputed when the weights, the method or the poses change,
/// and written into the entity's own copy of the mesh, with smooth normals. Do not put it on a
/// [`Deformable`](crate::components::Deformable) too.
#[derive(Component, Debug, Clone, PartialEq, Reflect)]
#[reflect(Component)]
pub struct PoseBlend {
    /// The poses.
    pub poses: Handle<PoseSet>,
    /// One weight per pose.
    pub weights: Vec<f32>,
    /// The method.
    pub method: BlendMethod,
    /// The pose gradients are measured from; changing it rebuilds the precomputation.
    pub reference: usize,
}

/// Why a [`PoseBlend`] cannot blend.
#[derive(Debug, Clone, Error)]
pub enum PoseBlendError {
    /// The mesh cannot be read.
    #[error("mesh: {0}")]
    Mesh(#[from] MeshConversionError),
    /// A pose does not fit the mesh.
    #[error("pose {pose} has {found} positions, the mesh has {expected} vertices")]
    PoseLength {
        /// The pose.
        pose: usize,
        /// The mesh's vertex count.
        expected: usize,
        /// The pose's length.
        found: usize,
    },
    /// The poses or weights were refused.
    #[error(transparent)]
    Interpolation(#[from] InterpolationError),
}

/// Triggered on a [`PoseBlend`] entity whose poses cannot be used; its mesh is left as it was.
#[derive(EntityEvent, Debug, Clone)]
pub struct PoseBlendFailed {
    /// The entity.
    pub entity: Entity,
    /// Why.
    pub error: PoseBlendError,
}

/// Per-entity state of a [`PoseBlend`], managed by the plugin.
#[derive(Component, Default)]
pub struct PoseBlendState {
    phase: BlendPhase,
}

impl PoseBlendState {
    /// True once the precomputation finished.
    pub fn is_ready(&self) -> bool {
        matches!(self.phase, BlendPhase::Ready(_))
    }
}

#[derive(Default)]
enum BlendPhase {
    #[default]
    Waiting,
    Building(Task<Result<Box<BlendReady>, PoseBlendError>>),
    Ready(Box<BlendReady>),
    Failed,
}

struct BlendReady {
    interp: PoseInterpolator,
    welded: WeldedMesh,
    /// The entity's private copy of the mesh.
    mesh: Handle<Mesh>,
    poses: AssetId<PoseSet>,
    reference: usize,
    /// The weights and method of the blend now in the mesh.
    shown: Option<(Vec<f32>, BlendMethod)>,
    workspace: InterpolationWorkspace,
    out: Vec<Vec3>,
}

/// Starts and collects the precomputation of every [`PoseBlend`].
pub(crate) fn prepare_blends(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    sets: Res<Assets<PoseSet>>,
    mut blends: Query<(Entity, &PoseBlend, &mut Mesh3d, Option<&mut PoseBlendState>)>,
) {
    for (entity, blend, mut mesh3d, state) in &mut blends {
        let Some(mut state) = state else {
            commands.entity(entity).insert(PoseBlendState::default());
            continue;
        };
        if let BlendPhase::Ready(ready) = &state.phase
            && (ready.poses != blend.poses.id() || ready.reference != blend.reference)
        {
            state.phase = BlendPhase::Waiting;
        }
        match &mut state.phase {
            BlendPhase::Waiting => {
                let (Some(source), Some(set)) = (meshes.get(&mesh3d.0), sets.get(&blend.poses))
                else {
                    continue;
                };
                let source = source.clone();
                let (positions, triangles) = match mesh_triangles(&source) {
                    Ok(v) => v,
                    Err(e) => {
                        fail(&mut commands, entity, &mut state, e.into());
                        continue;
                    }
                };
                let poses = set.poses.clone();
                let (poses_id, reference) = (blend.poses.id(), blend.reference);
                // the entity's own copy of the mesh, once
                let copy = meshes.add(source);
                mesh3d.0 = copy.clone();
                state.phase = BlendPhase::Building(AsyncComputeTaskPool::get().spawn(async move {
                    build(positions, triangles, poses, reference, copy, poses_id)
                }));
            }
            BlendPhase::Building(task) => {
                let Some(result) = check_ready(task) else {
                    continue;
                };
                match result {
                    Ok(ready) => state.phase = BlendPhase::Ready(ready),
                    Err(e) => fail(&mut commands, entity, &mut state, e),
                }
            }
            BlendPhase::Ready(_) | BlendPhase::Failed => {}
        }
    }
}

fn build(
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    poses: Vec<Vec<Vec3>>,
    reference: usize,
    mesh: Handle<Mesh>,
    poses_id: AssetId<PoseSet>,
) -> Result<Box<BlendReady>, PoseBlendError> {
    let welded = WeldedMesh::with_default_tolerance(&positions, &triangles)
        .map_err(|e| PoseBlendError::Mesh(e.into()))?;
    let n = welded.mesh().vertex_count();
    let mut welded_poses = Vec::with_capacity(poses.len());
    for (k, pose) in poses.iter().enumerate() {
        if pose.len() != positions.len() {
            return Err(PoseBlendError::PoseLength {
                pose: k,
                expected: positions.len(),
                found: pose.len(),
            });
        }
        let mut w = vec![Vec3::ZERO; n];
        welded.gather(pose, &mut w);
        welded_poses.push(w);
    }
    let interp = PoseInterpolator::new(&welded_poses, welded.mesh().triangles(), reference)?;
    let workspace = interp.workspace();
    Ok(Box::new(BlendReady {
        interp,
        welded,
        mesh,
        poses: poses_id,
        reference,
        shown: None,
        workspace,
        out: vec![Vec3::ZERO; n],
    }))
}

fn fail(
    commands: &mut Commands,
    entity: Entity,
    state: &mut PoseBlendState,
    error: PoseBlendError,
) {
    warn!("pose blend {entity} cannot blend: {error}");
    commands.trigger(PoseBlendFailed { entity, error });
    state.phase = BlendPhase::Failed;
}

/// Blends and writes every [`PoseBlend`] whose weights or method changed.
pub(crate) fn apply_blends(
    mut meshes: ResMut<Assets<Mesh>>,
    mut blends: Query<(Entity, &PoseBlend, &mut PoseBlendState)>,
) {
    for (entity, blend, mut state) in &mut blends {
        let BlendPhase::Ready(ready) = &mut state.phase else {
            continue;
        };
        if ready
            .shown
            .as_ref()
            .is_some_and(|(w, m)| *w == blend.weights && *m == blend.method)
        {
            continue;
        }
        let wanted = (blend.weights.clone(), blend.method);
        let weights: Vec<f64> = blend.weights.iter().map(|&w| w as f64).collect();
        let method = match blend.method {
            BlendMethod::Linear => InterpolationMethod::Linear,
            BlendMethod::Poisson => InterpolationMethod::Poisson,
        };
        if let Err(e) = ready
            .interp
            .blend(method, &weights, &mut ready.out, &mut ready.workspace)
        {
            // the previous blend stays in the mesh; the same weights are not retried
            warn!("pose blend {entity}: {e}");
            ready.shown = Some(wanted);
            continue;
        }
        ready.shown = Some(wanted);
        let Some(mut mesh) = meshes.get_mut(&ready.mesh) else {
            continue;
        };
        let map = ready.welded.to_welded();
        if let Ok(VertexAttributeValues::Float32x3(p)) =
            mesh.try_attribute_mut(Mesh::ATTRIBUTE_POSITION)
        {
            for (dst, &w) in p.iter_mut().zip(map) {
                *dst = ready.out[w as usize].to_array();
            }
        }
        let normals =
            deform_core::mesh::vertex_normals(&ready.out, ready.welded.mesh().triangles());
        if let Ok(VertexAttributeValues::Float32x3(n)) =
            mesh.try_attribute_mut(Mesh::ATTRIBUTE_NORMAL)
        {
            for (dst, &w) in n.iter_mut().zip(map) {
                *dst = normals[w as usize].to_array();
            }
        }
    }
}
