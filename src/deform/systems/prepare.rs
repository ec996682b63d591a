//! [`DeformSystems::Prepare`]: every deformable's
//! precomputation, one small function per phase:
//! 1. [`note_edits`]: which source meshes were edited in place since the last frame;
//! 2. [`start`]: the first precomputation of a new deformable (the mesh read, its operators
//!    computed or shared);
//! 3. [`track_source`]: a rebuild when the settings, the mesh asset or the entity's `Mesh3d`
//!    change, and [`collect_rebuild`] when it is done (the old solve runs until then);
//! 4. [`track_layout`]: the handle layout, read again only when a handle changed;
//! 5. [`collect_solver`] and [`start_solver`]: one factorized solver per handle layout, shared
//!    between instances, refactorized on the async pool when the layout changes (or solved
//!    through the factor in use); [`refactorize_if_full`] and [`follow_refactorization`]: a
//!    layout whose correction is full factorized for itself, and its sharers moved to it.
//!
//! What steps 2, 3 and 5 ask of the async pool starts at the end of the frame that asked for
//! it, once its solve is over ([`start_queued`]).

use std::collections::HashSet;
use std::sync::Arc;

use bevy::ecs::query::QueryItem;
use bevy::ecs::system::SystemParam;
use bevy::math::Affine3A;
use bevy::mesh::skinning::{SkinnedMesh, SkinnedMeshInverseBindposes};
use bevy::mesh::{Mesh, Mesh3d};
use bevy::prelude::*;
use deform_core::arap::{ArapParams, Handle as CoreHandle};
use deform_core::weld::WeldedMesh;

use crate::deform::cache::{DeformCache, SharedSolver, SolverKey, operators_key, solver_key};
use crate::deform::engine::{Engine, build_solver, params_of};
use crate::deform::skin::OwnSkin;
use crate::deform::state::{
    ActiveSolver, Build, BuildStep, LayoutEntry, PendingSolver, Phase, REST_HOLD, Ready,
    ResolvedLayout, RestPlacements, Source,
};
use crate::deform::*;
use crate::runtime::job::{Job, drop_off_frame};
use crate::skinning::{BindSpace, check_skin};

/// What [`prepare_deformers`] reads and writes per deformable.
type DeformableItem<'a> = (
    Entity,
    Ref<'a, Deformable>,
    &'a mut Mesh3d,
    &'a mut DeformableState,
    &'a mut DeformableStats,
    Option<Ref<'a, DeformHandles>>,
    (
        &'a GlobalTransform,
        Option<Ref<'a, SkinnedMesh>>,
        Has<OwnSkin>,
    ),
);

/// The handles, with change detection on their regions.
type HandleQuery<'w, 's> = Query<
    'w,
    's,
    (
        Ref<'static, DeformHandle>,
        &'static GlobalTransform,
        Option<&'static ChildOf>,
    ),
>;

/// What [`prepare_deformers`] uses besides the deformables themselves.
#[derive(SystemParam)]
pub(crate) struct PrepareContext<'w, 's> {
    commands: Commands<'w, 's>,
    meshes: ResMut<'w, Assets<Mesh>>,
    settings: Res<'w, DeformSettings>,
    cache: ResMut<'w, DeformCache>,
    handles: HandleQuery<'w, 's>,
    globals: Query<'w, 's, &'static GlobalTransform>,
    bindposes: Res<'w, Assets<SkinnedMeshInverseBindposes>>,
}

/// Starts, collects and restarts the precomputations of every deformable.
pub(crate) fn prepare_deformers(
    mut mesh_events: MessageReader<AssetEvent<Mesh>>,
    mut edited: Local<HashSet<AssetId<Mesh>>>,
    mut deformables: Query<DeformableItem>,
    mut cx: PrepareContext,
) {
    note_edits(&mut mesh_events, &cx.meshes, &mut cx.cache, &mut edited);
    for item in &mut deformables {
        prepare(&mut cx, &edited, item);
    }
    cx.cache.prune();
}

