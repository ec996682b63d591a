//! The reduced model's bound on poses nobody chose: each pose made by the crate's own ARAP from
//! a seeded random drag of a bundled mesh's end (folded, twisted a full turn, bent half a turn,
//! squashed), random pairs and triples of them, and the weights swept densely, the box's ends
//! included. At every swept weight inside the box the model was certified for, its mean
//! edge-length error is at most 1.5 times the converged dihedral blend's plus 0.002, and no
//! vertex is further than 1 % of the dihedral blend's bounding-box diagonal from it.

use deform_core::TriMesh;
use deform_core::glam::Vec3;
use deform_core::interpolation::{
    DihedralParams, InterpolationError, InterpolationMethod, PoseInterpolator, ReducedCertificate,
    ReducedInterpolator, ReducedOptions, ReducedParams,
};

mod common;

use common::families::{Seeded, family};

const DIHEDRAL: InterpolationMethod = InterpolationMethod::Dihedral {
    orthonormalize: true,
};

/// The converged dihedral blend at `weights`.
fn full_blend(interp: &PoseInterpolator, weights: &[f64]) -> Vec<Vec3> {
    let mut full = vec![Vec3::ZERO; interp.vertex_count()];
    let mut ws = interp.workspace();
    ws.set_dihedral_params(DihedralParams::converged());
    interp.blend(DIHEDRAL, weights, &mut full, &mut ws).unwrap();
    full
}

fn diagonal(p: &[Vec3]) -> f64 {
    let (lo, hi) = p
        .iter()
        .fold((Vec3::MAX, Vec3::MIN), |(l, h), p| (l.min(*p), h.max(*p)));
    f64::from(lo.distance(hi))
}

/// The bound at `weights` against the converged dihedral blend, or where it misses.
fn bound(
    interp: &PoseInterpolator,
    reduced: &ReducedInterpolator,
    weights: &[f64],
) -> Result<(), String> {
    let full = full_blend(interp, weights);
    let mut out = vec![Vec3::ZERO; interp.vertex_count()];
    let mut rws = reduced.workspace();
    let report = reduced
        .blend(weights, &ReducedParams::default(), &mut out, &mut rws)
        .map_err(|e| e.to_string())?;
    assert!(report.inside_box, "{weights:?}");
    let full_error = interp.edge_length_error(weights, &full).unwrap();
    let error = interp.edge_length_error(weights, &out).unwrap();
    let distance = f64::from(common::max_distance(&out, &full)) / diagonal(&full);
    if error
        > ReducedCertificate::EDGE_ERROR_RATIO * full_error
            + ReducedCertificate::EDGE_ERROR_ALLOWANCE
    {
        return Err(format!(
            "mean edge-length error {error}, the dihedral blend's {full_error}"
        ));
    }
    if distance > ReducedCertificate::DISTANCE_BOUND {
        return Err(format!(
            "{distance} of the diagonal from the dihedral blend"
        ));
    }
    Ok(())
}

/// Whether the dihedral blend itself jumps within 0.005 of pose `a`'s weight `t`: its blends
/// there more than 2 % of the diagonal apart (its placement turning over). No continuous
/// model follows such a jump to the point; the certificate steps across the jumps it finds.
fn full_blend_jumps(interp: &PoseInterpolator, a: usize, t: f64) -> bool {
    let at = |t| full_blend(interp, &axis(interp.pose_count(), a, t));
    let (before, after) = (at(t - 0.005), at(t + 0.005));
    f64::from(common::max_distance(&before, &after)) > 0.02 * diagonal(&before)
}

fn axis(k: usize, a: usize, t: f64) -> Vec<f64> {
    let mut w = vec![0.0; k];
    w[a] = t;
    w
}

/// The bound over a pair's sweep; a weight where it misses passes only where the dihedral blend
/// itself jumps, and those are few.
fn check_sweep(interp: &PoseInterpolator, reduced: &ReducedInterpolator, label: &str) {
    let certificate = reduced.certificate();
    let weights = sweep(certificate, 1);
    let mut at_jumps = 0;
    for &t in &weights {
        if let Err(miss) = bound(interp, reduced, &[0.0, t]) {
            assert!(
                full_blend_jumps(interp, 1, t),
                "{label} at {t}: {miss}; {certificate:?}"
            );
            at_jumps += 1;
        }
    }
    assert!(
        at_jumps * 20 <= weights.len(),
        "{label}: {at_jumps} of {} weights",
        weights.len()
    );
}

/// Whether pose `a`'s weight `t` lies where the dihedral blend itself jumps.
fn at_a_jump(certificate: &ReducedCertificate, a: usize, t: f64) -> bool {
    certificate
        .discontinuities
        .iter()
        .any(|&(pose, from, to)| pose == a && t >= from && t <= to)
}

/// The weights a pair is swept at: 0, 0.01, …, 1 and the box's ends with points towards them.
fn sweep(certificate: &ReducedCertificate, a: usize) -> Vec<f64> {
    let [lower, upper] = certificate.boxes[a];
    let mut t: Vec<f64> = (0..=100).map(|i| i as f64 / 100.0).collect();
    for f in [0.25, 0.5, 0.75, 1.0] {
        t.extend([f * lower, 1.0 + f * (upper - 1.0)]);
    }
    t.retain(|&t| !at_a_jump(certificate, a, t));
    t
}

