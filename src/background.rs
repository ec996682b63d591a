//! Precomputations (operators, factorizations, reduced models) on threads of their own, below
//! the frame's threads: 10 nice levels below the thread that started them (at most 19) on Linux
//! and Android.
//!
//! They run while the current shape goes on being deformed, and on a machine with few cores
//! they used to take a core from the frame's own threads: a frame whose solve splits over both
//! cores waited for the half that had to share. Below them, a precomputation takes every moment
//! a core is idle, and where it shares a busy core with a frame's thread the frame's gets about
//! nine tenths of it (the scheduler's weights for nice 0 and 10 are 1024 and 110). It is not put
//! lower still (nice 19, or `SCHED_IDLE`): in a loop that keeps every core busy, as a game
//! without vsync can, it would starve, and the new handle set would never be taken up. On other
//! systems the threads run at the normal priority.
//!
//! The threads are as many as Bevy's async compute pool has (at least one), started on the
//! first precomputation; a precomputation dropped before it starts is never run.

use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock, PoisonError};

use bevy::tasks::AsyncComputeTaskPool;

/// A precomputation running in the background, polled each frame.
pub(crate) struct Background<T> {
    shared: Arc<Shared<T>>,
}

/// What a precomputation and its owner share.
struct Shared<T> {
    /// The result (or the precomputation's panic), once there is one.
    result: Mutex<Option<std::thread::Result<T>>>,
    /// Set when the owner drops it: a precomputation not yet started is skipped.
    dropped: AtomicBool,
}

impl<T: Send + 'static> Background<T> {
    /// Starts `work` on a background thread (or, where no thread can be started, at once on
    /// this one).
    pub(crate) fn spawn(work: impl FnOnce() -> T + Send + 'static) -> Self {
        let shared = Arc::new(Shared {
            result: Mutex::new(None),
            dropped: AtomicBool::new(false),
        });
        let job = {
            let shared = shared.clone();
            move || {
                if !shared.dropped.load(Ordering::Relaxed) {
                    let result = catch_unwind(AssertUnwindSafe(work));
                    *shared.result.lock().unwrap_or_else(PoisonError::into_inner) = Some(result);
                }
            }
        };
        match threads() {
            Some(pool) => pool.spawn(job),
            None => job(),
        }
        Self { shared }
    }

    /// The result once there is one; a panic in the precomputation is resumed here, as joining
    /// a thread would.
    pub(crate) fn poll(&mut self) -> Option<T> {
        let result = self
            .shared
            .result
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take()?;
        Some(result.unwrap_or_else(|panic| resume_unwind(panic)))
    }
}

impl<T> Drop for Background<T> {
    fn drop(&mut self) {
        self.shared.dropped.store(true, Ordering::Relaxed);
    }
}

/// Whether the background threads run below the frame's threads, so that a precomputation
/// takes next to nothing from a solve (false until the first of them has started).
pub(crate) fn yields_to_frames() -> bool {
    LOWERED.load(Ordering::Relaxed)
}

static LOWERED: AtomicBool = AtomicBool::new(false);

/// The background threads, started on first use (`None` where they cannot be).
fn threads() -> Option<&'static rayon::ThreadPool> {
    static POOL: OnceLock<Option<rayon::ThreadPool>> = OnceLock::new();
    POOL.get_or_init(|| {
        let count = AsyncComputeTaskPool::try_get().map_or(1, |pool| pool.thread_num().max(1));
        rayon::ThreadPoolBuilder::new()
            .num_threads(count)
            .thread_name(|i| format!("deform background {i}"))
            .start_handler(|_| lower_priority())
            .build()
            .ok()
    })
    .as_ref()
}

/// How many nice levels the background threads sit below the thread that started them.
#[cfg(any(target_os = "linux", target_os = "android"))]
const BELOW: i32 = 10;

/// Puts the calling thread below the frame's threads; where the system refuses, or has no such
/// call, it stays as it is.
fn lower_priority() {
    #[cfg(any(target_os = "linux", target_os = "android"))]
    {
        // SAFETY: plain system calls; on Linux `who = 0` with `PRIO_PROCESS` is the calling
        // thread alone (the nice value is a per-thread attribute, inherited from the thread
        // that started this one)
        let own = unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        let lower = (own + BELOW).min(19);
        if lower > own && unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, lower) } == 0 {
            LOWERED.store(true, Ordering::Relaxed);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wait<T: Send + 'static>(mut work: Background<T>) -> T {
        loop {
            if let Some(value) = work.poll() {
                return value;
            }
            std::thread::yield_now();
        }
    }

    #[test]
    fn result_arrives() {
        let work = Background::spawn(|| (1..=10).sum::<i32>());
        assert_eq!(wait(work), 55);
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn runs_below_the_calling_thread() {
        // SAFETY: plain system calls on the calling thread
        let nice = || unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) };
        let own = nice();
        let background = wait(Background::spawn(nice));
        // the pool's threads were started by whichever test came first, at this same nice value
        assert_eq!(background, (own + BELOW).min(19));
        assert_eq!(yields_to_frames(), own < 19);
        // the calling thread keeps its own
        assert_eq!(nice(), own);
    }

    #[test]
    fn a_panic_reaches_the_poller() {
        let work = Background::spawn(|| -> u32 { panic!("precomputation failed") });
        let caught = catch_unwind(AssertUnwindSafe(|| wait(work)));
        assert!(caught.is_err());
    }

    #[test]
    fn dropped_before_start_is_skipped() {
        let ran = Arc::new(AtomicBool::new(false));
        // the pool's threads busy until released, so the next precomputation waits its turn
        let (release, gate) = std::sync::mpsc::channel::<()>();
        let gate = Arc::new(std::sync::Mutex::new(gate));
        let count = threads().map_or(1, |p| p.current_num_threads());
        let blockers: Vec<_> = (0..count)
            .map(|_| {
                let gate = gate.clone();
                Background::spawn(move || {
                    let _ = gate.lock().unwrap().recv();
                })
            })
            .collect();
        let flag = ran.clone();
        drop(Background::spawn(move || {
            flag.store(true, Ordering::Relaxed)
        }));
        for _ in 0..count {
            release.send(()).unwrap();
        }
        blockers.into_iter().for_each(wait);
        // one more through the same queue, behind the dropped one
        wait(Background::spawn(|| ()));
        assert!(!ran.load(Ordering::Relaxed));
    }
}
