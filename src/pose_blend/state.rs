//! [`PoseBlendState`]: what the plugin keeps per pose blend: the precomputation's phase, and once
//! it is ready the interpolator, its reduced model, the entity's copy of the mesh and the
//! per-blend buffers.

use std::sync::Arc;

use bevy::mesh::Mesh;
use bevy::mesh::morph::MeshMorphWeights;
use bevy::prelude::*;
use deform_core::interpolation::{
    DihedralParams, DihedralReport, InterpolationError, InterpolationWorkspace, PoseInterpolator,
    ReducedInterpolator, ReducedOptions, ReducedParams, ReducedReport, ReducedWorkspace,
};
use deform_core::weld::WeldedMesh;

use super::{BlendMethod, PoseBlend, PoseBlendError, PoseBlendFailed, PoseBlendStage, PoseSet};
use crate::runtime::job::Job;
use crate::runtime::upload::{write_normals, write_positions};

/// Per-entity state of a [`PoseBlend`], managed by the plugin.
#[derive(Component, Default)]
pub struct PoseBlendState {
    pub(super) phase: BlendPhase,
    /// The mesh the blend was made from (the user's, not the entity's copy), to make it again
    /// from when the poses change.
    pub(super) source: Option<Handle<Mesh>>,
    /// The entity's morph weights, taken off it by a morph-target blend (so the GPU does not
    /// morph the blend again).
    pub(super) morph_weights: Option<MeshMorphWeights>,
}

impl PoseBlendState {
    /// True once the precomputation finished.
    pub fn is_ready(&self) -> bool {
        matches!(self.phase, BlendPhase::Ready(_))
    }

    /// True while the blend waits for its mesh or poses, or precomputes.
    pub fn is_preparing(&self) -> bool {
        matches!(self.phase, BlendPhase::Waiting | BlendPhase::Building(_))
    }

    /// True when its poses could not be used (see [`PoseBlendFailed`]).
    pub fn is_failed(&self) -> bool {
        matches!(self.phase, BlendPhase::Failed)
    }

    /// What the last [`BlendMethod::Dihedral`] blend did (iterations, timings).
    pub fn dihedral_report(&self) -> Option<DihedralReport> {
        match &self.phase {
            BlendPhase::Ready(r) => r.workspace.dihedral_report(),
            _ => None,
        }
    }

    /// What the last blend with the reduced model of [`BlendMethod::Reduced`] did (`None`
    /// before the model is built and has blended).
    pub fn reduced_report(&self) -> Option<ReducedReport> {
        match &self.phase {
            BlendPhase::Ready(r) => match &r.reduced {
                ReducedPhase::Ready(model) => model.1.report(),
                _ => None,
            },
            _ => None,
        }
    }
}

#[derive(Default)]
pub(super) enum BlendPhase {
    #[default]
    Waiting,
    /// Precomputing, with the entity's copy of the mesh to show once it is done.
    Building(BuildJob),
    Ready(Box<BlendReady>),
    Failed,
}

/// A blend's precomputation, with the entity's copy of the mesh to show once it is done.
pub(super) type BuildJob = Job<(Box<BlendReady>, Mesh), PoseBlendError>;

/// The reduced model of a ready blend: not asked for yet, building, built (with its
/// workspace) or failed.
#[derive(Default)]
pub(super) enum ReducedPhase {
    #[default]
    None,
    Building(Job<ReducedInterpolator, InterpolationError>),
    Ready(Box<(ReducedInterpolator, ReducedWorkspace)>),
    Failed,
}

pub(super) struct BlendReady {
    /// Shared with the reduced model's build.
    pub(super) interp: Arc<PoseInterpolator>,
    pub(super) reduced: ReducedPhase,
    /// Whether the reduced model's guard has refused a blend (warned once).
    pub(super) guard_warned: bool,
    /// Whether pose 0 is the mesh itself and the weights are the morph targets' (1..K).
    pub(super) morph_targets: bool,
    pub(super) welded: WeldedMesh,
    /// The entity's private copy of the mesh (set when the precomputation is taken up).
    pub(super) mesh: Handle<Mesh>,
    pub(super) poses: Option<AssetId<PoseSet>>,
    pub(super) reference: usize,
    /// The weights and method of the blend now in the mesh (`None`: nothing final shown yet).
    pub(super) shown_weights: Vec<f32>,
    pub(super) shown_method: Option<BlendMethod>,
    pub(super) workspace: InterpolationWorkspace,
    /// Per-blend buffers: the interpolator's weights, the positions and the normals.
    pub(super) weights: Vec<f64>,
    pub(super) out: Vec<Vec3>,
    pub(super) normals: Vec<Vec3>,
}

