//! Per-instance buffers of a solve: positions, rotations, right-hand sides, the back-substitution
//! scratch, the accelerator's memory and the per-iteration records, allocated once and reused
//! every frame.

use glam::{DMat3, DVec3, Quat};

use super::anderson::AndersonState;
use super::lbfgs::LbfgsState;
use super::{Acceleration, ArapParams};
use crate::rotation::LANES;

/// Per-instance buffers for [`ArapSolver::solve`](super::ArapSolver::solve): positions, rotations, right-hand sides, the
/// solve's scratch, the acceleration history, and what the last solve reported per iteration.
pub struct ArapWorkspace {
    pub(super) solver_id: u64,
    /// The solver's operators' id: a fit carries over between workspaces with the same one.
    operators_id: u64,
    pub(super) x: Vec<DVec3>,
    pub(super) g: Vec<DVec3>,
    pub(super) cand: Vec<DVec3>,
    pub(super) f: Vec<DVec3>,
    pub(super) rot: Vec<DMat3>,
    pub(super) rot_prev: Vec<DMat3>,
    pub(super) rot_cand: Vec<DMat3>,
    pub(super) trial: Vec<DVec3>,
    pub(super) rot_trial: Vec<DMat3>,
    /// Per held region: target centroid, rest centroid, count, covariance then rotation.
    pub(super) regions: Vec<(DVec3, DVec3, f64, DMat3)>,
    /// The L-BFGS gradient's right-hand side, by vertex.
    pub(super) rhs: Vec<DVec3>,
    pub(super) scratch: SolveScratch,
    pub(super) accel: AccelState,
    pub(super) energies: Vec<f64>,
    pub(super) seconds: Vec<f64>,
    /// The energy of `x` with the rotations `rot` (without the soft handles' penalty) when they
    /// are the last solve's result, fitted to it: the next solve's start refits only what its
    /// moved vertices reach.
    pub(super) fitted: Option<f64>,
    /// Whether `x` is a solve's result (this solver's, or one it took over): a solve that starts
    /// from it keeps its soft vertices where they are rather than at their targets.
    pub(super) solved: bool,
    /// Those chunks of the local step (of `LANES` vertices), and a mark per chunk.
    pub(super) chunks: Vec<u32>,
    pub(super) chunk_marks: Vec<bool>,
}

impl std::fmt::Debug for ArapWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArapWorkspace")
            .field("vertices", &self.x.len())
            .field("acceleration", &self.accel.kind())
            .field("energies", &self.energies)
            .finish_non_exhaustive()
    }
}

/// `n` copies of `value`, written: a zeroed allocation's pages would first be touched, one fault
/// each, by the first solve, which for a workspace built off the frame is the frame's time.
fn written<T: Clone>(n: usize, value: T) -> Vec<T> {
    let mut v = Vec::with_capacity(n);
    v.resize(n, value);
    v
}

/// Iterations a workspace keeps records for: `max_iterations`, bounded as a solve bounds it.
fn recorded(params: &ArapParams) -> usize {
    params.max_iterations.min(ArapParams::MAX_ITERATIONS)
}

impl ArapWorkspace {
    /// Every buffer a solve of `n` vertices and `regions` held regions needs, for `params`, with
    /// the back-substitution's scratch of `rows`.
    pub(super) fn new(
        solver_id: u64,
        operators_id: u64,
        n: usize,
        regions: usize,
        rows: ScratchRows,
        params: &ArapParams,
    ) -> Self {
        Self {
            solver_id,
            operators_id,
            x: written(n, DVec3::ZERO),
            g: written(n, DVec3::ZERO),
            cand: written(n, DVec3::ZERO),
            f: written(n, DVec3::ZERO),
            rot: written(n, DMat3::IDENTITY),
            rot_prev: written(n, DMat3::IDENTITY),
            rot_cand: written(n, DMat3::IDENTITY),
            trial: written(n, DVec3::ZERO),
            rot_trial: written(n, DMat3::IDENTITY),
            regions: vec![(DVec3::ZERO, DVec3::ZERO, 0.0, DMat3::ZERO); regions],
            rhs: written(n, DVec3::ZERO),
            scratch: SolveScratch {
                three: written(rows.factor, [0.0; 3]),
                top: written(rows.top, [0.0; 3]),
                changed: written(rows.changed, [0.0; 3]),
                freed: written(rows.freed, [0.0; 3]),
            },
            accel: AccelState::new(params.acceleration, n),
            energies: Vec::with_capacity(recorded(params) + 1),
            seconds: Vec::with_capacity(recorded(params)),
            fitted: None,
            solved: false,
            chunks: Vec::with_capacity(n.div_ceil(LANES)),
            chunk_marks: vec![false; n.div_ceil(LANES)],
        }
    }

