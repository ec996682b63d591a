//! The churn test: a seeded random sequence of what a game does to the plugin, frame after
//! frame: deformables, handles and pose blends spawned and despawned; meshes swapped and edited
//! in place (poisoned with a NaN and healed again); settings changed; joints of a skinned
//! deformable moved and despawned; NaN and huge values in transforms, soft weights, pose weights
//! and budgets; frame budgets of 0 and `f32::MAX`. After every frame: nothing panicked, every mesh
//! shown is finite, no failure is reported again and again while nothing about its entity changed
//! (the test's changes, and the plugin's taking up of a new precomputation, a `*Ready`), and the
//! cache holds no more than its live deformables use. At the end, with everything despawned, the
//! cache is empty and every private mesh copy is gone.
//!
//! `a_game_s_churn` runs a few hundred frames of three seeds (`DEFORM_SEEDS=N` for N seeds);
//! `soak_churn` runs 10,000 frames and checks that resident memory stays flat (ignored by
//! default; CI runs it with the soak test).

use std::collections::HashMap;

use bevy::mesh::VertexAttributeValues;
use bevy::mesh::skinning::{SkinnedMesh, SkinnedMeshInverseBindposes};
use bevy::prelude::*;
use bevy_deform::prelude::*;

use crate::common::*;
use crate::skinned::skinned_bar_mesh;

/// The most deformables alive at once.
const MOST_DEFORMABLES: usize = 6;
/// The most pose blends alive at once.
const MOST_BLENDS: usize = 3;

/// What the test has made, and how far each entity's story has gone: `epoch` grows whenever the
/// test changes anything about an entity (its components, its handles, its mesh, its joints),
/// so that a failure reported twice in one epoch was reported twice for the same cause.
struct Churn {
    app: App,
    random: Random,
    /// The source meshes (the bar, a sphere, a torus; the skinned bar last) and their rest
    /// positions, for healing an edit.
    sources: Vec<(Handle<Mesh>, Vec<Vec3>)>,
    skin: Handle<SkinnedMeshInverseBindposes>,
    poses: Handle<PoseSet>,
    deformables: Vec<Entity>,
    /// Each handle with its owner.
    handles: Vec<(Entity, Entity)>,
    blends: Vec<Entity>,
    /// The joints of each skinned deformable.
    joints: HashMap<Entity, Vec<Entity>>,
    epoch: HashMap<Entity, u64>,
    /// (entity, epoch, what failed and why) → times reported.
    reported: HashMap<(Entity, u64, String), Vec<usize>>,
    /// Per entity, the frames and source lines of the test's changes to it (for a failure's
    /// message).
    history: HashMap<Entity, Vec<(usize, u32)>>,
    frame: usize,
}

impl Churn {
    fn new(seed: u64) -> Self {
        let mut app = app();
        record::<DeformableFailed>(&mut app);
        record::<PoseBlendFailed>(&mut app);
        record::<DeformableReady>(&mut app);
        record::<PoseBlendReady>(&mut app);
        let skinned = skinned_bar_mesh();
        let meshes = [
            bar_mesh(),
            Sphere::new(0.5).mesh().ico(2).unwrap(),
            Torus::new(0.3, 0.6).mesh().build(),
            skinned,
        ];
        let sources = meshes
            .into_iter()
            .map(|mesh| {
                let rest = mesh_positions(&mesh);
                let handle = app.world_mut().resource_mut::<Assets<Mesh>>().add(mesh);
                (handle, rest)
            })
            .collect();
        let skin = app
            .world_mut()
            .resource_mut::<Assets<SkinnedMeshInverseBindposes>>()
            .add(SkinnedMeshInverseBindposes::from(vec![
                Mat4::from_translation(Vec3::Y),
                Mat4::from_translation(-Vec3::Y),
            ]));
        let (rest, twisted) = bar_poses(&bar_mesh(), 2.0);
        let poses = app
            .world_mut()
            .resource_mut::<Assets<PoseSet>>()
            .add(PoseSet {
                poses: vec![rest, twisted],
            });
        Self {
            app,
            random: Random(seed),
            sources,
            skin,
            poses,
            deformables: Vec::new(),
            handles: Vec::new(),
            blends: Vec::new(),
            joints: HashMap::new(),
            epoch: HashMap::new(),
            reported: HashMap::new(),
            history: HashMap::new(),
            frame: 0,
        }
    }

