//! [`Engine`]: one deformable's use of a shared solver, per method, with its per-frame data.

use std::sync::Arc;

use bevy::math::Affine3A;
use bevy::prelude::*;
use deform_core::arap::subspace::{
    SubspaceParams, SubspaceSettings as CoreSubspaceSettings, SubspaceSolver, SubspaceWorkspace,
};
use deform_core::arap::{
    Acceleration, ArapEnergy, ArapOperators, ArapOptions, ArapParams, ArapSolver, ArapWorkspace,
    Handle as CoreHandle, HandleTargets, StopReason,
};
use deform_core::glam::DMat3;
use deform_core::linalg::Parallelism;
use deform_core::poisson::{BoundaryDeformer, BoundaryWorkspace, HandleTransform, PoissonOperator};
use deform_core::weld::WeldedMesh;

use super::cache::{Operators, SharedSolver};
use super::events::DeformableError;
use crate::deform::{DeformEnergy, DeformMethod, Deformable};

/// One instance's use of a shared solver: its per-frame data.
pub(super) enum Engine {
    Arap {
        solver: Arc<ArapSolver>,
        targets: HandleTargets,
        workspace: Box<ArapWorkspace>,
        params: ArapParams,
        /// Whether the last solve converged and no handle moved since: the shape is final and
        /// the next frames need no solve (and no write-back) until a handle moves.
        settled: bool,
        /// The energy of the last solve.
        energy: f64,
    },
    Poisson {
        deformer: Arc<BoundaryDeformer>,
        workspace: BoundaryWorkspace,
        /// One per region: the handles', then (when some component has no handle) the rest
        /// region's identity.
        transforms: Vec<HandleTransform>,
        rotations: Vec<DMat3>,
        /// Whether a transform changed since the last solve.
        changed: bool,
    },
    Subspace {
        solver: Arc<SubspaceSolver>,
        targets: HandleTargets,
        workspace: Box<SubspaceWorkspace>,
        params: SubspaceParams,
        /// The last solve's transforms, one per weight function (the skin's joints).
        transforms: Vec<Affine3A>,
        /// As for ARAP: the last solve converged and no handle moved since.
        settled: bool,
        energy: f64,
    },
}

/// The per-topology part of [`DeformMethod::Subspace`]: the ARAP operators (spokes) and the
/// settings its per-layout subspaces are built with.
pub(crate) struct SubspaceOperators {
    pub(super) arap: Arc<ArapOperators>,
    pub(super) settings: CoreSubspaceSettings,
}

/// The most weights a vertex of a GPU skin has (Bevy's `JOINT_INDEX` holds four).
pub(super) const SKIN_INFLUENCES: usize = 4;

/// What one frame's solve did.
pub(super) struct FrameSolve {
    pub(super) energy: f64,
    pub(super) iterations: usize,
}

impl Engine {
    pub(super) fn new(shared: SharedSolver, params: ArapParams) -> Self {
        match shared {
            SharedSolver::Arap(solver) => Engine::Arap {
                targets: solver.targets(),
                workspace: Box::new(solver.workspace(&params)),
                settled: false,
                energy: 0.0,
                solver,
                params,
            },
            SharedSolver::Poisson(deformer) => Engine::Poisson {
                workspace: deformer.workspace(),
                transforms: vec![HandleTransform::IDENTITY; deformer.region_count()],
                rotations: vec![DMat3::IDENTITY; deformer.vertex_count()],
                changed: true,
                deformer,
            },
            SharedSolver::Subspace(solver) => {
                let params = subspace_params(&params);
                Engine::Subspace {
                    targets: solver.targets(),
                    workspace: Box::new(solver.workspace(&params)),
                    transforms: vec![Affine3A::IDENTITY; solver.function_count()],
                    settled: false,
                    energy: 0.0,
                    solver,
                    params,
                }
            }
        }
    }

    pub(super) fn shared(&self) -> SharedSolver {
        match self {
            Engine::Arap { solver, .. } => SharedSolver::Arap(solver.clone()),
            Engine::Poisson { deformer, .. } => SharedSolver::Poisson(deformer.clone()),
            Engine::Subspace { solver, .. } => SharedSolver::Subspace(solver.clone()),
        }
    }

    /// Whether no other instance shares this engine's solver.
    pub(super) fn owns_solver(&self) -> bool {
        match self {
            Engine::Arap { solver, .. } => Arc::strong_count(solver) == 1,
            Engine::Poisson { deformer, .. } => Arc::strong_count(deformer) == 1,
            Engine::Subspace { solver, .. } => Arc::strong_count(solver) == 1,
        }
    }

