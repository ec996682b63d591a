//! Real-time ARAP in a linear subspace (Jacobson et al. 2012, "Fast Automatic Skinning
//! Transformations"; Wang et al. 2015, "Linear Subspace Design for Real-Time Shape
//! Deformation").
//!
//! The shape is a blend of `m` affine transforms with fixed per-vertex weights,
//! `x_v = p_v + Σ_j w_j(v) (T_j − I) [p_v; 1]` (linear blend skinning where the weights sum to
//! 1), and ARAP's energy is minimized over the transforms: the local step fits one rotation per
//! **cluster** of vertices (vertices with alike weights), the global step is a small dense
//! solve. An iteration costs `O(C·m)` (two dense products of `4m × 3C` and `C` 3×3 fits),
//! whatever the vertex count, and its output is `m` transforms, which a GPU skin plays as they
//! are.
//!
//! # Lifetimes of data
//!
//! ```text
//! ArapOperators::new(mesh, energy)            per topology  as for the full solver
//!   ├ Subspace::biharmonic(mesh, design)      per topology (or anchored on a handle layout)
//!   │   or Subspace::from_joint_weights(..)   a skin's weights; .extended(..) for more freedom
//!   ├ RotationClusters::k_means(subspace, C, seed)
//!   └ SubspaceSolver::new(ops, subspace, clusters, handles, hard_weight)
//!                                             per handle layout  A, its dense factor, K, G = A⁻¹K
//!       ├ solver.targets()                    per frame  handle targets (the full solver's type)
//!       ├ solver.solve(&targets, &mut ws, &params)
//!       │                                     per frame  one back-substitution, then iterations
//!       │                                                on the clusters alone, no allocation
//!       ├ solver.transforms(&ws, &mut out)    m affine transforms (3×4)
//!       ├ solver.positions(&ws, &mut out)     or the vertex positions they give (#V)
//!       └ solver.certify(..)                  the full-space energy, and against the full solver
//! ```
//!
//! ```
//! use std::sync::Arc;
//! use deform_core::arap::subspace::{CertificateBounds, SubspaceParams, SubspaceSettings, SubspaceSolver};
//! use deform_core::arap::{ArapOperators, ArapOptions, ArapParams, Handle};
//! use deform_core::glam::{Quat, Vec3};
//!
//! let mesh = deform_core::shapes::box_bar(4, 4); // a 1 × 1 × 4 bar along z
//! let n = mesh.vertex_count() as u32;
//! let bottom: Vec<u32> = (0..n).filter(|&v| mesh.positions()[v as usize].z < 0.01).collect();
//! let top: Vec<u32> = (0..n).filter(|&v| mesh.positions()[v as usize].z > 3.99).collect();
//! let handles = [Handle::hard(bottom), Handle::hard(top)];
//!
//! let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default())?);
//! let settings = SubspaceSettings { functions: 12, clusters: 24, ..Default::default() };
//! let solver = SubspaceSolver::for_handles(&mesh, ops, &handles, &settings)?;
//! let params = SubspaceParams { max_iterations: 50, tolerance: 1e-6 };
//! let mut ws = solver.workspace(&params);
//! let mut targets = solver.targets();
//! targets.set_rigid(1, Quat::from_rotation_z(1.0), Vec3::new(0.5, 0.5, 4.0), Vec3::ZERO)?;
//! let report = solver.solve(&targets, &mut ws, &params)?;
//! assert!(report.energy < report.initial_energy);
//!
//! let mut transforms = vec![Default::default(); solver.function_count()];
//! solver.transforms(&ws, &mut transforms)?; // for a GPU skin
//! let mut positions = vec![Vec3::ZERO; mesh.vertex_count()];
//! solver.positions(&ws, &mut positions)?; // or on the CPU
//!
//! // the certificate: against the full solver on the same handles
//! let full_params = ArapParams { max_iterations: 300, tolerance: 1e-7, ..Default::default() };
//! let (full, _) = solver.full_reference(&targets, &full_params)?;
//! let certificate = solver.certify(&targets, &positions, Some(&full), CertificateBounds::default())?;
//! assert_eq!(certificate.within_bounds(), Some(true), "{:?}", certificate.warnings);
//! # Ok::<(), deform_core::arap::subspace::SubspaceError>(())
//! ```
//!
//! # The weights, and why biharmonic
//!
//! A skinned mesh brings its weights ([`Subspace::from_joint_weights`]); extra functions can be
//! added to them ([`Subspace::extended`]). For a mesh without a skin,
//! [`Subspace::biharmonic`] computes **biharmonic weights** with a linear solve: each function
//! is 1 on its own anchor region (the handles' regions, [`anchor_regions`]) or sample vertex
//! (farthest-point samples for the rest) and 0 on the others, and minimizes the Laplacian
//! energy `wᵀ L M⁻¹ L w` in between: one sparse Cholesky factorization and a back-substitution
//! per four functions. They are smooth, sum to 1, and a handle region is moved by exactly one
//! transform, so a handle moved rigidly is matched exactly.
//!
//! Bounded biharmonic weights (Jacobson et al. 2011) add the bounds `0 ≤ w ≤ 1`, which need a
//! quadratic program per function (tens of seconds on 20k vertices where the linear solve takes
//! a fraction of one). The bounds matter when a user poses the transforms by hand, where a
//! negative lobe moves a part the wrong way; here the transforms are the minimizer of the ARAP
//! energy, which pays for any such lobe, and Wang et al. 2015 show the unbounded
//! (linear-precision) biharmonic space giving ARAP shapes as good or better. We chose the
//! linear solve: it meets the precomputation goal with room to spare, and the shapes meet the
//! certificate's bounds on the bundled Spot with its head turned (the figures are in
//! `docs/benchmarks.md`). Sample vertices are grown to small
//! patches held at 1 (a flat top rather than a peak). The weights are truncated to the largest
//! few per vertex ([`BiharmonicDesign::max_influences`]), which keeps the precomputation and
//! clustering linear in the vertex count.
//!
//! **Where they fall short.** The bundled bar, its top twisted a quarter turn and bent 45°, is
//! out of the certificate's reach at the sizes a frame affords, with these weights and with
//! weights that vary along the bar only, most likely because the full solution warps the hollow
//! bar's cross-sections, which a blend of a few dozen affine transforms cannot follow. The
//! certificate reports such a miss; `docs/benchmarks.md` has the figures.
//!
//! # Handles
//!
//! Handles are the full solver's ([`Handle`]): vertex sets, hard or soft, with
//! targets per vertex ([`HandleTargets`](super::HandleTargets)). The subspace cannot in general
//! place a vertex exactly, so a hard handle is a **stiff penalty** (`hard_weight` times the
//! vertex's stiffness); a handle region that has its own function (an anchor) and moves rigidly
//! or affinely is matched exactly up to that penalty. The certificate reports how far the
//! handle vertices are from their targets. A handle on vertices with no weight is an error.
//!
//! # The certificate
//!
//! [`SubspaceSolver::certify`] measures a result's ARAP energy in full space (every vertex its
//! own best rotation) and, given the full solver's result on the same handles
//! ([`SubspaceSolver::full_reference`]), its largest distance from it over the bounding-box
//! diagonal and its energy ratio, held to [`CertificateBounds`] (2 % and 1.5× by default). A
//! result that misses them says so: [`Certificate::within_bounds`] is false and each missed
//! bound is a [`CertificateWarning`].