    #[track_caller]
    fn changed(&mut self, entity: Entity) {
        *self.epoch.entry(entity).or_default() += 1;
        let line = std::panic::Location::caller().line();
        self.history
            .entry(entity)
            .or_default()
            .push((self.frame, line));
    }

    fn changed_all(&mut self) {
        for epoch in self.epoch.values_mut() {
            *epoch += 1;
        }
    }

    /// A value a game might put in a float: mostly `usual`, sometimes one that is not.
    fn hostile(&mut self, usual: f32) -> f32 {
        match self.random.below(40) {
            0 => f32::NAN,
            1 => 1e30,
            2 => -1e30,
            3 => f32::INFINITY,
            4 => 0.0,
            _ => usual,
        }
    }

    fn budget(&mut self) -> Option<f32> {
        match self.random.below(6) {
            0 => Some(0.0),
            1 => Some(f32::MAX),
            2 => Some(f32::NAN),
            3 => Some(2.0),
            _ => None,
        }
    }

    fn deformable(&mut self) -> Deformable {
        let energy = match self.random.below(3) {
            0 => DeformEnergy::Spokes,
            1 => DeformEnergy::SpokesAndRims,
            _ => DeformEnergy::SmoothRotations {
                alpha: self.hostile(0.1),
            },
        };
        let method = if self.random.below(5) == 0 {
            DeformMethod::Poisson
        } else if self.random.below(4) == 0 {
            DeformMethod::Subspace(SubspaceSettings {
                functions: [0, 1, 6, 300][self.random.below(4)],
                clusters: [0, 12, 100_000][self.random.below(3)],
                iterations_per_frame: [0, 1, 4][self.random.below(3)],
                tolerance: [1e-6, 0.0][self.random.below(2)],
                seed: self.random.below(1000) as u64,
            })
        } else {
            DeformMethod::Arap(ArapSettings {
                energy,
                iterations_per_frame: [0, 1, 4, 64][self.random.below(4)],
                tolerance: [1e-6, 0.0, 1e-3][self.random.below(3)],
                time_budget_ms: self.budget(),
                accelerate: self.random.below(2) == 0,
                skin_hold_reach: self.hostile(0.1),
            })
        };
        Deformable {
            method,
            weld_tolerance: [1e-6, 1e-6, 1e-6, 0.0, 2.0, f32::NAN][self.random.below(6)],
        }
    }

    fn spawn_deformable(&mut self) {
        let which = self.random.below(self.sources.len());
        let mesh = Mesh3d(self.sources[which].0.clone());
        let deformable = self.deformable();
        let at = Transform::from_xyz(self.random.range(-3.0, 3.0), 0.0, 0.0);
        let entity = if which == self.sources.len() - 1 {
            // the skinned bar, with its two joints
            let world = self.app.world_mut();
            let root = world.spawn(Transform::from_translation(-Vec3::Y)).id();
            let tip = world
                .spawn((Transform::from_xyz(0.0, 2.0, 0.0), ChildOf(root)))
                .id();
            let skin = SkinnedMesh {
                inverse_bindposes: self.skin.clone(),
                joints: vec![root, tip],
            };
            let entity = world.spawn((mesh, skin, deformable, at)).id();
            self.joints.insert(entity, vec![root, tip]);
            entity
        } else {
            self.app.world_mut().spawn((mesh, deformable, at)).id()
        };
        self.deformables.push(entity);
        self.changed(entity);
    }

    fn despawn_deformable(&mut self) {
        let entity = self
            .deformables
            .swap_remove(self.random.below(self.deformables.len()));
        self.app.world_mut().despawn(entity);
        // its handles go with it
        self.handles.retain(|&(_, owner)| owner != entity);
        for joint in self.joints.remove(&entity).unwrap_or_default() {
            if let Ok(joint) = self.app.world_mut().get_entity_mut(joint) {
                joint.despawn();
            }
        }
    }

