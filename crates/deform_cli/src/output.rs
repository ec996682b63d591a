//! What every command does with the files it writes: an output that would overwrite one of the
//! command's inputs (a glTF input's external files included), or another of its outputs, or
//! whose folder does not exist, is refused before any work is done; positions are checked finite
//! before they are written (by the core's writers); and every output of a run is written to a
//! unique temporary file beside it, flushed and synced, and renamed into place only once all of
//! them are written ([`Staged`]), so a failed run leaves nothing behind.

use std::collections::HashMap;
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

/// Refuses, before the work, a GLB output that its 32-bit lengths could not hold: a mesh of
/// `vertices` and `triangles` with `targets` morph targets.
pub fn check_glb_size(
    path: &Path,
    vertices: usize,
    triangles: usize,
    targets: usize,
) -> Result<(), String> {
    let glb = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("glb"));
    let bytes = io::gltf::buffer_bytes(vertices, triangles, targets);
    if glb && bytes > io::gltf::MAX_GLB_BYTES {
        return Err(format!(
            "{}: a GLB of {vertices} vertices with {targets} morph targets would take {bytes} bytes, over the {} a GLB holds; bake fewer",
            path.display(),
            io::gltf::MAX_GLB_BYTES
        ));
    }
    Ok(())
}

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
#[derive(PartialEq, Eq, Hash, Clone)]
struct FileId {
    path: PathBuf,
    inode: Option<(u64, u64)>,
}

impl FileId {
    /// `folders` caches canonical folders, so that many outputs in one folder (the frames of an
    /// animation) resolve it once.
    fn of(path: &Path, folders: &mut HashMap<PathBuf, Option<PathBuf>>) -> Self {
        let meta = std::fs::metadata(path).ok();
        #[cfg(unix)]
        let inode = {
            use std::os::unix::fs::MetadataExt;
            meta.as_ref().map(|m| (m.dev(), m.ino()))
        };
        #[cfg(not(unix))]
        let inode = None;
        let existing = meta.is_some().then(|| path.canonicalize().ok()).flatten();
        let canonical = existing.unwrap_or_else(|| {
            let folder = path
                .parent()
                .filter(|p| !p.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            let resolved = folders
                .entry(folder.to_owned())
                .or_insert_with(|| folder.canonicalize().ok());
            match (resolved, path.file_name()) {
                (Some(f), Some(name)) => f.join(name),
                _ => path.to_owned(),
            }
        });
        Self {
            path: canonical,
            inode,
        }
    }
}

/// Files already named (inputs, or outputs so far), found by canonical path or inode.
#[derive(Default)]
struct Named<'p> {
    by_path: HashMap<PathBuf, &'p Path>,
    by_inode: HashMap<(u64, u64), &'p Path>,
}

impl<'p> Named<'p> {
    fn find(&self, id: &FileId) -> Option<&'p Path> {
        self.by_path
            .get(&id.path)
            .or_else(|| id.inode.and_then(|i| self.by_inode.get(&i)))
            .copied()
    }

    fn insert(&mut self, id: FileId, path: &'p Path) {
        if let Some(i) = id.inode {
            self.by_inode.entry(i).or_insert(path);
        }
        self.by_path.entry(id.path).or_insert(path);
    }
}

/// Refuses outputs that name an input or each other, before anything is computed or written.
/// The files a glTF input refers to (external buffers and images) are inputs too. Each path is
/// resolved once and looked up by hash, so the frames of a long animation cost one resolution
/// each.
pub fn refuse_overwrites(inputs: &[&Path], outputs: &[&Path]) -> Result<(), String> {
    let mut folders = HashMap::new();
    // a glTF input's external files, read from regular files only (never a FIFO or stdin)
    let externals: Vec<(PathBuf, &Path)> = inputs
        .iter()
        .filter(|p| io::MeshFormat::from_path(p) == Some(io::MeshFormat::Gltf))
        .filter(|p| std::fs::metadata(p).is_ok_and(|m| m.is_file()))
        .flat_map(|p| {
            io::gltf::external_files(p)
                .into_iter()
                .map(move |e| (e, *p))
        })
        .collect();
    let mut named = Named::default();
    for p in inputs {
        named.insert(FileId::of(p, &mut folders), p);
    }
    for (e, _) in &externals {
        named.insert(FileId::of(e, &mut folders), e.as_path());
    }
    let mut written = Named::default();
    for out in outputs {
        let id = FileId::of(out, &mut folders);
        if let Some(input) = named.find(&id) {
            let owner = externals
                .iter()
                .find(|(e, _)| e.as_path() == input)
                .map(|(_, gltf)| format!(" (a file {} reads)", gltf.display()))
                .unwrap_or_default();
            return Err(format!(
                "{}: this output would overwrite the input {}{owner}",
                out.display(),
                input.display()
            ));
        }
        if let Some(other) = written.find(&id) {
            return Err(format!(
                "{}: two outputs name the same file ({})",
                out.display(),
                other.display()
            ));
        }
        written.insert(id, out);
    }
    Ok(())
}

