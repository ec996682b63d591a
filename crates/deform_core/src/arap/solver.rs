//! Per-handle-set and per-frame ARAP: [`ArapSolver`], built once per handle set, and its solve.
//!
//! What it is built from, one file each beside this one: the handle set's vertex roles and
//! layout (`layout`), the factorized system and the corrections through it (`factored`). The
//! steps of a solve, also one file each: the handle targets (`targets`), the per-instance
//! workspace (`workspace`), the local step (`local_step`: rotations fitted per vertex); the
//! global step (the back-substitution of the constrained Laplacian) and the iteration loop with
//! its accelerators are here.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use glam::{DMat3, DVec3, Vec3};
use rayon::prelude::*;

use super::factored::{Changes, FactoredSystem, MOST_CHANGED};
use super::layout::{HandleLayout, Role, assign_roles, handle_set};
use super::local_step::{chunks_energy, local_step, refit_chunks};
use super::operators::ArapOperators;
use super::targets::HandleTargets;
use super::workspace::{AccelState, ArapWorkspace, ScratchRows, SolveScratch};
use super::{ArapError, ArapParams, Handle, InitialGuess};
use crate::linalg::dot;
use crate::linalg::{ChangedRows, Parallelism, flat3, flat3_mut};
use crate::rotation::{LANES, fit_rotation};

pub(super) static NEXT_SOLVER_ID: AtomicU64 = AtomicU64::new(1);

/// The per-handle-set ARAP solver: which vertices are held and how, and the numeric Cholesky
/// factor of the constrained system. Build it when the handle set changes (not when targets
/// move), then call [`solve`](Self::solve) every frame.
///
/// `&self` methods only: one solver can serve many instances, each with its own
/// [`ArapWorkspace`] and [`HandleTargets`].
#[derive(Debug)]
pub struct ArapSolver {
    id: u64,
    ops: Arc<ArapOperators>,
    /// The handle set, as the solve reads it (shared with the factor's own solver when it is the
    /// set the factor was computed for).
    layout: Arc<HandleLayout>,
    /// The factorized system: this handle set's own, or that of the solver it was made from
    /// ([`with_handles`](Self::with_handles)), shared with it.
    system: Arc<FactoredSystem>,
    /// How this handle set differs from the one `system` was factorized for (not at all when
    /// the system is its own).
    changes: Changes,
}

impl ArapSolver {
    /// Validates `handles` against the operators' mesh and factorizes the constrained system.
    /// `par` is used for the numeric factorization only.
    pub fn new(
        ops: Arc<ArapOperators>,
        handles: &[Handle],
        par: Parallelism,
    ) -> Result<Self, ArapError> {
        let (roles, offsets) = assign_roles(&ops, handles)?;
        Self::factorized(ops, handles, roles, offsets, par)
    }

    /// A solver for another handle set on the same operators, built cheaply where it can be.
    ///
    /// When `handles` differ from the set this solver's factor was computed for by a few
    /// vertices held or freed (a handle added to the set, or one taken away, or both), and
    /// leave the soft handles on the vertices both keep free as they are, the new solver shares
    /// this one's factor: the vertices it holds that the factor has free, and those it frees
    /// that the factor holds, are taken up by an exact correction of each back-substitution (the
    /// Schur complements of the bordered system on them), with no factorization
    /// ([`held_through`](Self::held_through), with up to 256 vertices so). Its setup costs
    /// a small fraction of a factorization, and each solve then reads up to an eighth more of
    /// the factor (docs/benchmarks.md has the measurements); its result is that of [`new`](Self::new), up
    /// to round-off. Otherwise this factorizes as [`new`](Self::new) does (with `par`).
    pub fn with_handles(&self, handles: &[Handle], par: Parallelism) -> Result<Self, ArapError> {
        if let Some(own) = self.factor_own(handles) {
            return Ok(own);
        }
        let (roles, offsets) = assign_roles(&self.ops, handles)?;
        Ok(match self.system.changes(&self.ops, &roles, MOST_CHANGED) {
            Some(changes) => self.through_factor(handles, offsets, &roles, changes),
            None => Self::factorized(self.ops.clone(), handles, roles, offsets, par)?,
        })
    }

