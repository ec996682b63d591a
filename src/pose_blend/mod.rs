//! [`PoseBlend`]: a mesh blended between K poses with weights, every frame the weights change,
//! by linear, Poisson or dihedral-angle shape interpolation ([`deform_core::interpolation`]),
//! or the dihedral method's reduced model.
//! The poses come from a [`PoseSet`] asset or from the mesh's own morph targets (glTF), and the
//! weights can follow the entity's `MorphWeights`, so a glTF morph animation plays through the
//! nonlinear blend. [`PoseBlendState::bake`] samples blends back into morph targets, for playback
//! at no CPU cost.

use bevy::camera::primitives::Aabb;
use bevy::mesh::morph::{MAX_MORPH_WEIGHTS, MeshMorphWeights, MorphAttributes, MorphWeights};
use bevy::mesh::{Mesh, Mesh3d, VertexAttributeValues};
use bevy::prelude::*;
use std::sync::Arc;

use deform_core::interpolation::{
    DihedralParams, DihedralReport, InterpolationError, InterpolationMethod,
    InterpolationWorkspace, PoseInterpolator, ReducedInterpolator, ReducedOptions, ReducedParams,
    ReducedReport, ReducedWorkspace,
};
use deform_core::weld::WeldedMesh;
use thiserror::Error;

use bevy::ecs::lifecycle::HookContext;
use bevy::ecs::world::DeferredWorld;

use crate::components::Deformable;
use crate::convert::{MeshConversionError, mesh_triangles};
use crate::plugin::systems::prepare::prepare_deformers;
use crate::plugin::systems::write_back::write_back;
use crate::plugin::upload::{KeptBounds, VertexUploads, refresh_bounds};
use crate::plugin::{DeformSettings, DeformSystems, Job, deform_schedule, drop_off_frame};

/// [`PoseBlend`]s and [`PoseSet`] assets. Needs [`DeformPlugin`](crate::plugin::DeformPlugin)
/// added before it (its system sets and schedule); [`DeformPlugins`](crate::plugin::DeformPlugins)
/// adds both.
#[derive(Debug, Clone, Copy, Default)]
pub struct PoseBlendPlugin;

impl Plugin for PoseBlendPlugin {
    fn build(&self, app: &mut App) {
        let schedule = deform_schedule(app, "PoseBlendPlugin");
        init_pose_sets(app);
        app.register_type::<PoseBlend>()
            .register_type::<PoseSource>()
            .register_type::<BlendMethod>()
            .register_type::<crate::pose_driver::PoseDriver>()
            .add_systems(
                schedule,
                (
                    prepare_blends
                        .in_set(DeformSystems::Prepare)
                        .after(prepare_deformers),
                    (
                        crate::pose_driver::drive_poses
                            .run_if(any_with_component::<crate::pose_driver::PoseDriver>),
                        follow_morph_weights,
                        apply_blends,
                        start_blend_builds,
                    )
                        .chain()
                        .in_set(DeformSystems::Writeback)
                        .after(write_back),
                )
                    // an app with no pose blend pays for none of their systems
                    .run_if(any_with_component::<PoseBlend>),
            );
    }
}

/// Registers the [`PoseSet`] asset once (the pose-blend and transfer-asset plugins both need it).
pub(crate) fn init_pose_sets(app: &mut App) {
    if !app.world().contains_resource::<Assets<PoseSet>>() {
        app.init_asset::<PoseSet>();
    }
}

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
    /// Dihedral angles and edge lengths (Winkler et al. 2010), reconstructed linearly (Wang et
    /// al. 2012) with orthonormalized frames: handles full turns; costs a few
    /// conjugate-gradient iterations per change of weights. When they do not converge within
    /// their budget the blend goes on from there in the next frames.
    Dihedral,
    /// The dihedral method's reduced model (`deform_core::interpolation::reduced`): built once
    /// per pose set from converged dihedral blends (seconds, on the async compute pool, the
    /// first time this method is asked for), then a blend costs a fraction of a millisecond per
    /// change of weights, with nothing left to converge in later frames. The model is checked
    /// against the full dihedral blend when it is built and refined where it misses
    /// (`ReducedCertificate`); a model that cannot meet its bound is refused (a
    /// [`PoseBlendFailed`]) and the blend stays [`BlendMethod::Dihedral`]'s, as it is until the
    /// model is built. Weights whose blend the model's run-time guard refuses (far outside the
    /// box it was built for) are blended by the dihedral method instead, with one warning.
    /// [`PoseBlendState::bake`] bakes the dihedral method's converged blends.
    Reduced,
}

