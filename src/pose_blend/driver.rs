//! [`PoseDriver`]: pose-space deformation (Lewis et al. 2000), a [`PoseBlend`]'s weights set
//! from joint rotations, so a corrective shape plays as the joint bends.

use bevy::prelude::*;

use super::PoseBlend;

/// Put beside a [`PoseBlend`]: sets its weights from joint rotations every frame: each
/// [`PoseTarget`] names a pose (an index into the weights), a joint entity and the joint's
/// rotation in that pose, and gives the pose a radial-basis weight on the rotation distance:
///
/// ```text
/// w = exp(−(θ / width)²),   θ = the angle of the rotation between the joint's and the pose's
/// ```
///
/// so a weight is 1 at its pose's rotation and falls off smoothly (0.37 at `width`). The joint's
/// rotation is its local `Transform` rotation (what an animation drives). Poses no target names
/// keep the weights they have. With `BlendMethod::Poisson` or `Dihedral` the correctives combine
/// nonlinearly, so two twist correctives that overlap add their turns instead of collapsing.
/// Leave [`PoseBlend::follow_morph_weights`] off: the driver sets the weights.
///
/// ```no_run
/// # use bevy::prelude::*;
/// # use bevy_deform::prelude::*;
/// # fn f(mut commands: Commands, arm: Entity, elbow: Entity, correctives: Handle<PoseSet>) {
/// // pose 1 of the set is the corrective for the elbow bent a quarter turn about x
/// commands.entity(arm).insert((
///     PoseBlend::new(correctives, vec![0.0, 0.0]),
///     PoseDriver::new(0.6).with(1, elbow, Quat::from_rotation_x(std::f32::consts::FRAC_PI_2)),
/// ));
/// # }
/// ```
#[derive(Component, Debug, Clone, PartialEq, Reflect)]
#[reflect(Component)]
pub struct PoseDriver {
    /// The poses it drives.
    pub targets: Vec<PoseTarget>,
    /// The radial basis' width, in radians (positive).
    pub width: f32,
}

/// One pose of a [`PoseDriver`].
#[derive(Debug, Clone, Copy, PartialEq, Reflect)]
pub struct PoseTarget {
    /// The pose: an index into [`PoseBlend::weights`].
    pub pose: usize,
    /// The joint entity whose rotation drives it.
    pub joint: Entity,
    /// The joint's local rotation in that pose.
    pub rotation: Quat,
}

impl PoseDriver {
    /// A driver with no target yet and this width (radians).
    pub fn new(width: f32) -> Self {
        Self {
            targets: Vec::new(),
            width,
        }
    }

    /// The same with one more target: `pose` at `joint`'s local `rotation`.
    pub fn with(mut self, pose: usize, joint: Entity, rotation: Quat) -> Self {
        self.targets.push(PoseTarget {
            pose,
            joint,
            rotation,
        });
        self
    }

    /// The weight of a pose at `rotation` for a joint whose current rotation is `current`:
    /// `exp(−(θ / width)²)` with θ the angle between them (0 for a width that is not positive).
    pub fn weight(&self, current: Quat, rotation: Quat) -> f32 {
        if self.width.is_nan() || self.width <= 0.0 {
            return 0.0;
        }
        let angle = current.normalize().angle_between(rotation.normalize());
        let x = angle / self.width;
        (-x * x).exp()
    }
}

/// Writes every driven weight whose value changed (so an unchanged pose does not re-blend).
pub(crate) fn drive_poses(
    mut drivers: Query<(&PoseDriver, &mut PoseBlend)>,
    joints: Query<&Transform>,
) {
    for (driver, mut blend) in &mut drivers {
        for target in &driver.targets {
            let Ok(joint) = joints.get(target.joint) else {
                continue;
            };
            let w = driver.weight(joint.rotation, target.rotation);
            if blend.weights.get(target.pose).is_some_and(|old| *old != w) {
                blend.weights[target.pose] = w;
            }
        }
    }
}