    /// The solver for `handles` through this solver's factor, with no factorization, as
    /// [`with_handles`](Self::with_handles) makes it where it can; `None` where it cannot: when
    /// `handles` change a soft handle on a vertex the factor keeps free, when they hold or free
    /// more than `most` vertices (at most 256) against the factor's set, or when the correction
    /// for them would read more than an eighth of the factor's values per solve (or round-off
    /// makes it fail). Past the mesh's own passes, its
    /// setup is one pass over the factor's columns on the paths to the root of the elimination
    /// tree of the vertices held and of the freed vertices' neighbours. The set the factor was computed for,
    /// in the order it was given, takes none of that: its layout is the factor's own.
    pub fn held_through(&self, handles: &[Handle], most: usize) -> Result<Option<Self>, ArapError> {
        if let Some(own) = self.factor_own(handles) {
            return Ok(Some(own));
        }
        let (roles, offsets) = assign_roles(&self.ops, handles)?;
        Ok(self
            .system
            .changes(&self.ops, &roles, most)
            .map(|changes| self.through_factor(handles, offsets, &roles, changes)))
    }

    /// The solver of a handle set whose vertices have `roles`, factorized for it.
    fn factorized(
        ops: Arc<ArapOperators>,
        handles: &[Handle],
        roles: Vec<Role>,
        offsets: Vec<usize>,
        par: Parallelism,
    ) -> Result<Self, ArapError> {
        let layout = Arc::new(HandleLayout::new(&ops, handles, offsets, &roles));
        let system = Arc::new(FactoredSystem::new(&ops, roles, layout.clone(), par)?);
        Ok(Self::on(ops, layout, system))
    }

    /// The solver of `layout` on `system`, its own: with no correction.
    fn on(ops: Arc<ArapOperators>, layout: Arc<HandleLayout>, system: Arc<FactoredSystem>) -> Self {
        let changes = Changes {
            rows: ChangedRows::default(),
            freed: Vec::new(),
            couplings: system.couplings.clone(),
            freed_entries: Vec::new(),
        };
        Self {
            id: NEXT_SOLVER_ID.fetch_add(1, Ordering::Relaxed),
            ops,
            layout,
            system,
            changes,
        }
    }

    /// When `handles` are the set this solver's factor was computed for, in the order it was
    /// given: their solver on that factor, with its own layout (no pass over the mesh).
    fn factor_own(&self, handles: &[Handle]) -> Option<Self> {
        (handles == self.system.layout.handles.as_slice()).then(|| {
            Self::on(
                self.ops.clone(),
                self.system.layout.clone(),
                self.system.clone(),
            )
        })
    }

    /// The solver of a handle set whose vertices have `roles`, through this solver's factor with
    /// `changes` (from `FactoredSystem::changes`).
    fn through_factor(
        &self,
        handles: &[Handle],
        offsets: Vec<usize>,
        roles: &[Role],
        changes: Changes,
    ) -> Self {
        Self {
            id: NEXT_SOLVER_ID.fetch_add(1, Ordering::Relaxed),
            ops: self.ops.clone(),
            layout: Arc::new(HandleLayout::new(&self.ops, handles, offsets, roles)),
            system: self.system.clone(),
            changes,
        }
    }

    /// Makes `ws`, a workspace of another solver on the same operators (the one this solver was
    /// made from by [`held_through`](Self::held_through), say), this solver's: its last result,
    /// rotations and fit carry over, as [`ArapWorkspace::take_warm_start`] would carry them to a
    /// new workspace, without writing a new one's buffers. Allocates only where this solver
    /// needs more room (its held regions, the rows of its correction, a factor of another
    /// size). Returns false, changing nothing, for a workspace of other operators.
    pub fn adopt_workspace(&self, ws: &mut ArapWorkspace) -> bool {
        ws.adopt(
            self.id,
            self.ops.id,
            self.layout.region_count,
            self.scratch_rows(),
        )
    }

    /// The rows of a solve's scratch: the factor's, those its halves share, and the
    /// correction's, with the freed vertices'.
    fn scratch_rows(&self) -> ScratchRows {
        ScratchRows {
            factor: self.system.factor.dim(),
            top: self.system.factor.top_rows(),
            changed: self.changes.rows.scratch_rows(),
            freed: self.changes.freed.len(),
        }
    }

    /// The per-topology operators.
    pub fn operators(&self) -> &Arc<ArapOperators> {
        &self.ops
    }

    /// The handles this solver was built with.
    pub fn handles(&self) -> &[Handle] {
        &self.layout.handles
    }

    /// Number of vertices held at rest because their component has no handle.
    pub fn pinned_vertex_count(&self) -> usize {
        self.layout.pinned_count
    }

    /// Number of values in the Cholesky factor of the free vertices' block (its fill).
    pub fn factor_nnz(&self) -> usize {
        self.system.factor.nnz()
    }

    /// Bytes of the numeric factor (shared by every instance using this solver, and by the
    /// solvers made from it by [`with_handles`](Self::with_handles)), with this handle set's
    /// correction for the vertices it holds or frees after factorization (its arrays, and its
    /// own right-hand-side couplings and matrix entries where it frees vertices).
    pub fn factor_bytes(&self) -> usize {
        let changes = &self.changes;
        let own_couplings = if Arc::ptr_eq(&changes.couplings, &self.system.couplings) {
            0
        } else {
            changes.couplings.len()
        };
        let entry = std::mem::size_of::<(u32, u32, f64)>();
        self.system.factor.value_bytes()
            + changes.rows.bytes()
            + (own_couplings + changes.freed_entries.len()) * entry
            + changes.freed.len() * 4
    }

