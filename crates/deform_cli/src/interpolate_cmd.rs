//! `deform interpolate`.

use deform_core::glam::Vec3;
use deform_core::interpolation::{DihedralParams, InterpolationMethod, PoseInterpolator};
use deform_core::io;

use crate::{InterpolateArgs, MethodArg, input, output};

pub fn run(args: &InterpolateArgs) -> Result<(), String> {
    input::check_output(&args.output)?;
    if args.poses.len() < 2 {
        return Err("give at least two --pose files".into());
    }
    output::check_count("--refine", args.refine, output::MAX_REFINEMENTS)?;
    let inputs: Vec<&std::path::Path> = args.poses.iter().map(|p| p.as_path()).collect();
    output::refuse_overwrites(&inputs, &[&args.output])?;
    let parse = |flag: &str, list: &str| -> Result<Vec<f64>, String> {
        list.split(',')
            .map(|w| {
                let x = w
                    .trim()
                    .parse::<f64>()
                    .map_err(|_| format!("{flag}: `{w}` is not a number"))?;
                if x.is_nan() || x.abs() > output::MAX_WEIGHT {
                    return Err(format!(
                        "{flag}: weight `{w}` is outside [-{m}, {m}]",
                        m = output::MAX_WEIGHT
                    ));
                }
                Ok(x)
            })
            .collect()
    };
    let samples: Vec<Vec<f64>> = match (&args.weights, &args.bake) {
        (Some(w), None) => vec![parse("--weights", w)?],
        (None, Some(b)) => {
            if io::MeshFormat::from_path(&args.output) != Some(io::MeshFormat::Gltf) {
                return Err(format!(
                    "{}: --bake writes morph targets: the output must be .glb or .gltf",
                    args.output.display()
                ));
            }
            b.split(';')
                .filter(|s| !s.trim().is_empty())
                .map(|s| parse("--bake", s))
                .collect::<Result<Vec<_>, _>>()
                .and_then(|samples| {
                    output::check_count("--bake samples", samples.len(), output::MAX_SAMPLES)?;
                    Ok(samples)
                })?
        }
        _ => return Err("give --weights or --bake".into()),
    };
    let mut poses: Vec<Vec<Vec3>> = Vec::with_capacity(args.poses.len());
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    for (k, path) in args.poses.iter().enumerate() {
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
    let mut interp =
        PoseInterpolator::new(&poses, &triangles, args.reference).map_err(|e| e.to_string())?;
    let method = match args.method {
        MethodArg::Linear => InterpolationMethod::Linear,
        MethodArg::Poisson => InterpolationMethod::Poisson,
        MethodArg::Dihedral => InterpolationMethod::Dihedral {
            orthonormalize: !args.no_orthonormalize,
        },
    };
    // one-off blends: solve the frames to convergence rather than to a frame's budget
    interp.set_dihedral_params(DihedralParams {
        refinement_iterations: args.refine,
        ..DihedralParams::converged()
    });
    let mut ws = interp.workspace();
    let mut blends = Vec::with_capacity(samples.len());
    for (k, weights) in samples.iter().enumerate() {
        let mut out = vec![Vec3::ZERO; interp.vertex_count()];
        interp
            .blend(method, weights, &mut out, &mut ws)
            .map_err(|e| format!("blend {k}: {e}"))?;
        if let Some(report) = ws.dihedral_report().filter(|r| !r.converged) {
            eprintln!(
                "warning: blend {k}: the frame solve stopped at residual {:.2e} after {} iterations",
                report.residual, report.iterations
            );
        }
        blends.push(out);
    }
    if args.bake.is_none() {
        return output::write_mesh(&args.output, &blends[0], &triangles);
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
    output::write_with_targets(&args.output, &poses[args.reference], &triangles, &targets)
}
