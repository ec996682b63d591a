//! [`DeformableState`]: what the plugin keeps per deformable, in three lifetimes: per mesh
//! ([`Built`]: the mesh as read and its operators), per handle layout ([`ActiveSolver`]) and per
//! frame (the positions and the engine's workspace).

use std::collections::HashMap;
use std::sync::Arc;

use bevy::math::Affine3A;
use bevy::mesh::{Mesh, VertexAttributeValues};
use bevy::prelude::*;
use deform_core::arap::{ArapSolver, Handle as CoreHandle};
use deform_core::weld::WeldedMesh;

use super::cache::{
    DeformCache, Operators, OperatorsKey, SolverKey, mesh_fingerprint, operators_key,
};
use super::engine::{Engine, build_operators};
use super::events::{DeformableError, RegionError};
use super::slot::SolverSlot;
use super::{DeformHandle, Deformable, DeformableStats};
use crate::convert::mesh_triangles;
use crate::runtime::budget::SolveEstimate;
use crate::runtime::job::{Job, drop_off_frame};

/// Per-deformable state, managed by the plugin (a required component of [`Deformable`]).
#[derive(Component, Default)]
pub struct DeformableState {
    pub(super) phase: Phase,
}

impl DeformableState {
    /// Whether this frame's solve has work: a solver whose shape is not final.
    pub(crate) fn solve_due(&self) -> bool {
        match &self.phase {
            Phase::Ready(ready) => ready.solver.active().is_some_and(|a| !a.engine.is_idle()),
            _ => false,
        }
    }

    /// Whether the shape is final: the last solve converged (or, for Poisson, was solved) and
    /// no handle moved since, so no solve runs until one does.
    pub fn is_settled(&self) -> bool {
        matches!(&self.phase, Phase::Ready(ready) if ready.solver.active().is_some_and(|a| a.engine.is_idle()))
    }

    /// Whether the mesh has a new shape to be written.
    pub(crate) fn write_due(&self) -> bool {
        matches!(&self.phase, Phase::Ready(ready) if ready.needs_write)
    }

    /// True once precomputation finished (and stays true while a rebuild runs).
    pub fn is_ready(&self) -> bool {
        matches!(self.phase, Phase::Ready(_))
    }

    /// Whether a rebuild (new settings, an edited or swapped mesh) or a refactorization (a new
    /// handle set, or the one in use when its correction is full) is running on the async pool,
    /// or a changed handle set is yet to be taken up, while the current shape goes on being
    /// deformed.
    pub fn is_rebuilding(&self) -> bool {
        match &self.phase {
            Phase::Ready(r) => {
                r.solver.pending().is_some() || r.rebuild.is_some() || r.layout_stale || r.dirty
            }
            _ => false,
        }
    }

    /// Heap bytes this instance holds on its own (positions, handle targets, solver workspace,
    /// its copy of the source data), excluding the operators and the factorization it may share
    /// with other instances ([`SolverInfo::shared_factor_bytes`]).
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
        own + ready.solver.active().map_or(0, |a| a.engine.heap_bytes())
    }

    /// Whether the solver in use holds `handle`'s vertices: a handle just added is not in use
    /// until its set's solver is taken up (2 or 3 frames later when it is held through the
    /// factor in use, more when its set is factorized), and one taken away stays in use, where
    /// it last was, until the solver without it is (in the same frame when that set is the one
    /// the factor was computed for).
    pub fn is_handle_in_use(&self, handle: Entity) -> bool {
        self.active()
            .is_some_and(|a| a.handles.iter().any(|h| h.0 == handle))
    }

    /// What the solver this instance uses holds and shares, for a profiler or a debug panel
    /// (all zero before it has one).
    pub fn solver(&self) -> SolverInfo {
        let Some(active) = self.active() else {
            return SolverInfo::default();
        };
        let arap = active.engine.arap_solver();
        SolverInfo {
            shared_factor_bytes: active.engine.factor_bytes(),
            held_after_factorization: arap.map_or(0, ArapSolver::held_after_factorization),
            freed_after_factorization: arap.map_or(0, ArapSolver::freed_after_factorization),
            correction_load: arap.map_or(0.0, ArapSolver::correction_load),
        }
    }

    /// The solver this instance uses, once it has one.
    fn active(&self) -> Option<&ActiveSolver> {
        match &self.phase {
            Phase::Ready(ready) => ready.solver.active(),
            _ => None,
        }
    }

    /// The failure, if the deformable failed before it was ever ready.
    pub fn error(&self) -> Option<&DeformableError> {
        match &self.phase {
            Phase::Failed(e) => Some(e),
            _ => None,
        }
    }
}

