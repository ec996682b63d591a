//! Denoising table for the README: seeded Gaussian noise along the normals of meshes given on the command line,
//! then `poisson::denoise` with its default parameters against uniform Laplacian smoothing at
//! its best iteration count (best for each metric separately).
//!
//! `cargo run --release -p deform_core --example denoise_table -- MESH... [--noise 0.2,0.3]`
//! (noise as a fraction of the mean edge length; `--params IT,NI,SIGMA,SCREENING` overrides the
//! defaults).

use deform_core::TriMesh;
use deform_core::glam::Vec3;
use deform_core::linalg::Parallelism;
use deform_core::poisson::{DenoiseParams, add_normal_noise, denoise, uniform_laplacian_smoothing};

/// Mean vertex distance to the clean mesh (per mille of the bounding-box diagonal) and mean
/// face-normal angle error (degrees).
fn metrics(clean: &TriMesh, p: &[Vec3]) -> (f32, f32) {
    let diag = clean.bounding_box_diagonal();
    let d = p
        .iter()
        .zip(clean.positions())
        .map(|(a, b)| a.distance(*b))
        .sum::<f32>()
        / p.len() as f32
        / diag
        * 1000.0;
    let n0 = clean.triangle_normals();
    let n1 = deform_core::mesh::triangle_normals(p, clean.triangles());
    let e = n0
        .iter()
        .zip(&n1)
        .map(|(a, b)| a.dot(*b).clamp(-1.0, 1.0).acos().to_degrees())
        .sum::<f32>()
        / n0.len() as f32;
    (d, e)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut meshes = Vec::new();
    let mut noises = vec![0.2f32, 0.3];
    let mut params = DenoiseParams::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--noise" {
            let list = args.next().ok_or("--noise needs a value")?;
            noises = list.split(',').map(str::parse).collect::<Result<_, _>>()?;
        } else if a == "--params" {
            // iterations,normal_iterations,normal_sigma,screening
            let list = args.next().ok_or("--params needs a value")?;
            let v: Vec<f64> = list.split(',').map(str::parse).collect::<Result<_, _>>()?;
            let [it, ni, s, sc] = v[..] else {
                return Err("--params takes 4 numbers".into());
            };
            params.iterations = it as usize;
            params.normal_iterations = ni as usize;
            params.normal_sigma = s;
            params.screening = sc;
        } else {
            meshes.push(a);
        }
    }
    println!(
        "| mesh | noise (× mean edge) | noisy: distance ‰, normal ° | Laplacian, best distance (steps) | Laplacian, best normals (steps) | Poisson denoise | time |"
    );
    println!("|---|---|---|---|---|---|---|");
    for path in &meshes {
        let clean = deform_core::io::read_mesh(path)?;
        let edge = clean.mean_edge_length() as f32;
        for &noise in &noises {
            let mut noisy = clean.clone();
            noisy.set_positions(&add_normal_noise(&clean, noise * edge, 1))?;
            let (d0, n0) = metrics(&clean, noisy.positions());
            let steps = uniform_laplacian_smoothing(&noisy, 0.5, 50);
            let lap: Vec<(f32, f32)> = steps.iter().map(|s| metrics(&clean, s)).collect();
            let (kd, bd) = lap
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.0.total_cmp(&b.1.0))
                .unwrap();
            let (kn, bn) = lap
                .iter()
                .enumerate()
                .min_by(|a, b| a.1.1.total_cmp(&b.1.1))
                .unwrap();
            let start = std::time::Instant::now();
            let (out, _) = denoise(&noisy, &params, Parallelism::Sequential)?;
            let ms = start.elapsed().as_secs_f64() * 1e3;
            let (d, n) = metrics(&clean, &out);
            let name = std::path::Path::new(path)
                .file_name()
                .unwrap()
                .to_string_lossy();
            println!(
                "| {name} ({} V) | {noise} | {d0:.3}, {n0:.1} | {:.3}, {:.1} ({kd}) | {:.3}, {:.1} ({kn}) | **{d:.3}, {n:.1}** | {ms:.0} ms |",
                clean.vertex_count(),
                bd.0,
                bd.1,
                bn.0,
                bn.1
            );
        }
    }
    Ok(())
}
