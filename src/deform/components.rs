//! The components a user puts on entities.

use bevy::ecs::lifecycle::HookContext;
use bevy::ecs::world::DeferredWorld;
use bevy::prelude::*;

use super::{DeformCache, DeformableState};

/// The deformation energy, as in [`deform_core::arap::ArapEnergy`].
#[derive(Debug, Clone, Copy, PartialEq, Reflect, Default)]
pub enum DeformEnergy {
    /// Sorkine & Alexa 2007.
    #[default]
    Spokes,
    /// Chao et al. 2010.
    SpokesAndRims,
    /// Levi & Gotsman 2014, with its rotation-smoothness weight.
    SmoothRotations {
        /// Weight of the rotation smoothness term.
        alpha: f32,
    },
}

/// How a [`Deformable`] follows its handles.
#[derive(Debug, Clone, Copy, PartialEq, Reflect)]
pub enum DeformMethod {
    /// As-Rigid-As-Possible local/global iterations every frame, warm-started (Sorkine & Alexa
    /// 2007), with its settings.
    Arap(ArapSettings),
    /// Poisson (gradient-domain) deformation (Yu et al. 2004): each handle's transform relative
    /// to its rest placement (rotation, scale and translation) is propagated over the surface
    /// with weights from the geodesic distance to every handle, applied to the triangles'
    /// gradients, and the positions are reconstructed by one back-substitution. Not iterative:
    /// one solve per frame in which a handle moved, the same answer every time. Handles are held
    /// exactly ([`HandleConstraint::Soft`] is held as hard), and a component with no handle
    /// stays at rest.
    Poisson,
    /// Real-time ARAP in a linear subspace (Jacobson et al. 2012, "Fast Automatic Skinning
    /// Transformations"; Wang et al. 2015): the shape is a blend of `functions` affine
    /// transforms with fixed per-vertex weights (biharmonic weights anchored on the handles'
    /// regions, at most four a vertex), the local step fits one rotation per cluster of
    /// vertices with alike weights, and the global step is a small dense solve, so a frame's
    /// solve costs the same whatever the vertex count. The result is played by Bevy's GPU
    /// skinning: the entity is given a skin of its own (`SkinnedMesh`, one joint entity per
    /// transform, its bounds following the joints), its mesh copy gets the weights once per
    /// handle layout, and a frame writes `functions` joint transforms and no vertex. A handle
    /// layout's subspace is built on the async pool; the mesh stays as it is until the first is
    /// ready. Not for a mesh that already has a skin (refused with
    /// [`DeformableError::SubspaceSkinned`](super::DeformableError::SubspaceSkinned)).
    Subspace(SubspaceSettings),
}

impl Default for DeformMethod {
    fn default() -> Self {
        DeformMethod::Arap(ArapSettings::default())
    }
}

/// The settings of [`DeformMethod::Arap`]: the energy and how much of the solve runs each frame.
///
/// Maps to the core's [`ArapOptions`](deform_core::arap::ArapOptions) (the energy, per mesh) and
/// [`ArapParams`](deform_core::arap::ArapParams) (the rest, per frame).
#[derive(Debug, Clone, Copy, PartialEq, Reflect)]
pub struct ArapSettings {
    /// The energy; changing it rebuilds the operators.
    pub energy: DeformEnergy,
    /// Local/global iterations per frame (warm-started from the previous frame), at most
    /// [`ArapParams::MAX_ITERATIONS`](deform_core::arap::ArapParams::MAX_ITERATIONS).
    pub iterations_per_frame: u32,
    /// Stop a frame's iterations early when one lowers the energy by less than this fraction
    /// (default 1e-6). It also decides when a shape is final: once an iteration lowers it by
    /// less, no solve runs until a handle moves. ARAP can converge slowly after a large jump of
    /// a handle (a tail turned 50° in a few frames), so a loose tolerance (1e-4) can leave such a
    /// shape short of its minimum, visibly bunched; 0 never stops.
    pub tolerance: f32,
    /// A frame's iterations stay within this many milliseconds: no iteration starts that the
    /// last one's time says would end past it (the first always runs); `None`, or a value that
    /// is not a finite non-negative number of milliseconds, for no limit. The next frame
    /// continues from where this one stopped.
    pub time_budget_ms: Option<f32>,
    /// Accelerate the iterations (L-BFGS with the factorized Laplacian).
    pub accelerate: bool,
    /// On a mesh with skin weights (a skinned character): every vertex no handle holds is held
    /// softly to its rest place in bind space, where its skin puts it, so that a pull moves what
    /// is near it and the parts away from the handles follow the skeleton instead of swinging
    /// as free limbs do under ARAP. This is how far a pull reaches before the hold takes over,
    /// as a fraction of the mesh's bounding-box diagonal (default 0.1: a head pulled on a
    /// character moves its neck, not its hands); the hold's weight on a vertex, relative to its
    /// stiffness, is `(mean edge length / (reach · diagonal))²`, the same reach on a coarse
    /// mesh and a fine one. 0, or a value that is not a finite positive number, turns it off;
    /// it does nothing on a mesh without skin weights. Changing it takes a new factorization.
    pub skin_hold_reach: f32,
}