/// One deformable's step: its precomputation started again after a change that follows a
/// failure, moved on while it builds, and once ready the changes of its source, settings and
/// handles followed.
fn prepare(
    cx: &mut PrepareContext,
    edited: &HashSet<AssetId<Mesh>>,
    item: QueryItem<DeformableItem<'static>>,
) {
    let (entity, deformable, mut mesh3d, mut state, mut stats, handle_list, (global, skin, own)) =
        item;
    // the subspace's own skin is its output, not a bind space
    let skin = skin.filter(|_| !own);
    // a change the user made since the last frame (a failed deformable starts over on one)
    let changed = deformable.is_changed()
        || mesh3d.is_changed()
        || handle_list.as_ref().is_some_and(Ref::is_changed)
        || skin.as_ref().is_some_and(Ref::is_changed)
        || edited.contains(&mesh3d.0.id());
    let state = &mut state.phase;
    if matches!(state, Phase::New) || matches!(state, Phase::Failed(_)) && changed {
        *state = Phase::Starting(Build::load(mesh3d.0.clone(), &deformable));
    }
    match state {
        Phase::Starting(build) => {
            let skin = skin.as_deref();
            if let Some(next) =
                start_step(cx, edited, entity, build, &deformable, &mut mesh3d, skin)
            {
                announce(&mut cx.commands, entity, &next, &mut stats);
                *state = next;
            }
        }
        Phase::Ready(ready) => {
            track_source(cx, edited, entity, ready, &deformable, &mut mesh3d);
            collect_rebuild(cx, entity, ready, &mut mesh3d);
            let space = BindSpace::new(global, skin.as_deref(), &cx.bindposes);
            track_layout(
                ready,
                handle_list.as_ref(),
                &cx.handles,
                &space,
                &cx.globals,
            );
            if collect_solver(&mut cx.commands, entity, ready, &mut cx.cache) {
                refactorize_if_full(ready, &deformable, &cx.settings);
            }
            follow_refactorization(ready, &cx.cache);
            start_solver(entity, ready, &deformable, &cx.settings, &mut cx.cache);
            report_regions(&mut cx.commands, entity, ready);
        }
        Phase::New | Phase::Failed(_) => {}
    }
}

/// A build's next step ([`start`]), once a skin on the entity is checked (before the mesh is
/// touched: a broken one leaves it as it was); `None` while it waits.
fn start_step(
    cx: &mut PrepareContext,
    edited: &HashSet<AssetId<Mesh>>,
    entity: Entity,
    build: &mut Build,
    deformable: &Deformable,
    mesh3d: &mut Mut<Mesh3d>,
    skin: Option<&SkinnedMesh>,
) -> Option<Phase> {
    if skin.is_some() && matches!(deformable.method, DeformMethod::Subspace(_)) {
        return Some(Phase::Failed(DeformableError::SubspaceSkinned));
    }
    if let (Some(skin), BuildStep::Loading(_)) = (skin, &build.step) {
        let mesh = cx.meshes.get(&mesh3d.0)?;
        match check_skin(skin, mesh, &cx.bindposes, &cx.globals) {
            Ok(true) => {}
            Ok(false) => return None,
            Err(error) => return Some(Phase::Failed(DeformableError::Skin(error))),
        }
    }
    start(
        entity,
        build,
        deformable,
        mesh3d,
        &mut cx.meshes,
        &mut cx.cache,
        edited,
    )
}

/// A build's end: a ready deformable's first stats and its [`DeformableReady`], or a failure's
/// [`DeformableFailed`].
fn announce(commands: &mut Commands, entity: Entity, next: &Phase, stats: &mut DeformableStats) {
    match next {
        Phase::Ready(ready) => {
            *stats = ready.initial_stats();
            commands.trigger(DeformableReady { entity });
        }
        Phase::Failed(error) => fail(commands, entity, error.clone()),
        _ => {}
    }
}

/// 1. The source meshes edited in place since the last frame (not the plugin's own copies, and
///    not a `Modified` that left the mesh as it was read), whose cached operators are forgotten.
fn note_edits(
    events: &mut MessageReader<AssetEvent<Mesh>>,
    meshes: &Assets<Mesh>,
    cache: &mut DeformCache,
    edited: &mut HashSet<AssetId<Mesh>>,
) {
    edited.clear();
    for event in events.read() {
        match *event {
            AssetEvent::Modified { id }
                if !cache.copies.contains(&id) && cache.is_edit(id, meshes.get(id)) =>
            {
                edited.insert(id);
            }
            AssetEvent::Removed { id } => {
                cache.copies.remove(&id);
                cache.fingerprints.remove(&id);
            }
            _ => {}
        }
    }
    for id in edited.iter() {
        cache.forget_source(*id);
    }
}

