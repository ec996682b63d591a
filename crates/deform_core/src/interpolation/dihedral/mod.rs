//! Dihedral-angle and edge-length interpolation (Winkler et al. 2010), reconstructed with the
//! linear construction of Wang et al. 2012, as in the lecture.
//!
//! Per pose, every edge's length and every hinge's angle (the angle between the half-planes of
//! the two triangles around their shared edge, π when flat, in `[0, 2π)` and unwrapped against the
//! reference pose) are measured once. A blend then:
//!
//! 1. blends edge lengths and hinge angles with the weights (what they leave goes to the
//!    reference), so shapes interpolate in intrinsic, rotation-free quantities;
//! 2. builds each triangle in its own local frame from its three blended edge lengths, and each
//!    hinge's transition `R_ij = F_iᵀ F_j` between the frames of its two triangles from the
//!    blended angle;
//! 3. solves the frames: unknowns are the transposed frames `X_t = F_tᵀ`, energy
//!    `Σ_hinges w_h ‖R_ijᵀ X_i − X_j‖²`, one anchor triangle per connected component held. The
//!    matrix (a connection Laplacian: constant diagonal, `−w_h R_ij` off it) changes with the
//!    weights, so it is solved by conjugate gradients, warm-started from the previous blend's
//!    frames (extrapolated along the last step when the weights keep moving the same way) and
//!    preconditioned in the gauge of those frames: with `G_t` the previous frames,
//!    `G_iᵀ R_ij G_j ≈ I`, so the matrix in the rotated unknowns `G_t X_t` is nearly the scalar
//!    hinge-graph Laplacian (times the 3 × 3 identity), which never changes and is factorized once.
//!    A preconditioner application is a rotation per triangle and one scalar back-substitution with
//!    nine right-hand sides, in single precision (its factor's bytes are its cost) and, with
//!    [`DihedralParams::parallelism`], split over two threads. A solve that has not converged after a few iterations restarts in the
//!    gauge of its current frames (so a cold start far from the answer catches up quickly).
//!    A solve stopped short, out of iterations or of [`DihedralParams::time_budget`], goes on in
//!    the next blend with the same weights as the same solve (its residual, direction and gauge
//!    kept), so a frame's budget spreads one solve over frames instead of starting it over;
//! 4. optionally replaces each frame by its closest rotation (without it, frames shrink where
//!    the blended transitions disagree);
//! 5. solves the positions from the frames and the local edge vectors: a graph Laplacian that
//!    never changes, factorized once; optionally followed by
//!    [`DihedralParams::refinement_iterations`] local/global steps (each triangle's rotation
//!    refitted to the positions, then the same back-substitution), which bring the edge lengths
//!    closer to the blended ones where the blended lengths and angles disagree;
//! 6. places each connected component rigidly: its centroid at the blend of the poses' centroids,
//!    its mean rotation (its anchor's rotation times the area-weighted mean of the other
//!    triangles' rotation vectors relative to the anchor, unwrapped outwards from it) at the blend
//!    of the poses' mean rotations, so that a pose the weights select comes back where it was and
//!    no single triangle decides the placement.
//!
//! The steps live in this module's files: `hinges` (1, 2), `frames` (3, 4), `placement` (6); the
//! model, the workspace and the blend that runs them (with step 5, the positions) here.
//!
//! Since nothing in steps 1–5 depends on the orientation of a triangle, parts turned by any angle,
//! a full turn included, interpolate without flips.

use std::time::{Duration, Instant};

use glam::{DMat3, DVec3};

use crate::linalg::{
    HeldSystem, LinalgError, Parallelism, SingleFactor, SymmetricPattern, flat3_mut,
};
use crate::mesh::TriMesh;
use crate::rotation::fit_rotation_from;

mod frames;
pub(crate) mod hinges;
mod placement;

use hinges::{
    Hinge, central_triangles, hinge_adjacency, hinge_angle, local_triangle, transition, wrap_pi,
};
use placement::Placement;