impl BlendReady {
    /// The interpolator's weights (one per pose) for a [`PoseBlend`]'s `weights`, into `out`.
    pub(super) fn pose_weights(
        &self,
        weights: &[f32],
        out: &mut Vec<f64>,
    ) -> Result<(), PoseBlendError> {
        let expected = self.interp.pose_count() - self.morph_targets as usize;
        if weights.len() != expected {
            return Err(PoseBlendError::WeightCount {
                expected,
                found: weights.len(),
            });
        }
        out.clear();
        if self.morph_targets {
            // pose 0 is the mesh itself, which takes what the targets' weights leave
            out.push(0.0);
        }
        out.extend(weights.iter().map(|&w| w as f64));
        Ok(())
    }

    /// Blends `blend`'s weights into `out` with its method: the reduced model once built (the
    /// dihedral blend where its guard refuses the weights, or until it is built), and records
    /// what is shown. A dihedral frame solve that ran out of iterations goes on next frame.
    pub(super) fn blend(
        &mut self,
        entity: Entity,
        blend: &PoseBlend,
    ) -> Result<(), PoseBlendError> {
        self.workspace.set_dihedral_params(DihedralParams {
            time_budget: crate::runtime::budget::time_budget(blend.time_budget_ms),
            ..DihedralParams::default()
        });
        let mut weights = std::mem::take(&mut self.weights);
        let result = self
            .pose_weights(&blend.weights, &mut weights)
            .and_then(|()| self.blend_weights(entity, blend.method, &weights));
        self.weights = weights;
        self.shown_weights.clone_from(&blend.weights);
        self.shown_method = Some(blend.method);
        let full = result?;
        if full
            && matches!(blend.method, BlendMethod::Dihedral | BlendMethod::Reduced)
            && self
                .workspace
                .dihedral_report()
                .is_some_and(|r| !r.converged)
        {
            self.shown_method = None;
        }
        Ok(())
    }

    /// Blends `weights` (one per pose) into `out`; true when the full method blended (not the
    /// reduced model).
    fn blend_weights(
        &mut self,
        entity: Entity,
        method: BlendMethod,
        weights: &[f64],
    ) -> Result<bool, PoseBlendError> {
        if let (ReducedPhase::Ready(model), BlendMethod::Reduced) = (&mut self.reduced, method) {
            let (model, ws) = &mut **model;
            match model.blend(weights, &ReducedParams::default(), &mut self.out, ws) {
                // weights the model's guard refuses: the full blend this frame
                Err(error @ InterpolationError::ReducedGuard { .. }) => {
                    if !self.guard_warned {
                        self.guard_warned = true;
                        warn!("pose blend {entity}: {error}; the dihedral blend stands in");
                    }
                }
                other => return other.map(|_| false).map_err(PoseBlendError::from),
            }
        }
        self.interp
            .blend(method.core(), weights, &mut self.out, &mut self.workspace)?;
        Ok(true)
    }

    /// Writes the blend's positions and smooth normals into `mesh`, the entity's copy.
    pub(super) fn write(&mut self, mesh: &mut Mesh) {
        let map = self.welded.to_welded();
        write_positions(mesh, map, &self.out);
        deform_core::mesh::vertex_normals_into(
            &self.out,
            self.welded.mesh().triangles(),
            &mut self.normals,
        );
        write_normals(mesh, map, &self.normals);
    }

    /// Starts building the reduced model, or takes it up once built (the next blend then uses
    /// it); a failure is reported as a [`PoseBlendFailed`] and the dihedral blend stays.
    pub(super) fn reduce(&mut self, commands: &mut Commands, entity: Entity) {
        match &mut self.reduced {
            ReducedPhase::None => {
                let interp = self.interp.clone();
                self.reduced = ReducedPhase::Building(Job::queue(move || {
                    ReducedInterpolator::new(&interp, &ReducedOptions::default())
                }));
            }
            ReducedPhase::Building(job) => match job.poll() {
                Some(Ok(model)) => {
                    let ws = model.workspace();
                    self.reduced = ReducedPhase::Ready(Box::new((model, ws)));
                    self.shown_method = None;
                }
                Some(Err(e)) => {
                    self.reduced = ReducedPhase::Failed;
                    let error = PoseBlendError::from(e);
                    warn!("pose blend {entity}: no reduced model: {error}");
                    commands.trigger(PoseBlendFailed {
                        entity,
                        stage: PoseBlendStage::ReducedModel,
                        error,
                    });
                }
                None => {}
            },
            ReducedPhase::Ready(_) | ReducedPhase::Failed => {}
        }
    }
}

pub(super) fn build(
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    poses: Vec<Vec<Vec3>>,
    reference: usize,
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
        interp: Arc::new(interp),
        reduced: ReducedPhase::None,
        guard_warned: false,
        morph_targets: false,
        welded,
        mesh: Handle::default(),
        poses: None,
        reference,
        shown_weights: Vec::new(),
        shown_method: None,
        workspace,
        weights: Vec::new(),
        out: vec![Vec3::ZERO; n],
        normals: Vec::new(),
    }))
}
