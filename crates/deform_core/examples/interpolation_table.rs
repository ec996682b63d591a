//! Midpoint blends of pose pairs, for the README: the mean relative edge-length error and
//! the mean dihedral-angle error (degrees) of the blend at weights (½, ½) against the mean of the
//! two poses' own edge lengths and dihedral angles, for each method; and beside each, the worst
//! frame of a 40-step animation from the first pose to the second (each frame against the
//! poses' lengths and angles blended at its weights), the one a mean can hide.
//!
//! `cargo run --release -p deform_core --example interpolation_table -- A.obj B.obj [A.obj B.obj ...]`
//!
//! The reduced model's rows ("dihedral, reduced") blend with `ReducedParams::default()` and with 10
//! refinement iterations after `ReducedInterpolator::new` with `ReducedOptions::default()` (whose
//! time is not in the rows). "dihedral, 40 iterations a frame" is the frame solve as `PoseBlend`
//! runs it every frame (`DihedralParams::default()`), "one iteration a frame" the tightest
//! budget a frame can have: their midpoint is the animation's frame at ½, and the frames they
//! hold (stopped short past `DihedralParams::shown_residual`, the previous shape kept) are
//! counted. A Poisson or reduced blend its guard refuses is replaced by the converged dihedral
//! blend, and counted.
//!
//! With `DEFORM_TABLE_OBJ=DIR`, each blend is also written to `DIR/<B>_<method>.obj` (`_raw` for
//! the dihedral method without orthonormalization), for pictures.

use deform_core::glam::Vec3;
use deform_core::interpolation::{
    DihedralParams, InterpolationError, InterpolationMethod, InterpolationWorkspace,
    PoseInterpolator, ReducedInterpolator, ReducedOptions, ReducedParams, ReducedWorkspace,
};

const DIHEDRAL: InterpolationMethod = InterpolationMethod::Dihedral {
    orthonormalize: true,
};

/// How a row blends.
#[derive(Clone, Copy)]
enum Row {
    /// A method of the interpolator, frames converged.
    Method(InterpolationMethod),
    /// The dihedral method with at most this many frame-solve iterations a blend.
    Iterations(usize),
    /// The reduced model with these parameters.
    Reduced(ReducedParams),
}

/// What a blend into `out` showed: `Ok(true)` blended as the row asks, `Ok(false)` something
/// else stood in (a guard refused the blend, or a frame was held).
struct Blender<'a> {
    interp: &'a PoseInterpolator,
    reduced: &'a ReducedInterpolator,
    converged: InterpolationWorkspace,
    /// Per iteration count, its workspace.
    budgeted: Vec<(usize, InterpolationWorkspace)>,
    reduced_ws: ReducedWorkspace,
}

impl Blender<'_> {
    fn blend(&mut self, row: Row, t: f64, out: &mut [Vec3]) -> Result<bool, InterpolationError> {
        let w = [1.0 - t, t];
        let result = match row {
            Row::Method(m) => self.interp.blend(m, &w, out, &mut self.converged),
            Row::Iterations(n) => {
                let ws = match self.budgeted.iter().position(|(k, _)| *k == n) {
                    Some(i) => &mut self.budgeted[i].1,
                    None => {
                        let mut ws = self.interp.workspace();
                        ws.set_dihedral_params(DihedralParams {
                            max_iterations: n,
                            ..DihedralParams::default()
                        });
                        self.budgeted.push((n, ws));
                        &mut self.budgeted.last_mut().expect("pushed").1
                    }
                };
                self.interp.blend(DIHEDRAL, &w, out, ws)
            }
            Row::Reduced(params) => self
                .reduced
                .blend(&w, &params, out, &mut self.reduced_ws)
                .map(|_| ()),
        };
        match result {
            Ok(()) => Ok(true),
            // the previous frame stays
            Err(InterpolationError::FrameSolveShort { .. }) => Ok(false),
            Err(
                InterpolationError::PoissonGuard { .. } | InterpolationError::ReducedGuard { .. },
            ) => {
                self.interp.blend(DIHEDRAL, &w, out, &mut self.converged)?;
                Ok(false)
            }
            Err(e) => Err(e),
        }
    }
}

/// A pair's poses and their edge lengths and dihedral angles.
struct Pair {
    mesh: deform_core::TriMesh,
    edges: Vec<[u32; 2]>,
    lengths: [Vec<f32>; 2],
    dihedrals: [Vec<f32>; 2],
}