    /// Takes the previous engine's last result and rotations over (ARAP warm start; the previous
    /// engine is left with this one's buffers, to be dropped).
    pub(super) fn warm_start_from(&mut self, old: &mut Engine) {
        if let (
            Engine::Arap { workspace, .. },
            Engine::Arap {
                workspace: prev, ..
            },
        ) = (self, old)
        {
            workspace.take_warm_start(prev);
        }
    }

    /// For an ARAP engine on `ops`, when `handles` are the set its factor was computed for
    /// ([`ArapSolver::is_factored_for`], which reads the handles alone): their solver through
    /// that factor, with no correction and no factorization ([`ArapSolver::held_through`]).
    pub(super) fn factor_own_set(
        &self,
        ops: &Operators,
        handles: &[CoreHandle],
    ) -> Option<Arc<ArapSolver>> {
        let (Some(solver), Operators::Arap(ops)) = (self.arap_solver(), ops) else {
            return None;
        };
        if !Arc::ptr_eq(solver.operators(), ops) || !solver.is_factored_for(handles) {
            return None;
        }
        solver.held_through(handles, 0).ok().flatten().map(Arc::new)
    }

    /// Switches this ARAP engine to `new`, a solver on the same operators, keeping its own
    /// workspace, whose last result and rotations `new`'s first solve starts from
    /// ([`ArapSolver::adopt_workspace`]); the handles' targets start at rest. Returns the solver
    /// it replaces, or `None`, changing nothing, when it cannot.
    pub(super) fn rebind(&mut self, new: Arc<ArapSolver>) -> Option<Arc<ArapSolver>> {
        let Engine::Arap {
            solver,
            targets,
            workspace,
            settled,
            ..
        } = self
        else {
            return None;
        };
        if !new.adopt_workspace(workspace) {
            return None;
        }
        *targets = new.targets();
        *settled = false;
        Some(std::mem::replace(solver, new))
    }

    pub(super) fn set_params(&mut self, new: ArapParams) {
        match self {
            Engine::Arap { params, .. } => *params = new,
            Engine::Subspace { params, .. } => *params = subspace_params(&new),
            Engine::Poisson { .. } => {}
        }
    }

    /// Whether both are ARAP engines on the same operators.
    pub(super) fn same_operators(&self, other: &Engine) -> bool {
        match (self.arap_solver(), other.arap_solver()) {
            (Some(a), Some(b)) => Arc::ptr_eq(a.operators(), b.operators()),
            _ => false,
        }
    }

    /// Handle `h`'s base: the positions of its vertices its transform moves (ARAP; `None` for
    /// Poisson, whose handles move their regions' rest shape).
    pub(super) fn base(&self, h: usize) -> Option<&[Vec3]> {
        match self {
            Engine::Arap { targets, .. } => targets.rest(h).ok(),
            Engine::Poisson { .. } | Engine::Subspace { .. } => None,
        }
    }

    /// Makes `base` handle `h`'s base ([`HandleTargets::set_base`]; ARAP only).
    pub(super) fn set_base(&mut self, h: usize, base: &[Vec3]) {
        if let Engine::Arap {
            targets, settled, ..
        } = self
            && targets.set_base(h, base).is_ok()
        {
            *settled = false;
        }
    }

    /// Sets handle `h`'s transform relative to its rest placement; a degenerate one is ignored
    /// (the handle keeps its previous targets).
    pub(super) fn set_transform(&mut self, h: usize, delta: &Affine3A) {
        if !delta.is_finite() {
            return;
        }
        match self {
            Engine::Arap {
                targets, settled, ..
            }
            | Engine::Subspace {
                targets, settled, ..
            } => {
                if targets.set_transform(h, delta).is_ok() {
                    *settled = false;
                }
            }
            Engine::Poisson {
                transforms,
                changed,
                ..
            } => {
                let linear = DMat3::from_cols(
                    delta.matrix3.x_axis.as_dvec3(),
                    delta.matrix3.y_axis.as_dvec3(),
                    delta.matrix3.z_axis.as_dvec3(),
                );
                if let (Some(slot), Ok(t)) = (
                    transforms.get_mut(h),
                    HandleTransform::new(linear, delta.translation.as_dvec3()),
                ) && *slot != t
                {
                    *slot = t;
                    *changed = true;
                }
            }
        }
    }