/// How the dihedral method solves its frames and refines its positions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DihedralParams {
    /// Conjugate gradients stop when the residual's root mean square per triangle is below this.
    pub tolerance: f64,
    /// Most conjugate-gradient iterations per blend; the last iterate is used when they do not
    /// converge (see [`DihedralReport::converged`]).
    pub max_iterations: usize,
    /// Local/global refinements after the linear reconstruction.
    pub refinement_iterations: usize,
    /// Threads for the frame solve's preconditioner (its nine right-hand sides split over two).
    pub parallelism: Parallelism,
    /// A blend's frame solve stays within this time: no conjugate-gradient iteration starts that
    /// the last one's time says would end past it (the first always runs), and the frames so far
    /// are used (not [`DihedralReport::converged`]; the next blend goes on from them). The rest
    /// of a blend (blending, positions, placement: [`DihedralReport`]) is a fixed cost on top.
    /// `None` for no limit.
    pub time_budget: Option<Duration>,
    /// A blend whose frame solve stopped short (out of time or of iterations) is shown only
    /// when its residual ([`DihedralReport::residual`]) is at most this; past it the blend is
    /// refused with [`InterpolationError::FrameSolveShort`](super::InterpolationError) and the
    /// output is left as it was, while the next blend with the same weights goes on with the
    /// solve. The default, `1e-3`, keeps a shown frame within about 0.1–0.2 % of the bounding-box
    /// diagonal of the converged one on the tests' seeded poses (a dimensionless figure: the
    /// frames are rotations and the hinge weights do not depend on the mesh's scale).
    pub shown_residual: f64,
}

impl Default for DihedralParams {
    fn default() -> Self {
        Self {
            // on the horse, positions within 4e-6 of the bounding-box diagonal of the exact
            // solve's, from about 8.5 iterations per animated frame (1e-7: 3.5e-7, 10 iterations)
            tolerance: 1e-6,
            max_iterations: 40,
            refinement_iterations: 0,
            parallelism: Parallelism::Sequential,
            time_budget: None,
            shown_residual: 1e-3,
        }
    }
}

impl DihedralParams {
    /// For one-off blends (baking, the command line) rather than a frame's budget: frames solved
    /// to a residual of 1e-9, with up to 10,000 iterations.
    pub fn converged() -> Self {
        Self {
            tolerance: 1e-9,
            max_iterations: 10_000,
            ..Self::default()
        }
    }
}

/// What the last dihedral blend did and where its time went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DihedralReport {
    /// Conjugate-gradient iterations.
    pub iterations: usize,
    /// Whether the residual reached [`DihedralParams::tolerance`].
    pub converged: bool,
    /// The residual's root mean square per triangle at the end.
    pub residual: f64,
    /// Time spent blending lengths and angles and building the transitions.
    pub setup: Duration,
    /// Time spent solving the frames (and orthonormalizing them).
    pub frame_solve: Duration,
    /// Time spent on positions, refinements included.
    pub positions: Duration,
    /// Time spent placing the components.
    pub placement: Duration,
    /// With [`DihedralParams::refinement_iterations`]: whether the refined positions were kept
    /// (they lowered the mean edge-length error against the blended lengths) or the
    /// reconstruction's were (the refinement raised it). `None` without refinement.
    pub refined: Option<bool>,
}

/// What the dihedral method precomputes for K poses.
#[derive(Debug)]
pub(crate) struct DihedralModel {
    triangles: Vec<[u32; 3]>,
    /// The mesh's edges, in the order of the lengths.
    edges: Vec<[u32; 2]>,
    /// Per triangle, the edge (index into the mesh's edges) from corner `k` to corner `k + 1`.
    triangle_edges: Vec<[u32; 3]>,
    hinges: Vec<Hinge>,
    /// Per triangle, its number of hinges (the frame matrix's diagonal).
    degree: Vec<f64>,
    pose_count: usize,
    reference: usize,
    /// `#E × K` edge lengths.
    lengths: Vec<f64>,
    /// `#H × K` hinge angles, unwrapped against the reference.
    angles: Vec<f64>,
    /// Scalar rows held in the frame system (3 per anchor triangle) and their values.
    frame_held: Vec<u32>,
    frame_held_values: Vec<[f64; 3]>,
    /// The reference pose's frames (`3 #F` rows): the first blend's starting point.
    reference_frames: Vec<[f64; 3]>,
    /// The scalar hinge-graph Laplacian with the anchors held, factorized: the preconditioner.
    /// The hinge-graph Laplacian (anchors held), factorized once, in single precision: the
    /// frame solve's preconditioner.
    preconditioner: SingleFactor,
    positions: HeldSystem,
    position_held_values: Vec<[f64; 3]>,
    placement: Placement,
}