    /// Vertices this solver holds through a correction of the factor it shares rather than in
    /// the factor itself ([`with_handles`](Self::with_handles)); 0 for a solver with a factor of
    /// its own.
    pub fn held_after_factorization(&self) -> usize {
        self.changes.rows.held()
    }

    /// Vertices this solver leaves free that the factor it shares holds, taken up through a
    /// correction of it ([`with_handles`](Self::with_handles)); 0 for a solver with a factor of
    /// its own.
    pub fn freed_after_factorization(&self) -> usize {
        self.changes.rows.freed()
    }

    /// How full this solver's correction is, from 0 (a solver on its own factor) to 1 (its
    /// limits): the larger of the vertices it holds and frees through the correction over the
    /// 256 a correction takes at most, and of the values the correction reads per solve over the
    /// eighth of the factor's values it may read. A change of handles whose correction would go
    /// past 1 is factorized ([`with_handles`](Self::with_handles)), so a solver near 1 leaves
    /// little room for the next: factorizing its handle set for itself ([`new`](Self::new))
    /// gives it back.
    pub fn correction_load(&self) -> f64 {
        let rows = &self.changes.rows;
        let changed = (rows.held() + rows.freed()) as f64 / MOST_CHANGED as f64;
        let most_values = self.system.most_correction_values().max(1);
        changed.max(rows.values() as f64 / most_values as f64)
    }

    /// Whether `handles` are, as a set of vertices each with its constraint (in any order, split
    /// into handles in any way), the handle set this solver's factor was computed for, so that
    /// [`held_through`](Self::held_through) makes their solver with no correction at all. Reads
    /// the handles alone, not the mesh.
    pub fn is_factored_for(&self, handles: &[Handle]) -> bool {
        let count: usize = handles.iter().map(|h| h.vertices.len()).sum();
        let own = &self.system.layout.handles;
        count == own.iter().map(|h| h.vertices.len()).sum::<usize>()
            && handle_set(handles) == handle_set(own)
    }

    /// Whether this solver and `other` solve through the same numeric factor (one was made from
    /// the other, or both from a third, by [`with_handles`](Self::with_handles)).
    pub fn shares_factor_with(&self, other: &ArapSolver) -> bool {
        Arc::ptr_eq(&self.system, &other.system)
    }

    /// Targets at the handles' rest positions, to be moved each frame.
    pub fn targets(&self) -> HandleTargets {
        HandleTargets::at_rest(
            self.id,
            &self.layout.handles,
            self.layout.offsets.clone(),
            &self.ops.rest,
        )
    }

    /// A workspace for [`solve`](Self::solve): every buffer a solve needs, allocated once.
    pub fn workspace(&self, params: &ArapParams) -> ArapWorkspace {
        ArapWorkspace::new(
            self.id,
            self.ops.id,
            self.ops.vertex_count(),
            self.layout.region_count,
            self.scratch_rows(),
            params,
        )
    }

    /// Runs local/global iterations from the caller's `positions` (#V, in/out: the warm start on
    /// entry, the result on return). Handle vertices, hard and soft, are first moved to their
    /// targets (so the first local step sees the start shape with the handles moved, as libigl
    /// does); vertices of components without handles are put back at rest.
    ///
    /// Allocates nothing when `ws` was made by [`workspace`](Self::workspace) with the same
    /// parallelism, acceleration and at least as many iterations. On error, `positions` is untouched.
    ///
    /// With parallelism, called from outside the rayon pool, the solve runs on one of the pool's
    /// threads while the caller waits (so that its parallel steps share their work directly,
    /// with no hand-off between the caller's thread and the pool's).
    pub fn solve(
        &self,
        targets: &HandleTargets,
        positions: &mut [Vec3],
        ws: &mut ArapWorkspace,
        params: &ArapParams,
    ) -> Result<SolveReport, ArapError> {
        if params.parallelism.is_parallel() && rayon::current_thread_index().is_none() {
            // on one of the pool's threads, so that every parallel step of the solve hands its
            // work to the other threads directly rather than through the pool's queue
            return rayon::scope(|_| self.solve_here(targets, positions, ws, params));
        }
        self.solve_here(targets, positions, ws, params)
    }

