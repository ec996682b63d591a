//! Object File Format (`OFF`, also the `COFF`/`NOFF`/`CNOFF` variants, whose extra per-vertex
//! values are skipped). Comments start with `#`.

use super::{IoError, MeshData, fan, parse_xyz, quote};

fn err(line: usize, message: impl Into<String>) -> IoError {
    IoError::Parse {
        format: "OFF",
        line,
        message: message.into(),
    }
}

/// Parses OFF text (a leading UTF-8 byte-order mark is skipped).
pub fn parse(text: &str) -> Result<MeshData, IoError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    // non-empty lines without comments, with their 1-based numbers
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(k, l)| (k + 1, l.split('#').next().unwrap_or("")))
        .filter(|(_, l)| !l.trim().is_empty());
    let (line, first) = lines.next().ok_or_else(|| err(1, "empty file"))?;
    let mut header = first.split_whitespace();
    let head = header.next().unwrap_or("");
    if !head.ends_with("OFF") || head.contains('4') || head.starts_with('n') {
        return Err(err(
            line,
            format!(
                "expected an OFF header (OFF, COFF, NOFF, STOFF...), found {}",
                quote(head)
            ),
        ));
    }
    // the three counts may share the header's line or follow it
    let mut counts: Vec<(usize, &str)> = header.map(|t| (line, t)).collect();
    while counts.len() < 3 {
        let (l, text) = lines
            .next()
            .ok_or_else(|| err(line, "file ends before the vertex, face and edge counts"))?;
        counts.extend(text.split_whitespace().map(|t| (l, t)));
    }
    let count = |k: usize, what: &str| -> Result<usize, IoError> {
        let (l, t) = counts[k];
        t.parse::<usize>()
            .map_err(|_| err(l, format!("{} is not a valid {what}", quote(t))))
    };
    let nv = count(0, "vertex count")?;
    let nf = count(1, "face count")?;
    if nv > 100_000_000 || nf > 100_000_000 {
        return Err(err(counts[0].0, "implausible vertex or face count"));
    }
    // grown as records are read: the header's counts are only claims (a vertex line takes at
    // least 6 bytes, a triangle line 8)
    let mut data = MeshData {
        positions: Vec::with_capacity(nv.min(text.len() / 6)),
        triangles: Vec::with_capacity(nf.min(text.len() / 8)),
    };
    for v in 0..nv {
        let (line, l) = lines
            .next()
            .ok_or_else(|| err(0, format!("file ends after {v} of {nv} vertices")))?;
        let p = parse_xyz(&mut l.split_whitespace(), &format!("vertex {v}"), |m| {
            err(line, m)
        })?;
        // trailing normals, colours and texture coordinates are ignored
        data.positions.push(p);
    }
    let mut poly = Vec::new();
    for f in 0..nf {
        let (line, l) = lines
            .next()
            .ok_or_else(|| err(0, format!("file ends after {f} of {nf} faces")))?;
        let mut t = l.split_whitespace();
        let tok = t.next().unwrap_or("");
        let k: usize = tok
            .parse()
            .map_err(|_| err(line, format!("{} is not a face size", quote(tok))))?;
        if k < 3 {
            return Err(err(line, format!("face {f} has {k} vertices")));
        }
        poly.clear();
        for _ in 0..k {
            let tok = t
                .next()
                .ok_or_else(|| err(line, format!("face {f} lists fewer than {k} vertices")))?;
            let i: usize = tok
                .parse()
                .map_err(|_| err(line, format!("{} is not a vertex index", quote(tok))))?;
            if i >= nv {
                return Err(err(
                    line,
                    format!("face {f} refers to vertex {i}, but there are {nv}"),
                ));
            }
            poly.push(i as u32);
        }
        fan(&poly, &mut data.triangles);
    }
    Ok(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_off_with_comments_and_quads() {
        let d = parse("OFF\n# c\n4 1 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3 255 0 0\n").unwrap();
        assert_eq!(d.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        let d = parse("OFF 3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap();
        assert_eq!(d.positions.len(), 3);
    }

    #[test]
    fn bad_files_are_errors() {
        assert!(parse("").is_err());
        assert!(parse("PLY\n").is_err());
        assert!(parse("OFF\n3 1 0\n0 0 0\n1 0 0\n").is_err());
        let e = parse("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n").unwrap_err();
        assert!(e.to_string().contains("line 6"), "{e}");
    }
}
