//! Poisson editing: reconstruction (bundled Spot; the bunny behind `DEFORM_RESEARCH_DATA`), and,
//! behind the switch, boundary-based deformation of the survey bar and denoising against uniform
//! Laplacian smoothing.

mod common;

use std::sync::Arc;

use common::{assets, research_data, research_mesh};
use deform_core::TriMesh;
use deform_core::glam::{DMat3, DVec3, Vec3};
use deform_core::io::survey::{Selection, read_selection, read_transform};
use deform_core::linalg::Parallelism;
use deform_core::poisson::{
    BoundaryDeformer, DenoiseParams, HandleTransform, PoissonOperator, PoissonSystem,
    add_normal_noise, denoise, uniform_laplacian_smoothing,
};

#[test]
fn integrating_spots_gradients_gives_spot_back() {
    integrating_the_gradients_gives_the_mesh_back(
        &deform_core::io::read_mesh(assets().join("meshes/spot.obj")).unwrap(),
    );
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn integrating_the_bunnys_gradients_gives_the_bunny_back() {
    integrating_the_gradients_gives_the_mesh_back(&research_mesh("meshes/bunny.off"));
}

fn integrating_the_gradients_gives_the_mesh_back(mesh: &TriMesh) {
    let ops = Arc::new(PoissonOperator::new(mesh).unwrap());
    let anchors = ops.component_anchors();
    let system = PoissonSystem::new(ops.clone(), &anchors, Parallelism::Sequential).unwrap();
    let x = mesh.positions_f64();
    let mut j = vec![DMat3::ZERO; mesh.triangle_count()];
    ops.gradient().jacobians(&x, &mut j).unwrap();
    let mut rhs = vec![DVec3::ZERO; x.len()];
    ops.gradient()
        .divergence_of_jacobians(&j, &mut rhs)
        .unwrap();
    let fixed: Vec<DVec3> = anchors.iter().map(|&a| x[a as usize]).collect();
    let mut scratch = vec![DVec3::ZERO; x.len()];
    system
        .solve_positions(&mut rhs, &fixed, &mut scratch)
        .unwrap();
    let diag = mesh.bounding_box_diagonal() as f64;
    let err = rhs
        .iter()
        .zip(&x)
        .map(|(a, b)| a.distance(*b))
        .fold(0.0, f64::max);
    assert!(err < 1e-8 * diag, "max error {err} (diagonal {diag})");
}

/// The survey bar with its selection: (mesh, fixed, handle, handle transform).
fn survey_bar() -> (TriMesh, Vec<u32>, Vec<u32>, HandleTransform) {
    let dir = research_data().join("meshes/deformation-survey");
    let mesh = deform_core::io::read_mesh(dir.join("bar.off")).unwrap();
    let sel = read_selection(dir.join("bar.sel"), mesh.vertex_count()).unwrap();
    let pick = |s: Selection| -> Vec<u32> {
        (0..sel.len() as u32)
            .filter(|&v| sel[v as usize] == s)
            .collect()
    };
    let h = HandleTransform::from_matrix(read_transform(dir.join("bar.def")).unwrap()).unwrap();
    (
        mesh.clone(),
        pick(Selection::Fixed),
        pick(Selection::Handle),
        h,
    )
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn the_survey_bar_bends_smoothly_under_its_handle_rotation() {
    let (mesh, fixed, handle, h) = survey_bar();
    let d = BoundaryDeformer::new(
        &mesh,
        &[fixed.clone(), handle.clone()],
        Parallelism::Sequential,
    )
    .unwrap();
    let mut out = vec![Vec3::ZERO; mesh.vertex_count()];
    d.deform(
        &[HandleTransform::IDENTITY, h],
        &mut out,
        &mut d.workspace(),
    )
    .unwrap();
    let rest = mesh.positions();
    for &v in &fixed {
        assert!(out[v as usize].distance(rest[v as usize]) < 1e-4);
    }
    for &v in &handle {
        let target = h.apply(rest[v as usize].as_dvec3()).as_vec3();
        assert!(out[v as usize].distance(target) < 1e-3);
    }
    // smooth: the 135 degree twist spreads so that no edge's dihedral angle changes by more than
    // 25 degrees (the worst are the bar's 90 degree creases where the twist starts; libigl's ARAP
    // after 10 iterations folds a triangle there), and no triangle shrinks or grows by more than
    // a factor 1.5
    let et = mesh.edge_triangles();
    let n0 = mesh.triangle_normals();
    let n1 = deform_core::mesh::triangle_normals(&out, mesh.triangles());
    let mut worst = 0f32;
    for k in 0..mesh.edges().len() {
        if let [a, b] = et.triangles_of(k) {
            let (a, b) = (*a as usize, *b as usize);
            let before = n0[a].dot(n0[b]).clamp(-1.0, 1.0).acos();
            let after = n1[a].dot(n1[b]).clamp(-1.0, 1.0).acos();
            worst = worst.max((after - before).abs().to_degrees());
        }
    }
    assert!(worst < 25.0, "dihedral angle changed by {worst} degrees");
    let deformed = TriMesh::new(out.clone(), mesh.triangles().to_vec()).unwrap();
    for t in 0..mesh.triangle_count() {
        let r = deformed.triangle_area(t) / mesh.triangle_area(t);
        assert!((1.0 / 1.5..1.5).contains(&r), "triangle {t} area ratio {r}");
    }
}

/// Mean vertex distance to `clean` and mean face-normal angle (radians).
fn errors(clean: &TriMesh, p: &[Vec3]) -> (f32, f32) {
    let d = p
        .iter()
        .zip(clean.positions())
        .map(|(a, b)| a.distance(*b))
        .sum::<f32>()
        / p.len() as f32;
    let n0 = clean.triangle_normals();
    let n1 = deform_core::mesh::triangle_normals(p, clean.triangles());
    let e = n0
        .iter()
        .zip(&n1)
        .map(|(a, b)| a.dot(*b).clamp(-1.0, 1.0).acos())
        .sum::<f32>()
        / n0.len() as f32;
    (d, e)
}

fn denoising_beats_laplacian_smoothing(rel: &str) {
    let clean = research_mesh(rel);
    let edge = clean.mean_edge_length() as f32;
    let mut noisy = clean.clone();
    noisy
        .set_positions(&add_normal_noise(&clean, 0.2 * edge, 1))
        .unwrap();
    let (noisy_d, noisy_n) = errors(&clean, noisy.positions());
    let (out, _) = denoise(&noisy, &DenoiseParams::default(), Parallelism::Sequential).unwrap();
    let (d, n) = errors(&clean, &out);
    let lap: Vec<(f32, f32)> = uniform_laplacian_smoothing(&noisy, 0.5, 30)
        .iter()
        .map(|s| errors(&clean, s))
        .collect();
    let best_d = lap.iter().map(|e| e.0).fold(f32::INFINITY, f32::min);
    let best_n = lap.iter().map(|e| e.1).fold(f32::INFINITY, f32::min);
    assert!(
        d < noisy_d && n < noisy_n,
        "{rel}: ({d}, {n}) vs noisy ({noisy_d}, {noisy_n})"
    );
    assert!(
        d < best_d,
        "{rel}: distance {d} vs Laplacian's best {best_d}"
    );
    assert!(
        n < best_n,
        "{rel}: normal error {n} vs Laplacian's best {best_n}"
    );
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn denoising_the_bunny_beats_laplacian_smoothing() {
    denoising_beats_laplacian_smoothing("meshes/bunny.off");
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn denoising_fertility_beats_laplacian_smoothing() {
    denoising_beats_laplacian_smoothing("meshes/fertility.off");
}