    pub(super) fn solve(&mut self, positions: &mut [Vec3]) -> Result<FrameSolve, DeformableError> {
        match self {
            Engine::Arap {
                solver,
                targets,
                workspace,
                params,
                settled,
                energy,
                ..
            } => iterate(settled, energy, || {
                let report = solver.solve(targets, positions, workspace, params)?;
                finite(positions)?;
                Ok((report.stop, report.energy, report.iterations))
            }),
            Engine::Poisson {
                deformer,
                workspace,
                transforms,
                rotations,
                changed,
            } => {
                if !std::mem::take(changed) {
                    return Ok(FrameSolve {
                        energy: 0.0,
                        iterations: 0,
                    });
                }
                deformer.deform(transforms, positions, workspace)?;
                finite(positions)?;
                deformer.vertex_rotations(transforms, rotations)?;
                Ok(FrameSolve {
                    energy: 0.0,
                    iterations: 1,
                })
            }
            Engine::Subspace {
                solver,
                targets,
                workspace,
                params,
                transforms,
                settled,
                energy,
            } => iterate(settled, energy, || {
                // the result is the transforms the GPU skin plays: no vertex is written
                let report = solver.solve(targets, workspace, params)?;
                solver.transforms(workspace, transforms)?;
                if let Some(transform) = transforms.iter().position(|t| !t.is_finite()) {
                    workspace.reset();
                    return Err(DeformableError::NonFiniteTransform { transform });
                }
                Ok((report.stop, report.energy, report.iterations))
            }),
        }
    }

    /// The subspace's transforms of the last solve (the skin's joints), `None` for the other
    /// methods, which write vertices.
    pub(super) fn skin_transforms(&self) -> Option<&[Affine3A]> {
        match self {
            Engine::Subspace { transforms, .. } => Some(transforms),
            Engine::Arap { .. } | Engine::Poisson { .. } => None,
        }
    }

    /// The subspace solver in use; `None` for the other methods.
    pub(super) fn subspace_solver(&self) -> Option<&Arc<SubspaceSolver>> {
        match self {
            Engine::Subspace { solver, .. } => Some(solver),
            Engine::Arap { .. } | Engine::Poisson { .. } => None,
        }
    }

    /// Caps this frame's iterations at `n` (the frame budget's share; ARAP only).
    pub(super) fn limit_iterations(&mut self, n: u32) {
        match self {
            Engine::Arap { params, .. } => {
                params.max_iterations = params.max_iterations.min(n as usize);
            }
            Engine::Subspace { params, .. } => {
                params.max_iterations = params.max_iterations.min(n as usize);
            }
            Engine::Poisson { .. } => {}
        }
    }

    /// The most iterations a solve takes this frame (1 for a Poisson solve).
    pub(super) fn most_iterations(&self) -> u32 {
        match self {
            Engine::Arap { params, .. } => params.max_iterations as u32,
            Engine::Subspace { params, .. } => params.max_iterations as u32,
            Engine::Poisson { .. } => 1,
        }
    }

    /// Whether the solve is iterative (ARAP, in full or in a subspace) rather than one linear
    /// solve (Poisson).
    pub(super) fn is_iterative(&self) -> bool {
        !matches!(self, Engine::Poisson { .. })
    }

    /// The energy before the last solve's first iteration and after each one (empty for
    /// Poisson).
    pub(super) fn energies(&self) -> &[f64] {
        match self {
            Engine::Arap { workspace, .. } => workspace.energies(),
            Engine::Subspace { workspace, .. } => workspace.energies(),
            Engine::Poisson { .. } => &[],
        }
    }

    /// Each iteration's seconds in the last solve (empty for Poisson).
    pub(super) fn iteration_seconds(&self) -> &[f64] {
        match self {
            Engine::Arap { workspace, .. } => workspace.iteration_seconds(),
            Engine::Subspace { workspace, .. } => workspace.iteration_seconds(),
            Engine::Poisson { .. } => &[],
        }
    }

    /// Whether the next solve has nothing to do: the shape converged (ARAP) or was solved
    /// (Poisson) and no handle moved since.
    pub(super) fn is_idle(&self) -> bool {
        match self {
            Engine::Arap { settled, .. } | Engine::Subspace { settled, .. } => *settled,
            Engine::Poisson { changed, .. } => !*changed,
        }
    }

    /// Solves again next frame even if no handle moves (the shape was reset to rest).
    pub(super) fn invalidate(&mut self) {
        match self {
            Engine::Arap { settled, .. } => *settled = false,
            Engine::Subspace {
                settled, workspace, ..
            } => {
                *settled = false;
                workspace.reset();
            }
            Engine::Poisson { changed, .. } => *changed = true,
        }
    }

