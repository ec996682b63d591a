//! Agreement with libigl 2.6.3 on the generated bars (and, behind `DEFORM_RESEARCH_DATA`, the
//! deformation-survey bar and cactus) (`arap_precomputation` + `arap_solve`, 10 iterations): the
//! maximum vertex distance stays within 1e-4 of the bounding-box diagonal (libigl fits its
//! rotations in float32, which alone accounts for a few 1e-5).

mod common;

use std::sync::Arc;

use common::*;
use deform_core::arap::{ArapEnergy, ArapOperators, ArapOptions, ArapParams, ArapSolver, Handle};
use deform_core::io;
use deform_core::linalg::Parallelism;
use deform_core::operators::CotangentPolicy;

fn agree(mesh_name: &str, variant: &str, energy: ArapEnergy) -> f64 {
    let fx = fixtures();
    let mesh = match mesh_name {
        "survey_bar" => research_mesh("meshes/deformation-survey/bar.off"),
        "survey_cactus" => research_mesh("meshes/deformation-survey/cactus.off"),
        m => io::read_mesh(fx.join(format!("{m}.obj"))).unwrap(),
    };
    let (idx, targets) = read_constraints(&fx.join(format!("{mesh_name}.txt")));
    let reference = read_f32_positions(&fx.join(format!("{mesh_name}_{variant}.f32")));
    let ops = Arc::new(
        ArapOperators::new(
            &mesh,
            ArapOptions {
                energy,
                cotangent_policy: CotangentPolicy::Unclamped,
            },
        )
        .unwrap(),
    );
    let solver = ArapSolver::new(ops, &[Handle::hard(idx)], Parallelism::Sequential).unwrap();
    let mut t = solver.targets();
    t.set_positions(0, &targets).unwrap();
    let params = ArapParams {
        max_iterations: 10,
        tolerance: 0.0,
        ..Default::default()
    };
    let (x, report, _) = solve_from(&solver, &t, &params, mesh.positions());
    assert_eq!(report.iterations, 10);
    let d = max_relative_distance(&x, &reference, mesh.positions());
    eprintln!("{mesh_name} {variant}: max distance / diagonal = {d:.2e}");
    d
}

fn matches_libigl(data: Data) {
    let meshes = match data {
        Data::Bundled => ["bar5000", "bar5000_jit"],
        Data::Research => ["survey_bar", "survey_cactus"],
    };
    for m in meshes {
        for (variant, energy) in [
            ("spokes", ArapEnergy::Spokes),
            ("spokes_and_rims", ArapEnergy::SpokesAndRims),
        ] {
            let d = agree(m, variant, energy);
            assert!(d < 1e-4, "{m} {variant}: {d}");
        }
    }
}

on_bundled_and_research_data! {
    fn spokes_and_spokes_and_rims_match_libigl_bundled
        / spokes_and_spokes_and_rims_match_libigl_research = matches_libigl;
}

#[test]
fn generated_bar_is_identical_to_the_peers_bar() {
    let ours = deform_core::shapes::box_bar_with_vertices(5000);
    let theirs = io::read_mesh(fixtures().join("bar5000.obj")).unwrap();
    assert_eq!(ours.triangles(), theirs.triangles());
    assert!(max_relative_distance(ours.positions(), theirs.positions(), theirs.positions()) < 1e-7);
}
