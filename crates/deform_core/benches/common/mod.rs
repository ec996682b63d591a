//! What the benchmarks share.

use deform_core::TriMesh;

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