/// The settings of [`DeformMethod::Subspace`]. Changing any of them builds the subspace again.
#[derive(Debug, Clone, Copy, PartialEq, Reflect)]
pub struct SubspaceSettings {
    /// Weight functions (transforms, joints of the skin the GPU plays): 1 to
    /// [`MAX_FUNCTIONS`](deform_core::arap::subspace::MAX_FUNCTIONS), at least one per handle.
    /// More follow a handle's pull more closely and cost `O(functions²)` a frame.
    pub functions: u32,
    /// Rotation clusters of the local step: 1 to
    /// [`MAX_CLUSTERS`](deform_core::arap::subspace::MAX_CLUSTERS), at most the vertex count.
    pub clusters: u32,
    /// Local/global iterations per frame, warm-started from the previous frame.
    pub iterations_per_frame: u32,
    /// A frame's iterations stop when one lowers the energy by less than this fraction of it.
    pub tolerance: f32,
    /// The clustering's seed: the same seed gives the same clusters.
    pub seed: u64,
}

impl Default for SubspaceSettings {
    fn default() -> Self {
        Self {
            functions: 24,
            clusters: 64,
            iterations_per_frame: 4,
            tolerance: 1e-6,
            seed: 0x5eed,
        }
    }
}

impl Default for ArapSettings {
    fn default() -> Self {
        Self {
            energy: DeformEnergy::Spokes,
            iterations_per_frame: 4,
            tolerance: 1e-6,
            time_budget_ms: None,
            accelerate: false,
            skin_hold_reach: 0.1,
        }
    }
}

/// Makes the entity's [`Mesh3d`] deformable by [`DeformHandle`]s: As-Rigid-As-Possible
/// iterations (or a Poisson solve, see [`DeformMethod`]) run every frame and write positions,
/// normals and tangents into the entity's own copy of the mesh (other entities sharing the asset
/// are untouched).
///
/// The mesh must keep its data in the main world (`RenderAssetUsages::MAIN_WORLD`, the default
/// for meshes built in code and for glTF loaded with default settings).
///
/// The plugin manages [`DeformableState`] and [`DeformableStats`] beside it (required components),
/// and removes them with it. An entity is deformed by handles or blended between poses, not
/// both: a `Deformable` added to an entity with a
/// [`PoseBlend`](crate::pose_blend::PoseBlend) is refused (removed again, with a
/// [`DeformableFailed`](super::DeformableFailed) event).
///
/// Once ready, the entity's `Mesh3d` holds its private copy of the mesh. Editing the mesh asset
/// it started from in place, or putting another mesh in `Mesh3d`, rebuilds it from that mesh:
/// the entity keeps showing and deforming the current shape until the new precomputation is
/// ready.
#[derive(Component, Debug, Clone, PartialEq, Reflect)]
#[reflect(Component, Default)]
#[require(DeformableState, DeformableStats)]
#[component(on_remove = remove_managed_state)]
pub struct Deformable {
    /// The method and its settings; changing the method or the ARAP energy rebuilds the
    /// operators.
    pub method: DeformMethod,
    /// Vertices closer than this fraction of the bounding-box diagonal are welded (seams);
    /// changing it rebuilds the operators.
    pub weld_tolerance: f32,
}