impl BlendMethod {
    fn core(self) -> InterpolationMethod {
        match self {
            BlendMethod::Linear => InterpolationMethod::Linear,
            BlendMethod::Poisson => InterpolationMethod::Poisson,
            BlendMethod::Dihedral | BlendMethod::Reduced => InterpolationMethod::Dihedral {
                orthonormalize: true,
            },
        }
    }
}

/// Where a [`PoseBlend`]'s poses come from.
#[derive(Debug, Clone, PartialEq, Reflect)]
pub enum PoseSource {
    /// A [`PoseSet`] asset: one weight per pose; [`PoseBlend::reference`] names the pose that
    /// takes what the weights leave.
    Set(Handle<PoseSet>),
    /// The mesh's own morph targets (as a glTF file brings them): pose k is the mesh moved by
    /// target k's position deltas, one weight per target, and the mesh itself is the reference,
    /// exactly as Bevy's `MorphWeights` read. The entity's copy of the mesh has no morph targets,
    /// so the GPU does not add them again.
    MorphTargets,
}

impl From<Handle<PoseSet>> for PoseSource {
    fn from(set: Handle<PoseSet>) -> Self {
        PoseSource::Set(set)
    }
}

/// Blends the entity's mesh between poses with `weights`, used as Bevy's `MorphWeights` are:
/// what they leave (`1 − Σ w`) goes to the reference pose, and values outside [0, 1]
/// extrapolate. The blend is recomputed when the weights, the method or the poses change, and
/// written into the entity's own copy of the mesh, with smooth normals; the precomputation runs
/// on the async compute pool. Do not put it on a [`Deformable`]
/// too: one added beside a `Deformable` is refused (removed again, with a
/// [`PoseBlendFailed`] event). The plugin manages [`PoseBlendState`] beside it (a required
/// component) and removes it with it.
///
/// ```no_run
/// # use bevy::prelude::*;
/// # use bevy_deform::prelude::*;
/// # fn f(mut commands: Commands, scene_mesh: Entity, set: Handle<PoseSet>, mesh: Handle<Mesh>) {
/// // poses from an asset, blended with the dihedral-angle method
/// commands.spawn((
///     Mesh3d(mesh),
///     PoseBlend::new(set, vec![0.0, 0.5, 0.5]).with_method(BlendMethod::Dihedral),
/// ));
/// // a glTF mesh's own morph targets, following the MorphWeights its animation drives
/// commands.entity(scene_mesh).insert(PoseBlend::from_morph_targets());
/// # }
/// ```
#[derive(Component, Debug, Clone, PartialEq, Reflect)]
#[reflect(Component)]
#[require(PoseBlendState)]
#[component(on_add = refuse_beside_deformable, on_remove = remove_managed_state)]
pub struct PoseBlend {
    /// The poses.
    pub poses: PoseSource,
    /// One weight per pose (per morph target for [`PoseSource::MorphTargets`]).
    pub weights: Vec<f32>,
    /// The method.
    pub method: BlendMethod,
    /// For [`PoseSource::Set`]: the pose the others are measured from, which takes what the
    /// weights leave; changing it rebuilds the precomputation.
    pub reference: usize,
    /// Copy `weights` every frame from the entity's morph weights (its `MeshMorphWeights`, which
    /// a glTF scene points at the node's animated `MorphWeights`, or a `MorphWeights` of its own).
    pub follow_morph_weights: bool,
    /// For [`BlendMethod::Dihedral`] (and [`BlendMethod::Reduced`] until its model is built): a
    /// frame's frame solve stays within this many milliseconds
    /// (`DihedralParams::time_budget`: no iteration starts that the last one's time says would end
    /// past it; the first always runs). A solve it stops goes on in the next frames, as one
    /// solve, while the weights stay; the shape shown is the last iterate's. `None` (default), or
    /// a value that is not a finite non-negative number of milliseconds, for no limit beyond the
    /// 40 iterations a frame of `DihedralParams::default()`. The rest of a blend (blending,
    /// positions, placement) is a fixed cost on top.
    pub time_budget_ms: Option<f32>,
}