/// Per-blend buffers of the dihedral method (part of
/// [`InterpolationWorkspace`](super::InterpolationWorkspace)).
#[derive(Debug, Clone, Default)]
pub(crate) struct DihedralWorkspace {
    lengths: Vec<f64>,
    /// Per triangle, its corners in its local frame.
    local: Vec<[DVec3; 3]>,
    transitions: Vec<DMat3>,
    /// The frame solution, `3 #F` rows (kept: the next blend starts from it).
    frames: Vec<[f64; 3]>,
    residual: Vec<[f64; 3]>,
    preconditioned: Vec<[f64; 3]>,
    direction: Vec<[f64; 3]>,
    product: Vec<[f64; 3]>,
    scratch: Vec<[f64; 3]>,
    world_frames: Vec<DMat3>,
    logs: Vec<DVec3>,
    rhs: Vec<DVec3>,
    position_scratch: Vec<DVec3>,
    /// The positions before the refinement, kept where it does not lower the edge-length error.
    unrefined: Vec<DVec3>,
    /// The blend before the last one: its frames (`3 #F` rows) and the last two weight vectors.
    previous_frames: Vec<[f64; 3]>,
    history: WeightHistory,
    /// The preconditioner's gauge: the frames as rotations when the solve started (#F).
    gauge: Vec<DMat3>,
    /// The last blend's frames as rotations (#F): its placement, and the next solve's gauge.
    rotations: Vec<DMat3>,
    /// Where a frame solve that stopped short (out of time or iterations) stands: the next
    /// blend with the same weights goes on with it, as one solve.
    unfinished: Option<frames::Unfinished>,
    /// The preconditioner's nine right-hand sides in the factor's order; split five and four
    /// for two threads.
    gauge_rhs: Vec<[f32; 9]>,
    gauge_left: Vec<[f32; 5]>,
    gauge_right: Vec<[f32; 4]>,
    pub(crate) report: Option<DihedralReport>,
}

/// The last two weight vectors a workspace blended.
#[derive(Debug, Clone, Default)]
struct WeightHistory {
    last: Vec<f64>,
    before: Vec<f64>,
    count: usize,
}

impl WeightHistory {
    /// When the last two blends and `weights` lie (nearly) on a line, how far `weights` goes
    /// past the last blend, in units of the last step.
    fn step_towards(&self, weights: &[f64]) -> Option<f64> {
        if self.count < 2 || self.last.len() != weights.len() {
            return None;
        }
        let (mut now, mut prev, mut cross) = (0.0, 0.0, 0.0);
        for ((w, l), b) in weights.iter().zip(&self.last).zip(&self.before) {
            let (d, e) = (w - l, l - b);
            now += d * d;
            prev += e * e;
            cross += d * e;
        }
        if prev == 0.0 {
            return None;
        }
        if now == 0.0 {
            return Some(0.0);
        }
        (cross > 0.9 * (now * prev).sqrt()).then(|| (now / prev).sqrt().min(2.0))
    }

    fn push(&mut self, weights: &[f64]) {
        std::mem::swap(&mut self.last, &mut self.before);
        self.last.clear();
        self.last.extend_from_slice(weights);
        self.count += 1;
    }

    fn clear(&mut self) {
        self.count = 0;
    }

    /// Whether the last blend had exactly `weights`.
    fn last_is(&self, weights: &[f64]) -> bool {
        self.count > 0 && self.last == weights
    }
}

