//! As-Rigid-As-Possible surface deformation (Sorkine & Alexa 2007).
//!
//! The user fixes some vertices (handles) at target positions; every other vertex is placed so
//! that each vertex's neighbourhood moves as rigidly as possible. The solver alternates a **local
//! step** (for each vertex, the rotation that best maps its rest neighbourhood onto the current
//! one: a 3×3 Procrustes fit) and a **global step** (the positions that best agree with those
//! rotations: one sparse Cholesky back-substitution for x, y and z together).
//!
//! # Lifetimes of data
//!
//! ```text
//! ArapOperators::new(mesh, energy)     per topology  rest edges, weights, Laplacian and its pattern
//!   └ ArapSolver::new(ops, handles)    per handle set  the free vertices' factor, constraint couplings
//!     (or solver.with_handles(handles): a handle added, held through the factor `solver` has)
//!       ├ solver.targets()             per frame  handle targets (positions or rigid transforms)
//!       └ solver.solve(&targets, positions, &mut workspace)
//!                                      per frame  local/global iterations, no allocation
//! ```
//!
//! ```
//! use std::sync::Arc;
//! use deform_core::arap::{Acceleration, ArapOperators, ArapOptions, ArapParams, ArapSolver, Handle};
//! use deform_core::glam::{Quat, Vec3};
//! use deform_core::linalg::Parallelism;
//!
//! let mesh = deform_core::shapes::box_bar(4, 4); // a 1 × 1 × 4 bar along z
//! let bottom: Vec<u32> = (0..mesh.vertex_count() as u32).filter(|&v| mesh.positions()[v as usize].z < 0.01).collect();
//! let top: Vec<u32> = (0..mesh.vertex_count() as u32).filter(|&v| mesh.positions()[v as usize].z > 3.99).collect();
//!
//! let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default())?);
//! let solver = ArapSolver::new(ops, &[Handle::hard(bottom), Handle::hard(top)], Parallelism::Sequential)?;
//! let params = ArapParams { max_iterations: 20, acceleration: Some(Acceleration::DEFAULT), ..Default::default() };
//! let mut workspace = solver.workspace(&params);
//! let mut targets = solver.targets();
//! let mut positions = mesh.positions().to_vec();
//!
//! // twist the top a quarter turn about the bar's axis
//! targets.set_rigid(1, Quat::from_rotation_z(std::f32::consts::FRAC_PI_2), Vec3::new(0.5, 0.5, 4.0), Vec3::ZERO)?;
//! let report = solver.solve(&targets, &mut positions, &mut workspace, &params)?;
//! assert!(report.energy < report.initial_energy);
//! assert!(workspace.energies().windows(2).all(|e| e[1] <= e[0]));
//! # Ok::<(), deform_core::arap::ArapError>(())
//! ```
//!
//! For real-time use on many characters, [`subspace`] solves ARAP over a few dozen affine
//! transforms instead of every vertex.
//!
//! An [`ArapOperators`] can be shared (`Arc`) by every solver on the same mesh, and an
//! [`ArapSolver`] by every instance with the same mesh and handle layout, each with its own
//! [`ArapWorkspace`].
//!
//! # Energies
//!
//! * [`ArapEnergy::Spokes`]: the paper's energy, `Σ_i Σ_{j∈N(i)} w_ij ‖(p'_i − p'_j) − R_i(p_i − p_j)‖²`,
//!   with cotangent weights `w_ij` (each edge seen from both ends).
//! * [`ArapEnergy::SpokesAndRims`]: Chao et al. 2010: each vertex's cell holds every edge of its
//!   incident triangles (the spokes and the rim), each weighted by its half-cotangent in that
//!   triangle: `Σ_i Σ_{t∋i} Σ_{(j,k)∈t} c^t_jk ‖(p'_j − p'_k) − R_i(p_j − p_k)‖²`.
//! * [`ArapEnergy::SmoothRotations`]: Levi & Gotsman 2014: spokes plus
//!   `α·A·Σ_i Σ_{j∈N(i)} max(w_ij, 0) ‖R_i − R_j‖²_F`, with `A` the total surface area so that
//!   `α` does not depend on the mesh's scale. The local step uses the neighbours' rotations from
//!   the previous iteration (a Jacobi sweep), so this energy is not guaranteed to decrease
//!   monotonically; the other two are.
//!
//! # Handles and the constraint rule
//!
//! A handle is a set of vertices that is either **hard** (the vertices are placed exactly at
//! their targets) or **soft** (a penalty `λ_i ‖p'_i − t_i‖²` with `λ_i` proportional to the vertex's
//! own stiffness: weight 1 pulls about as hard as the vertex's neighbours do). Hard constraints
//! take their vertices out of the system: the factor is that of the free vertices' block alone,
//! ordered for it (AMD), so a held vertex costs nothing in a solve, and the couplings to held
//! vertices move to the right-hand side.
//!
//! **A handle added or taken away.** [`ArapSolver::with_handles`] makes the solver of another
//! handle set from an existing one. When the new set differs from the one the existing factor
//! was computed for by up to a few hundred vertices held or freed (a handle added, one taken
//! away, or both) and keeps the soft handles on the vertices both leave free, the new solver
//! shares that factor: the vertices it holds that the factor has free, and those it frees that
//! the factor holds, are taken up by an exact correction of each back-substitution (the bordered
//! system's Schur complements on them, factorized once): no factorization. The setup costs a small
//! fraction of a factorization, and an iteration about what it costs with a factor of its own
//! (`cargo bench -p deform_core --bench arap -- handle_set_changed`; docs/benchmarks.md).
//! Larger changes, and those whose correction would read more than an eighth of the factor per
//! solve, are factorized.
//!
//! **Components without a handle.** A connected component (through non-degenerate triangles)
//! that holds no handle vertex keeps its rest shape at its rest position: its vertices are held
//! as implicit hard constraints. Vertices used by no proper triangle follow the same rule unless
//! a handle holds them. The factorization is therefore never singular and no NaN can appear.