/// What a deformable's solver holds and shares ([`DeformableState::solver`]): how a handle set
/// is being solved, for a profiler or a debug panel. Nothing here needs to be read to use the
/// plugin.
#[derive(Debug, Clone, Copy, PartialEq, Default, Reflect)]
pub struct SolverInfo {
    /// Bytes of the numeric factor (shared with every instance of the same mesh and handle
    /// layout).
    pub shared_factor_bytes: usize,
    /// Vertices held through a correction of the factor rather than in the factor itself: a
    /// handle added on top of the set the factor was computed for is taken up that way, with
    /// no new factorization (each solve then costs a little more). 0 when the factor is the
    /// handle set's own.
    pub held_after_factorization: usize,
    /// Vertices left free that the factor holds: a handle taken away from the set the factor
    /// was computed for is freed that way, with no new factorization. 0 when the factor is the
    /// handle set's own.
    pub freed_after_factorization: usize,
    /// How full the factor's correction is, from 0 (the factor is the handle set's own, or the
    /// method is Poisson) to 1, where the next change is factorized
    /// ([`ArapSolver::correction_load`];
    /// [`DeformSettings::refactorize_correction_at`](crate::deform::DeformSettings) says when
    /// the set is factorized for itself).
    pub correction_load: f64,
}

/// Each handle's placement relative to its deformable when first seen.
pub(super) type RestPlacements = HashMap<Entity, Affine3A>;

#[derive(Default)]
pub(super) enum Phase {
    /// Not looked at yet.
    #[default]
    New,
    /// Reading the mesh and precomputing its operators for the first time.
    Starting(Build),
    Ready(Box<Ready>),
    Failed(DeformableError),
}

/// A precomputation of one mesh's operators, step by step.
pub(super) struct Build {
    /// The mesh asset it reads (the user's, not the entity's copy).
    pub(super) source_id: AssetId<Mesh>,
    /// The settings it builds for.
    pub(super) deformable: Deformable,
    pub(super) step: BuildStep,
}

pub(super) enum BuildStep {
    /// Waiting for the mesh asset to load.
    Loading(Handle<Mesh>),
    /// Read: takes the operators another entity computed for the same mesh and settings, waits
    /// while another computes them, or asks for them itself.
    Read(Arc<Source>),
    /// Computing on the async pool (from the end of the frame that asked for it).
    Running(Job<Built, DeformableError>),
}

impl Build {
    /// Whether its computation was asked for this frame and starts at the frame's end.
    pub(super) fn is_queued(&self) -> bool {
        matches!(&self.step, BuildStep::Running(job) if job.is_queued())
    }

    /// Starts its computation when it is queued ([`Job::start`]).
    pub(super) fn start(&mut self) {
        if let BuildStep::Running(job) = &mut self.step {
            job.start();
        }
    }

    /// A build from the mesh in `mesh`.
    pub(super) fn load(mesh: Handle<Mesh>, deformable: &Deformable) -> Self {
        Self {
            source_id: mesh.id(),
            deformable: deformable.clone(),
            step: BuildStep::Loading(mesh),
        }
    }

    /// A build from a mesh already read (new settings for the same mesh).
    pub(super) fn from_source(source: Arc<Source>, deformable: &Deformable) -> Self {
        Self {
            source_id: source.source_id,
            deformable: deformable.clone(),
            step: BuildStep::Read(source),
        }
    }