impl DihedralModel {
    /// Precomputes the method for `poses` (checked by the caller: same size, finite, no degenerate
    /// triangle) on `mesh` (pose `reference`).
    pub(crate) fn new(
        mesh: &TriMesh,
        poses: &[Vec<DVec3>],
        reference: usize,
    ) -> Result<Self, LinalgError> {
        let triangles = mesh.triangles().to_vec();
        let edge_triangles = mesh.edge_triangles();
        let edges = &edge_triangles.edges;
        let triangle_edges: Vec<[u32; 3]> = triangles
            .iter()
            .map(|t| {
                std::array::from_fn(|k| {
                    edge_triangles
                        .find(t[k], t[(k + 1) % 3])
                        .expect("every triangle side is an edge") as u32
                })
            })
            .collect();
        let f_count = triangles.len();
        let mut hinge_list = Vec::new();
        for (e, &[p, q]) in edges.iter().enumerate() {
            let ts = edge_triangles.triangles_of(e);
            for &j in ts.iter().skip(1) {
                hinge_list.push((ts[0], j, p, q));
            }
        }
        let mut degree = vec![0.0; f_count];
        let hinges: Vec<Hinge> = hinge_list
            .iter()
            .map(|&(i, j, p, q)| {
                let r = &poses[reference];
                let area = |t: u32| {
                    let [a, b, c] = triangles[t as usize].map(|v| r[v as usize]);
                    0.5 * (b - a).cross(c - a).length()
                };
                // ‖e‖² / (A_i + A_j): the same for every hinge of a uniformly scaled mesh
                let weight = r[p as usize].distance_squared(r[q as usize]) / (area(i) + area(j));
                degree[i as usize] += weight;
                degree[j as usize] += weight;
                let locate = |t: u32| {
                    let tri = triangles[t as usize];
                    let cp = tri.iter().position(|&v| v == p).expect("edge endpoint") as u8;
                    let cq = tri.iter().position(|&v| v == q).expect("edge endpoint") as u8;
                    let follows = (cp + 1) % 3 == cq;
                    ([cp, cq], if follows { 1.0 } else { -1.0 })
                };
                let (ci, si) = locate(i);
                let (cj, sj) = locate(j);
                Hinge {
                    triangles: [i, j],
                    corners: [ci, cj],
                    signs: [si, sj],
                    weight,
                }
            })
            .collect();

        let k_count = poses.len();
        let mut lengths = vec![0.0; edges.len() * k_count];
        let mut angles = vec![0.0; hinges.len() * k_count];
        for (k, p) in poses.iter().enumerate() {
            for (e, &[a, b]) in edges.iter().enumerate() {
                lengths[e * k_count + k] = p[a as usize].distance(p[b as usize]);
            }
            for (h, hinge) in hinges.iter().enumerate() {
                angles[h * k_count + k] = hinge_angle(hinge, &triangles, p);
            }
        }
        // unwrap against the reference: each angle within π of the reference's
        for h in 0..hinges.len() {
            let r = angles[h * k_count + reference];
            for k in 0..k_count {
                let a = &mut angles[h * k_count + k];
                *a = r + wrap_pi(*a - r);
            }
        }

        // the frame system: anchors at the centre of each component of the hinge graph, held at
        // their reference frames
        let reference_pose = &poses[reference];
        let reference_frames: Vec<[f64; 3]> = triangles
            .iter()
            .flat_map(|t| {
                let f = world_frame(t.map(|v| reference_pose[v as usize]));
                [f.x_axis, f.y_axis, f.z_axis].map(|c| c.to_array())
            })
            .collect();
        let adjacency = hinge_adjacency(f_count, &hinges);
        let anchors = central_triangles(&adjacency);
        let frame_held: Vec<u32> = anchors
            .iter()
            .flat_map(|&t| [3 * t, 3 * t + 1, 3 * t + 2])
            .collect();
        let frame_held_values = frame_held
            .iter()
            .map(|&r| reference_frames[r as usize])
            .collect();
        let hinge_pattern = std::sync::Arc::new(SymmetricPattern::from_pairs(
            f_count,
            hinges.iter().map(|h| (h.triangles[0], h.triangles[1])),
        ));
        let mut hinge_values = vec![0.0; hinge_pattern.nnz()];
        for (t, d) in degree.iter().enumerate() {
            hinge_values[hinge_pattern.diagonal_slot(t)] += d;
        }
        for h in &hinges {
            let [i, j] = h.triangles.map(|t| t as usize);
            if i != j {
                hinge_values[hinge_pattern.slot(i, j).expect("hinge in pattern")] -= h.weight;
            }
        }
        let preconditioner = HeldSystem::new(
            &hinge_pattern,
            &hinge_values,
            &anchors,
            Parallelism::Sequential,
        )?
        .factor()
        .to_single();

        // the position system: Σ over triangle sides of ‖x_b − x_a − g‖²
        let v_count = mesh.vertex_count();
        let position_pattern = std::sync::Arc::new(SymmetricPattern::from_pairs(
            v_count,
            edges.iter().map(|e| (e[0], e[1])),
        ));
        let mut position_values = vec![0.0; position_pattern.nnz()];
        for t in &triangles {
            for k in 0..3 {
                let (a, b) = (t[k] as usize, t[(k + 1) % 3] as usize);
                position_values[position_pattern.diagonal_slot(a)] += 1.0;
                position_values[position_pattern.diagonal_slot(b)] += 1.0;
                position_values[position_pattern.slot(a, b).expect("edge in pattern")] -= 1.0;
            }
        }
        let (labels, c_count) = mesh.connected_components();
        let placement = Placement::new(
            mesh,
            poses,
            reference,
            &reference_frames,
            &adjacency,
            &anchors,
        );
        let mut position_held = vec![u32::MAX; c_count];
        for (v, &c) in labels.iter().enumerate() {
            if position_held[c as usize] == u32::MAX {
                position_held[c as usize] = v as u32;
            }
        }
        let positions = HeldSystem::new(
            &position_pattern,
            &position_values,
            &position_held,
            Parallelism::Sequential,
        )?;
        let position_held_values = position_held
            .iter()
            .map(|&v| reference_pose[v as usize].to_array())
            .collect();

        Ok(Self {
            placement,
            edges: edges.clone(),
            triangles,
            triangle_edges,
            hinges,
            degree,
            pose_count: k_count,
            reference,
            lengths,
            angles,
            frame_held,
            frame_held_values,
            reference_frames,
            preconditioner,
            positions,
            position_held_values,
        })
    }