/// 2. The first precomputation: the next phase once there is one. The entity shows its mesh as
///    it is until then, and its private copy afterwards.
fn start(
    entity: Entity,
    build: &mut Build,
    deformable: &Deformable,
    mesh3d: &mut Mut<Mesh3d>,
    meshes: &mut Assets<Mesh>,
    cache: &mut DeformCache,
    edited: &HashSet<AssetId<Mesh>>,
) -> Option<Phase> {
    if build.key() != operators_key(mesh3d.0.id(), deformable) || edited.contains(&build.source_id)
    {
        // another mesh, an edited mesh or other settings: start again from what is there now
        cache.release(entity);
        *build = Build::load(mesh3d.0.clone(), deformable);
    }
    match build.advance(entity, meshes, cache)? {
        Ok(built) => {
            mesh3d.0 = built.source.mesh.clone();
            Some(Phase::Ready(Box::new(Ready::new(built))))
        }
        Err(error) => Some(Phase::Failed(error)),
    }
}

/// 3. A rebuild when the operators no longer fit: a mesh put in `Mesh3d` (the entity goes on
///    showing its copy until the rebuild is done), the source mesh edited in place, or settings
///    the operators depend on (method, energy, weld tolerance).
fn track_source(
    cx: &mut PrepareContext,
    edited: &HashSet<AssetId<Mesh>>,
    entity: Entity,
    ready: &mut Ready,
    deformable: &Deformable,
    mesh3d: &mut Mut<Mesh3d>,
) {
    let copy = ready.built.source.mesh.id();
    let source_id = ready
        .rebuild
        .as_ref()
        .map_or(ready.built.source.source_id, |b| b.source_id);
    let next = if mesh3d.0.id() != copy {
        let swapped = std::mem::replace(&mut mesh3d.0, ready.built.source.mesh.clone());
        Some(Build::load(swapped, deformable))
    } else if edited.contains(&source_id) {
        cx.meshes
            .get_strong_handle(source_id)
            .map(|mesh| Build::load(mesh, deformable))
    } else if ready.rebuild.is_none()
        && ready.built.key() != operators_key(source_id, deformable)
        && ready.refused != Some(operators_key(source_id, deformable))
    {
        Some(Build::from_source(ready.built.source.clone(), deformable))
    } else {
        None
    };
    if let Some(next) = next {
        if ready.rebuild.is_some() {
            cx.cache.release(entity);
        }
        ready.rebuild = Some(next);
    }
}

/// 3. A finished rebuild replaces the operators (a failed one leaves the current ones).
fn collect_rebuild(
    cx: &mut PrepareContext,
    entity: Entity,
    ready: &mut Ready,
    mesh3d: &mut Mut<Mesh3d>,
) {
    let Some(build) = &mut ready.rebuild else {
        return;
    };
    let key = build.key();
    let Some(result) = build.advance(entity, &mut cx.meshes, &mut cx.cache) else {
        return;
    };
    ready.rebuild = None;
    ready.refused = result.is_err().then_some(key);
    match result {
        Ok(built) => {
            if ready.solver.pending().is_some() {
                cx.cache.release(entity);
            }
            ready.adopt(built);
            if mesh3d.0 != ready.built.source.mesh {
                mesh3d.0 = ready.built.source.mesh.clone();
            }
            cx.commands.trigger(DeformableReady { entity });
        }
        Err(error) => {
            warn!("deformable {entity}: rebuild failed, the previous mesh stays: {error}");
            cx.commands.trigger(DeformableFailed {
                entity,
                stage: DeformableStage::Precompute,
                error,
            });
        }
    }
}