    /// Re-sizes whatever does not fit `params` (allocates only when they grew or changed).
    pub(super) fn ensure(&mut self, params: &ArapParams) {
        if !self.accel.fits(params.acceleration, self.x.len()) {
            self.accel = AccelState::new(params.acceleration, self.x.len());
        }
        // cleared first: `reserve` counts from the current length
        self.energies.clear();
        self.seconds.clear();
        self.energies.reserve(recorded(params) + 1);
        self.seconds.reserve(recorded(params));
    }

    /// Takes `other`'s rotations as this workspace's warm start (for example when a new handle
    /// set replaces a solver on the same mesh). Returns false, changing nothing, when the vertex
    /// counts differ.
    pub fn warm_start_from(&mut self, other: &ArapWorkspace) -> bool {
        if other.rot.len() != self.rot.len() {
            return false;
        }
        self.rot.copy_from_slice(&other.rot);
        self.rot_prev.copy_from_slice(&other.rot);
        self.fitted = None;
        true
    }

    /// Takes `other`'s last result and rotations as this workspace's start, as
    /// [`warm_start_from`](Self::warm_start_from) does, by exchanging the buffers rather than
    /// copying them (`other` is left with this workspace's). For a solver that replaces `other`'s
    /// on the same mesh, when a handle set changes: when both solvers share their
    /// [`ArapOperators`](super::ArapOperators), the next solve from that result refits only the
    /// rotations its moved handles reach. Returns false, changing nothing, when the vertex counts
    /// differ.
    pub fn take_warm_start(&mut self, other: &mut ArapWorkspace) -> bool {
        if other.rot.len() != self.rot.len() {
            return false;
        }
        std::mem::swap(&mut self.x, &mut other.x);
        std::mem::swap(&mut self.solved, &mut other.solved);
        // (a solve's start fits from `rot`; `rot_prev` is refilled before it is read)
        std::mem::swap(&mut self.rot, &mut other.rot);
        self.fitted = other
            .fitted
            .take()
            .filter(|_| self.operators_id == other.operators_id);
        true
    }

    /// Makes this workspace one of the solver `solver_id`, on the same operators, with its
    /// buffers resized to that solver's; false, changing nothing, for other operators (see
    /// [`ArapSolver::adopt_workspace`](super::ArapSolver::adopt_workspace)).
    pub(super) fn adopt(
        &mut self,
        solver_id: u64,
        operators_id: u64,
        regions: usize,
        rows: ScratchRows,
    ) -> bool {
        if operators_id != self.operators_id {
            return false;
        }
        self.solver_id = solver_id;
        self.regions
            .resize(regions, (DVec3::ZERO, DVec3::ZERO, 0.0, DMat3::ZERO));
        let scratch = &mut self.scratch;
        scratch.three.resize(rows.factor, [0.0; 3]);
        scratch.top.resize(rows.top, [0.0; 3]);
        scratch.changed.resize(rows.changed, [0.0; 3]);
        scratch.freed.resize(rows.freed, [0.0; 3]);
        true
    }

    /// Makes the next solve fit every vertex's rotation, as a first solve does. Without it, a
    /// solve that starts from the last one's result (its positions passed back unchanged, as
    /// frame after frame does) refits only the rotations its moved handles reach, which gives
    /// the same rotations and energy up to rounding; this is for measuring one against the other.
    pub fn forget_fit(&mut self) {
        self.fitted = None;
    }

    /// Energy before the first iteration and after each one, from the last solve.
    pub fn energies(&self) -> &[f64] {
        &self.energies
    }

    /// Wall-clock seconds of each iteration of the last solve.
    pub fn iteration_seconds(&self) -> &[f64] {
        &self.seconds
    }

