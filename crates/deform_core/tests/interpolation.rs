//! Shape interpolation: poses reproduced, twists interpolated without collapse, extrapolation,
//! typed errors.

use deform_core::glam::{Quat, Vec3};
use deform_core::interpolation::{
    DihedralParams, InterpolationError, InterpolationMethod, PoseInterpolator, ReducedCertificate,
    ReducedInterpolator, ReducedOptions, ReducedParams,
};

/// The 1 × 1 × 4 bar twisted about its axis by `angle` at the top, proportionally to height.
fn twisted(mesh: &deform_core::TriMesh, angle: f32) -> Vec<Vec3> {
    let axis = Vec3::new(0.5, 0.5, 0.0);
    mesh.positions()
        .iter()
        .map(|p| {
            let q = Quat::from_rotation_z(angle * p.z / 4.0);
            axis + q * (*p - axis)
        })
        .collect()
}

/// The bar bent about the x axis by `angle` at the top, proportionally to height.
fn bent(mesh: &deform_core::TriMesh, angle: f32) -> Vec<Vec3> {
    let axis = Vec3::new(0.0, 0.5, 0.0);
    mesh.positions()
        .iter()
        .map(|p| axis + Quat::from_rotation_x(angle * p.z / 4.0) * (*p - axis))
        .collect()
}

fn edge_lengths(p: &[Vec3], edges: &[[u32; 2]]) -> Vec<f32> {
    edges
        .iter()
        .map(|e| p[e[0] as usize].distance(p[e[1] as usize]))
        .collect()
}

fn twist_of(p: &[Vec3], mesh: &deform_core::TriMesh) -> f32 {
    // the angle of the top corner (1, 1, 4) about the axis
    let v = (0..p.len())
        .find(|&i| mesh.positions()[i] == Vec3::new(1.0, 1.0, 4.0))
        .unwrap();
    let r = p[v] - Vec3::new(0.5, 0.5, p[v].z);
    let mut a = r.y.atan2(r.x) - std::f32::consts::FRAC_PI_4;
    if a < -0.1 {
        a += std::f32::consts::TAU;
    }
    a
}

#[test]
fn a_weight_vector_selecting_one_pose_reproduces_it() {
    let mesh = deform_core::shapes::box_bar(4, 4);
    let poses = vec![
        mesh.positions().to_vec(),
        twisted(&mesh, 1.0),
        twisted(&mesh, 2.5),
    ];
    let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
    let mut ws = interp.workspace();
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    for (k, pose) in poses.iter().enumerate() {
        let mut w = vec![0.0; 3];
        w[k] = 1.0;
        for method in [
            InterpolationMethod::Linear,
            InterpolationMethod::Poisson,
            InterpolationMethod::Dihedral {
                orthonormalize: true,
            },
            InterpolationMethod::Dihedral {
                orthonormalize: false,
            },
        ] {
            interp.blend(method, &w, &mut out, &mut ws).unwrap();
            let err = out
                .iter()
                .zip(pose)
                .map(|(a, b)| a.distance(*b))
                .fold(0.0, f32::max);
            assert!(err < 1e-4, "pose {k}, {method:?}: {err}");
        }
    }
}