mod anderson;
mod factored;
mod layout;
mod lbfgs;
mod local_step;
mod operators;
mod solver;
pub mod subspace;
mod targets;
mod workspace;

pub use operators::ArapOperators;
pub use solver::{ArapSolver, SolveReport, StopReason};
pub use targets::HandleTargets;
pub use workspace::ArapWorkspace;

use thiserror::Error;

use crate::linalg::{LinalgError, Parallelism};
use crate::mesh::MeshError;
use crate::operators::CotangentPolicy;

/// The deformation energy. See the [module docs](self).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum ArapEnergy {
    /// Sorkine & Alexa 2007.
    #[default]
    Spokes,
    /// Chao et al. 2010 (libigl's default for triangle meshes).
    SpokesAndRims,
    /// Levi & Gotsman 2014, with the rotation-smoothness weight `alpha` (dimensionless).
    SmoothRotations {
        /// Weight of the rotation smoothness term; 0 gives the spokes energy.
        alpha: f64,
    },
}

/// How a handle's vertices are held.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Constraint {
    /// Exactly at the targets.
    #[default]
    Hard,
    /// Pulled towards the targets with this weight (> 0; 1 is about as strong as the vertex's
    /// neighbours, 1e3 nearly hard).
    Soft {
        /// Penalty weight relative to the vertex's stiffness.
        weight: f64,
    },
}

/// A handle: a set of vertices and how they are held. Targets are given per frame through
/// [`HandleTargets`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Handle {
    /// Vertex indices (into the solver mesh), without duplicates.
    pub vertices: Vec<u32>,
    /// Hard or soft.
    pub constraint: Constraint,
}

impl Handle {
    /// A hard handle on `vertices`.
    pub fn hard(vertices: impl Into<Vec<u32>>) -> Self {
        Self {
            vertices: vertices.into(),
            constraint: Constraint::Hard,
        }
    }

    /// A soft handle on `vertices` with `weight`.
    pub fn soft(vertices: impl Into<Vec<u32>>, weight: f64) -> Self {
        Self {
            vertices: vertices.into(),
            constraint: Constraint::Soft { weight },
        }
    }
}

/// How the local/global iterations are accelerated. Both keep the energy monotone.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Acceleration {
    /// Anderson acceleration (type II) of the local/global fixed point on the positions (Peng
    /// et al. 2018), safeguarded: an accelerated step that would raise the energy is replaced by
    /// the plain step and the history restarts.
    Anderson {
        /// Number of previous iterates combined (typically 3 to 8).
        history: usize,
    },
    /// L-BFGS on the energy with the constrained Laplacian as its initial Hessian (Liu et al.
    /// 2017: a plain local/global step is exactly that preconditioned gradient step), with an
    /// Armijo backtracking line search. Each iteration costs one local step, one right-hand side
    /// and one back-substitution, like a plain iteration, plus a sparse product.
    Lbfgs {
        /// Number of correction pairs kept (typically 5 to 10).
        history: usize,
    },
}

impl Acceleration {
    /// L-BFGS with 8 correction pairs: the recommended accelerator.
    pub const DEFAULT: Self = Self::Lbfgs { history: 8 };
}