    /// [`solve`](Self::solve) on the calling thread.
    fn solve_here(
        &self,
        targets: &HandleTargets,
        positions: &mut [Vec3],
        ws: &mut ArapWorkspace,
        params: &ArapParams,
    ) -> Result<SolveReport, ArapError> {
        let start = Instant::now();
        let n = self.ops.vertex_count();
        if params.max_iterations > ArapParams::MAX_ITERATIONS {
            return Err(ArapError::TooManyIterations(params.max_iterations));
        }
        if targets.solver_id != self.id {
            return Err(ArapError::ForeignBuffer("handle targets"));
        }
        if ws.solver_id != self.id {
            return Err(ArapError::ForeignBuffer("workspace"));
        }
        if positions.len() != n {
            return Err(ArapError::LengthMismatch {
                what: "positions",
                expected: n,
                found: positions.len(),
            });
        }
        if let Some(vertex) = positions.iter().position(|p| !p.is_finite()) {
            return Err(ArapError::NonFinitePosition { vertex });
        }
        for (h, handle) in self.layout.handles.iter().enumerate() {
            let t = &targets.targets[self.layout.offsets[h]..self.layout.offsets[h + 1]];
            if let Some(k) = t.iter().position(|p| !p.is_finite()) {
                return Err(ArapError::NonFiniteTarget {
                    handle: h,
                    vertex: handle.vertices[k],
                    target: t[k].to_array(),
                });
            }
        }
        ws.ensure(params);

        let t = &targets.targets;
        ws.energies.clear();
        ws.seconds.clear();
        ws.accel.clear();
        let par = params.parallelism;

        // the start, its rotations and its energy
        let mut energy = self.start(positions, t, ws, par);
        ws.energies.push(energy);
        let mut report = SolveReport {
            iterations: 0,
            initial_energy: energy,
            energy,
            stop: StopReason::MaxIterations,
            accelerated_steps: 0,
            rejected_steps: 0,
        };
        if energy.abs() <= f64::MIN_POSITIVE {
            report.stop = StopReason::AtMinimum;
        }
        if params.initial_guess == InitialGuess::PropagatedRotations
            && report.stop != StopReason::AtMinimum
            && params.max_iterations > 0
            && !self.layout.held.is_empty()
        {
            let clock = Instant::now();
            energy = self.propagated_iteration(ws, t, par);
            report.iterations += 1;
            ws.energies.push(energy);
            ws.seconds.push(clock.elapsed().as_secs_f64());
        }
        let lbfgs = matches!(ws.accel, AccelState::Lbfgs(_));
        if lbfgs && report.stop != StopReason::AtMinimum {
            // gradient (over 2κ) at the start
            self.assemble_rhs(&ws.rot, &ws.x, t, &mut ws.rhs, par);
            self.residual(&ws.x, &ws.rhs, &mut ws.f);
        }
        while report.stop != StopReason::AtMinimum && report.iterations < params.max_iterations {
            let clock = Instant::now();
            let next_energy = if lbfgs {
                self.lbfgs_iteration(ws, t, energy, &mut report, par)
            } else {
                self.fixed_point_iteration(ws, t, energy, &mut report, par)
            };
            report.iterations += 1;
            let previous = energy;
            energy = next_energy;
            ws.energies.push(energy);
            ws.seconds.push(clock.elapsed().as_secs_f64());
            if energy.abs() <= f64::MIN_POSITIVE {
                report.stop = StopReason::AtMinimum;
            } else if params.tolerance > 0.0
                && (previous - energy) <= params.tolerance * previous.abs()
            {
                report.stop = StopReason::Converged;
                break;
            } else if params
                .time_budget
                .is_some_and(|budget| start.elapsed() + clock.elapsed() > budget)
            {
                report.stop = StopReason::TimeBudget;
                break;
            }
            if lbfgs && report.iterations < params.max_iterations {
                // gradient at the new point, and the curvature pair
                self.assemble_rhs(&ws.rot, &ws.x, t, &mut ws.rhs, par);
                std::mem::swap(&mut ws.f, &mut ws.g);
                self.residual(&ws.x, &ws.rhs, &mut ws.f);
                if let AccelState::Lbfgs(state) = &mut ws.accel {
                    state.push(flat(&ws.x), flat(&ws.cand), flat(&ws.f), flat(&ws.g));
                }
            }
        }
        report.energy = energy;
        for (p, x) in positions.iter_mut().zip(&ws.x) {
            *p = x.as_vec3();
        }
        // `ws.rot` is fitted to `ws.x`, for the next solve's start
        ws.fitted = Some(energy - self.soft_energy(&ws.x, t));
        ws.solved = true;
        Ok(report)
    }

