//! [`DeformPlugin`]: [`Deformable`] meshes dragged by [`DeformHandle`]s, with its settings,
//! system sets, events and systems.
//!
//! The per-frame path of a deformable, one file per step:
//! 1. `systems::prepare`: reads new meshes, starts and collects precomputations (operators,
//!    then one factorized solver per handle layout) on the async compute pool, and reacts to
//!    changes of settings, meshes and handle sets;
//! 2. `systems::sync`: reads each handle's transform into its deformable's targets;
//! 3. `systems::solve`: runs the solves, in parallel across deformables;
//! 4. `systems::write_back`: writes the positions, normals and tangents into the meshes, and
//!    on to the GPU (the crate's `runtime::upload`; with the `render` feature `runtime::render`
//!    copies them into the renderer's vertex buffers during extraction); then
//!    `systems::prepare::start_queued` starts the precomputations and refactorizations the frame
//!    asked for, after its solve.
//!
//! The components are in `components`, the state each step keeps in `state` (per deformable) and
//! `cache` (shared between deformables), the per-method solver in `engine`, the events and the
//! error in `events`.

mod cache;
mod components;
mod diagnostics;
mod engine;
mod events;
mod skin;
mod slot;
mod state;
mod systems;

use bevy::asset::AssetEventSystems;
use bevy::ecs::schedule::{InternedScheduleLabel, ScheduleLabel};
use bevy::prelude::*;

pub(crate) use cache::DeformCache;
pub use components::*;
pub use diagnostics::DeformDiagnostics;
pub use events::{
    DeformableError, DeformableFailed, DeformableReady, DeformableStage, RegionError,
};
pub use state::{DeformableState, SolverInfo};

use crate::runtime::upload;

/// Deformation of [`Deformable`] meshes by [`DeformHandle`]s, and the system sets and settings
/// the crate's other plugins share (add it first; [`DeformPlugins`](crate::DeformPlugins) does).
///
/// ```no_run
/// # use bevy::prelude::*;
/// # use bevy_deform::prelude::*;
/// App::new().add_plugins((MinimalPlugins, DeformPlugin::default()));
/// ```
#[derive(Debug, Clone)]
pub struct DeformPlugin {
    schedule: InternedScheduleLabel,
    settings: DeformSettings,
}

impl Default for DeformPlugin {
    fn default() -> Self {
        Self {
            schedule: PostUpdate.intern(),
            settings: DeformSettings::default(),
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
        self.settings.parallel_local_step = parallel;
        self
    }

    /// A frame budget all deformables share ([`DeformSettings::frame_budget_ms`]).
    pub fn with_frame_budget_ms(mut self, ms: f32) -> Self {
        self.settings.frame_budget_ms = Some(ms);
        self
    }

    /// The settings an entity spawned with [`DeformableDefaults`] gets (instead of
    /// `Deformable::default()`), so an app sets its method, energy, iteration count and budget
    /// once.
    pub fn with_defaults(mut self, defaults: Deformable) -> Self {
        self.settings.defaults = defaults;
        self
    }

    /// Starts with these settings (the builder methods above set single fields of them); the
    /// app can change the [`DeformSettings`] resource at any time after.
    pub fn with_settings(mut self, settings: DeformSettings) -> Self {
        self.settings = settings;
        self
    }
}

/// Settings shared by every deformable, from the plugin's builder ([`DeformPlugin::with_settings`]
/// and the methods beside it); a resource the app may change while it runs.
#[derive(Resource, Debug, Clone, Reflect)]
#[reflect(Resource)]
pub struct DeformSettings {
    /// Whether a deformable's local step uses rayon (default true).
    pub parallel_local_step: bool,
    /// Milliseconds of the frame all deformables share for their solves (`None`: each runs its
    /// own `iterations_per_frame`, within its own `time_budget_ms`). Each frame the ARAP
    /// iterations it affords are dealt out: deformables that have waited 4 frames without one
    /// first, then one iteration at a time to the largest expected energy decrease per
    /// millisecond (from each one's last solve; one never solved yet first), up to each one's
    /// `iterations_per_frame`. The budget is wall time on the compute pool: the expected costs
    /// add up to at most this times the threads the deformables are spread over. One iteration
    /// is dealt every frame something is due; a Poisson solve is dealt whole.
    /// [`DeformableStats::waiting_frames`] shows who waits.
    pub frame_budget_ms: Option<f32>,
    /// What [`DeformableDefaults`] inserts ([`DeformPlugin::with_defaults`]).
    pub defaults: Deformable,
    /// Whether a deformed mesh goes to the GPU by a write straight into the vertex buffer it
    /// already occupies (default true; it takes the `render` feature and a render app, and
    /// without them this does nothing). Every frame a shape changes, Bevy otherwise clones the
    /// mesh into the render world and uploads its vertices and its index buffer again. The mesh
    /// asset is still written, but without an `AssetEvent::Modified`, and the plugin keeps the
    /// entity's `Aabb` (unless it has `NoAutoAabb`, `NoFrustumCulling` or
    /// `DynamicSkinnedMeshBounds`). Turn it off for a system that reacts to the mesh's change
    /// events.
    pub direct_upload: bool,
    /// How full a handle set's correction may get before that set is factorized for itself
    /// (default `Some(0.5)`; `None`, a value over 1, or NaN: never; 0: any correction).
    ///
    /// A handle added to or taken away from the set a factor was computed for is solved
    /// through that factor, by a low-rank correction of each solve, with no factorization and in
    /// the frame it is made, up to a limit
    /// ([`ArapSolver::correction_load`] is 1 there); a change past it is factorized on the
    /// async pool before it is in use. Once a correction in use is this full, its set is
    /// factorized on the async pool and taken up when done (the same shape, up to round-off),
    /// so that the changes after it are small again. A change that goes back to the set the
    /// factor in use was computed for is in use in its frame, and drops that factorization.
    /// Instances that share the corrected solver move to the new factor together.
    ///
    /// [`ArapSolver::correction_load`]: deform_core::arap::ArapSolver::correction_load
    pub refactorize_correction_at: Option<f32>,
}

impl Default for DeformSettings {
    fn default() -> Self {
        Self {
            parallel_local_step: true,
            frame_budget_ms: None,
            defaults: Deformable::default(),
            direct_upload: true,
            refactorize_correction_at: Some(0.5),
        }
    }
}

/// The schedule the crate's systems run in, chosen by [`DeformPlugin::in_schedule`].
#[derive(Resource, Debug, Clone, Copy)]
pub(crate) struct DeformSchedule(pub(crate) InternedScheduleLabel);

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
            .try_insert(settings.defaults.clone());
    }
}