#[test]
fn a_half_turn_twist_interpolates_through_the_turn() {
    let mesh = deform_core::shapes::box_bar(4, 4);
    let edges = mesh.edges();
    let rest_lengths = edge_lengths(mesh.positions(), &edges);
    // a full turn is not handled yet: per-triangle logs cannot carry 2π about the axis composed
    // with the twist's shear rotation (the dihedral method will)
    {
        let degrees = 180f32;
        let angle = degrees.to_radians();
        let poses = vec![mesh.positions().to_vec(), twisted(&mesh, angle)];
        let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
        let mut ws = interp.workspace();
        let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
        interp
            .blend(InterpolationMethod::Poisson, &[0.5, 0.5], &mut out, &mut ws)
            .unwrap();
        // every edge's length stays within 10 % of the range the two poses give it (the log
        // blend of per-triangle rotations does not commute with the shear of a twist: the ends
        // of a half-turn shrink by up to 8.7 %; edge-length interpolation is the dihedral
        // method's job)
        let pose_lengths = edge_lengths(&poses[1], &edges);
        let mid = edge_lengths(&out, &edges);
        let worst = mid
            .iter()
            .zip(rest_lengths.iter().zip(&pose_lengths))
            .map(|(m, (a, b))| {
                let (lo, hi) = (a.min(*b), a.max(*b));
                (lo - m).max(m - hi).max(0.0) / lo
            })
            .fold(0.0, f32::max);
        assert!(
            worst < 0.1,
            "{degrees}: an edge length leaves the poses' range by {worst}"
        );
        // and the shape is close to the bar twisted half-way
        let ideal = twisted(&mesh, angle / 2.0);
        let off = out
            .iter()
            .zip(&ideal)
            .map(|(a, b)| a.distance(*b))
            .fold(0.0, f32::max);
        assert!(off < 0.1, "{degrees}: {off} from the half twist");
        let twist = twist_of(&out, &mesh);
        assert!(
            (twist - angle / 2.0).abs() < 0.05,
            "{degrees}: midpoint twist {twist}"
        );
        // linear blending collapses the cross-section
        interp
            .blend(InterpolationMethod::Linear, &[0.5, 0.5], &mut out, &mut ws)
            .unwrap();
        let shrunk = edge_lengths(&out, &edges)
            .iter()
            .zip(&rest_lengths)
            .map(|(m, r)| m / r)
            .fold(f32::INFINITY, f32::min);
        assert!(
            shrunk < 0.2,
            "{degrees}: linear blend kept {shrunk} of an edge"
        );
        // extrapolation continues the motion
        interp
            .blend(InterpolationMethod::Poisson, &[0.0, 1.5], &mut out, &mut ws)
            .unwrap();
        let twist = twist_of(&out, &mesh).rem_euclid(std::f32::consts::TAU);
        let expected = (1.5 * angle).rem_euclid(std::f32::consts::TAU);
        assert!(
            (twist - expected).abs() < 0.2,
            "{degrees}: extrapolated {twist} vs {expected}"
        );
    }
}

#[test]
fn bad_poses_and_weights_are_named() {
    let mesh = deform_core::shapes::box_bar(2, 2);
    let p = mesh.positions().to_vec();
    let t = mesh.triangles();
    let short = p[..p.len() - 1].to_vec();
    assert_eq!(
        PoseInterpolator::new(&[p.clone(), short], t, 0).unwrap_err(),
        InterpolationError::VertexCount {
            pose: 1,
            expected: p.len(),
            found: p.len() - 1
        }
    );
    let mut flat = p.clone();
    let [a, b, c] = t[3];
    flat[c as usize] = flat[a as usize].lerp(flat[b as usize], 0.5);
    assert!(matches!(
        PoseInterpolator::new(&[p.clone(), flat], t, 0).unwrap_err(),
        InterpolationError::DegenerateTriangle { pose: 1, .. }
    ));
    let interp = PoseInterpolator::new(&[p.clone(), p.clone()], t, 0).unwrap();
    let mut out = p.clone();
    let mut ws = interp.workspace();
    assert!(matches!(
        interp.blend(InterpolationMethod::Poisson, &[0.5], &mut out, &mut ws),
        Err(InterpolationError::WeightCount {
            expected: 2,
            found: 1
        })
    ));
    assert!(matches!(
        interp.blend(
            InterpolationMethod::Poisson,
            &[0.5, f64::NAN],
            &mut out,
            &mut ws
        ),
        Err(InterpolationError::NonFiniteWeight { index: 1, .. })
    ));
    assert_eq!(out, p, "the output is untouched on error");
    assert!(matches!(
        PoseInterpolator::new(std::slice::from_ref(&p), t, 3),
        Err(InterpolationError::Reference { .. })
    ));
}