    /// Per-vertex rotations of the last solve, for normals and tangents (none for the
    /// subspace, whose skin turns them on the GPU).
    pub(super) fn rotations(&self) -> &[DMat3] {
        match self {
            Engine::Arap { workspace, .. } => workspace.rotations(),
            Engine::Poisson { rotations, .. } => rotations,
            Engine::Subspace { .. } => &[],
        }
    }

    pub(super) fn factor_bytes(&self) -> usize {
        match self {
            Engine::Arap { solver, .. } => solver.factor_bytes(),
            Engine::Poisson { deformer, .. } => deformer.factor_bytes(),
            Engine::Subspace { solver, .. } => solver.system_bytes(),
        }
    }

    /// The ARAP solver in use; `None` for the Poisson method.
    pub(super) fn arap_solver(&self) -> Option<&ArapSolver> {
        match self {
            Engine::Arap { solver, .. } => Some(solver),
            Engine::Poisson { .. } | Engine::Subspace { .. } => None,
        }
    }

    /// Heap bytes of this instance's own per-frame data.
    pub(super) fn heap_bytes(&self) -> usize {
        match self {
            Engine::Arap {
                targets, workspace, ..
            } => workspace.heap_bytes() + targets.as_slice().len() * 24,
            Engine::Poisson {
                transforms,
                rotations,
                workspace,
                ..
            } => {
                transforms.len() * std::mem::size_of::<HandleTransform>()
                    + rotations.len() * std::mem::size_of::<DMat3>()
                    + workspace.heap_bytes()
            }
            Engine::Subspace {
                targets,
                transforms,
                ..
            } => targets.as_slice().len() * 24 + transforms.len() * std::mem::size_of::<Affine3A>(),
        }
    }
}

/// Whether two handle transforms are the same placement, up to the rounding of the transform
/// chain that computes them (a handle under a joint of a skeleton in motion comes out a few ulps
/// different every frame while it holds still relative to the joint).
pub(super) fn same_placement(a: &Affine3A, b: &Affine3A) -> bool {
    // a hundred-thousandth: far below what shows, far above the rounding of a joint chain
    const EPSILON: f32 = 1e-5;
    let scale = 1.0 + a.translation.abs().max_element();
    a.matrix3.abs_diff_eq(b.matrix3, EPSILON)
        && a.translation.abs_diff_eq(b.translation, EPSILON * scale)
}

/// `Ok` when the subspace's weights sum to 1 at every vertex (to 1e-3): linear blend skinning on
/// the GPU plays `Σ w_j T_j p`, which is the solver's `p + Σ w_j (T_j p − p)` only there.
fn check_partition_of_unity(solver: &SubspaceSolver) -> Result<(), DeformableError> {
    let subspace = solver.subspace();
    for vertex in 0..subspace.vertex_count() {
        let sum: f64 = subspace.weights(vertex).iter().map(|&(_, w)| w).sum();
        let off = (sum - 1.0).abs();
        if off.is_nan() || off > 1e-3 || subspace.weights(vertex).len() > SKIN_INFLUENCES {
            return Err(DeformableError::SubspaceWeights { vertex, sum });
        }
    }
    Ok(())
}

/// An iterative engine's frame: no solve while its shape is settled; otherwise `solve`'s
/// (stop, energy, iterations), the shape settled when it converged.
fn iterate(
    settled: &mut bool,
    energy: &mut f64,
    solve: impl FnOnce() -> Result<(StopReason, f64, usize), DeformableError>,
) -> Result<FrameSolve, DeformableError> {
    if *settled {
        return Ok(FrameSolve {
            energy: *energy,
            iterations: 0,
        });
    }
    let (stop, e, iterations) = solve()?;
    *settled = matches!(stop, StopReason::Converged | StopReason::AtMinimum);
    *energy = e;
    Ok(FrameSolve {
        energy: e,
        iterations,
    })
}

/// `Ok` when every position is finite.
fn finite(positions: &[Vec3]) -> Result<(), DeformableError> {
    match positions.iter().position(|p| !p.is_finite()) {
        Some(vertex) => Err(DeformableError::NonFiniteShape { vertex }),
        None => Ok(()),
    }
}

