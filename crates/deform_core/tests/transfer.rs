//! Deformation transfer between meshes with the same connectivity: on bundled Spot, and on
//! Sumner's horse and camel behind `DEFORM_RESEARCH_DATA`.

mod common;

use common::{assets, research_data, research_mesh};
use deform_core::glam::{Quat, Vec3};
use deform_core::transfer::{DeformationTransfer, TransferError};

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn the_horses_poses_transferred_onto_the_horse_are_the_horses_poses() {
    let reference = research_mesh("poses/horse-camel/horse-reference.obj");
    let t = DeformationTransfer::new(&reference, &reference).unwrap();
    let mut ws = t.workspace();
    let mut out = vec![Vec3::ZERO; reference.vertex_count()];
    let diag = reference.bounding_box_diagonal();
    for k in [1, 4, 7, 10] {
        let pose = research_mesh(&format!("poses/horse-camel/horse-{k:02}.obj"));
        t.transfer(k, pose.positions(), &mut out, &mut ws).unwrap();
        let err = out
            .iter()
            .zip(pose.positions())
            .map(|(a, b)| a.distance(*b))
            .fold(0.0, f32::max);
        assert!(
            err < 1e-6 * diag,
            "pose {k}: {err} ({} of the diagonal)",
            err / diag
        );
    }
}

#[test]
fn a_rigid_motion_of_spot_moves_the_target_rigidly() {
    a_rigid_motion_of_the_source_moves_the_target_rigidly(
        deform_core::io::read_mesh(assets().join("meshes/spot.obj")).unwrap(),
    );
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn a_rigid_motion_of_the_horse_moves_the_target_rigidly() {
    a_rigid_motion_of_the_source_moves_the_target_rigidly(research_mesh(
        "poses/horse-camel/horse-reference.obj",
    ));
}

fn a_rigid_motion_of_the_source_moves_the_target_rigidly(source: deform_core::TriMesh) {
    // a target with the same connectivity and another shape: the horse stretched and sheared
    let mut target = source.clone();
    let p: Vec<Vec3> = source
        .positions()
        .iter()
        .map(|p| Vec3::new(1.3 * p.x + 0.2 * p.y, 0.8 * p.y, p.z))
        .collect();
    target.set_positions(&p).unwrap();
    let q = Quat::from_axis_angle(Vec3::new(0.3, 1.0, 0.2).normalize(), 1.1);
    let moved: Vec<Vec3> = source
        .positions()
        .iter()
        .map(|p| q * *p + Vec3::new(0.5, -0.2, 0.1))
        .collect();
    let t = DeformationTransfer::new(&source, &target).unwrap();
    let mut out = vec![Vec3::ZERO; target.vertex_count()];
    t.transfer(0, &moved, &mut out, &mut t.workspace()).unwrap();
    // the same rotation of the target, up to translation
    let c_out = out.iter().sum::<Vec3>() / out.len() as f32;
    let c_t = target.positions().iter().sum::<Vec3>() / out.len() as f32;
    let diag = target.bounding_box_diagonal();
    for (o, p) in out.iter().zip(target.positions()) {
        let expected = q * (*p - c_t);
        assert!((*o - c_out - expected).length() < 1e-4 * diag);
    }
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn bad_pairs_and_poses_are_named() {
    let horse = research_mesh("poses/horse-camel/horse-reference.obj");
    let camel = research_mesh("poses/horse-camel/camel-reference.obj");
    assert!(matches!(
        DeformationTransfer::new(&horse, &camel),
        Err(TransferError::ConnectivityMismatch { .. })
    ));
    let t = DeformationTransfer::new(&horse, &horse).unwrap();
    let mut out = horse.positions().to_vec();
    let short = &horse.positions()[1..];
    assert_eq!(
        t.transfer(3, short, &mut out, &mut t.workspace()),
        Err(TransferError::PoseVertexCount {
            pose: 3,
            expected: horse.vertex_count(),
            found: horse.vertex_count() - 1
        })
    );
    assert_eq!(out, horse.positions(), "nothing written on error");
}

#[test]
#[ignore = "needs DEFORM_RESEARCH_DATA"]
fn a_recipe_transfers_horse_poses_onto_the_camel_into_a_glb_or_writes_nothing() {
    use deform_core::transfer_recipe::{RecipeError, process_file};
    let data = research_data()
        .join("poses/horse-camel")
        .canonicalize()
        .unwrap();
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("recipe");
    std::fs::create_dir_all(&dir).unwrap();
    let recipe = dir.join("camel.transfer");
    let d = data.display();
    std::fs::write(
        &recipe,
        format!(
            "source: {d}/horse-reference.obj\npose: {d}/horse-02.obj\npose: {d}/horse-06.obj\n\
             target: {d}/camel-reference.obj\nmarkers: {d}/horse_camel.cons\n"
        ),
    )
    .unwrap();
    let out = dir.join("camel.glb");
    let result = process_file(&recipe, &out).unwrap();
    assert_eq!(result.poses.len(), 2);
    assert_eq!(result.poses[0].0, "horse-02");
    let data_out = deform_core::io::read_mesh_data(&out).unwrap();
    assert_eq!(data_out.positions.len(), result.rest.len());
    // a missing pose: a clear error naming it, and nothing written
    let never = dir.join("never.glb");
    std::fs::write(
        &recipe,
        format!(
            "source: {d}/horse-reference.obj\npose: {d}/horse-99.obj\n\
             target: {d}/camel-reference.obj\nmarkers: {d}/horse_camel.cons\n"
        ),
    )
    .unwrap();
    match process_file(&recipe, &never) {
        Err(RecipeError::File { file, .. }) => assert!(file.ends_with("horse-99.obj"), "{file}"),
        other => panic!("{other:?}"),
    }
    assert!(!never.exists());
}
