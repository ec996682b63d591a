//! Mesh file readers and writers.
//!
//! Readers: OBJ, OFF, PLY (ASCII, binary little and big endian) and, with the `gltf` feature,
//! glTF/GLB (every triangle primitive of the default scene, indexed or not, with node transforms
//! applied). Writers: OBJ and glTF/GLB. Polygons are fan-triangulated. A reader never panics on a
//! malformed file: it returns an [`IoError`] naming the line, element or accessor.
//!
//! Readers return the file's vertices in file order and do not weld (see [`crate::weld`]).

pub mod constraints;
#[cfg(feature = "gltf")]
pub mod gltf;
pub mod obj;
pub mod off;
pub mod ply;
pub mod poses;
pub mod survey;

use std::path::{Path, PathBuf};

use glam::Vec3;
use thiserror::Error;

use crate::mesh::{MeshError, TriMesh};

/// " line N" for a 1-based line, nothing for 0 (the file as a whole).
fn at_line(line: usize) -> String {
    if line == 0 {
        String::new()
    } else {
        format!(" line {line}")
    }
}

/// What can go wrong reading or writing a mesh file.
#[derive(Debug, Error)]
pub enum IoError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The extension names no format this crate reads or writes.
    #[error("{path}: unsupported mesh format (expected .obj, .off, .ply, .gltf or .glb)")]
    UnsupportedFormat {
        /// The file.
        path: PathBuf,
    },
    /// A text format has a malformed line (or, with line 0, is wrong as a whole).
    #[error("{format}{}: {message}", at_line(*line))]
    Parse {
        /// "OBJ", "OFF" or "PLY".
        format: &'static str,
        /// 1-based line number; 0 for what is wrong with the file as a whole (a count the
        /// file does not hold, a binary PLY body).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A binary PLY body is malformed.
    #[error("PLY: {0}")]
    Binary(String),
    /// A glTF file is malformed or uses something unsupported.
    #[error("glTF: {0}")]
    Gltf(String),
    /// A `.poses` file is malformed.
    #[error("pose set: {0}")]
    PoseSet(String),
    /// Positions to be written are not finite (nothing is written).
    #[error("{path}: not written: {what} vertex {vertex} is not finite")]
    NonFinite {
        /// The file that was to be written.
        path: PathBuf,
        /// Whose positions: the mesh's or a named morph target's.
        what: String,
        /// The first non-finite vertex.
        vertex: usize,
    },
    /// The file to be written would be larger than its format holds (nothing is written).
    #[error("{path}: not written: it would take {bytes} bytes, over the {limit} its format holds")]
    TooLarge {
        /// The file that was to be written.
        path: PathBuf,
        /// The bytes it would take (at least).
        bytes: u64,
        /// The most its format holds.
        limit: u64,
    },
    /// The file parsed, but the mesh is unusable.
    #[error("invalid mesh: {0}")]
    Mesh(#[from] MeshError),
}

/// Positions and triangles as read from a file, before validation.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshData {
    /// Vertex positions, in file order.
    pub positions: Vec<Vec3>,
    /// Triangles (polygons fan-triangulated).
    pub triangles: Vec<[u32; 3]>,
}

impl MeshData {
    /// Validates into a [`TriMesh`].
    pub fn into_mesh(self) -> Result<TriMesh, MeshError> {
        TriMesh::new(self.positions, self.triangles)
    }
}

/// Mesh file formats.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeshFormat {
    /// Wavefront OBJ.
    Obj,
    /// Object File Format.
    Off,
    /// Stanford PLY.
    Ply,
    /// glTF 2.0, JSON or binary (GLB).
    Gltf,
}

impl MeshFormat {
    /// The format named by `path`'s extension.
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        Some(match ext.as_str() {
            "obj" => Self::Obj,
            "off" => Self::Off,
            "ply" => Self::Ply,
            "gltf" | "glb" => Self::Gltf,
            _ => return None,
        })
    }
}