/// Random pairs of the family (the rest shape or a pose as the reference) and a random triple,
/// each certified or, for the triple, refused with a typed error; every certified one holds its
/// bound over the sweep.
fn certify_family(mesh: &TriMesh, seed: u64) {
    let poses = family(mesh, seed);
    let mut rng = Seeded(seed ^ 0x9e37_79b9_7f4a_7c15);
    let pick = |rng: &mut Seeded| (rng.next() * poses.len() as f32) as usize % poses.len();
    let rest = mesh.positions().to_vec();
    let (i, j) = (pick(&mut rng), pick(&mut rng));
    let j = if j == i { (j + 1) % poses.len() } else { j };
    let pairs = [
        vec![rest.clone(), poses[i].clone()],
        vec![poses[i].clone(), poses[j].clone()],
    ];
    for (p, set) in pairs.iter().enumerate() {
        let label = format!("seed {seed}, pair {p} (poses {i}, {j})");
        let interp = PoseInterpolator::new(set, mesh.triangles(), 0).unwrap();
        let reduced = ReducedInterpolator::new(&interp, &ReducedOptions::default())
            .unwrap_or_else(|e| panic!("{label}: {e}"));
        let certificate = reduced.certificate();
        assert!(
            certificate.max_distance <= ReducedCertificate::DISTANCE_BOUND,
            "{label}"
        );
        check_sweep(&interp, &reduced, &label);
    }
    let k = pick(&mut rng);
    let triple = vec![
        rest,
        poses[i].clone(),
        poses[(k + 1 + i) % poses.len()].clone(),
    ];
    let label = format!("seed {seed}, triple");
    let interp = PoseInterpolator::new(&triple, mesh.triangles(), 0).unwrap();
    match ReducedInterpolator::new(&interp, &ReducedOptions::default()) {
        Ok(reduced) => {
            for _ in 0..24 {
                let w = [0.0, f64::from(rng.next()), f64::from(rng.next())];
                bound(&interp, &reduced, &w).unwrap_or_else(|m| panic!("{label} at {w:?}: {m}"));
            }
            for t in [0.0, 0.25, 0.5, 0.75, 1.0] {
                let w = [0.0, t, 1.0 - t];
                bound(&interp, &reduced, &w).unwrap_or_else(|m| panic!("{label} at {w:?}: {m}"));
            }
        }
        Err(InterpolationError::ReducedUncertified {
            distance,
            edge_error,
            full_edge_error,
            ..
        }) => {
            // refused because a check missed, never shown
            assert!(
                distance > 0.01 || edge_error > 1.5 * full_edge_error + 0.002,
                "{label}"
            );
        }
        Err(e) => panic!("{label}: {e}"),
    }
}

#[test]
fn the_bound_holds_on_seeded_poses_of_the_bar() {
    let mesh = deform_core::shapes::box_bar(3, 5);
    // DEFORM_SEEDS=N runs N seeds instead of three
    let seeds = std::env::var("DEFORM_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3u64);
    for seed in 1..=seeds {
        certify_family(&mesh, seed);
    }
}

#[test]
fn the_bound_holds_on_seeded_poses_of_the_cylinder() {
    let mesh =
        deform_core::io::read_mesh(common::assets().join("poses/cylinder-skinning/cylinder.obj"))
            .unwrap();
    certify_family(&mesh, 7);
}

/// The bundled skinning poses of the cylinder, whose extrapolation past the second pose turns
/// unsound at about 1.05 and whose dihedral blend turns over near 0.52: certified, and within
/// the bound at 0.95 and 0.98 (where an uncertified model was 11 diagonals off).
#[test]
fn the_bundled_cylinder_pair_is_certified_near_its_poses() {
    let dir = common::assets().join("poses/cylinder-skinning");
    let a = deform_core::io::read_mesh(dir.join("cylinder.obj")).unwrap();
    let b = deform_core::io::read_mesh(dir.join("cylinder-1.obj")).unwrap();
    let poses = vec![a.positions().to_vec(), b.positions().to_vec()];
    let interp = PoseInterpolator::new(&poses, a.triangles(), 0).unwrap();
    let reduced = ReducedInterpolator::new(&interp, &ReducedOptions::default()).unwrap();
    let certificate = reduced.certificate();
    assert!(
        certificate.boxes[1][1] < 1.1 && certificate.boxes[1][1] > 1.0,
        "{certificate:?}"
    );
    for t in [0.02, 0.05, 0.5, 0.9, 0.95, 0.98, 1.02] {
        bound(&interp, &reduced, &[0.0, t]).unwrap_or_else(|m| panic!("cylinder at {t}: {m}"));
    }
    check_sweep(&interp, &reduced, "cylinder");
    // far past the box, the guard refuses the blend rather than showing it
    let mut out = vec![Vec3::ZERO; a.vertex_count()];
    let mut ws = reduced.workspace();
    let before = out.clone();
    match reduced.blend(&[0.0, 1.3], &ReducedParams::default(), &mut out, &mut ws) {
        Err(InterpolationError::ReducedGuard { error, limit }) => assert!(error > limit),
        other => panic!("at 1.3: {other:?}"),
    }
    assert_eq!(out, before, "nothing written");
}
