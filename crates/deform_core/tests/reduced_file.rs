//! A saved reduced model: loaded, it blends as the model it was saved from; a file that is
//! truncated anywhere, of other poses, with a non-finite number or with bytes changed at random
//! is refused with a typed error, never a panic.

use deform_core::glam::Vec3;
use deform_core::interpolation::{
    PoseInterpolator, ReducedFileError, ReducedInterpolator, ReducedOptions, ReducedParams,
};

fn twisted(mesh: &deform_core::TriMesh, angle: f32) -> Vec<Vec3> {
    mesh.positions()
        .iter()
        .map(|p| {
            let a = angle * p.z / 4.0;
            let (s, c) = a.sin_cos();
            let (x, y) = (p.x - 0.5, p.y - 0.5);
            Vec3::new(0.5 + c * x - s * y, 0.5 + s * x + c * y, p.z)
        })
        .collect()
}

fn model() -> (PoseInterpolator, ReducedInterpolator, Vec<u8>) {
    let mesh = deform_core::shapes::box_bar(2, 4);
    let poses = vec![mesh.positions().to_vec(), twisted(&mesh, 3.0)];
    let interp = PoseInterpolator::new(&poses, mesh.triangles(), 0).unwrap();
    let reduced = ReducedInterpolator::new(&interp, &ReducedOptions::default()).unwrap();
    let bytes = reduced.to_bytes(&interp);
    (interp, reduced, bytes)
}

#[test]
fn a_loaded_model_blends_as_the_saved_one() {
    let (interp, reduced, bytes) = model();
    let loaded = ReducedInterpolator::from_bytes(&bytes, &interp).unwrap();
    assert_eq!(loaded.certificate().boxes, reduced.certificate().boxes);
    assert_eq!(
        loaded.certificate().max_distance,
        reduced.certificate().max_distance
    );
    let n = interp.vertex_count();
    let (mut a, mut b) = (vec![Vec3::ZERO; n], vec![Vec3::ZERO; n]);
    let (mut wa, mut wb) = (reduced.workspace(), loaded.workspace());
    for t in [-0.3, 0.0, 0.2, 0.5, 0.77, 1.0, 1.4] {
        let w = [0.0, t];
        reduced
            .blend(&w, &ReducedParams::default(), &mut a, &mut wa)
            .unwrap();
        loaded
            .blend(&w, &ReducedParams::default(), &mut b, &mut wb)
            .unwrap();
        assert_eq!(a, b, "at {t}");
    }
    // saved again, the same bytes
    assert_eq!(loaded.to_bytes(&interp), bytes);
}

#[test]
fn a_file_of_other_poses_is_refused() {
    let (_, _, bytes) = model();
    let mesh = deform_core::shapes::box_bar(2, 4);
    let other = vec![mesh.positions().to_vec(), twisted(&mesh, 2.9)];
    let interp = PoseInterpolator::new(&other, mesh.triangles(), 0).unwrap();
    assert!(matches!(
        ReducedInterpolator::from_bytes(&bytes, &interp),
        Err(ReducedFileError::OtherPoses { .. })
    ));
}

#[test]
fn truncated_non_finite_and_mutated_files_are_refused() {
    let (interp, _, bytes) = model();
    for len in (0..bytes.len()).step_by(7).chain([bytes.len() - 1]) {
        match ReducedInterpolator::from_bytes(&bytes[..len], &interp) {
            Err(ReducedFileError::Truncated(_) | ReducedFileError::NotAModel) => {}
            other => panic!("{len} of {} bytes: {other:?}", bytes.len()),
        }
    }
    // the first coefficient of the mean made NaN (just past the header and the sizes)
    let mut bad = bytes.clone();
    bad[16 + 20..16 + 28].copy_from_slice(&f64::NAN.to_le_bytes());
    assert!(matches!(
        ReducedInterpolator::from_bytes(&bad, &interp),
        Err(ReducedFileError::NonFinite(_))
    ));
    let mut other = bytes.clone();
    other[0] = b'X';
    assert_eq!(
        ReducedInterpolator::from_bytes(&other, &interp).err(),
        Some(ReducedFileError::NotAModel)
    );
    // seeded random changes: a typed error or a model that blends finite shapes
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let n = interp.vertex_count();
    for _ in 0..300 {
        let mut m = bytes.clone();
        let mut changed = Vec::new();
        for _ in 0..1 + next() % 4 {
            let i = 16 + (next() as usize) % (m.len() - 16);
            m[i] = next() as u8;
            changed.push(i);
        }
        if let Ok(model) = ReducedInterpolator::from_bytes(&m, &interp) {
            let mut out = vec![Vec3::ZERO; n];
            let mut ws = model.workspace();
            if model
                .blend(&[0.0, 0.5], &ReducedParams::default(), &mut out, &mut ws)
                .is_ok()
            {
                let bad: Vec<_> = out
                    .iter()
                    .enumerate()
                    .filter(|(_, p)| !p.is_finite())
                    .take(3)
                    .collect();
                assert!(bad.is_empty(), "{bad:?} bytes {changed:?} of {}", m.len());
            }
        }
    }
}