fn read_text(path: &Path) -> Result<String, IoError> {
    std::fs::read_to_string(path).map_err(|source| IoError::Io {
        path: path.to_owned(),
        source,
    })
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, IoError> {
    std::fs::read(path).map_err(|source| IoError::Io {
        path: path.to_owned(),
        source,
    })
}

/// Reads the positions and triangles of a mesh file, choosing the reader by extension.
pub fn read_mesh_data(path: impl AsRef<Path>) -> Result<MeshData, IoError> {
    let path = path.as_ref();
    let format = MeshFormat::from_path(path).ok_or_else(|| IoError::UnsupportedFormat {
        path: path.to_owned(),
    })?;
    match format {
        MeshFormat::Obj => obj::parse(&String::from_utf8_lossy(&read_bytes(path)?)),
        MeshFormat::Off => off::parse(&String::from_utf8_lossy(&read_bytes(path)?)),
        MeshFormat::Ply => ply::parse(&read_bytes(path)?),
        #[cfg(feature = "gltf")]
        MeshFormat::Gltf => gltf::read(path),
        #[cfg(not(feature = "gltf"))]
        MeshFormat::Gltf => Err(IoError::UnsupportedFormat {
            path: path.to_owned(),
        }),
    }
}

/// Reads the positions and triangles of a mesh file's bytes, choosing the reader by `name`'s
/// extension (glTF files must be self-contained: GLB, or `.gltf` with embedded buffers).
pub fn read_mesh_bytes(bytes: &[u8], name: &Path) -> Result<MeshData, IoError> {
    let format = MeshFormat::from_path(name).ok_or_else(|| IoError::UnsupportedFormat {
        path: name.to_owned(),
    })?;
    match format {
        MeshFormat::Obj => obj::parse(&String::from_utf8_lossy(bytes)),
        MeshFormat::Off => off::parse(&String::from_utf8_lossy(bytes)),
        MeshFormat::Ply => ply::parse(bytes),
        #[cfg(feature = "gltf")]
        MeshFormat::Gltf => gltf::read_slice(bytes, None),
        #[cfg(not(feature = "gltf"))]
        MeshFormat::Gltf => Err(IoError::UnsupportedFormat {
            path: name.to_owned(),
        }),
    }
}

/// Reads and validates a mesh file.
pub fn read_mesh(path: impl AsRef<Path>) -> Result<TriMesh, IoError> {
    Ok(read_mesh_data(path)?.into_mesh()?)
}

/// Refuses positions that are not all finite, before `path` is written.
pub(crate) fn check_finite(path: &Path, what: &str, positions: &[Vec3]) -> Result<(), IoError> {
    match positions.iter().position(|p| !p.is_finite()) {
        Some(vertex) => Err(IoError::NonFinite {
            path: path.to_owned(),
            what: what.to_owned(),
            vertex,
        }),
        None => Ok(()),
    }
}

/// The bytes of `positions` and `triangles` as the format `path`'s extension names (OBJ, glTF or
/// GLB); positions that are not finite are refused.
pub fn mesh_bytes(
    path: &Path,
    positions: &[Vec3],
    triangles: &[[u32; 3]],
) -> Result<Vec<u8>, IoError> {
    check_finite(path, "the mesh's", positions)?;
    match MeshFormat::from_path(path) {
        Some(MeshFormat::Obj) => Ok(obj::to_string(positions, triangles).into_bytes()),
        #[cfg(feature = "gltf")]
        Some(MeshFormat::Gltf) => gltf::to_bytes(path, positions, triangles, &[]),
        _ => Err(IoError::UnsupportedFormat {
            path: path.to_owned(),
        }),
    }
}

/// Writes `positions` and `triangles` to `path` (OBJ, glTF or GLB, by extension). The file is
/// written to a temporary sibling first and renamed, so a failed write leaves no partial file;
/// positions that are not finite are refused and nothing is written.
pub fn write_mesh(
    path: impl AsRef<Path>,
    positions: &[Vec3],
    triangles: &[[u32; 3]],
) -> Result<(), IoError> {
    let path = path.as_ref();
    write_atomically(path, &mesh_bytes(path, positions, triangles)?)
}

/// Writes `bytes` to `path` atomically: into a new temporary file beside it (a name no other
/// writer uses), flushed and synced to disk, then renamed over `path`. On any failure the
/// temporary file is removed and `path` is untouched.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
    stage(path, bytes)?.commit()
}

