//! One app and one set of helpers for every plugin test: frames run until a condition holds
//! (the async pool finishes when it finishes), never for a wall-clock time.

use std::time::Duration;

use bevy::app::Plugins;
use bevy::diagnostic::{DiagnosticPath, DiagnosticsStore};
use bevy::mesh::{MeshPlugin, VertexAttributeValues};
use bevy::prelude::*;
use bevy::time::TimeUpdateStrategy;
use bevy_deform::prelude::*;

/// A headless app with every plugin of the crate.
pub fn app() -> App {
    app_with(DeformPlugins)
}

/// A headless app with `plugins` (the crate's, set up as a test needs).
pub fn app_with<M>(plugins: impl Plugins<M>) -> App {
    let mut app = App::new();
    app.add_plugins((
        MinimalPlugins,
        AssetPlugin::default(),
        MeshPlugin,
        TransformPlugin,
    ))
    .add_plugins(plugins)
    .insert_resource(TimeUpdateStrategy::ManualDuration(Duration::from_secs_f32(
        1.0 / 60.0,
    )));
    app.finish();
    app.cleanup();
    app
}

/// The most frames [`until`] runs before it gives up: far more than any precomputation here
/// needs, so that a test fails on a condition that never comes instead of hanging.
const MAX_FRAMES: usize = 200_000;

/// Runs frames until `done` holds (checked after each frame).
pub fn until(app: &mut App, what: &str, mut done: impl FnMut(&mut World) -> bool) {
    for _ in 0..MAX_FRAMES {
        app.update();
        if done(app.world_mut()) {
            return;
        }
        std::thread::yield_now();
    }
    panic!("gave up waiting for {what} after {MAX_FRAMES} frames");
}

/// Runs frames until every deformable and pose blend is ready (or failed) and no
/// precomputation, rebuild or refactorization is in flight.
pub fn until_idle(app: &mut App) {
    until(app, "the plugin to be idle", |world| {
        let deformers = world
            .query::<&DeformableState>()
            .iter(world)
            .all(|s| (s.is_ready() || s.error().is_some()) && !s.is_rebuilding());
        let blends = world
            .query::<&PoseBlendState>()
            .iter(world)
            .all(|s| !s.is_preparing());
        deformers && blends
    });
}

/// Waits until the plugin is idle, then runs `n` frames (for the solves to converge).
pub fn settle(app: &mut App, n: usize) {
    until_idle(app);
    frames(app, n);
}

/// Runs `n` frames.
pub fn frames(app: &mut App, n: usize) {
    for _ in 0..n {
        app.update();
    }
}

/// Every event `E` triggered since [`record`] was called.
#[derive(Resource)]
pub struct Seen<E>(pub Vec<E>);

/// Starts recording the events `E`.
pub fn record<E: EntityEvent + Clone>(app: &mut App) {
    app.insert_resource(Seen::<E>(Vec::new()));
    app.add_observer(|event: On<E>, mut seen: ResMut<Seen<E>>| {
        seen.0.push((*event).clone());
    });
}

/// The events `E` seen since the last take, taken out.
pub fn take_seen<E: Send + Sync + 'static>(app: &mut App) -> Vec<E> {
    std::mem::take(&mut app.world_mut().resource_mut::<Seen<E>>().0)
}

/// How many events `E` were seen.
pub fn seen<E: Send + Sync + 'static>(app: &App) -> usize {
    app.world().resource::<Seen<E>>().0.len()
}

/// The last value of one of the plugin's diagnostics (`DeformDiagnostics`), as a count.
pub fn diagnostic(world: &World, path: &DiagnosticPath) -> usize {
    let value = world
        .resource::<DiagnosticsStore>()
        .get(path)
        .and_then(|d| d.value())
        .unwrap_or_else(|| panic!("{path} was not measured"));
    value as usize
}

pub fn bar_mesh() -> Mesh {
    // a cylinder along y with rings, so that it can bend (its caps are seams: welded)
    Cylinder::new(0.2, 2.0)
        .mesh()
        .resolution(12)
        .segments(16)
        .build()
}

pub fn mesh_positions(mesh: &Mesh) -> Vec<Vec3> {
    match mesh.attribute(Mesh::ATTRIBUTE_POSITION).unwrap() {
        VertexAttributeValues::Float32x3(p) => p.iter().map(|v| Vec3::from_array(*v)).collect(),
        _ => unreachable!(),
    }
}