impl PoseBlend {
    /// A Poisson blend of `poses` with `weights`, pose 0 the reference.
    pub fn new(poses: impl Into<PoseSource>, weights: Vec<f32>) -> Self {
        Self {
            poses: poses.into(),
            weights,
            method: BlendMethod::default(),
            reference: 0,
            follow_morph_weights: false,
            time_budget_ms: None,
        }
    }

    /// A Poisson blend of the mesh's own morph targets, following its morph weights.
    pub fn from_morph_targets() -> Self {
        Self {
            follow_morph_weights: true,
            ..Self::new(PoseSource::MorphTargets, Vec::new())
        }
    }

    /// The same with another method.
    pub fn with_method(mut self, method: BlendMethod) -> Self {
        self.method = method;
        self
    }

    /// The same with another reference pose.
    pub fn with_reference(mut self, reference: usize) -> Self {
        self.reference = reference;
        self
    }

    /// The same with a per-frame time budget for the dihedral frame solve
    /// ([`PoseBlend::time_budget_ms`]).
    pub fn with_time_budget_ms(mut self, ms: f32) -> Self {
        self.time_budget_ms = Some(ms);
        self
    }
}

fn refuse_beside_deformable(mut world: DeferredWorld, context: HookContext) {
    if world.get::<Deformable>(context.entity).is_some() {
        let entity = context.entity;
        let error = PoseBlendError::BesideDeformable;
        warn!("pose blend {entity} refused: {error}");
        world
            .commands()
            .entity(entity)
            .try_remove::<(PoseBlend, PoseBlendState)>();
        world.commands().trigger(PoseBlendFailed { entity, error });
    }
}

fn remove_managed_state(mut world: DeferredWorld, context: HookContext) {
    world
        .commands()
        .entity(context.entity)
        .try_remove::<PoseBlendState>();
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
    /// [`PoseSource::MorphTargets`] on a mesh without morph targets.
    #[error("the mesh has no morph targets")]
    NoMorphTargets,
    /// The mesh's morph targets do not cover its vertices a whole number of times.
    #[error("the mesh has {found} morph-target entries, not a multiple of its {vertices} vertices")]
    MorphTargetLayout {
        /// Entries found.
        found: usize,
        /// Vertex count.
        vertices: usize,
    },
    /// The weight count does not match the poses (or morph targets).
    #[error("{found} weights for {expected} poses")]
    WeightCount {
        /// What the poses need.
        expected: usize,
        /// What was given.
        found: usize,
    },
    /// [`PoseBlendState::bake`] before the precomputation finished.
    #[error("the blend is not ready yet")]
    NotReady,
    /// The entity also has a [`Deformable`].
    #[error(
        "the entity also has a Deformable: an entity is deformed by handles or blended between poses, not both"
    )]
    BesideDeformable,
    /// More samples than Bevy's morph targets can hold.
    #[error("{count} samples: Bevy plays at most {MAX_MORPH_WEIGHTS} morph targets")]
    TooManySamples {
        /// Samples asked for.
        count: usize,
    },
}

/// Triggered on a [`PoseBlend`] entity when its precomputation finished and it blends (again
/// after new poses, a new reference or a new mesh).
#[derive(EntityEvent, Debug, Clone)]
pub struct PoseBlendReady {
    /// The entity.
    pub entity: Entity,
}

