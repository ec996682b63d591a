//! `deform arap`, and with `--subspace M` the subspace solver (`subspace`).

mod subspace;

use std::sync::Arc;
use std::time::Instant;

use deform_core::arap::{
    Acceleration, ArapEnergy, ArapOperators, ArapOptions, ArapParams, ArapSolver, Handle,
    InitialGuess, StopReason,
};
use deform_core::glam::Vec3;
use deform_core::linalg::Parallelism;
use deform_core::operators::CotangentPolicy;
use serde::Serialize;

use crate::{AcceleratorArg, ArapArgs, EnergyArg, InitArg, WeightsArg, constraints, input, output};

#[derive(Serialize)]
struct Report {
    vertex_count: usize,
    triangle_count: usize,
    solver_vertex_count: usize,
    constrained_vertex_count: usize,
    pinned_vertex_count: usize,
    factor_nonzeros: usize,
    energy: &'static str,
    accelerator: String,
    initial_guess: String,
    /// The threads the solve ran on (`--threads 0` resolved to the cores the process may use).
    threads: usize,
    precompute_seconds: f64,
    iterations: usize,
    per_iteration_seconds: Vec<f64>,
    /// Energy of the start shape, then after each iteration.
    energies: Vec<f64>,
    stop: &'static str,
    accelerated_steps: usize,
    rejected_steps: usize,
}

/// What both solvers read: the input, its welded mesh, the constraints by solver vertex.
struct Prepared {
    pub data: deform_core::io::MeshData,
    pub welded: deform_core::WeldedMesh,
    pub constraint_count: usize,
    /// Per constrained solver vertex, the input vertex and its target.
    pub by_solver: std::collections::BTreeMap<u32, (u32, Vec3)>,
    pub options: ArapOptions,
}

impl Prepared {
    /// One hard handle holding every constrained vertex (none without constraints), and
    /// their targets.
    pub fn handles(&self) -> (Vec<Handle>, Vec<Vec3>) {
        if self.by_solver.is_empty() {
            return (Vec::new(), Vec::new());
        }
        let vertices: Vec<u32> = self.by_solver.keys().copied().collect();
        let targets = self.by_solver.values().map(|v| v.1).collect();
        (vec![Handle::hard(vertices)], targets)
    }
}

pub fn run(args: &ArapArgs) -> Result<(), String> {
    let prepared = prepare(args)?;
    match args.subspace {
        Some(m) => subspace::run(args, m, &prepared),
        None => run_full(args, &prepared),
    }
}

fn prepare(args: &ArapArgs) -> Result<Prepared, String> {
    if args.iterations == 0 {
        return Err("--iterations must be at least 1".into());
    }
    output::check_count("--iterations", args.iterations, output::MAX_ARAP_ITERATIONS)?;
    output::check_count("--history", args.history, output::MAX_HISTORY)?;
    if !args.tolerance.is_finite() || args.tolerance < 0.0 {
        return Err(format!(
            "--tolerance must be a non-negative number, got {}",
            args.tolerance
        ));
    }
    input::check_output(&args.output)?;
    let outputs: Vec<&std::path::Path> = std::iter::once(args.output.as_path())
        .chain(args.report.as_deref())
        .collect();
    output::refuse_overwrites(&[&args.mesh, &args.constraints], &outputs)?;
    output::check_folders(&outputs, None)?;
    let (data, welded) = input::read_welded(&args.mesh, args.no_weld)?;
    let cons = constraints::read(&args.constraints, data.positions.len())?;
    let by_solver = by_solver_vertex(&cons, &welded)?;
    let energy = match args.energy {
        EnergyArg::Spokes => ArapEnergy::Spokes,
        EnergyArg::SpokesAndRims => ArapEnergy::SpokesAndRims,
        EnergyArg::SmoothRotations => ArapEnergy::SmoothRotations { alpha: args.alpha },
    };
    let options = ArapOptions {
        energy,
        cotangent_policy: match args.weights {
            WeightsArg::Cotangent => CotangentPolicy::Unclamped,
            WeightsArg::Clamped => CotangentPolicy::ClampNegative,
        },
    };
    Ok(Prepared {
        data,
        welded,
        constraint_count: cons.len(),
        by_solver,
        options,
    })
}

