//! What the benchmarks share.

use deform_core::TriMesh;
use deform_core::arap::Handle;
use deform_core::glam::{Affine3A, Quat, Vec3};

/// Generated bars of 20k and 80k vertices, and the armadillo scan when `DEFORM_RESEARCH_DATA`
/// names the research data's folder (it is research data, not shipped).
pub fn meshes() -> Vec<(&'static str, TriMesh)> {
    let mut v = vec![
        ("bar20k", deform_core::shapes::box_bar_with_vertices(20_000)),
        ("bar80k", deform_core::shapes::box_bar_with_vertices(80_000)),
    ];
    // the armadillo scan is research data: measured when DEFORM_RESEARCH_DATA names its folder
    if let Some(data) = std::env::var_os("DEFORM_RESEARCH_DATA") {
        let path = std::path::Path::new(&data).join("meshes/armadillo_remeshed.obj");
        match deform_core::io::read_mesh(&path) {
            Ok(m) => v.push(("armadillo", m)),
            Err(e) => eprintln!("skipping the armadillo: {}: {e}", path.display()),
        }
    }
    v
}

/// Bottom 5 % pinned, top 5 % turned 90° about the long axis and pushed sideways.
#[allow(dead_code)] // the bandwidth bench has no handles
pub fn handles(mesh: &TriMesh) -> (Vec<Handle>, Affine3A) {
    let (lo, hi) = mesh.bounding_box();
    let ext = hi - lo;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    let (mut low, mut high) = (Vec::new(), Vec::new());
    for (i, p) in mesh.positions().iter().enumerate() {
        let s = (p[axis] - lo[axis]) / ext[axis];
        if s <= 0.05 {
            low.push(i as u32);
        } else if s >= 0.95 {
            high.push(i as u32);
        }
    }
    let pivot = high
        .iter()
        .map(|&v| mesh.positions()[v as usize])
        .sum::<Vec3>()
        / high.len() as f32;
    let mut dir = Vec3::ZERO;
    dir[axis] = 1.0;
    let side = Vec3::new(ext.length() * 0.2, 0.0, 0.0);
    let motion = Affine3A::from_translation(pivot + side)
        * Affine3A::from_quat(Quat::from_axis_angle(dir, std::f32::consts::FRAC_PI_2))
        * Affine3A::from_translation(-pivot);
    (vec![Handle::hard(low), Handle::hard(high)], motion)
}
