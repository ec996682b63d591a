//! [`SolverSlot`]: what a ready deformable's solver is doing, as one value that owns its data.

use super::state::{ActiveSolver, PendingSolver};
use crate::runtime::job::drop_off_frame;

/// What a ready deformable's solver is doing: none yet (no handle holds a vertex), the first one
/// being made, one in use, or one in use while the next is made (a changed handle layout, or the
/// layout in use factorized for itself, [`PendingSolver::refactorization`]).
///
/// `fresh` is whether the solver in use was taken up this frame: its first solve reads a factor
/// and buffers the frame's caches have not seen, so it is held to a steady frame's time, as the
/// frames during a build are.
#[derive(Default)]
pub(super) enum SolverSlot {
    #[default]
    Empty,
    Building(PendingSolver),
    InUse {
        solver: ActiveSolver,
        fresh: bool,
    },
    Replacing {
        solver: ActiveSolver,
        fresh: bool,
        next: PendingSolver,
    },
}

impl SolverSlot {
    /// The solver in use.
    pub(super) fn active(&self) -> Option<&ActiveSolver> {
        match self {
            Self::InUse { solver, .. } | Self::Replacing { solver, .. } => Some(solver),
            Self::Empty | Self::Building(_) => None,
        }
    }

    pub(super) fn active_mut(&mut self) -> Option<&mut ActiveSolver> {
        match self {
            Self::InUse { solver, .. } | Self::Replacing { solver, .. } => Some(solver),
            Self::Empty | Self::Building(_) => None,
        }
    }

    /// The solver being made.
    pub(super) fn pending(&self) -> Option<&PendingSolver> {
        match self {
            Self::Building(next) | Self::Replacing { next, .. } => Some(next),
            Self::Empty | Self::InUse { .. } => None,
        }
    }

    pub(super) fn pending_mut(&mut self) -> Option<&mut PendingSolver> {
        match self {
            Self::Building(next) | Self::Replacing { next, .. } => Some(next),
            Self::Empty | Self::InUse { .. } => None,
        }
    }

    /// Takes the solver being made out (to take it up, or to drop it).
    pub(super) fn take_pending(&mut self) -> Option<PendingSolver> {
        match std::mem::take(self) {
            Self::Building(next) => Some(next),
            Self::Replacing {
                solver,
                fresh,
                next,
            } => {
                *self = Self::InUse { solver, fresh };
                Some(next)
            }
            other => {
                *self = other;
                None
            }
        }
    }

    /// `next` is the solver being made, in place of any other.
    pub(super) fn set_pending(&mut self, next: PendingSolver) {
        *self = match std::mem::take(self) {
            Self::Empty | Self::Building(_) => Self::Building(next),
            Self::InUse { solver, fresh } | Self::Replacing { solver, fresh, .. } => {
                Self::Replacing {
                    solver,
                    fresh,
                    next,
                }
            }
        };
    }

    /// Takes the solver in use out (to retire it); the one being made, if any, stays.
    pub(super) fn take_active(&mut self) -> Option<ActiveSolver> {
        match std::mem::take(self) {
            Self::InUse { solver, .. } => Some(solver),
            Self::Replacing { solver, next, .. } => {
                *self = Self::Building(next);
                Some(solver)
            }
            other => {
                *self = other;
                None
            }
        }
    }

    /// `solver` is the one in use from this frame on (fresh); one still in use is dropped off
    /// the frame (take it out first to warm-start from it or retire it).
    pub(super) fn put_active(&mut self, solver: ActiveSolver) {
        if let Some(old) = self.take_active() {
            drop_off_frame(old);
        }
        *self = match std::mem::take(self) {
            Self::Building(next) => Self::Replacing {
                solver,
                fresh: true,
                next,
            },
            _ => Self::InUse {
                solver,
                fresh: true,
            },
        };
    }

    /// Whether the solver in use was taken up this frame.
    pub(super) fn is_fresh(&self) -> bool {
        matches!(
            self,
            Self::InUse { fresh: true, .. } | Self::Replacing { fresh: true, .. }
        )
    }

    /// The solver in use changed its factor this frame: its next solve is a fresh one.
    pub(super) fn mark_fresh(&mut self) {
        if let Self::InUse { fresh, .. } | Self::Replacing { fresh, .. } = self {
            *fresh = true;
        }
    }

    /// Whether the solver in use was taken up this frame, and from now on not.
    pub(super) fn take_fresh(&mut self) -> bool {
        match self {
            Self::InUse { fresh, .. } | Self::Replacing { fresh, .. } => std::mem::take(fresh),
            Self::Empty | Self::Building(_) => false,
        }
    }
}