/// 4. The handle layout, in a stable order, read again only when the handle list or a handle's
///    region changed; a handle's rest placement is where it is when first seen.
fn track_layout(
    ready: &mut Ready,
    handle_list: Option<&Ref<DeformHandles>>,
    handles: &HandleQuery,
    space: &BindSpace,
    globals: &Query<&GlobalTransform>,
) {
    let entities = handle_list.map_or(&[][..], |h| h.entities());
    let stale = ready.layout_stale
        || handle_list.is_some_and(|h| h.is_changed())
        // the last handle went, and the list with it
        || (handle_list.is_none() && !ready.layout.is_empty())
        || entities
            .iter()
            .any(|&e| handles.get(e).is_ok_and(|(h, ..)| h.is_changed()));
    if !stale {
        return;
    }
    ready.layout_stale = false;
    for &e in entities {
        if !ready.first_seen.contains_key(&e) {
            ready.first_seen.insert(e, ready.next_seen);
            ready.next_seen += 1;
        }
    }
    ready.first_seen.retain(|e, _| entities.contains(e));
    let first_seen = &ready.first_seen;
    let mut layout: Vec<LayoutEntry> = entities
        .iter()
        .filter_map(|&e| {
            let (h, ..) = handles.get(e).ok()?;
            let joint = match h.region {
                HandleRegion::Joint { joint, .. } => space.joint_index(joint),
                _ => None,
            };
            Some(LayoutEntry {
                entity: e,
                handle: (*h).clone(),
                joint,
                seen: first_seen.get(&e).copied().unwrap_or_default(),
            })
        })
        .collect();
    layout.sort_by_key(|l| l.entity);
    if layout != ready.layout {
        ready.layout = layout;
        ready.dirty = true;
        ready.resolved = None;
    }
    for entry in &ready.layout {
        if ready.rest_placements.contains_key(&entry.entity) {
            continue;
        }
        // a handle under a joint that is gone has no placement yet (it stays inert)
        let placement = match handles.get(entry.entity) {
            Ok((_, g, parent)) => space.placement(g, parent, globals),
            Err(_) => Some(Affine3A::IDENTITY),
        };
        if let Some(placement) = placement {
            ready.rest_placements.insert(entry.entity, placement);
        }
    }
    let layout = &ready.layout;
    ready
        .rest_placements
        .retain(|e, _| layout.iter().any(|l| l.entity == *e));
}

/// 5. A finished refactorization becomes the active solver (warm-started from the old one); a
///    rejected handle set leaves the old one. Returns whether a solver for a changed layout was
///    taken up.
fn collect_solver(
    commands: &mut Commands,
    entity: Entity,
    ready: &mut Ready,
    cache: &mut DeformCache,
) -> bool {
    let Some(result) = ready.solver.pending_mut().and_then(|p| p.job.poll()) else {
        return false;
    };
    let refactorized = ready
        .solver
        .take_pending()
        .is_some_and(|p| p.refactorization);
    match result {
        Ok(active) => {
            if refactorized {
                cache.refactorized += 1;
                ready.refactorized_seen = cache.refactorized;
            } else {
                cache.pending_solvers.remove(&active.key);
            }
            cache
                .solvers
                .insert(active.key.clone(), active.engine.shared().downgrade());
            take_up(ready, cache, active);
            return !refactorized;
        }
        Err(error) if refactorized => {
            // the set is solved through the correction as before
            warn!(
                "deformable {entity}: its handle set could not be factorized for itself: {error}"
            );
        }
        Err(error) => {
            cache.release(entity);
            warn!("deformable {entity}: handle set rejected, the previous one stays: {error}");
            commands.trigger(DeformableFailed {
                entity,
                stage: DeformableStage::Handles,
                error,
            });
        }
    }
    false
}

