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
    /// A text format has a malformed line.
    #[error("{format} line {line}: {message}")]
    Parse {
        /// "OBJ", "OFF" or "PLY".
        format: &'static str,
        /// 1-based line number (for binary PLY: the header line, or 0 for the body).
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

/// Writes `positions` and `triangles` to `path` (OBJ, glTF or GLB, by extension). The file is
/// written to a temporary sibling first and renamed, so a failed write leaves no partial file;
/// positions that are not finite are refused and nothing is written.
pub fn write_mesh(
    path: impl AsRef<Path>,
    positions: &[Vec3],
    triangles: &[[u32; 3]],
) -> Result<(), IoError> {
    let path = path.as_ref();
    check_finite(path, "the mesh's", positions)?;
    let bytes = match MeshFormat::from_path(path) {
        Some(MeshFormat::Obj) => obj::to_string(positions, triangles).into_bytes(),
        #[cfg(feature = "gltf")]
        Some(MeshFormat::Gltf) => gltf::to_bytes(path, positions, triangles, &[])?,
        _ => {
            return Err(IoError::UnsupportedFormat {
                path: path.to_owned(),
            });
        }
    };
    write_atomically(path, &bytes)
}

/// Writes `bytes` to `path` atomically: into a new temporary file beside it (a name no other
/// writer uses), flushed and synced to disk, then renamed over `path`. On any failure the
/// temporary file is removed and `path` is untouched.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), IoError> {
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
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(file_name);
    tmp_name.push(format!(
        ".{}.{}.tmp",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let tmp = path.with_file_name(tmp_name);
    // create_new: never follows or reuses an existing file under the temporary name
    let written = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .and_then(|mut f| {
            f.write_all(bytes)?;
            f.sync_all()
        })
        .and_then(|()| std::fs::rename(&tmp, path));
    written.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        io(e)
    })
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
            .map_err(|_| err(format!("`{tok}` is not a number")))?;
    }
    Ok(Vec3::from_array(c))
}

/// Fan-triangulates a polygon `(v0, v1, ..., vk)` into `out`.
pub(crate) fn fan(poly: &[u32], out: &mut Vec<[u32; 3]>) {
    for k in 1..poly.len().saturating_sub(1) {
        out.push([poly[0], poly[k], poly[k + 1]]);
    }
}