    fn spawn_handle(&mut self) {
        let owner = self.deformables[self.random.below(self.deformables.len())];
        let center = Vec3::new(
            self.random.range(-0.6, 0.6),
            self.random.range(-1.0, 1.0),
            self.random.range(-0.6, 0.6),
        );
        let mut handle = match self.random.below(10) {
            // no vertex, or one the mesh does not have
            0 => DeformHandle::sphere(center, 0.0),
            1 => DeformHandle::vertices([0, 1_000_000]),
            2 => DeformHandle::attribute("no such group"),
            _ => DeformHandle::sphere(center, self.random.range(0.1, 0.5)),
        };
        if self.random.below(3) == 0 {
            let weight = self.hostile(1.0);
            handle = handle.soft(if self.random.below(20) == 0 {
                -1.0
            } else {
                weight
            });
        }
        let mut entity = self.app.world_mut().spawn((
            handle,
            Transform::from_translation(center),
            HandleOf(owner),
        ));
        // sometimes glued to a joint of a skinned deformable
        if let Some(joints) = self.joints.get(&owner)
            && self.random.below(2) == 0
        {
            let joint = joints[self.random.below(joints.len())];
            if entity.world().get_entity(joint).is_ok() {
                entity.insert(ChildOf(joint));
            }
        }
        let handle = entity.id();
        self.handles.push((handle, owner));
        self.changed(owner);
    }

    fn despawn_handle(&mut self) {
        let (handle, owner) = self
            .handles
            .swap_remove(self.random.below(self.handles.len()));
        if let Ok(entity) = self.app.world_mut().get_entity_mut(handle) {
            entity.despawn();
        }
        self.changed(owner);
    }

    fn move_handles(&mut self) {
        for k in 0..self.handles.len() {
            if self.random.below(3) != 0 {
                continue;
            }
            let (handle, owner) = self.handles[k];
            let by = Vec3::new(
                {
                    let usual = self.random.range(-0.4, 0.4);
                    self.hostile(usual)
                },
                self.random.range(-0.2, 0.2),
                self.random.range(-0.4, 0.4),
            );
            let scale = if self.random.below(60) == 0 {
                Vec3::ZERO
            } else {
                Vec3::ONE
            };
            let angle = self.random.range(-1.0, 1.0);
            if let Some(mut transform) = self.app.world_mut().get_mut::<Transform>(handle) {
                transform.translation += by;
                transform.rotation = Quat::from_rotation_z(angle);
                transform.scale = scale;
            }
            self.changed(owner);
        }
    }

    fn change_deformable(&mut self) {
        let entity = self.deformables[self.random.below(self.deformables.len())];
        match self.random.below(4) {
            0 => {
                let deformable = self.deformable();
                self.app.world_mut().entity_mut(entity).insert(deformable);
            }
            1 => {
                // another mesh (a skin that has no joints for it is the skin's failure)
                let which = self.random.below(self.sources.len());
                let mesh = Mesh3d(self.sources[which].0.clone());
                self.app.world_mut().entity_mut(entity).insert(mesh);
            }
            2 => {
                // a pose blend beside the deformable is refused
                let blend = PoseBlend::new(self.poses.clone(), vec![0.0, 0.5]);
                self.app.world_mut().entity_mut(entity).insert(blend);
            }
            _ => {
                let at = {
                    let usual = self.random.range(-3.0, 3.0);
                    self.hostile(usual)
                };
                if let Some(mut transform) = self.app.world_mut().get_mut::<Transform>(entity) {
                    transform.translation.x = at;
                }
            }
        }
        self.changed(entity);
    }

    fn spawn_blend(&mut self) {
        let method = [
            BlendMethod::Linear,
            BlendMethod::Poisson,
            BlendMethod::Dihedral,
        ][self.random.below(3)];
        let mut blend = PoseBlend::new(self.poses.clone(), vec![0.0, 0.5]).with_method(method);
        blend.time_budget_ms = self.budget();
        let mesh = Mesh3d(self.sources[0].0.clone());
        let entity = self.app.world_mut().spawn((mesh, blend)).id();
        self.blends.push(entity);
        self.changed(entity);
    }