/// The twist of the top cap relative to the bottom cap about the bar's axis, unwrapped to the
/// `2π` equivalent nearest `near`.
fn relative_twist(p: &[Vec3], mesh: &deform_core::TriMesh, near: f32) -> f32 {
    let rest = mesh.positions();
    let cap = |z: f32| -> (Vec3, usize) {
        let vs: Vec<usize> = (0..p.len()).filter(|&i| rest[i].z == z).collect();
        let centre = vs.iter().map(|&i| p[i]).sum::<Vec3>() / vs.len() as f32;
        let corner = vs
            .iter()
            .copied()
            .find(|&i| rest[i].x == 1.0 && rest[i].y == 1.0)
            .unwrap();
        (centre, corner)
    };
    let (bottom, bc) = cap(0.0);
    let (top, tc) = cap(4.0);
    let axis = (top - bottom).normalize();
    let flat = |v: Vec3| (v - axis * v.dot(axis)).normalize();
    let (a, b) = (flat(p[bc] - bottom), flat(p[tc] - top));
    let angle = a.cross(b).dot(axis).atan2(a.dot(b));
    let tau = std::f32::consts::TAU;
    angle + ((near - angle) / tau).round() * tau
}

/// The largest and the mean amount by which `out`'s edge lengths leave the range the two poses
/// give them, relative to the shorter.
fn length_error(out: &[Vec3], a: &[Vec3], b: &[Vec3], edges: &[[u32; 2]]) -> (f32, f32) {
    let (la, lb, lo) = (
        edge_lengths(a, edges),
        edge_lengths(b, edges),
        edge_lengths(out, edges),
    );
    let errors: Vec<f32> = lo
        .iter()
        .zip(la.iter().zip(&lb))
        .map(|(m, (a, b))| {
            let (lo, hi) = (a.min(*b), a.max(*b));
            (lo - m).max(m - hi).max(0.0) / lo
        })
        .collect();
    (
        errors.iter().copied().fold(0.0, f32::max),
        errors.iter().sum::<f32>() / errors.len() as f32,
    )
}

#[test]
fn the_dihedral_method_interpolates_half_and_full_turns() {
    let mesh = deform_core::shapes::box_bar(4, 4);
    let edges = mesh.edges();
    let n = mesh.vertex_count();
    // (twist, worst edge-length error allowed at the midpoint without refinement, bottom-cap
    // drift allowed): the blended lengths and angles of a full turn are not exactly realisable,
    // and the linear reconstruction spreads the difference (measured: worst 2.5 %, mean 0.39 %;
    // for the half turn 0.87 % and 0.13 %); 32 local/global refinements bring every edge within
    // 1 % of the poses' range (measured 0.96 % and 0.46 %)
    for (degrees, worst_allowed, drift_allowed) in [(180f32, 0.01, 0.1), (360.0, 0.03, 0.45)] {
        let angle = degrees.to_radians();
        let poses = vec![mesh.positions().to_vec(), twisted(&mesh, angle)];
        let mut interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
        let mut ws = interp.workspace();
        let mut out = vec![Vec3::ZERO; n];
        for refinement_iterations in [0, 32] {
            interp.set_dihedral_params(DihedralParams {
                refinement_iterations,
                ..Default::default()
            });
            let method = InterpolationMethod::Dihedral {
                orthonormalize: true,
            };
            shown_blend(&interp, method, &[0.0, 0.5], &mut out, &mut ws);
            let (worst, mean) = length_error(&out, &poses[0], &poses[1], &edges);
            let label = format!("{degrees}°, {refinement_iterations} refinements");
            assert!(mean < 0.005, "{label}: mean edge-length error {mean}");
            assert!(
                worst < worst_allowed,
                "{label}: worst edge-length error {worst}"
            );
            let twist = relative_twist(&out, &mesh, angle / 2.0);
            // intrinsic blending gives a little more than half of the twist (the blended lengths
            // are longer than the half twist's)
            assert!(
                (twist - angle / 2.0).abs() < 0.05 * angle,
                "{label}: midpoint twist {twist}"
            );
            // placed where the poses agree: the bottom cap stays near its rest place (measured:
            // 0.05 for the half turn; the full turn's blend is 5 % longer and its axis tilts by
            // a few degrees, which moves the cap by 0.25, refined 0.39)
            let drift = (0..n)
                .filter(|&i| mesh.positions()[i].z == 0.0)
                .map(|i| out[i].distance(poses[0][i]))
                .fold(0.0, f32::max);
            assert!(
                drift < drift_allowed,
                "{label}: the bottom cap moved by {drift}"
            );
            // extrapolation continues the twist (shown once the frame solve, held to 40
            // iterations a blend, is within its bound)
            shown_blend(&interp, method, &[0.0, 1.5], &mut out, &mut ws);
            let twist = relative_twist(&out, &mesh, 1.5 * angle);
            assert!(
                (twist - 1.5 * angle).abs() < 0.1 * 1.5 * angle,
                "{label}: extrapolated twist {twist}"
            );
        }
    }
}

