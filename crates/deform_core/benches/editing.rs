//! The gradient-domain tools: deformation transfer (factorization once per target against one
//! pose), Poisson and dihedral shape interpolation (one blend against the precomputation; the
//! dihedral one as an animation plays it and jumping) and boundary-based deformation, on the horse
//! (16,843 triangles) and a generated bar of about 20k vertices (40k triangles), one thread (the
//! animated dihedral blend also on two); and the dihedral blend's reduced model
//! (`ReducedInterpolator`), built once, animated and jumping.
//!
//! `cargo bench -p deform_core --bench editing`

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use deform_core::TriMesh;
use deform_core::glam::{DQuat, DVec3, Quat, Vec3};
use deform_core::interpolation::{
    DihedralParams, InterpolationError, InterpolationMethod, PoseInterpolator, ReducedInterpolator,
    ReducedOptions, ReducedParams, ReducedReport,
};
use deform_core::linalg::Parallelism;
use deform_core::poisson::{BoundaryDeformer, HandleTransform};
use deform_core::transfer::DeformationTransfer;

fn twisted(mesh: &TriMesh, angle: f32) -> Vec<Vec3> {
    let (lo, hi) = mesh.bounding_box();
    let c = (lo + hi) * 0.5;
    mesh.positions()
        .iter()
        .map(|p| {
            let t = (p.z - lo.z) / (hi.z - lo.z);
            let q = Quat::from_rotation_z(angle * t);
            Vec3::new(c.x, c.y, 0.0) + q * (*p - Vec3::new(c.x, c.y, 0.0))
        })
        .collect()
}

fn meshes() -> Vec<(&'static str, TriMesh, Vec<Vec3>)> {
    let bar = deform_core::shapes::box_bar_with_vertices(20_000);
    let pose = twisted(&bar, 1.5);
    let mut v = vec![("bar20k", bar, pose)];
    // Sumner's horse is research data: measured when DEFORM_RESEARCH_DATA names its folder
    let Some(data) = std::env::var_os("DEFORM_RESEARCH_DATA") else {
        return v;
    };
    let dir = std::path::Path::new(&data).join("poses/horse-camel");
    if let (Ok(r), Ok(p)) = (
        deform_core::io::read_mesh(dir.join("horse-reference.obj")),
        deform_core::io::read_mesh(dir.join("horse-05.obj")),
    ) {
        v.push(("horse", r, p.positions().to_vec()));
    }
    v
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("editing");
    g.sample_size(10).measurement_time(Duration::from_secs(3));
    for (name, mesh, pose) in meshes() {
        let tris = mesh.triangle_count();
        g.bench_function(
            format!("transfer factorize/{name} ({tris} triangles)"),
            |b| b.iter(|| black_box(DeformationTransfer::new(&mesh, &mesh).unwrap())),
        );
        let t = DeformationTransfer::new(&mesh, &mesh).unwrap();
        let mut ws = t.workspace();
        let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
        g.bench_function(format!("transfer one pose/{name}"), |b| {
            b.iter(|| t.transfer(0, black_box(&pose), &mut out, &mut ws).unwrap())
        });
        let poses = vec![mesh.positions().to_vec(), pose.clone()];
        g.bench_function(format!("interpolation precompute/{name}"), |b| {
            b.iter(|| black_box(PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap()))
        });
        let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
        println!(
            "    {name}: the interpolator's factors hold {:.1} MiB",
            interp.factor_bytes() as f64 / (1 << 20) as f64
        );
        let mut iws = interp.workspace();
        g.bench_function(format!("poisson blend/{name}"), |b| {
            b.iter(|| {
                interp
                    .blend(
                        InterpolationMethod::Poisson,
                        black_box(&[0.3, 0.7]),
                        &mut out,
                        &mut iws,
                    )
                    .unwrap()
            })
        });
        // the dihedral method, as an animation plays it: the weight moves by 1/60 per blend (a
        // one-second transition at 60 fps), so each frame solve starts near its answer
        for orthonormalize in [true, false] {
            let method = InterpolationMethod::Dihedral { orthonormalize };
            let label = if orthonormalize {
                ""
            } else {
                ", frames not orthonormalized"
            };
            // with orthonormalized frames also on two threads (the preconditioner's right-hand
            // sides split)
            let threads: &[(&str, Option<Parallelism>)] = if orthonormalize {
                &[("", None), (", 2 threads", Some(Parallelism::Rayon(0)))]
            } else {
                &[("", None)]
            };
            for &(threads_label, parallelism) in threads {
                let mut step = 0usize;
                let mut reports = Vec::new();
                let mut iws = interp.workspace();
                if let Some(parallelism) = parallelism {
                    iws.set_dihedral_params(DihedralParams {
                        parallelism,
                        ..DihedralParams::default()
                    });
                }
                g.bench_function(
                    format!("dihedral blend, animated{label}{threads_label}/{name}"),
                    |b| {
                        b.iter(|| {
                            step += 1;
                            let w = 0.5 - 0.5 * (step as f64 * std::f64::consts::PI / 60.0).cos();
                            interp
                                .blend(method, black_box(&[0.0, w]), &mut out, &mut iws)
                                .or_else(held)
                                .unwrap();
                            reports.push(iws.dihedral_report().unwrap());
                        })
                    },
                );
                print_reports(&reports);
            }
            // and the worst case: jumping between two weight vectors far apart
            let mut flip = false;
            let mut reports = Vec::new();
            let mut iws = interp.workspace();
            g.bench_function(format!("dihedral blend, jumping{label}/{name}"), |b| {
                b.iter(|| {
                    flip = !flip;
                    let w = if flip { 0.9 } else { 0.1 };
                    interp
                        .blend(method, black_box(&[0.0, w]), &mut out, &mut iws)
                        .or_else(held)
                        .unwrap();
                    reports.push(iws.dihedral_report().unwrap());
                })
            });
            print_reports(&reports);
            if orthonormalize {
                jump_within_budgets(name, &interp, method, &mut out);
            }
        }
        reduced_blends(name, &interp, &mut out);
        let (lo, hi) = mesh.bounding_box();
        let h = hi.y - lo.y;
        let p = mesh.positions();
        let bottom: Vec<u32> = (0..p.len() as u32)
            .filter(|&v| p[v as usize].y < lo.y + 0.1 * h)
            .collect();
        let top: Vec<u32> = (0..p.len() as u32)
            .filter(|&v| p[v as usize].y > hi.y - 0.1 * h)
            .collect();
        let d = BoundaryDeformer::new(&mesh, &[bottom, top], Parallelism::Sequential).unwrap();
        let mut bws = d.workspace();
        let turn = HandleTransform::rigid_about(
            ((lo + hi) * 0.5).as_dvec3(),
            DQuat::from_rotation_y(0.8),
            1.0,
            DVec3::ZERO,
        )
        .unwrap();
        g.bench_function(format!("boundary deform/{name}"), |b| {
            b.iter(|| {
                d.deform(&[HandleTransform::IDENTITY, turn], &mut out, &mut bws)
                    .unwrap()
            })
        });
    }
    g.finish();
}

