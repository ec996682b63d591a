//! [`DeformCache`]: operators and factorizations shared between deformables.

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Weak};

use bevy::mesh::Indices;
use bevy::prelude::*;
use deform_core::arap::subspace::SubspaceSolver;
use deform_core::arap::{ArapOperators, ArapSolver, Constraint, Handle as CoreHandle};
use deform_core::poisson::{BoundaryDeformer, PoissonOperator};
use deform_core::weld::WeldedMesh;

use super::engine::SubspaceOperators;
use crate::deform::{DeformEnergy, DeformMethod, Deformable};

/// Operators and factorizations shared between deformables: entities that showed the same mesh
/// asset with the same method and energy share one set of operators ([`ArapOperators`] or
/// [`PoissonOperator`]), and those that also have the same handle layout share one solver
/// ([`ArapSolver`] or [`BoundaryDeformer`], with its numeric factor), so each further instance
/// costs memory in proportion to its vertex count only.
///
/// Entries are weak and go when their last user does (checked every frame), so a game that
/// adds and removes handles keeps as many entries as it has live layouts. A mesh asset edited
/// in place loses its entries at once: new instances are built from its new geometry.
#[derive(Resource, Default)]
pub(crate) struct DeformCache {
    pub(super) operators: HashMap<OperatorsKey, (Weak<WeldedMesh>, WeakOperators)>,
    pub(super) solvers: HashMap<SolverKey, WeakSolver>,
    /// Computations in flight, with the entity computing them.
    pub(super) pending_operators: HashMap<OperatorsKey, Entity>,
    pub(super) pending_solvers: HashMap<SolverKey, Entity>,
    /// How many handle sets have been factorized for themselves since the start (a correction
    /// full, [`DeformSettings::refactorize_correction_at`](crate::deform::DeformSettings)): the
    /// instances that share such a set's solver move to the new factor when it changes.
    pub(super) refactorized: u64,
    /// The private mesh copies the plugin made (their edits are the plugin's own, not a user's
    /// edit of a source mesh).
    pub(crate) copies: HashSet<AssetId<Mesh>>,
    /// What each source mesh held when it was last read ([`mesh_fingerprint`]): an
    /// `AssetEvent::Modified` that leaves it the same (a scene or an animation loading beside
    /// it, a `get_mut` that writes nothing) is not an edit.
    pub(super) fingerprints: HashMap<AssetId<Mesh>, u64>,
}

impl std::fmt::Debug for DeformCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeformCache")
            .field("operators", &self.operators.len())
            .field("solvers", &self.solvers.len())
            .field("pending_operators", &self.pending_operators.len())
            .field("pending_solvers", &self.pending_solvers.len())
            .field("copies", &self.copies.len())
            .finish()
    }
}

/// Source asset, method and energy, alpha and weld tolerance bits.
pub(super) type OperatorsKey = (AssetId<Mesh>, [u64; 3]);
/// Operators identity and the handles' vertices and constraint bits.
pub(super) type SolverKey = (usize, Vec<(Vec<u32>, u64)>);

impl DeformCache {
    /// Number of live shared factorizations.
    pub(super) fn solver_count(&self) -> usize {
        self.solvers
            .values()
            .filter(|w| w.upgrade().is_some())
            .count()
    }

    /// Number of entries of every kind (shared operators, shared solvers, computations in
    /// flight): bounded by what live deformables use.
    pub(super) fn len(&self) -> usize {
        self.operators.len()
            + self.solvers.len()
            + self.pending_operators.len()
            + self.pending_solvers.len()
    }

    /// Forgets the computations `entity` had in flight (it finished, gave up or went away), so
    /// that others waiting on them compute for themselves.
    pub(crate) fn release(&mut self, entity: Entity) {
        self.pending_operators.retain(|_, owner| *owner != entity);
        self.pending_solvers.retain(|_, owner| *owner != entity);
    }

    /// Whether an entity other than `entity` is computing these operators.
    pub(super) fn operators_pending_elsewhere(&self, key: &OperatorsKey, entity: Entity) -> bool {
        self.pending_operators
            .get(key)
            .is_some_and(|o| *o != entity)
    }

    /// Whether an entity other than `entity` is computing this solver.
    pub(super) fn solver_pending_elsewhere(&self, key: &SolverKey, entity: Entity) -> bool {
        self.pending_solvers.get(key).is_some_and(|o| *o != entity)
    }

    /// The shared operators for `key`, if some entity still uses them.
    pub(super) fn shared_operators(
        &self,
        key: &OperatorsKey,
    ) -> Option<(Arc<WeldedMesh>, Operators)> {
        self.operators
            .get(key)
            .and_then(|(w, o)| Some((w.upgrade()?, o.upgrade()?)))
    }

    /// Drops the entries whose last user went.
    pub(super) fn prune(&mut self) {
        self.operators
            .retain(|_, (w, o)| w.strong_count() > 0 && o.upgrade().is_some());
        self.solvers.retain(|_, s| s.upgrade().is_some());
        let (operators, pending) = (&self.operators, &self.pending_operators);
        self.fingerprints.retain(|id, _| {
            operators
                .keys()
                .chain(pending.keys())
                .any(|(source, _)| source == id)
        });
    }

