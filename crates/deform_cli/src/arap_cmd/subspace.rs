//! `deform arap --subspace M [--clusters C]`: the subspace solver, its report and certificate.

use std::sync::Arc;
use std::time::Instant;

use deform_core::arap::subspace::{
    Certificate, CertificateBounds, SubspaceParams, SubspaceReport, SubspaceSettings,
    SubspaceSolver, SubspaceWorkspace,
};
use deform_core::arap::{Acceleration, ArapEnergy, ArapOperators, ArapParams, HandleTargets};
use deform_core::glam::Vec3;
use serde::Serialize;

use super::Prepared;
use crate::{ArapArgs, EnergyArg, input, output};

/// The report: the full solver's fields where they apply, then the subspace's own and its
/// certificate.
#[derive(Serialize)]
struct Report {
    vertex_count: usize,
    triangle_count: usize,
    solver_vertex_count: usize,
    constrained_vertex_count: usize,
    energy: &'static str,
    method: &'static str,
    functions: usize,
    clusters: usize,
    max_influences: usize,
    /// The subspace solve runs on one thread.
    threads: usize,
    /// Weights, clusters and the reduced system's factor.
    precompute_seconds: f64,
    iterations: usize,
    per_iteration_seconds: Vec<f64>,
    /// The reduced energy (one rotation per cluster, handle penalties) of the start, then
    /// after each iteration.
    energies: Vec<f64>,
    stop: &'static str,
    certificate: CertificateReport,
}

#[derive(Serialize)]
struct CertificateReport {
    /// The result's ARAP energy measured in full space, comparable with the full solver's.
    full_space_energy: f64,
    /// Largest distance of a constrained vertex from its target, over the diagonal.
    handle_distance: f64,
    compared: bool,
    full_energy: Option<f64>,
    energy_ratio: Option<f64>,
    /// Largest distance from the full solver's result, over the bounding-box diagonal.
    max_distance: Option<f64>,
    full_iterations: Option<usize>,
    full_seconds: Option<f64>,
    distance_bound: f64,
    energy_ratio_bound: f64,
    within_bounds: Option<bool>,
    warnings: Vec<String>,
}

/// The full solver's reference: converged far past a frame's iterations.
fn reference_params() -> ArapParams {
    ArapParams {
        max_iterations: 5000,
        tolerance: 1e-10,
        acceleration: Some(Acceleration::DEFAULT),
        ..Default::default()
    }
}

pub(super) fn run(args: &ArapArgs, m: usize, prepared: &Prepared) -> Result<(), String> {
    if matches!(args.energy, EnergyArg::SmoothRotations) {
        return Err(
            "--subspace solves the spokes or spokes-and-rims energy, not smooth rotations".into(),
        );
    }
    let welded = &prepared.welded;
    let clock = Instant::now();
    let ops =
        Arc::new(ArapOperators::new(welded.mesh(), prepared.options).map_err(|e| e.to_string())?);
    let (handles, handle_targets) = prepared.handles();
    let settings = SubspaceSettings {
        functions: m,
        clusters: args.clusters,
        ..Default::default()
    };
    let solver = SubspaceSolver::for_handles(welded.mesh(), ops, &handles, &settings)
        .map_err(|e| format!("--subspace {m} --clusters {}: {e}", args.clusters))?;
    let mut targets = solver.targets();
    if !handles.is_empty() {
        targets
            .set_positions(0, &handle_targets)
            .map_err(|e| e.to_string())?;
    }
    let params = SubspaceParams {
        max_iterations: args.iterations,
        tolerance: args.tolerance,
    };
    let mut ws = solver.workspace(&params);
    let precompute_seconds = clock.elapsed().as_secs_f64();

    let report = solver
        .solve(&targets, &mut ws, &params)
        .map_err(|e| e.to_string())?;
    let mut positions = vec![Vec3::ZERO; welded.mesh().vertex_count()];
    solver
        .positions(&ws, &mut positions)
        .map_err(|e| e.to_string())?;
    if !report.energy.is_finite() || positions.iter().any(|p| !p.is_finite()) {
        return Err("the subspace solve produced a non-finite result".into());
    }
    let certificate = certify(&solver, &targets, &positions, !args.no_compare)?;
    for w in &certificate.warnings {
        eprintln!("warning: {w}");
    }
    let mut staged = output::Staged::default();
    staged.mesh(
        &args.output,
        &input::unwelded(&prepared.data, welded, &positions),
        &prepared.data.triangles,
    )?;
    if let Some(path) = &args.report {
        let r = report_of(
            prepared,
            &solver,
            &ws,
            &report,
            certificate.report,
            precompute_seconds,
        );
        let json = serde_json::to_string_pretty(&r).map_err(|e| e.to_string())?;
        staged.text(path, &json)?;
    }
    staged.commit()
}

/// The report of a subspace solve.
fn report_of(
    prepared: &Prepared,
    solver: &SubspaceSolver,
    ws: &SubspaceWorkspace,
    report: &SubspaceReport,
    certificate: CertificateReport,
    precompute_seconds: f64,
) -> Report {
    let welded = &prepared.welded;
    Report {
        vertex_count: prepared.data.positions.len(),
        triangle_count: prepared.data.triangles.len(),
        solver_vertex_count: welded.mesh().vertex_count(),
        constrained_vertex_count: prepared.constraint_count,
        energy: match prepared.options.energy {
            ArapEnergy::SpokesAndRims => "spokes-and-rims",
            _ => "spokes",
        },
        method: "subspace",
        functions: solver.function_count(),
        clusters: solver.cluster_count(),
        max_influences: solver.subspace().max_influences(),
        threads: 1,
        precompute_seconds,
        iterations: report.iterations,
        per_iteration_seconds: ws.iteration_seconds().to_vec(),
        energies: ws.energies().to_vec(),
        stop: super::stop_name(report.stop),
        certificate,
    }
}

struct Certified {
    report: CertificateReport,
    warnings: Vec<String>,
}

/// The certificate, against the full solver's converged result when `compare`.
fn certify(
    solver: &SubspaceSolver,
    targets: &HandleTargets,
    positions: &[Vec3],
    compare: bool,
) -> Result<Certified, String> {
    let bounds = CertificateBounds::default();
    let clock = Instant::now();
    let reference = if compare {
        Some(
            solver
                .full_reference(targets, &reference_params())
                .map_err(|e| e.to_string())?,
        )
    } else {
        None
    };
    let full_seconds = clock.elapsed().as_secs_f64();
    let c: Certificate = solver
        .certify(
            targets,
            positions,
            reference.as_ref().map(|r| r.0.as_slice()),
            bounds,
        )
        .map_err(|e| e.to_string())?;
    let warnings: Vec<String> = c.warnings.iter().map(|w| w.to_string()).collect();
    let cmp = c.comparison;
    let report = CertificateReport {
        full_space_energy: c.energy,
        handle_distance: c.handle_distance,
        compared: cmp.is_some(),
        full_energy: cmp.map(|x| x.full_energy),
        energy_ratio: cmp.map(|x| x.energy_ratio),
        max_distance: cmp.map(|x| x.max_distance),
        full_iterations: reference.as_ref().map(|r| r.1.iterations),
        full_seconds: compare.then_some(full_seconds),
        distance_bound: bounds.max_distance,
        energy_ratio_bound: bounds.max_energy_ratio,
        within_bounds: c.within_bounds(),
        warnings: warnings.clone(),
    };
    Ok(Certified { report, warnings })
}
