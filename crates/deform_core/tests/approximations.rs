//! The approximations a user can pick besides the reduced model, each held to a check on poses
//! nobody chose (the seeded families of `common::families`: the crate's own ARAP folding,
//! twisting, bending and squashing a bundled mesh):
//!
//! * a dihedral frame solve stopped short (a frame's time budget, or its iterations) is shown
//!   only within its residual bound, and a shown frame is within 1 % of the bounding-box
//!   diagonal of the converged blend at the same weights, its mean edge-length error within
//!   1.5 times the converged blend's plus 0.002; one held is refused with nothing written;
//! * refinements (`refinement_iterations`, the command line's `--refine`) are kept only where
//!   they lower the edge-length error, and a refined reduced blend stays within the reduced
//!   model's bound;
//! * a Poisson blend whose edges leave the blended lengths by more than its guard (a full turn,
//!   weights far past a fold) is refused with nothing written.

use deform_core::TriMesh;
use deform_core::glam::{Quat, Vec3};
use deform_core::interpolation::{
    DihedralParams, InterpolationError, InterpolationMethod, PoseInterpolator, ReducedCertificate,
    ReducedInterpolator, ReducedOptions, ReducedParams,
};

mod common;

use common::families::family;

const DIHEDRAL: InterpolationMethod = InterpolationMethod::Dihedral {
    orthonormalize: true,
};

fn diagonal(p: &[Vec3]) -> f64 {
    let (lo, hi) = p
        .iter()
        .fold((Vec3::MAX, Vec3::MIN), |(l, h), p| (l.min(*p), h.max(*p)));
    f64::from(lo.distance(hi))
}

/// The converged dihedral blend at `weights`.
fn converged(interp: &PoseInterpolator, weights: &[f64]) -> Vec<Vec3> {
    let mut out = vec![Vec3::ZERO; interp.vertex_count()];
    let mut ws = interp.workspace();
    ws.set_dihedral_params(DihedralParams::converged());
    interp.blend(DIHEDRAL, weights, &mut out, &mut ws).unwrap();
    out
}

/// Whether the converged dihedral blend itself jumps within 0.005 of `t` (its blends there more
/// than 2 % of the diagonal apart: its placement turning over), where no solve stopped short
/// can be near it.
fn converged_jumps(interp: &PoseInterpolator, t: f64) -> bool {
    let (before, after) = (
        converged(interp, &[0.0, t - 0.005]),
        converged(interp, &[0.0, t + 0.005]),
    );
    f64::from(common::max_distance(&before, &after)) > 0.02 * diagonal(&before)
}

/// Pairs of a seeded family: the rest shape and each of its poses.
fn pairs(mesh: &TriMesh, seed: u64) -> Vec<(String, PoseInterpolator)> {
    family(mesh, seed)
        .into_iter()
        .enumerate()
        .map(|(d, pose)| {
            let set = vec![mesh.positions().to_vec(), pose];
            let interp = PoseInterpolator::new(&set, mesh.triangles(), 0).unwrap();
            (format!("seed {seed}, drag {d}"), interp)
        })
        .collect()
}

