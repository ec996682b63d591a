//! The components a user puts on entities.

use bevy::prelude::*;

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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Reflect, Default)]
pub enum DeformMethod {
    /// As-Rigid-As-Possible local/global iterations every frame, warm-started (Sorkine & Alexa
    /// 2007): [`Deformable::energy`], `iterations_per_frame`, `tolerance` and `accelerate` apply.
    #[default]
    Arap,
    /// Poisson (gradient-domain) deformation (Yu et al. 2004): each handle's transform relative
    /// to its rest placement (rotation, scale and translation) is propagated over the surface
    /// with weights from the geodesic distance to every handle, applied to the triangles'
    /// gradients, and the positions are reconstructed by one back-substitution. Not iterative:
    /// one solve per frame in which a handle moved, the same answer every time. Handles are held
    /// exactly (soft stiffness is ignored), and a component with no handle stays at rest.
    Poisson,
}

/// Makes the entity's [`Mesh3d`] deformable by [`DeformHandle`]s: As-Rigid-As-Possible
/// iterations (or a Poisson solve, see [`DeformMethod`]) run every frame and write positions,
/// normals and tangents into the entity's own copy of the mesh (other entities sharing the asset
/// are untouched).
///
/// The mesh must keep its data in the main world (`RenderAssetUsages::MAIN_WORLD`, the default
/// for meshes built in code and for glTF loaded with default settings).
#[derive(Component, Debug, Clone, PartialEq, Reflect)]
#[reflect(Component, Default)]
pub struct Deformable {
    /// The method; changing it rebuilds the operators.
    pub method: DeformMethod,
    /// The ARAP energy; changing it rebuilds the operators.
    pub energy: DeformEnergy,
    /// Local/global iterations per frame (warm-started from the previous frame).
    pub iterations_per_frame: u32,
    /// Stop a frame's iterations early when one lowers the energy by less than this fraction.
    pub tolerance: f32,
    /// Stop a frame's iterations once they have taken this many milliseconds (at least one
    /// iteration runs); `None` for no limit. The next frame continues from where this one
    /// stopped.
    pub time_budget_ms: Option<f32>,
    /// Accelerate the iterations (L-BFGS with the factorized Laplacian).
    pub accelerate: bool,
    /// Vertices closer than this fraction of the bounding-box diagonal are welded (seams).
    pub weld_tolerance: f32,
}

impl Default for Deformable {
    fn default() -> Self {
        Self {
            method: DeformMethod::Arap,
            energy: DeformEnergy::Spokes,
            iterations_per_frame: 4,
            tolerance: 1e-4,
            time_budget_ms: None,
            accelerate: false,
            weld_tolerance: 1e-6,
        }
    }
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
}

/// How a [`DeformHandle`] holds its vertices.
#[derive(Debug, Clone, Copy, PartialEq, Reflect, Default)]
pub enum HandleStiffness {
    /// Exactly at the handle's targets.
    #[default]
    Hard,
    /// Pulled towards them with this weight (1 is about as strong as the vertices' neighbours).
    Soft(f32),
}

/// A handle: an entity whose [`Transform`] drags a region of a [`Deformable`]'s vertices.
///
/// Spawn it related to the deformable with [`HandleOf`] (for example with
/// `commands.spawn((DeformHandle::vertices([..]), Transform::from_translation(c), HandleOf(mesh)))`).
/// The handle's transform relative to the deformable, when the handle is first seen, is its rest
/// placement; afterwards the change from that placement is applied to the region's rest
/// positions: moving the handle translates them, rotating it rotates them about the handle.
#[derive(Component, Debug, Clone, PartialEq, Reflect)]
#[reflect(Component)]
#[require(Transform)]
pub struct DeformHandle {
    /// The vertices it holds.
    pub region: HandleRegion,
    /// Hard or soft.
    pub stiffness: HandleStiffness,
}

impl DeformHandle {
    /// A hard handle on these vertex indices.
    pub fn vertices(indices: impl IntoIterator<Item = u32>) -> Self {
        Self {
            region: HandleRegion::Vertices(indices.into_iter().collect()),
            stiffness: HandleStiffness::Hard,
        }
    }

    /// A hard handle on the vertices within `radius` of `center` (mesh-local).
    pub fn sphere(center: Vec3, radius: f32) -> Self {
        Self {
            region: HandleRegion::Sphere { center, radius },
            stiffness: HandleStiffness::Hard,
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
            stiffness: HandleStiffness::Hard,
        }
    }

    /// The same region held softly with `weight`.
    pub fn soft(mut self, weight: f32) -> Self {
        self.stiffness = HandleStiffness::Soft(weight);
        self
    }
}

/// Relates a [`DeformHandle`] entity to the [`Deformable`] it drags.
#[derive(Component, Debug, Clone, Copy, PartialEq, Eq, Reflect)]
#[reflect(Component)]
#[relationship(relationship_target = DeformHandles)]
pub struct HandleOf(pub Entity);

/// The handles of a [`Deformable`], maintained by Bevy from their [`HandleOf`] components.
#[derive(Component, Debug, Default, Reflect)]
#[reflect(Component)]
#[relationship_target(relationship = HandleOf)]
pub struct DeformHandles(Vec<Entity>);

impl DeformHandles {
    /// The handle entities.
    pub fn entities(&self) -> &[Entity] {
        &self.0
    }
}

/// What the last frame's solve did, for display and profiling. Inserted by the plugin.
#[derive(Component, Debug, Clone, Copy, PartialEq, Default, Reflect)]
#[reflect(Component)]
pub struct DeformStats {
    /// ARAP energy after the frame's iterations (0 for [`DeformMethod::Poisson`]).
    pub energy: f64,
    /// Iterations run this frame (1 for a Poisson solve, 0 when nothing moved).
    pub iterations: u32,
    /// Milliseconds spent in the solve this frame.
    pub solve_ms: f32,
    /// Solver vertices (after welding).
    pub solver_vertices: u32,
}
