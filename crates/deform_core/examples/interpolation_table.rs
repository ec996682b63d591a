//! Midpoint blends of pose pairs, for the README: the mean relative edge-length error and
//! the mean dihedral-angle error (degrees) of the blend at weights (½, ½) against the mean of the
//! two poses' own edge lengths and dihedral angles, for each method.
//!
//! `cargo run --release -p deform_core --example interpolation_table -- A.obj B.obj [A.obj B.obj ...]`
//!
//! The reduced model's rows ("dihedral, reduced") blend with `ReducedParams::default()` and with 10
//! refinement iterations after `ReducedInterpolator::new` with `ReducedOptions::default()` (whose
//! time is not in the rows).
//!
//! With `DEFORM_TABLE_OBJ=DIR`, each blend is also written to `DIR/<B>_<method>.obj` (`_raw` for
//! the dihedral method without orthonormalization), for pictures.

use deform_core::glam::Vec3;
use deform_core::interpolation::{
    DihedralParams, InterpolationMethod, PoseInterpolator, ReducedInterpolator, ReducedOptions,
    ReducedParams,
};

fn dihedrals(p: &[Vec3], mesh: &deform_core::TriMesh) -> Vec<f32> {
    let n = deform_core::mesh::triangle_normals(p, mesh.triangles());
    let et = mesh.edge_triangles();
    (0..mesh.edges().len())
        .filter_map(|k| match et.triangles_of(k) {
            [a, b] => Some(n[*a as usize].dot(n[*b as usize]).clamp(-1.0, 1.0).acos()),
            _ => None,
        })
        .collect()
}

fn lengths(p: &[Vec3], edges: &[[u32; 2]]) -> Vec<f32> {
    edges
        .iter()
        .map(|e| p[e[0] as usize].distance(p[e[1] as usize]))
        .collect()
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    println!("| poses | method | edge-length error | dihedral-angle error | blend time |");
    println!("|---|---|---|---|---|");
    for pair in args.chunks(2) {
        let [a, b] = pair else {
            return Err("give the poses in pairs".into());
        };
        let ma = deform_core::io::read_mesh(a)?;
        let mb = deform_core::io::read_mesh(b)?;
        let poses = vec![ma.positions().to_vec(), mb.positions().to_vec()];
        let mut interp = PoseInterpolator::new(&poses, ma.triangles(), 0)?;
        // one-off blends: frames solved to convergence
        interp.set_dihedral_params(DihedralParams::converged());
        let edges = ma.edges();
        let (la, lb) = (lengths(&poses[0], &edges), lengths(&poses[1], &edges));
        let (da, db) = (dihedrals(&poses[0], &ma), dihedrals(&poses[1], &ma));
        let mut out = vec![Vec3::ZERO; ma.vertex_count()];
        let mut ws = interp.workspace();
        let methods = [
            ("linear", InterpolationMethod::Linear),
            ("Poisson", InterpolationMethod::Poisson),
            (
                "dihedral",
                InterpolationMethod::Dihedral {
                    orthonormalize: true,
                },
            ),
            (
                "dihedral, frames not orthonormalized",
                InterpolationMethod::Dihedral {
                    orthonormalize: false,
                },
            ),
        ];
        let reduced = ReducedInterpolator::new(&interp, &ReducedOptions::default())?;
        let mut rws = reduced.workspace();
        let refined = ReducedParams {
            refinement_iterations: 10,
            ..ReducedParams::default()
        };
        let reduced_rows = [
            ("dihedral, reduced", ReducedParams::default()),
            ("dihedral, reduced, 10 refinements", refined),
        ];
        let rows = methods
            .into_iter()
            .map(|(label, method)| (label, Some(method), ReducedParams::default()))
            .chain(reduced_rows.map(|(label, params)| (label, None, params)));
        for (label, method, params) in rows {
            let start = std::time::Instant::now();
            match method {
                Some(method) => interp.blend(method, &[0.5, 0.5], &mut out, &mut ws)?,
                None => {
                    reduced.blend(&[0.5, 0.5], &params, &mut out, &mut rws)?;
                }
            }
            if let Ok(dir) = std::env::var("DEFORM_TABLE_OBJ") {
                let file = format!(
                    "{}_{}.obj",
                    std::path::Path::new(b)
                        .file_stem()
                        .unwrap()
                        .to_string_lossy(),
                    label.split(',').next().unwrap()
                );
                let suffix = if label.contains("not") {
                    "_raw"
                } else if label.contains("refinements") {
                    "_reduced_refined"
                } else if label.contains("reduced") {
                    "_reduced"
                } else {
                    ""
                };
                let path =
                    std::path::Path::new(&dir).join(file.replace(".obj", &format!("{suffix}.obj")));
                deform_core::io::write_mesh(&path, &out, ma.triangles())?;
            }
            let ms = start.elapsed().as_secs_f64() * 1e3;
            let l = lengths(&out, &edges);
            let edge_err = l
                .iter()
                .zip(la.iter().zip(&lb))
                .map(|(m, (x, y))| (m - 0.5 * (x + y)).abs() / (0.5 * (x + y)))
                .sum::<f32>()
                / l.len() as f32;
            let d = dihedrals(&out, &ma);
            let dih_err = d
                .iter()
                .zip(da.iter().zip(&db))
                .map(|(m, (x, y))| (m - 0.5 * (x + y)).abs().to_degrees())
                .sum::<f32>()
                / d.len() as f32;
            let name = |p: &str| {
                std::path::Path::new(p)
                    .file_name()
                    .map(|f| f.to_string_lossy().into_owned())
                    .unwrap_or_default()
            };
            println!(
                "| {} – {} ({} V) | {label} | {:.2} % | {dih_err:.2}° | {ms:.1} ms |",
                name(a),
                name(b),
                ma.vertex_count(),
                edge_err * 100.0
            );
        }
    }
    Ok(())
}