/// Constrained input vertices by solver vertex (welded copies must agree).
fn by_solver_vertex(
    cons: &[(u32, Vec3)],
    welded: &deform_core::WeldedMesh,
) -> Result<std::collections::BTreeMap<u32, (u32, Vec3)>, String> {
    let mut by_solver: std::collections::BTreeMap<u32, (u32, Vec3)> = Default::default();
    for &(input, target) in cons {
        let s = welded.to_welded()[input as usize];
        if let Some(&(other, t)) = by_solver.get(&s) {
            if t.as_dvec3().distance(target.as_dvec3())
                > 1e-6 * welded.mesh().bounding_box_diagonal_f64()
            {
                return Err(format!(
                    "vertices {other} and {input} are the same welded vertex but have different targets (use --no-weld)"
                ));
            }
            continue;
        }
        by_solver.insert(s, (input, target));
    }
    Ok(by_solver)
}

fn run_full(args: &ArapArgs, prepared: &Prepared) -> Result<(), String> {
    let par = input::parallelism(args.threads)?;
    let (data, welded) = (&prepared.data, &prepared.welded);
    let (params, accelerator, init) = full_params(args, par);
    let clock = Instant::now();
    let ops =
        Arc::new(ArapOperators::new(welded.mesh(), prepared.options).map_err(|e| e.to_string())?);
    let (handles, handle_targets) = prepared.handles();
    // faer's parallel numeric factorization was slower than the sequential one on 2 cores
    let solver =
        ArapSolver::new(ops, &handles, Parallelism::Sequential).map_err(|e| e.to_string())?;
    let mut targets = solver.targets();
    if !handles.is_empty() {
        targets
            .set_positions(0, &handle_targets)
            .map_err(|e| e.to_string())?;
    }
    let mut ws = solver.workspace(&params);
    let precompute_seconds = clock.elapsed().as_secs_f64();

    let mut positions = welded.mesh().positions().to_vec();
    let report = solver
        .solve(&targets, &mut positions, &mut ws, &params)
        .map_err(|e| e.to_string())?;
    if !report.energy.is_finite() {
        return Err("the solve produced a non-finite energy".into());
    }
    let mut staged = output::Staged::default();
    staged.mesh(
        &args.output,
        &input::unwelded(data, welded, &positions),
        &data.triangles,
    )?;

    if let Some(path) = &args.report {
        let r = Report {
            vertex_count: data.positions.len(),
            triangle_count: data.triangles.len(),
            solver_vertex_count: welded.mesh().vertex_count(),
            constrained_vertex_count: prepared.constraint_count,
            pinned_vertex_count: solver.pinned_vertex_count(),
            factor_nonzeros: solver.factor_nnz(),
            energy: match args.energy {
                EnergyArg::Spokes => "spokes",
                EnergyArg::SpokesAndRims => "spokes-and-rims",
                EnergyArg::SmoothRotations => "smooth-rotations",
            },
            accelerator: format!("{accelerator:?}").to_lowercase(),
            initial_guess: format!("{init:?}").to_lowercase(),
            threads: input::thread_count(par),
            precompute_seconds,
            iterations: report.iterations,
            per_iteration_seconds: ws.iteration_seconds().to_vec(),
            energies: ws.energies().to_vec(),
            stop: stop_name(report.stop),
            accelerated_steps: report.accelerated_steps,
            rejected_steps: report.rejected_steps,
        };
        let json = serde_json::to_string_pretty(&r).map_err(|e| e.to_string())?;
        staged.text(path, &json)?;
    }
    staged.commit()
}

/// The full solver's parameters from the arguments, with the accelerator and start they name.
fn full_params(args: &ArapArgs, par: Parallelism) -> (ArapParams, AcceleratorArg, InitArg) {
    let accelerator = args.accelerator.unwrap_or(if args.accelerate {
        AcceleratorArg::Lbfgs
    } else {
        AcceleratorArg::None
    });
    let init = args.init.unwrap_or(if args.accelerate {
        InitArg::Propagate
    } else {
        InitArg::Moved
    });
    let params = ArapParams {
        max_iterations: args.iterations,
        tolerance: args.tolerance,
        acceleration: match accelerator {
            AcceleratorArg::None => None,
            AcceleratorArg::Lbfgs => Some(Acceleration::Lbfgs {
                history: args.history,
            }),
            AcceleratorArg::Anderson => Some(Acceleration::Anderson {
                history: args.history,
            }),
        },
        parallelism: par,
        initial_guess: match init {
            InitArg::Moved => InitialGuess::Positions,
            InitArg::Propagate => InitialGuess::PropagatedRotations,
        },
        time_budget: None,
    };

    (params, accelerator, init)
}

/// A stop reason as the report names it.
fn stop_name(stop: StopReason) -> &'static str {
    match stop {
        StopReason::Converged => "converged",
        StopReason::MaxIterations => "max-iterations",
        StopReason::AtMinimum => "at-minimum",
        StopReason::TimeBudget => "time-budget",
    }
}
