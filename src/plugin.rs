//! [`DeformPlugin`], its system sets, events and systems.

use std::collections::{HashMap, HashSet};

use std::sync::{Arc, Weak};
use std::time::Instant;

use bevy::asset::AssetEventSystems;
use bevy::ecs::schedule::{InternedScheduleLabel, ScheduleLabel};
use bevy::math::Affine3A;
use bevy::mesh::{Mesh, Mesh3d, VertexAttributeValues};
use bevy::prelude::*;
use bevy::tasks::futures::check_ready;
use bevy::tasks::{AsyncComputeTaskPool, Task};
use deform_core::arap::{
    Acceleration, ArapEnergy, ArapError, ArapOperators, ArapOptions, ArapParams, ArapSolver,
    ArapWorkspace, Handle as CoreHandle, HandleTargets,
};
use deform_core::glam::DMat3;
use deform_core::linalg::Parallelism;
use deform_core::poisson::{
    BoundaryDeformer, BoundaryWorkspace, HandleTransform, PoissonError, PoissonOperator,
};
use deform_core::weld::WeldedMesh;
use thiserror::Error;

use crate::components::*;
use crate::convert::{MeshConversionError, mesh_triangles};

/// Adds As-Rigid-As-Possible deformation of [`Deformable`] meshes by [`DeformHandle`]s.
///
/// ```no_run
/// # use bevy::prelude::*;
/// # use bevy_deform::prelude::*;
/// App::new().add_plugins((MinimalPlugins, DeformPlugin::default()));
/// ```
#[derive(Debug, Clone)]
pub struct DeformPlugin {
    schedule: InternedScheduleLabel,
    parallel: bool,
    defaults: Deformable,
}

impl Default for DeformPlugin {
    fn default() -> Self {
        Self {
            schedule: PostUpdate.intern(),
            parallel: true,
            defaults: Deformable::default(),
        }
    }
}

impl DeformPlugin {
    /// Runs the systems in `schedule` instead of `PostUpdate` (they stay ordered after transform
    /// propagation and before asset events when the schedule is `PostUpdate`).
    pub fn in_schedule(mut self, schedule: impl ScheduleLabel) -> Self {
        self.schedule = schedule.intern();
        self
    }

    /// Whether each deformable's local step uses rayon (default true). Deformables are always
    /// solved in parallel with each other.
    pub fn with_parallel_local_step(mut self, parallel: bool) -> Self {
        self.parallel = parallel;
        self
    }

    /// The settings an entity spawned with [`DeformableDefaults`] gets (instead of
    /// `Deformable::default()`), so an app sets its method, energy, iteration count and budget
    /// once.
    pub fn with_defaults(mut self, defaults: Deformable) -> Self {
        self.defaults = defaults;
        self
    }
}

/// Settings shared by every deformable, from the plugin's builder.
#[derive(Resource, Debug, Clone, Reflect)]
#[reflect(Resource)]
pub struct DeformSettings {
    /// Whether a deformable's local step uses rayon.
    pub parallel_local_step: bool,
    /// What [`DeformableDefaults`] inserts ([`DeformPlugin::with_defaults`]).
    pub defaults: Deformable,
}

/// Put on a mesh entity instead of a [`Deformable`] to get the plugin's default settings
/// ([`DeformPlugin::with_defaults`]); the plugin inserts the `Deformable` when the marker is
/// added (an explicit `Deformable` on the same entity wins).
#[derive(Component, Debug, Clone, Copy, Default, Reflect)]
#[reflect(Component)]
pub struct DeformableDefaults;

fn insert_defaults(
    add: On<Add, DeformableDefaults>,
    mut commands: Commands,
    settings: Res<DeformSettings>,
    existing: Query<(), With<Deformable>>,
) {
    if !existing.contains(add.entity) {
        commands
            .entity(add.entity)
            .insert(settings.defaults.clone());
    }
}

/// The plugin's systems, in the order they run (chained), by default in `PostUpdate` after
/// [`TransformSystems::Propagate`] and before [`AssetEventSystems`], so that handle transforms are
/// final and the mesh's bounds are recomputed in the same frame.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DeformSystems {
    /// Starts precomputation for new deformables (on the async compute pool), collects finished
    /// precomputations and refactorizations, and restarts them when the handle set changed.
    /// Run systems that add or remove handles before this.
    Prepare,
    /// Reads every handle's transform into its deformable's targets. Move handles before this.
    SyncHandles,
    /// Runs the ARAP iterations (or the Poisson solve) of every ready deformable, in parallel
    /// across deformables.
    Solve,
    /// Writes positions, normals and tangents into each deformable's mesh, in place.
    Writeback,
}

/// Triggered on a deformable when its precomputation finished and it can be deformed.
#[derive(EntityEvent, Debug, Clone)]
pub struct DeformerReady {
    /// The deformable.
    pub entity: Entity,
}

