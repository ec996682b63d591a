//! What every command does with its input and output files.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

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

/// A reader's error as one line naming the file once (the errors that name it already are
/// shown as they are).
pub fn file_error(path: &Path, e: io::IoError) -> String {
    match e {
        io::IoError::Io { .. }
        | io::IoError::UnsupportedFormat { .. }
        | io::IoError::NonFinite { .. }
        | io::IoError::TooLarge { .. } => e.to_string(),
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

/// Welded positions back in the input's vertex order.
pub fn unwelded(
    data: &MeshData,
    welded: &WeldedMesh,
    positions: &[deform_core::glam::Vec3],
) -> Vec<deform_core::glam::Vec3> {
    let mut out = data.positions.clone();
    welded.scatter(positions, &mut out);
    out
}

/// The threads `par` runs on: 1 for sequential, else the global pool's (at most the count asked).
pub fn thread_count(par: Parallelism) -> usize {
    match par {
        Parallelism::Sequential => 1,
        Parallelism::Rayon(0) => rayon::current_num_threads(),
        Parallelism::Rayon(n) => n.min(rayon::current_num_threads()),
    }
}

/// Set when `--threads 0` asked for every core but the system would not start the threads: the
/// command then runs on one.
static SINGLE_THREADED: AtomicBool = AtomicBool::new(false);

/// Runs `command` on a thread pool of `threads` (`--threads`: 1 none, 0 every core the process
/// may use) that includes the calling thread. A pool the system will not start (a process or
/// address-space limit) is an error naming the option; for `--threads 0` the command runs on
/// one thread instead.
pub fn with_threads<T: Send>(
    threads: usize,
    command: impl FnOnce() -> Result<T, String> + Send,
) -> Result<T, String> {
    crate::output::check_count("--threads", threads, crate::output::MAX_THREADS)?;
    let n = match threads {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    if n <= 1 {
        return command();
    }
    match rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .use_current_thread()
        .build()
    {
        Ok(pool) => pool.install(command),
        Err(_) if threads == 0 => {
            SINGLE_THREADED.store(true, Ordering::Relaxed);
            command()
        }
        Err(e) => Err(format!(
            "--threads {n}: the system would not start {n} threads ({e}); ask for fewer, or 1 to run on this one"
        )),
    }
}

/// `--threads N`: 1 is single-threaded, 0 every core the process may use (its CPU affinity and
/// quota respected), at most [`MAX_THREADS`](crate::output::MAX_THREADS). The threads are those
/// of the pool [`with_threads`] runs the command on.
pub fn parallelism(threads: usize) -> Result<Parallelism, String> {
    crate::output::check_count("--threads", threads, crate::output::MAX_THREADS)?;
    Ok(match threads {
        1 => Parallelism::Sequential,
        _ if SINGLE_THREADED.load(Ordering::Relaxed) => Parallelism::Sequential,
        // every core this process may use: one under a one-core affinity or quota
        0 => Parallelism::available(),
        n => Parallelism::Rayon(n),
    })
}
