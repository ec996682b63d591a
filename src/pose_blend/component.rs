//! [`PoseBlend`], the component, and its [`BlendMethod`].

use bevy::ecs::lifecycle::HookContext;
use bevy::ecs::world::DeferredWorld;
use bevy::prelude::*;
use deform_core::interpolation::InterpolationMethod;

use super::{PoseBlendState, PoseSource, ReducedModel};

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
    /// [`PoseBlendFailed`](super::PoseBlendFailed)) and the blend stays [`BlendMethod::Dihedral`]'s, as it is until the
    /// model is built. Weights whose blend the model's run-time guard refuses (far outside the
    /// box it was built for) are blended by the dihedral method instead, with one warning.
    /// [`PoseBlendState::bake`] bakes the dihedral method's converged blends.
    Reduced,
}

impl BlendMethod {
    pub(super) fn core(self) -> InterpolationMethod {
        match self {
            BlendMethod::Linear => InterpolationMethod::Linear,
            BlendMethod::Poisson => InterpolationMethod::Poisson,
            BlendMethod::Dihedral | BlendMethod::Reduced => InterpolationMethod::Dihedral {
                orthonormalize: true,
            },
        }
    }
}

/// Blends the entity's mesh between poses with `weights`, used as Bevy's `MorphWeights` are:
/// what they leave (`1 − Σ w`) goes to the reference pose, and values outside [0, 1]
/// extrapolate. The blend is recomputed when the weights, the method or the poses change, and
/// written into the entity's own copy of the mesh, with the mesh's own normals turned as the
/// surface turns (as authored where the blend leaves the surface as it was); the precomputation runs
/// on the async compute pool. Do not put it on a [`Deformable`](crate::deform::Deformable)
/// too: one added beside a `Deformable` is refused (removed again, with a
/// [`PoseBlendFailed`](super::PoseBlendFailed) event). The plugin manages [`PoseBlendState`] beside it (a required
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
#[component(on_remove = remove_managed_state)]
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
    /// For [`BlendMethod::Reduced`]: a saved model of these poses (a `.reduced` file, or one
    /// made with [`ReducedModel::new`]), taken up instead of building one. It is checked against
    /// the poses first: one made for other poses, truncated or not finite is refused (a
    /// [`PoseBlendFailed`](super::PoseBlendFailed) with [`PoseBlendError::SavedModel`]) and the
    /// model is built. While it loads, the dihedral blend stands in.
    ///
    /// [`PoseBlendError::SavedModel`]: super::PoseBlendError::SavedModel
    pub reduced_model: Option<Handle<ReducedModel>>,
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
            reduced_model: None,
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

    /// The same blended with [`BlendMethod::Reduced`] from a saved model
    /// ([`PoseBlend::reduced_model`]).
    pub fn with_reduced_model(mut self, model: Handle<ReducedModel>) -> Self {
        self.method = BlendMethod::Reduced;
        self.reduced_model = Some(model);
        self
    }

    /// The same with a per-frame time budget for the dihedral frame solve
    /// ([`PoseBlend::time_budget_ms`]).
    pub fn with_time_budget_ms(mut self, ms: f32) -> Self {
        self.time_budget_ms = Some(ms);
        self
    }
}

fn remove_managed_state(mut world: DeferredWorld, context: HookContext) {
    world
        .commands()
        .entity(context.entity)
        .try_remove::<PoseBlendState>();
}
