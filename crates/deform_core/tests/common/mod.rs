//! Shared helpers for the integration tests: fixture and shared-data paths, constraint files.
#![allow(dead_code)]

use std::path::PathBuf;

use deform_core::TriMesh;
use deform_core::arap::{ArapParams, ArapSolver, ArapWorkspace, HandleTargets, SolveReport};
use deform_core::glam::Vec3;
use deform_core::io;

/// `crates/deform_core/tests/fixtures`.
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

/// The workplace's shared data folder (`../shared/data` beside the repository), or
/// `$DEFORM_SHARED_DATA`. Panics with a clear message when it is missing.
pub fn shared_data() -> PathBuf {
    if let Ok(p) = std::env::var("DEFORM_SHARED_DATA") {
        return PathBuf::from(p);
    }
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..");
    let p = root.join("../shared/data");
    assert!(
        p.is_dir(),
        "shared test data not found at {} (set DEFORM_SHARED_DATA to its location)",
        p.display()
    );
    p
}

/// Reads a mesh from the shared data folder, e.g. `meshes/bunny.off`.
pub fn shared_mesh(rel: &str) -> TriMesh {
    io::read_mesh(shared_data().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// Reads a constraints file `index x y z` per line.
pub fn read_constraints(path: &std::path::Path) -> (Vec<u32>, Vec<Vec3>) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut idx = Vec::new();
    let mut targets = Vec::new();
    for line in text.lines() {
        let l = line.split('#').next().unwrap().trim();
        if l.is_empty() {
            continue;
        }
        let t: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
        idx.push(t[0] as u32);
        targets.push(Vec3::new(t[1] as f32, t[2] as f32, t[3] as f32));
    }
    (idx, targets)
}

/// Reads raw little-endian f32 xyz triples.
pub fn read_f32_positions(path: &std::path::Path) -> Vec<Vec3> {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    bytes
        .chunks_exact(12)
        .map(|c| {
            let f = |k: usize| f32::from_le_bytes([c[k], c[k + 1], c[k + 2], c[k + 3]]);
            Vec3::new(f(0), f(4), f(8))
        })
        .collect()
}

/// Largest distance between corresponding points, over the bounding-box diagonal of `reference`.
pub fn max_relative_distance(a: &[Vec3], b: &[Vec3], reference: &[Vec3]) -> f64 {
    let (lo, hi) = deform_core::mesh::bounding_box(reference);
    let diag = (hi - lo).length() as f64;
    a.iter()
        .zip(b)
        .map(|(p, q)| p.as_dvec3().distance(q.as_dvec3()))
        .fold(0.0, f64::max)
        / diag
}

/// Solves from `start` with a fresh workspace; returns the positions, the report and the
/// workspace (energies, rotations).
pub fn solve_from(
    solver: &ArapSolver,
    targets: &HandleTargets,
    params: &ArapParams,
    start: &[Vec3],
) -> (Vec<Vec3>, SolveReport, ArapWorkspace) {
    let mut ws = solver.workspace(params);
    let mut x = start.to_vec();
    let report = solver.solve(targets, &mut x, &mut ws, params).unwrap();
    (x, report, ws)
}