    /// A solve's start: `positions` with the held and soft vertices at their targets into `ws.x`,
    /// the rotations fitted to it into `ws.rot`, and its energy.
    ///
    /// When the positions are the last solve's result (as a frame after frame passes them) and
    /// the energy is not smooth rotations, only the rotations that the moved held and soft
    /// vertices reach are refitted, and the energy is the last one updated for them; the iterate
    /// keeps its double precision.
    fn start(
        &self,
        positions: &[Vec3],
        t: &[Vec3],
        ws: &mut ArapWorkspace,
        par: Parallelism,
    ) -> f64 {
        if let Some(last) = ws.fitted.take()
            && self.ops.smooth_weight == 0.0
            && positions.iter().zip(&ws.x).all(|(p, x)| *p == x.as_vec3())
            && self.moved_chunks(t, ws)
        {
            let before = chunks_energy(&self.ops, &ws.x, &ws.rot, &ws.chunks);
            for (v, slot) in self.held() {
                ws.x[v as usize] = self.target(t, slot, v);
            }
            let after = refit_chunks(&self.ops, &ws.x, &mut ws.rot, &ws.chunks);
            return last - before + after + self.soft_energy(&ws.x, t);
        }
        // hard vertices start at their targets; soft ones at theirs too on a cold start, but
        // where the last solve left them when this one goes on from its result (snapped every
        // frame, a soft handle would start its region over, and never settle)
        let warm = ws.solved && positions.iter().zip(&ws.x).all(|(p, x)| *p == x.as_vec3());
        for (x, p) in ws.x.iter_mut().zip(positions) {
            *x = p.as_dvec3();
        }
        for (v, slot) in self.held() {
            ws.x[v as usize] = self.target(t, slot, v);
        }
        if !warm {
            for &(v, slot, _) in &self.layout.soft {
                ws.x[v as usize] = self.target(t, slot, v);
            }
        }
        std::mem::swap(&mut ws.rot, &mut ws.rot_prev);
        self.fit_and_measure(&ws.x, &ws.rot_prev, &mut ws.rot, t, par)
    }

    /// The hard vertices with their target slots (`u32::MAX`: pinned at rest).
    fn held(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.layout.held.iter().copied()
    }

    /// Where constrained vertex `v` with target slot `slot` goes.
    fn target(&self, t: &[Vec3], slot: u32, v: u32) -> DVec3 {
        if slot == u32::MAX {
            self.ops.rest[v as usize]
        } else {
            t[slot as usize].as_dvec3()
        }
    }

    /// The chunks of the local step whose covariances read a constrained vertex that `t` moves
    /// from `ws.x`, into `ws.chunks`; false, stopping early, once they are more than a quarter of
    /// all (a full fit then costs about as much).
    fn moved_chunks(&self, t: &[Vec3], ws: &mut ArapWorkspace) -> bool {
        let most = ws.rot.len().div_ceil(LANES) / 4;
        let (marks, chunks) = (&mut ws.chunk_marks, &mut ws.chunks);
        chunks.clear();
        let mut few = true;
        for (v, slot) in self.held() {
            if self.target(t, slot, v) == ws.x[v as usize] {
                continue;
            }
            for &r in self.ops.readers.of(v as usize) {
                let k = r as usize / LANES;
                if !marks[k] {
                    marks[k] = true;
                    chunks.push(k as u32);
                }
            }
            if chunks.len() > most {
                few = false;
                break;
            }
        }
        for &k in chunks.iter() {
            marks[k as usize] = false;
        }
        few
    }