/// The positions the entity shows (its `Mesh3d`).
pub fn positions(app: &App, entity: Entity) -> Vec<Vec3> {
    let handle = &app.world().get::<Mesh3d>(entity).unwrap().0;
    mesh_positions(app.world().resource::<Assets<Mesh>>().get(handle).unwrap())
}

/// A hard sphere handle of radius 0.35 on `owner`'s vertices around `center` (mesh-local), placed
/// at `placement`.
pub fn spawn_handle(app: &mut App, owner: Entity, center: Vec3, placement: Vec3) -> Entity {
    spawn_sphere_handle(app, owner, center, 0.35, placement)
}

/// A hard sphere handle of `radius` on `owner`'s vertices around `center`, placed at `placement`.
pub fn spawn_sphere_handle(
    app: &mut App,
    owner: Entity,
    center: Vec3,
    radius: f32,
    placement: Vec3,
) -> Entity {
    app.world_mut()
        .spawn((
            DeformHandle::sphere(center, radius),
            Transform::from_translation(placement),
            HandleOf(owner),
        ))
        .id()
}

/// A deformable bar (8 ARAP iterations a frame) with a handle at each end: (bar, bottom, top,
/// the mesh asset).
pub fn spawn_bar(app: &mut App) -> (Entity, Entity, Entity, Handle<Mesh>) {
    let settings = ArapSettings {
        iterations_per_frame: 8,
        ..default()
    };
    spawn_bar_of(app, bar_mesh(), settings)
}

/// [`spawn_bar`] for another mesh of the same bar (2 long, upright, centred) and other settings,
/// with an asset of its own.
pub fn spawn_bar_of(
    app: &mut App,
    mesh: Mesh,
    settings: ArapSettings,
) -> (Entity, Entity, Entity, Handle<Mesh>) {
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    let e = app
        .world_mut()
        .spawn((Mesh3d(mesh.clone()), Deformable::arap(settings)))
        .id();
    let bottom = spawn_handle(app, e, Vec3::new(0.0, -1.0, 0.0), Vec3::new(0.0, -1.0, 0.0));
    let top = spawn_handle(app, e, Vec3::new(0.0, 1.0, 0.0), Vec3::new(0.0, 1.0, 0.0));
    (e, bottom, top, mesh)
}

/// A finer bar than `bar_mesh` (4,656 vertices), for handle sets held or freed through a
/// factor.
pub fn fine_bar() -> Mesh {
    Cylinder::new(0.2, 2.0)
        .mesh()
        .resolution(48)
        .segments(96)
        .build()
}

/// A handle on the few vertices within 0.05 of `at`.
pub fn patch(app: &mut App, owner: Entity, at: Vec3) -> Entity {
    spawn_sphere_handle(app, owner, at, 0.05, at)
}

/// The bar's rest positions and the bar twisted by `angle` about its axis (y), growing with
/// height.
pub fn bar_poses(mesh: &Mesh, angle: f32) -> (Vec<Vec3>, Vec<Vec3>) {
    let rest = mesh_positions(mesh);
    let twisted = rest
        .iter()
        .map(|p| Quat::from_rotation_y(angle * (p.y + 1.0) / 2.0) * *p)
        .collect();
    (rest, twisted)
}

/// A bar with the pose blend `blend` makes of a set of two poses: the bar at rest and twisted by
/// `angle` ([`bar_poses`]).
pub fn spawn_twist_blend(
    app: &mut App,
    angle: f32,
    blend: impl FnOnce(Handle<PoseSet>) -> PoseBlend,
) -> Entity {
    let mesh = bar_mesh();
    let (rest, twisted) = bar_poses(&mesh, angle);
    let set = app
        .world_mut()
        .resource_mut::<Assets<PoseSet>>()
        .add(PoseSet {
            poses: vec![rest, twisted],
        });
    let mesh = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
    app.world_mut().spawn((Mesh3d(mesh), blend(set))).id()
}

/// Moves `entity`'s transform by `by`.
pub fn nudge(app: &mut App, entity: Entity, by: Vec3) {
    app.world_mut()
        .get_mut::<Transform>(entity)
        .unwrap()
        .translation += by;
}

/// The ARAP settings of deformable `e`, to change.
pub fn arap_settings(app: &mut App, e: Entity) -> Mut<'_, ArapSettings> {
    app.world_mut()
        .get_mut::<Deformable>(e)
        .unwrap()
        .map_unchanged(|d| match &mut d.method {
            DeformMethod::Arap(s) => s,
            DeformMethod::Poisson | DeformMethod::Subspace(_) => panic!("not an ARAP deformable"),
        })
}

/// Sets deformable `e`'s ARAP energy.
pub fn set_energy(app: &mut App, e: Entity, energy: DeformEnergy) {
    arap_settings(app, e).energy = energy;
}