    /// Steps 1–2: the blended lengths, each triangle in its local frame and the transitions.
    fn transitions(&self, weights: &[f64], ws: &mut DihedralWorkspace) {
        let k_count = self.pose_count;
        let f_count = self.triangles.len();
        let blend = |values: &[f64], item: usize| {
            let r = values[item * k_count + self.reference];
            r + weights
                .iter()
                .enumerate()
                .map(|(k, w)| w * (values[item * k_count + k] - r))
                .sum::<f64>()
        };
        let e_count = self.lengths.len() / k_count;
        ws.lengths.resize(e_count, 0.0);
        for (e, l) in ws.lengths.iter_mut().enumerate() {
            let reference = self.lengths[e * k_count + self.reference];
            *l = blend(&self.lengths, e).max(1e-6 * reference);
        }
        ws.local.resize(f_count, [DVec3::ZERO; 3]);
        for (local, edges) in ws.local.iter_mut().zip(&self.triangle_edges) {
            *local = local_triangle(edges.map(|e| ws.lengths[e as usize]));
        }
        ws.transitions.resize(self.hinges.len(), DMat3::IDENTITY);
        for (h, (hinge, r)) in self.hinges.iter().zip(&mut ws.transitions).enumerate() {
            let [i, j] = hinge.triangles.map(|t| &ws.local[t as usize]);
            *r = transition(hinge, i, j, blend(&self.angles, h));
        }
    }

