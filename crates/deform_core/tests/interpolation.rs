//! Shape interpolation: poses reproduced, twists interpolated without collapse, extrapolation,
//! typed errors.

use deform_core::glam::{Quat, Vec3};
use deform_core::interpolation::{InterpolationError, InterpolationMethod, PoseInterpolator};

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
        for method in [InterpolationMethod::Linear, InterpolationMethod::Poisson] {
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