#[test]
fn a_rigid_motion_blends_as_a_rigid_motion() {
    let mesh = deform_core::shapes::box_bar(3, 2);
    let centre = Vec3::new(0.5, 0.5, 1.0);
    let rotation = Quat::from_axis_angle(Vec3::new(1.0, 2.0, 0.5).normalize(), 2.0);
    let shift = Vec3::new(3.0, -1.0, 0.5);
    let moved: Vec<Vec3> = mesh
        .positions()
        .iter()
        .map(|p| rotation * (*p - centre) + centre + shift)
        .collect();
    let poses = vec![mesh.positions().to_vec(), moved];
    let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
    let mut ws = interp.workspace();
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    let half = Quat::IDENTITY.slerp(rotation, 0.5);
    for orthonormalize in [true, false] {
        interp
            .blend(
                InterpolationMethod::Dihedral { orthonormalize },
                &[0.0, 0.5],
                &mut out,
                &mut ws,
            )
            .unwrap();
        let err = mesh
            .positions()
            .iter()
            .zip(&out)
            .map(|(p, o)| (half * (*p - centre) + centre + shift * 0.5).distance(*o))
            .fold(0.0, f32::max);
        assert!(err < 1e-4, "orthonormalize {orthonormalize}: {err}");
    }
}

#[test]
fn a_workspace_can_override_the_dihedral_budget_for_offline_blends() {
    let mesh = deform_core::shapes::box_bar(4, 4);
    let poses = vec![
        mesh.positions().to_vec(),
        twisted(&mesh, 2.0 * std::f32::consts::PI),
    ];
    let mut interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
    // a per-frame budget far too small for a cold start at the far pose
    interp.set_dihedral_params(DihedralParams {
        max_iterations: 2,
        ..Default::default()
    });
    let method = InterpolationMethod::Dihedral {
        orthonormalize: true,
    };
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    let mut frame = interp.workspace();
    // stopped short, far from the answer: refused, nothing written
    match interp.blend(method, &[0.0, 1.0], &mut out, &mut frame) {
        Err(InterpolationError::FrameSolveShort {
            iterations,
            residual,
            bound,
        }) => assert!(iterations == 2 && residual > bound),
        other => panic!("{other:?}"),
    }
    assert!(out.iter().all(|p| *p == Vec3::ZERO));
    assert!(!frame.dihedral_report().unwrap().converged);
    let mut offline = interp.workspace();
    offline.set_dihedral_params(DihedralParams::converged());
    interp
        .blend(method, &[0.0, 1.0], &mut out, &mut offline)
        .unwrap();
    assert!(offline.dihedral_report().unwrap().converged);
    let err = out
        .iter()
        .zip(&poses[1])
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f32::max);
    assert!(err < 1e-4, "{err}");
}

#[test]
fn the_edge_length_error_is_zero_on_a_pose_and_measures_a_shrinking_blend() {
    let mesh = deform_core::shapes::box_bar(4, 4);
    let edges = mesh.edges();
    let poses = vec![mesh.positions().to_vec(), twisted(&mesh, 2.5)];
    let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
    for (k, pose) in poses.iter().enumerate() {
        let mut w = vec![0.0; 2];
        w[k] = 1.0;
        let e = interp.edge_length_error(&w, pose).unwrap();
        assert!(e < 1e-6, "pose {k}: {e}");
    }
    // the linear midpoint of a twist shortens the edges that turn; the error is what a direct
    // count gives, against the mean of the two poses' lengths
    let mut ws = interp.workspace();
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    let w = [0.5, 0.5];
    interp
        .blend(InterpolationMethod::Linear, &w, &mut out, &mut ws)
        .unwrap();
    let (la, lb, lo) = (
        edge_lengths(&poses[0], &edges),
        edge_lengths(&poses[1], &edges),
        edge_lengths(&out, &edges),
    );
    let direct = la
        .iter()
        .zip(&lb)
        .zip(&lo)
        .map(|((a, b), o)| {
            let target = (a + b) / 2.0;
            ((o - target).abs() / target) as f64
        })
        .sum::<f64>()
        / edges.len() as f64;
    let e = interp.edge_length_error(&w, &out).unwrap();
    assert!(e > 0.01, "{e}");
    assert!((e - direct).abs() < 1e-5, "{e} against {direct}");
    // bad input is named
    assert!(interp.edge_length_error(&[1.0], &out).is_err());
    assert!(interp.edge_length_error(&w, &out[1..]).is_err());
}

