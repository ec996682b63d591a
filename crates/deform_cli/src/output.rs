//! What every command does with the files it writes: an output that would overwrite one of the
//! command's inputs, or another of its outputs, is refused before any work is done; positions
//! are checked finite before they are written; and every file is written atomically (a unique
//! temporary file beside it, flushed and synced, then renamed into place), so a failed write
//! leaves nothing behind.

use std::path::{Path, PathBuf};

use deform_core::glam::Vec3;
use deform_core::io::{self, gltf::MorphTarget};

/// The most iterations `deform arap` runs (the core's own bound).
pub const MAX_ARAP_ITERATIONS: usize = deform_core::arap::ArapParams::MAX_ITERATIONS;
/// The most outer or filter iterations `deform denoise` runs (the core's own bound).
pub const MAX_DENOISE_ITERATIONS: usize = deform_core::poisson::DenoiseParams::MAX_ITERATIONS;
/// The most dihedral refinements `deform interpolate --refine` runs.
pub const MAX_REFINEMENTS: usize = 10_000;
/// The longest accelerator history `deform arap --history` keeps (each entry holds two vectors
/// per vertex).
pub const MAX_HISTORY: usize = 64;
/// The most blends `deform interpolate --bake` samples.
pub const MAX_SAMPLES: usize = 1024;
/// The largest weight magnitude `deform interpolate` accepts (extrapolation far past the poses
/// gives nothing a user can want, and 1e39 is not a number in single precision).
pub const MAX_WEIGHT: f64 = 1000.0;

/// Refuses a count over `max`, naming the option.
pub fn check_count(option: &str, value: usize, max: usize) -> Result<(), String> {
    if value > max {
        return Err(format!("{option} {value} is over the maximum of {max}"));
    }
    Ok(())
}

/// The file `path` names, as far as it can be known: canonical when it exists, otherwise its
/// canonical folder and its name.
fn identity(path: &Path) -> PathBuf {
    if let Ok(p) = path.canonicalize() {
        return p;
    }
    let folder = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    match (folder.canonicalize(), path.file_name()) {
        (Ok(f), Some(name)) => f.join(name),
        _ => path.to_owned(),
    }
}

/// Whether `a` and `b` name one file (the same path after resolving links, or hard links to one
/// file).
fn same_file(a: &Path, b: &Path) -> bool {
    if identity(a) == identity(b) {
        return true;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        if let (Ok(x), Ok(y)) = (std::fs::metadata(a), std::fs::metadata(b)) {
            return x.dev() == y.dev() && x.ino() == y.ino();
        }
    }
    false
}

/// Refuses outputs that name an input or each other, before anything is computed or written.
pub fn refuse_overwrites(inputs: &[&Path], outputs: &[&Path]) -> Result<(), String> {
    for (k, out) in outputs.iter().enumerate() {
        if let Some(input) = inputs.iter().find(|i| same_file(i, out)) {
            return Err(format!(
                "{}: this output would overwrite the input {}",
                out.display(),
                input.display()
            ));
        }
        if let Some(other) = outputs[..k].iter().find(|o| same_file(o, out)) {
            return Err(format!(
                "{}: two outputs name the same file ({})",
                out.display(),
                other.display()
            ));
        }
    }
    Ok(())
}

fn check_finite(path: &Path, what: &str, positions: &[Vec3]) -> Result<(), String> {
    match positions.iter().position(|p| !p.is_finite()) {
        Some(v) => Err(format!(
            "{}: not written: {what} vertex {v} is not finite ({:?})",
            path.display(),
            positions[v]
        )),
        None => Ok(()),
    }
}

/// Writes a mesh (OBJ, glTF or GLB by extension) after checking its positions are finite.
pub fn write_mesh(path: &Path, positions: &[Vec3], triangles: &[[u32; 3]]) -> Result<(), String> {
    check_finite(path, "the result's", positions)?;
    io::write_mesh(path, positions, triangles).map_err(|e| e.to_string())
}

/// Writes a mesh with named morph targets after checking every position is finite.
pub fn write_with_targets(
    path: &Path,
    rest: &[Vec3],
    triangles: &[[u32; 3]],
    targets: &[MorphTarget],
) -> Result<(), String> {
    check_finite(path, "the rest pose's", rest)?;
    for t in targets {
        check_finite(path, &format!("morph target `{}`'s", t.name), &t.positions)?;
    }
    io::gltf::write_with_targets(path, rest, triangles, targets).map_err(|e| e.to_string())
}

/// Writes text (a report, a correspondence) atomically.
pub fn write_text(path: &Path, text: &str) -> Result<(), String> {
    io::write_atomically(path, text.as_bytes()).map_err(|e| e.to_string())
}
