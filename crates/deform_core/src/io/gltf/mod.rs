//! glTF 2.0 / GLB.
//!
//! Reading gathers every triangle primitive (`TRIANGLES`, `TRIANGLE_STRIP`, `TRIANGLE_FAN`,
//! indexed or not) of the default scene (or the first scene; or every mesh when there is no
//! scene), with node transforms applied, into one vertex list in traversal order; points and
//! lines are skipped. The file is parsed by the `gltf` crate without its validation, and every
//! index, byte range and count is then checked here before anything is read or allocated
//! ([`read()`]), so a malformed or hostile file is an [`IoError`], never a panic or an allocation
//! its bytes do not justify. Writing ([`write_with_targets`], [`to_bytes`]) produces one mesh
//! with positions, normals, 32-bit indices and optional named morph targets.
//!
//! The steps of a read, one file each:
//! 1. `buffers`: the binary chunk, data URIs and external files, each checked against its
//!    declared length;
//! 2. `accessor`: buffer views and accessors (dense and sparse) read with every range checked;
//! 3. `read`: the scene graph, expanded with a bound on node instances, on the vertices that
//!    instancing copies and on the output size.

mod accessor;
mod base64;
mod buffers;
mod read;
mod write;

pub use read::{
    MAX_INSTANCED_VERTICES, MAX_NODE_INSTANCES, MAX_TRIANGLES, MAX_VERTICES, external_files, read,
    read_slice,
};
pub use write::{MAX_GLB_BYTES, MorphTarget, buffer_bytes, to_bytes, write_with_targets};

use super::IoError;

fn gerr(message: impl Into<String>) -> IoError {
    IoError::Gltf(message.into())
}
