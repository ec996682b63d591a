//! Marker-driven correspondence (Sumner & Popović 2004, §5) on horse → camel (behind
//! `DEFORM_RESEARCH_DATA`), and its errors.

use deform_core::correspondence::{
    Correspondence, CorrespondenceError, CorrespondenceParams, parse_markers,
};
use deform_core::glam::Vec3;
use deform_core::transfer::{DeformationTransfer, TransferError};

mod common;

fn data() -> std::path::PathBuf {
    common::research_data().join("poses/horse-camel")
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn horse_to_camel_covers_both_meshes_and_transfers_every_pose() {
    let dir = data();
    let horse = deform_core::io::read_mesh(dir.join("horse-reference.obj")).unwrap();
    let camel = deform_core::io::read_mesh(dir.join("camel-reference.obj")).unwrap();
    let markers =
        parse_markers(&std::fs::read_to_string(dir.join("horse_camel.cons")).unwrap()).unwrap();
    assert_eq!(markers.len(), 107);
    let mut steps = 0;
    let (corr, fitted) = Correspondence::compute(
        &horse,
        &camel,
        &markers,
        &CorrespondenceParams::default(),
        &mut |_| steps += 1,
    )
    .unwrap();
    assert_eq!(steps, 6, "five solves and the matching");
    // the fitted horse lies on the camel: its vertices' mean distance to the camel's nearest
    // vertex is a small fraction of the camel's size
    let diag = camel.bounding_box_diagonal();
    let mean_gap = fitted
        .iter()
        .map(|p| {
            camel
                .positions()
                .iter()
                .map(|q| p.distance_squared(*q))
                .fold(f32::INFINITY, f32::min)
                .sqrt()
        })
        .step_by(37)
        .sum::<f32>()
        / fitted.iter().step_by(37).count() as f32;
    assert!(
        mean_gap < 0.01 * diag,
        "fitted horse {mean_gap} from the camel ({diag})"
    );
    corr.check(horse.triangle_count(), camel.triangle_count())
        .unwrap();
    // it survives a round trip through its file
    let mut text = Vec::new();
    corr.write(&mut text).unwrap();
    assert_eq!(
        Correspondence::read(std::str::from_utf8(&text).unwrap()).unwrap(),
        corr
    );

    let transfer = DeformationTransfer::with_correspondence(&horse, &camel, &corr).unwrap();
    let mut ws = transfer.workspace();
    let mut out = vec![Vec3::ZERO; camel.vertex_count()];
    // the reference pose transfers to the camel at rest (up to translation)
    transfer
        .transfer(0, horse.positions(), &mut out, &mut ws)
        .unwrap();
    let shift = camel.positions()[0] - out[0];
    let err = out
        .iter()
        .zip(camel.positions())
        .map(|(a, b)| (*a + shift).distance(*b))
        .fold(0.0, f32::max);
    assert!(err < 1e-4 * diag, "rest transfers to {err}");
    for k in 1..=10 {
        let pose = deform_core::io::read_mesh(dir.join(format!("horse-{k:02}.obj"))).unwrap();
        transfer
            .transfer(k, pose.positions(), &mut out, &mut ws)
            .unwrap();
        assert!(out.iter().all(|p| p.is_finite()), "pose {k}");
    }
}

#[test]
fn bad_markers_and_mismatched_correspondences_are_named() {
    let a = deform_core::shapes::box_bar(2, 2);
    let b = deform_core::shapes::box_bar(3, 2);
    let params = CorrespondenceParams::default();
    let err =
        Correspondence::compute(&a, &b, &[[0, 0], [1, 100_000]], &params, &mut |_| {}).unwrap_err();
    assert!(matches!(
        err,
        CorrespondenceError::MarkerOutOfRange {
            marker: 1,
            mesh: "target",
            vertex: 100_000,
            ..
        }
    ));
    assert_eq!(
        Correspondence::compute(&a, &b, &[], &params, &mut |_| {}).unwrap_err(),
        CorrespondenceError::NoMarkers
    );
    assert!(matches!(
        Correspondence::compute(&a, &b, &[[3, 0], [3, 1]], &params, &mut |_| {}),
        Err(CorrespondenceError::DuplicateMarker {
            first: 0,
            second: 1,
            vertex: 3
        })
    ));
    // two separate bars, a marker on one only: the other part is named
    let mut two = a.positions().to_vec();
    let offset = two.len() as u32;
    two.extend(a.positions().iter().map(|p| *p + Vec3::new(5.0, 0.0, 0.0)));
    let mut tris = a.triangles().to_vec();
    tris.extend(a.triangles().iter().map(|t| t.map(|v| v + offset)));
    let two = deform_core::TriMesh::new(two, tris).unwrap();
    assert_eq!(
        Correspondence::compute(&two, &b, &[[0, 0]], &params, &mut |_| {}).unwrap_err(),
        CorrespondenceError::UnmarkedComponent {
            vertex: two.triangles()[a.triangle_count()][0]
        }
    );
    // a correspondence made for other meshes is refused
    let other = Correspondence::identity(a.triangle_count());
    assert!(matches!(
        DeformationTransfer::with_correspondence(&a, &b, &other),
        Err(TransferError::Correspondence(
            CorrespondenceError::MeshMismatch { .. }
        ))
    ));
    assert!(matches!(
        Correspondence::read("correspondence 2 2\n0 0\n"),
        Ok(c) if c.check(2, 2) == Err(CorrespondenceError::UnmatchedTarget { triangle: 1 })
    ));
    assert!(matches!(
        Correspondence::read("pairs\n"),
        Err(CorrespondenceError::FileSyntax { line: 1, .. })
    ));
}
