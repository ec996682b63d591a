//! ARAP frame after frame, as a game runs it: 4 iterations a frame, the last result passed back,
//! the top handle swaying between rest and a quarter turn pushed sideways, a degree of it a frame.
//! A frame's start refits only the rotations the moved handle reaches; against it, the same frames
//! with every rotation refitted (`ArapWorkspace::forget_fit` before each), the two interleaved
//! frame by frame in the same run so that both see the same machine. Medians of 201 frames, on
//! one thread and on both cores.
//!
//! `cargo bench -p deform_core --bench frames`

use std::sync::Arc;
use std::time::Instant;

mod common;

use common::{handles, meshes};
use deform_core::arap::{ArapOperators, ArapOptions, ArapParams, ArapSolver};
use deform_core::glam::{Affine3A, Quat};
use deform_core::linalg::Parallelism;

const FRAMES: usize = 201;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    println!(
        "| mesh | threads | frame, refitting what moved | refitting every rotation | ratio | energy after the last frame, each way |"
    );
    println!("|---|---|---|---|---|---|");
    for (name, mesh) in meshes() {
        let (hs, motion) = handles(&mesh);
        let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default()).unwrap());
        let solver = ArapSolver::new(ops, &hs, Parallelism::Rayon(0)).unwrap();
        let (scale, turn, shift) = motion.to_scale_rotation_translation();
        for (threads, par) in [(1, Parallelism::Sequential), (2, Parallelism::Rayon(0))] {
            let params = ArapParams {
                max_iterations: 4,
                tolerance: 0.0,
                parallelism: par,
                ..Default::default()
            };
            let mut targets = solver.targets();
            // [refitting what moved, refitting everything]
            let mut ws = [solver.workspace(&params), solver.workspace(&params)];
            let mut x = [mesh.positions().to_vec(), mesh.positions().to_vec()];
            let mut ms = [Vec::with_capacity(FRAMES), Vec::with_capacity(FRAMES)];
            let mut energy = [0.0; 2];
            for frame in 0..FRAMES + 10 {
                let s = (frame as f32).to_radians().sin().abs();
                let pose = Affine3A::from_scale_rotation_translation(
                    scale,
                    Quat::IDENTITY.slerp(turn, s),
                    shift * s,
                );
                targets.set_transform(1, &pose).unwrap();
                for k in 0..2 {
                    if k == 1 {
                        ws[k].forget_fit();
                    }
                    let clock = Instant::now();
                    let report = solver
                        .solve(&targets, &mut x[k], &mut ws[k], &params)
                        .unwrap();
                    // the first frames warm the caches up
                    if frame >= 10 {
                        ms[k].push(clock.elapsed().as_secs_f64() * 1e3);
                    }
                    energy[k] = report.energy;
                }
            }
            let (moved, all) = (median(&mut ms[0]), median(&mut ms[1]));
            println!(
                "| {name} | {threads} | {moved:.2} ms | {all:.2} ms | {:.2} | {:.6e} / {:.6e} |",
                moved / all,
                energy[0],
                energy[1]
            );
        }
    }
}