#[test]
fn a_frame_solve_stopped_short_goes_on_in_the_next_blends_as_one_solve() {
    let mesh = deform_core::shapes::box_bar(4, 4);
    let poses = vec![
        mesh.positions().to_vec(),
        twisted(&mesh, 2.0 * std::f32::consts::PI),
    ];
    let method = InterpolationMethod::Dihedral {
        orthonormalize: true,
    };
    let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
    // blends of the same weights until the frame solve converges: (the last blend, iterations
    // of each blend)
    let until_converged = |params: DihedralParams| {
        let mut ws = interp.workspace();
        ws.set_dihedral_params(params);
        let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
        let mut iterations = Vec::new();
        loop {
            let before = out.clone();
            let blended = interp.blend(method, &[0.0, 1.0], &mut out, &mut ws);
            let report = ws.dihedral_report().unwrap();
            iterations.push(report.iterations);
            if report.converged {
                blended.unwrap();
                return (out, iterations);
            }
            // a frame stopped short far from the answer is not shown
            if let Err(e) = blended {
                assert!(
                    matches!(e, InterpolationError::FrameSolveShort { residual, bound, .. } if residual > bound),
                    "{e}"
                );
                assert_eq!(out, before, "nothing written");
            }
            assert!(iterations.len() < 1000, "never converged");
        }
    };
    // the same frames up to the closest rotations' warm starts (each blend refits them)
    // a cold start at a full turn: the solve, left alone, converges in one blend
    let (expected, one) = until_converged(DihedralParams {
        max_iterations: 10_000,
        ..Default::default()
    });
    assert_eq!(one.len(), 1);
    assert!(one[0] > 3, "{one:?}");
    // no time at all: one iteration a blend, the same solve spread over as many blends
    let (out, spread) = until_converged(DihedralParams {
        time_budget: Some(std::time::Duration::ZERO),
        max_iterations: 10_000,
        ..Default::default()
    });
    assert!(spread.iter().all(|&i| i == 1), "{spread:?}");
    assert_eq!(spread.len(), one[0]);
    assert!(largest_distance(&out, &expected) < 1e-5);
    // and out of iterations: 2 a blend
    let (out, spread) = until_converged(DihedralParams {
        max_iterations: 2,
        ..Default::default()
    });
    assert_eq!(spread.iter().sum::<usize>(), one[0], "{spread:?}");
    assert!(largest_distance(&out, &expected) < 1e-5);
    // time enough: the same as no budget
    let (out, spread) = until_converged(DihedralParams {
        time_budget: Some(std::time::Duration::from_secs(3600)),
        max_iterations: 10_000,
        ..Default::default()
    });
    assert_eq!(spread, one);
    assert!(largest_distance(&out, &expected) < 1e-5);
}

/// A pose set's interpolator (the first pose the reference) and its reduced model, default options.
fn reduced_model(
    mesh: &deform_core::TriMesh,
    poses: &[Vec<Vec3>],
) -> (PoseInterpolator, ReducedInterpolator) {
    let interp = PoseInterpolator::new(poses, mesh.triangles(), 0).unwrap();
    let reduced = ReducedInterpolator::new(&interp, &ReducedOptions::default()).unwrap();
    (interp, reduced)
}

/// Blends `weights` again until the blend is shown, as the frames of a game do: a dihedral frame
/// solve stopped short and held goes on in the next blend with the same weights.
fn shown_blend(
    interp: &PoseInterpolator,
    method: InterpolationMethod,
    weights: &[f64],
    out: &mut [Vec3],
    ws: &mut deform_core::interpolation::InterpolationWorkspace,
) {
    for _ in 0..100 {
        match interp.blend(method, weights, out, ws) {
            Ok(()) => return,
            Err(InterpolationError::FrameSolveShort { .. }) => {}
            Err(e) => panic!("{weights:?}: {e}"),
        }
    }
    panic!("{weights:?}: not shown in 100 blends");
}