/// Refuses, before any work, outputs that are folders, or whose folder does not exist or is not
/// a folder (each folder checked once). `created` is a folder the command creates (`--out-dir`):
/// its own parent must exist instead.
pub fn check_folders(outputs: &[&Path], created: Option<&Path>) -> Result<(), String> {
    let mut seen = std::collections::HashSet::new();
    for out in outputs {
        if out.is_dir() {
            return Err(format!(
                "{}: cannot be written: a folder of that name is in the way",
                out.display()
            ));
        }
        let folder = out
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        if !seen.insert(folder) {
            continue;
        }
        if created.is_some_and(|c| c == folder) {
            if folder.is_dir() {
                continue;
            }
            if folder.exists() {
                return Err(format!("{}: not a folder", folder.display()));
            }
            // created with its missing parents
            continue;
        }
        match std::fs::metadata(folder) {
            Ok(m) if m.is_dir() => {}
            Ok(_) => {
                return Err(format!(
                    "{}: cannot be written: {} is not a folder",
                    out.display(),
                    folder.display()
                ));
            }
            Err(e) => {
                return Err(format!(
                    "{}: cannot be written: its folder {}: {e}",
                    out.display(),
                    folder.display()
                ));
            }
        }
    }
    Ok(())
}

/// The outputs of one run, each written in full to a temporary file beside its destination and
/// renamed into place only by [`Staged::commit`], once every one is written: a run that fails on
/// the way (a full disk, a file-size limit, a folder that went away) leaves none of them, nor the
/// folder it created for them.
#[derive(Default)]
pub struct Staged {
    pending: Vec<io::PendingWrite>,
    created: Option<PathBuf>,
}

impl Staged {
    /// Creates `dir` (with missing parents) for outputs to go in; removed again if the run fails
    /// and it is left empty.
    pub fn create_dir(&mut self, dir: &Path) -> Result<(), String> {
        if dir.is_dir() {
            return Ok(());
        }
        // the topmost folder this run creates
        let mut top = dir;
        while let Some(parent) = top.parent().filter(|p| !p.as_os_str().is_empty()) {
            if parent.exists() {
                break;
            }
            top = parent;
        }
        std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        self.created = Some(top.to_owned());
        Ok(())
    }

    /// Stages a mesh (OBJ, glTF or GLB by extension); the core refuses non-finite positions.
    pub fn mesh(
        &mut self,
        path: &Path,
        positions: &[Vec3],
        triangles: &[[u32; 3]],
    ) -> Result<(), String> {
        let bytes = io::mesh_bytes(path, positions, triangles).map_err(|e| e.to_string())?;
        self.bytes(path, &bytes)
    }

    /// Stages a mesh with named morph targets; the core refuses non-finite positions.
    pub fn with_targets(
        &mut self,
        path: &Path,
        rest: &[Vec3],
        triangles: &[[u32; 3]],
        targets: &[MorphTarget],
    ) -> Result<(), String> {
        let bytes =
            io::gltf::to_bytes(path, rest, triangles, targets).map_err(|e| e.to_string())?;
        self.bytes(path, &bytes)
    }

    /// Stages text (a report, a correspondence).
    pub fn text(&mut self, path: &Path, text: &str) -> Result<(), String> {
        self.bytes(path, text.as_bytes())
    }

    /// Stages bytes (a saved model).
    pub fn bytes(&mut self, path: &Path, bytes: &[u8]) -> Result<(), String> {
        self.pending
            .push(io::stage(path, bytes).map_err(|e| e.to_string())?);
        Ok(())
    }

    /// Renames every staged file into place, in the order staged. Should a rename fail, the
    /// files this run already put in place are removed again (and the rest are not renamed).
    pub fn commit(mut self) -> Result<(), String> {
        let mut done: Vec<PathBuf> = Vec::with_capacity(self.pending.len());
        for p in std::mem::take(&mut self.pending) {
            let path = p.path().to_owned();
            if let Err(e) = p.commit() {
                for d in &done {
                    let _ = std::fs::remove_file(d);
                }
                return Err(e.to_string());
            }
            done.push(path);
        }
        self.created = None;
        Ok(())
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        // the temporary files first, then the folder made for them, if nothing else is in it
        self.pending.clear();
        if let Some(dir) = self.created.take() {
            let _ = remove_empty_folders(&dir);
        }
    }
}

/// Removes `dir` and the empty folders below it (those a failed run created).
fn remove_empty_folders(dir: &Path) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let entry = entry?;
        if entry.file_type()?.is_dir() {
            remove_empty_folders(&entry.path())?;
        }
    }
    std::fs::remove_dir(dir)
}

/// Makes a file-size limit (`ulimit -f`) an error of the write that reaches it, rather than a
/// signal that kills the process and leaves its temporary file: `SIGXFSZ` is ignored, so the
/// write fails with `EFBIG` and the staged file is removed.
pub fn ignore_file_size_signal() {
    #[cfg(unix)]
    // SAFETY: setting a signal's disposition to SIG_IGN runs no handler code; it is done first
    // thing in main, before any other thread exists.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}
