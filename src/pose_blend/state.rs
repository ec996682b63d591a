//! [`PoseBlendState`]: what the plugin keeps per pose blend: the precomputation's phase, and once
//! it is ready the interpolator, its reduced model, the entity's copy of the mesh and the
//! per-blend buffers.

use std::sync::Arc;

use bevy::mesh::morph::MeshMorphWeights;
use bevy::mesh::{Mesh, VertexAttributeValues};
use bevy::prelude::*;
use deform_core::interpolation::{
    DihedralParams, DihedralReport, InterpolationError, InterpolationWorkspace, PoseInterpolator,
    ReducedFileError, ReducedInterpolator, ReducedOptions, ReducedParams, ReducedReport,
    ReducedWorkspace,
};
use deform_core::weld::WeldedMesh;

use super::{
    BlendMethod, PoseBlend, PoseBlendError, PoseBlendFailed, PoseBlendStage, PoseSet, ReducedModel,
};
use crate::runtime::job::{Job, drop_off_frame};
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
        self.reduced().and_then(|model| model.workspace.report())
    }

    /// Whether the reduced model in use was taken from [`PoseBlend::reduced_model`] (false when
    /// it was built, or before there is one).
    pub fn is_reduced_model_loaded(&self) -> bool {
        self.reduced().is_some_and(|model| model.loaded)
    }

    /// The reduced model in use, saved (as a `.reduced` file holds it, for
    /// [`PoseBlend::reduced_model`]); `None` before there is one.
    pub fn reduced_model_bytes(&self) -> Option<Vec<u8>> {
        let BlendPhase::Ready(ready) = &self.phase else {
            return None;
        };
        let ReducedPhase::Ready(model) = &ready.reduced else {
            return None;
        };
        Some(model.model.to_bytes(&ready.interp))
    }

    fn reduced(&self) -> Option<&ReadyModel> {
        match &self.phase {
            BlendPhase::Ready(r) => match &r.reduced {
                ReducedPhase::Ready(model) => Some(model),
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

/// The reduced model of a ready blend: not asked for yet, building (or reading a saved one),
/// in use (with its workspace) or failed.
#[derive(Default)]
pub(super) enum ReducedPhase {
    #[default]
    None,
    Building(Job<MadeModel, InterpolationError>),
    Ready(Box<ReadyModel>),
    Failed,
}

/// A reduced model as its job made it: read from a saved one, or built (with why the saved
/// one, if any, was refused).
pub(super) struct MadeModel {
    model: ReducedInterpolator,
    loaded: bool,
    refused: Option<ReducedFileError>,
}

/// A reduced model in use.
pub(super) struct ReadyModel {
    model: ReducedInterpolator,
    workspace: ReducedWorkspace,
    /// Whether it was read from a saved model.
    loaded: bool,
}

/// What a [`PoseBlend`] gives of a saved reduced model this frame.
pub(super) enum SavedModel {
    /// None: the model is built.
    None,
    /// One that is still loading: the dihedral blend stands in meanwhile.
    Loading,
    /// One loaded, with its asset.
    Loaded(AssetId<ReducedModel>, Arc<[u8]>),
}

pub(super) struct BlendReady {
    /// Shared with the reduced model's build.
    pub(super) interp: Arc<PoseInterpolator>,
    pub(super) reduced: ReducedPhase,
    /// The saved model the reduced model was asked of (`None`: built without one).
    pub(super) reduced_from: Option<AssetId<ReducedModel>>,
    /// Whether the reduced model's guard has refused a blend (warned once).
    pub(super) guard_warned: bool,
    /// Whether a Poisson blend's guard has refused a blend (warned once).
    pub(super) poisson_warned: bool,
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
    /// The mesh's own normals, when it has them, to turn with the surface.
    pub(super) authored: Option<AuthoredNormals>,
}

/// A mesh's own normals and the normals of its shape over each vertex's own triangles (one per
/// mesh vertex, seams split), which a blend's are compared with, and the buffers of a blend's.
pub(super) struct AuthoredNormals {
    pub(super) normals: Vec<Vec3>,
    pub(super) shape: Vec<Vec3>,
    pub(super) triangles: Vec<[u32; 3]>,
    pub(super) positions: Vec<Vec3>,
    pub(super) blended: Vec<Vec3>,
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
    /// dihedral blend where its guard refuses the weights, or until it is built), the dihedral
    /// blend where a Poisson blend's guard refuses them, and records what is shown. A dihedral
    /// frame solve that ran out of time or iterations goes on next frame; false when it stopped
    /// past the residual a shown frame may have, so that `out` holds nothing new (the mesh keeps
    /// the last blend).
    pub(super) fn blend(
        &mut self,
        entity: Entity,
        blend: &PoseBlend,
    ) -> Result<bool, PoseBlendError> {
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
        let full = match result {
            Err(PoseBlendError::Interpolation(InterpolationError::FrameSolveShort { .. })) => {
                self.shown_method = None;
                return Ok(false);
            }
            other => other?,
        };
        // weights far enough out (1e30, finite) overflow: nothing that is not finite is shown
        if let Some(vertex) = self.out.iter().position(|p| !p.is_finite()) {
            return Err(PoseBlendError::NonFiniteBlend { vertex });
        }
        if full
            && matches!(blend.method, BlendMethod::Dihedral | BlendMethod::Reduced)
            && self
                .workspace
                .dihedral_report()
                .is_some_and(|r| !r.converged)
        {
            self.shown_method = None;
        }
        Ok(true)
    }

    /// Blends `weights` (one per pose) into `out`; true when the full method blended (not the
    /// reduced model).
    fn blend_weights(
        &mut self,
        entity: Entity,
        method: BlendMethod,
        weights: &[f64],
    ) -> Result<bool, PoseBlendError> {
        if let (ReducedPhase::Ready(ready), BlendMethod::Reduced) = (&mut self.reduced, method) {
            let (model, ws) = (&ready.model, &mut ready.workspace);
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
        match self
            .interp
            .blend(method.core(), weights, &mut self.out, &mut self.workspace)
        {
            // a Poisson blend its guard refuses (a full turn, weights far out): the dihedral
            // blend this frame
            Err(error @ InterpolationError::PoissonGuard { .. }) => {
                if !self.poisson_warned {
                    self.poisson_warned = true;
                    warn!("pose blend {entity}: {error}; the dihedral blend stands in");
                }
                self.interp.blend(
                    BlendMethod::Dihedral.core(),
                    weights,
                    &mut self.out,
                    &mut self.workspace,
                )?;
            }
            other => other?,
        }
        Ok(true)
    }

    /// Writes the blend's positions and normals into `mesh`, the entity's copy: the mesh's own
    /// normals turned as the surface turns, each by the rotation from its vertex's normal over
    /// its own triangles (the mesh's, seams and hard edges split) in the mesh's shape to the
    /// one in the blend, so that they stay as authored where the blend leaves the surface as it
    /// was and hard edges stay hard; smooth normals for a mesh without normals of its own.
    pub(super) fn write(&mut self, mesh: &mut Mesh) {
        let map = self.welded.to_welded();
        write_positions(mesh, map, &self.out);
        let Some(authored) = &mut self.authored else {
            deform_core::mesh::vertex_normals_into(
                &self.out,
                self.welded.mesh().triangles(),
                &mut self.normals,
            );
            write_normals(mesh, map, &self.normals);
            return;
        };
        for (p, &w) in authored.positions.iter_mut().zip(map) {
            *p = self.out[w as usize];
        }
        deform_core::mesh::vertex_normals_into(
            &authored.positions,
            &authored.triangles,
            &mut authored.blended,
        );
        if let Ok(VertexAttributeValues::Float32x3(n)) =
            mesh.try_attribute_mut(Mesh::ATTRIBUTE_NORMAL)
        {
            for (((dst, own), &from), &to) in n
                .iter_mut()
                .zip(&authored.normals)
                .zip(&authored.shape)
                .zip(&authored.blended)
            {
                // a vertex whose own normal is not one takes the blend's; one whose triangles
                // have no normal keeps its own
                let usable = own.is_finite() && own.length_squared() > 1e-12;
                *dst = if !usable {
                    to
                } else if from.length_squared() > 1e-12 && to.length_squared() > 1e-12 {
                    (Quat::from_rotation_arc(from, to) * *own).normalize_or(to)
                } else {
                    *own
                }
                .to_array();
            }
        }
    }

    /// Starts reading the saved model (`saved`) or building the reduced model, or takes it up
    /// once made (the next blend then uses it); a failure, or a saved model refused, is
    /// reported as a [`PoseBlendFailed`]. A model made from another saved model than `saved` is
    /// made again.
    pub(super) fn reduce(&mut self, commands: &mut Commands, entity: Entity, saved: SavedModel) {
        let asked = match &saved {
            SavedModel::Loaded(id, _) => Some(*id),
            SavedModel::None | SavedModel::Loading => None,
        };
        if !matches!(self.reduced, ReducedPhase::None) && asked != self.reduced_from {
            if !matches!(saved, SavedModel::Loading) {
                drop_off_frame(std::mem::take(&mut self.reduced));
                self.shown_method = None;
            }
            return;
        }
        match &mut self.reduced {
            ReducedPhase::None => self.queue_model(saved),
            ReducedPhase::Building(job) => match job.poll() {
                Some(Ok(made)) => self.take_up_model(commands, entity, made),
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

    /// Queues the reduced model's job: the saved model read (and checked against the poses),
    /// or, without one or when it is refused, built.
    fn queue_model(&mut self, saved: SavedModel) {
        let interp = self.interp.clone();
        let (from, bytes) = match saved {
            SavedModel::Loading => return,
            SavedModel::None => (None, None),
            SavedModel::Loaded(id, bytes) => (Some(id), Some(bytes)),
        };
        self.reduced_from = from;
        self.reduced = ReducedPhase::Building(Job::queue(move || {
            let refused = match bytes.map(|b| ReducedInterpolator::from_bytes(&b, &interp)) {
                Some(Ok(model)) => {
                    return Ok(MadeModel {
                        model,
                        loaded: true,
                        refused: None,
                    });
                }
                Some(Err(e)) => Some(e),
                None => None,
            };
            let model = ReducedInterpolator::new(&interp, &ReducedOptions::default())?;
            Ok(MadeModel {
                model,
                loaded: false,
                refused,
            })
        }));
    }

    fn take_up_model(&mut self, commands: &mut Commands, entity: Entity, made: MadeModel) {
        if let Some(refused) = made.refused {
            let error = PoseBlendError::SavedModel(refused);
            warn!("pose blend {entity}: {error}");
            commands.trigger(PoseBlendFailed {
                entity,
                stage: PoseBlendStage::ReducedModel,
                error,
            });
        }
        let workspace = made.model.workspace();
        self.reduced = ReducedPhase::Ready(Box::new(ReadyModel {
            model: made.model,
            workspace,
            loaded: made.loaded,
        }));
        self.shown_method = None;
    }
}

pub(super) fn build(
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    normals: Option<Vec<Vec3>>,
    poses: Vec<Vec<Vec3>>,
    reference: usize,
) -> Result<Box<BlendReady>, PoseBlendError> {
    let welded = WeldedMesh::with_default_tolerance(&positions, &triangles)
        .map_err(|e| PoseBlendError::Mesh(e.into()))?;
    let authored = normals
        .filter(|n| n.len() == positions.len())
        .map(|normals| AuthoredNormals {
            normals,
            shape: deform_core::mesh::vertex_normals(&positions, &triangles),
            triangles: triangles.clone(),
            positions: positions.clone(),
            blended: Vec::new(),
        });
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
        reduced_from: None,
        guard_warned: false,
        poisson_warned: false,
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
        authored,
    }))
}