/// Triggered on a deformable that cannot be deformed; it is left as it was.
#[derive(EntityEvent, Debug, Clone)]
pub struct DeformerFailed {
    /// The deformable.
    pub entity: Entity,
    /// Why.
    pub error: DeformError,
}

/// Everything that can go wrong for one deformable.
#[derive(Debug, Clone, Error)]
pub enum DeformError {
    /// The mesh cannot be read.
    #[error("mesh: {0}")]
    Mesh(#[from] MeshConversionError),
    /// The ARAP solver rejected the mesh or the handles.
    #[error("solver: {0}")]
    Solver(#[from] ArapError),
    /// The Poisson method rejected the mesh or the handles.
    #[error("Poisson: {0}")]
    Poisson(#[from] PoissonError),
}

impl Plugin for DeformPlugin {
    fn build(&self, app: &mut App) {
        app.register_type::<Deformable>()
            .register_type::<DeformMethod>()
            .register_type::<DeformHandle>()
            .register_type::<HandleOf>()
            .register_type::<DeformHandles>()
            .register_type::<DeformStats>()
            .register_type::<DeformSettings>()
            .init_resource::<DeformCache>()
            .register_type::<DeformableDefaults>()
            .register_type::<crate::pose_blend::PoseBlend>()
            .init_asset::<crate::pose_blend::PoseSet>()
            .insert_resource(DeformSettings {
                parallel_local_step: self.parallel,
                defaults: self.defaults.clone(),
            })
            .add_observer(insert_defaults);
        #[cfg(feature = "transfer_asset")]
        crate::transfer_asset::register(app);
        let sets = (
            DeformSystems::Prepare,
            DeformSystems::SyncHandles,
            DeformSystems::Solve,
            DeformSystems::Writeback,
        )
            .chain();
        if self.schedule == PostUpdate.intern() {
            app.configure_sets(
                PostUpdate,
                sets.after(TransformSystems::Propagate)
                    .before(AssetEventSystems),
            );
        } else {
            app.configure_sets(self.schedule, sets);
        }
        app.add_systems(
            self.schedule,
            (
                (prepare_deformers, crate::pose_blend::prepare_blends)
                    .chain()
                    .in_set(DeformSystems::Prepare),
                sync_handles.in_set(DeformSystems::SyncHandles),
                solve_deformers.in_set(DeformSystems::Solve),
                (
                    write_back,
                    crate::pose_blend::follow_morph_weights,
                    crate::pose_blend::apply_blends,
                )
                    .chain()
                    .in_set(DeformSystems::Writeback),
            ),
        );
    }
}

/// Operators and factorizations shared between deformables: entities that showed the same mesh
/// asset with the same method and energy share one set of operators ([`ArapOperators`] or
/// [`PoissonOperator`]), and those that also have the same handle layout share one solver
/// ([`ArapSolver`] or [`BoundaryDeformer`], with its numeric factor), so each further instance
/// costs memory in proportion to its vertex count only. Entries are weak: they go when the last
/// user does.
#[derive(Resource, Default)]
pub struct DeformCache {
    operators: HashMap<OperatorsKey, (Weak<WeldedMesh>, WeakOperators)>,
    solvers: HashMap<SolverKey, WeakSolver>,
    /// Computations in flight, with the entity computing them.
    pending_operators: HashMap<OperatorsKey, Entity>,
    pending_solvers: HashMap<SolverKey, Entity>,
}

/// Source asset, energy kind, alpha and weld tolerance bits.
type OperatorsKey = (AssetId<Mesh>, [u64; 3]);
/// Operators identity and the handles' vertices and stiffness bits.
type SolverKey = (usize, Vec<(Vec<u32>, u64)>);

impl DeformCache {
    /// Number of live shared factorizations.
    pub fn solver_count(&self) -> usize {
        self.solvers
            .values()
            .filter(|w| w.upgrade().is_some())
            .count()
    }
}

/// One value per method: the per-topology operators and the per-layout solvers, shared as
/// `Arc`s between instances and held weakly by [`DeformCache`].
#[derive(Clone)]
enum PerMethod<A, P> {
    Arap(A),
    Poisson(P),
}

/// Per-topology operators of one method.
type Operators = PerMethod<Arc<ArapOperators>, Arc<PoissonOperator>>;
type WeakOperators = PerMethod<Weak<ArapOperators>, Weak<PoissonOperator>>;
/// A factorized solver for one handle layout, shared between instances.
type SharedSolver = PerMethod<Arc<ArapSolver>, Arc<BoundaryDeformer>>;
type WeakSolver = PerMethod<Weak<ArapSolver>, Weak<BoundaryDeformer>>;

impl<A, P> PerMethod<Arc<A>, Arc<P>> {
    /// Identity of the shared value (for cache keys).
    fn id(&self) -> usize {
        match self {
            PerMethod::Arap(o) => Arc::as_ptr(o) as *const () as usize,
            PerMethod::Poisson(o) => Arc::as_ptr(o) as *const () as usize,
        }
    }

    fn downgrade(&self) -> PerMethod<Weak<A>, Weak<P>> {
        match self {
            PerMethod::Arap(o) => PerMethod::Arap(Arc::downgrade(o)),
            PerMethod::Poisson(o) => PerMethod::Poisson(Arc::downgrade(o)),
        }
    }
}

impl<A, P> PerMethod<Weak<A>, Weak<P>> {
    fn upgrade(&self) -> Option<PerMethod<Arc<A>, Arc<P>>> {
        match self {
            PerMethod::Arap(o) => o.upgrade().map(PerMethod::Arap),
            PerMethod::Poisson(o) => o.upgrade().map(PerMethod::Poisson),
        }
    }
}

/// One instance's use of a shared solver: its per-frame data.
enum Engine {
    Arap {
        solver: Arc<ArapSolver>,
        targets: HandleTargets,
        workspace: Box<ArapWorkspace>,
        params: ArapParams,
    },
    Poisson {
        deformer: Arc<BoundaryDeformer>,
        workspace: BoundaryWorkspace,
        /// One per region: the handles', then (when some component has no handle) the rest
        /// region's identity.
        transforms: Vec<HandleTransform>,
        rotations: Vec<DMat3>,
        /// Whether a transform changed since the last solve.
        changed: bool,
    },
}

/// What one frame's solve did.
struct FrameSolve {
    energy: f64,
    iterations: usize,
}

impl Engine {
    fn new(shared: SharedSolver, params: ArapParams) -> Self {
        match shared {
            SharedSolver::Arap(solver) => Engine::Arap {
                targets: solver.targets(),
                workspace: Box::new(solver.workspace(&params)),
                solver,
                params,
            },
            SharedSolver::Poisson(deformer) => Engine::Poisson {
                workspace: deformer.workspace(),
                transforms: vec![HandleTransform::IDENTITY; deformer.region_count()],
                rotations: vec![DMat3::IDENTITY; deformer.vertex_count()],
                changed: true,
                deformer,
            },
        }
    }

    fn shared(&self) -> SharedSolver {
        match self {
            Engine::Arap { solver, .. } => SharedSolver::Arap(solver.clone()),
            Engine::Poisson { deformer, .. } => SharedSolver::Poisson(deformer.clone()),
        }
    }

    /// Carries the previous engine's rotations over (ARAP warm start).
    fn warm_start_from(&mut self, old: &Engine) {
        if let (
            Engine::Arap { workspace, .. },
            Engine::Arap {
                workspace: prev, ..
            },
        ) = (self, old)
        {
            workspace.warm_start_from(prev);
        }
    }

    fn set_params(&mut self, new: ArapParams) {
        if let Engine::Arap { params, .. } = self {
            *params = new;
        }
    }

    /// Sets handle `h`'s transform relative to its rest placement; a degenerate one is ignored
    /// (the handle keeps its previous targets).
    fn set_transform(&mut self, h: usize, delta: &Affine3A) {
        if !delta.is_finite() {
            return;
        }
        match self {
            Engine::Arap { targets, .. } => {
                let _ = targets.set_transform(h, delta);
            }
            Engine::Poisson {
                transforms,
                changed,
                ..
            } => {
                let linear = DMat3::from_cols(
                    delta.matrix3.x_axis.as_dvec3(),
                    delta.matrix3.y_axis.as_dvec3(),
                    delta.matrix3.z_axis.as_dvec3(),
                );
                if let (Some(slot), Ok(t)) = (
                    transforms.get_mut(h),
                    HandleTransform::new(linear, delta.translation.as_dvec3()),
                ) && *slot != t
                {
                    *slot = t;
                    *changed = true;
                }
            }
        }
    }

    fn solve(&mut self, positions: &mut [Vec3]) -> Result<FrameSolve, DeformError> {
        match self {
            Engine::Arap {
                solver,
                targets,
                workspace,
                params,
            } => {
                let report = solver.solve(targets, positions, workspace, params)?;
                Ok(FrameSolve {
                    energy: report.energy,
                    iterations: report.iterations,
                })
            }
            Engine::Poisson {
                deformer,
                workspace,
                transforms,
                rotations,
                changed,
            } => {
                if !std::mem::take(changed) {
                    return Ok(FrameSolve {
                        energy: 0.0,
                        iterations: 0,
                    });
                }
                deformer.deform(transforms, positions, workspace)?;
                deformer.vertex_rotations(transforms, rotations)?;
                Ok(FrameSolve {
                    energy: 0.0,
                    iterations: 1,
                })
            }
        }
    }

    /// Per-vertex rotations of the last solve, for normals and tangents.
    fn rotations(&self) -> &[DMat3] {
        match self {
            Engine::Arap { workspace, .. } => workspace.rotations(),
            Engine::Poisson { rotations, .. } => rotations,
        }
    }

    fn factor_bytes(&self) -> usize {
        match self {
            Engine::Arap { solver, .. } => solver.factor_bytes(),
            Engine::Poisson { deformer, .. } => deformer.factor_bytes(),
        }
    }

    /// Heap bytes of this instance's own per-frame data.
    fn heap_bytes(&self) -> usize {
        match self {
            Engine::Arap {
                targets, workspace, ..
            } => workspace.heap_bytes() + targets.as_slice().len() * 24,
            Engine::Poisson {
                transforms,
                rotations,
                workspace,
                ..
            } => {
                transforms.len() * std::mem::size_of::<HandleTransform>()
                    + rotations.len() * std::mem::size_of::<DMat3>()
                    + workspace.heap_bytes()
            }
        }
    }
}

fn operators_key(source: AssetId<Mesh>, d: &Deformable) -> OperatorsKey {
    let (kind, alpha) = match (d.method, d.energy) {
        (DeformMethod::Poisson, _) => (3, 0.0),
        (DeformMethod::Arap, DeformEnergy::Spokes) => (0, 0.0),
        (DeformMethod::Arap, DeformEnergy::SpokesAndRims) => (1, 0.0),
        (DeformMethod::Arap, DeformEnergy::SmoothRotations { alpha }) => (2, alpha),
    };
    (
        source,
        [
            kind,
            alpha.to_bits() as u64,
            d.weld_tolerance.to_bits() as u64,
        ],
    )
}

fn solver_key(ops: &Operators, handles: &[CoreHandle]) -> SolverKey {
    let layout = handles
        .iter()
        .map(|h| {
            let stiffness = match h.constraint {
                deform_core::arap::Constraint::Hard => u64::MAX,
                deform_core::arap::Constraint::Soft { weight } => weight.to_bits(),
            };
            (h.vertices.clone(), stiffness)
        })
        .collect();
    (ops.id(), layout)
}

/// Per-deformable state, managed by the plugin (added to every [`Deformable`]).
#[derive(Component, Default)]
pub struct DeformerState {
    phase: Phase,
}

impl DeformerState {
    /// True once precomputation finished.
    pub fn is_ready(&self) -> bool {
        matches!(self.phase, Phase::Ready(_))
    }

    /// Heap bytes this instance holds on its own (positions, handle targets, solver workspace,
    /// its copy of the source data), excluding the operators and the factorization it may share
    /// with other instances (see [`DeformCache`]).
    pub fn instance_bytes(&self) -> usize {
        let Phase::Ready(ready) = &self.phase else {
            return 0;
        };
        let source = &ready.built.source;
        let own = ready.positions.len() * 12
            + source.positions.len() * 12
            + source.triangles.len() * 12
            + source.normals.as_ref().map_or(0, |n| n.len() * 12)
            + source.tangents.as_ref().map_or(0, |t| t.len() * 16);
        own + ready.active.as_ref().map_or(0, |a| a.engine.heap_bytes())
    }

    /// Bytes of the numeric factor this instance uses (shared with every instance of the same
    /// mesh and handle layout).
    pub fn shared_factor_bytes(&self) -> usize {
        match &self.phase {
            Phase::Ready(ready) => ready.active.as_ref().map_or(0, |a| a.engine.factor_bytes()),
            _ => 0,
        }
    }

    /// The failure, if the deformable failed.
    pub fn error(&self) -> Option<&DeformError> {
        match &self.phase {
            Phase::Failed(e) => Some(e),
            _ => None,
        }
    }
}

/// Each handle's placement relative to its deformable when first seen.
type RestPlacements = HashMap<Entity, Affine3A>;

#[derive(Default)]
enum Phase {
    /// Waiting for the mesh asset.
    #[default]
    Waiting,
    /// Precomputing; with the handles' rest placements to keep when this is a rebuild.
    Building(Task<Result<Built, DeformError>>, RestPlacements),
    Ready(Box<Ready>),
    Failed(DeformError),
}

/// What precomputation starts from: the mesh as first seen.
struct Source {
    positions: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    normals: Option<Vec<Vec3>>,
    tangents: Option<Vec<Vec4>>,
    /// Scalar vertex attributes by name (for [`HandleRegion::Attribute`]).
    groups: HashMap<&'static str, Vec<f32>>,
    /// The entity's private copy of the mesh asset.
    mesh: Handle<Mesh>,
    /// The asset the entity showed when first seen (entities sharing it share operators).
    source_id: AssetId<Mesh>,
}

/// The result of precomputation.
struct Built {
    source: Arc<Source>,
    welded: Arc<WeldedMesh>,
    ops: Operators,
    deformable: Deformable,
}

fn spawn_build(source: Arc<Source>, d: Deformable) -> Task<Result<Built, DeformError>> {
    AsyncComputeTaskPool::get().spawn(async move {
        let welded = WeldedMesh::new(&source.positions, &source.triangles, d.weld_tolerance)
            .map_err(|e| DeformError::Mesh(e.into()))?;
        let ops = match d.method {
            DeformMethod::Arap => {
                let options = ArapOptions {
                    energy: energy_of(d.energy),
                    ..Default::default()
                };
                Operators::Arap(Arc::new(ArapOperators::new(welded.mesh(), options)?))
            }
            DeformMethod::Poisson => {
                Operators::Poisson(Arc::new(PoissonOperator::new(welded.mesh())?))
            }
        };
        Ok(Built {
            source,
            welded: Arc::new(welded),
            ops,
            deformable: d,
        })
    })
}

/// One handle as the solver sees it.
#[derive(Clone, PartialEq)]
struct LayoutEntry {
    entity: Entity,
    handle: DeformHandle,
}

struct ActiveSolver {
    engine: Engine,
    /// The cache key of the shared solver.
    key: SolverKey,
    /// Handle entities in solver handle order, with their rest placement relative to the
    /// deformable.
    handles: Vec<(Entity, Affine3A)>,
}

struct Ready {
    built: Built,
    /// Current welded positions.
    positions: Vec<Vec3>,
    active: Option<ActiveSolver>,
    layout: Vec<LayoutEntry>,
    /// Each handle's placement relative to the deformable when first seen.
    rest_placements: RestPlacements,
    pending: Option<Task<Result<ActiveSolver, DeformError>>>,
    dirty: bool,
    /// Whether the positions changed since they were last written into the mesh.
    needs_write: bool,
}

impl Ready {
    /// Statistics before the first solve: the solver's vertex count, nothing solved yet.
    fn initial_stats(&self) -> DeformStats {
        DeformStats {
            solver_vertices: self.positions.len() as u32,
            ..Default::default()
        }
    }

    fn new(built: Built) -> Self {
        let positions = built.welded.mesh().positions().to_vec();
        Self {
            built,
            positions,
            active: None,
            layout: Vec::new(),
            rest_placements: Default::default(),
            pending: None,
            dirty: true,
            needs_write: false,
        }
    }
}

fn params_of(d: &Deformable, parallel: bool) -> ArapParams {
    ArapParams {
        max_iterations: d.iterations_per_frame as usize,
        tolerance: d.tolerance as f64,
        acceleration: d.accelerate.then_some(Acceleration::DEFAULT),
        // a budget too long for a `Duration` (`Some(f32::MAX)`) is no budget at all
        time_budget: d
            .time_budget_ms
            .filter(|ms| ms.is_finite() && *ms >= 0.0)
            .and_then(|ms| std::time::Duration::try_from_secs_f32(ms / 1e3).ok()),
        parallelism: if parallel {
            Parallelism::Rayon(0)
        } else {
            Parallelism::Sequential
        },
        ..Default::default()
    }
}

fn energy_of(e: DeformEnergy) -> ArapEnergy {
    match e {
        DeformEnergy::Spokes => ArapEnergy::Spokes,
        DeformEnergy::SpokesAndRims => ArapEnergy::SpokesAndRims,
        DeformEnergy::SmoothRotations { alpha } => ArapEnergy::SmoothRotations {
            alpha: alpha as f64,
        },
    }
}

/// Resolves handle regions to welded vertex indices; a vertex claimed by two handles stays with
/// the first. Handles that hold no vertex are skipped.
fn resolve_layout(
    layout: &[LayoutEntry],
    welded: &WeldedMesh,
    source: &Source,
) -> Vec<(Entity, CoreHandle)> {
    let input_positions = &source.positions;
    let mut taken = vec![false; welded.mesh().vertex_count()];
    let mut out = Vec::new();
    for entry in layout {
        let mut vertices = Vec::new();
        let mut take = |input: usize| {
            if let Some(&w) = welded.to_welded().get(input)
                && !taken[w as usize]
            {
                taken[w as usize] = true;
                vertices.push(w);
            }
        };
        match &entry.handle.region {
            HandleRegion::Vertices(v) => v.iter().for_each(|&i| take(i as usize)),
            HandleRegion::Sphere { center, radius } => input_positions
                .iter()
                .enumerate()
                .filter(|(_, p)| p.distance(*center) <= *radius)
                .for_each(|(i, _)| take(i)),
            HandleRegion::Attribute { name, threshold } => match source.groups.get(name.as_str()) {
                Some(values) => values
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| **v >= *threshold)
                    .for_each(|(i, _)| take(i)),
                None => warn!(
                    "handle {}: the mesh has no scalar vertex attribute named `{name}`",
                    entry.entity
                ),
            },
        }
        if vertices.is_empty() {
            continue;
        }
        let handle = match entry.handle.stiffness {
            HandleStiffness::Hard => CoreHandle::hard(vertices),
            HandleStiffness::Soft(w) => CoreHandle::soft(vertices, w as f64),
        };
        out.push((entry.entity, handle));
    }
    out
}

#[allow(clippy::type_complexity)]
fn prepare_deformers(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    settings: Res<DeformSettings>,
    mut cache: ResMut<DeformCache>,
    mut deformables: Query<(
        Entity,
        Ref<Deformable>,
        &mut Mesh3d,
        Option<&mut DeformerState>,
        Option<Ref<DeformHandles>>,
    )>,
    handles: Query<(&DeformHandle, &GlobalTransform)>,
    globals: Query<&GlobalTransform>,
) {
    // entities with a computation in flight (others may wait on them instead of duplicating it)
    let mut busy: HashSet<Entity> = deformables
        .iter()
        .filter(|(_, _, _, state, _)| {
            state.is_some_and(|s| match &s.phase {
                Phase::Building(..) => true,
                Phase::Ready(r) => r.pending.is_some(),
                _ => false,
            })
        })
        .map(|(e, ..)| e)
        .collect();
    for (entity, deformable, mut mesh3d, state, handle_list) in &mut deformables {
        // a change the user made since the last frame (a failed deformable starts over on one)
        let changed = deformable.is_changed()
            || mesh3d.is_changed()
            || handle_list.as_ref().is_some_and(Ref::is_changed);
        let (deformable, handle_list) = (deformable.into_inner(), handle_list.map(Ref::into_inner));
        let Some(mut state) = state else {
            commands.entity(entity).try_insert(DeformerState::default());
            continue;
        };
        match &mut state.phase {
            Phase::Waiting => {
                // wait for the asset; then deform a private copy of it
                let source_id = mesh3d.0.id();
                let key = operators_key(source_id, deformable);
                let shared = cache
                    .operators
                    .get(&key)
                    .and_then(|(w, o)| Some((w.upgrade()?, o.upgrade()?)));
                if shared.is_none()
                    && let Some(owner) = cache.pending_operators.get(&key)
                    && *owner != entity
                    && busy.contains(owner)
                {
                    // another entity is precomputing the same operators: wait for them
                    continue;
                }
                let Some(source) = meshes.get(&mesh3d.0) else {
                    continue;
                };
                let source = source.clone();
                let input = match mesh_triangles(&source) {
                    Ok(v) => v,
                    Err(e) => {
                        fail(&mut commands, entity, &mut state, e.into());
                        continue;
                    }
                };
                let copy = meshes.add(source.clone());
                mesh3d.0 = copy.clone();
                let normals = match source.attribute(Mesh::ATTRIBUTE_NORMAL) {
                    Some(VertexAttributeValues::Float32x3(n)) => {
                        Some(n.iter().map(|v| Vec3::from_array(*v)).collect())
                    }
                    _ => None,
                };
                let tangents = match source.attribute(Mesh::ATTRIBUTE_TANGENT) {
                    Some(VertexAttributeValues::Float32x4(t)) => {
                        Some(t.iter().map(|v| Vec4::from_array(*v)).collect())
                    }
                    _ => None,
                };
                let groups = source
                    .attributes()
                    .filter_map(|(attribute, values)| {
                        let v: Vec<f32> = match values {
                            VertexAttributeValues::Float32(v) => v.clone(),
                            VertexAttributeValues::Uint32(v) => {
                                v.iter().map(|&x| x as f32).collect()
                            }
                            VertexAttributeValues::Sint32(v) => {
                                v.iter().map(|&x| x as f32).collect()
                            }
                            _ => return None,
                        };
                        Some((attribute.name, v))
                    })
                    .collect();
                let (positions, triangles) = input;
                let source = Arc::new(Source {
                    positions,
                    triangles,
                    normals,
                    tangents,
                    groups,
                    mesh: copy,
                    source_id,
                });
                if let Some((welded, ops)) = shared {
                    let built = Built {
                        source,
                        welded,
                        ops,
                        deformable: deformable.clone(),
                    };
                    let ready = Ready::new(built);
                    commands.entity(entity).try_insert(ready.initial_stats());
                    state.phase = Phase::Ready(Box::new(ready));
                    commands.trigger(DeformerReady { entity });
                    continue;
                }
                cache.pending_operators.insert(key, entity);
                busy.insert(entity);
                let task = spawn_build(source, deformable.clone());
                state.phase = Phase::Building(task, RestPlacements::default());
            }
            Phase::Building(task, placements) => {
                let Some(result) = check_ready(task) else {
                    continue;
                };
                match result {
                    Ok(built) => {
                        let key = operators_key(built.source.source_id, &built.deformable);
                        cache.pending_operators.remove(&key);
                        cache
                            .operators
                            .insert(key, (Arc::downgrade(&built.welded), built.ops.downgrade()));
                        let mut ready = Ready::new(built);
                        ready.rest_placements = std::mem::take(placements);
                        commands.entity(entity).try_insert(ready.initial_stats());
                        state.phase = Phase::Ready(Box::new(ready));
                        commands.trigger(DeformerReady { entity });
                    }
                    Err(e) => {
                        // let the others waiting on these operators try for themselves
                        cache.pending_operators.retain(|_, owner| *owner != entity);
                        fail(&mut commands, entity, &mut state, e);
                    }
                }
            }
            Phase::Ready(ready) => {
                if ready.built.deformable.energy != deformable.energy
                    || ready.built.deformable.method != deformable.method
                    // by bits: a NaN tolerance is the same setting next frame, not a new one
                    || ready.built.deformable.weld_tolerance.to_bits()
                        != deformable.weld_tolerance.to_bits()
                {
                    // the operators depend on these: rebuild them from the mesh as first seen
                    // (the mesh holds its current shape until they are ready); the handles keep
                    // their rest placements, so the new solver takes the shape up where it was
                    state.phase = Phase::Building(
                        spawn_build(ready.built.source.clone(), deformable.clone()),
                        std::mem::take(&mut ready.rest_placements),
                    );
                    continue;
                }
                ready.built.deformable = deformable.clone();
                // the current handle layout, in a stable order
                let mut layout: Vec<LayoutEntry> = handle_list
                    .map(|h| h.entities())
                    .unwrap_or(&[])
                    .iter()
                    .filter_map(|&e| {
                        handles.get(e).ok().map(|(h, _)| LayoutEntry {
                            entity: e,
                            handle: h.clone(),
                        })
                    })
                    .collect();
                layout.sort_by_key(|l| l.entity);
                if layout != ready.layout {
                    ready.layout = layout;
                    ready.dirty = true;
                }
                // a handle's rest placement is where it is when first seen
                if let Ok(deformable_global) = globals.get(entity) {
                    let to_local = deformable_global.affine().inverse();
                    for entry in &ready.layout {
                        ready
                            .rest_placements
                            .entry(entry.entity)
                            .or_insert_with(|| {
                                to_local
                                    * handles
                                        .get(entry.entity)
                                        .map(|(_, g)| g.affine())
                                        .unwrap_or_default()
                            });
                    }
                    let live: Vec<Entity> = ready.layout.iter().map(|l| l.entity).collect();
                    ready.rest_placements.retain(|e, _| live.contains(e));
                }
                if let Some(task) = &mut ready.pending
                    && let Some(result) = check_ready(task)
                {
                    ready.pending = None;
                    match result {
                        Ok(mut active) => {
                            cache.pending_solvers.remove(&active.key);
                            cache
                                .solvers
                                .insert(active.key.clone(), active.engine.shared().downgrade());
                            // keep the rotations: the first frames of the new solver are warm
                            if let Some(old) = &ready.active {
                                active.engine.warm_start_from(&old.engine);
                            }
                            ready.active = Some(active);
                        }
                        Err(e) => {
                            cache.pending_solvers.retain(|_, owner| *owner != entity);
                            warn!("deformable {entity}: handle set rejected: {e}");
                        }
                    }
                }
                if ready.dirty && ready.pending.is_none() {
                    ready.dirty = false;
                    let resolved =
                        resolve_layout(&ready.layout, &ready.built.welded, &ready.built.source);
                    if resolved.is_empty() {
                        ready.active = None;
                        continue;
                    }
                    let placements: Vec<(Entity, Affine3A)> = resolved
                        .iter()
                        .map(|(e, _)| {
                            (
                                *e,
                                ready.rest_placements.get(e).copied().unwrap_or_default(),
                            )
                        })
                        .collect();
                    let core_handles: Vec<CoreHandle> =
                        resolved.into_iter().map(|(_, h)| h).collect();
                    let ops = ready.built.ops.clone();
                    let params = params_of(deformable, settings.parallel_local_step);
                    let key = solver_key(&ops, &core_handles);
                    if let Some(shared) = cache.solvers.get(&key).and_then(WeakSolver::upgrade) {
                        // another instance with this mesh and handle layout: share its factor
                        let mut engine = Engine::new(shared, params);
                        if let Some(old) = &ready.active {
                            engine.warm_start_from(&old.engine);
                        }
                        ready.active = Some(ActiveSolver {
                            engine,
                            key,
                            handles: placements,
                        });
                        continue;
                    }
                    if let Some(owner) = cache.pending_solvers.get(&key)
                        && *owner != entity
                        && busy.contains(owner)
                    {
                        // the same factorization is being computed for another instance
                        ready.dirty = true;
                        continue;
                    }
                    cache.pending_solvers.insert(key.clone(), entity);
                    busy.insert(entity);
                    let welded = ready.built.welded.clone();
                    ready.pending = Some(AsyncComputeTaskPool::get().spawn(async move {
                        let shared = build_solver(&ops, &welded, &core_handles)?;
                        Ok(ActiveSolver {
                            engine: Engine::new(shared, params),
                            key,
                            handles: placements,
                        })
                    }));
                }
            }
            Phase::Failed(_) => {
                // what failed may work with other settings, another mesh or other handles: any
                // change the user makes starts it over (a failure is not retried on its own)
                if changed {
                    state.phase = Phase::Waiting;
                }
            }
        }
    }
}

/// Factorizes the solver of one handle layout (on the async pool).
fn build_solver(
    ops: &Operators,
    welded: &WeldedMesh,
    handles: &[CoreHandle],
) -> Result<SharedSolver, DeformError> {
    match ops {
        Operators::Arap(ops) => Ok(SharedSolver::Arap(Arc::new(ArapSolver::new(
            ops.clone(),
            handles,
            Parallelism::Sequential,
        )?))),
        Operators::Poisson(ops) => {
            let mut regions: Vec<Vec<u32>> = handles.iter().map(|h| h.vertices.clone()).collect();
            // components no handle reaches stay at rest, as with ARAP
            let rest = ops.components_without(regions.iter().flatten().copied());
            if !rest.is_empty() {
                regions.push(rest);
            }
            Ok(SharedSolver::Poisson(Arc::new(
                BoundaryDeformer::with_operator(
                    ops.clone(),
                    welded.mesh(),
                    &regions,
                    Parallelism::Sequential,
                )?,
            )))
        }
    }
}

fn fail(commands: &mut Commands, entity: Entity, state: &mut DeformerState, error: DeformError) {
    warn!("deformable {entity} cannot be deformed: {error}");
    commands.trigger(DeformerFailed {
        entity,
        error: error.clone(),
    });
    state.phase = Phase::Failed(error);
}

fn sync_handles(
    mut deformables: Query<(&GlobalTransform, &mut DeformerState, &Deformable)>,
    handles: Query<&GlobalTransform, With<DeformHandle>>,
    settings: Res<DeformSettings>,
) {
    for (global, mut state, deformable) in &mut deformables {
        let Phase::Ready(ready) = &mut state.phase else {
            continue;
        };
        let Some(active) = &mut ready.active else {
            continue;
        };
        // while a refactorization runs on the async pool, the local step stays on one thread so
        // that the two do not fight over the cores (measured: frames 2.2x the median otherwise)
        let parallel = settings.parallel_local_step && ready.pending.is_none();
        active.engine.set_params(params_of(deformable, parallel));
        let to_local = global.affine().inverse();
        for (h, (entity, rest)) in active.handles.iter().enumerate() {
            let Ok(g) = handles.get(*entity) else {
                continue;
            };
            active
                .engine
                .set_transform(h, &(to_local * g.affine() * rest.inverse()));
        }
    }
}

fn solve_deformers(mut deformables: Query<(Entity, &mut DeformerState, Option<&mut DeformStats>)>) {
    deformables
        .par_iter_mut()
        .for_each(|(entity, mut state, stats)| {
            let Phase::Ready(ready) = &mut state.phase else {
                return;
            };
            let Some(active) = &mut ready.active else {
                return;
            };
            let clock = Instant::now();
            match active.engine.solve(&mut ready.positions) {
                Ok(report) => {
                    // a solve that found the shape at its minimum changed nothing: the mesh is
                    // not rewritten (and not re-uploaded)
                    ready.needs_write |= report.iterations > 0;
                    if let Some(mut stats) = stats {
                        *stats = DeformStats {
                            energy: report.energy,
                            iterations: report.iterations as u32,
                            solve_ms: clock.elapsed().as_secs_f32() * 1e3,
                            solver_vertices: ready.positions.len() as u32,
                        };
                    }
                }
                Err(e) => warn!("deformable {entity}: solve failed: {e}"),
            }
        });
}

fn write_back(mut meshes: ResMut<Assets<Mesh>>, mut deformables: Query<&mut DeformerState>) {
    for mut state in &mut deformables {
        let Phase::Ready(ready) = &mut state.phase else {
            continue;
        };
        if !std::mem::take(&mut ready.needs_write) {
            continue;
        }
        let ready = &**ready;
        let Some(active) = &ready.active else {
            continue;
        };
        let Some(mut mesh) = meshes.get_mut(&ready.built.source.mesh) else {
            continue;
        };
        let welded = &ready.built.welded;
        let map = welded.to_welded();
        if let Ok(VertexAttributeValues::Float32x3(p)) =
            mesh.try_attribute_mut(Mesh::ATTRIBUTE_POSITION)
        {
            for (dst, &w) in p.iter_mut().zip(map) {
                *dst = ready.positions[w as usize].to_array();
            }
        }
        let rotations = active.engine.rotations();
        if let Some(rest) = &ready.built.source.normals
            && let Ok(VertexAttributeValues::Float32x3(n)) =
                mesh.try_attribute_mut(Mesh::ATTRIBUTE_NORMAL)
        {
            for ((dst, &w), r) in n.iter_mut().zip(map).zip(rest) {
                let rotated = (rotations[w as usize] * r.as_dvec3()).as_vec3();
                *dst = rotated.normalize_or(*r).to_array();
            }
        }
        if let Some(rest) = &ready.built.source.tangents
            && let Ok(VertexAttributeValues::Float32x4(tangents)) =
                mesh.try_attribute_mut(Mesh::ATTRIBUTE_TANGENT)
        {
            for ((dst, &w), t) in tangents.iter_mut().zip(map).zip(rest) {
                let xyz = (rotations[w as usize] * t.truncate().as_dvec3())
                    .as_vec3()
                    .normalize_or(t.truncate());
                *dst = xyz.extend(t.w).to_array();
            }
        }
    }
}