/// 5. When the solver just taken up holds or frees vertices through a correction fuller than
///    [`DeformSettings::refactorize_correction_at`], its layout factorized for itself on the
///    async pool and taken up when done, as a changed layout's solver is: the layout's next
///    changes are small against the new factor. A change of the layout made meanwhile drops it
///    where the change is made in the frame or the factorization has not started, and waits
///    for it otherwise ([`start_solver`]). (A solver shared from another instance is left to
///    that instance.)
fn refactorize_if_full(ready: &mut Ready, deformable: &Deformable, settings: &DeformSettings) {
    let (Some(at), Some(active)) = (settings.refactorize_correction_at, ready.solver.active())
    else {
        return;
    };
    let Some(solver) = active.engine.arap_solver() else {
        return;
    };
    // (a NaN setting is never reached)
    let load = solver.correction_load();
    let full = load > 0.0 && load >= f64::from(at);
    // a change made while it was built goes first (through its factor, or factorized)
    if !full || ready.dirty || ready.rebuild.is_some() {
        return;
    }
    let ops = ready.built.ops.clone();
    let welded = ready.built.welded.clone();
    let handles = solver.handles().to_vec();
    let key = active.key.clone();
    let params = params_of(deformable, settings.parallel_local_step);
    let placements = active.unset_handles();
    let job = Job::queue(move || {
        let shared = build_solver(&ops, &welded, &handles, None)?;
        Ok(ActiveSolver {
            engine: Engine::new(shared, params),
            key,
            handles: placements,
        })
    });
    ready.solver.set_pending(PendingSolver {
        job,
        refactorization: true,
    });
}

/// 5. An instance sharing a solver with a correction whose set another instance has since
///    factorized for itself ([`refactorize_if_full`]) moves to that factor in the frame it
///    learns of it, keeping its workspace (nothing to compute), so that the old factor goes
///    once no one holds it.
fn follow_refactorization(ready: &mut Ready, cache: &DeformCache) {
    if ready.dirty
        || ready.solver.pending().is_some()
        || std::mem::replace(&mut ready.refactorized_seen, cache.refactorized) == cache.refactorized
    {
        return;
    }
    let Some(active) = ready.solver.active_mut() else {
        return;
    };
    let Some(solver) = active.engine.arap_solver() else {
        return;
    };
    let Some(SharedSolver::Arap(own)) = cache.solvers.get(&active.key).and_then(|w| w.upgrade())
    else {
        return;
    };
    if solver.correction_load() == 0.0 || own.correction_load() > 0.0 {
        return;
    }
    let bases = active.bases();
    if let Some(replaced) = active.rebind(own) {
        active.carry_bases(&bases, &ready.positions);
        drop_off_frame(replaced);
        ready.solver.mark_fresh();
    }
}

/// 5. A solver for a changed layout: shared with another instance of the same mesh and layout,
///    waited for while another instance factorizes it, made in the frame through the factor in
///    use when the layout is the one that factor was computed for (a handle taken away that was
///    held through it, or one put back that was freed through it), or built on the async pool:
///    through that factor for up to a few hundred vertices held or freed, otherwise factorized.
fn start_solver(
    entity: Entity,
    ready: &mut Ready,
    deformable: &Deformable,
    settings: &DeformSettings,
    cache: &mut DeformCache,
) {
    // a changed layout's own build is waited for; the layout in use factorized for itself only
    // where the change needs the pool and that factorization has started
    let changing = ready.solver.pending().is_some_and(|p| !p.refactorization);
    // a changed skin hold is a changed layout
    if ready
        .resolved
        .as_ref()
        .is_some_and(|r| r.hold != skin_hold(deformable, ready))
    {
        ready.resolved = None;
        ready.dirty = true;
    }
    if !ready.dirty || changing || ready.rebuild.is_some() {
        return;
    }
    let refactorizing = ready.solver.pending().is_some_and(|p| !p.job.is_queued());
    ready.dirty = false;
    let resolved = resolved_layout(ready, skin_hold(deformable, ready));
    if resolved.handles.is_empty() {
        // the last handle went: the mesh keeps its shape, and the solver goes
        drop_refactorization(ready);
        if let Some(old) = ready.solver.take_active() {
            retire(cache, old, None);
        }
        return;
    }
    let params = params_of(deformable, settings.parallel_local_step);
    let key = &resolved.key;
    if let Some(shared) = cache.solvers.get(key).and_then(|w| w.upgrade()) {
        // another instance with this mesh and handle layout: share its factor
        let active = ActiveSolver {
            engine: Engine::new(shared, params),
            key: key.clone(),
            handles: placements_of(&resolved, &ready.rest_placements),
        };
        drop_refactorization(ready);
        take_up(ready, cache, active);
        return;
    }
    if cache.solver_pending_elsewhere(key, entity) {
        // the same factorization is being computed for another instance
        ready.dirty = true;
        return;
    }
    if back_to_own_set(ready, cache, &resolved) {
        return;
    }
    if refactorizing {
        // the layout in use is being factorized for itself: the change goes through that factor
        // once it is in
        ready.dirty = true;
        return;
    }
    drop_refactorization(ready);
    cache.pending_solvers.insert(key.clone(), entity);
    queue_solver(ready, resolved, params);
}

