//! What every command does with its input and output files.

use std::path::Path;

use deform_core::io::{self, MeshData};
use deform_core::linalg::Parallelism;
use deform_core::weld::{DEFAULT_WELD_TOLERANCE, WeldedMesh};

/// Refuses an output path whose format cannot be written, before any work is done.
pub fn check_output(path: &Path) -> Result<(), String> {
    if io::MeshFormat::from_path(path)
        .is_none_or(|f| !matches!(f, io::MeshFormat::Obj | io::MeshFormat::Gltf))
    {
        return Err(format!(
            "{}: output must be .obj, .gltf or .glb",
            path.display()
        ));
    }
    Ok(())
}

/// A reader's error as one line naming the file (an OS error names it already).
pub fn file_error(path: &Path, e: io::IoError) -> String {
    match e {
        io::IoError::Io { .. } => e.to_string(),
        e => format!("{}: {e}", path.display()),
    }
}

/// Reads a mesh file's vertices and triangles, as the file has them.
pub fn read_data(path: &Path) -> Result<MeshData, String> {
    io::read_mesh_data(path).map_err(|e| file_error(path, e))
}

/// Reads and validates a mesh file.
pub fn read_mesh(path: &Path) -> Result<deform_core::TriMesh, String> {
    io::read_mesh(path).map_err(|e| file_error(path, e))
}

/// Reads a mesh file and welds coincident vertices (unless `no_weld`), so seams stay closed.
pub fn read_welded(path: &Path, no_weld: bool) -> Result<(MeshData, WeldedMesh), String> {
    let data = read_data(path)?;
    let welded = if no_weld {
        WeldedMesh::identity(&data.positions, &data.triangles)
    } else {
        WeldedMesh::new(&data.positions, &data.triangles, DEFAULT_WELD_TOLERANCE)
    }
    .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok((data, welded))
}

/// Writes welded positions back in the input's vertex order and faces.
pub fn write_unwelded(
    path: &Path,
    data: &MeshData,
    welded: &WeldedMesh,
    positions: &[deform_core::glam::Vec3],
) -> Result<(), String> {
    let mut out = data.positions.clone();
    welded.scatter(positions, &mut out);
    crate::output::write_mesh(path, &out, &data.triangles)
}

/// The threads `par` runs on: 1 for sequential, else the global pool's (at most the count asked).
pub fn thread_count(par: Parallelism) -> usize {
    match par {
        Parallelism::Sequential => 1,
        Parallelism::Rayon(0) => rayon::current_num_threads(),
        Parallelism::Rayon(n) => n.min(rayon::current_num_threads()),
    }
}

/// `--threads N`: 1 is single-threaded, 0 every core the process may use (its CPU affinity and
/// quota respected), at most [`MAX_THREADS`](crate::output::MAX_THREADS).
pub fn parallelism(threads: usize) -> Result<Parallelism, String> {
    crate::output::check_count("--threads", threads, crate::output::MAX_THREADS)?;
    Ok(match threads {
        1 => Parallelism::Sequential,
        // every core this process may use: one under a one-core affinity or quota
        0 => Parallelism::available(),
        n => {
            // the global pool can be built once; a second build is harmless to skip
            let _ = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build_global();
            Parallelism::Rayon(n)
        }
    })
}