    /// The first iteration of [`InitialGuess::PropagatedRotations`]: each connected region of
    /// held vertices gets the rotation that best maps its rest positions onto its targets
    /// (Kabsch); those rotations are interpolated harmonically over the free vertices (the
    /// constrained Laplacian applied to each rotation column; soft vertices are pulled towards
    /// their own fitted rotations), projected to rotations, and one global step is taken with
    /// them. Falls back to a plain iteration when that would be better.
    fn propagated_iteration(&self, ws: &mut ArapWorkspace, t: &[Vec3], par: Parallelism) -> f64 {
        let rest = &self.ops.rest;
        // per-region Kabsch fit: centroids, then covariance
        let regions = &mut ws.regions;
        regions.fill((DVec3::ZERO, DVec3::ZERO, 0.0, DMat3::ZERO));
        for &(v, _) in &self.layout.held {
            let e = &mut regions[self.layout.vertex_region[v as usize] as usize];
            e.0 += ws.x[v as usize];
            e.1 += rest[v as usize];
            e.2 += 1.0;
        }
        for e in regions.iter_mut() {
            e.0 /= e.2;
            e.1 /= e.2;
        }
        for &(v, _) in &self.layout.held {
            let e = &mut regions[self.layout.vertex_region[v as usize] as usize];
            let d = ws.x[v as usize] - e.0;
            let p = rest[v as usize] - e.1;
            e.3 += DMat3::from_cols(d * p.x, d * p.y, d * p.z);
        }
        for e in regions.iter_mut() {
            e.3 = fit_rotation(e.3).0;
        }
        let boundary = |k: usize, v: u32| -> DVec3 {
            regions[self.layout.vertex_region[v as usize] as usize]
                .3
                .col(k)
        };
        for k in 0..3 {
            // column k of every rotation, by vertex in `ws.cand` (free until the global step)
            let column = &mut ws.cand;
            column.fill(DVec3::ZERO);
            for &(v, _, d) in &self.layout.soft {
                column[v as usize] = ws.rot[v as usize].col(k) * d;
            }
            for &(i, c, l) in self.changes.couplings.iter() {
                column[i as usize] -= boundary(k, c) * l;
            }
            for &(v, _) in &self.layout.held {
                column[v as usize] = boundary(k, v);
            }
            self.apply_inverse(column, &mut ws.scratch, par);
            for (r, c) in ws.rot_cand.iter_mut().zip(column.iter()) {
                *r.col_mut(k) = *c;
            }
        }
        let project = |r: &mut DMat3| *r = fit_rotation(*r).0;
        if par.is_parallel() {
            ws.rot_cand.par_iter_mut().for_each(project);
        } else {
            ws.rot_cand.iter_mut().for_each(project);
        }
        self.global_step(&ws.rot_cand, &ws.x, t, &mut ws.cand, &mut ws.scratch, par);
        let e = self.fit_and_measure(&ws.cand, &ws.rot, &mut ws.rot_trial, t, par);
        // compare with the plain iteration
        self.global_step(&ws.rot, &ws.x, t, &mut ws.g, &mut ws.scratch, par);
        let plain = self.fit_and_measure(&ws.g, &ws.rot, &mut ws.rot_cand, t, par);
        std::mem::swap(&mut ws.rot_prev, &mut ws.rot);
        if e < plain {
            std::mem::swap(&mut ws.x, &mut ws.cand);
            std::mem::swap(&mut ws.rot, &mut ws.rot_trial);
            e
        } else {
            std::mem::swap(&mut ws.x, &mut ws.g);
            std::mem::swap(&mut ws.rot, &mut ws.rot_cand);
            plain
        }
    }

    /// A plain local/global iteration, or an Anderson-accelerated one. Returns the new energy;
    /// `ws.x` and `ws.rot` hold the new iterate and its rotations.
    fn fixed_point_iteration(
        &self,
        ws: &mut ArapWorkspace,
        t: &[Vec3],
        energy: f64,
        report: &mut SolveReport,
        par: Parallelism,
    ) -> f64 {
        // g = G(x): global step with the rotations of x
        self.global_step(&ws.rot, &ws.x, t, &mut ws.g, &mut ws.scratch, par);
        if let AccelState::Anderson(aa) = &mut ws.accel {
            for ((f, g), x) in ws.f.iter_mut().zip(&ws.g).zip(&ws.x) {
                *f = *g - *x;
            }
            aa.push(flat(&ws.f), flat(&ws.g));
            if aa.extrapolate(flat(&ws.f), flat(&ws.g), flat_mut(&mut ws.cand)) {
                for &(v, _) in &self.layout.held {
                    ws.cand[v as usize] = ws.g[v as usize];
                }
                let e = self.fit_and_measure(&ws.cand, &ws.rot, &mut ws.rot_cand, t, par);
                if e <= energy {
                    std::mem::swap(&mut ws.x, &mut ws.cand);
                    std::mem::swap(&mut ws.rot_prev, &mut ws.rot);
                    std::mem::swap(&mut ws.rot, &mut ws.rot_cand);
                    report.accelerated_steps += 1;
                    return e;
                }
                report.rejected_steps += 1;
                aa.restart();
            }
        }
        std::mem::swap(&mut ws.x, &mut ws.g);
        std::mem::swap(&mut ws.rot, &mut ws.rot_prev);
        self.fit_and_measure(&ws.x, &ws.rot_prev, &mut ws.rot, t, par)
    }