    pub(super) fn key(&self) -> OperatorsKey {
        operators_key(self.source_id, &self.deformable)
    }

    /// Takes the build one step further: the result once there is one. Operators another entity
    /// already computed for the same mesh and settings are shared, and while another computes
    /// them this one waits for it instead of computing them twice.
    pub(super) fn advance(
        &mut self,
        entity: Entity,
        meshes: &mut Assets<Mesh>,
        cache: &mut DeformCache,
    ) -> Option<Result<Built, DeformableError>> {
        let key = self.key();
        if let BuildStep::Loading(mesh) = &self.step {
            // the entity's private copy, made an asset only once the mesh reads
            let data = meshes.get(mesh)?.clone();
            let copy = meshes.reserve_handle();
            let source = match Source::read(&data, self.source_id, copy.clone()) {
                Ok(source) => source,
                Err(e) => return Some(Err(e)),
            };
            if let Some(fingerprint) = mesh_fingerprint(&data) {
                cache.fingerprints.insert(self.source_id, fingerprint);
            }
            meshes.insert(copy.id(), data).ok()?;
            cache.copies.insert(copy.id());
            self.step = BuildStep::Read(Arc::new(source));
        }
        if let BuildStep::Read(source) = &self.step {
            if let Some((welded, ops)) = cache.shared_operators(&key) {
                return Some(Ok(Built {
                    source: source.clone(),
                    welded,
                    ops,
                    deformable: self.deformable.clone(),
                }));
            }
            if cache.operators_pending_elsewhere(&key, entity) {
                return None;
            }
            cache.pending_operators.insert(key, entity);
            let (source, d) = (source.clone(), self.deformable.clone());
            self.step = BuildStep::Running(Job::queue(move || {
                let welded =
                    WeldedMesh::new(&source.positions, &source.triangles, d.weld_tolerance)
                        .map_err(|e| DeformableError::Mesh(e.into()))?;
                let ops = build_operators(&welded, &d)?;
                Ok(Built {
                    source,
                    welded: Arc::new(welded),
                    ops,
                    deformable: d,
                })
            }));
        }
        let BuildStep::Running(job) = &mut self.step else {
            return None;
        };
        let result = job.poll()?;
        cache.pending_operators.remove(&key);
        if let Ok(built) = &result {
            cache
                .operators
                .insert(key, (Arc::downgrade(&built.welded), built.ops.downgrade()));
        }
        Some(result)
    }
}

/// What precomputation starts from: the mesh as read.
pub(super) struct Source {
    pub(super) positions: Vec<Vec3>,
    pub(super) triangles: Vec<[u32; 3]>,
    pub(super) normals: Option<Vec<Vec3>>,
    pub(super) tangents: Option<Vec<Vec4>>,
    /// Scalar vertex attributes by name (for
    /// [`HandleRegion::Attribute`](crate::deform::HandleRegion::Attribute)).
    pub(super) groups: HashMap<&'static str, Vec<f32>>,
    /// Each vertex's four joint indices and weights, when the mesh has a skin's (for
    /// [`HandleRegion::Joint`](crate::deform::HandleRegion::Joint)).
    pub(super) skin_weights: Option<Vec<([u16; 4], [f32; 4])>>,
    /// The entity's private copy of the mesh asset.
    pub(super) mesh: Handle<Mesh>,
    /// The asset it was read from (entities sharing it share operators).
    pub(super) source_id: AssetId<Mesh>,
}