/// The longest file name most file systems take, in bytes.
const MAX_NAME_BYTES: usize = 255;

/// A file written in full to a temporary sibling of its destination and synced, not yet renamed
/// into place: [`PendingWrite::commit`] renames it; dropped uncommitted, the temporary file is
/// removed. Staging every output of a run before committing any lets a run that fails half-way
/// leave nothing behind.
#[derive(Debug)]
pub struct PendingWrite {
    tmp: PathBuf,
    path: PathBuf,
    committed: bool,
}

impl PendingWrite {
    /// The destination.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Renames the temporary file over the destination.
    pub fn commit(mut self) -> Result<(), IoError> {
        std::fs::rename(&self.tmp, &self.path).map_err(|source| IoError::Io {
            path: self.path.clone(),
            source,
        })?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for PendingWrite {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `bytes` into a new temporary file beside `path` (a name no other writer uses: the
/// destination's name, cut to fit the file system's 255 bytes with the process id and a counter),
/// flushed and synced; see [`PendingWrite`]. On failure nothing is left.
pub fn stage(path: &Path, bytes: &[u8]) -> Result<PendingWrite, IoError> {
    use std::io::Write as _;
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let io = |source| IoError::Io {
        path: path.to_owned(),
        source,
    };
    let file_name = path
        .file_name()
        .ok_or_else(|| io(std::io::Error::other("not a file path")))?;
    let suffix = format!(
        ".{}.{}.tmp",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    );
    // the destination's name, cut (on a character boundary) so the whole name still fits
    let name = file_name.to_string_lossy();
    let room = MAX_NAME_BYTES - 1 - suffix.len();
    let cut = (0..=room.min(name.len()))
        .rev()
        .find(|&k| name.is_char_boundary(k))
        .unwrap_or(0);
    let tmp = path.with_file_name(format!(".{}{suffix}", &name[..cut]));
    let mut pending = PendingWrite {
        tmp,
        path: path.to_owned(),
        committed: false,
    };
    // create_new: never follows or reuses an existing file under the temporary name
    let written = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&pending.tmp)
        .and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        });
    match written {
        Ok(()) => Ok(pending),
        Err(e) => {
            // a file that was never created is not removed (it may be another writer's)
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                pending.committed = true;
            }
            Err(io(e))
        }
    }
}

/// The most characters of a file's token an error message quotes.
pub const QUOTE_CHARS: usize = 40;

/// `text` as error messages quote it: in backticks, with control characters, quotes and
/// backslashes escaped, and cut after [`QUOTE_CHARS`] characters (its length then said), so that
/// a hostile token neither floods a terminal nor reaches it raw.
pub fn quote(text: &str) -> String {
    let mut out = String::from("`");
    let mut chars = text.chars();
    for c in chars.by_ref().take(QUOTE_CHARS) {
        out.extend(c.escape_debug());
    }
    if chars.next().is_some() {
        out.push_str(&format!("...` ({} bytes)", text.len()));
    } else {
        out.push('`');
    }
    out
}

/// Parses the three coordinates of a vertex record from `tokens`; `err` builds the format's
/// error for a message (the caller knows the line). `what` names the vertex in messages.
pub(crate) fn parse_xyz<'a>(
    tokens: &mut impl Iterator<Item = &'a str>,
    what: &str,
    err: impl Fn(String) -> IoError,
) -> Result<Vec3, IoError> {
    let mut c = [0.0f32; 3];
    for (axis, slot) in c.iter_mut().enumerate() {
        let tok = tokens.next().ok_or_else(|| {
            err(format!(
                "{what} has no {} coordinate",
                ["x", "y", "z"][axis]
            ))
        })?;
        *slot = tok
            .parse()
            .map_err(|_| err(format!("{} is not a number", quote(tok))))?;
    }
    Ok(Vec3::from_array(c))
}

/// Fan-triangulates a polygon `(v0, v1, ..., vk)` into `out`.
pub(crate) fn fan(poly: &[u32], out: &mut Vec<[u32; 3]>) {
    for k in 1..poly.len().saturating_sub(1) {
        out.push([poly[0], poly[k], poly[k + 1]]);
    }
}
