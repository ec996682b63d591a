//! ARAP precompute and per-iteration cost on generated bars (20k, 80k vertices) and the
//! armadillo (with `DEFORM_RESEARCH_DATA`), one thread and both cores. Per-iteration figures are the
//! `10 iterations` benchmark divided by 10 (it also pays one extra local step).
//!
//! `cargo bench -p deform_core --bench arap`; the side-by-side table against libigl comes from
//! `tools/peers.sh`. `handle_set_changed_50k` times a handle added through the factor in use, and
//! one taken away through it (`ArapSolver::with_handles`), against a factorization.
//! `subspace` times the subspace solver (`arap::subspace`, 24 transforms and 100 rotation
//! clusters, and 40 and 150) beside the full solver's 10 iterations on one thread, in one run
//! (`cargo bench -p deform_core --bench arap -- subspace`): its precompute on the 20k bar
//! (weights, clusters, reduced system) and 10 iterations of a frame on both bars.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

mod common;

use common::{handles, meshes};
use criterion::measurement::WallTime;
use criterion::{BenchmarkGroup, BenchmarkId, Criterion, criterion_group, criterion_main};
use deform_core::arap::subspace::{SubspaceParams, SubspaceSettings, SubspaceSolver};
use deform_core::arap::{Acceleration, ArapOperators, ArapOptions, ArapParams, ArapSolver};
use deform_core::linalg::Parallelism;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("arap");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(8))
        .warm_up_time(Duration::from_secs(1));
    for (name, mesh) in meshes() {
        let (hs, motion) = handles(&mesh);
        group.bench_function(BenchmarkId::new("precompute", name), |b| {
            b.iter(|| {
                let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default()).unwrap());
                black_box(ArapSolver::new(ops, &hs, Parallelism::Sequential).unwrap())
            })
        });
        let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default()).unwrap());
        let solver = ArapSolver::new(ops, &hs, Parallelism::Sequential).unwrap();
        let mut targets = solver.targets();
        targets.set_transform(1, &motion).unwrap();
        for (label, par, acceleration) in [
            ("10_iterations_1_thread", Parallelism::Sequential, None),
            ("10_iterations_2_threads", Parallelism::Rayon(0), None),
            (
                "10_iterations_lbfgs_1_thread",
                Parallelism::Sequential,
                Some(Acceleration::DEFAULT),
            ),
        ] {
            let params = ArapParams {
                max_iterations: 10,
                tolerance: 0.0,
                acceleration,
                parallelism: par,
                ..Default::default()
            };
            let mut ws = solver.workspace(&params);
            let mut x = mesh.positions().to_vec();
            group.bench_function(BenchmarkId::new(label, name), |b| {
                b.iter(|| {
                    x.copy_from_slice(mesh.positions());
                    black_box(solver.solve(&targets, &mut x, &mut ws, &params).unwrap())
                })
            });
        }
    }
    group.finish();
}

/// The 3×3 rotation fit on 20k covariances (half of them planar, like flat one-rings), cold and
/// warm-started from the answer perturbed by 1e-3 rad.
fn rotation_fit(c: &mut Criterion) {
    use deform_core::glam::{DMat3, DVec3};
    use deform_core::rotation::{fit_rotation, fit_rotation_from, fit_rotations_from};
    let mut seed = 1u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    let cs: Vec<DMat3> = (0..20_000)
        .map(|k| {
            let m = DMat3::from_cols_array(&std::array::from_fn(|_| rnd()));
            if k % 2 == 0 {
                DMat3::from_cols(m.x_axis, m.y_axis, DVec3::ZERO)
            } else {
                m
            }
        })
        .collect();
    let guesses: Vec<DMat3> = cs
        .iter()
        .map(|m| fit_rotation(*m).0 * DMat3::from_rotation_y(1e-3))
        .collect();
    let mut group = c.benchmark_group("rotation_fit_20k");
    group.bench_function("exact", |b| {
        b.iter(|| cs.iter().map(|m| fit_rotation(*m).1).sum::<f64>())
    });
    group.bench_function("warm_1e-3", |b| {
        b.iter(|| {
            cs.iter()
                .zip(&guesses)
                .map(|(m, g)| fit_rotation_from(*m, *g).1)
                .sum::<f64>()
        })
    });
    let mut out = vec![DMat3::ZERO; cs.len()];
    group.bench_function("warm_1e-3_four_at_a_time", |b| {
        b.iter(|| {
            fit_rotations_from(&cs, &guesses, &mut out).unwrap();
            black_box(&out);
        })
    });
    group.finish();
}

