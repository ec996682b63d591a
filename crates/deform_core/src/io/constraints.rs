//! Constraints files: one constrained vertex per line, `index x y z` (a 0-based index into the
//! mesh file's vertex list and its target; `#` starts a comment, blank lines are ignored), as
//! `deform arap` and `deform poisson-deform` read them.

use std::path::Path;

use glam::Vec3;

use super::IoError;

/// Reads a constraints file for a mesh of `vertex_count` vertices.
pub fn read(path: &Path, vertex_count: usize) -> Result<Vec<(u32, Vec3)>, IoError> {
    parse(&super::read_text(path)?, vertex_count)
}

/// Parses constraints text for a mesh of `vertex_count` vertices; errors name the line: a
/// malformed line, an index out of range, a target that is not finite in single
/// number, or a vertex constrained twice.
pub fn parse(text: &str, vertex_count: usize) -> Result<Vec<(u32, Vec3)>, IoError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let err = |line: usize, message: String| IoError::Parse {
        format: "constraints",
        line,
        message,
    };
    let mut out = Vec::new();
    let mut seen = std::collections::HashMap::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let content = raw.split('#').next().unwrap_or("").trim();
        if content.is_empty() {
            continue;
        }
        let t: Vec<&str> = content.split_whitespace().collect();
        if t.len() != 4 {
            return Err(err(
                line,
                format!("expected `index x y z`, found {} fields", t.len()),
            ));
        }
        let index: u64 = t[0].parse().map_err(|_| {
            err(
                line,
                format!("{} is not a vertex index", super::quote(t[0])),
            )
        })?;
        if index >= vertex_count as u64 {
            return Err(err(
                line,
                format!("vertex {index} is out of range: the mesh has {vertex_count} vertices"),
            ));
        }
        let index = index as u32;
        let mut c = [0.0f32; 3];
        for (a, slot) in c.iter_mut().enumerate() {
            let v: f32 = t[a + 1]
                .parse()
                .map_err(|_| err(line, format!("{} is not a number", super::quote(t[a + 1]))))?;
            if !v.is_finite() {
                return Err(err(
                    line,
                    format!(
                        "target of vertex {index} is not finite in single precision ({})",
                        super::quote(t[a + 1])
                    ),
                ));
            }
            *slot = v;
        }
        if let Some(prev) = seen.insert(index, line) {
            return Err(err(
                line,
                format!("vertex {index} is already constrained on line {prev}"),
            ));
        }
        out.push((index, Vec3::from_array(c)));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_rejects() {
        let c = parse("# header\n0 1 2 3\n\n2 0 0 0 # pinned\n", 3).unwrap();
        assert_eq!(c, vec![(0, Vec3::new(1.0, 2.0, 3.0)), (2, Vec3::ZERO)]);
        let line = |text: &str| match parse(text, 3) {
            Err(IoError::Parse { line, message, .. }) => (line, message),
            other => panic!("{other:?}"),
        };
        assert_eq!(line("3 0 0 0\n").0, 1);
        assert!(line("0 nan 0 0\n").1.contains("not finite"));
        assert!(line("0 1e39 0 0\n").1.contains("not finite"));
        assert!(parse("0 1 2\n", 3).is_err());
        assert!(line("0 1 2 3\n0 1 2 3\n").1.contains("already"));
        assert!(parse("-1 0 0 0\n", 3).is_err());
        assert!(parse("99999999999 0 0 0\n", 3).is_err());
    }
}