impl Pair {
    /// The mean relative edge-length error and mean dihedral-angle error (degrees) of `out`
    /// against the poses' blended at `t`.
    fn errors(&self, out: &[Vec3], t: f32) -> (f32, f32) {
        let [la, lb] = &self.lengths;
        let l = lengths(out, &self.edges);
        let edge = l
            .iter()
            .zip(la.iter().zip(lb))
            .map(|(m, (x, y))| {
                let target = (1.0 - t) * x + t * y;
                (m - target).abs() / target
            })
            .sum::<f32>()
            / l.len() as f32;
        let [da, db] = &self.dihedrals;
        let d = dihedrals(out, &self.mesh);
        let angle = d
            .iter()
            .zip(da.iter().zip(db))
            .map(|(m, (x, y))| (m - ((1.0 - t) * x + t * y)).abs().to_degrees())
            .sum::<f32>()
            / d.len() as f32;
        (edge, angle)
    }
}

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
    println!(
        "| poses | method | edge-length error: midpoint / worst of 40 frames | dihedral-angle error: midpoint / worst | midpoint blend time | frames not blended as asked |"
    );
    println!("|---|---|---|---|---|---|");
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
        let pair = Pair {
            lengths: [lengths(&poses[0], &edges), lengths(&poses[1], &edges)],
            dihedrals: [dihedrals(&poses[0], &ma), dihedrals(&poses[1], &ma)],
            edges,
            mesh: ma,
        };
        let reduced = ReducedInterpolator::new(&interp, &ReducedOptions::default())?;
        let mut blender = Blender {
            interp: &interp,
            reduced: &reduced,
            converged: interp.workspace(),
            budgeted: Vec::new(),
            reduced_ws: reduced.workspace(),
        };
        let refined = ReducedParams {
            refinement_iterations: 10,
            ..ReducedParams::default()
        };
        let rows = [
            ("linear", Row::Method(InterpolationMethod::Linear)),
            ("Poisson", Row::Method(InterpolationMethod::Poisson)),
            ("dihedral", Row::Method(DIHEDRAL)),
            (
                "dihedral, frames not orthonormalized",
                Row::Method(InterpolationMethod::Dihedral {
                    orthonormalize: false,
                }),
            ),
            (
                "dihedral, 40 iterations a frame (the default)",
                Row::Iterations(DihedralParams::default().max_iterations),
            ),
            ("dihedral, one iteration a frame", Row::Iterations(1)),
            ("dihedral, reduced", Row::Reduced(ReducedParams::default())),
            ("dihedral, reduced, 10 refinements", Row::Reduced(refined)),
        ];
        let n = pair.mesh.vertex_count();
        for (label, row) in rows {
            // the 40-step animation (the midpoint is its frame 20)
            let mut out = poses[0].clone();
            let mut midpoint = out.clone();
            let (mut worst, mut replaced, mut ms) = ((0.0f32, 0.0f32), 0, 0.0);
            for f in 0..=40 {
                let t = f as f64 / 40.0;
                let start = std::time::Instant::now();
                replaced += usize::from(!blender.blend(row, t, &mut out)?);
                let (e, d) = pair.errors(&out, t as f32);
                worst = (worst.0.max(e), worst.1.max(d));
                if f == 20 {
                    ms = start.elapsed().as_secs_f64() * 1e3;
                    midpoint.copy_from_slice(&out);
                }
            }
            // the rows but the budgeted one blend the midpoint on its own, from cold
            if !matches!(row, Row::Iterations(_)) {
                blender.converged = interp.workspace();
                blender.reduced_ws = reduced.workspace();
                let start = std::time::Instant::now();
                blender.blend(row, 0.5, &mut midpoint)?;
                ms = start.elapsed().as_secs_f64() * 1e3;
            }
            if let Ok(dir) = std::env::var("DEFORM_TABLE_OBJ") {
                write_obj(&dir, b, label, &midpoint, pair.mesh.triangles())?;
            }
            let (edge_err, dih_err) = pair.errors(&midpoint, 0.5);
            let name = |p: &str| {
                std::path::Path::new(p)
                    .file_name()
                    .map(|f| f.to_string_lossy().into_owned())
                    .unwrap_or_default()
            };
            println!(
                "| {} – {} ({n} V) | {label} | {:.2} % / {:.2} % | {dih_err:.2}° / {:.2}° | {ms:.1} ms | {replaced} |",
                name(a),
                name(b),
                edge_err * 100.0,
                worst.0 * 100.0,
                worst.1,
            );
        }
    }
    Ok(())
}

/// `DIR/<B>_<method>.obj` (`_raw` for the dihedral method without orthonormalization).
fn write_obj(
    dir: &str,
    b: &str,
    label: &str,
    out: &[Vec3],
    triangles: &[[u32; 3]],
) -> Result<(), Box<dyn std::error::Error>> {
    let stem = std::path::Path::new(b)
        .file_stem()
        .unwrap_or_default()
        .to_string_lossy()
        .into_owned();
    let suffix = if label.contains("not") {
        "_raw"
    } else if label.contains("refinements") {
        "_reduced_refined"
    } else if label.contains("reduced") {
        "_reduced"
    } else if label.contains("one iteration") {
        "_one_iteration"
    } else if label.contains("iterations") {
        "_budgeted"
    } else {
        ""
    };
    let method = label.split(',').next().unwrap_or(label);
    let path = std::path::Path::new(dir).join(format!("{stem}_{method}{suffix}.obj"));
    deform_core::io::write_mesh(&path, out, triangles)?;
    Ok(())
}
