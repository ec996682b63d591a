//! The constraints file (`deform_core::io::constraints`), with errors naming the file.

use std::path::Path;

use deform_core::glam::Vec3;

/// Reads a constraints file: 0-based index and target per line, `#` comments, blank lines ok.
pub fn read(path: &Path, vertex_count: usize) -> Result<Vec<(u32, Vec3)>, String> {
    deform_core::io::constraints::read(path, vertex_count)
        .map_err(|e| crate::input::file_error(path, e))
}