/// The deformation systems, in the order they run (chained), by default in `PostUpdate` after
/// [`TransformSystems::Propagate`] and before [`AssetEventSystems`], so that handle transforms are
/// final and the mesh's bounds are recomputed in the same frame. The crate's other plugins order
/// their sets by these ([`PoseBlendSystems`](crate::pose_blend::PoseBlendSystems)). A frame pays
/// only for the systems that have work: with no deformable only `Prepare` runs, with every shape
/// settled no `Solve` runs, and with no new shape no write-back.
#[derive(SystemSet, Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DeformSystems {
    /// Asks for the precomputation of new deformables (started on the async compute pool at the
    /// end of `Writeback`), collects finished precomputations and
    /// refactorizations, and asks for them again when a setting, the mesh or the handle set
    /// changed. Run systems that add or remove handles before this.
    Prepare,
    /// Reads every handle's transform into its deformable's targets. Move handles before this.
    SyncHandles,
    /// Runs the ARAP iterations (or the Poisson solve) of every ready deformable whose shape is
    /// not final, in parallel across deformables, and triggers `DeformableFailed` for a failed
    /// solve.
    Solve,
    /// Writes positions, normals and tangents into each deformable's mesh, in place; then
    /// starts, on the async compute pool, the precomputations and refactorizations that
    /// `Prepare` asked for this frame.
    Writeback,
}

impl Plugin for DeformPlugin {
    fn build(&self, app: &mut App) {
        app.register_type::<Deformable>()
            .register_type::<DeformMethod>()
            .register_type::<ArapSettings>()
            .register_type::<SubspaceSettings>()
            .register_type::<DeformHandle>()
            .register_type::<HandleOf>()
            .register_type::<DeformHandles>()
            .register_type::<DeformableStats>()
            .register_type::<SolverInfo>()
            .register_type::<DeformSettings>()
            .register_type::<DeformableDefaults>()
            .init_resource::<DeformCache>()
            .insert_resource(self.settings.clone())
            .init_resource::<upload::VertexUploads>()
            .insert_resource(DeformSchedule(self.schedule))
            .add_observer(insert_defaults);
        diagnostics::register(app);
        self.configure_sets(app);
        self.add_systems(app);
    }

    fn finish(&self, _app: &mut App) {
        // after every plugin's build, so the render app exists whatever the plugins' order
        #[cfg(feature = "render")]
        crate::runtime::render::add_direct_upload(_app);
    }
}

impl DeformPlugin {
    /// The sets, chained, after transform propagation and before the asset events in
    /// `PostUpdate`.
    fn configure_sets(&self, app: &mut App) {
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
    }

    fn add_systems(&self, app: &mut App) {
        app.add_systems(
            self.schedule,
            (
                // always: it also lets go of what despawned deformables held
                systems::prepare::prepare_deformers.in_set(DeformSystems::Prepare),
                upload::reupload_refused
                    .run_if(upload::any_refused)
                    .in_set(DeformSystems::Prepare),
                (
                    systems::sync::sync_handles.in_set(DeformSystems::SyncHandles),
                    systems::solve::solve_deformers
                        .run_if(systems::solve::any_solve_due)
                        .in_set(DeformSystems::Solve),
                    systems::write_back::write_back
                        .run_if(systems::write_back::any_write_due)
                        .in_set(DeformSystems::Writeback),
                    skin::play_skins
                        .after(systems::write_back::write_back)
                        .in_set(DeformSystems::Writeback),
                    systems::prepare::start_queued
                        .after(skin::play_skins)
                        .in_set(DeformSystems::Writeback),
                )
                    // an app with no deformable pays for none of the frame's systems
                    .run_if(any_with_component::<Deformable>),
                // always: an empty cache is measured too
                diagnostics::measure
                    .after(systems::prepare::start_queued)
                    .in_set(DeformSystems::Writeback),
            ),
        );
    }
}

/// The schedule of [`DeformPlugin`], for the crate's other plugins.
///
/// # Panics
/// When `DeformPlugin` was not added first (a mistake in the app's set-up, not in its data).
pub(crate) fn deform_schedule(app: &App, plugin: &str) -> InternedScheduleLabel {
    match app.world().get_resource::<DeformSchedule>() {
        Some(s) => s.0,
        None => panic!("{plugin} needs DeformPlugin added before it (or add DeformPlugins)"),
    }
}