/// Triggered on a [`PoseBlend`] entity whose poses cannot be used (the entity is left exactly
/// as it was, its mesh and morph weights included, and is tried again when its `PoseBlend`, its
/// mesh or its pose set change), or whose weights are refused (not finite, or a wrong count:
/// the last blend stays shown, and the same weights are not tried again).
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
    /// The mesh the blend was made from (the user's, not the entity's copy), to make it again
    /// from when the poses change.
    source: Option<Handle<Mesh>>,
    /// The entity's morph weights, taken off it by a morph-target blend (so the GPU does not
    /// morph the blend again).
    morph_weights: Option<MeshMorphWeights>,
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

    /// Samples blends into morph targets: a copy of `mesh` (the [`PoseBlend`]'s mesh, as the
    /// entity's `Mesh3d` now holds it) at the reference pose, with one morph target (position and
    /// normal deltas) per weight vector in `samples`, named after its weights. Play it back with
    /// Bevy's `MorphWeights` (and `MeshMorphWeights`) at no CPU cost: weight 1 on target k shows
    /// sample k.
    pub fn bake(
        &self,
        mesh: &Mesh,
        method: BlendMethod,
        samples: &[Vec<f32>],
    ) -> Result<Mesh, PoseBlendError> {
        let BlendPhase::Ready(ready) = &self.phase else {
            return Err(PoseBlendError::NotReady);
        };
        if samples.len() > MAX_MORPH_WEIGHTS {
            return Err(PoseBlendError::TooManySamples {
                count: samples.len(),
            });
        }
        let triangles = ready.welded.mesh().triangles();
        let map = ready.welded.to_welded();
        let mut ws = ready.interp.workspace();
        // offline: the frame solve runs to convergence, not to a frame's budget
        ws.set_dihedral_params(DihedralParams::converged());
        let mut out = vec![Vec3::ZERO; ready.interp.vertex_count()];
        let reference = ready.interp.reference();
        let mut base_weights = vec![0.0; ready.interp.pose_count()];
        base_weights[reference] = 1.0;
        ready.interp.blend(
            InterpolationMethod::Linear,
            &base_weights,
            &mut out,
            &mut ws,
        )?;
        let base = out.clone();
        let base_normals = deform_core::mesh::vertex_normals(&base, triangles);
        let mut targets = Vec::with_capacity(samples.len() * map.len());
        let mut w = Vec::new();
        for weights in samples {
            ready.pose_weights(weights, &mut w)?;
            ready.interp.blend(method.core(), &w, &mut out, &mut ws)?;
            let normals = deform_core::mesh::vertex_normals(&out, triangles);
            targets.extend(map.iter().map(|&v| {
                let v = v as usize;
                MorphAttributes {
                    position: out[v] - base[v],
                    normal: normals[v] - base_normals[v],
                    ..Default::default()
                }
            }));
        }
        let mut baked = copy_without_morph_targets(mesh).map_err(MeshConversionError::from)?;
        let (positions, normals): (Vec<[f32; 3]>, Vec<[f32; 3]>) = map
            .iter()
            .map(|&v| {
                (
                    base[v as usize].to_array(),
                    base_normals[v as usize].to_array(),
                )
            })
            .unzip();
        baked.insert_attribute(Mesh::ATTRIBUTE_POSITION, positions);
        baked.insert_attribute(Mesh::ATTRIBUTE_NORMAL, normals);
        baked.set_morph_targets(targets);
        baked.set_morph_target_names(
            samples
                .iter()
                .map(|w| {
                    let w: Vec<String> = w.iter().map(|x| format!("{x}")).collect();
                    format!("{method:?} {}", w.join(","))
                })
                .collect(),
        );
        Ok(baked)
    }
}

/// `mesh`'s attributes and indices in a new mesh, without its morph targets.
fn copy_without_morph_targets(mesh: &Mesh) -> Result<Mesh, bevy::mesh::MeshAccessError> {
    let mut copy = Mesh::new(mesh.primitive_topology(), mesh.asset_usage);
    for (attribute, values) in mesh.try_attributes()? {
        copy.insert_attribute(*attribute, values.clone());
    }
    if let Some(indices) = mesh.try_indices_option()? {
        copy.insert_indices(indices.clone());
    }
    Ok(copy)
}

#[derive(Default)]
enum BlendPhase {
    #[default]
    Waiting,
    /// Precomputing, with the entity's copy of the mesh to show once it is done.
    Building(Job<(Box<BlendReady>, Mesh), PoseBlendError>),
    Ready(Box<BlendReady>),
    Failed,
}

/// The reduced model of a ready blend: not asked for yet, building, built (with its
/// workspace) or failed.
#[derive(Default)]
enum ReducedPhase {
    #[default]
    None,
    Building(Job<ReducedInterpolator, InterpolationError>),
    Ready(Box<(ReducedInterpolator, ReducedWorkspace)>),
    Failed,
}