    fn change_blend(&mut self) {
        let k = self.random.below(self.blends.len());
        let entity = self.blends[k];
        match self.random.below(8) {
            0 => {
                self.app.world_mut().despawn(entity);
                self.blends.swap_remove(k);
                return;
            }
            1 => {
                // a deformable beside the blend is refused
                self.app
                    .world_mut()
                    .entity_mut(entity)
                    .insert(Deformable::default());
            }
            2 => {
                // a wrong count of weights
                if let Some(mut blend) = self.app.world_mut().get_mut::<PoseBlend>(entity) {
                    blend.weights = vec![0.0, 0.5, 0.5];
                }
            }
            _ => {
                let weight = {
                    let usual = self.random.range(-0.5, 1.5);
                    self.hostile(usual)
                };
                if let Some(mut blend) = self.app.world_mut().get_mut::<PoseBlend>(entity) {
                    blend.weights = vec![0.0, weight];
                }
            }
        }
        self.changed(entity);
    }

    /// Edits a source mesh in place: stretched, poisoned with a NaN, or healed back to rest.
    fn edit_mesh(&mut self) {
        let which = self.random.below(self.sources.len());
        let (handle, rest) = self.sources[which].clone();
        let edit = self.random.below(3);
        let vertex = self.random.below(rest.len());
        {
            let mut meshes = self.app.world_mut().resource_mut::<Assets<Mesh>>();
            let mut mesh = meshes.get_mut(&handle).unwrap();
            if let Ok(VertexAttributeValues::Float32x3(p)) =
                mesh.try_attribute_mut(Mesh::ATTRIBUTE_POSITION)
            {
                match edit {
                    0 => p.iter_mut().for_each(|v| v[1] *= 1.05),
                    1 => p[vertex][0] = f32::NAN,
                    _ => p.iter_mut().zip(&rest).for_each(|(v, r)| *v = r.to_array()),
                }
            }
        }
        // every entity that shows it (or once did) may rebuild
        self.changed_all();
    }

    /// Moves the joints of a skinned deformable, or despawns one.
    fn move_joints(&mut self) {
        let Some((&owner, joints)) = self.joints.iter().nth(self.random.below(self.joints.len()))
        else {
            return;
        };
        let joints = joints.clone();
        let joint = joints[self.random.below(joints.len())];
        if self.random.below(30) == 0 {
            if let Ok(entity) = self.app.world_mut().get_entity_mut(joint) {
                entity.despawn();
            }
        } else {
            let angle = {
                let usual = self.random.range(-1.0, 1.0);
                self.hostile(usual)
            };
            if let Some(mut transform) = self.app.world_mut().get_mut::<Transform>(joint) {
                transform.rotation = Quat::from_rotation_z(angle);
            }
        }
        self.changed(owner);
    }

    fn change_settings(&mut self) {
        let budget = self.budget();
        let mut settings = self.app.world_mut().resource_mut::<DeformSettings>();
        settings.frame_budget_ms = budget;
        self.changed_all();
    }

    /// One frame of what a game does, then the frame itself and the checks after it.
    fn frame(&mut self, frame: usize) {
        self.frame = frame;
        let r = self.random.below(100);
        match r {
            0..=3 if self.deformables.len() < MOST_DEFORMABLES => self.spawn_deformable(),
            4..=5 if !self.deformables.is_empty() => self.despawn_deformable(),
            6..=13 if !self.deformables.is_empty() => self.spawn_handle(),
            14..=19 if !self.handles.is_empty() => self.despawn_handle(),
            20..=23 if !self.deformables.is_empty() => self.change_deformable(),
            24..=25 if self.blends.len() < MOST_BLENDS => self.spawn_blend(),
            26..=30 if !self.blends.is_empty() => self.change_blend(),
            31 => self.edit_mesh(),
            32..=35 if !self.joints.is_empty() => self.move_joints(),
            36 => self.change_settings(),
            _ => {}
        }
        if self.random.below(4) == 0 {
            self.move_handles();
        }
        self.app.update();
        self.check(frame);
    }

