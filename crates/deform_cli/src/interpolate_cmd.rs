//! `deform interpolate`.

use deform_core::glam::Vec3;
use deform_core::interpolation::{InterpolationMethod, PoseInterpolator};
use deform_core::io;

use crate::{InterpolateArgs, MethodArg, input};

pub fn run(args: &InterpolateArgs) -> Result<(), String> {
    input::check_output(&args.output)?;
    if args.poses.len() < 2 {
        return Err("give at least two --pose files".into());
    }
    let weights: Vec<f64> = args
        .weights
        .split(',')
        .map(|w| {
            w.trim()
                .parse::<f64>()
                .map_err(|_| format!("--weights: `{w}` is not a number"))
        })
        .collect::<Result<_, _>>()?;
    let mut poses: Vec<Vec<Vec3>> = Vec::with_capacity(args.poses.len());
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    for (k, path) in args.poses.iter().enumerate() {
        let data = io::read_mesh_data(path).map_err(|e| e.to_string())?;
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
    let interp =
        PoseInterpolator::new(&poses, &triangles, args.reference).map_err(|e| e.to_string())?;
    let method = match args.method {
        MethodArg::Linear => InterpolationMethod::Linear,
        MethodArg::Poisson => InterpolationMethod::Poisson,
    };
    let mut out = vec![Vec3::ZERO; interp.vertex_count()];
    interp
        .blend(method, &weights, &mut out, &mut interp.workspace())
        .map_err(|e| e.to_string())?;
    io::write_mesh(&args.output, &out, &triangles).map_err(|e| e.to_string())
}