struct BlendReady {
    /// Shared with the reduced model's build.
    interp: Arc<PoseInterpolator>,
    reduced: ReducedPhase,
    /// Whether the reduced model's guard has refused a blend (warned once).
    guard_warned: bool,
    /// Whether pose 0 is the mesh itself and the weights are the morph targets' (1..K).
    morph_targets: bool,
    welded: WeldedMesh,
    /// The entity's private copy of the mesh (set when the precomputation is taken up).
    mesh: Handle<Mesh>,
    poses: Option<AssetId<PoseSet>>,
    reference: usize,
    /// The weights and method of the blend now in the mesh (`None`: nothing final shown yet).
    shown_weights: Vec<f32>,
    shown_method: Option<BlendMethod>,
    workspace: InterpolationWorkspace,
    /// Per-blend buffers: the interpolator's weights, the positions and the normals.
    weights: Vec<f64>,
    out: Vec<Vec3>,
    normals: Vec<Vec3>,
}

impl BlendReady {
    /// The interpolator's weights (one per pose) for a [`PoseBlend`]'s `weights`, into `out`.
    fn pose_weights(&self, weights: &[f32], out: &mut Vec<f64>) -> Result<(), PoseBlendError> {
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

    /// Starts building the reduced model, or takes it up once built (the next blend then uses
    /// it); a failure is reported as a [`PoseBlendFailed`] and the dihedral blend stays.
    fn reduce(&mut self, commands: &mut Commands, entity: Entity) {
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
                    commands.trigger(PoseBlendFailed { entity, error });
                }
                None => {}
            },
            ReducedPhase::Ready(_) | ReducedPhase::Failed => {}
        }
    }
}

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
fn prepare_blends(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    sets: Res<Assets<PoseSet>>,
    mut set_events: MessageReader<AssetEvent<PoseSet>>,
    mut blends: Query<BlendEntity>,
) {
    let edited_sets = set_events
        .read()
        .filter_map(|e| match e {
            AssetEvent::Modified { id } => Some(*id),
            _ => None,
        })
        .collect::<Vec<_>>();
    for (entity, blend, mut mesh3d, mut state, morph_weights) in &mut blends {
        let set = match &blend.poses {
            PoseSource::Set(h) => Some(h.id()),
            PoseSource::MorphTargets => None,
        };
        let set_edited = set.is_some_and(|id| edited_sets.contains(&id));
        let state = &mut *state;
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
        match &mut state.phase {
            BlendPhase::Waiting => {
                let handle = state.source.clone().unwrap_or_else(|| mesh3d.0.clone());
                let Some(source) = meshes.get(&handle) else {
                    continue;
                };
                let (positions, triangles) = match mesh_triangles(source) {
                    Ok(v) => v,
                    Err(e) => {
                        fail(&mut commands, entity, &mut state.phase, e.into());
                        continue;
                    }
                };
                let (poses, reference, copy) = match &blend.poses {
                    PoseSource::Set(handle) => {
                        let Some(set) = sets.get(handle) else {
                            continue;
                        };
                        (set.poses.clone(), blend.reference, source.clone())
                    }
                    PoseSource::MorphTargets => {
                        let made = morph_target_poses(source, &positions).and_then(|poses| {
                            let copy = copy_without_morph_targets(source)
                                .map_err(|e| PoseBlendError::Mesh(e.into()))?;
                            Ok((poses, copy))
                        });
                        match made {
                            Ok((poses, copy)) => (poses, 0, copy),
                            Err(e) => {
                                fail(&mut commands, entity, &mut state.phase, e);
                                continue;
                            }
                        }
                    }
                };
                state.source = Some(handle);
                state.phase = BlendPhase::Building(Job::queue(move || {
                    build(positions, triangles, poses, reference).map(|mut ready| {
                        ready.poses = set;
                        ready.morph_targets = set.is_none();
                        (ready, copy)
                    })
                }));
            }
            BlendPhase::Building(job) => {
                let Some(result) = job.poll() else {
                    continue;
                };
                match result {
                    Ok((mut ready, copy)) => {
                        // the entity's own copy of the mesh, shown from now on
                        ready.mesh = meshes.add(copy);
                        mesh3d.0 = ready.mesh.clone();
                        if ready.morph_targets
                            && let Some(weights) = morph_weights
                        {
                            state.morph_weights = Some(weights.clone());
                            commands.entity(entity).try_remove::<MeshMorphWeights>();
                        }
                        state.phase = BlendPhase::Ready(ready);
                        commands.trigger(PoseBlendReady { entity });
                    }
                    Err(e) => fail(&mut commands, entity, &mut state.phase, e),
                }
            }
            BlendPhase::Ready(ready) => {
                if blend.method == BlendMethod::Reduced {
                    ready.reduce(&mut commands, entity);
                }
            }
            BlendPhase::Failed => {}
        }
    }
}