fn seeded_pairs() -> Vec<(String, PoseInterpolator)> {
    let bar = deform_core::shapes::box_bar(3, 5);
    let cylinder =
        deform_core::io::read_mesh(common::assets().join("poses/cylinder-skinning/cylinder.obj"))
            .unwrap();
    // DEFORM_SEEDS=N runs N families of the bar instead of two
    let seeds = std::env::var("DEFORM_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2u64);
    let mut all: Vec<_> = (1..=seeds).flat_map(|s| pairs(&bar, s)).collect();
    all.extend(
        pairs(&cylinder, 7)
            .into_iter()
            .map(|(l, i)| (format!("cylinder {l}"), i)),
    );
    all
}

/// A 40-step animation from the rest shape to the pose with one conjugate-gradient iteration a
/// blend (the tightest budget a frame can have), as a game plays it: every shown frame within
/// the bound of the converged blend at its weights, every held one refused with nothing written,
/// and the last weights shown once the next blends finish the solve.
fn animate_one_iteration_a_frame(label: &str, interp: &PoseInterpolator) -> (usize, f64) {
    let mut ws = interp.workspace();
    let params = DihedralParams {
        max_iterations: 1,
        ..DihedralParams::default()
    };
    ws.set_dihedral_params(params);
    let mut out = vec![Vec3::ZERO; interp.vertex_count()];
    let (mut held, mut worst) = (0, 0.0f64);
    for f in 0..=40 {
        let t = f as f64 / 40.0;
        let w = [0.0, t];
        let before = out.clone();
        match interp.blend(DIHEDRAL, &w, &mut out, &mut ws) {
            Ok(()) => {
                let report = ws.dihedral_report().unwrap();
                assert!(
                    report.converged || report.residual <= params.shown_residual,
                    "{label}, frame {f}: {report:?}"
                );
                let full = converged(interp, &w);
                let distance = f64::from(common::max_distance(&out, &full)) / diagonal(&full);
                let (error, full_error) = (
                    interp.edge_length_error(&w, &out).unwrap(),
                    interp.edge_length_error(&w, &full).unwrap(),
                );
                if distance > 0.01 || error > 1.5 * full_error + 0.002 {
                    assert!(
                        converged_jumps(interp, t),
                        "{label}, frame {f}: {distance} of the diagonal from the converged blend, \
                         edge-length error {error} against {full_error} ({report:?})"
                    );
                } else {
                    worst = worst.max(distance);
                }
            }
            Err(InterpolationError::FrameSolveShort {
                residual, bound, ..
            }) => {
                assert!(residual > bound, "{label}, frame {f}");
                assert_eq!(out, before, "{label}, frame {f}: nothing written");
                held += 1;
            }
            Err(e) => panic!("{label}, frame {f}: {e}"),
        }
    }
    // the last weights again, as the frames after an animation blend them: shown within a few
    for _ in 0..50 {
        if interp
            .blend(DIHEDRAL, &[0.0, 1.0], &mut out, &mut ws)
            .is_ok()
        {
            let full = converged(interp, &[0.0, 1.0]);
            let distance = f64::from(common::max_distance(&out, &full)) / diagonal(&full);
            assert!(distance < 0.01, "{label}: the last frame {distance}");
            return (held, worst);
        }
    }
    panic!("{label}: the last weights never shown");
}

#[test]
fn a_frame_solve_stopped_short_is_shown_only_within_its_bound() {
    let mut report = Vec::new();
    for (label, interp) in seeded_pairs() {
        let (held, worst) = animate_one_iteration_a_frame(&label, &interp);
        report.push(format!("{label}: {held} held, worst shown {worst:.1e}"));
    }
    println!("{}", report.join("\n"));
}

#[test]
fn refinements_are_kept_only_where_they_lower_the_edge_length_error() {
    for (label, interp) in seeded_pairs() {
        let mut ws = interp.workspace();
        ws.set_dihedral_params(DihedralParams {
            refinement_iterations: 10,
            ..DihedralParams::converged()
        });
        for t in [-0.25, 0.1, 0.5, 0.9, 1.25] {
            let w = [0.0, t];
            let mut refined = vec![Vec3::ZERO; interp.vertex_count()];
            interp.blend(DIHEDRAL, &w, &mut refined, &mut ws).unwrap();
            let kept = ws.dihedral_report().unwrap().refined.unwrap();
            let plain = converged(&interp, &w);
            let (e, e0) = (
                interp.edge_length_error(&w, &refined).unwrap(),
                interp.edge_length_error(&w, &plain).unwrap(),
            );
            // kept: no worse; undone: the plain reconstruction's shape
            assert!(e <= e0 + 1e-6, "{label} at {t}: refined {e}, plain {e0}");
            if !kept {
                let d = f64::from(common::max_distance(&refined, &plain)) / diagonal(&plain);
                assert!(d < 1e-4, "{label} at {t}: {d}");
            }
        }
    }
}

#[test]
fn a_refined_reduced_blend_stays_within_the_models_bound() {
    let bar = deform_core::shapes::box_bar(3, 5);
    let params = ReducedParams {
        refinement_iterations: 10,
        ..ReducedParams::default()
    };
    let (mut kept, mut undone) = (0, 0);
    for (label, interp) in pairs(&bar, 1) {
        let model = match ReducedInterpolator::new(&interp, &ReducedOptions::default()) {
            Ok(model) => model,
            // refused by its certificate: never shown, refined or not
            Err(InterpolationError::ReducedUncertified { .. }) => continue,
            Err(e) => panic!("{label}: {e}"),
        };
        let certificate = model.certificate();
        let mut ws = model.workspace();
        let mut plain_ws = model.workspace();
        for i in 0..=20 {
            let t = i as f64 / 20.0;
            if certificate
                .discontinuities
                .iter()
                .any(|&(_, from, to)| t >= from - 0.01 && t <= to + 0.01)
            {
                continue;
            }
            let w = [0.0, t];
            let mut out = vec![Vec3::ZERO; interp.vertex_count()];
            let report = model.blend(&w, &params, &mut out, &mut ws).unwrap();
            let mut plain = vec![Vec3::ZERO; interp.vertex_count()];
            let plain_report = model
                .blend(&w, &ReducedParams::default(), &mut plain, &mut plain_ws)
                .unwrap();
            let full = converged(&interp, &w);
            let distance = f64::from(common::max_distance(&out, &full)) / diagonal(&full);
            let (error, full_error) = (
                interp.edge_length_error(&w, &out).unwrap(),
                interp.edge_length_error(&w, &full).unwrap(),
            );
            assert!(
                distance <= ReducedCertificate::DISTANCE_BOUND,
                "{label} at {t}: {distance}"
            );
            assert!(
                error
                    <= ReducedCertificate::EDGE_ERROR_RATIO * full_error
                        + ReducedCertificate::EDGE_ERROR_ALLOWANCE,
                "{label} at {t}: {error} against {full_error}"
            );
            match report.refined {
                Some(true) => {
                    kept += 1;
                    assert!(report.guard_error <= plain_report.guard_error);
                }
                Some(false) => {
                    undone += 1;
                    assert_eq!(out, plain, "{label} at {t}: undone is the plain blend");
                }
                None => panic!("{label} at {t}: refinement asked for"),
            }
        }
    }
    println!("refinements kept {kept}, undone {undone}");
    assert!(kept + undone > 0);
}

/// The bar twisted about its long axis by `angle` at the top, proportionally to height.
fn twisted(mesh: &TriMesh, angle: f32) -> Vec<Vec3> {
    let axis = Vec3::new(0.5, 0.5, 0.0);
    mesh.positions()
        .iter()
        .map(|p| axis + Quat::from_rotation_z(angle * p.z / 4.0) * (*p - axis))
        .collect()
}

#[test]
fn a_poisson_blend_past_its_guard_is_refused_with_nothing_written() {
    let poisson = InterpolationMethod::Poisson;
    let sweep: Vec<f64> = (-4..=24).map(|i| f64::from(i) / 16.0).collect();
    let mut refused = Vec::new();
    let bar = deform_core::shapes::box_bar(4, 4);
    let full_turn = vec![
        bar.positions().to_vec(),
        twisted(&bar, std::f32::consts::TAU),
    ];
    let mut all = seeded_pairs();
    all.push((
        "a full turn".into(),
        PoseInterpolator::new(&full_turn, bar.triangles(), 0).unwrap(),
    ));
    for (label, interp) in &all {
        let mut ws = interp.workspace();
        let mut out = vec![Vec3::splat(7.0); interp.vertex_count()];
        for &t in &sweep {
            let w = [0.0, t];
            let before = out.clone();
            match interp.blend(poisson, &w, &mut out, &mut ws) {
                Ok(()) => {
                    let e = interp.edge_length_error(&w, &out).unwrap();
                    assert!(e <= PoseInterpolator::POISSON_GUARD, "{label} at {t}: {e}");
                }
                Err(InterpolationError::PoissonGuard { error, limit }) => {
                    assert!(error > limit, "{label} at {t}");
                    assert_eq!(out, before, "{label} at {t}: nothing written");
                    refused.push((label.clone(), t));
                }
                Err(e) => panic!("{label} at {t}: {e}"),
            }
        }
    }
    // the full turn's midpoint collapses: refused
    assert!(
        refused.iter().any(|(l, t)| l == "a full turn" && *t == 0.5),
        "{refused:?}"
    );
    // and between the poses of a fold, bend or squash no Poisson blend is refused
    for (label, t) in &refused {
        assert!(
            label == "a full turn" || !(0.0..=1.0).contains(t),
            "{label} at {t}"
        );
    }
}
