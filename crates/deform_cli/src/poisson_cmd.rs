//! `deform poisson-deform` and `deform denoise`.

use std::path::Path;
use std::time::Instant;

use deform_core::glam::{DMat4, Vec3};
use deform_core::io::survey::{self, Selection};
use deform_core::linalg::Parallelism;
use deform_core::poisson::{
    BoundaryDeformer, DenoiseParams, HandleTransform, PoissonError, denoise,
};

use crate::{DenoiseArgs, PoissonDeformArgs, constraints, input, output};

pub fn run_deform(args: &PoissonDeformArgs) -> Result<(), String> {
    input::check_output(&args.output)?;
    output::refuse_overwrites(
        &[&args.mesh, &args.constraints, &args.handle_transform],
        &[&args.output],
    )?;
    output::check_folders(&[&args.output], None)?;
    let (data, welded) = input::read_welded(&args.mesh, args.no_weld)?;
    let matrix: DMat4 = survey::read_transform(&args.handle_transform)
        .map_err(|e| input::file_error(&args.handle_transform, e))?;
    let transform = HandleTransform::from_matrix(matrix).map_err(|reason| {
        format!(
            "{}: the handle transform is unusable: {reason}",
            args.handle_transform.display()
        )
    })?;
    let (fixed_input, handle_input) = read_regions(&args.constraints, &data.positions)?;
    if handle_input.is_empty() {
        return Err(format!(
            "{}: no handle vertex (every listed vertex is at its rest position)",
            args.constraints.display()
        ));
    }
    // input vertices -> welded vertices, each once; a welded vertex in both regions is an error
    let to_welded = welded.to_welded();
    let mut role = vec![0u8; welded.mesh().vertex_count()];
    let mut regions: [Vec<u32>; 2] = [Vec::new(), Vec::new()];
    for (r, list) in [&fixed_input, &handle_input].into_iter().enumerate() {
        for &v in list {
            let w = to_welded[v as usize];
            match role[w as usize] {
                0 => {
                    role[w as usize] = r as u8 + 1;
                    regions[r].push(w);
                }
                x if x == r as u8 + 1 => {}
                _ => {
                    return Err(format!(
                        "vertex {v} is both fixed and in the handle (after welding; use --no-weld)"
                    ));
                }
            }
        }
    }
    let clock = Instant::now();
    let (list, transforms): (Vec<Vec<u32>>, Vec<HandleTransform>) = if regions[0].is_empty() {
        (vec![regions[1].clone()], vec![transform])
    } else {
        (regions.to_vec(), vec![HandleTransform::IDENTITY, transform])
    };
    let deformer = BoundaryDeformer::new(welded.mesh(), &list, Parallelism::Sequential)
        .map_err(|e| format!("{}: {e}", args.mesh.display()))?;
    let precompute = clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let mut positions = vec![Vec3::ZERO; welded.mesh().vertex_count()];
    deformer
        .deform(&transforms, &mut positions, &mut deformer.workspace())
        .map_err(|e| e.to_string())?;
    let solve = clock.elapsed().as_secs_f64();
    let mut staged = output::Staged::default();
    staged.mesh(
        &args.output,
        &input::unwelded(&data, &welded, &positions),
        &data.triangles,
    )?;
    staged.commit()?;
    eprintln!(
        "{} vertices: {} fixed, {} handle; precompute {:.1} ms, deform {:.1} ms",
        welded.mesh().vertex_count(),
        regions[0].len(),
        regions[1].len(),
        precompute * 1e3,
        solve * 1e3
    );
    Ok(())
}

/// Fixed and handle input vertices from a survey `.sel` file, or from a constraints file in
/// `deform arap`'s format (a vertex listed at its rest position is fixed, any other is in the
/// handle).
fn read_regions(path: &Path, rest: &[Vec3]) -> Result<(Vec<u32>, Vec<u32>), String> {
    let is_sel = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("sel"));
    let (mut fixed, mut handle) = (Vec::new(), Vec::new());
    if is_sel {
        let sel = survey::read_selection(path, rest.len())
            .map_err(|e| format!("{}: {e}", path.display()))?;
        for (v, s) in sel.iter().enumerate() {
            match s {
                Selection::Fixed => fixed.push(v as u32),
                Selection::Handle => handle.push(v as u32),
                Selection::Free => {}
            }
        }
    } else {
        // in f64: the diagonal of coordinates past 1e19 overflows f32
        let (lo, hi) = deform_core::mesh::bounding_box(rest);
        let tolerance = 1e-6 * lo.as_dvec3().distance(hi.as_dvec3());
        for (v, target) in constraints::read(path, rest.len())? {
            if target.as_dvec3().distance(rest[v as usize].as_dvec3()) <= tolerance {
                fixed.push(v);
            } else {
                handle.push(v);
            }
        }
    }
    Ok((fixed, handle))
}

pub fn run_denoise(args: &DenoiseArgs) -> Result<(), String> {
    input::check_output(&args.output)?;
    output::check_count(
        "--iterations",
        args.iterations,
        output::MAX_DENOISE_ITERATIONS,
    )?;
    output::check_count(
        "--normal-iterations",
        args.normal_iterations,
        output::MAX_DENOISE_ITERATIONS,
    )?;
    for (option, value) in [
        ("--iterations", args.iterations),
        ("--normal-iterations", args.normal_iterations),
    ] {
        if value == 0 {
            return Err(format!("{option} 0: give at least 1"));
        }
    }
    output::refuse_overwrites(&[&args.mesh], &[&args.output])?;
    output::check_folders(&[&args.output], None)?;
    let (data, welded) = input::read_welded(&args.mesh, args.no_weld)?;
    let params = DenoiseParams {
        iterations: args.iterations,
        normal_iterations: args.normal_iterations,
        normal_sigma: args.sigma,
        spatial_sigma: args.spatial_sigma,
        screening: args.screening,
    };
    let clock = Instant::now();
    let (positions, report) = denoise(welded.mesh(), &params, input::parallelism(args.threads)?)
        .map_err(|e| match e {
            // the option, not the library's field
            PoissonError::InvalidParameter { name, reason } => {
                format!("{}: {reason}", denoise_option(name))
            }
            e => format!("{}: {e}", args.mesh.display()),
        })?;
    let mut staged = output::Staged::default();
    staged.mesh(
        &args.output,
        &input::unwelded(&data, &welded, &positions),
        &data.triangles,
    )?;
    staged.commit()?;
    eprintln!(
        "{} vertices, {} iterations in {:.1} ms; mean normal change per iteration (degrees): {}",
        welded.mesh().vertex_count(),
        params.iterations,
        clock.elapsed().as_secs_f64() * 1e3,
        report
            .mean_normal_change
            .iter()
            .map(|a| format!("{:.2}", a.to_degrees()))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

/// The `denoise` option that sets the `DenoiseParams` field `name`.
fn denoise_option(name: &str) -> String {
    match name {
        "normal_sigma" => "--sigma".to_owned(),
        other => format!("--{}", other.replace('_', "-")),
    }
}