    fn check(&mut self, frame: usize) {
        let world = self.app.world();
        for &entity in self.deformables.iter().chain(&self.blends) {
            let Some(Mesh3d(mesh)) = world.get::<Mesh3d>(entity) else {
                continue;
            };
            // the source meshes are poisoned on purpose: only what the plugin wrote counts
            if self
                .sources
                .iter()
                .any(|(source, _)| source.id() == mesh.id())
            {
                continue;
            }
            let Some(mesh) = world.resource::<Assets<Mesh>>().get(mesh) else {
                continue;
            };
            assert!(
                mesh_positions(mesh).iter().all(|p| p.is_finite()),
                "frame {frame}: {entity} shows a non-finite vertex (a deformable: {}; the test's \
                 changes to it, frame and line: {:?})",
                self.deformables.contains(&entity),
                self.history
                    .get(&entity)
                    .map(|h| &h[h.len().saturating_sub(12)..])
            );
        }
        // a precomputation taken up (a rebuild after an edit, new settings) starts afresh
        let deformables_ready = take_seen::<DeformableReady>(&mut self.app);
        let blends_ready = take_seen::<PoseBlendReady>(&mut self.app);
        let ready = deformables_ready.iter().map(|r| r.entity);
        for entity in ready.chain(blends_ready.iter().map(|r| r.entity)) {
            self.changed(entity);
        }
        let deformable_failures = take_seen::<DeformableFailed>(&mut self.app)
            .into_iter()
            .map(|f| (f.entity, format!("{:?}: {}", f.stage, f.error)));
        let blend_failures = take_seen::<PoseBlendFailed>(&mut self.app)
            .into_iter()
            .map(|f| (f.entity, format!("{:?}: {}", f.stage, f.error)));
        let failures: Vec<(Entity, String)> = deformable_failures.chain(blend_failures).collect();
        for (entity, what) in failures {
            let epoch = self.epoch.get(&entity).copied().unwrap_or_default();
            let frames = self
                .reported
                .entry((entity, epoch, what.clone()))
                .or_default();
            frames.push(frame);
            // a failure may come twice, from an attempt that was in flight and the one after it
            // (the async pool decides which frames they end in); a third time is a loop
            assert!(
                frames.len() <= 2,
                "frame {frame}: {entity} reported \"{what}\" in frames {frames:?} with nothing \
                 changed (a deformable: {}; the test's changes to it, frame and line: {:?})",
                self.deformables.contains(&entity),
                self.history.get(&entity)
            );
        }
        let entries = diagnostic(self.app.world(), &DeformDiagnostics::CACHE_ENTRIES);
        // per deformable: its operators, its solver, a solver and operators in flight
        let most = 4 * self.deformables.len().max(1);
        assert!(
            entries <= most,
            "frame {frame}: {entries} cache entries for {} deformables",
            self.deformables.len()
        );
    }

    /// Despawns everything and waits for the plugin to let go of it all.
    fn finish(mut self) {
        for entity in std::mem::take(&mut self.deformables)
            .into_iter()
            .chain(std::mem::take(&mut self.blends))
        {
            self.app.world_mut().despawn(entity);
        }
        for joints in self.joints.values() {
            for &joint in joints {
                if let Ok(entity) = self.app.world_mut().get_entity_mut(joint) {
                    entity.despawn();
                }
            }
        }
        // the solvers and copies are dropped off the frame, on the async pool
        let sources = self.sources.len();
        until(
            &mut self.app,
            "the plugin to let go of everything",
            |world| world.resource::<Assets<Mesh>>().len() == sources,
        );
        until(&mut self.app, "the cache to empty", |world| {
            diagnostic(world, &DeformDiagnostics::CACHE_ENTRIES) == 0
        });
    }
}

#[test]
fn a_game_s_churn() {
    // DEFORM_SEEDS=N runs N seeds instead of three
    let seeds = std::env::var("DEFORM_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3u64);
    for seed in 0..seeds {
        let mut churn = Churn::new(0xc0ffee + seed);
        for frame in 0..400 {
            churn.frame(frame);
        }
        churn.finish();
    }
}

#[test]
#[ignore = "soak: 10,000 frames; run with --ignored"]
fn soak_churn() {
    const FRAMES: usize = 10_000;
    const WARM_UP: usize = 2_000;
    let mut churn = Churn::new(0x5eed_c4a2);
    let mut warm_memory = 0;
    for frame in 0..FRAMES {
        churn.frame(frame);
        if frame == WARM_UP {
            warm_memory = resident_bytes();
        }
    }
    let end_memory = resident_bytes();
    println!(
        "soak: churn of {FRAMES} frames; resident memory {:.1} MiB after warm-up, {:.1} MiB at \
         the end",
        warm_memory as f64 / 1048576.0,
        end_memory as f64 / 1048576.0,
    );
    assert!(
        end_memory <= warm_memory + 32 * 1048576,
        "memory grew from {warm_memory} to {end_memory} bytes"
    );
    churn.finish();
}