impl Source {
    /// Reads `mesh` (the asset `source_id`), to be deformed into `copy`.
    fn read(
        mesh: &Mesh,
        source_id: AssetId<Mesh>,
        copy: Handle<Mesh>,
    ) -> Result<Source, DeformableError> {
        let (positions, triangles) = mesh_triangles(mesh)?;
        let normals = match mesh.attribute(Mesh::ATTRIBUTE_NORMAL) {
            Some(VertexAttributeValues::Float32x3(n)) => {
                Some(n.iter().map(|v| Vec3::from_array(*v)).collect())
            }
            _ => None,
        };
        let tangents = match mesh.attribute(Mesh::ATTRIBUTE_TANGENT) {
            Some(VertexAttributeValues::Float32x4(t)) => {
                Some(t.iter().map(|v| Vec4::from_array(*v)).collect())
            }
            _ => None,
        };
        let groups = mesh
            .attributes()
            .filter_map(|(attribute, values)| {
                let v: Vec<f32> = match values {
                    VertexAttributeValues::Float32(v) => v.clone(),
                    VertexAttributeValues::Uint32(v) => v.iter().map(|&x| x as f32).collect(),
                    VertexAttributeValues::Sint32(v) => v.iter().map(|&x| x as f32).collect(),
                    _ => return None,
                };
                Some((attribute.name, v))
            })
            .collect();
        let skin_weights = match (
            mesh.attribute(Mesh::ATTRIBUTE_JOINT_INDEX),
            mesh.attribute(Mesh::ATTRIBUTE_JOINT_WEIGHT),
        ) {
            (
                Some(VertexAttributeValues::Uint16x4(joints)),
                Some(VertexAttributeValues::Float32x4(weights)),
            ) => Some(
                joints
                    .iter()
                    .copied()
                    .zip(weights.iter().copied())
                    .collect(),
            ),
            _ => None,
        };
        let source = Source {
            positions,
            triangles,
            normals,
            tangents,
            groups,
            skin_weights,
            mesh: copy,
            source_id,
        };
        Ok(source)
    }
}

/// The result of precomputation.
pub(super) struct Built {
    pub(super) source: Arc<Source>,
    pub(super) welded: Arc<WeldedMesh>,
    pub(super) ops: Operators,
    /// The settings it was built for.
    pub(super) deformable: Deformable,
}

impl Built {
    pub(super) fn key(&self) -> OperatorsKey {
        operators_key(self.source.source_id, &self.deformable)
    }
}

/// One handle as the solver sees it.
#[derive(Clone, PartialEq)]
pub(super) struct LayoutEntry {
    pub(super) entity: Entity,
    pub(super) handle: DeformHandle,
    /// For a [`HandleRegion::Joint`](crate::deform::HandleRegion::Joint): the joint's index in
    /// the deformable's skin, `None` when it is not one of its joints.
    pub(super) joint: Option<u16>,
    /// When the handle was first seen, in the deformable's own count: of two handles claiming a
    /// vertex, the newer holds it.
    pub(super) seen: u64,
}

/// The entity the skin's hold
/// ([`ArapSettings::skin_hold_reach`](crate::deform::ArapSettings::skin_hold_reach)) stands under in a resolved layout: no handle's, so it keeps its rest targets and its rest base.
pub(crate) const REST_HOLD: Entity = Entity::PLACEHOLDER;

/// Each handle's entity, vertices and base, as [`ActiveSolver::bases`] gives them.
pub(super) type Bases = Vec<(Entity, Vec<u32>, Vec<Vec3>)>;

/// The factorized solver of one handle layout, in use.
pub(super) struct ActiveSolver {
    pub(super) engine: Engine,
    /// The cache key of the shared solver.
    pub(super) key: SolverKey,
    /// Handle entities in solver handle order, with their rest placement in bind space and the
    /// transform relative to it last given to the engine.
    pub(super) handles: Vec<(Entity, Affine3A, Affine3A)>,
}

impl ActiveSolver {
    /// Its handles with their rest placements and no transform given yet (unset, NAN), so that
    /// the first frame of a solver made for them sets every handle's target.
    pub(super) fn unset_handles(&self) -> Vec<(Entity, Affine3A, Affine3A)> {
        self.handles
            .iter()
            .map(|&(e, rest, _)| (e, rest, Affine3A::NAN))
            .collect()
    }

    /// Each handle's vertices and base (the positions its transform moves), to carry over to
    /// the solver that replaces this one ([`carry_bases`](Self::carry_bases)).
    pub(super) fn bases(&self) -> Bases {
        let Some(solver) = self.engine.arap_solver() else {
            return Vec::new();
        };
        self.handles
            .iter()
            .zip(solver.handles())
            .enumerate()
            .filter_map(|(h, (&(entity, ..), handle))| {
                let base = self.engine.base(h)?.to_vec();
                Some((entity, handle.vertices.clone(), base))
            })
            .collect()
    }