/// 5. The solver of `resolved` built on the async pool: through the factor in use for a set that
///    holds or frees a few vertices against it, otherwise factorized.
fn queue_solver(ready: &mut Ready, resolved: Arc<ResolvedLayout>, params: ArapParams) {
    let ops = ready.built.ops.clone();
    let welded = ready.built.welded.clone();
    let current = ready.solver.active().map(|a| a.engine.shared());
    let placements = placements_of(&resolved, &ready.rest_placements);
    let job = Job::queue(move || {
        let shared = build_solver(&ops, &welded, &resolved.handles, current.as_ref())?;
        Ok(ActiveSolver {
            engine: Engine::new(shared, params),
            key: resolved.key.clone(),
            handles: placements,
        })
    });
    ready.solver.set_pending(PendingSolver {
        job,
        refactorization: false,
    });
}

/// 5. The handles of the layout in use resolved to solver vertices, with the solver's cache key:
///    resolved once however many frames the layout waits (another instance's build, or the
///    layout in use factorized for itself).
fn resolved_layout(ready: &mut Ready, hold: Option<f32>) -> Arc<ResolvedLayout> {
    let Ready {
        resolved,
        layout,
        built,
        region_failures,
        ..
    } = ready;
    resolved
        .get_or_insert_with(|| {
            let (mut resolved, failures, taken) =
                resolve_layout(layout, &built.welded, &built.source);
            *region_failures = failures;
            // the skin's hold on every vertex no handle holds, once there is a handle
            if let Some(reach) = hold.filter(|_| !resolved.is_empty()) {
                let free: Vec<u32> = (0..taken.len() as u32)
                    .filter(|&v| !taken[v as usize])
                    .collect();
                if !free.is_empty() {
                    let weight = hold_weight(built.welded.mesh(), reach);
                    resolved.push((REST_HOLD, CoreHandle::soft(free, weight)));
                }
            }
            let (entities, handles): (Vec<Entity>, Vec<CoreHandle>) = resolved.into_iter().unzip();
            let key = solver_key(&built.ops, &handles);
            Arc::new(ResolvedLayout {
                entities,
                handles,
                key,
                hold,
            })
        })
        .clone()
}

/// The largest weight of the skin's hold relative to a vertex's stiffness: past it a hold is a
/// pin, and its factor loses precision.
const MAX_SKIN_HOLD: f64 = 1e6;

/// [`ArapSettings::skin_hold_reach`] where it applies: an ARAP deformable whose mesh has skin
/// weights, and a finite positive reach.
fn skin_hold(deformable: &Deformable, ready: &Ready) -> Option<f32> {
    let reach = deformable.arap_settings()?.skin_hold_reach;
    (ready.built.source.skin_weights.is_some() && reach.is_finite() && reach > 0.0).then_some(reach)
}

/// The skin's hold's weight for `reach` on `mesh`: `(mean edge length / (reach · diagonal))²`.
fn hold_weight(mesh: &deform_core::TriMesh, reach: f32) -> f64 {
    let p = mesh.positions();
    let edges = mesh.edges();
    let mean = edges
        .iter()
        .map(|&[a, b]| f64::from(p[a as usize].distance(p[b as usize])))
        .sum::<f64>()
        / edges.len().max(1) as f64;
    let (lo, hi) = mesh.bounding_box();
    let length = f64::from(reach) * f64::from(lo.distance(hi));
    let weight = (mean / length).powi(2);
    if weight.is_finite() {
        weight.min(MAX_SKIN_HOLD)
    } else {
        MAX_SKIN_HOLD
    }
}

