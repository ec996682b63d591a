//! The constraints file: one constrained vertex per line, `index x y z`.

use std::path::Path;

use deform_core::glam::Vec3;

/// Parses a constraints file: 0-based index and target per line, `#` comments, blank lines ok.
pub fn read(path: &Path, vertex_count: usize) -> Result<Vec<(u32, Vec3)>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    parse(&text, vertex_count).map_err(|e| format!("{}: {e}", path.display()))
}

/// Parses constraints text; errors name the line.
pub fn parse(text: &str, vertex_count: usize) -> Result<Vec<(u32, Vec3)>, String> {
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
            return Err(format!(
                "line {line}: expected `index x y z`, found {} fields",
                t.len()
            ));
        }
        let index: u64 = t[0]
            .parse()
            .map_err(|_| format!("line {line}: `{}` is not a vertex index", t[0]))?;
        if index as usize >= vertex_count {
            return Err(format!(
                "line {line}: vertex {index} is out of range: the mesh has {vertex_count} vertices"
            ));
        }
        let mut c = [0.0f32; 3];
        for (a, slot) in c.iter_mut().enumerate() {
            let v: f64 = t[a + 1]
                .parse()
                .map_err(|_| format!("line {line}: `{}` is not a number", t[a + 1]))?;
            if !v.is_finite() {
                return Err(format!(
                    "line {line}: target of vertex {index} is not finite ({})",
                    t[a + 1]
                ));
            }
            *slot = v as f32;
        }
        if let Some(prev) = seen.insert(index, line) {
            return Err(format!(
                "line {line}: vertex {index} is already constrained on line {prev}"
            ));
        }
        out.push((index as u32, Vec3::from_array(c)));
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
        assert!(parse("3 0 0 0\n", 3).unwrap_err().contains("line 1"));
        assert!(parse("0 nan 0 0\n", 3).unwrap_err().contains("not finite"));
        assert!(parse("0 1 2\n", 3).is_err());
        assert!(
            parse("0 1 2 3\n0 1 2 3\n", 3)
                .unwrap_err()
                .contains("already")
        );
        assert!(parse("-1 0 0 0\n", 3).is_err());
    }
}