/// A handle added to a 50k-vertex bar held at both ends (a patch on its side, 22, 86 and 196
/// vertices), and taken away again from a bar factorized with it: the new solver made through
/// the factor in use (`with_handles`) against a factorization of the new set, and ten one-thread
/// iterations with the correction against ten with the new set's own factor.
fn handle_set_changed(c: &mut Criterion) {
    use deform_core::arap::Handle;
    use deform_core::glam::{Affine3A, Vec3};
    let mesh = deform_core::shapes::box_bar_with_vertices(50_000);
    let (lo, hi) = mesh.bounding_box();
    let p = mesh.positions();
    let along = |v: u32| (p[v as usize].z - lo.z) / (hi.z - lo.z);
    let all = 0..mesh.vertex_count() as u32;
    let two = [
        Handle::hard(all.clone().filter(|&v| along(v) < 0.05).collect::<Vec<_>>()),
        Handle::hard(all.clone().filter(|&v| along(v) > 0.95).collect::<Vec<_>>()),
    ];
    let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default()).unwrap());
    let base = ArapSolver::new(ops.clone(), &two, Parallelism::Sequential).unwrap();
    let side = Vec3::new(hi.x, 0.5 * (lo.y + hi.y), 0.5 * (lo.z + hi.z));
    let mut group = c.benchmark_group("handle_set_changed_50k");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(6))
        .warm_up_time(Duration::from_secs(1));
    let params = ArapParams {
        max_iterations: 10,
        tolerance: 0.0,
        ..Default::default()
    };
    let iterations =
        |group: &mut BenchmarkGroup<'_, WallTime>, label: &str, k: usize, solver: &ArapSolver| {
            let mut targets = solver.targets();
            targets
                .set_transform(1, &Affine3A::from_translation(Vec3::new(0.5, 0.0, 0.0)))
                .unwrap();
            let mut ws = solver.workspace(&params);
            let mut x = mesh.positions().to_vec();
            group.bench_function(BenchmarkId::new(label, k), |b| {
                b.iter(|| {
                    x.copy_from_slice(mesh.positions());
                    black_box(solver.solve(&targets, &mut x, &mut ws, &params).unwrap())
                })
            });
        };
    // the set of the two ends alone, which taking the patch away goes back to
    iterations(&mut group, "10_iterations_own_factor", 0, &base);
    group.bench_function(BenchmarkId::new("factorization", 0), |b| {
        b.iter(|| black_box(ArapSolver::new(ops.clone(), &two, Parallelism::Sequential)))
    });
    for radius in [0.05f32, 0.1, 0.15] {
        let patch: Vec<u32> = all
            .clone()
            .filter(|&v| p[v as usize].distance(side) <= radius)
            .collect();
        let k = patch.len();
        let three = [two[0].clone(), two[1].clone(), Handle::hard(patch)];
        let own = ArapSolver::new(ops.clone(), &three, Parallelism::Sequential).unwrap();
        group.bench_function(BenchmarkId::new("factorization", k), |b| {
            b.iter(|| {
                black_box(ArapSolver::new(
                    ops.clone(),
                    &three,
                    Parallelism::Sequential,
                ))
            })
        });
        group.bench_function(BenchmarkId::new("added", k), |b| {
            b.iter(|| black_box(base.with_handles(&three, Parallelism::Sequential)))
        });
        group.bench_function(BenchmarkId::new("taken_away", k), |b| {
            b.iter(|| black_box(own.with_handles(&two, Parallelism::Sequential)))
        });
        let added = base.with_handles(&three, Parallelism::Sequential).unwrap();
        assert_eq!(
            added.held_after_factorization(),
            k,
            "held through the factor"
        );
        let taken_away = own.with_handles(&two, Parallelism::Sequential).unwrap();
        iterations(&mut group, "10_iterations_own_factor", k, &own);
        iterations(&mut group, "10_iterations_added", k, &added);
        if taken_away.shares_factor_with(&own) {
            assert_eq!(taken_away.freed_after_factorization(), k);
            iterations(&mut group, "10_iterations_taken_away", k, &taken_away);
        } else {
            // the correction would read more than its share of the factor per solve
            eprintln!("{k} vertices taken away: factorized (`taken_away/{k}` is a factorization)");
        }
    }
    group.finish();
}

/// The subspace solver beside the full one, one thread, on the bars (see the file's doc).
fn subspace(c: &mut Criterion) {
    let mut group = c.benchmark_group("subspace");
    group
        .sample_size(10)
        .measurement_time(Duration::from_secs(4))
        .warm_up_time(Duration::from_secs(1));
    for (name, mesh) in meshes().into_iter().filter(|m| m.0.starts_with("bar")) {
        let (hs, motion) = handles(&mesh);
        let ops = Arc::new(ArapOperators::new(&mesh, ArapOptions::default()).unwrap());
        let full = ArapSolver::new(ops.clone(), &hs, Parallelism::Sequential).unwrap();
        let mut targets = full.targets();
        targets.set_transform(1, &motion).unwrap();
        let params = ArapParams {
            max_iterations: 10,
            tolerance: 0.0,
            ..Default::default()
        };
        let mut ws = full.workspace(&params);
        let mut x = mesh.positions().to_vec();
        group.bench_function(BenchmarkId::new("full_10_iterations", name), |b| {
            b.iter(|| {
                x.copy_from_slice(mesh.positions());
                black_box(full.solve(&targets, &mut x, &mut ws, &params).unwrap())
            })
        });
        for (m, clusters) in [(24, 100), (40, 150)] {
            let settings = SubspaceSettings {
                functions: m,
                clusters,
                ..Default::default()
            };
            let label = format!("m{m}_c{clusters}");
            if name == "bar20k" {
                group.bench_function(BenchmarkId::new(format!("precompute_{label}"), name), |b| {
                    b.iter(|| {
                        let ops =
                            Arc::new(ArapOperators::new(&mesh, ArapOptions::default()).unwrap());
                        black_box(SubspaceSolver::for_handles(&mesh, ops, &hs, &settings).unwrap())
                    })
                });
            }
            let solver = SubspaceSolver::for_handles(&mesh, ops.clone(), &hs, &settings).unwrap();
            let mut t = solver.targets();
            t.set_transform(1, &motion).unwrap();
            let sp = SubspaceParams {
                max_iterations: 10,
                tolerance: 0.0,
            };
            let mut sws = solver.workspace(&sp);
            group.bench_function(
                BenchmarkId::new(format!("10_iterations_{label}"), name),
                |b| {
                    b.iter(|| {
                        sws.reset();
                        black_box(solver.solve(&t, &mut sws, &sp).unwrap())
                    })
                },
            );
        }
    }
    group.finish();
}

criterion_group!(benches, bench, rotation_fit, handle_set_changed, subspace);
criterion_main!(benches);