/// 5. Back to the set the factor in use was computed for (a handle held through it taken away,
///    or one freed through it put back), which the handles alone tell: nothing to compute (the
///    factor keeps its own set's layout), so in this frame and in the engine's own workspace.
///    Vertices held or freed against that set need their correction's setup, which goes to the
///    async pool instead. True when the layout is in use.
fn back_to_own_set(ready: &mut Ready, cache: &mut DeformCache, resolved: &ResolvedLayout) -> bool {
    let key = &resolved.key;
    let Some(active) = ready.solver.active_mut() else {
        return false;
    };
    let Some(solver) = active
        .engine
        .factor_own_set(&ready.built.ops, &resolved.handles)
    else {
        return false;
    };
    let bases = active.bases();
    let Some(replaced) = active.rebind(solver) else {
        return false;
    };
    if Arc::strong_count(&replaced) == 1 {
        cache.solvers.remove(&active.key);
    }
    cache
        .solvers
        .insert(key.clone(), active.engine.shared().downgrade());
    active.key = key.clone();
    active.handles = placements_of(resolved, &ready.rest_placements);
    active.carry_bases(&bases, &ready.positions);
    drop_off_frame(replaced);
    ready.solver.mark_fresh();
    drop_refactorization(ready);
    true
}

/// 5. The handles of `resolved` with their rest placements and no transform given yet (unset,
///    NAN), so that the first frame of their solver sets every handle's target.
fn placements_of(
    resolved: &ResolvedLayout,
    rest: &RestPlacements,
) -> Vec<(Entity, Affine3A, Affine3A)> {
    resolved
        .entities
        .iter()
        .map(|e| (*e, rest.get(e).copied().unwrap_or_default(), Affine3A::NAN))
        .collect()
}

/// 5. The factorization of the layout in use for itself ([`refactorize_if_full`]), out of date
///    once the layout changed: dropped, its result unused.
fn drop_refactorization(ready: &mut Ready) {
    if ready.solver.pending().is_some_and(|p| p.refactorization) {
        ready.solver.take_pending();
    }
}

/// 5. `active` becomes the solver in use, warm-started from the one it replaces (its first
///    frames start from the last result and rotations); the replaced one is retired.
fn take_up(ready: &mut Ready, cache: &mut DeformCache, mut active: ActiveSolver) {
    let old = ready.solver.take_active();
    // a solver on other operators (a rebuilt mesh, other settings) starts from their rest shape
    if old
        .as_ref()
        .is_none_or(|old| old.engine.same_operators(&active.engine))
    {
        let bases = old.as_ref().map_or_else(Vec::new, ActiveSolver::bases);
        active.carry_bases(&bases, &ready.positions);
    }
    if let Some(mut old) = old {
        active.engine.warm_start_from(&mut old.engine);
        retire(cache, old, Some(&active.key));
    }
    ready.solver.put_active(active);
}

/// 5. A solver no longer in use is freed off the frame ([`drop_off_frame`]); the cache forgets
///    it at once when no other instance shares it and it is not the layout taken up (`next`).
fn retire(cache: &mut DeformCache, old: ActiveSolver, next: Option<&SolverKey>) {
    if old.engine.owns_solver() && next != Some(&old.key) {
        cache.solvers.remove(&old.key);
    }
    drop_off_frame(old);
}

/// 5. The handles the layout's resolution found holding no vertex, reported once per layout.
fn report_regions(commands: &mut Commands, entity: Entity, ready: &mut Ready) {
    for (handle, error) in ready.region_failures.drain(..) {
        let error = DeformableError::Region { handle, error };
        warn!("deformable {entity}: {error}");
        commands.trigger(DeformableFailed {
            entity,
            stage: DeformableStage::Handles,
            error,
        });
    }
}

fn fail(commands: &mut Commands, entity: Entity, error: DeformableError) {
    warn!("deformable {entity} cannot be deformed: {error}");
    commands.trigger(DeformableFailed {
        entity,
        stage: DeformableStage::Precompute,
        error,
    });
}

/// The handles whose regions select no vertex, each with why.
type RegionFailures = Vec<(Entity, RegionError)>;