/// The reduced model of the dihedral blend: its build (printed), one blend animated as the
/// dihedral one above and one jumping 0.1 <-> 0.9 (criterion), each frame's iterations, and its
/// distance at the midpoint from the converged dihedral blend.
fn reduced_blends(name: &str, interp: &PoseInterpolator, out: &mut [Vec3]) {
    let reduced = ReducedInterpolator::new(interp, &ReducedOptions::default()).unwrap();
    let (edges, hinges) = reduced.cubature_size();
    let method = InterpolationMethod::Dihedral {
        orthonormalize: true,
    };
    let mut full = vec![Vec3::ZERO; out.len()];
    let mut ws = interp.workspace();
    ws.set_dihedral_params(DihedralParams::converged());
    interp
        .blend(method, &[0.0, 0.5], &mut full, &mut ws)
        .unwrap();
    let mut rws = reduced.workspace();
    let params = ReducedParams::default();
    reduced.blend(&[0.0, 0.5], &params, out, &mut rws).unwrap();
    let (lo, hi) = full
        .iter()
        .fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(*p), hi.max(*p))
        });
    let off = out
        .iter()
        .zip(&full)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f32::max);
    println!(
        "    {name}: reduced model built in {:.2} s: {} snapshots, {} modes, {edges} edges and          {hinges} hinges sampled; at the midpoint {:.2e} of the diagonal from the converged          dihedral blend",
        reduced.build_time().as_secs_f64(),
        reduced.snapshot_count(),
        reduced.mode_count(),
        off / lo.distance(hi)
    );
    let certificate = reduced.certificate();
    println!(
        "    {name}: certificate: {} weights checked, {} snapshots added, at most {:.2e} of the          diagonal from the converged dihedral blend, edge-length excess {:.2e}, box {:?}, {}          jumps of the dihedral blend",
        certificate.checks,
        certificate.refinements,
        certificate.max_distance,
        certificate.max_edge_excess,
        certificate.boxes.last(),
        certificate.discontinuities.len()
    );
    let bytes = reduced.to_bytes(interp);
    let mut c = Criterion::default()
        .sample_size(20)
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_secs(1));
    let mut g = c.benchmark_group("editing");
    println!("    {name}: saved model {:.1} MB", bytes.len() as f64 / 1e6);
    g.bench_function(format!("reduced model load/{name}"), |b| {
        b.iter(|| ReducedInterpolator::from_bytes(black_box(&bytes), interp).unwrap())
    });
    for jumping in [false, true] {
        let (mut step, mut reports) = (0usize, Vec::new());
        let mut rws = reduced.workspace();
        let label = if jumping { "jumping" } else { "animated" };
        g.bench_function(format!("reduced blend, {label}/{name}"), |b| {
            b.iter(|| {
                step += 1;
                let w = if jumping {
                    if step % 2 == 0 { 0.9 } else { 0.1 }
                } else {
                    0.5 - 0.5 * (step as f64 * std::f64::consts::PI / 60.0).cos()
                };
                let report = reduced
                    .blend(black_box(&[0.0, w]), &params, out, &mut rws)
                    .unwrap();
                reports.push(report);
            })
        });
        print_reduced(&reports);
    }
    g.finish();
}

