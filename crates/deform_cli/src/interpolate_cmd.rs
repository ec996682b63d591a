//! `deform interpolate`: one blend, blends baked into morph targets, or an animation played
//! frame after frame as a game would (`--animate`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use deform_core::glam::Vec3;
use deform_core::interpolation::{
    DihedralParams, InterpolationError, InterpolationMethod, InterpolationWorkspace,
    PoseInterpolator, ReducedCertificate, ReducedFileError, ReducedInterpolator, ReducedOptions,
    ReducedParams, ReducedWorkspace,
};
use deform_core::io;
use serde::Serialize;

use crate::{InterpolateArgs, MethodArg, input, output};

pub fn run(args: &InterpolateArgs) -> Result<(), String> {
    if let Some(out) = &args.output {
        input::check_output(out)?;
    }
    if args.poses.len() < 2 {
        return Err("give at least two --pose files".into());
    }
    output::check_count("--refine", args.refine, output::MAX_REFINEMENTS)?;
    if args.animate.is_none() && (args.report.is_some() || args.out_dir.is_some()) {
        return Err("--report and --out-dir go with --animate".into());
    }
    if let Some(steps) = args.animate {
        output::check_count("--animate", steps, output::MAX_ANIMATE_STEPS)?;
        if steps == 0 {
            return Err("--animate 0: give at least one step".into());
        }
    }
    let mut inputs: Vec<&Path> = args.poses.iter().map(|p| p.as_path()).collect();
    inputs.extend(args.load_model.as_deref());
    let mut outputs: Vec<&Path> = args.output.iter().map(|p| p.as_path()).collect();
    outputs.extend(args.report.as_deref());
    outputs.extend(args.save_model.as_deref());
    output::refuse_overwrites(&inputs, &outputs)?;
    output::check_folders(&outputs, None)?;
    if !matches!(args.method, MethodArg::Reduced)
        && (args.save_model.is_some() || args.load_model.is_some())
    {
        return Err("--save-model and --load-model go with --method reduced".into());
    }
    let method = match args.method {
        MethodArg::Linear => InterpolationMethod::Linear,
        MethodArg::Poisson => InterpolationMethod::Poisson,
        MethodArg::Dihedral | MethodArg::Reduced => InterpolationMethod::Dihedral {
            orthonormalize: !args.no_orthonormalize,
        },
    };
    if let Some(steps) = args.animate {
        return animate(args, method, steps);
    }
    let Some(out) = &args.output else {
        return Err("give -o OUT".into());
    };
    let samples: Vec<Vec<f64>> = match (&args.weights, &args.bake) {
        (Some(w), None) => vec![parse_weights("--weights", w)?],
        (None, Some(b)) => {
            if io::MeshFormat::from_path(out) != Some(io::MeshFormat::Gltf) {
                return Err(format!(
                    "{}: --bake writes morph targets: the output must be .glb or .gltf",
                    out.display()
                ));
            }
            b.split(';')
                .filter(|s| !s.trim().is_empty())
                .map(|s| parse_weights("--bake", s))
                .collect::<Result<Vec<_>, _>>()
                .and_then(|samples| {
                    output::check_count("--bake samples", samples.len(), output::MAX_SAMPLES)?;
                    if samples.is_empty() {
                        return Err(format!(
                            "--bake {}: no weight vector (give one or more, separated by `;`)",
                            io::quote(b)
                        ));
                    }
                    Ok(samples)
                })?
        }
        _ => return Err("give --weights, --bake or --animate".into()),
    };
    let Poses {
        positions: poses,
        triangles,
    } = read_poses(&args.poses)?;
    if args.bake.is_some() {
        output::check_glb_size(out, poses[0].len(), triangles.len(), samples.len())?;
    }
    let bounds = Bounds::of(&poses);
    let mut interp =
        PoseInterpolator::new(&poses, &triangles, args.reference).map_err(|e| e.to_string())?;
    // one-off blends: solve the frames to convergence rather than to a frame's budget
    interp.set_dihedral_params(DihedralParams {
        refinement_iterations: args.refine,
        parallelism: crate::input::parallelism(args.threads)?,
        ..DihedralParams::converged()
    });
    let mut ws = interp.workspace();
    let mut reduced = Reduced::new(args, &interp)?;
    let mut blends = Vec::with_capacity(samples.len());
    for (k, weights) in samples.iter().enumerate() {
        let mut out = vec![Vec3::ZERO; interp.vertex_count()];
        match reduced.as_mut().map(|r| r.blend(weights, &mut out)) {
            Some(Err(e @ InterpolationError::ReducedGuard { .. })) => {
                eprintln!("warning: blend {k}: {e}");
                interp.blend(method, weights, &mut out, &mut ws)
            }
            Some(r) => r.map(|_| ()),
            None => blend_or_fall_back(&interp, method, weights, &mut out, &mut ws, &mut |e| {
                eprintln!("warning: blend {k}: {e}; blending with the dihedral method");
            }),
        }
        .map_err(|e| format!("blend {k}: {e}"))?;
        bounds
            .check(weights, args.reference, &out)
            .map_err(|e| format!("blend {k}: {e}"))?;
        if let Some(report) = ws.dihedral_report().filter(|r| !r.converged) {
            eprintln!(
                "warning: blend {k}: the frame solve stopped at residual {:.2e} after {} iterations",
                report.residual, report.iterations
            );
        }
        blends.push(out);
    }
    let mut staged = output::Staged::default();
    Reduced::stage(&reduced, &mut staged)?;
    if args.bake.is_none() {
        staged.mesh(out, &blends[0], &triangles)?;
        return staged.commit();
    }
    let targets: Vec<io::gltf::MorphTarget> = blends
        .into_iter()
        .zip(&samples)
        .enumerate()
        .map(|(k, (positions, w))| io::gltf::MorphTarget {
            name: format!(
                "blend{k} ({})",
                w.iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            positions,
        })
        .collect();
    staged.with_targets(out, &poses[args.reference], &triangles, &targets)?;
    staged.commit()
}

/// The dihedral blend with its frames orthonormalized, the one a refused Poisson blend falls
/// back to.
const DIHEDRAL: InterpolationMethod = InterpolationMethod::Dihedral {
    orthonormalize: true,
};

/// Blends with `method`, or with the dihedral method where a Poisson blend is refused by its
/// guard (`warn` told why).
fn blend_or_fall_back(
    interp: &PoseInterpolator,
    method: InterpolationMethod,
    weights: &[f64],
    out: &mut [Vec3],
    ws: &mut InterpolationWorkspace,
    warn: &mut dyn FnMut(&InterpolationError),
) -> Result<(), InterpolationError> {
    match interp.blend(method, weights, out, ws) {
        Err(e @ InterpolationError::PoissonGuard { .. }) => {
            warn(&e);
            interp.blend(DIHEDRAL, weights, out, ws)
        }
        other => other,
    }
}

/// What a blend may plausibly give: every vertex finite and within `4 · s · r` of the centre of
/// the poses' combined bounding box, `r` its half-diagonal and `s = Σ|wₖ|` the weights' total
/// magnitude (the reference pose's weight taking what the others leave): 1 for a blend between
/// the poses, more for one that extrapolates. A linear blend stays within `s · r`; the other
/// methods rotate parts of the mesh rather than move them in straight lines, and the factor of 4
/// leaves them room; a result past it is a failure of the method, refused rather than written.
struct Bounds {
    centre: deform_core::glam::DVec3,
    radius: f64,
}

impl Bounds {
    fn of(poses: &[Vec<Vec3>]) -> Self {
        let (mut lo, mut hi) = (
            deform_core::glam::DVec3::INFINITY,
            deform_core::glam::DVec3::NEG_INFINITY,
        );
        for p in poses.iter().flatten() {
            lo = lo.min(p.as_dvec3());
            hi = hi.max(p.as_dvec3());
        }
        Self {
            centre: (lo + hi) * 0.5,
            radius: (hi - lo).length() * 0.5,
        }
    }

    fn check(&self, weights: &[f64], reference: usize, out: &[Vec3]) -> Result<(), String> {
        let left = 1.0 - weights.iter().sum::<f64>();
        let total: f64 = weights
            .iter()
            .enumerate()
            .map(|(k, w)| {
                if k == reference {
                    (w + left).abs()
                } else {
                    w.abs()
                }
            })
            .sum();
        let limit = 4.0 * total.max(1.0) * self.radius;
        for (v, p) in out.iter().enumerate() {
            if !p.is_finite() {
                return Err(format!(
                    "the blend is not usable: vertex {v} is not finite; nothing written"
                ));
            }
            let d = p.as_dvec3().distance(self.centre);
            if d > limit {
                return Err(format!(
                    "the blend is not plausible: vertex {v} lies {d:.4e} from the poses' centre, past {limit:.4e} (4 x their half-diagonal x the weights' total magnitude); nothing written"
                ));
            }
        }
        Ok(())
    }
}

/// A weight list, each weight finite and within [`output::MAX_WEIGHT`].
fn parse_weights(flag: &str, list: &str) -> Result<Vec<f64>, String> {
    list.split(',')
        .map(|w| {
            let x = w
                .trim()
                .parse::<f64>()
                .map_err(|_| format!("{flag}: {} is not a number", io::quote(w)))?;
            if x.is_nan() || x.abs() > output::MAX_WEIGHT {
                return Err(format!(
                    "{flag}: weight {} is outside [-{m}, {m}]",
                    io::quote(w),
                    m = output::MAX_WEIGHT
                ));
            }
            Ok(x)
        })
        .collect()
}

/// Poses of one mesh: each pose's positions and their shared triangles.
struct Poses {
    positions: Vec<Vec<Vec3>>,
    triangles: Vec<[u32; 3]>,
}

/// The poses in `paths`, checked to share their triangles.
fn read_poses(paths: &[PathBuf]) -> Result<Poses, String> {
    let mut poses: Vec<Vec<Vec3>> = Vec::with_capacity(paths.len());
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    for (k, path) in paths.iter().enumerate() {
        let data = input::read_data(path)?;
        if k == 0 {
            triangles = data.triangles;
        } else if let Some(t) = (0..triangles.len().max(data.triangles.len()))
            .find(|&t| triangles.get(t) != data.triangles.get(t))
        {
            return Err(format!(
                "{}: pose {k}'s triangle {t} differs from pose 0's (the poses must share connectivity)",
                path.display()
            ));
        }
        poses.push(data.positions);
    }
    Ok(Poses {
        positions: poses,
        triangles,
    })
}

/// What `--report` writes for `--animate`.
#[derive(Serialize)]
struct AnimationReport {
    method: &'static str,
    vertex_count: usize,
    triangle_count: usize,
    steps: usize,
    /// Threads the dihedral frame solve runs on (its preconditioner splits over at most two).
    frame_solve_threads: usize,
    precompute_seconds: f64,
    /// The per-frame solve budget: the frame solve's tolerance, most iterations and time
    /// (`--time-budget-ms`).
    frame_tolerance: f64,
    frame_max_iterations: usize,
    frame_time_budget_ms: Option<f64>,
    frames: Vec<FrameReport>,
    median_milliseconds: f64,
    max_milliseconds: f64,
    mean_edge_length_error: f64,
    /// The worst frame's edge-length error (what a mean over frames can hide).
    max_edge_length_error: f64,
    /// Frames whose dihedral frame solve stopped short past the residual a shown frame may have
    /// (`DihedralParams::shown_residual`): the previous frame's shape stayed.
    held_frames: usize,
    /// When the first or the last frame was held: the blends of its weights until the frame solve
    /// was within its bound (the first frame has no shape before it to show; the last is what
    /// `-o` holds), at most 10,000 each.
    settling_blends: usize,
    /// Frames a refused Poisson blend (its edge lengths past `PoseInterpolator::POISSON_GUARD`
    /// from the blended ones) left to the dihedral blend.
    poisson_refused_frames: usize,
    /// The reduced model's certificate (reduced method only).
    certificate: Option<CertificateReport>,
}

/// What the reduced model's certificate found when it was built (see
/// `deform_core::interpolation::ReducedCertificate`).
#[derive(Serialize)]
struct CertificateReport {
    checks: usize,
    refinements: usize,
    /// The largest distance from the converged dihedral blend at a checked weight, as a fraction
    /// of its bounding-box diagonal (the bound: 0.01).
    max_distance: f64,
    max_distance_weights: Vec<f64>,
    /// The largest `e − 1.5 e_dihedral` of the mean edge-length errors (the bound: 0.002).
    max_edge_excess: f64,
    max_edge_error: f64,
    /// Per pose, the weights the model was certified for.
    boxes: Vec<[f64; 2]>,
    /// `(pose, from, to)`: where the dihedral blend itself jumps.
    discontinuities: Vec<(usize, f64, f64)>,
    guard_limit: f64,
    build_seconds: f64,
}

impl From<&ReducedCertificate> for CertificateReport {
    fn from(c: &ReducedCertificate) -> Self {
        Self {
            checks: c.checks,
            refinements: c.refinements,
            max_distance: c.max_distance,
            max_distance_weights: c.max_distance_weights.clone(),
            max_edge_excess: c.max_edge_excess,
            max_edge_error: c.max_edge_error,
            boxes: c.boxes.clone(),
            discontinuities: c.discontinuities.clone(),
            guard_limit: c.guard_limit,
            build_seconds: c.time.as_secs_f64(),
        }
    }
}

#[derive(Serialize)]
struct FrameReport {
    frame: usize,
    /// The second pose's weight (the first has the rest).
    t: f64,
    milliseconds: f64,
    /// Frame-solve iterations (dihedral only).
    iterations: Option<usize>,
    /// Whether the frame solve reached its tolerance (dihedral only).
    converged: Option<bool>,
    /// Whether `--refine`'s result was kept (it is where it lowers the edge-length error and,
    /// for the reduced model, stays within the certificate's bound); `None` without refinement.
    refined: Option<bool>,
    /// What the frame shows: `blend` (the method asked for), `dihedral` (standing in for a
    /// reduced blend its guard refused, or a Poisson blend its guard refused) or `held` (the
    /// previous frame's shape: the frame solve stopped short past its bound).
    shown: Shown,
    /// The edge-length error of the shape the frame shows, against this frame's blended lengths.
    edge_length_error: f64,
}

/// `--animate N`: the weights from the first pose to the second in N steps, frame after frame.
fn animate(
    args: &InterpolateArgs,
    method: InterpolationMethod,
    steps: usize,
) -> Result<(), String> {
    let time_budget = match args.time_budget_ms {
        None => None,
        Some(ms) if ms.is_finite() && (0.0..=60_000.0).contains(&ms) => {
            Some(std::time::Duration::from_secs_f64(ms / 1e3))
        }
        Some(ms) => {
            return Err(format!(
                "--time-budget-ms {ms}: a number of milliseconds from 0 to 60,000"
            ));
        }
    };
    let dir = args.out_dir.as_deref();
    let frame_path = |f: usize| dir.map(|d| d.join(format!("frame_{f:04}.obj")));
    if let Some(d) = dir {
        // every frame file, checked against the inputs before anything is computed
        let inputs: Vec<&Path> = args.poses.iter().map(|p| p.as_path()).collect();
        let paths: Vec<PathBuf> = (0..=steps).filter_map(frame_path).collect();
        let mut outputs: Vec<&Path> = paths.iter().map(|p| p.as_path()).collect();
        outputs.extend(args.output.as_deref());
        outputs.extend(args.report.as_deref());
        outputs.extend(args.save_model.as_deref());
        output::refuse_overwrites(&inputs, &outputs)?;
        output::check_folders(&outputs, Some(d))?;
    }
    let mut staged = output::Staged::default();
    if let Some(d) = dir {
        staged.create_dir(d)?;
    }
    let Poses {
        positions: poses,
        triangles,
    } = read_poses(&args.poses)?;
    let bounds = Bounds::of(&poses);
    let clock = Instant::now();
    let mut interp =
        PoseInterpolator::new(&poses, &triangles, args.reference).map_err(|e| e.to_string())?;
    let mut reduced = Reduced::new(args, &interp)?;
    Reduced::stage(&reduced, &mut staged)?;
    let precompute_seconds = clock.elapsed().as_secs_f64();
    // the plugin's per-frame budget
    let params = DihedralParams {
        refinement_iterations: args.refine,
        parallelism: crate::input::parallelism(args.threads)?,
        time_budget,
        ..DihedralParams::default()
    };
    interp.set_dihedral_params(params);
    let mut ws = interp.workspace();
    let mut out = vec![Vec3::ZERO; interp.vertex_count()];
    let mut weights = vec![0.0; interp.pose_count()];
    let mut frames = Vec::with_capacity(steps + 1);
    let mut warned = false;
    let (mut poisson_refused, mut settling_blends) = (0, 0);
    for f in 0..=steps {
        let t = f as f64 / steps as f64;
        weights[0] = 1.0 - t;
        weights[1] = t;
        let clock = Instant::now();
        let mut frame = blend_frame(
            (&interp, method),
            reduced.as_mut(),
            &weights,
            &mut out,
            &mut ws,
            &mut |e| {
                poisson_refused +=
                    usize::from(matches!(e, InterpolationError::PoissonGuard { .. }));
                if !warned {
                    eprintln!("warning: frame {f}: {e}; the dihedral blend stands in");
                    warned = true;
                }
            },
        )
        .map_err(|e| format!("frame {f}: {e}"))?;
        // the first frame has no shape before it to hold: its weights again until it is shown
        if f == 0 && frame.shown == Shown::Held {
            frame = settle(
                (&interp, method),
                reduced.as_mut(),
                &weights,
                (&mut out, &mut ws),
                &mut settling_blends,
            )
            .map_err(|e| format!("frame {f}: {e}"))?;
        }
        if frame.shown == Shown::Held && frames.is_empty() {
            return Err(format!(
                "frame {f}: the frame solve did not reach its bound in {MAX_SETTLING} blends; nothing written"
            ));
        }
        bounds
            .check(&weights, args.reference, &out)
            .map_err(|e| format!("frame {f}: {e}"))?;
        let milliseconds = clock.elapsed().as_secs_f64() * 1e3;
        frames.push(FrameReport {
            frame: f,
            t,
            milliseconds,
            iterations: frame.solve.map(|r| r.0),
            converged: frame.solve.map(|r| r.1),
            refined: frame.refined,
            shown: frame.shown,
            edge_length_error: interp
                .edge_length_error(&weights, &out)
                .map_err(|e| e.to_string())?,
        });
        if let Some(path) = frame_path(f) {
            staged.mesh(&path, &out, &triangles)?;
        }
    }
    // a last frame held: the last weights again, as the frames after an animation blend them,
    // until the frame solve is within its bound (what `-o` gets)
    if frames.last().is_some_and(|f| f.shown == Shown::Held) {
        settle(
            (&interp, method),
            reduced.as_mut(),
            &weights,
            (&mut out, &mut ws),
            &mut settling_blends,
        )
        .map_err(|e| format!("frame {steps}: {e}"))?;
    }
    if let Some(path) = &args.output {
        staged.mesh(path, &out, &triangles)?;
    }
    let mut ms: Vec<f64> = frames.iter().map(|f| f.milliseconds).collect();
    ms.sort_by(f64::total_cmp);
    let report = AnimationReport {
        method: match args.method {
            MethodArg::Linear => "linear",
            MethodArg::Poisson => "poisson",
            MethodArg::Dihedral => "dihedral",
            MethodArg::Reduced => "reduced",
        },
        vertex_count: interp.vertex_count(),
        triangle_count: triangles.len(),
        steps,
        frame_solve_threads: input::thread_count(params.parallelism).min(2),
        precompute_seconds,
        frame_tolerance: params.tolerance,
        frame_max_iterations: params.max_iterations,
        frame_time_budget_ms: args.time_budget_ms,
        median_milliseconds: ms[ms.len() / 2],
        max_milliseconds: ms[ms.len() - 1],
        mean_edge_length_error: frames.iter().map(|f| f.edge_length_error).sum::<f64>()
            / frames.len() as f64,
        max_edge_length_error: frames
            .iter()
            .map(|f| f.edge_length_error)
            .fold(0.0, f64::max),
        held_frames: frames.iter().filter(|f| f.shown == Shown::Held).count(),
        settling_blends,
        poisson_refused_frames: poisson_refused,
        certificate: reduced
            .as_ref()
            .map(|r| CertificateReport::from(r.model.certificate())),
        frames,
    };
    if let Some(path) = &args.report {
        let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
        staged.text(path, &json)?;
    }
    // everything written before the summary: a failed write is the one line on stderr
    staged.commit()?;
    eprintln!(
        "{} frames: median {:.2} ms, longest {:.2} ms, edge-length error {:.3} % mean, {:.3} % worst frame{}",
        steps + 1,
        report.median_milliseconds,
        report.max_milliseconds,
        report.mean_edge_length_error * 100.0,
        report.max_edge_length_error * 100.0,
        match report.held_frames {
            0 => String::new(),
            n => format!(", {n} held (frame solve short of its bound)"),
        }
    );
    Ok(())
}

/// Most blends of the last weights after an animation whose last frame was held.
const MAX_SETTLING: usize = 10_000;

/// What a frame of `--animate` shows.
#[derive(Serialize, Debug, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
enum Shown {
    /// The method asked for.
    Blend,
    /// The dihedral blend, standing in for a blend a guard refused.
    Dihedral,
    /// The previous frame's shape: the frame solve stopped short past its bound.
    Held,
}

/// One frame of `--animate`: what it shows, with its frame solve's iterations and whether it
/// converged (dihedral and reduced), and whether a refinement was kept.
struct Frame {
    solve: Option<(usize, bool)>,
    refined: Option<bool>,
    shown: Shown,
}

/// A held frame's weights blended again, as the frames after it would blend them, until the
/// frame solve is within its bound and the frame is shown, at most [`MAX_SETTLING`] times (each
/// counted in `blends`); the last blend's frame.
fn settle(
    blend: (&PoseInterpolator, InterpolationMethod),
    mut reduced: Option<&mut Reduced>,
    weights: &[f64],
    (out, ws): (&mut [Vec3], &mut InterpolationWorkspace),
    blends: &mut usize,
) -> Result<Frame, InterpolationError> {
    let mut frame = Frame {
        solve: None,
        refined: None,
        shown: Shown::Held,
    };
    for _ in 0..MAX_SETTLING {
        *blends += 1;
        frame = blend_frame(blend, reduced.as_deref_mut(), weights, out, ws, &mut |_| {})?;
        if frame.shown != Shown::Held {
            break;
        }
    }
    Ok(frame)
}

/// One frame of `--animate` into `out`: the reduced model where asked for, the dihedral blend
/// where its guard refuses it, the dihedral blend where a Poisson blend's guard refuses it
/// (`warn` told why, in both cases), and the previous frame left in `out` where the dihedral
/// frame solve stopped short of its bound.
fn blend_frame(
    (interp, method): (&PoseInterpolator, InterpolationMethod),
    reduced: Option<&mut Reduced>,
    weights: &[f64],
    out: &mut [Vec3],
    ws: &mut InterpolationWorkspace,
    warn: &mut dyn FnMut(&InterpolationError),
) -> Result<Frame, InterpolationError> {
    let mut shown = Shown::Blend;
    if let Some(reduced) = reduced {
        match reduced.blend(weights, out) {
            Err(e @ InterpolationError::ReducedGuard { .. }) => {
                warn(&e);
                shown = Shown::Dihedral;
            }
            other => {
                return other.map(|r| Frame {
                    solve: Some((r.iterations, r.converged)),
                    refined: r.refined,
                    shown,
                });
            }
        }
    }
    let blended = blend_or_fall_back(interp, method, weights, out, ws, &mut |e| {
        warn(e);
        shown = Shown::Dihedral;
    });
    let dihedral = (shown == Shown::Dihedral
        || matches!(method, InterpolationMethod::Dihedral { .. }))
    .then(|| ws.dihedral_report())
    .flatten();
    let solve = dihedral.map(|r| (r.iterations, r.converged));
    match blended {
        Err(InterpolationError::FrameSolveShort { .. }) => Ok(Frame {
            solve,
            refined: None,
            shown: Shown::Held,
        }),
        other => other.map(|()| Frame {
            solve,
            refined: dihedral.and_then(|r| r.refined),
            shown,
        }),
    }
}

/// `--method reduced`: the reduced model of the dihedral blend, built once, and its buffers.
struct Reduced {
    model: ReducedInterpolator,
    /// `--save-model`'s file and the model's bytes, staged with the run's other outputs.
    save: Option<(std::path::PathBuf, Vec<u8>)>,
    ws: ReducedWorkspace,
    params: ReducedParams,
}

impl Reduced {
    /// The reduced model of `interp` when `--method reduced` asks for it: loaded from
    /// `--load-model` (built again when it is of other poses), or built; saved to
    /// `--save-model`.
    fn new(args: &InterpolateArgs, interp: &PoseInterpolator) -> Result<Option<Self>, String> {
        if !matches!(args.method, MethodArg::Reduced) {
            return Ok(None);
        }
        let loaded = match &args.load_model {
            Some(path) => {
                let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
                match ReducedInterpolator::from_bytes(&bytes, interp) {
                    Ok(model) => Some(model),
                    Err(e @ ReducedFileError::OtherPoses { .. }) => {
                        eprintln!("warning: {}: {e}; building it again", path.display());
                        None
                    }
                    Err(e) => return Err(format!("{}: {e}", path.display())),
                }
            }
            None => None,
        };
        let model = match loaded {
            Some(model) => model,
            None => ReducedInterpolator::new(interp, &ReducedOptions::default())
                .map_err(|e| format!("the reduced model: {e}"))?,
        };
        let save = args
            .save_model
            .as_ref()
            .map(|path| (path.clone(), model.to_bytes(interp)));
        let ws = model.workspace();
        Ok(Some(Self {
            model,
            save,
            ws,
            params: ReducedParams {
                refinement_iterations: args.refine,
                ..ReducedParams::default()
            },
        }))
    }

    /// Stages `--save-model`'s file with the run's other outputs.
    fn stage(reduced: &Option<Self>, staged: &mut output::Staged) -> Result<(), String> {
        match reduced.as_ref().and_then(|r| r.save.as_ref()) {
            Some((path, bytes)) => staged.bytes(path, bytes),
            None => Ok(()),
        }
    }

    fn blend(
        &mut self,
        weights: &[f64],
        out: &mut [Vec3],
    ) -> Result<
        deform_core::interpolation::ReducedReport,
        deform_core::interpolation::InterpolationError,
    > {
        self.model.blend(weights, &self.params, out, &mut self.ws)
    }
}