impl Default for Deformable {
    fn default() -> Self {
        Self {
            method: DeformMethod::default(),
            weld_tolerance: 1e-6,
        }
    }
}

impl Deformable {
    /// ARAP with these settings.
    pub fn arap(settings: ArapSettings) -> Self {
        Self {
            method: DeformMethod::Arap(settings),
            ..default()
        }
    }

    /// The Poisson method.
    pub fn poisson() -> Self {
        Self {
            method: DeformMethod::Poisson,
            ..default()
        }
    }

    /// Real-time ARAP in a subspace with these settings, played by a GPU skin.
    pub fn subspace(settings: SubspaceSettings) -> Self {
        Self {
            method: DeformMethod::Subspace(settings),
            ..default()
        }
    }

    /// The ARAP settings, `None` for another method.
    pub fn arap_settings(&self) -> Option<&ArapSettings> {
        match &self.method {
            DeformMethod::Arap(s) => Some(s),
            DeformMethod::Poisson | DeformMethod::Subspace(_) => None,
        }
    }
}

fn remove_managed_state(mut world: DeferredWorld, context: HookContext) {
    if let Some(mut cache) = world.get_resource_mut::<DeformCache>() {
        cache.release(context.entity);
    }
    super::skin::remove_own_skin(&mut world, context.entity);
    world
        .commands()
        .entity(context.entity)
        .try_remove::<(DeformableState, DeformableStats)>();
}

/// Which vertices a [`DeformHandle`] holds, as indices into the mesh's own vertex list.
#[derive(Debug, Clone, PartialEq, Reflect)]
pub enum HandleRegion {
    /// These vertices.
    Vertices(Vec<u32>),
    /// Every vertex within `radius` of `center` (mesh-local coordinates, rest pose).
    Sphere {
        /// Centre, in the mesh's local space.
        center: Vec3,
        /// Radius.
        radius: f32,
    },
    /// A named vertex group: the vertices whose value of the mesh's vertex attribute `name` (a
    /// scalar `Float32`, `Uint32` or `Sint32` attribute, such as a glTF custom attribute
    /// `_HANDLE` loaded through `GltfPlugin::add_custom_vertex_attribute`) is at least
    /// `threshold`. A mesh without the attribute gives the handle no vertex (a warning is logged).
    Attribute {
        /// The attribute's name (`MeshVertexAttribute::name`).
        name: String,
        /// The smallest value that selects a vertex.
        threshold: f32,
    },
    /// The vertices a joint of the deformable's skin moves: those whose skin weights for
    /// `joint` (an entity of its `SkinnedMesh::joints`, found by name with
    /// [`skinning::find_joint`](crate::skinning::find_joint)) add up to at least `min_weight`,
    /// in (0, 1] (0.5: the vertices weighted mostly to it). A joint that is not one of the skin's,
    /// a mesh without skin weights, a `min_weight` outside (0, 1] or a joint that moves no
    /// vertex that much are a [`RegionError`](super::RegionError): the handle holds nothing.
    Joint {
        /// The joint.
        joint: Entity,
        /// The least total weight for `joint` that selects a vertex.
        min_weight: f32,
    },
}

/// How a [`DeformHandle`] holds its vertices, as the core's
/// [`Constraint`](deform_core::arap::Constraint).
#[derive(Debug, Clone, Copy, PartialEq, Reflect, Default)]
pub enum HandleConstraint {
    /// Exactly at the handle's targets.
    #[default]
    Hard,
    /// Pulled towards them with this weight (1 is about as strong as the vertices' neighbours).
    Soft {
        /// The weight, positive and finite.
        weight: f32,
    },
}