/// Resolves handle regions to welded vertex indices, in the layout's order; a vertex two
/// handles claim is held by the newer (the one first seen later: a grab on top of a region
/// takes its vertices). Handles that hold no vertex are left out, each with why.
fn resolve_layout(
    layout: &[LayoutEntry],
    welded: &WeldedMesh,
    source: &Source,
) -> (Vec<(Entity, CoreHandle)>, RegionFailures, Vec<bool>) {
    let mut taken = vec![false; welded.mesh().vertex_count()];
    let mut newest_first: Vec<usize> = (0..layout.len()).collect();
    newest_first.sort_by_key(|&k| std::cmp::Reverse(layout[k].seen));
    let mut resolved: Vec<Option<CoreHandle>> = vec![None; layout.len()];
    let mut failures = Vec::new();
    for k in newest_first {
        let entry = &layout[k];
        match claim(entry, welded, source, &mut taken) {
            Ok(vertices) => {
                resolved[k] = Some(match entry.handle.constraint {
                    HandleConstraint::Hard => CoreHandle::hard(vertices),
                    HandleConstraint::Soft { weight } => CoreHandle::soft(vertices, weight as f64),
                });
            }
            Err(error) => failures.push((entry.entity, error)),
        }
    }
    let out = layout
        .iter()
        .zip(resolved)
        .filter_map(|(entry, handle)| Some((entry.entity, handle?)))
        .collect();
    (out, failures, taken)
}

/// The welded vertices `entry`'s region selects that no newer handle holds (`taken`), marked
/// taken; an error when there are none.
fn claim(
    entry: &LayoutEntry,
    welded: &WeldedMesh,
    source: &Source,
    taken: &mut [bool],
) -> Result<Vec<u32>, RegionError> {
    let selected: Vec<u32> = region_vertices(entry, source)?
        .into_iter()
        .filter_map(|input| welded.to_welded().get(input).copied())
        .collect();
    if selected.is_empty() {
        return Err(RegionError::Empty);
    }
    let mut vertices = Vec::new();
    for w in selected {
        if !std::mem::replace(&mut taken[w as usize], true) {
            vertices.push(w);
        }
    }
    if vertices.is_empty() {
        return Err(RegionError::Claimed);
    }
    Ok(vertices)
}

/// The mesh's own vertex indices a handle's region selects (before welding).
fn region_vertices(entry: &LayoutEntry, source: &Source) -> Result<Vec<usize>, RegionError> {
    let select = |keep: &dyn Fn(usize) -> bool| -> Vec<usize> {
        (0..source.positions.len()).filter(|&i| keep(i)).collect()
    };
    Ok(match &entry.handle.region {
        HandleRegion::Vertices(v) => v.iter().map(|&i| i as usize).collect(),
        HandleRegion::Sphere { center, radius } => {
            select(&|i| source.positions[i].distance(*center) <= *radius)
        }
        HandleRegion::Attribute { name, threshold } => {
            let values = source
                .groups
                .get(name.as_str())
                .ok_or_else(|| RegionError::NoAttribute { name: name.clone() })?;
            select(&|i| values.get(i).is_some_and(|v| v >= threshold))
        }
        &HandleRegion::Joint { joint, min_weight } => {
            if !(min_weight > 0.0 && min_weight <= 1.0) {
                return Err(RegionError::MinWeight { min_weight });
            }
            let index = entry.joint.ok_or(RegionError::NotAJoint { joint })?;
            let weights = source
                .skin_weights
                .as_ref()
                .ok_or(RegionError::NoSkinWeights)?;
            let weight_of = |(joints, weights): &([u16; 4], [f32; 4])| -> f32 {
                (0..4)
                    .filter(|&k| joints[k] == index)
                    .map(|k| weights[k])
                    .sum()
            };
            select(&|i| weights.get(i).is_some_and(|w| weight_of(w) >= min_weight))
        }
    })
}

/// 2, 3 and 5. Starts the builds and refactorizations asked for this frame on the async pool,
/// once the frame's solve is over (at the end of
/// [`DeformSystems::Writeback`]), so that their first
/// moments, an ordering and the first allocations, do not run beside the solve of the frame
/// that asked for them: that frame solves as a steady one.
pub(crate) fn start_queued(mut deformables: Query<&mut DeformableState>) {
    for mut state in &mut deformables {
        match &mut state.bypass_change_detection().phase {
            Phase::Starting(build) => build.start(),
            Phase::Ready(ready) => {
                if let Some(build) = &mut ready.rebuild {
                    build.start();
                }
                if let Some(pending) = ready.solver.pending_mut() {
                    pending.job.start();
                }
            }
            Phase::New | Phase::Failed(_) => {}
        }
    }
}
