//! Per-frame handle targets: one position per handle vertex, in handle order, set from positions
//! or from a transform of the handle's rest positions.

use glam::{Affine3A, Quat, Vec3};

use super::ArapError;

/// Per-frame handle targets: one position per handle vertex, in handle order.
#[derive(Debug, Clone, PartialEq)]
pub struct HandleTargets {
    pub(super) solver_id: u64,
    pub(super) offsets: Vec<usize>,
    pub(super) rest: Vec<Vec3>,
    pub(super) targets: Vec<Vec3>,
    /// Per handle, the transform its targets are of the operators' rest positions, when they
    /// are one (set by a transform, with no base of its own): a solver may read the handle's
    /// contribution from it instead of from every vertex.
    transforms: Vec<Option<Affine3A>>,
    /// Per handle, whether [`set_base`](Self::set_base) gave it a base other than the rest.
    based: Vec<bool>,
}

impl HandleTargets {
    /// Targets at `rest` for the solver `solver_id`, handle `k` at `rest[offsets[k]..offsets[k + 1]]`.
    /// Targets at `handles`' vertices in `rest` (the operators' rest shape), for the solver
    /// `solver_id`.
    pub(super) fn at_rest(
        solver_id: u64,
        handles: &[super::Handle],
        offsets: Vec<usize>,
        rest: &[glam::DVec3],
    ) -> Self {
        let rest = handles
            .iter()
            .flat_map(|h| h.vertices.iter().map(|&v| rest[v as usize].as_vec3()))
            .collect();
        Self::new(solver_id, offsets, rest)
    }

    /// Targets at `rest`, the operators' rest positions of the handles' vertices.
    pub(super) fn new(solver_id: u64, offsets: Vec<usize>, rest: Vec<Vec3>) -> Self {
        let handles = offsets.len().saturating_sub(1);
        Self {
            solver_id,
            offsets,
            targets: rest.clone(),
            rest,
            transforms: vec![Some(Affine3A::IDENTITY); handles],
            based: vec![false; handles],
        }
    }

    /// The transform `handle`'s targets are of its vertices' rest positions in the operators,
    /// when they are one (`None`: set from positions, or moved from a base of its own).
    pub(crate) fn transform_of(&self, handle: usize) -> Option<&Affine3A> {
        self.transforms.get(handle)?.as_ref()
    }

    /// Number of handles.
    pub fn handle_count(&self) -> usize {
        self.offsets.len() - 1
    }

    fn range(&self, handle: usize) -> Result<std::ops::Range<usize>, ArapError> {
        if handle + 1 >= self.offsets.len() {
            return Err(ArapError::LengthMismatch {
                what: "handle index",
                expected: self.handle_count(),
                found: handle,
            });
        }
        Ok(self.offsets[handle]..self.offsets[handle + 1])
    }

    /// The targets of `handle`, one per vertex in the handle's order.
    pub fn get(&self, handle: usize) -> Result<&[Vec3], ArapError> {
        Ok(&self.targets[self.range(handle)?])
    }

    /// The positions of `handle`'s vertices that [`set_transform`](Self::set_transform) moves:
    /// their rest positions, or the base [`set_base`](Self::set_base) gave them.
    pub fn rest(&self, handle: usize) -> Result<&[Vec3], ArapError> {
        Ok(&self.rest[self.range(handle)?])
    }

    /// Sets `handle`'s targets, one per vertex (`targets`: #handle vertices).
    pub fn set_positions(&mut self, handle: usize, targets: &[Vec3]) -> Result<(), ArapError> {
        let r = self.range(handle)?;
        if targets.len() != r.len() {
            return Err(ArapError::LengthMismatch {
                what: "handle targets",
                expected: r.len(),
                found: targets.len(),
            });
        }
        self.targets[r].copy_from_slice(targets);
        self.transforms[handle] = None;
        Ok(())
    }

    /// Makes `base` the positions of `handle`'s vertices that [`set_transform`](Self::set_transform)
    /// moves from now on, and its targets (`base`: #handle vertices): a handle taken up on a shape
    /// already deformed holds its region where the shape shows it, not at rest.
    pub fn set_base(&mut self, handle: usize, base: &[Vec3]) -> Result<(), ArapError> {
        self.set_positions(handle, base)?;
        let r = self.range(handle)?;
        self.rest[r].copy_from_slice(base);
        self.based[handle] = true;
        Ok(())
    }

    /// Sets `handle`'s targets to `transform` applied to its vertices' rest positions: a handle
    /// can rotate and scale its region, not only translate it.
    pub fn set_transform(&mut self, handle: usize, transform: &Affine3A) -> Result<(), ArapError> {
        let r = self.range(handle)?;
        for (t, p) in self.targets[r.clone()].iter_mut().zip(&self.rest[r]) {
            *t = transform.transform_point3(*p);
        }
        self.transforms[handle] = (!self.based[handle]).then_some(*transform);
        Ok(())
    }

    /// Moves `handle` rigidly: `rotation` about `pivot`, then `translation`.
    pub fn set_rigid(
        &mut self,
        handle: usize,
        rotation: Quat,
        pivot: Vec3,
        translation: Vec3,
    ) -> Result<(), ArapError> {
        let t = Affine3A::from_translation(pivot + translation)
            * Affine3A::from_quat(rotation)
            * Affine3A::from_translation(-pivot);
        self.set_transform(handle, &t)
    }

    /// Applies `transform` to every handle's rest positions.
    pub fn set_all_transforms(&mut self, transform: &Affine3A) {
        for (t, p) in self.targets.iter_mut().zip(&self.rest) {
            *t = transform.transform_point3(*p);
        }
        for (t, based) in self.transforms.iter_mut().zip(&self.based) {
            *t = (!based).then_some(*transform);
        }
    }

    /// All targets, concatenated in handle order.
    pub fn as_slice(&self) -> &[Vec3] {
        &self.targets
    }
}
