//! Helpers for the integration tests: fixture, asset and research-data paths, constraint files.
#![allow(dead_code)]

pub mod families;

use std::path::PathBuf;

use deform_core::TriMesh;
use deform_core::arap::{ArapParams, ArapSolver, ArapWorkspace, HandleTargets, SolveReport};
use deform_core::glam::Vec3;
use deform_core::io;

/// `crates/deform_core/tests/fixtures`.
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

/// The environment variable naming the folder of research-only test data (the Stanford scans,
/// the Botsch–Sorkine deformation-survey meshes, Sumner's horse and camel poses). Those files
/// cannot be redistributed, so the tests that read them are `#[ignore]`d; run them with
/// `DEFORM_RESEARCH_DATA=/path/to/data cargo test --workspace -- --ignored`.
pub const RESEARCH_DATA: &str = "DEFORM_RESEARCH_DATA";

/// The research data folder named by [`RESEARCH_DATA`]. Panics with a clear message when the
/// variable is unset or names no folder (only ignored tests call it).
pub fn research_data() -> PathBuf {
    let p = std::env::var_os(RESEARCH_DATA)
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            panic!("this test reads research-only meshes: set {RESEARCH_DATA} to their folder")
        });
    assert!(
        p.is_dir(),
        "{RESEARCH_DATA}={} is not a folder",
        p.display()
    );
    p
}

/// Reads a mesh from the research data folder, e.g. `meshes/bunny.off`.
pub fn research_mesh(rel: &str) -> TriMesh {
    io::read_mesh(research_data().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

/// The repository's bundled assets (`assets/` at the root): redistributable meshes with their
/// licences in `assets/LICENSES.md`.
pub fn assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets")
}

/// Which meshes a property test runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Data {
    /// In the repository: the generated 5,204-vertex bar (`fixtures/bar5000.obj`) and Spot.
    Bundled,
    /// Behind [`RESEARCH_DATA`]: the deformation-survey bar and cactus.
    Research,
}

/// An ARAP problem with one handle: (mesh, handle vertices, their targets). `name` is `"bar"`
/// (a long bar, its top twisted and bent) or `"cactus"` (a shape with limbs, one of them moved):
/// the survey's bar and cactus, or the bundled bar and Spot with its head turned.
pub fn problem(data: Data, name: &str) -> (TriMesh, Vec<u32>, Vec<Vec3>) {
    let (mesh_path, constraints) = match (data, name) {
        (Data::Bundled, "bar") => (
            fixtures().join("bar5000.obj"),
            fixtures().join("bar5000.txt"),
        ),
        (Data::Bundled, "cactus") => (
            assets().join("meshes/spot.obj"),
            assets().join("constraints/spot.txt"),
        ),
        (Data::Research, "bar" | "cactus") => (
            research_data().join(format!("meshes/deformation-survey/{name}.off")),
            fixtures().join(format!("survey_{name}.txt")),
        ),
        _ => panic!("no problem named {name}"),
    };
    let mesh = io::read_mesh(&mesh_path).unwrap_or_else(|e| panic!("{}: {e}", mesh_path.display()));
    let (idx, targets) = read_constraints(&constraints);
    (mesh, idx, targets)
}

/// A test run on the bundled meshes, and its twin on the research meshes, which is ignored
/// unless asked for (`-- --ignored`, with [`RESEARCH_DATA`] set).
#[macro_export]
macro_rules! on_bundled_and_research_data {
    ($(fn $bundled:ident / $research:ident = $body:ident;)+) => {$(
        #[test]
        fn $bundled() {
            $body($crate::common::Data::Bundled)
        }
        #[test]
        #[ignore = "needs DEFORM_RESEARCH_DATA"]
        fn $research() {
            $body($crate::common::Data::Research)
        }
    )+};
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

/// The largest distance between corresponding points of `a` and `b`.
pub fn max_distance(a: &[Vec3], b: &[Vec3]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| p.distance(*q))
        .fold(0.0, f32::max)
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
