//! What every command does with the files it writes: an output that would overwrite one of the
//! command's inputs, or another of its outputs, is refused before any work is done; positions
//! are checked finite before they are written (by the core's writers); and every file is written
//! atomically (a unique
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
/// The most steps `deform interpolate --animate` plays.
pub const MAX_ANIMATE_STEPS: usize = 1_000_000;
/// The most threads `--threads` asks for.
pub const MAX_THREADS: usize = 1024;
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

/// The file a path names, as far as it can be known: its canonical path (the path itself when it
/// does not exist yet: its canonical folder and its name), and for an existing file its device and
/// inode, so that hard links to one file are one file.
#[derive(PartialEq, Eq)]
struct FileId {
    path: PathBuf,
    inode: Option<(u64, u64)>,
}

impl FileId {
    fn of(path: &Path) -> Self {
        let canonical = path.canonicalize().unwrap_or_else(|_| {
            let folder = path
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            match (folder.canonicalize(), path.file_name()) {
                (Ok(f), Some(name)) => f.join(name),
                _ => path.to_owned(),
            }
        });
        #[cfg(unix)]
        let inode = {
            use std::os::unix::fs::MetadataExt;
            std::fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
        };
        #[cfg(not(unix))]
        let inode = None;
        Self {
            path: canonical,
            inode,
        }
    }

    fn same(&self, other: &Self) -> bool {
        self.path == other.path || (self.inode.is_some() && self.inode == other.inode)
    }
}

/// Refuses outputs that name an input or each other, before anything is computed or written.
pub fn refuse_overwrites(inputs: &[&Path], outputs: &[&Path]) -> Result<(), String> {
    let input_ids: Vec<FileId> = inputs.iter().map(|p| FileId::of(p)).collect();
    let output_ids: Vec<FileId> = outputs.iter().map(|p| FileId::of(p)).collect();
    for (k, (out, id)) in outputs.iter().zip(&output_ids).enumerate() {
        if let Some(i) = input_ids.iter().position(|i| i.same(id)) {
            return Err(format!(
                "{}: this output would overwrite the input {}",
                out.display(),
                inputs[i].display()
            ));
        }
        if let Some(o) = output_ids[..k].iter().position(|o| o.same(id)) {
            return Err(format!(
                "{}: two outputs name the same file ({})",
                out.display(),
                outputs[o].display()
            ));
        }
    }
    Ok(())
}

/// Writes a mesh (OBJ, glTF or GLB by extension); the core refuses non-finite positions.
pub fn write_mesh(path: &Path, positions: &[Vec3], triangles: &[[u32; 3]]) -> Result<(), String> {
    io::write_mesh(path, positions, triangles).map_err(|e| e.to_string())
}

/// Writes a mesh with named morph targets; the core refuses non-finite positions.
pub fn write_with_targets(
    path: &Path,
    rest: &[Vec3],
    triangles: &[[u32; 3]],
    targets: &[MorphTarget],
) -> Result<(), String> {
    io::gltf::write_with_targets(path, rest, triangles, targets).map_err(|e| e.to_string())
}

/// Writes text (a report, a correspondence) atomically.
pub fn write_text(path: &Path, text: &str) -> Result<(), String> {
    io::write_atomically(path, text.as_bytes()).map_err(|e| e.to_string())
}
