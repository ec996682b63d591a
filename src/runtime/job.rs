//! [`Job`]: work for the async compute pool, asked for in one frame and started at its end, and
//! [`drop_off_frame`] for large values let go of off the frame.

use bevy::tasks::futures::check_ready;
use bevy::tasks::{AsyncComputeTaskPool, Task};

/// Drops `value` on the async compute pool, off the frame: a solver's factor and workspace, a
/// mesh's operators or a pose blend's systems are tens of megabytes on a large mesh, whose
/// release would otherwise take a millisecond or more of the frame that lets them go.
pub(crate) fn drop_off_frame<T: Send + 'static>(value: T) {
    AsyncComputeTaskPool::get()
        .spawn(async move { drop(value) })
        .detach();
}

/// Work for the async pool (a build of the operators, a refactorization for a new handle
/// layout, a pose blend's precomputation or its reduced model): asked for during
/// [`DeformSystems::Prepare`](crate::deform::DeformSystems::Prepare) (or its pose-blend
/// counterpart) and started once the frame's solve and blends are over, at the end of
/// [`DeformSystems::Writeback`](crate::deform::DeformSystems::Writeback);
/// started at once, it would run beside them from its first, heaviest moments (its ordering,
/// its first allocations).
pub(crate) enum Job<T, E> {
    /// Asked for this frame (`None` only while it is being started).
    Queued(Option<QueuedWork<T, E>>),
    Running(Task<Result<T, E>>),
}

/// The work of a [`Job`] not started yet.
pub(crate) type QueuedWork<T, E> = Box<dyn FnOnce() -> Result<T, E> + Send + Sync>;

impl<T: Send + 'static, E: Send + 'static> Job<T, E> {
    /// A job to start at the end of this frame.
    pub(crate) fn queue(work: impl FnOnce() -> Result<T, E> + Send + Sync + 'static) -> Self {
        Job::Queued(Some(Box::new(work)))
    }

    pub(crate) fn is_queued(&self) -> bool {
        matches!(self, Job::Queued(_))
    }

    /// Spawns a queued job on the async compute pool; a running one is left as it is.
    pub(crate) fn start(&mut self) {
        if let Job::Queued(work) = self
            && let Some(work) = work.take()
        {
            *self = Job::Running(AsyncComputeTaskPool::get().spawn(async move { work() }));
        }
    }

    /// The result, once the job has run.
    pub(crate) fn poll(&mut self) -> Option<Result<T, E>> {
        match self {
            Job::Running(task) => check_ready(task),
            Job::Queued(_) => None,
        }
    }
}