    /// Blends into `out` (#V). `weights` are checked by the caller.
    pub(crate) fn blend(
        &self,
        weights: &[f64],
        orthonormalize: bool,
        params: &DihedralParams,
        out: &mut [DVec3],
        ws: &mut DihedralWorkspace,
    ) -> Result<(), LinalgError> {
        let start = Instant::now();
        let f_count = self.triangles.len();
        let rows = 3 * f_count;
        // a solve that stopped short goes on where it stood when the weights are the same (so
        // are the lengths and transitions)
        let resume = ws
            .unfinished
            .take()
            .filter(|_| ws.frames.len() == rows && ws.history.last_is(weights));
        if resume.is_none() {
            self.transitions(weights, ws);
        }

        // 3. frames
        let setup = start.elapsed();
        for buffer in [
            &mut ws.residual,
            &mut ws.preconditioned,
            &mut ws.direction,
            &mut ws.product,
            &mut ws.scratch,
        ] {
            buffer.resize(rows, [0.0; 3]);
        }
        if ws.frames.len() != rows {
            ws.frames.clone_from(&self.reference_frames);
            ws.rotations = (0..f_count).map(|t| frame_matrix(&ws.frames, t)).collect();
            ws.gauge.clone_from(&ws.rotations);
            ws.history.clear();
        }
        // the preconditioner's rows: the triangles that are not anchors
        let solved = self.preconditioner.dim();
        if params.parallelism.is_parallel() {
            ws.gauge_left.resize(solved, [0.0; 5]);
            ws.gauge_right.resize(solved, [0.0; 4]);
        } else {
            ws.gauge_rhs.resize(solved, [0.0; 9]);
        }
        let mut report = if let Some(state) = resume {
            self.solve_frames(params, ws, Some(state))?
        } else {
            // when the weights keep moving the same way (an animation), start from the frames
            // extrapolated along the last step, in the gauge of the last blend's frames (the
            // rotations' old values are not read again)
            let step = ws.history.step_towards(weights);
            ws.previous_frames.resize(rows, [0.0; 3]);
            if let Some(s) = step {
                for (x, p) in ws.frames.iter_mut().zip(&mut ws.previous_frames) {
                    let last = *x;
                    for c in 0..3 {
                        x[c] += s * (last[c] - p[c]);
                    }
                    *p = last;
                }
            } else {
                ws.previous_frames.copy_from_slice(&ws.frames);
            }
            std::mem::swap(&mut ws.gauge, &mut ws.rotations);
            let report = self.solve_frames(params, ws, None)?;
            ws.history.push(weights);
            report
        };

        // 4. frames as matrices, orthonormalized or not
        ws.world_frames.resize(f_count, DMat3::IDENTITY);
        ws.rotations.resize(f_count, DMat3::IDENTITY);
        for (t, (f, r)) in ws
            .world_frames
            .iter_mut()
            .zip(&mut ws.rotations)
            .enumerate()
        {
            let m = frame_matrix(&ws.frames, t);
            // warm-started from the gauge (near the last blend's rotation): a few 3 × 3 products
            let rotation = fit_rotation_from(m, ws.gauge[t]).0;
            *r = rotation;
            *f = if orthonormalize { rotation } else { m };
        }

        report.setup = setup;
        report.frame_solve = start.elapsed() - setup;
        // 5. positions
        let v_count = out.len();
        ws.rhs.resize(v_count, DVec3::ZERO);
        ws.position_scratch.resize(v_count, DVec3::ZERO);
        self.solve_positions(ws);
        report.refined = (params.refinement_iterations > 0).then(|| self.refine(params, ws));

        // 6. placement
        report.positions = start.elapsed() - report.setup - report.frame_solve;
        ws.logs.resize(f_count, DVec3::ZERO);
        let rotations = &ws.rotations;
        self.placement
            .relative_logs(&self.reference_frames, |t| rotations[t], &mut ws.logs);
        self.placement
            .place(weights, self.reference, &ws.rhs, &ws.logs, out);
        report.placement = start.elapsed() - report.setup - report.frame_solve - report.positions;
        ws.report = Some(report);
        Ok(())
    }

    /// Step 5's refinements: `params.refinement_iterations` local/global steps on `ws.rhs`,
    /// kept when they lower the mean edge-length error against the blended lengths (returns
    /// true), otherwise undone.
    fn refine(&self, params: &DihedralParams, ws: &mut DihedralWorkspace) -> bool {
        let before = self.length_error(&ws.lengths, &ws.rhs);
        ws.unrefined.clone_from(&ws.rhs);
        for _ in 0..params.refinement_iterations {
            for ((tri, local), f) in self
                .triangles
                .iter()
                .zip(&ws.local)
                .zip(&mut ws.world_frames)
            {
                let mut c = DMat3::ZERO;
                for k in 0..3 {
                    let (a, b) = (tri[k] as usize, tri[(k + 1) % 3] as usize);
                    let e = local[(k + 1) % 3] - local[k];
                    let x = ws.rhs[b] - ws.rhs[a];
                    c += DMat3::from_cols(x * e.x, x * e.y, x * e.z);
                }
                *f = fit_rotation_from(c, *f).0;
            }
            self.solve_positions(ws);
        }
        let after = self.length_error(&ws.lengths, &ws.rhs);
        let kept = after <= before;
        if !kept {
            std::mem::swap(&mut ws.rhs, &mut ws.unrefined);
        }
        kept
    }

    /// The mean over edges of `|l − l*| / l*` for positions `x` (`l*`: `lengths`).
    fn length_error(&self, lengths: &[f64], x: &[DVec3]) -> f64 {
        let sum: f64 = self
            .edges
            .iter()
            .zip(lengths)
            .map(|(&[a, b], &target)| {
                (x[a as usize].distance(x[b as usize]) - target).abs() / target
            })
            .sum();
        let error = sum / self.edges.len().max(1) as f64;
        if error.is_nan() { f64::INFINITY } else { error }
    }