fn print_reduced(reports: &[ReducedReport]) {
    let n = reports.len().max(1) as f64;
    let most = reports.iter().map(|r| r.iterations).max().unwrap_or(0);
    let longest = reports
        .iter()
        .map(|r| r.time.as_secs_f64() * 1e3)
        .fold(0.0, f64::max);
    println!(
        "    {} blends: {:.1} iterations (at most {most}), {:.1} % converged; the longest {longest:.2} ms",
        reports.len(),
        reports.iter().map(|r| r.iterations as f64).sum::<f64>() / n,
        100.0 * reports.iter().filter(|r| r.converged).count() as f64 / n,
    );
}

/// Where the dihedral blends' time went.
/// A jump of the weights (0.1 to 0.9) as a game meets it: each frame's frame solve within a
/// budget (`DihedralParams::time_budget`), going on in the next frames while the weights stay,
/// until it converges; printed, not timed by criterion.
fn jump_within_budgets(
    name: &str,
    interp: &PoseInterpolator,
    method: InterpolationMethod,
    out: &mut [Vec3],
) {
    for budget_ms in [3.0, 8.0, 16.0] {
        let mut ws = interp.workspace();
        ws.set_dihedral_params(DihedralParams::converged());
        interp.blend(method, &[0.0, 0.1], out, &mut ws).unwrap();
        ws.set_dihedral_params(DihedralParams {
            time_budget: Some(Duration::from_secs_f64(budget_ms / 1e3)),
            ..DihedralParams::default()
        });
        let (mut frames, mut iterations, mut longest, mut longest_solve) = (0, 0, 0.0f64, 0.0f64);
        let mut shown_at = None;
        loop {
            let clock = std::time::Instant::now();
            match interp.blend(method, &[0.0, 0.9], out, &mut ws) {
                Ok(()) => {
                    shown_at.get_or_insert(frames + 1);
                }
                Err(e) => held(e).unwrap(),
            }
            let ms = clock.elapsed().as_secs_f64() * 1e3;
            let report = ws.dihedral_report().unwrap();
            frames += 1;
            iterations += report.iterations;
            longest = longest.max(ms);
            longest_solve = longest_solve.max(report.frame_solve.as_secs_f64() * 1e3);
            if report.converged || frames == 1000 {
                break;
            }
        }
        println!(
            "    {name}: a jump 0.1 -> 0.9 with the frame solve within {budget_ms} ms a frame: \
             converged after {frames} frames ({iterations} CG iterations), first shown at frame \
             {shown_at:?} (the frames before held: past the residual a shown frame may have); the \
             longest frame {longest:.1} ms, its frame solve {longest_solve:.1} ms"
        );
    }
}

/// A dihedral blend held short of its bound counts as a frame that showed the previous shape.
fn held(e: InterpolationError) -> Result<(), InterpolationError> {
    match e {
        InterpolationError::FrameSolveShort { .. } => Ok(()),
        e => Err(e),
    }
}

fn print_reports(reports: &[deform_core::interpolation::DihedralReport]) {
    if reports.is_empty() {
        return;
    }
    let n = reports.len().max(1) as f64;
    let mean = |f: &dyn Fn(&deform_core::interpolation::DihedralReport) -> f64| {
        reports.iter().map(f).sum::<f64>() / n
    };
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "    {} blends: {:.1} CG iterations, {:.1} % converged; setup {:.2} ms, frames {:.2} ms, \
         positions {:.2} ms, placement {:.2} ms",
        reports.len(),
        mean(&|r| r.iterations as f64),
        100.0 * mean(&|r| r.converged as u8 as f64),
        mean(&|r| ms(r.setup)),
        mean(&|r| ms(r.frame_solve)),
        mean(&|r| ms(r.positions)),
        mean(&|r| ms(r.placement)),
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