    /// Whether `mesh`, the source asset `id` after an `AssetEvent::Modified`, differs from what
    /// was read of it (a source never read counts as changed).
    pub(super) fn is_edit(&self, id: AssetId<Mesh>, mesh: Option<&Mesh>) -> bool {
        match (self.fingerprints.get(&id), mesh) {
            (Some(&read), Some(mesh)) => mesh_fingerprint(mesh) != Some(read),
            _ => true,
        }
    }

    /// Forgets the operators of a mesh asset that was edited in place.
    pub(super) fn forget_source(&mut self, source: AssetId<Mesh>) {
        self.operators.retain(|(id, _), _| *id != source);
        self.pending_operators.retain(|(id, _), _| *id != source);
    }
}

/// One value per method: the per-topology operators and the per-layout solvers, shared as
/// `Arc`s between instances and held weakly by [`DeformCache`].
#[derive(Clone)]
pub(super) enum PerMethod<A, P, S> {
    Arap(A),
    Poisson(P),
    Subspace(S),
}

/// Per-topology operators of one method.
pub(super) type Operators =
    PerMethod<Arc<ArapOperators>, Arc<PoissonOperator>, Arc<SubspaceOperators>>;
pub(super) type WeakOperators =
    PerMethod<Weak<ArapOperators>, Weak<PoissonOperator>, Weak<SubspaceOperators>>;
/// A factorized solver for one handle layout, shared between instances.
pub(super) type SharedSolver =
    PerMethod<Arc<ArapSolver>, Arc<BoundaryDeformer>, Arc<SubspaceSolver>>;
pub(super) type WeakSolver =
    PerMethod<Weak<ArapSolver>, Weak<BoundaryDeformer>, Weak<SubspaceSolver>>;

impl<A, P, S> PerMethod<Arc<A>, Arc<P>, Arc<S>> {
    /// Identity of the shared value (for cache keys).
    pub(super) fn id(&self) -> usize {
        match self {
            PerMethod::Arap(o) => Arc::as_ptr(o) as *const () as usize,
            PerMethod::Poisson(o) => Arc::as_ptr(o) as *const () as usize,
            PerMethod::Subspace(o) => Arc::as_ptr(o) as *const () as usize,
        }
    }

    pub(super) fn downgrade(&self) -> PerMethod<Weak<A>, Weak<P>, Weak<S>> {
        match self {
            PerMethod::Arap(o) => PerMethod::Arap(Arc::downgrade(o)),
            PerMethod::Poisson(o) => PerMethod::Poisson(Arc::downgrade(o)),
            PerMethod::Subspace(o) => PerMethod::Subspace(Arc::downgrade(o)),
        }
    }
}

impl<A, P, S> PerMethod<Weak<A>, Weak<P>, Weak<S>> {
    pub(super) fn upgrade(&self) -> Option<PerMethod<Arc<A>, Arc<P>, Arc<S>>> {
        match self {
            PerMethod::Arap(o) => o.upgrade().map(PerMethod::Arap),
            PerMethod::Poisson(o) => o.upgrade().map(PerMethod::Poisson),
            PerMethod::Subspace(o) => o.upgrade().map(PerMethod::Subspace),
        }
    }
}

pub(super) fn operators_key(source: AssetId<Mesh>, d: &Deformable) -> OperatorsKey {
    let (kind, alpha) = match d.method {
        DeformMethod::Poisson => (3, 0),
        DeformMethod::Arap(s) => match s.energy {
            DeformEnergy::Spokes => (0, 0),
            DeformEnergy::SpokesAndRims => (1, 0),
            DeformEnergy::SmoothRotations { alpha } => (2, alpha.to_bits() as u64),
        },
        // the subspace's settings make its weights and clusters, which its solvers share
        DeformMethod::Subspace(s) => (
            4 | (u64::from(s.functions) << 8) | (u64::from(s.clusters) << 32),
            s.seed,
        ),
    };
    (source, [kind, alpha, d.weld_tolerance.to_bits() as u64])
}

pub(super) fn solver_key(ops: &Operators, handles: &[CoreHandle]) -> SolverKey {
    let layout = handles
        .iter()
        .map(|h| {
            let constraint = match h.constraint {
                Constraint::Hard => u64::MAX,
                Constraint::Soft { weight } => weight.to_bits(),
            };
            (h.vertices.clone(), constraint)
        })
        .collect();
    (ops.id(), layout)
}

/// A hash of everything a mesh holds that precomputation reads: its topology, its indices and
/// every vertex attribute's bytes; `None` for a mesh whose data left the main world.
pub(super) fn mesh_fingerprint(mesh: &Mesh) -> Option<u64> {
    use std::hash::{Hash, Hasher};
    let mut hasher = std::collections::hash_map::DefaultHasher::new();
    mesh.primitive_topology().hash(&mut hasher);
    match mesh.try_indices().ok() {
        Some(Indices::U16(i)) => i.hash(&mut hasher),
        Some(Indices::U32(i)) => i.hash(&mut hasher),
        None => 0u8.hash(&mut hasher),
    }
    for (attribute, values) in mesh.try_attributes().ok()? {
        attribute.id.hash(&mut hasher);
        values.get_bytes().hash(&mut hasher);
    }
    Some(hasher.finish())
}