fn largest_distance(a: &[Vec3], b: &[Vec3]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| x.distance(*y))
        .fold(0.0, f32::max)
}

const DIHEDRAL: InterpolationMethod = InterpolationMethod::Dihedral {
    orthonormalize: true,
};

/// The reduced model gives back the poses, follows the converged dihedral blend between and
/// beyond its snapshots (half and full turns, the midpoint not a snapshot), and keeps the
/// dihedral method's bounds on the twist tests.
#[test]
fn the_reduced_model_follows_the_converged_dihedral_blend() {
    let mesh = deform_core::shapes::box_bar(4, 4);
    let edges = mesh.edges();
    let n = mesh.vertex_count();
    // the bar's bounding-box diagonal
    let diagonal = 18f32.sqrt();
    let params = ReducedParams::default();
    for (degrees, worst_allowed) in [(180f32, 0.01), (360.0, 0.03)] {
        let angle = degrees.to_radians();
        let poses = vec![mesh.positions().to_vec(), twisted(&mesh, angle)];
        let (interp, reduced) = reduced_model(&mesh, &poses);
        // 9 steps a unit from -1/2 to 3/2, the poses among them, and what the certificate added
        assert!(reduced.snapshot_count() >= 20);
        assert_eq!(
            reduced.snapshot_count(),
            20 + reduced.certificate().refinements
        );
        let mut ws = interp.workspace();
        ws.set_dihedral_params(DihedralParams::converged());
        let mut rws = reduced.workspace();
        let (mut full, mut out) = (vec![Vec3::ZERO; n], vec![Vec3::ZERO; n]);
        for (w, pose) in [(0.0, &poses[0]), (1.0, &poses[1])] {
            reduced
                .blend(&[0.0, w], &params, &mut out, &mut rws)
                .unwrap();
            let off = largest_distance(&out, pose);
            assert!(
                off < 1e-5 * diagonal,
                "{degrees}° at {w}: {off} from the pose"
            );
        }
        for w in [0.5f32, 0.3, 0.9, 1.5] {
            let weights = [0.0, w as f64];
            interp
                .blend(DIHEDRAL, &weights, &mut full, &mut ws)
                .unwrap();
            let report = reduced
                .blend(&weights, &params, &mut out, &mut rws)
                .unwrap();
            assert!(report.converged && report.iterations == 0);
            let label = format!("{degrees}° at {w}");
            // measured: at most 1.3e-3 of the diagonal within the poses' range, 9.8e-3 for the
            // full turn's extrapolation to 1.5 (in the snapshots' last step)
            let off = largest_distance(&out, &full) / diagonal;
            let allowed = if w > 1.0 { 2e-2 } else { 2e-3 };
            assert!(
                off < allowed,
                "{label}: {off} of the diagonal from the dihedral blend"
            );
            let twist = relative_twist(&out, &mesh, w * angle);
            let expected = relative_twist(&full, &mesh, w * angle);
            assert!(
                (twist - expected).abs() < 0.01 * angle,
                "{label}: twist {twist}, the dihedral blend's {expected}"
            );
            if w == 0.5 {
                let (worst, mean) = length_error(&out, &poses[0], &poses[1], &edges);
                let (_, full_mean) = length_error(&full, &poses[0], &poses[1], &edges);
                // the certificate's bound (1.5 times the dihedral blend's, plus 0.002)
                assert!(
                    mean < 1.5 * full_mean + 0.002,
                    "{label}: mean {mean} vs {full_mean}"
                );
                assert!(worst < worst_allowed, "{label}: worst edge {worst}");
            }
        }
    }
}