    /// Per-vertex rotations fitted to the last solve's result (#V), in `f64`.
    pub fn rotations(&self) -> &[DMat3] {
        &self.rot
    }

    /// The rotation of vertex `i` after the last solve, as a quaternion.
    pub fn rotation(&self, i: usize) -> Quat {
        Quat::from_mat3(&self.rot[i].as_mat3()).normalize()
    }

    /// Heap bytes held by this workspace.
    pub fn heap_bytes(&self) -> usize {
        use std::mem::size_of;
        let n = self.x.len();
        // five position buffers, four rotation buffers, the right-hand side; the solve scratch
        // (the factor's rows, the rows its halves share, the rows changed after factorization)
        n * (5 * size_of::<DVec3>() + 4 * size_of::<DMat3>() + 3 * 8)
            + (self.scratch.three.len()
                + self.scratch.top.len()
                + self.scratch.changed.len()
                + self.scratch.freed.len())
                * 3
                * 8
            + self.chunk_marks.len() * (1 + 4)
            + self.regions.len() * size_of::<(DVec3, DVec3, f64, DMat3)>()
            + self.accel.heap_bytes()
    }
}

/// The accelerator's memory, matching `ArapParams::acceleration`.
#[derive(Debug, Clone)]
pub(super) enum AccelState {
    None,
    Anderson(AndersonState),
    Lbfgs(LbfgsState),
}

impl AccelState {
    pub(super) fn new(acceleration: Option<Acceleration>, n: usize) -> Self {
        match acceleration {
            None => Self::None,
            Some(Acceleration::Anderson { history }) => {
                Self::Anderson(AndersonState::new(history, 3 * n))
            }
            Some(Acceleration::Lbfgs { history }) => Self::Lbfgs(LbfgsState::new(history, 3 * n)),
        }
    }

    pub(super) fn fits(&self, acceleration: Option<Acceleration>, n: usize) -> bool {
        match (self, acceleration) {
            (Self::None, None) => true,
            (Self::Anderson(a), Some(Acceleration::Anderson { history })) => {
                a.history() == history.clamp(1, 32) && a.dim() == 3 * n
            }
            (Self::Lbfgs(a), Some(Acceleration::Lbfgs { history })) => {
                a.history() == history.clamp(1, 64) && a.dim() == 3 * n
            }
            _ => false,
        }
    }

    pub(super) fn clear(&mut self) {
        match self {
            Self::None => {}
            Self::Anderson(a) => a.clear(),
            Self::Lbfgs(a) => a.clear(),
        }
    }

    pub(super) fn kind(&self) -> Option<Acceleration> {
        match self {
            Self::None => None,
            Self::Anderson(a) => Some(Acceleration::Anderson {
                history: a.history(),
            }),
            Self::Lbfgs(a) => Some(Acceleration::Lbfgs {
                history: a.history(),
            }),
        }
    }

    pub(super) fn heap_bytes(&self) -> usize {
        match self {
            Self::None => 0,
            Self::Anderson(a) => (2 * a.history() + 2) * a.dim() * 8,
            Self::Lbfgs(a) => 2 * a.history() * a.dim() * 8,
        }
    }
}

/// Back-substitution scratch: the permuted right-hand sides, interleaved three columns a row.
pub(super) struct SolveScratch {
    pub(super) three: Vec<[f64; 3]>,
    /// The second half's updates of the rows both halves of a two-thread solve share.
    pub(super) top: Vec<[f64; 3]>,
    /// The correction's own rows for the vertices held or freed after factorization (two per
    /// vertex held, one per vertex freed).
    pub(super) changed: Vec<[f64; 3]>,
    /// The freed vertices' right-hand sides, then their solution.
    pub(super) freed: Vec<[f64; 3]>,
}

/// How many rows each buffer of a [`SolveScratch`] takes.
#[derive(Debug, Clone, Copy)]
pub(super) struct ScratchRows {
    /// The factor's rows.
    pub(super) factor: usize,
    /// The rows the factor's halves share.
    pub(super) top: usize,
    /// The correction's ([`ChangedRows::scratch_rows`](crate::linalg::ChangedRows::scratch_rows)).
    pub(super) changed: usize,
    /// The vertices freed after factorization.
    pub(super) freed: usize,
}