mod biharmonic;
mod certificate;
mod clusters;
mod error;
mod solve;
mod system;
mod weights;

use std::sync::Arc;

pub use biharmonic::{BiharmonicDesign, anchor_regions};
pub use certificate::{Certificate, CertificateBounds, CertificateWarning, Comparison};
pub use clusters::RotationClusters;
pub use error::SubspaceError;
pub use solve::{SubspaceParams, SubspaceReport, SubspaceWorkspace};
pub use system::{DEFAULT_HARD_WEIGHT, SubspaceSolver};
pub use weights::Subspace;

use super::{ArapOperators, Handle};
use crate::TriMesh;

/// The most weight functions (transforms) a subspace has: past a few hundred, the dense
/// reduced system (`4m × 4m`) costs more than the full solver's sparse one saves.
pub const MAX_FUNCTIONS: usize = 256;

/// The most rotation clusters: past a few thousand, an iteration costs about what the full
/// solver's local step does on a 20k mesh.
pub const MAX_CLUSTERS: usize = 4096;

/// The settings of a subspace built by [`SubspaceSolver::for_handles`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubspaceSettings {
    /// Number of weight functions `m` (1 to [`MAX_FUNCTIONS`]), at least one per handle region.
    pub functions: usize,
    /// Number of rotation clusters `C` (1 to [`MAX_CLUSTERS`], at most the vertex count).
    pub clusters: usize,
    /// The clustering's seed: the same seed gives the same clusters.
    pub seed: u64,
    /// Most weights per vertex ([`BiharmonicDesign::max_influences`]).
    pub max_influences: usize,
    /// Hard handles' penalty weight relative to the vertex's stiffness.
    pub hard_weight: f64,
}

impl Default for SubspaceSettings {
    fn default() -> Self {
        Self {
            functions: 32,
            clusters: 100,
            seed: 0x5eed,
            max_influences: 8,
            hard_weight: DEFAULT_HARD_WEIGHT,
        }
    }
}

impl SubspaceSolver {
    /// The whole precomputation for a mesh without a skin: biharmonic weights anchored on the
    /// handles' regions ([`anchor_regions`]) with the rest of `settings.functions` spread over
    /// the mesh, their k-means rotation clusters, and the reduced system for `handles`.
    pub fn for_handles(
        mesh: &TriMesh,
        ops: Arc<ArapOperators>,
        handles: &[Handle],
        settings: &SubspaceSettings,
    ) -> Result<Self, SubspaceError> {
        check_function_count(settings.functions)?;
        if settings.clusters == 0 || settings.clusters > MAX_CLUSTERS {
            return Err(SubspaceError::ClusterCount(settings.clusters));
        }
        let design = BiharmonicDesign {
            functions: settings.functions,
            anchors: anchor_regions(mesh, handles),
            max_influences: settings.max_influences,
        };
        let subspace = Arc::new(Subspace::biharmonic(mesh, &design)?);
        let clusters = Arc::new(RotationClusters::k_means(
            &subspace,
            settings.clusters,
            settings.seed,
        )?);
        Self::new(ops, subspace, clusters, handles, settings.hard_weight)
    }
}

/// A typed error unless `m` is 1 to [`MAX_FUNCTIONS`].
fn check_function_count(m: usize) -> Result<(), SubspaceError> {
    if m == 0 || m > MAX_FUNCTIONS {
        return Err(SubspaceError::FunctionCount(m));
    }
    Ok(())
}

/// A small seeded generator (SplitMix64) for the clustering: reproducible from its seed, with
/// no dependency.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in `[0, 1)`.
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in `0..n` (`n > 0`).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}