impl Default for Acceleration {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Per-solve parameters (they may change between frames without any refactorization).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArapParams {
    /// Most local/global iterations per solve, at most [`ArapParams::MAX_ITERATIONS`] (the
    /// workspace records each iteration's energy and time, so it is sized from this).
    pub max_iterations: usize,
    /// Stop when an iteration lowers the energy by less than this fraction of it (0: never).
    pub tolerance: f64,
    /// Accelerate the iterations, or not.
    pub acceleration: Option<Acceleration>,
    /// Threads for the local step and the back-substitution.
    pub parallelism: Parallelism,
    /// Where the iterations start.
    pub initial_guess: InitialGuess,
    /// A per-frame time budget: no iteration starts that would take the solve past this time,
    /// predicted from the last iteration's time (so the first iteration always runs); `None` for
    /// no limit.
    pub time_budget: Option<std::time::Duration>,
}

/// Where a solve starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum InitialGuess {
    /// From the caller's positions with the hard handles moved to their targets (libigl's
    /// convention; a warm start when positions hold the previous frame).
    #[default]
    Positions,
    /// The first iteration propagates the handles' rotations harmonically over the mesh (three
    /// extra back-substitutions, then a polar projection per vertex) and takes its global step
    /// with those rotations instead of the fitted ones. Much better than the start shape after a
    /// large rotation of a handle; meant for cold starts, not per-frame warm starts. The step is
    /// kept only if it lowers the energy more than a plain iteration would.
    PropagatedRotations,
}

impl ArapParams {
    /// The largest `max_iterations` a solve accepts (a million: far past convergence on any
    /// mesh, and 16 MiB of per-iteration records).
    pub const MAX_ITERATIONS: usize = 1_000_000;
}

impl Default for ArapParams {
    fn default() -> Self {
        Self {
            max_iterations: 10,
            tolerance: 1e-4,
            acceleration: None,
            parallelism: Parallelism::Sequential,
            initial_guess: InitialGuess::Positions,
            time_budget: None,
        }
    }
}

/// Per-topology options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArapOptions {
    /// The energy.
    pub energy: ArapEnergy,
    /// Treatment of obtuse angles in the cotangent weights. The default clamps negative
    /// cotangents at zero: with negative weights a vertex's rest covariance can be indefinite,
    /// the rest shape is then not a minimum of the energy, and a mesh with handles at rest
    /// drifts (the low-resolution Stanford bunny moves by 10 % of its size). Choose
    /// [`CotangentPolicy::Unclamped`] for results identical to libigl's.
    pub cotangent_policy: CotangentPolicy,
}

impl Default for ArapOptions {
    fn default() -> Self {
        Self {
            energy: ArapEnergy::Spokes,
            cotangent_policy: CotangentPolicy::ClampNegative,
        }
    }
}

/// What can go wrong in ARAP.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ArapError {
    /// The mesh itself is unusable.
    #[error(transparent)]
    Mesh(#[from] MeshError),
    /// A handle refers to a vertex that does not exist.
    #[error("handle {handle} refers to vertex {vertex}, but the mesh has {vertex_count} vertices")]
    HandleVertexOutOfRange {
        /// Handle index.
        handle: usize,
        /// Offending vertex.
        vertex: u32,
        /// Number of vertices.
        vertex_count: usize,
    },
    /// Two handles (or one handle twice) hold the same vertex.
    #[error("vertex {vertex} is held by handle {first} and again by handle {second}")]
    OverlappingHandles {
        /// The vertex.
        vertex: u32,
        /// First handle holding it.
        first: usize,
        /// Second handle holding it.
        second: usize,
    },
    /// A handle holds no vertex.
    #[error("handle {handle} holds no vertices")]
    EmptyHandle {
        /// Handle index.
        handle: usize,
    },
    /// A soft handle's weight is not a positive finite number.
    #[error("handle {handle} has soft weight {weight}; it must be positive and finite")]
    InvalidSoftWeight {
        /// Handle index.
        handle: usize,
        /// The weight given.
        weight: f64,
    },
    /// An energy parameter is out of range.
    #[error("smooth-rotation alpha must be finite and non-negative, got {0}")]
    InvalidAlpha(f64),
    /// `max_iterations` is over [`ArapParams::MAX_ITERATIONS`].
    #[error("{0} iterations requested; a solve runs at most {max}", max = ArapParams::MAX_ITERATIONS)]
    TooManyIterations(usize),
    /// A target is NaN or infinite.
    #[error("target of vertex {vertex} (handle {handle}) is not finite: {target:?}")]
    NonFiniteTarget {
        /// Handle index.
        handle: usize,
        /// The vertex.
        vertex: u32,
        /// Its target.
        target: [f32; 3],
    },
    /// A buffer has the wrong length.
    #[error("{what}: expected {expected} entries, got {found}")]
    LengthMismatch {
        /// Which buffer.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        found: usize,
    },
    /// An initial position is NaN or infinite.
    #[error("initial position of vertex {vertex} is not finite")]
    NonFinitePosition {
        /// The vertex.
        vertex: usize,
    },
    /// Targets or a workspace made for another solver were passed.
    #[error("the {0} was made for a different solver")]
    ForeignBuffer(&'static str),
    /// The sparse factorization failed.
    #[error("factorization failed: {0}")]
    Linalg(#[from] LinalgError),
}