    /// The positions from `ws.world_frames` and `ws.local`, into `ws.rhs`.
    fn solve_positions(&self, ws: &mut DihedralWorkspace) {
        ws.rhs.fill(DVec3::ZERO);
        for ((tri, local), f) in self.triangles.iter().zip(&ws.local).zip(&ws.world_frames) {
            for k in 0..3 {
                let (a, b) = (tri[k] as usize, tri[(k + 1) % 3] as usize);
                let g = *f * (local[(k + 1) % 3] - local[k]);
                ws.rhs[b] += g;
                ws.rhs[a] -= g;
            }
        }
        self.positions.solve(
            flat3_mut(&mut ws.rhs),
            &self.position_held_values,
            flat3_mut(&mut ws.position_scratch),
        );
    }

    /// Every hinge as a term of the reduced model: its vertices `[p, q, a, b]` (the edge `p → q`,
    /// `p < q`, then the first and the second triangle's third corners), whether `p → q` follows
    /// each triangle's winding (+1 or −1), its weight and its angle in each pose (unwrapped
    /// against the reference).
    pub(crate) fn hinge_terms(&self) -> impl Iterator<Item = ([u32; 4], [f64; 2], f64, &[f64])> {
        let k = self.pose_count;
        self.hinges.iter().enumerate().map(move |(h, hinge)| {
            let [ti, tj] = hinge.triangles.map(|t| self.triangles[t as usize]);
            let [[cp, cq], [dp, dq]] = hinge.corners.map(|c| c.map(usize::from));
            let vertices = [ti[cp], ti[cq], ti[3 - cp - cq], tj[3 - dp - dq]];
            (
                vertices,
                hinge.signs,
                hinge.weight,
                &self.angles[h * k..(h + 1) * k],
            )
        })
    }

    /// Bytes held by the two reference factorizations.
    pub(crate) fn factor_bytes(&self) -> usize {
        self.preconditioner.value_bytes() + self.positions.factor().value_bytes()
    }
}

/// Triangle `t`'s frame from the frame system's rows (`3 #F`): its columns are the world images
/// of the local axes.
fn frame_matrix(rows: &[[f64; 3]], t: usize) -> DMat3 {
    DMat3::from_cols(
        DVec3::from_array(rows[3 * t]),
        DVec3::from_array(rows[3 * t + 1]),
        DVec3::from_array(rows[3 * t + 2]),
    )
}

/// A triangle's orthonormal frame `[a, b, n]` in the world: `a` along its first side, `n` its
/// normal.
fn world_frame(v: [DVec3; 3]) -> DMat3 {
    let a = (v[1] - v[0]).normalize();
    let n = (v[1] - v[0]).cross(v[2] - v[0]).normalize();
    DMat3::from_cols(a, n.cross(a), n)
}

#[cfg(test)]
mod tests {
    use glam::DQuat;

    use super::*;

    /// The transitions built from a pose's own lengths and angles are the pose's frame changes.
    #[test]
    fn transitions_from_lengths_and_angles_match_the_pose() {
        let mesh = crate::shapes::box_bar(3, 2);
        let p: Vec<DVec3> = mesh
            .positions()
            .iter()
            .map(|x| {
                let x = x.as_dvec3();
                let q = DQuat::from_rotation_z(1.3 * x.z) * DQuat::from_rotation_x(0.2);
                q * (x * DVec3::new(1.0, 1.5, 1.0))
            })
            .collect();
        let model = DihedralModel::new(&mesh, std::slice::from_ref(&p), 0).unwrap();
        for (h, hinge) in model.hinges.iter().enumerate() {
            let [fi, fj] = hinge
                .triangles
                .map(|t| world_frame(model.triangles[t as usize].map(|v| p[v as usize])));
            let [li, lj] = hinge.triangles.map(|t| {
                local_triangle(model.triangle_edges[t as usize].map(|e| model.lengths[e as usize]))
            });
            let r = transition(hinge, &li, &lj, model.angles[h]);
            let expected = fi.transpose() * fj;
            assert!(
                r.abs_diff_eq(expected, 1e-9),
                "hinge {h}: {r} vs {expected}"
            );
        }
    }
}