/// A reduced blend holds no state between blends without refinement: a jump in the weights
/// lands on exactly the shape an animation reaches there, in one blend.
#[test]
fn a_jump_in_the_weights_lands_on_the_animated_shape_at_once() {
    let mesh = deform_core::shapes::box_bar(4, 4);
    let n = mesh.vertex_count();
    let poses = vec![
        mesh.positions().to_vec(),
        twisted(&mesh, 2.0 * std::f32::consts::PI),
    ];
    let (_, reduced) = reduced_model(&mesh, &poses);
    let params = ReducedParams::default();
    let (mut animated, mut jumped) = (vec![Vec3::ZERO; n], vec![Vec3::ZERO; n]);
    let mut ws = reduced.workspace();
    for step in 0..=38 {
        let w = 0.1 + 0.8 * step as f64 / 38.0;
        reduced
            .blend(&[0.0, w], &params, &mut animated, &mut ws)
            .unwrap();
    }
    let mut ws = reduced.workspace();
    reduced
        .blend(&[0.0, 0.1], &params, &mut jumped, &mut ws)
        .unwrap();
    reduced
        .blend(&[0.0, 0.9], &params, &mut jumped, &mut ws)
        .unwrap();
    assert_eq!(animated, jumped);
}

/// With three poses mixed, the coefficients are interpolated, not solved; refinement brings the edge lengths
/// closer to the blended ones and lowers its energy.
#[test]
fn refinement_brings_mixed_poses_closer_to_the_blended_lengths() {
    let mesh = deform_core::shapes::box_bar(3, 4);
    let n = mesh.vertex_count();
    let poses = vec![
        mesh.positions().to_vec(),
        twisted(&mesh, std::f32::consts::PI),
        bent(&mesh, std::f32::consts::FRAC_PI_3),
    ];
    let (interp, reduced) = reduced_model(&mesh, &poses);
    // at least 20 along each pose's weight, the reference shared, and sixteen for the pair
    assert!(reduced.snapshot_count() >= 1 + 2 * 19 + 16);
    let weights = [0.0, 0.6, 0.6];
    let mut out = vec![Vec3::ZERO; n];
    let mut ws = reduced.workspace();
    reduced
        .blend(&weights, &ReducedParams::default(), &mut out, &mut ws)
        .unwrap();
    let added = interp.edge_length_error(&weights, &out).unwrap();
    let refined = ReducedParams {
        refinement_iterations: 10,
        ..Default::default()
    };
    let report = reduced
        .blend(&weights, &refined, &mut out, &mut ws)
        .unwrap();
    let error = interp.edge_length_error(&weights, &out).unwrap();
    assert!(report.iterations > 0);
    assert!(report.energy.unwrap() < report.initial_energy.unwrap());
    // the refinement trades the mean for the worst edges: it stays within the certificate's
    // bound of the dihedral blend's mean
    let mut full = vec![Vec3::ZERO; n];
    let mut dws = interp.workspace();
    dws.set_dihedral_params(DihedralParams::converged());
    interp
        .blend(DIHEDRAL, &weights, &mut full, &mut dws)
        .unwrap();
    let full_error = interp.edge_length_error(&weights, &full).unwrap();
    assert!(
        error <= 1.5 * full_error + 0.002 && added <= 1.5 * full_error + 0.002,
        "refined {error}, added {added}, the dihedral blend's {full_error}"
    );
}