/// A handle: an entity whose [`Transform`] drags a region of a [`Deformable`]'s vertices.
///
/// Spawn it related to the deformable with [`HandleOf`] (for example with
/// `commands.spawn((DeformHandle::vertices([..]), Transform::from_translation(c), HandleOf(mesh)))`).
/// The handle's transform relative to the deformable, when the handle is first seen, is its rest
/// placement; afterwards the change from that placement is applied to the region's positions as
/// they were when the handle was taken into the solve (its rest shape for a handle there from the
/// start, the shape as shown for one added later): moving the handle translates them, rotating it
/// rotates them about the handle, and a grab that does not move changes nothing. A vertex that
/// two handles' regions hold is held by the newer one (first seen later); a handle whose whole
/// region newer handles hold holds nothing and is reported
/// ([`RegionError::Claimed`](super::RegionError::Claimed)).
#[derive(Component, Debug, Clone, PartialEq, Reflect)]
#[reflect(Component)]
#[require(Transform)]
pub struct DeformHandle {
    /// The vertices it holds.
    pub region: HandleRegion,
    /// Hard or soft.
    pub constraint: HandleConstraint,
}

impl DeformHandle {
    /// A hard handle on these vertex indices.
    pub fn vertices(indices: impl IntoIterator<Item = u32>) -> Self {
        Self {
            region: HandleRegion::Vertices(indices.into_iter().collect()),
            constraint: HandleConstraint::Hard,
        }
    }

    /// A hard handle on the vertices within `radius` of `center` (mesh-local).
    pub fn sphere(center: Vec3, radius: f32) -> Self {
        Self {
            region: HandleRegion::Sphere { center, radius },
            constraint: HandleConstraint::Hard,
        }
    }

    /// A hard handle on the vertex group stored in the mesh attribute `name` (vertices whose value
    /// is at least 0.5).
    pub fn attribute(name: impl Into<String>) -> Self {
        Self {
            region: HandleRegion::Attribute {
                name: name.into(),
                threshold: 0.5,
            },
            constraint: HandleConstraint::Hard,
        }
    }

    /// A hard handle on the vertices weighted mostly to `joint` (an entity of the deformable's
    /// `SkinnedMesh::joints`; [`HandleRegion::Joint`] with `min_weight` 0.5). Spawn it under the
    /// joint (`ChildOf(joint)`) so that it follows the animation.
    pub fn joint(joint: Entity) -> Self {
        Self {
            region: HandleRegion::Joint {
                joint,
                min_weight: 0.5,
            },
            constraint: HandleConstraint::Hard,
        }
    }

    /// The same region held softly with `weight`.
    pub fn soft(mut self, weight: f32) -> Self {
        self.constraint = HandleConstraint::Soft { weight };
        self
    }
}

/// Relates a [`DeformHandle`] entity to the [`Deformable`] it drags.
#[derive(Component, Debug, Clone, Copy, PartialEq, Eq, Reflect)]
#[reflect(Component)]
#[relationship(relationship_target = DeformHandles)]
pub struct HandleOf(pub Entity);

/// The handles of a [`Deformable`], maintained by Bevy from their [`HandleOf`] components.
///
/// Handles despawn with their deformable (`linked_spawn`): a handle means nothing without the
/// mesh it drags. To keep a handle entity, remove its [`HandleOf`] first.
#[derive(Component, Debug, Default, Reflect)]
#[reflect(Component)]
#[relationship_target(relationship = HandleOf, linked_spawn)]
pub struct DeformHandles(Vec<Entity>);

impl DeformHandles {
    /// The handle entities.
    pub fn entities(&self) -> &[Entity] {
        &self.0
    }
}

/// What the last frame's solve did, for display and profiling. Managed by the plugin (required
/// by [`Deformable`]).
#[derive(Component, Debug, Clone, Copy, PartialEq, Default, Reflect)]
#[reflect(Component)]
pub struct DeformableStats {
    /// ARAP energy after the frame's iterations (0 for [`DeformMethod::Poisson`]).
    pub energy: f64,
    /// Iterations run this frame (1 for a Poisson solve, 0 when nothing moved).
    pub iterations: u32,
    /// Milliseconds spent in the solve this frame.
    pub solve_ms: f32,
    /// Solver vertices (after welding).
    pub solver_vertices: u32,
    /// Frames this deformable has waited for an iteration under the plugin's frame budget
    /// ([`DeformSettings::frame_budget_ms`](crate::deform::DeformSettings::frame_budget_ms)).
    pub waiting_frames: u32,
}