    /// One L-BFGS iteration from `ws.x` with gradient/2κ `ws.f`. Leaves the old iterate in
    /// `ws.cand`, the new one in `ws.x` with its rotations in `ws.rot`, and returns its energy.
    fn lbfgs_iteration(
        &self,
        ws: &mut ArapWorkspace,
        t: &[Vec3],
        energy: f64,
        report: &mut SolveReport,
        par: Parallelism,
    ) -> f64 {
        let AccelState::Lbfgs(state) = &mut ws.accel else {
            unreachable!("checked by the caller")
        };
        // direction d = -H r, into ws.g
        ws.g.copy_from_slice(&ws.f);
        state.first_loop(flat_mut(&mut ws.g));
        self.apply_inverse(&mut ws.g, &mut ws.scratch, par);
        state.second_loop(flat_mut(&mut ws.g));
        let mut slope = -dot(flat(&ws.f), flat(&ws.g));
        let quasi_newton = state.len() > 0;
        if slope >= 0.0 || !slope.is_finite() {
            // not a descent direction: forget the memory, take the local/global step
            state.clear();
            ws.g.copy_from_slice(&ws.f);
            self.apply_inverse(&mut ws.g, &mut ws.scratch, par);
            slope = -dot(flat(&ws.f), flat(&ws.g));
        }
        let kappa = self.ops.kappa;
        let mut step = 1.0;
        for attempt in 0..12 {
            for ((c, x), d) in ws.cand.iter_mut().zip(&ws.x).zip(&ws.g) {
                *c = *x - *d * step;
            }
            let e = self.fit_and_measure(&ws.cand, &ws.rot, &mut ws.rot_cand, t, par);
            // Armijo on E(x - step·d), dE/dstep = 2κ slope
            let plain_step = attempt == 0 && !quasi_newton;
            if e <= energy + 1e-4 * step * 2.0 * kappa * slope || (plain_step && e <= energy) {
                if quasi_newton {
                    report.accelerated_steps += 1;
                }
                let mut best = e;
                if attempt == 0 {
                    // the full step was accepted: try longer ones while they keep improving
                    for _ in 0..3 {
                        step *= 2.0;
                        for ((c, x), d) in ws.trial.iter_mut().zip(&ws.x).zip(&ws.g) {
                            *c = *x - *d * step;
                        }
                        let e2 =
                            self.fit_and_measure(&ws.trial, &ws.rot, &mut ws.rot_trial, t, par);
                        if e2 < best {
                            best = e2;
                            std::mem::swap(&mut ws.cand, &mut ws.trial);
                            std::mem::swap(&mut ws.rot_cand, &mut ws.rot_trial);
                        } else {
                            break;
                        }
                    }
                }
                std::mem::swap(&mut ws.x, &mut ws.cand);
                std::mem::swap(&mut ws.rot_prev, &mut ws.rot);
                std::mem::swap(&mut ws.rot, &mut ws.rot_cand);
                return best;
            }
            report.rejected_steps += 1;
            step *= 0.5;
        }
        // the line search failed (round-off near a minimum): stay, and restart the memory
        state.clear();
        ws.cand.copy_from_slice(&ws.x);
        energy
    }

    /// `r = A x − rhs` (the gradient over 2κ) on every row; zero on held rows.
    fn residual(&self, x: &[DVec3], rhs: &[DVec3], r: &mut [DVec3]) {
        r.fill(DVec3::ZERO);
        let pattern = &self.ops.pattern;
        pattern.symmetric_mul_add(&self.system.values, flat3(x), flat3_mut(r));
        // the freed vertices' rows and columns, identity rows in the factor's matrix
        for &v in &self.changes.freed {
            r[v as usize] = DVec3::ZERO;
        }
        for &(i, j, l) in &self.changes.freed_entries {
            r[i as usize] += x[j as usize] * l;
        }
        for (ri, b) in r.iter_mut().zip(rhs) {
            *ri -= *b;
        }
        for &(v, _) in &self.layout.held {
            r[v as usize] = DVec3::ZERO;
        }
    }

    /// `v ← A⁻¹ v`: gathered into the scratch in the factor's order (the freed vertices beside
    /// it), substituted, scattered back by vertex.
    fn apply_inverse(&self, v: &mut [DVec3], scratch: &mut SolveScratch, par: Parallelism) {
        let perm = self.system.factor.permutation();
        let gather = |(y, &p): (&mut [f64; 3], &u32)| *y = v[p as usize].to_array();
        if par.is_parallel() {
            scratch.three.par_iter_mut().zip(perm).for_each(gather);
        } else {
            scratch.three.iter_mut().zip(perm).for_each(gather);
        }
        scratch
            .freed
            .iter_mut()
            .zip(&self.changes.freed)
            .for_each(gather);
        self.substitute(scratch, par);
        self.scatter(&scratch.three, v);
        for (y, &p) in scratch.freed.iter().zip(&self.changes.freed) {
            v[p as usize] = DVec3::from_array(*y);
        }
    }

    /// The back-substitution on the scratch's rows (in the factor's order, three columns
    /// interleaved, solved in one pass over the factor, with the correction for the vertices held
    /// or freed after factorization between its forward and backward halves); with parallelism,
    /// each half of the factor on its own thread ([`CholeskyFactor::solve_permuted_parallel`](crate::linalg::CholeskyFactor::solve_permuted_parallel)).
    fn substitute(&self, scratch: &mut SolveScratch, par: Parallelism) {
        self.changes.rows.solve_permuted(
            &self.system.factor,
            &mut scratch.three,
            &mut scratch.freed,
            &mut scratch.top,
            &mut scratch.changed,
            par.is_parallel(),
        );
    }