    /// Each handle holds its region where the shape shows it: one the replaced solver had, on
    /// the same vertices, keeps its base there (`old`, from [`bases`](Self::bases)); one new to
    /// the set takes its region as `positions` have it now, not its rest shape, so that a grab
    /// let go of without a move changes nothing.
    pub(super) fn carry_bases(&mut self, old: &Bases, positions: &[Vec3]) {
        let Some(solver) = self.engine.arap_solver() else {
            return;
        };
        let bases: Vec<Vec<Vec3>> = self
            .handles
            .iter()
            .zip(solver.handles())
            .map(|(&(entity, ..), handle)| {
                let kept = old
                    .iter()
                    .find(|(e, vertices, _)| *e == entity && *vertices == handle.vertices);
                match kept {
                    Some((_, _, base)) => base.clone(),
                    // the skin's hold holds the rest shape, whatever is shown
                    None if entity == REST_HOLD => Vec::new(),
                    None => handle
                        .vertices
                        .iter()
                        .map(|&v| positions.get(v as usize).copied().unwrap_or(Vec3::NAN))
                        .collect(),
                }
            })
            .collect();
        for (h, base) in bases.iter().enumerate() {
            if !base.is_empty() && base.iter().all(|p| p.is_finite()) {
                self.engine.set_base(h, base);
            }
        }
    }

    /// Switches the engine to `new`, a solver of the same layout on the same operators
    /// ([`Engine::rebind`]), whose targets start at rest: every handle's is set again in the next
    /// frame. Returns the solver replaced.
    pub(super) fn rebind(&mut self, new: Arc<ArapSolver>) -> Option<Arc<ArapSolver>> {
        let replaced = self.engine.rebind(new)?;
        for handle in &mut self.handles {
            handle.2 = Affine3A::NAN;
        }
        Some(replaced)
    }
}

/// A solver being made on the async pool.
pub(super) struct PendingSolver {
    pub(super) job: Job<ActiveSolver, DeformableError>,
    /// Whether it is the layout in use factorized for itself, its correction being full
    /// ([`DeformSettings::refactorize_correction_at`](crate::deform::DeformSettings)), rather
    /// than a changed layout's solver.
    pub(super) refactorization: bool,
}

/// The handle layout resolved to welded vertices, with its solver's cache key: resolved once per
/// layout and mesh ([`Ready::resolved`]), however many frames its solver is waited for.
pub(super) struct ResolvedLayout {
    /// The handle entities, in the order of `handles`.
    pub(super) entities: Vec<Entity>,
    pub(super) handles: Vec<CoreHandle>,
    pub(super) key: SolverKey,
    /// The skin's hold's reach it was resolved with
    /// ([`ArapSettings::skin_hold_reach`](crate::deform::ArapSettings::skin_hold_reach)).
    pub(super) hold: Option<f32>,
}

