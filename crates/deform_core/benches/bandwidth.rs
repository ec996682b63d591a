//! How close the ARAP back-substitution is to the memory-bandwidth limit: the factor of each
//! mesh's system (the pattern ARAP factorizes: the mesh's edges and the diagonal, AMD-ordered;
//! the values a diagonally dominant graph Laplacian with the same fill), solved for 3 interleaved
//! right-hand sides as every ARAP global step does. The factor is read twice per solve (forward
//! and backward: its values, and the row indices outside the supernodes' dense blocks); that rate
//! is set against a plain copy of a buffer the factor's size, measured in the same run. One
//! thread, medians of 41 runs; then the same solve on two threads, each substituting half of
//! the factor (`solve_permuted_parallel`), against the split it replaced (one column on one
//! thread, two on the other, each reading the whole factor), in the same run. Last, the same
//! one-thread solve with the factor's values in `f32` (`CholeskyFactor::to_single`), half the
//! values' bytes: how much of the solve's time the bytes read are.
//!
//! `cargo bench -p deform_core --bench bandwidth`

use std::hint::black_box;
use std::sync::Arc;
use std::time::Instant;

mod common;

use common::meshes;
use deform_core::linalg::{CholeskyFactor, Parallelism, SymbolicCholesky, SymmetricPattern};

/// The median of `runs` timings of `f`, in seconds.
fn median_seconds(runs: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let clock = Instant::now();
            f();
            clock.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[runs / 2]
}

fn main() {
    println!(
        "| mesh | vertices | factor nonzeros | factor MiB | 3-column solve | factor read | plain copy | ratio |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let mut splits = Vec::new();
    let mut singles = Vec::new();
    for (name, mesh) in meshes() {
        let n = mesh.vertex_count();
        let edges = mesh.edges();
        let pattern = Arc::new(SymmetricPattern::from_pairs(
            n,
            edges.iter().map(|e| (e[0], e[1])),
        ));
        let mut values = vec![0.0; pattern.nnz()];
        for &[a, b] in &edges {
            let (a, b) = (a as usize, b as usize);
            if let Some(s) = pattern.slot(a, b) {
                values[s] = -1.0;
            }
            values[pattern.diagonal_slot(a)] += 1.0;
            values[pattern.diagonal_slot(b)] += 1.0;
        }
        for i in 0..n {
            values[pattern.diagonal_slot(i)] += 1.0;
        }
        let symbolic = SymbolicCholesky::new(pattern).expect("an edge pattern analyses");
        let factor = CholeskyFactor::new(&symbolic, &values, Parallelism::Sequential)
            .expect("a diagonally dominant matrix factorizes");
        let mut rhs: Vec<[f64; 3]> = (0..n).map(|i| [i as f64, 1.0, -(i as f64)]).collect();
        let solve = median_seconds(41, || {
            factor.solve_permuted(black_box(&mut rhs));
        });
        let single = factor.to_single();
        let mut rhs32: Vec<[f32; 3]> = rhs.iter().map(|r| r.map(|v| v as f32)).collect();
        let solve32 = median_seconds(41, || {
            single.solve_permuted(black_box(&mut rhs32));
        });
        singles.push(format!(
            "| {name} | {:.2} ms | {:.2} ms ({:.2}x) | {:.1} → {:.1} |",
            solve * 1e3,
            solve32 * 1e3,
            solve32 / solve,
            factor.value_bytes() as f64 / (1 << 20) as f64,
            single.value_bytes() as f64 / (1 << 20) as f64,
        ));
        let mut top = vec![[0.0; 3]; factor.top_rows()];
        let halves = median_seconds(41, || {
            factor.solve_permuted_parallel(black_box(&mut rhs), &mut top);
        });
        let (mut one, mut two) = (vec![[1.0; 1]; n], vec![[1.0; 2]; n]);
        let by_columns = median_seconds(41, || {
            rayon::join(
                || factor.solve_permuted(black_box(&mut one)),
                || factor.solve_permuted(black_box(&mut two)),
            );
        });
        splits.push(format!(
            "| {name} | {:.2} ms | {:.2} ms ({:.2}x) | {:.2} ms ({:.2}x) | {:.1} % |",
            solve * 1e3,
            by_columns * 1e3,
            by_columns / solve,
            halves * 1e3,
            halves / solve,
            100.0 * factor.top_rows() as f64 / n as f64
        ));
        // the whole factor (values, and row indices outside the supernodes' dense blocks),
        // forward and backward
        let bytes = factor.value_bytes();
        let read = 2.0 * bytes as f64;
        let source = vec![1u8; bytes];
        let mut target = vec![0u8; bytes];
        let copy = median_seconds(41, || {
            target.copy_from_slice(black_box(&source));
            black_box(&target);
        });
        let (read_rate, copy_rate) = (read / solve / 1e9, bytes as f64 / copy / 1e9);
        println!(
            "| {name} | {n} | {} | {:.1} | {:.2} ms | {read_rate:.1} GB/s | {copy_rate:.1} GB/s | {:.2} |",
            factor.nnz(),
            bytes as f64 / (1 << 20) as f64,
            solve * 1e3,
            read_rate / copy_rate
        );
    }
    println!();
    println!(
        "| mesh | 3-column solve, one thread | two threads, a column and two | two threads, half the factor each | rows both halves share |"
    );
    println!("|---|---|---|---|---|");
    for line in splits {
        println!("{line}");
    }
    println!();
    println!("| mesh | 3-column solve, f64 factor | f32 factor | factor MiB, f64 → f32 |");
    println!("|---|---|---|---|");
    for line in singles {
        println!("{line}");
    }
}