    /// Rows in the factor's order into `out`, by vertex.
    fn scatter(&self, rows: &[[f64; 3]], out: &mut [DVec3]) {
        for (y, &p) in rows.iter().zip(self.system.factor.permutation()) {
            out[p as usize] = DVec3::from_array(*y);
        }
    }

    /// The local step at `x` (rotations into `rot`, warm-started from `prev`) and the total energy
    /// of `x`: ARAP with those rotations plus the soft handles' penalty.
    fn fit_and_measure(
        &self,
        x: &[DVec3],
        prev: &[DMat3],
        rot: &mut [DMat3],
        t: &[Vec3],
        par: Parallelism,
    ) -> f64 {
        local_step(&self.ops, x, prev, rot, par) + self.soft_energy(x, t)
    }

    /// `Σ_soft κ d ‖x − t‖²`.
    fn soft_energy(&self, x: &[DVec3], t: &[Vec3]) -> f64 {
        self.layout
            .soft
            .iter()
            .map(|&(v, slot, d)| {
                self.ops.kappa * d * (x[v as usize] - t[slot as usize].as_dvec3()).length_squared()
            })
            .sum()
    }

    /// Row `i` of `b(R)`, the rotations' part of the global step's right-hand side.
    fn rotation_term(&self, rot: &[DMat3], i: usize) -> DVec3 {
        let ops = &*self.ops;
        let mut b = rot[i] * ops.rhs_self[i];
        for term in ops.rhs.of(i) {
            let mut r = rot[term.o1 as usize];
            if term.o2 != u32::MAX {
                r += rot[term.o2 as usize];
            }
            b += r * term.g;
        }
        b
    }

    /// The global step for rotations `rot` into `out`: the right-hand side assembled there,
    /// then solved in place.
    fn global_step(
        &self,
        rot: &[DMat3],
        x: &[DVec3],
        t: &[Vec3],
        out: &mut [DVec3],
        scratch: &mut SolveScratch,
        par: Parallelism,
    ) {
        self.assemble_rhs(rot, x, t, out, par);
        self.apply_inverse(out, scratch, par);
    }

    /// The global step's right-hand side for rotations `rot`, by vertex into `rhs` (each
    /// vertex's stencil and rotations read in their own order): `b(R) + D t − L_fc x_c` on free
    /// rows, `x_c` on held rows.
    fn assemble_rhs(
        &self,
        rot: &[DMat3],
        x: &[DVec3],
        t: &[Vec3],
        rhs: &mut [DVec3],
        par: Parallelism,
    ) {
        let term = |(i, b): (usize, &mut DVec3)| *b = self.rotation_term(rot, i);
        if par.is_parallel() {
            rhs.par_iter_mut().enumerate().for_each(term);
        } else {
            rhs.iter_mut().enumerate().for_each(term);
        }
        for &(v, slot, d) in &self.layout.soft {
            rhs[v as usize] += t[slot as usize].as_dvec3() * d;
        }
        for &(i, c, l) in self.changes.couplings.iter() {
            rhs[i as usize] -= x[c as usize] * l;
        }
        for &(v, _) in &self.layout.held {
            rhs[v as usize] = x[v as usize];
        }
    }
}

fn flat(v: &[DVec3]) -> &[f64] {
    // SAFETY: DVec3 is #[repr(C)] { x: f64, y: f64, z: f64 } with no padding.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<f64>(), v.len() * 3) }
}

fn flat_mut(v: &mut [DVec3]) -> &mut [f64] {
    // SAFETY: as in `flat`.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<f64>(), v.len() * 3) }
}

/// Why a solve stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The relative energy decrease fell below the tolerance.
    Converged,
    /// The iteration budget was used up.
    MaxIterations,
    /// The energy is zero: the shape is already a minimum (for example handles at rest).
    AtMinimum,
    /// [`ArapParams::time_budget`](super::ArapParams::time_budget) ran out.
    TimeBudget,
}

/// What a solve did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    /// Global steps taken.
    pub iterations: usize,
    /// Energy of the start shape (with the handles moved), before any iteration.
    pub initial_energy: f64,
    /// Energy of the returned shape.
    pub energy: f64,
    /// Why the solve stopped.
    pub stop: StopReason,
    /// Iterations whose Anderson step was accepted.
    pub accelerated_steps: usize,
    /// Iterations whose Anderson step would have raised the energy and was replaced.
    pub rejected_steps: usize,
}