/// The largest distance between corresponding points of `a` and `b`.
pub fn max_distance(a: &[Vec3], b: &[Vec3]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| x.distance(*y))
        .fold(0.0, f32::max)
}

/// The mesh assets modified since [`record_modified`] was called (or the list last cleared).
#[derive(Resource, Default)]
pub struct Modified(pub Vec<AssetId<Mesh>>);

/// Starts recording `AssetEvent::Modified` of meshes into [`Modified`].
pub fn record_modified(app: &mut App) {
    app.init_resource::<Modified>().add_systems(
        Last,
        |mut events: MessageReader<AssetEvent<Mesh>>, mut seen: ResMut<Modified>| {
            for event in events.read() {
                if let AssetEvent::Modified { id } = event {
                    seen.0.push(*id);
                }
            }
        },
    );
}

/// Every thread of the async compute pool kept busy until this is dropped, so that what the
/// plugin starts there meanwhile waits in the pool's queue: a test's way to catch a job while it
/// is pending, whatever the machine's speed.
pub struct AsyncPoolHold {
    gate: std::sync::Arc<Gate>,
    _tasks: Vec<bevy::tasks::Task<()>>,
}

/// How many threads hold the pool, and whether they may go.
#[derive(Default)]
struct Gate {
    state: std::sync::Mutex<(usize, bool)>,
    changed: std::sync::Condvar,
}

impl AsyncPoolHold {
    /// Occupies every thread of the pool, and returns once each runs one of the holding tasks.
    pub fn new() -> Self {
        let pool = bevy::tasks::AsyncComputeTaskPool::get();
        let gate = std::sync::Arc::new(Gate::default());
        let tasks = (0..pool.thread_num())
            .map(|_| {
                let gate = gate.clone();
                pool.spawn(async move {
                    let mut state = gate.state.lock().unwrap();
                    state.0 += 1;
                    gate.changed.notify_all();
                    while !state.1 {
                        state = gate.changed.wait(state).unwrap();
                    }
                })
            })
            .collect();
        let mut state = gate.state.lock().unwrap();
        while state.0 < pool.thread_num() {
            state = gate.changed.wait(state).unwrap();
        }
        drop(state);
        Self {
            gate,
            _tasks: tasks,
        }
    }
}

impl Drop for AsyncPoolHold {
    fn drop(&mut self) {
        self.gate.state.lock().unwrap().1 = true;
        self.gate.changed.notify_all();
    }
}

/// Holds the async pool ([`AsyncPoolHold`]) from the frame the first of `pairs` (deformable,
/// handle) has its handle in use, before what that frame asks of the pool starts
/// ([`DeformSystems::Writeback`]), until [`release_pool`].
pub fn hold_pool_once_in_use(app: &mut App, pairs: Vec<(Entity, Entity)>) {
    app.insert_resource(HoldPoolOnceInUse { pairs, hold: None });
    app.add_systems(
        PostUpdate,
        hold_once_in_use
            .after(DeformSystems::Prepare)
            .before(DeformSystems::Writeback),
    );
}

/// Lets the pool held by [`hold_pool_once_in_use`] go.
pub fn release_pool(app: &mut App) {
    app.world_mut().remove_resource::<HoldPoolOnceInUse>();
}

#[derive(Resource)]
struct HoldPoolOnceInUse {
    pairs: Vec<(Entity, Entity)>,
    hold: Option<AsyncPoolHold>,
}

fn hold_once_in_use(hold: Option<ResMut<HoldPoolOnceInUse>>, states: Query<&DeformableState>) {
    let Some(mut hold) = hold else {
        return;
    };
    let in_use = hold.pairs.iter().any(|&(deformable, handle)| {
        states
            .get(deformable)
            .is_ok_and(|s| s.is_handle_in_use(handle))
    });
    if in_use && hold.hold.is_none() {
        hold.hold = Some(AsyncPoolHold::new());
    }
}

/// A small deterministic generator (SplitMix64), so a failure can be replayed.
pub struct Random(pub u64);

impl Random {
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [a, b).
    pub fn range(&mut self, a: f32, b: f32) -> f32 {
        a + (b - a) * (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }

    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Resident memory of this process, in bytes (Linux; 0 elsewhere).
pub fn resident_bytes() -> u64 {
    std::fs::read_to_string("/proc/self/statm")
        .ok()
        .and_then(|s| s.split_whitespace().nth(1)?.parse::<u64>().ok())
        .map_or(0, |pages| pages * 4096)
}