pub(super) struct Ready {
    pub(super) built: Built,
    /// Current welded positions.
    pub(super) positions: Vec<Vec3>,
    /// What its solver is doing: none yet, the first being made, one in use, or one in use
    /// while the next is made.
    pub(super) solver: SolverSlot,
    pub(super) layout: Vec<LayoutEntry>,
    /// Each handle's placement relative to the deformable when first seen.
    pub(super) rest_placements: RestPlacements,
    /// When each handle was first seen ([`LayoutEntry::seen`]), and the next number to give.
    pub(super) first_seen: HashMap<Entity, u64>,
    pub(super) next_seen: u64,
    /// The current layout resolved (`None` until a solver is asked for it, and again once the
    /// layout or the mesh changes).
    pub(super) resolved: Option<Arc<ResolvedLayout>>,
    /// [`DeformCache::refactorized`](super::cache::DeformCache) when this instance last looked
    /// for a refactorization of the solver it shares.
    pub(super) refactorized_seen: u64,
    /// A rebuild of the operators (new settings, an edited or swapped mesh).
    pub(super) rebuild: Option<Build>,
    /// The operators a rebuild failed to make (not tried again until the settings change).
    pub(super) refused: Option<OperatorsKey>,
    /// Whether the layout must be read again (first frame, after a rebuild).
    pub(super) layout_stale: bool,
    /// Whether the layout changed since the active solver was made.
    pub(super) dirty: bool,
    /// Whether the positions changed since they were last written into the mesh.
    pub(super) needs_write: bool,
    /// The last solve's failure, until it is reported (once per run of failing frames).
    pub(super) solve_failure: Option<DeformableError>,
    /// The handles whose regions the layout's last resolution found empty, until reported
    /// (once per layout).
    pub(super) region_failures: Vec<(Entity, RegionError)>,
    /// Whether the last solve failed.
    pub(super) failing: bool,
    /// What the frame budget knows of this deformable's solves.
    pub(super) estimate: SolveEstimate,
    /// The same, from the frames without a refactorization on the async pool: what a frame's
    /// solve costs when it has the cores to itself.
    pub(super) steady: SolveEstimate,
    /// This frame's iterations under the frame budget (`None` without one).
    pub(super) allotment: Option<u32>,
    /// The skin a subspace solver plays its transforms through (`None` for the other methods).
    pub(super) skin: Option<super::skin::SubspaceSkin>,
}

impl Ready {
    /// Whether a refactorization or a rebuild of this deformable's solver runs on the async
    /// pool (while the current solver goes on deforming it), or waits for another instance's:
    /// not one asked for this frame, which starts once the frame's solve is over.
    pub(super) fn is_building(&self) -> bool {
        self.solver.pending().is_some_and(|p| !p.job.is_queued())
            || self
                .rebuild
                .as_ref()
                .is_some_and(|build| !build.is_queued())
    }

    pub(super) fn new(built: Built) -> Self {
        let positions = built.welded.mesh().positions().to_vec();
        Self {
            built,
            positions,
            solver: SolverSlot::Empty,
            layout: Vec::new(),
            rest_placements: Default::default(),
            first_seen: HashMap::new(),
            next_seen: 0,
            resolved: None,
            refactorized_seen: 0,
            rebuild: None,
            refused: None,
            layout_stale: true,
            dirty: true,
            needs_write: false,
            solve_failure: None,
            region_failures: Vec::new(),
            failing: false,
            estimate: SolveEstimate::default(),
            steady: SolveEstimate::default(),
            allotment: None,
            skin: None,
        }
    }

    /// Statistics before the first solve: the solver's vertex count, nothing solved yet.
    pub(super) fn initial_stats(&self) -> DeformableStats {
        DeformableStats {
            solver_vertices: self.positions.len() as u32,
            ..Default::default()
        }
    }

    /// Takes up a rebuilt mesh: the handles keep their rest placements and are resolved again.
    /// On the same welded topology the current shape and solver go on until the new solver is
    /// factorized; otherwise the mesh starts from its new rest shape.
    pub(super) fn adopt(&mut self, built: Built) {
        let same_topology = built.welded.mesh().triangles() == self.built.welded.mesh().triangles();
        drop_off_frame(std::mem::replace(&mut self.built, built));
        self.solver.take_pending();
        self.resolved = None;
        self.layout_stale = true;
        self.dirty = true;
        self.failing = false;
        if !same_topology {
            self.positions = self.built.welded.mesh().positions().to_vec();
            if let Some(old) = self.solver.take_active() {
                drop_off_frame(old);
            }
            self.needs_write = true;
        }
    }

    /// After a failed frame: start again from the rest shape (the mesh keeps the last good one).
    pub(super) fn reset_to_rest(&mut self) {
        self.positions
            .copy_from_slice(self.built.welded.mesh().positions());
        if let Some(active) = self.solver.active_mut() {
            active.engine.invalidate();
        }
    }
}