/// Starts the precomputations and reduced models asked for this frame on the async pool, once
/// the frame's solves and blends are over (the last of
/// [`DeformSystems::Writeback`]'s pose-blend systems),
/// so that their first moments do not run beside them.
fn start_blend_builds(mut blends: Query<&mut PoseBlendState>) {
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

fn build(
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

fn fail(commands: &mut Commands, entity: Entity, phase: &mut BlendPhase, error: PoseBlendError) {
    warn!("pose blend {entity} cannot blend: {error}");
    commands.trigger(PoseBlendFailed { entity, error });
    *phase = BlendPhase::Failed;
}

/// Whether two weight vectors are the same setting, bit for bit (so refused NaN weights are the
/// same weights next frame, not new ones to try again).
fn same_weights(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Copies morph weights into the [`PoseBlend`]s that follow them.
fn follow_morph_weights(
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
fn apply_blends(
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
        ready.workspace.set_dihedral_params(DihedralParams {
            time_budget: crate::components::time_budget(blend.time_budget_ms),
            ..DihedralParams::default()
        });
        let mut weights = std::mem::take(&mut ready.weights);
        let mut result = ready.pose_weights(&blend.weights, &mut weights);
        let ready = &mut **ready;
        // the reduced model once built; the dihedral blend (or the method's own) until then
        let reduced = match (&mut ready.reduced, blend.method) {
            (ReducedPhase::Ready(model), BlendMethod::Reduced) => Some(model),
            _ => None,
        };
        let mut full = reduced.is_none();
        if result.is_ok() {
            result = match reduced {
                Some(model) => {
                    let (model, ws) = &mut **model;
                    match model.blend(&weights, &ReducedParams::default(), &mut ready.out, ws) {
                        // weights the model's guard refuses: the full blend this frame
                        Err(error @ InterpolationError::ReducedGuard { .. }) => {
                            if !ready.guard_warned {
                                ready.guard_warned = true;
                                warn!("pose blend {entity}: {error}; the dihedral blend stands in");
                            }
                            full = true;
                            ready.interp.blend(
                                blend.method.core(),
                                &weights,
                                &mut ready.out,
                                &mut ready.workspace,
                            )
                        }
                        other => other.map(|_| ()),
                    }
                }
                None => ready.interp.blend(
                    blend.method.core(),
                    &weights,
                    &mut ready.out,
                    &mut ready.workspace,
                ),
            }
            .map_err(PoseBlendError::from);
        }
        ready.weights = weights;
        ready.shown_weights.clone_from(&blend.weights);
        ready.shown_method = Some(blend.method);
        if let Err(error) = result {
            // the previous blend stays in the mesh; the same weights are not retried
            warn!("pose blend {entity}: {error}");
            commands.trigger(PoseBlendFailed { entity, error });
            continue;
        }
        // a dihedral frame solve that ran out of iterations goes on from here next frame
        if full
            && matches!(blend.method, BlendMethod::Dihedral | BlendMethod::Reduced)
            && ready
                .workspace
                .dihedral_report()
                .is_some_and(|r| !r.converged)
        {
            ready.shown_method = None;
        }
        let Some((mesh, keep_bounds)) =
            uploads.mesh_mut(&mut meshes, ready.mesh.id(), settings.direct_upload)
        else {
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
        deform_core::mesh::vertex_normals_into(
            &ready.out,
            ready.welded.mesh().triangles(),
            &mut ready.normals,
        );
        if let Ok(VertexAttributeValues::Float32x3(n)) =
            mesh.try_attribute_mut(Mesh::ATTRIBUTE_NORMAL)
        {
            for (dst, &w) in n.iter_mut().zip(map) {
                *dst = ready.normals[w as usize].to_array();
            }
        }
        refresh_bounds(mesh, keep_bounds, bounds.get_mut(entity).ok());
    }
}
