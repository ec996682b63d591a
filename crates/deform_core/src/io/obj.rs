//! Wavefront OBJ: `v` and `f` records (with `v/vt/vn` corners and negative relative indices);
//! everything else is ignored.

use std::fmt::Write;

use glam::Vec3;

use super::{IoError, MeshData, fan, parse_xyz, quote};

fn err(line: usize, message: impl Into<String>) -> IoError {
    IoError::Parse {
        format: "OBJ",
        line,
        message: message.into(),
    }
}

/// Parses OBJ text (a leading UTF-8 byte-order mark is skipped).
pub fn parse(text: &str) -> Result<MeshData, IoError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut data = MeshData::default();
    let mut poly: Vec<u32> = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let content = raw.split('#').next().unwrap_or("");
        let mut tokens = content.split_whitespace();
        match tokens.next() {
            Some("v") => {
                let p = parse_xyz(&mut tokens, "vertex", |m| err(line, m))?;
                data.positions.push(p);
            }
            Some("f") => {
                poly.clear();
                for tok in tokens {
                    let idx = tok.split('/').next().unwrap_or("");
                    let i: i64 = idx
                        .parse()
                        .map_err(|_| err(line, format!("{} is not a vertex index", quote(tok))))?;
                    let n = data.positions.len() as i64;
                    let abs = match i {
                        0 => return Err(err(line, "vertex index 0 (OBJ indices start at 1)")),
                        i if i > 0 => i - 1,
                        i => n + i,
                    };
                    if abs < 0 || abs >= n {
                        return Err(err(
                            line,
                            format!("vertex index {i} out of range: {n} vertices so far"),
                        ));
                    }
                    poly.push(abs as u32);
                }
                if poly.len() < 3 {
                    return Err(err(line, format!("face with {} vertices", poly.len())));
                }
                fan(&poly, &mut data.triangles);
            }
            _ => {}
        }
    }
    Ok(data)
}

/// OBJ text with `%.9g`-exact positions (f32 round-trips) and 1-based faces.
pub fn to_string(positions: &[Vec3], triangles: &[[u32; 3]]) -> String {
    let mut s = String::with_capacity(positions.len() * 40 + triangles.len() * 24);
    for p in positions {
        let _ = writeln!(s, "v {} {} {}", p.x, p.y, p.z);
    }
    for t in triangles {
        let _ = writeln!(s, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_corners_polygons_and_negative_indices() {
        let d = parse("# c\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0 1.0\nvt 0 0\nf 1/1 2/1/1 3//1 -1\n")
            .unwrap();
        assert_eq!(d.positions.len(), 4);
        assert_eq!(d.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n").unwrap_err();
        assert!(matches!(e, IoError::Parse { line: 4, .. }), "{e}");
        let e = parse("v 0 x 0\n").unwrap_err();
        assert!(matches!(e, IoError::Parse { line: 1, .. }));
        let e = parse("v 0 0 0\nf 1 1\n").unwrap_err();
        assert!(e.to_string().contains("line 2"));
    }

    #[test]
    fn round_trips_exactly() {
        let p = vec![
            Vec3::new(0.1, -2.5e-7, 3.0),
            Vec3::new(1.0 / 3.0, 2.0, 1e10),
            Vec3::Z,
        ];
        let d = parse(&to_string(&p, &[[0, 1, 2]])).unwrap();
        assert_eq!(d.positions, p);
    }
}