/// The core's per-frame parameters for one deformable's settings: iteration counts above the
/// core's maximum are clamped to it, and a budget that is not a finite, non-negative number of
/// milliseconds (or too long for a `Duration`, such as `Some(f32::MAX)`) is no budget at all.
pub(super) fn params_of(d: &Deformable, parallel: bool) -> ArapParams {
    let s = match &d.method {
        DeformMethod::Arap(s) => s,
        DeformMethod::Subspace(s) => {
            return ArapParams {
                max_iterations: (s.iterations_per_frame as usize).min(ArapParams::MAX_ITERATIONS),
                tolerance: s.tolerance as f64,
                ..Default::default()
            };
        }
        DeformMethod::Poisson => return ArapParams::default(),
    };
    ArapParams {
        max_iterations: (s.iterations_per_frame as usize).min(ArapParams::MAX_ITERATIONS),
        tolerance: s.tolerance as f64,
        acceleration: s.accelerate.then_some(Acceleration::DEFAULT),
        time_budget: crate::runtime::budget::time_budget(s.time_budget_ms),
        parallelism: if parallel {
            Parallelism::available()
        } else {
            Parallelism::Sequential
        },
        ..Default::default()
    }
}

/// A subspace solve's parameters from the per-frame ones [`params_of`] gives.
fn subspace_params(params: &ArapParams) -> SubspaceParams {
    SubspaceParams {
        max_iterations: params.max_iterations,
        tolerance: params.tolerance,
    }
}

pub(super) fn energy_of(e: DeformEnergy) -> ArapEnergy {
    match e {
        DeformEnergy::Spokes => ArapEnergy::Spokes,
        DeformEnergy::SpokesAndRims => ArapEnergy::SpokesAndRims,
        DeformEnergy::SmoothRotations { alpha } => ArapEnergy::SmoothRotations {
            alpha: alpha as f64,
        },
    }
}

/// Precomputes the operators of one method on the welded mesh (on the async pool).
pub(super) fn build_operators(
    welded: &WeldedMesh,
    d: &Deformable,
) -> Result<Operators, DeformableError> {
    Ok(match d.method {
        DeformMethod::Arap(s) => {
            let options = ArapOptions {
                energy: energy_of(s.energy),
                ..Default::default()
            };
            Operators::Arap(Arc::new(ArapOperators::new(welded.mesh(), options)?))
        }
        DeformMethod::Poisson => Operators::Poisson(Arc::new(PoissonOperator::new(welded.mesh())?)),
        DeformMethod::Subspace(s) => Operators::Subspace(Arc::new(SubspaceOperators {
            arap: Arc::new(ArapOperators::new(welded.mesh(), ArapOptions::default())?),
            settings: CoreSubspaceSettings {
                functions: s.functions as usize,
                clusters: s.clusters as usize,
                seed: s.seed,
                max_influences: SKIN_INFLUENCES,
                ..Default::default()
            },
        })),
    })
}

/// The solver of one handle layout (on the async pool): for ARAP, through the factor of the
/// solver in use (`current`) where the layout holds or frees a few vertices against the set that
/// factor was computed for ([`ArapSolver::with_handles`], no factorization), otherwise
/// factorized.
pub(super) fn build_solver(
    ops: &Operators,
    welded: &WeldedMesh,
    handles: &[CoreHandle],
    current: Option<&SharedSolver>,
) -> Result<SharedSolver, DeformableError> {
    match ops {
        Operators::Arap(ops) => Ok(SharedSolver::Arap(Arc::new(match current {
            Some(SharedSolver::Arap(current)) if Arc::ptr_eq(current.operators(), ops) => {
                current.with_handles(handles, Parallelism::Sequential)?
            }
            _ => ArapSolver::new(ops.clone(), handles, Parallelism::Sequential)?,
        }))),
        Operators::Poisson(ops) => {
            let mut regions: Vec<Vec<u32>> = handles.iter().map(|h| h.vertices.clone()).collect();
            // components no handle reaches stay at rest, as with ARAP
            let rest = ops.components_without(regions.iter().flatten().copied());
            if !rest.is_empty() {
                regions.push(rest);
            }
            Ok(SharedSolver::Poisson(Arc::new(
                BoundaryDeformer::with_operator(
                    ops.clone(),
                    welded.mesh(),
                    &regions,
                    Parallelism::Sequential,
                )?,
            )))
        }
        Operators::Subspace(ops) => {
            let solver = SubspaceSolver::for_handles(
                welded.mesh(),
                ops.arap.clone(),
                handles,
                &ops.settings,
            )?;
            check_partition_of_unity(&solver)?;
            Ok(SharedSolver::Subspace(Arc::new(solver)))
        }
    }
}