/// Options and parameters out of range, and bad weights, are named.
#[test]
fn reduced_options_and_weights_out_of_range_are_named() {
    let mesh = deform_core::shapes::box_bar(2, 2);
    let poses = vec![mesh.positions().to_vec(), twisted(&mesh, 1.0)];
    let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
    let base = ReducedOptions::default();
    for (options, name) in [
        (
            ReducedOptions {
                samples_per_unit: 0,
                ..base
            },
            "samples_per_unit",
        ),
        (
            ReducedOptions {
                samples_per_unit: 65,
                ..base
            },
            "samples_per_unit",
        ),
        (
            ReducedOptions {
                extrapolation: f64::NAN,
                ..base
            },
            "extrapolation",
        ),
        (
            ReducedOptions {
                extrapolation: -0.5,
                ..base
            },
            "extrapolation",
        ),
        (
            ReducedOptions {
                cubature: 0,
                ..base
            },
            "cubature",
        ),
        (
            ReducedOptions {
                bending: f64::INFINITY,
                ..base
            },
            "bending",
        ),
    ] {
        match ReducedInterpolator::new(&interp, &options) {
            Err(InterpolationError::ReducedOption { option, .. }) => assert_eq!(option, name),
            other => panic!("{name}: {other:?}"),
        }
    }
    // 30 poses would take 1 + 29 · 19 + 8 · 28 · 29 snapshots
    let many: Vec<Vec<Vec3>> = (0..30).map(|k| twisted(&mesh, 0.1 * k as f32)).collect();
    let crowd = PoseInterpolator::new(&many, mesh.triangles(), 0).unwrap();
    match ReducedInterpolator::new(&crowd, &base) {
        Err(InterpolationError::ReducedOption { option, value, .. }) => {
            assert_eq!(option, "the snapshot count");
            assert_eq!(value, (1 + 29 * 19 + 8 * 28 * 29) as f64);
        }
        other => panic!("30 poses: {other:?}"),
    }
    let reduced = ReducedInterpolator::new(&interp, &base).unwrap();
    let mut ws = reduced.workspace();
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    let params = ReducedParams::default();
    assert!(matches!(
        reduced.blend(&[0.5], &params, &mut out, &mut ws),
        Err(InterpolationError::WeightCount {
            expected: 2,
            found: 1
        })
    ));
    assert!(matches!(
        reduced.blend(&[0.0, f64::NAN], &params, &mut out, &mut ws),
        Err(InterpolationError::NonFiniteWeight { index: 1, .. })
    ));
    assert!(matches!(
        reduced.blend(&[0.0, 0.5], &params, &mut out[1..], &mut ws),
        Err(InterpolationError::OutputLength { .. })
    ));
    let pulled = ReducedParams {
        refinement_iterations: 3,
        snapshot_weight: -1.0,
        ..params
    };
    assert!(matches!(
        reduced.blend(&[0.0, 0.5], &pulled, &mut out, &mut ws),
        Err(InterpolationError::ReducedOption {
            option: "snapshot_weight",
            ..
        })
    ));
}

/// Two poses moving the same part (a bend and a twist of the whole bar) mixed: the pair's cross
/// term keeps the blend near the converged dihedral blend where the poses' contributions alone
/// would add a bend to a twist.
#[test]
fn mixed_poses_blend_as_the_dihedral_method_mixes_them() {
    let mesh = deform_core::shapes::box_bar(3, 4);
    let n = mesh.vertex_count();
    let diagonal = 18f32.sqrt();
    // a model of mixed poses is either certified, and then within its bound at mixes it was not
    // checked at, or refused at a mix of both poses, never shown
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_3, PI};
    for (bend, twist) in [
        (FRAC_PI_3, PI),
        (FRAC_PI_2, 2.0 * PI),
        (FRAC_PI_3, 0.5 * PI),
    ] {
        let poses = vec![
            mesh.positions().to_vec(),
            twisted(&mesh, twist),
            bent(&mesh, bend),
        ];
        let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
        let reduced = match ReducedInterpolator::new(&interp, &ReducedOptions::default()) {
            Ok(reduced) => reduced,
            Err(InterpolationError::ReducedUncertified {
                weights, distance, ..
            }) => {
                // refused at a mix of both poses, for missing the distance bound its checks hold
                assert!(weights[1] > 0.0 && weights[2] > 0.0, "{weights:?}");
                let bound = ReducedCertificate::CHECK_MARGIN * ReducedCertificate::DISTANCE_BOUND;
                assert!(distance > bound, "{distance}");
                continue;
            }
            Err(e) => panic!("twist {twist}: {e}"),
        };
        let mut ws = interp.workspace();
        ws.set_dihedral_params(DihedralParams::converged());
        let mut rws = reduced.workspace();
        let (mut full, mut out) = (vec![Vec3::ZERO; n], vec![Vec3::ZERO; n]);
        for weights in [
            [0.0, 0.49, 0.49],
            [0.0, 0.3, 0.7],
            [0.0, 1.0, 1.0],
            [0.0, 0.9, 0.2],
        ] {
            interp
                .blend(DIHEDRAL, &weights, &mut full, &mut ws)
                .unwrap();
            reduced
                .blend(&weights, &ReducedParams::default(), &mut out, &mut rws)
                .unwrap();
            let off = largest_distance(&out, &full) / diagonal;
            assert!(
                off < 0.01,
                "{weights:?}: {off} of the diagonal from the dihedral blend"
            );
        }
    }
}
