//! The deformation benchmark's files (Botsch & Sorkine 2008): `.sel` vertex selections and
//! `.def` handle transforms.
//!
//! * `.sel`: `#` comment lines, then one integer per vertex: 0 = fixed, 1 = free, 2 = handle.
//! * `.def`: `#` comment lines, then a 4×4 matrix, row by row, acting on column vectors.

use std::path::Path;

use glam::DMat4;

use super::IoError;

/// What a `.sel` file says of a vertex.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Selection {
    /// Held at its rest position.
    Fixed,
    /// Deformed.
    Free,
    /// Moved by the handle transform.
    Handle,
}

/// Reads a `.sel` file; it must list exactly `vertex_count` vertices.
pub fn read_selection(
    path: impl AsRef<Path>,
    vertex_count: usize,
) -> Result<Vec<Selection>, IoError> {
    let path = path.as_ref();
    parse_selection(&super::read_text(path)?, vertex_count)
}

/// Parses `.sel` text (a leading UTF-8 byte-order mark is skipped).
pub fn parse_selection(text: &str, vertex_count: usize) -> Result<Vec<Selection>, IoError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let err = |line: usize, message: String| IoError::Parse {
        format: "SEL",
        line,
        message,
    };
    let mut out = Vec::with_capacity(vertex_count.min(text.len() / 2));
    for (k, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        for token in content.split_whitespace() {
            let s = match token {
                "0" => Selection::Fixed,
                "1" => Selection::Free,
                "2" => Selection::Handle,
                _ => {
                    return Err(err(
                        k + 1,
                        format!(
                            "{} is not a selection label (0 fixed, 1 free, 2 handle)",
                            super::quote(token)
                        ),
                    ));
                }
            };
            out.push(s);
        }
    }
    if out.len() != vertex_count {
        return Err(err(
            0,
            format!(
                "the selection lists {} vertices, the mesh has {vertex_count}",
                out.len()
            ),
        ));
    }
    Ok(out)
}

/// Reads a `.def` (or any text) file holding a 4×4 matrix, row by row.
pub fn read_transform(path: impl AsRef<Path>) -> Result<DMat4, IoError> {
    parse_transform(&super::read_text(path.as_ref())?)
}

/// Parses a 4×4 row-major matrix from text (`#` comments, any whitespace; a leading UTF-8
/// byte-order mark is skipped).
pub fn parse_transform(text: &str) -> Result<DMat4, IoError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut values = Vec::with_capacity(16);
    for (k, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or("").trim();
        for token in content.split_whitespace() {
            let v: f64 = token.parse().map_err(|_| IoError::Parse {
                format: "transform",
                line: k + 1,
                message: format!("{} is not a number", super::quote(token)),
            })?;
            values.push(v);
        }
    }
    if values.len() != 16 {
        return Err(IoError::Parse {
            format: "transform",
            line: 0,
            message: format!("expected 16 numbers (a 4×4 matrix), found {}", values.len()),
        });
    }
    let rows: [f64; 16] = values.try_into().expect("16 values");
    Ok(DMat4::from_cols_array(&rows).transpose())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_benchmark_formats() {
        let s = parse_selection("# c\n0\n1\n2\n", 3).unwrap();
        assert_eq!(s, [Selection::Fixed, Selection::Free, Selection::Handle]);
        assert!(parse_selection("0\n3\n", 2).is_err());
        assert!(parse_selection("0\n", 2).is_err());
        let m = parse_transform("# t\n1 0 0 5\n0 1 0 6\n0 0 1 7\n0 0 0 1\n").unwrap();
        assert_eq!(m.w_axis, glam::DVec4::new(5.0, 6.0, 7.0, 1.0));
        assert!(parse_transform("1 2 3").is_err());
        assert!(parse_transform("1 0 0 x\n").is_err());
    }
}
