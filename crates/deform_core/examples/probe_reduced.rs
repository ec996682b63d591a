use deform_core::glam::Vec3;
use deform_core::interpolation::*;
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let a = deform_core::io::read_mesh(&args[1]).unwrap();
    let b = deform_core::io::read_mesh(&args[2]).unwrap();
    let poses = vec![a.positions().to_vec(), b.positions().to_vec()];
    let interp = PoseInterpolator::new(&poses, a.triangles(), 0).unwrap();
    let t0 = std::time::Instant::now();
    let red = ReducedInterpolator::new(&interp, &ReducedOptions::default()).unwrap();
    eprintln!(
        "build {:?} modes {} snaps {}\n{:#?}",
        t0.elapsed(),
        red.mode_count(),
        red.snapshot_count(),
        red.certificate()
    );
    let diag = a.bounding_box_diagonal();
    let n = a.vertex_count();
    let mut out = vec![Vec3::ZERO; n];
    let mut full = vec![Vec3::ZERO; n];
    let mut rws = red.workspace();
    let method = InterpolationMethod::Dihedral {
        orthonormalize: true,
    };
    for s in 0..(if std::env::var("SNAPS").is_ok() {
        red.snapshot_count()
    } else {
        0
    }) {
        let w = red.snapshot_weights(s).unwrap().to_vec();
        if let Err(e) = red.blend(&w, &ReducedParams::default(), &mut out, &mut rws) {
            println!("t {e}");
            continue;
        }
        let mut ws = interp.workspace();
        ws.set_dihedral_params(DihedralParams::converged());
        interp.blend(method, &w, &mut full, &mut ws).unwrap();
        let d = out
            .iter()
            .zip(&full)
            .map(|(x, y)| x.distance(*y))
            .fold(0.0, f32::max);
        let e = interp.edge_length_error(&w, &full).unwrap();
        let er = interp.edge_length_error(&w, &out).unwrap();
        let rep = ws.dihedral_report();
        println!(
            "snap {s} w {:?} dist/diag {:.4} edge_err full {:.4} red {:.4} {:?}",
            w,
            d / diag,
            e,
            er,
            rep.map(|r| (r.iterations, r.converged, r.residual))
        );
    }
    let mut prev = vec![Vec3::ZERO; n];
    let ts: Vec<f64> = std::env::var("TS")
        .map(|v| v.split(',').map(|x| x.parse().unwrap()).collect())
        .unwrap_or_default();
    for &t in &ts {
        let w = vec![0.0, t];
        if let Err(e) = red.blend(&w, &ReducedParams::default(), &mut out, &mut rws) {
            println!("t {t} {e}");
            continue;
        }
        let mut ws = interp.workspace();
        ws.set_dihedral_params(DihedralParams::converged());
        interp.blend(method, &w, &mut full, &mut ws).unwrap();
        let d = out
            .iter()
            .zip(&full)
            .map(|(x, y)| x.distance(*y))
            .fold(0.0, f32::max);
        let jump = full
            .iter()
            .zip(&prev)
            .map(|(x, y)| x.distance(*y))
            .fold(0.0, f32::max)
            / diag;
        let (lo, hi) = full.iter().fold(
            (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
            |(l, h), p| (l.min(*p), h.max(*p)),
        );
        let (rlo, rhi) = out.iter().fold(
            (Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)),
            |(l, h), p| (l.min(*p), h.max(*p)),
        );
        let edges = a.edges();
        let ljump = edges
            .iter()
            .map(|&[i, j]| {
                let (i, j) = (i as usize, j as usize);
                ((full[i] - full[j]).length() - (prev[i] - prev[j]).length()).abs()
                    / (a.positions()[i] - a.positions()[j]).length()
            })
            .sum::<f32>()
            / edges.len() as f32;
        let c1: Vec3 = full.iter().copied().sum::<Vec3>() / n as f32;
        let c0: Vec3 = prev.iter().copied().sum::<Vec3>() / n as f32;
        println!(
            "   ljump {ljump:.5} centroid move {:.4}",
            (c1 - c0).length() / diag
        );
        prev.copy_from_slice(&full);
        println!(
            "t {t:.3} jump {jump:.4} fullbox {:.2} redbox {:.2} dist/diag {:.4} edge full {:.4} red {:.4}",
            (hi - lo).length() / diag,
            (rhi - rlo).length() / diag,
            d / diag,
            interp.edge_length_error(&w, &full).unwrap(),
            interp.edge_length_error(&w, &out).unwrap()
        );
    }
}
